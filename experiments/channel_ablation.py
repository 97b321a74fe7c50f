"""What the policy sees: cross-entropy to the teacher for each observation variant.

    python experiments/channel_ablation.py logs/pretrained/hetero-sat/imitate/cloned.imitate

Fits a fresh `hetero` student on one saved imitation round (``--train``, default round 0:
the teacher's own states) and scores it on another (``--test``, default round 1: states
the teacher/student mixture visited), for the thesis observation and with extra channels,
with the constant or the pooled abstract-node input. The saved rounds hold every channel
(``belief_mass``, ``view_gain``, ``reach_gain`` in columns 6-8); a variant without some of
them sees those columns dropped, which is exactly that variant's observation. Writes
``docs/figures/channel_ablation.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

from sb3_satgraph.envs.observation import NUM_NODE_FEATURES
from sb3_satgraph.training.imitation import (
    ImitationConfig,
    fit,
    make_env,
    make_student,
    teacher_agreement,
)

ROOT = Path(__file__).resolve().parents[1]
ALL = ("belief_mass", "view_gain", "reach_gain")
VARIANTS = (
    ((), "constant"),
    ((), "pooled"),
    (("belief_mass",), "pooled"),
    (("belief_mass", "view_gain"), "pooled"),
    (ALL, "constant"),
    (ALL, "pooled"),
)


def with_channels(data: dict, channels: tuple[str, ...]) -> dict:
    """The saved states as seen with only ``channels`` (columns in saved order)."""
    columns = list(range(NUM_NODE_FEATURES)) + [NUM_NODE_FEATURES + ALL.index(c) for c in channels]
    return {**data, "x": np.ascontiguousarray(data["x"][..., columns])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("work_dir", help="a satgraph-imitate work folder with all 3 channels")
    parser.add_argument("--train", type=int, default=0)
    parser.add_argument("--test", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=4)
    args = parser.parse_args()
    work = Path(args.work_dir)
    saved = json.loads((work / "config.json").read_text())
    if tuple(saved["env_kwargs"].get("observation_channels", ())) != ALL:
        raise SystemExit(f"{work}: its rounds do not hold all of {ALL}")
    load = lambda k: dict(np.load(work / f"round-{k}.npz"))  # noqa: E731
    train, test = load(args.train), load(args.test)
    rows = []
    for channels, abstract_input in VARIANTS:
        th.manual_seed(0)
        env_kwargs = {**saved["env_kwargs"], "observation_channels": list(channels)}
        policy_kwargs = {
            **saved["policy_kwargs"],
            "observation_channels": list(channels),
            "abstract_input": abstract_input,
        }
        config = ImitationConfig(
            env_id=saved["env_id"],
            expert=saved["expert"],
            epochs=args.epochs,
            seed=0,
            env_kwargs=env_kwargs,
            policy_kwargs=policy_kwargs,
        )
        model = make_student(config, make_env(config))
        fit(model, with_channels(train, channels), config, 0)
        scores = teacher_agreement(model, with_channels(test, channels))
        rows.append(
            {
                "channels": "+".join(channels) or "(thesis)",
                "abstract_input": abstract_input,
                "train_states": len(train["action"]),
                "test_states": len(test["action"]),
                "cross_entropy": round(scores["cross_entropy"], 4),
                "agreement": round(scores["agreement"], 4),
            }
        )
        print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    out = ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "channel_ablation.csv", index=False)
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
