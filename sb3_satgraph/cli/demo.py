"""``satgraph-demo``: run a short episode and save what it looked like.

For now the demo drives the robot with uniformly random valid moves (the learned policy
and the baselines arrive with the policy and evaluation modules) and writes the first and
last frames plus an animated GIF to the output folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from PIL import Image
from tqdm import tqdm

import sb3_satgraph  # noqa: F401  (registers the envs)


def run_demo(out: Path, steps: int = 200, seed: int = 0, env_id: str = "SATGraph-SAT-v0") -> dict:
    """Run one episode of ``env_id`` for up to ``steps`` steps and save its frames.

    Returns
    -------
    dict
        ``final_frame``, ``gif`` (paths) and the last ``info``.
    """
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(env_id, render_mode="rgb_array")
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    total = 0.0
    for _ in tqdm(range(steps), desc=f"{env_id} (random moves)", unit="step"):
        valid = np.flatnonzero(obs["action_mask"])
        obs, reward, terminated, truncated, info = env.step(int(valid[rng.integers(len(valid))]))
        total += reward
        frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    final = out / "final_frame.png"
    Image.fromarray(frames[-1]).save(final)
    gif = out / "episode.gif"
    images = [Image.fromarray(f) for f in frames[::2]]
    images[0].save(gif, save_all=True, append_images=images[1:], duration=80, loop=0)
    info = dict(info, total_reward=total, steps=len(frames) - 1)
    return {"final_frame": final, "gif": gif, "info": info}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="satgraph-demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", default="SATGraph-SAT-v0")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    result = run_demo(args.out, args.steps, args.seed, args.env)
    info = result["info"]
    print(
        f"{info['steps']} steps: search entropy {info['search_entropy']:.1f} bits, "
        f"track entropy {info['track_entropy']:.1f} bits, "
        f"{info['n_discovered']}/{info['num_targets']} targets discovered, "
        f"return {info['total_reward']:.1f}"
    )
    print(f"wrote {result['final_frame']} and {result['gif']}")


if __name__ == "__main__":
    main()
