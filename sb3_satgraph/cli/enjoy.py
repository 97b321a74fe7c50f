"""``satgraph-enjoy``: rl-zoo3's ``enjoy`` with the SATGraph envs and policies registered.

Every rl-zoo option works (``--algo``, ``--env``, ``-f/--folder`` (default ``logs``),
``--exp-id``, ``-n``, ``--no-render``, ``--load-best``, ``--load-checkpoint``,
``--deterministic`` ...). A missing folder or model ends with one
``satgraph-enjoy: error: ...`` line and exit status 2.
"""

from __future__ import annotations

import sys

from sb3_satgraph.training.zoo import register_with_zoo

PROG = "satgraph-enjoy"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a in ("-f", "--folder") or a.startswith("--folder=") for a in argv):
        argv += ["--folder", "logs"]
    register_with_zoo()
    env_id = _env_id(argv)
    from sb3_satgraph.envs import is_team_env_id

    if env_id is not None and is_team_env_id(env_id):
        # rl-zoo's enjoy loop reads one VecEnv slot, and a team has one per robot.
        print(
            f"{PROG}: error: {env_id} is a team env, which rl-zoo's enjoy cannot play (one "
            "slot per robot); evaluate a team model with satgraph-eval --agents "
            "<run folder>/<env>.zip --set num_robots=<R>",
            file=sys.stderr,
        )
        sys.exit(2)
    from rl_zoo3.enjoy import enjoy

    sys.argv = [PROG, *argv]
    try:
        enjoy()
    except KeyboardInterrupt:
        # rl-zoo catches Ctrl-C inside its loop; this is one before or after it.
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        sys.exit(130)
    except (AssertionError, ValueError, FileNotFoundError, NameError, SyntaxError) as error:
        # rl-zoo's own messages for a missing run folder or model file, an env id it
        # does not know, a --env-kwargs value it cannot evaluate.
        lines = str(error).strip().splitlines()
        print(f"{PROG}: error: {lines[0] if lines else type(error).__name__}", file=sys.stderr)
        sys.exit(2)


def _env_id(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg == "--env" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--env="):
            return arg.split("=", 1)[1]
    return None


if __name__ == "__main__":
    main()
