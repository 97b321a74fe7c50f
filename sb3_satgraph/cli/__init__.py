"""Command-line entry points (console scripts of setup.cfg)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import NoReturn


def fail(parser: argparse.ArgumentParser, message: str) -> NoReturn:
    """Exit with status 2 and one ``prog: error: message`` line on stderr.

    ``parser.error`` would print the usage too; the commands' own checks print only the
    line, like their other errors.
    """
    parser.exit(2, f"{parser.prog}: error: {message}\n")


def sigterm_as_ctrl_c() -> Callable[[], None]:
    """Make SIGTERM stop this process as Ctrl-C does: a ``KeyboardInterrupt``.

    ``kill <pid>``, a batch system or a container stop send SIGTERM, which by default
    ends Python at once: no worker is stopped, no "run again to resume" line is printed.
    As a ``KeyboardInterrupt`` it takes the command's Ctrl-C path (workers stopped,
    finished work kept, exit status 130). Only the main thread can set a handler;
    elsewhere nothing changes.

    Returns
    -------
    callable
        Puts the previous handler back.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    return lambda: signal.signal(signal.SIGTERM, previous)


#: glibc settings for the commands that train or evaluate (``SATGRAPH_ALLOCATOR=default``
#: turns them off). Every SGD step allocates tens of fresh place-sized buffers (about 11 MB
#: each at minibatch 256); by default glibc gives such blocks back to the kernel and maps
#: them again, and each reuse page-faults once per 4 KB page. Keeping them in the heap on
#: transparent huge pages removes nearly all of those faults (measured in
#: ``benchmarks/bench_policy.py``: the SGD step takes about a fifth less time).
ALLOCATOR_TUNABLES = (
    "glibc.malloc.hugetlb=1:glibc.malloc.mmap_threshold=33554432:"
    "glibc.malloc.trim_threshold=4294967296"
)


def restart_with_tuned_allocator() -> None:
    """Re-run this process once with :data:`ALLOCATOR_TUNABLES` in ``GLIBC_TUNABLES``.

    glibc reads its tunables only at start-up, so a command sets them by restarting itself
    (the second start finds them set and goes on). Nothing happens off Linux-glibc, where
    ``GLIBC_TUNABLES`` is already set (the user's choice is kept) or where
    ``SATGRAPH_ALLOCATOR=default``. Call it first in a console script's ``main`` and only
    when it was started as a command, never from a library call.
    """
    import os
    import platform
    import sys

    if os.environ.get("SATGRAPH_ALLOCATOR", "tuned") == "default":
        return
    if "GLIBC_TUNABLES" in os.environ or not sys.platform.startswith("linux"):
        return
    if platform.libc_ver()[0] != "glibc":
        return
    sys.stdout.flush()
    sys.stderr.flush()
    env = dict(os.environ, GLIBC_TUNABLES=ALLOCATOR_TUNABLES)
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
