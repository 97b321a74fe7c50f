"""``satgraph-enjoy``: rl-zoo3's ``enjoy`` with the SATGraph envs and policies registered.

Every rl-zoo option works (``--algo``, ``--env``, ``-f/--folder`` (default ``logs``),
``--exp-id``, ``-n``, ``--no-render``, ``--load-best``, ``--load-checkpoint``,
``--deterministic`` ...).
"""

from __future__ import annotations

import sys

from sb3_satgraph.training.zoo import register_with_zoo


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a in ("-f", "--folder") or a.startswith("--folder=") for a in argv):
        argv += ["--folder", "logs"]
    register_with_zoo()
    from rl_zoo3.enjoy import enjoy

    sys.argv = ["satgraph-enjoy", *argv]
    enjoy()


if __name__ == "__main__":
    main()
