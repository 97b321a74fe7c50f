"""What the training scripts share: putting a trained model among the shipped ones."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "sb3_satgraph" / "models"


def ship_model(trained: Path, name: str) -> Path:
    """Copy ``trained`` to ``models/<name>.zip`` atomically: an evaluation globbing the
    folder never loads a half-copied file."""
    MODELS.mkdir(exist_ok=True)
    partial = MODELS / f".{name}.zip.tmp"
    shutil.copy(trained, partial)
    os.replace(partial, MODELS / f"{name}.zip")
    return MODELS / f"{name}.zip"


def git_commit() -> str:
    """The commit of the working tree, for a model's metadata."""
    return subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
