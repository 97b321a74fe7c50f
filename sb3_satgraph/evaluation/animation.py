"""Record an episode of an agent as an animated GIF."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.envs.satgraph_env import SATGraphEnv

#: Pixels of the caption strip under each frame, and of its text.
CAPTION_HEIGHT = 22
CAPTION_FONT_SIZE = 13


def caption(info: dict[str, Any]) -> str:
    """The caption line of a frame: step, entropies and targets found, from ``info``."""
    return (
        f"step {info['step']}   search H {info['search_entropy']:.1f} bits   "
        f"track H {info['track_entropy']:.1f} bits   "
        f"found {info['n_discovered']}/{info['num_targets']}"
    )


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)  # scalable with FreeType (Pillow >= 10.1)
    except (TypeError, OSError):
        return ImageFont.load_default()


def captioned(frame: np.ndarray, text: str, font: Any = None) -> Image.Image:
    """``frame`` with a white strip of :data:`CAPTION_HEIGHT` pixels below holding ``text``."""
    height, width = frame.shape[:2]
    image = Image.new("RGB", (width, height + CAPTION_HEIGHT), "white")
    image.paste(Image.fromarray(frame), (0, 0))
    draw = ImageDraw.Draw(image)
    draw.text((4, height + 4), text, fill="black", font=font or _font(CAPTION_FONT_SIZE))
    return image


def record_gif(
    env_options: dict,
    agent: Agent,
    seed: int,
    path: str | Path,
    every: int = 4,
    cell_pixels: int = 32,
    frame_ms: int = 100,
) -> Path:
    """Play one episode and save every ``every``-th frame as a looping GIF.

    Frames show the map, the search-entropy heat map, the belief mass, the field of view,
    the robot's trail and the true targets (see :mod:`sb3_satgraph.envs.rendering`), at
    ``cell_pixels`` per lattice cell (480 pixels wide on a 15x15 map), with a caption
    line below (:func:`caption`: the step, the search and tracking entropies and the
    targets found so far).
    """
    options = {**env_options, **agent.env_options}
    env = SATGraphEnv(**options, render_mode="rgb_array", render_cell_pixels=cell_pixels)
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    font = _font(CAPTION_FONT_SIZE)
    frames = [captioned(env.render(), caption(info), font)]
    step = 0
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        step += 1
        if step % every == 0 or terminated or truncated:
            frames.append(captioned(env.render(), caption(info), font))
        if terminated or truncated:
            break
    env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0, optimize=True
    )
    return path
