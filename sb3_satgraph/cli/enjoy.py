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


if __name__ == "__main__":
    main()
