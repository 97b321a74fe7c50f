"""How an SGD update uses the cores: one process on 1 and 2 threads, and two processes at once.

Run: ``python benchmarks/bench_cores.py [--batch 128] [--updates 40]``.

Prints the median milliseconds of one PPO-style SGD update (``bench_policy.ppo_update``,
our ``hetero`` network, minibatch ``--batch``) for

* one process with 2 threads, then with 1 thread (interleaved in one process);
* one single-threaded process on half the minibatch, alone;
* two such processes at the same time (each on its own half).

The last line is the best a data-parallel split of the minibatch over the two cores could
do: if two half-minibatch processes side by side are not much faster than one process on
2 threads, the update is bound by the memory both cores share, not by the cores, and
more parallelism will not pay (``docs/design.md``, "Tried for throughput and dropped").
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from bench_policy import collect, make_policy, ppo_update

from sb3_satgraph.cli import restart_with_tuned_allocator


def median_update_ms(batch: int, updates: int, threads: list[int]) -> dict[int, float]:
    """Median ms of an update at each thread count, the counts interleaved update by update."""
    th.manual_seed(0)
    obs = collect(1024)
    policy = make_policy("hetero", 64)
    update = ppo_update(policy, {k: th.as_tensor(v) for k, v in obs.items()}, batch)
    for _ in range(5):
        update()
    times: dict[int, list[float]] = {n: [] for n in threads}
    for i in range(updates * len(threads)):
        n = threads[i % len(threads)]
        th.set_num_threads(n)
        start = time.perf_counter()
        update()
        times[n].append(time.perf_counter() - start)
    return {n: 1e3 * float(np.median(v)) for n, v in times.items()}


def main() -> None:
    restart_with_tuned_allocator()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:  # one single-threaded process: print its median and stop
        print(median_update_ms(args.batch, args.updates, [1])[1])
        return
    both = median_update_ms(args.batch, args.updates, [2, 1])
    print(
        f"one process, minibatch {args.batch}: 2 threads {both[2]:.1f} ms, "
        f"1 thread {both[1]:.1f} ms"
    )
    half = args.batch // 2
    command = [
        sys.executable,
        str(Path(__file__)),
        "--worker",
        "--batch",
        str(half),
        "--updates",
        str(args.updates),
    ]
    alone = float(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    pair = [subprocess.Popen(command, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    together = [float(p.communicate()[0]) for p in pair]
    print(
        f"one 1-thread process, minibatch {half}: {alone:.1f} ms alone; two at once: "
        f"{together[0]:.1f} and {together[1]:.1f} ms"
    )
    print(
        f"best data-parallel split over 2 processes: {max(together):.1f} ms against "
        f"{both[2]:.1f} ms (x{both[2] / max(together):.2f}), before any communication"
    )


if __name__ == "__main__":
    main()
