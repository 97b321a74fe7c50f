"""How an SGD update uses the cores: one process on 1 and 2 threads, and two processes at once.

Run: ``python benchmarks/bench_cores.py [--batch 128] [--updates 10] [--rounds 5]``.

Prints the median milliseconds of one PPO-style SGD update (``bench_policy.ppo_update``,
our ``hetero`` network, minibatch ``--batch``) for

* one process with 2 threads, and with 1 thread;
* two single-threaded processes at the same time, each on half the minibatch (the
  slower of the two counts),

the three settings interleaved in ``--rounds`` rounds, since the machine's speed drifts.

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


def make_update(batch: int):
    """A PPO-style update of our network on a random minibatch of ``batch`` samples."""
    th.manual_seed(0)
    obs = collect(1024)
    policy = make_policy("hetero", 64)
    update = ppo_update(policy, {k: th.as_tensor(v) for k, v in obs.items()}, batch)
    for _ in range(5):
        update()
    return update


def median_ms(update, threads: int, repeats: int) -> float:
    th.set_num_threads(threads)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        update()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def serve(batch: int, repeats: int) -> None:
    """A half-minibatch process: on each line of stdin, time ``repeats`` updates."""
    update = make_update(batch)
    print("ready", flush=True)
    for _ in sys.stdin:
        print(median_ms(update, 1, repeats), flush=True)


def main() -> None:
    restart_with_tuned_allocator()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--updates", type=int, default=10, help="updates per round and setting")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    half = args.batch // 2
    if args.serve:
        serve(half, args.updates)
        return
    update = make_update(args.batch)
    command = [
        sys.executable,
        str(Path(__file__)),
        "--serve",
        "--batch",
        str(args.batch),
        "--updates",
        str(args.updates),
    ]
    pair = [
        subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    for process in pair:  # both started up before anything is timed
        process.stdout.readline()
    rows: dict[str, list[float]] = {"2 threads": [], "1 thread": [], "pair": []}
    for _ in range(args.rounds):  # settings interleaved round by round: the machine drifts
        rows["2 threads"].append(median_ms(update, 2, args.updates))
        rows["1 thread"].append(median_ms(update, 1, args.updates))
        for process in pair:
            process.stdin.write("go\n")
            process.stdin.flush()
        rows["pair"].append(max(float(p.stdout.readline()) for p in pair))
    for process in pair:
        process.stdin.close()
        process.wait()
    one = {key: float(np.median(value)) for key, value in rows.items()}
    print(
        f"one process, minibatch {args.batch}: 2 threads {one['2 threads']:.1f} ms, "
        f"1 thread {one['1 thread']:.1f} ms"
    )
    print(
        f"two 1-thread processes at once, minibatch {half} each: {one['pair']:.1f} ms "
        "(the slower of the two)"
    )
    ratios = np.array(rows["2 threads"]) / np.array(rows["pair"])
    print(
        f"best data-parallel split over 2 processes, before any communication: "
        f"x{np.median(ratios):.2f} (rounds: {', '.join(f'{r:.2f}' for r in ratios)})"
    )


if __name__ == "__main__":
    main()
