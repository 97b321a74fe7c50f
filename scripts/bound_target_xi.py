"""Give a shipped model the ``max_target_xi`` clip of its own training data.

    python scripts/bound_target_xi.py --name hetero-sat

``target_xi`` (thesis eq. 4.2) sums the entropies of every belief with support on a node,
so its scale grows with the number of targets and the size of the map: a model cloned on
15x15 maps with 1-6 targets meets values three times larger on 21x21 maps with 20, and
extrapolates there. This sets the policy's ``max_target_xi`` (``SATGraphExtractor``) to the
largest ``target_xi`` of the labelled states of the model's cloning run
(``logs/pretrained/<name>/imitate/cloned.imitate/round-*.npz``), so the network never sees
a value above its training range; the weights are unchanged. The bound and where it came
from go into the model's ``.json`` (``max_target_xi``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from _shipping import MODELS, ship_model
from stable_baselines3 import PPO

from sb3_satgraph.envs.observation import TARGET_XI
from sb3_satgraph.pretrained import read_metadata, write_metadata

ROOT = Path(__file__).resolve().parents[1]


def training_max_target_xi(name: str) -> tuple[float, int]:
    """The largest ``target_xi`` of the cloning data of ``name`` and how many states it has."""
    rounds = sorted(
        (ROOT / "logs" / "pretrained" / name).glob("imitate/cloned.imitate/round-*.npz")
    )
    if not rounds:
        raise ValueError(f"name {name!r}: no cloning data (imitate/cloned.imitate/round-*.npz)")
    largest, states = 0.0, 0
    for path in rounds:
        with np.load(path) as data:
            # Padded rows hold 0 and xi >= 0, so they never raise the maximum.
            largest = max(largest, float(data["x"][..., TARGET_XI].max()))
            states += len(data["x"])
    return largest, states


def bound_target_xi(name: str) -> float:
    """Set ``max_target_xi`` of ``models/<name>.zip`` from its cloning data; return it."""
    path = MODELS / f"{name}.zip"
    if not path.is_file():
        raise ValueError(f"name {name!r}: no shipped model {path}")
    largest, states = training_max_target_xi(name)
    bound = math.ceil(largest * 100) / 100  # 2 decimals, never below a seen value
    model = PPO.load(path, device="cpu")
    model.policy_kwargs = {**model.policy_kwargs, "max_target_xi": bound}
    saved = ROOT / "logs" / "pretrained" / name / "bounded.zip"
    model.save(saved)
    ship_model(saved, name)
    meta = read_metadata(MODELS / f"{name}.json")
    meta["max_target_xi"] = {
        "bound": bound,
        "source": f"largest target_xi of the {states} labelled states of the cloning run",
    }
    write_metadata(path, meta)
    return bound


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--name", required=True, help="shipped model, e.g. hetero-sat-seed2")
    args = parser.parse_args()
    try:
        bound = bound_target_xi(args.name)
    except ValueError as error:
        parser.error(str(error))
    print(f"models/{args.name}.zip: max_target_xi = {bound}")


if __name__ == "__main__":
    main()
