"""The demo command writes a frame and an animation."""

from __future__ import annotations

from PIL import Image

from sb3_satgraph.cli.demo import main


def test_demo_writes_frame_and_gif(tmp_path, capsys):
    main(["--out", str(tmp_path), "--steps", "12", "--seed", "3"])
    frame = Image.open(tmp_path / "final_frame.png")
    assert frame.size == (15 * 24, 15 * 24)
    gif = Image.open(tmp_path / "episode.gif")
    assert gif.n_frames == 7
    assert "wrote" in capsys.readouterr().out
