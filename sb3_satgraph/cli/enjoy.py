"""``satgraph-enjoy``: rl-zoo3's ``enjoy`` with the SATGraph envs and policies registered.

Every rl-zoo option works (``--algo``, ``--env``, ``-f/--folder`` (default ``logs``),
``--exp-id``, ``-n``, ``--no-render``, ``--load-best``, ``--load-checkpoint``,
``--deterministic`` ...). A missing folder or model ends with one
``satgraph-enjoy: error: ...`` line and exit status 2.

The model is loaded without unpickling (docs/security.md) and the run folder's YAML is
read safely; a ``vecnormalize.pkl`` in it is refused. ``--trust-pickle`` (ours) loads
them with rl-zoo's own, unpickling code instead.
"""

from __future__ import annotations

import sys
from typing import Any

from sb3_satgraph.cli import sigterm_as_ctrl_c
from sb3_satgraph.training.zoo import register_with_zoo

PROG = "satgraph-enjoy"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    trust_pickle = "--trust-pickle" in argv
    argv = [arg for arg in argv if arg != "--trust-pickle"]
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
    import rl_zoo3.enjoy
    from rl_zoo3.enjoy import enjoy

    sys.argv = [PROG, *argv]
    saved = rl_zoo3.enjoy.ALGOS, rl_zoo3.enjoy.create_test_env
    if not trust_pickle:
        rl_zoo3.enjoy.ALGOS = {name: _SafeAlgo(algo) for name, algo in saved[0].items()}
        rl_zoo3.enjoy.create_test_env = _without_pickled_stats(saved[1])
    restore_sigterm = sigterm_as_ctrl_c()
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
    finally:
        rl_zoo3.enjoy.ALGOS, rl_zoo3.enjoy.create_test_env = saved
        restore_sigterm()


class _SafeAlgo:
    """Stands for an algorithm of rl-zoo's ``ALGOS`` in ``enjoy``: its ``load`` is the
    package's safe loader (rl-zoo's ``custom_objects``, constant schedules, are not
    needed: the safe loader rebuilds schedules as constants itself)."""

    def __init__(self, algo: type) -> None:
        self.algo = algo

    def load(self, path: str, custom_objects: Any = None, device: str = "auto", **kwargs: Any):
        from sb3_satgraph.safe_load import build_model, read_model_zip

        return build_model(read_model_zip(path), device=device, algo_class=self.algo, **kwargs)


def _without_pickled_stats(create_test_env: Any) -> Any:
    """rl-zoo's ``create_test_env``, refusing ``vecnormalize.pkl`` (a pickle)."""

    def create(*args: Any, stats_path: str | None = None, **kwargs: Any) -> Any:
        import os

        from sb3_satgraph.safe_load import refuse_pickle_file

        if stats_path is not None and kwargs.get("hyperparams", {}).get("normalize"):
            stats = os.path.join(stats_path, "vecnormalize.pkl")
            refuse_pickle_file(stats, False, "VecNormalize statistics")
        return create_test_env(*args, stats_path=stats_path, **kwargs)

    return create


def _env_id(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg == "--env" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--env="):
            return arg.split("=", 1)[1]
    return None


if __name__ == "__main__":
    main()
