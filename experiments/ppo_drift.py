"""How far PPO fine-tuning moved a policy: per update, and over the whole run.

    python experiments/ppo_drift.py --start sb3_satgraph/models/hetero-track.zip \\
        --models A.zip B.zip --logs A.txt B.txt

``--logs``: SB3's stdout tables of ``satgraph-train`` runs. For each, the ``approx_kl`` of
every logged update after the critic warm-up (SB3 logs the mean over the last epoch's
minibatches of KL(rollout policy || policy), i.e. how far one update moved), the
``anchor_kl`` of an ``--algo ppo_anchor`` run and the clip fraction.

``--models``: on the states of ``--episodes`` episodes that the start model plays
(deterministically) in the ``heldout-track`` set-up from the validation base seed 424242,
the mean and median KL(start || model) and how often the model's most likely move is the
start's: the drift of the whole run, which per-update KL does not show.
"""

from __future__ import annotations

import argparse
import re

import numpy as np
import torch as th

from sb3_satgraph import SATGraphEnv
from sb3_satgraph.safe_load import safe_load
from sb3_satgraph.training.anchored import AnchoredPPO, categorical_kl
from sb3_satgraph.training.selection import VALIDATION_SEED

TRACK = dict(task="track", num_targets=(1, 6), max_steps=250)  # the heldout-track set-up


def log_rows(path: str) -> list[dict[str, str]]:
    """The logged tables of an SB3 stdout log that carry ``approx_kl``."""
    text = open(path).read()
    rows = []
    for block in text.split("---------------------"):
        values = dict(re.findall(r"\|\s+(\w+)\s+\|\s+([-\d.e+]+)\s+\|", block))
        if "approx_kl" in values:
            rows.append(values)
    return rows


def summarise_log(path: str) -> None:
    rows = [r for r in log_rows(path) if r.get("critic_warmup", "0") == "0"]
    kl = np.array([float(r["approx_kl"]) for r in rows])
    clip = np.array([float(r["clip_fraction"]) for r in rows])
    print(f"{path}: {len(kl)} logged policy updates")
    if len(kl):
        print(
            f"  approx_kl per update: median {np.median(kl):.4f}, range "
            f"{kl.min():.4f}-{kl.max():.4f}; clip fraction median {np.median(clip):.3f}"
        )
    anchor = [float(r["anchor_kl"]) for r in rows if "anchor_kl" in r]
    if anchor:
        print(f"  anchor_kl: first {anchor[0]:.4f}, last {anchor[-1]:.4f}, max {max(anchor):.4f}")


def start_states(start, episodes: int) -> dict[str, th.Tensor]:
    channels = start.policy.features_extractor.observation_channels
    env = SATGraphEnv(**TRACK, observation_channels=channels)
    states = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=VALIDATION_SEED + episode)
        done = False
        while not done:
            states.append(obs)
            action = start.policy.predict_graph(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(int(action))
            done = terminated or truncated
    return {k: th.as_tensor(np.stack([s[k] for s in states])).float() for k in states[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--start", help="the model fine-tuning started from")
    parser.add_argument("--models", nargs="*", default=[])
    parser.add_argument("--logs", nargs="*", default=[])
    parser.add_argument("--episodes", type=int, default=8)
    args = parser.parse_args()
    for path in args.logs:
        summarise_log(path)
    if not args.models:
        return
    if args.start is None:
        parser.error("--models needs --start")
    start = safe_load(args.start)
    states = start_states(start, args.episodes)
    with th.no_grad():
        base = AnchoredPPO._actor_logits(start.policy, states)
        print(f"{len(base)} states of {args.episodes} episodes of {args.start}")
        for path in args.models:
            logits = AnchoredPPO._actor_logits(safe_load(path).policy, states)
            kl = categorical_kl(base, logits)
            same = (logits.argmax(1) == base.argmax(1)).float().mean()
            print(
                f"  {path}: KL(start || model) mean {kl.mean():.4f}, median "
                f"{kl.median():.4f}; same most likely move {same:.3f}"
            )


if __name__ == "__main__":
    main()
