"""Predictor checkpoints: weights as safetensors, everything else as JSON (no pickle).

``config.json`` records what the model is for and what it reads: the task(s) it was trained on
and its inputs (names and dimensions), next to the model configuration and training record.
:func:`load_predictor` refuses, with one :class:`PredictorError` naming the file, a checkpoint
that is missing, damaged (truncated or corrupt safetensors, config.json that is not a JSON
object), of another format, holding non-finite weights, or trained for another task.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

import eril
from eril.data.schema import ACTION_DIM, ACTION_NAMES, STATE_DIM, STATE_NAMES
from eril.errors import read_json_object
from eril.predictor.model import EnergyPredictor
from eril.predictor.train import PredictorError

FORMAT_VERSION = "eril-predictor/1"


def predictor_inputs(model: EnergyPredictor) -> dict:
    """The inputs ``model`` reads: name -> {"dim", "names"} (observation.state, action, k, extras)."""
    inputs = {
        "observation.state": {"dim": STATE_DIM, "names": list(STATE_NAMES)},
        "action": {"dim": ACTION_DIM, "names": list(ACTION_NAMES)},
        "k": {"dim": 1, "names": ["k"]},
    }
    if model.config.get("extra_dim"):
        inputs["policy.features"] = {"dim": int(model.config["extra_dim"]), "names": []}
    return inputs


def save_predictor(
    model: EnergyPredictor, directory: str | Path, extra: dict | None = None, tasks: list[str] | None = None
) -> Path:
    """Write ``directory/model.safetensors`` then ``config.json`` (the second marks it complete).

    ``tasks``: the task(s) it was trained on (default: ``extra["tasks"]``); recorded so that
    loading it for another task is refused.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    extra = dict(extra or {})
    tasks = list(tasks if tasks is not None else extra.pop("tasks", []))
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, directory / "model.safetensors")
    meta = {
        "format_version": FORMAT_VERSION,
        "eril_version": eril.__version__,
        "model": model.config,
        "tasks": tasks,
        "inputs": predictor_inputs(model),
        **extra,
    }
    (directory / "config.json").write_text(json.dumps(meta, indent=2))
    return directory


def read_config(path: Path) -> dict:
    """A checkpoint's config.json as a dict, or PredictorError naming the file."""
    return read_json_object(path, PredictorError, "the checkpoint (retrain it)")


def load_predictor(directory: str | Path, task: str | None = None) -> tuple[EnergyPredictor, dict]:
    """The predictor at ``directory`` (eval mode) and its config.json.

    ``task``: the task it will be used for; a checkpoint trained for other tasks is refused.
    """
    directory = Path(directory)
    config_path, weights_path = directory / "config.json", directory / "model.safetensors"
    for path in (config_path, weights_path):
        if not path.exists():
            raise PredictorError(f"{path} does not exist: {directory} is not a predictor checkpoint")
    meta = read_config(config_path)
    if meta.get("format_version") != FORMAT_VERSION:
        raise PredictorError(
            f"{config_path}: checkpoint format {meta.get('format_version')!r}, this eril reads {FORMAT_VERSION!r}; "
            "retrain the predictor with `eril train-predictor`"
        )
    if task is not None:
        tasks = meta.get("tasks")
        if not isinstance(tasks, list) or task not in tasks:
            raise PredictorError(
                f"{config_path}: this predictor was trained for {tasks!r}, not {task!r}; use the predictor of "
                f"{task!r} (train-predictor output <dir>/<variant>/{task})"
            )
    try:
        model = EnergyPredictor(**meta["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PredictorError(
            f"{config_path}: the model configuration is invalid ({exc}); retrain the predictor"
        ) from exc
    inputs = meta.get("inputs")
    if inputs is not None and inputs != predictor_inputs(model):
        raise PredictorError(
            f"{config_path}: the checkpoint reads inputs {_dims(inputs)}, this eril's predictor reads "
            f"{_dims(predictor_inputs(model))}; retrain it"
        )
    try:
        weights = load_file(weights_path)
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise PredictorError(f"{weights_path} is truncated or corrupt ({exc}); retrain the predictor") from exc
    bad = [name for name, tensor in weights.items() if tensor.is_floating_point() and not torch.isfinite(tensor).all()]
    if bad:
        raise PredictorError(f"{weights_path} holds non-finite weights (NaN or inf) in {bad}; retrain the predictor")
    try:
        model.load_state_dict(weights)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise PredictorError(
            f"{weights_path} does not match {config_path.name} ({first[-1].strip() if first else exc}); "
            "retrain the predictor"
        ) from exc
    model.eval()
    return model, meta


def _dims(inputs: object) -> str:
    if not isinstance(inputs, dict):
        return repr(inputs)
    return ", ".join(f"{k}[{v.get('dim') if isinstance(v, dict) else v}]" for k, v in inputs.items())
