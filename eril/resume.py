"""Skipping finished work: long jobs write one checkpoint directory per unit of work."""

from __future__ import annotations

import json
from pathlib import Path


def checkpoint_done(directory: str | Path, **expected: object) -> bool:
    """Whether ``directory`` holds a complete checkpoint whose config.json records ``expected``.

    Weights are written before config.json, so a config without weights is an interrupted save;
    a config with other settings (another lambda, another predictor) is other work.
    """
    directory = Path(directory)
    config = directory / "config.json"
    if not config.exists() or not (directory / "model.safetensors").exists():
        return False
    meta = json.loads(config.read_text())
    return all(meta.get(key) == value for key, value in expected.items())
