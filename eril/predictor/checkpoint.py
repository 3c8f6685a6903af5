"""Predictor checkpoints: weights as safetensors, everything else as JSON (no pickle)."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file

import eril
from eril.predictor.model import EnergyPredictor
from eril.predictor.train import PredictorError

FORMAT_VERSION = "eril-predictor/1"


def save_predictor(model: EnergyPredictor, directory: str | Path, extra: dict | None = None) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, directory / "model.safetensors")
    meta = {"format_version": FORMAT_VERSION, "eril_version": eril.__version__, "model": model.config, **(extra or {})}
    (directory / "config.json").write_text(json.dumps(meta, indent=2))
    return directory


def load_predictor(directory: str | Path) -> tuple[EnergyPredictor, dict]:
    directory = Path(directory)
    config_path, weights_path = directory / "config.json", directory / "model.safetensors"
    for path in (config_path, weights_path):
        if not path.exists():
            raise PredictorError(f"{path} does not exist: {directory} is not a predictor checkpoint")
    meta = json.loads(config_path.read_text())
    if meta.get("format_version") != FORMAT_VERSION:
        raise PredictorError(
            f"{config_path}: checkpoint format {meta.get('format_version')!r}, this eril reads {FORMAT_VERSION!r}; "
            "retrain the predictor with `eril train-predictor`"
        )
    model = EnergyPredictor(**meta["model"])
    model.load_state_dict(load_file(weights_path))
    model.eval()
    return model, meta
