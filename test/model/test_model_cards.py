"""Every shipped model card (models/NAME.md) belongs to its checkpoint: file and weights hashes, config, camera."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import yaml

from e2depth_ros.model import load_checkpoint
from e2depth_ros.model.shipped import CHECKPOINT_SUFFIXES

MODELS = Path(__file__).resolve().parents[2] / "models"
CARDS = sorted(p for p in MODELS.glob("*.md") if p.name != "README.md")
REQUIRED = {
    "name",
    "file",
    "file_sha256",
    "weights_sha256",
    "layout",
    "model",
    "depth_encoding",
    "input",
    "training",
    "metrics",
    "precision_checked",
    "license",
}


def front_matter(card: Path) -> dict:
    text = card.read_text()
    assert text.startswith("---\n"), f"{card.name}: no YAML front matter"
    return yaml.safe_load(text.split("---\n", 2)[1])


def test_every_shipped_checkpoint_has_a_card() -> None:
    checkpoints = [p for p in MODELS.iterdir() if p.name.endswith(CHECKPOINT_SUFFIXES)]
    assert {front_matter(c)["file"] for c in CARDS} == {p.name for p in checkpoints}


@pytest.mark.parametrize("card", CARDS, ids=[c.stem for c in CARDS])
def test_card_matches_its_checkpoint(card: Path) -> None:
    front = front_matter(card)
    assert set(front) >= REQUIRED, f"missing keys {REQUIRED - set(front)}"
    ckpt = MODELS / front["file"]
    assert front["name"] == card.stem and ckpt.is_file()
    assert hashlib.sha256(ckpt.read_bytes()).hexdigest() == front["file_sha256"]
    loaded = load_checkpoint(ckpt)
    assert loaded.sha256 == front["weights_sha256"]
    assert loaded.config.to_official() == front["model"]
    assert front["depth_encoding"] == {"max_depth": loaded.encoding.max_depth, "alpha": loaded.encoding.alpha}
    assert front.get("camera") == (loaded.camera.to_dict() if loaded.camera is not None else None)
    assert "fp32" in front["precision_checked"]
