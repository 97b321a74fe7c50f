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


def rollout_max_target_xi(model: PPO, env_id: str, episodes: int) -> tuple[float, int]:
    """The largest ``target_xi`` over ``episodes`` episodes of ``env_id`` played by
    ``model`` (deterministic), and the number of steps."""
    import gymnasium as gym

    import sb3_satgraph  # noqa: F401  (registers the envs)

    env = gym.make(
        env_id, observation_channels=model.policy.features_extractor.observation_channels
    )
    largest, steps = 0.0, 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=10_000 + episode)
        done = False
        while not done:
            largest = max(largest, float(obs["x"][..., TARGET_XI].max()))
            action = model.policy.predict_graph(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            done, steps = terminated or truncated, steps + 1
    return largest, steps


def bound_target_xi(name: str, rollout_episodes: int = 0) -> float:
    """Set ``max_target_xi`` of ``models/<name>.zip`` from its cloning data (or, with
    ``rollout_episodes``, from episodes of its training set-up); return it."""
    path = MODELS / f"{name}.zip"
    if not path.is_file():
        raise ValueError(f"name {name!r}: no shipped model {path}")
    model = PPO.load(path, device="cpu")
    meta = read_metadata(MODELS / f"{name}.json")
    if rollout_episodes > 0:
        model.policy.features_extractor.max_target_xi = None  # measure the raw column
        largest, steps = rollout_max_target_xi(model, meta["env_id"], rollout_episodes)
        source = (
            f"largest target_xi of {rollout_episodes} episodes ({steps} steps) of "
            f"{meta['env_id']} played by the model"
        )
    else:
        largest, states = training_max_target_xi(name)
        source = f"largest target_xi of the {states} labelled states of the cloning run"
    initial = meta.get("initial_model")
    if initial:  # warm-started: its weights were first trained on the initial model's data
        inherited = read_metadata(MODELS / f"{initial}.json").get("max_target_xi", {})
        if inherited.get("bound", 0.0) > largest:
            largest = inherited["bound"]
            source = f"the bound of {initial}, its initial model (above the {source})"
    bound = math.ceil(largest * 100) / 100  # 2 decimals, never below a seen value
    model.policy_kwargs = {**model.policy_kwargs, "max_target_xi": bound}
    saved = ROOT / "logs" / "pretrained" / name / "bounded.zip"
    model.save(saved)
    ship_model(saved, name)
    meta["max_target_xi"] = {"bound": bound, "source": source}
    write_metadata(path, meta)
    return bound


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--name", required=True, help="shipped model, e.g. hetero-sat-seed2")
    parser.add_argument(
        "--rollout-episodes",
        type=int,
        default=0,
        help="bound from this many episodes of the training set-up (models without cloning data)",
    )
    args = parser.parse_args()
    if args.rollout_episodes < 0:
        parser.error(f"--rollout-episodes must be >= 0, got {args.rollout_episodes}")
    try:
        bound = bound_target_xi(args.name, args.rollout_episodes)
    except ValueError as error:
        parser.error(str(error))
    print(f"models/{args.name}.zip: max_target_xi = {bound}")


if __name__ == "__main__":
    main()
