"""Command-line entry points (console scripts of setup.cfg)."""

from __future__ import annotations

import argparse
from typing import NoReturn


def fail(parser: argparse.ArgumentParser, message: str) -> NoReturn:
    """Exit with status 2 and one ``prog: error: message`` line on stderr.

    ``parser.error`` would print the usage too; the commands' own checks print only the
    line, like their other errors.
    """
    parser.exit(2, f"{parser.prog}: error: {message}\n")
