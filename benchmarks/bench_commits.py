"""End-to-end PPO env steps/s of this tree against an earlier commit, pair by pair.

Run: ``python benchmarks/bench_commits.py eac4b7c [--pairs 3] [--observation thesis]``.

The commit is checked out into a temporary git worktree (its native kernels, where it has
them, built there). Each pair then runs
``bench_policy.py --ppo-only hetero`` twice, one run right after the other: once on
this tree and once with the worktree's ``sb3_satgraph`` first on ``PYTHONPATH`` (every
other pair in the other order). Both
runs use this tree's benchmark script and the same allocator settings. The script prints
each pair's env steps/s and ratio, then the median ratio. Consecutive pairs are the way
to compare builds on a machine whose speed drifts by tens of percent within minutes.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from sb3_satgraph.cli import ALLOCATOR_TUNABLES

HERE = Path(__file__).resolve().parent
RATE = re.compile(r"([\d,]+) env steps/s; rollout ([\d.]+) s, SGD ([\d.]+) s")


def ppo_rate(env: dict[str, str], observation: str) -> tuple[float, float, float]:
    """Env steps/s, rollout and SGD seconds of one ``bench_policy.py --ppo-only hetero`` run."""
    done = subprocess.run(
        [
            sys.executable,
            str(HERE / "bench_policy.py"),
            "--ppo-only",
            "hetero",
            "--ppo-observation",
            observation,
        ],
        cwd=HERE,
        env=env,
        capture_output=True,
        text=True,
    )
    match = RATE.search(done.stdout)
    if done.returncode != 0 or match is None:
        raise RuntimeError(f"bench_policy.py failed:\n{done.stdout}\n{done.stderr[-3000:]}")
    return float(match.group(1).replace(",", "")), float(match.group(2)), float(match.group(3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("commit", help="the commit to time against (e.g. eac4b7c)")
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument(
        "--observation",
        choices=["channels", "thesis"],
        default="channels",
        help="the PPO runs' observation (see bench_policy.py --ppo-observation)",
    )
    args = parser.parse_args()
    if args.pairs < 1:
        raise ValueError(f"--pairs must be at least 1, got {args.pairs}")
    root = HERE.parent
    sys.path.insert(0, str(HERE))
    from bench_policy import machine

    print(f"machine: {machine()}", flush=True)
    base = {**os.environ, "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES", ALLOCATOR_TUNABLES)}
    with tempfile.TemporaryDirectory() as folder:
        worktree = Path(folder) / "before"
        subprocess.run(
            ["git", "-C", str(root), "worktree", "add", "--detach", str(worktree), args.commit],
            check=True,
            capture_output=True,
        )
        try:
            if (worktree / "sb3_satgraph" / "policies" / "_native.c").exists():
                # That commit's native kernels, built in its worktree as pip builds them.
                subprocess.run(
                    [sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                    cwd=worktree,
                    check=True,
                    capture_output=True,
                )
            before = {**base, "PYTHONPATH": str(worktree)}
            ratios, sgd_ratios, rollout_ratios = [], [], []
            obs = args.observation
            for pair in range(1, args.pairs + 1):
                # Every other pair runs the commit first: a drift within a pair then
                # favours neither side over the whole call.
                if pair % 2:
                    ours, theirs = ppo_rate(base, obs), ppo_rate(before, obs)
                else:
                    theirs, ours = ppo_rate(before, obs), ppo_rate(base, obs)
                ratios.append(ours[0] / theirs[0])
                rollout_ratios.append(theirs[1] / ours[1])
                sgd_ratios.append(theirs[2] / ours[2])
                print(
                    f"pair {pair}: this tree {ours[0]:,.0f} (rollout {ours[1]:.1f} s, SGD "
                    f"{ours[2]:.1f} s), {args.commit} {theirs[0]:,.0f} (rollout {theirs[1]:.1f} "
                    f"s, SGD {theirs[2]:.1f} s) env steps/s: x{ratios[-1]:.2f}",
                    flush=True,
                )
        finally:
            subprocess.run(
                ["git", "-C", str(root), "worktree", "remove", "--force", str(worktree)],
                capture_output=True,
            )
    print(
        f"median of {len(ratios)} pairs: x{statistics.median(ratios):.2f} end to end "
        f"(range x{min(ratios):.2f}-x{max(ratios):.2f}); rollout x"
        f"{statistics.median(rollout_ratios):.2f}, SGD x{statistics.median(sgd_ratios):.2f} "
        "faster (medians of the pairs' ratios of seconds)"
    )


if __name__ == "__main__":
    main()
