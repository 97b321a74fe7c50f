"""The demo command writes the table, plots and an animation."""

from __future__ import annotations

from PIL import Image

from sb3_satgraph.cli.demo import main
from sb3_satgraph.evaluation.animation import CAPTION_HEIGHT


def test_demo_writes_summary_plots_and_gif(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--episodes", "1", "--steps", "24", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "| nbv3 |" in out and "wrote to" in out
    assert (tmp_path / "summary.md").is_file() and list((tmp_path / "plots").glob("*.png"))
    gifs = list(tmp_path.glob("episode_*.gif"))
    assert len(gifs) == 1
    gif = Image.open(gifs[0])
    # 32 pixels a cell and a caption strip below (step, entropies, targets found).
    assert gif.n_frames == 7 and gif.size == (15 * 32, 15 * 32 + CAPTION_HEIGHT)
