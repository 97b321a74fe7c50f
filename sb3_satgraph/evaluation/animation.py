"""Record an episode of an agent as an animated GIF."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.envs.satgraph_env import SATGraphEnv


def record_gif(
    env_options: dict,
    agent: Agent,
    seed: int,
    path: str | Path,
    every: int = 4,
    cell_pixels: int = 16,
    frame_ms: int = 100,
) -> Path:
    """Play one episode and save every ``every``-th frame as a looping GIF.

    Frames show the map, the search-entropy heat map, the belief mass, the field of view,
    the robot's trail and the true targets (see :mod:`sb3_satgraph.envs.rendering`).
    """
    options = {**env_options, **agent.env_options}
    env = SATGraphEnv(**options, render_mode="rgb_array", render_cell_pixels=cell_pixels)
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    frames = [env.render()]
    step = 0
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        step += 1
        if step % every == 0 or terminated or truncated:
            frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=frame_ms, loop=0, optimize=True
    )
    return path
