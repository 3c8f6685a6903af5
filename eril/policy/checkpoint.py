"""Policy checkpoints: safetensors weights + JSON (policy type, configuration, task, record).

A checkpoint names its task, its inputs and their sizes: loading it for another task is
refused, and so are weights that are not finite (a diverged training must not be evaluated
into a "0 % success" figure).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

import eril
from eril.errors import ErilError, read_json_object
from eril.policy.base import KeyframePolicy
from eril.policy.factory import config_class, make_config, make_policy

FORMAT_VERSION = "eril-policy/2"


class PolicyCheckpointError(ErilError):
    pass


def save_policy(policy: KeyframePolicy, directory: str | Path, extra: dict | None = None) -> Path:
    """Weights first, config.json last: a config without weights is an interrupted save."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    config = policy.config
    save_file({k: v.contiguous() for k, v in policy.state_dict().items()}, directory / "model.safetensors")
    meta = {
        "format_version": FORMAT_VERSION,
        "eril_version": eril.__version__,
        "policy_type": config.type,
        "task": config.task,
        "inputs": list(config.inputs) + [f"{c}_rgb" for c in config.cameras],
        "task_state_dim": config.task_state_dim,
        "policy": config.to_dict(),
        **(extra or {}),
    }
    tmp = directory / "config.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2))
    tmp.replace(directory / "config.json")
    return directory


def read_policy_meta(directory: str | Path) -> dict:
    """A checkpoint's config.json, with one clear error for a missing or unreadable file."""
    directory = Path(directory)
    path = directory / "config.json"
    if not path.exists() or not (directory / "model.safetensors").exists():
        raise PolicyCheckpointError(f"{directory} is not a policy checkpoint (config.json + model.safetensors)")
    meta = read_json_object(path, PolicyCheckpointError, "the checkpoint (retrain with `eril train-policy`)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyCheckpointError(
            f"{path}: policy format {meta.get('format_version')!r}, this eril reads {FORMAT_VERSION!r}; "
            "retrain with `eril train-policy`"
        )
    return meta


def load_policy(directory: str | Path, task: str | None = None) -> tuple[KeyframePolicy, dict]:
    """The policy in ``directory`` (eval mode) and its config.json; ``task``: refuse any other task's."""
    directory = Path(directory)
    meta = read_policy_meta(directory)
    if task is not None and meta.get("task") != task:
        raise PolicyCheckpointError(
            f"{directory} holds a policy for task {meta.get('task')!r}, not {task!r}: "
            "use the checkpoint trained for this task"
        )
    try:
        saved_before = config_class(meta["policy_type"]).saved_before
        config = make_config(meta["policy_type"], **{**saved_before, **meta["policy"]})
    except (KeyError, TypeError) as exc:
        raise PolicyCheckpointError(f"{directory / 'config.json'} does not describe a policy ({exc})") from exc
    policy = make_policy(config)
    try:
        state = load_file(directory / "model.safetensors")
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyCheckpointError(
            f"{directory / 'model.safetensors'} is truncated or corrupt ({exc}); retrain with `eril train-policy`"
        ) from exc
    bad = [name for name, value in state.items() if value.is_floating_point() and not torch.isfinite(value).all()]
    if bad:
        raise PolicyCheckpointError(
            f"{directory / 'model.safetensors'} has non-finite weights ({bad[:3]}): the training diverged; retrain"
        )
    try:
        policy.load_state_dict(state)
    except RuntimeError as exc:
        raise PolicyCheckpointError(
            f"{directory / 'model.safetensors'} does not match its config.json "
            f"({' '.join(str(exc).split())[:400]}); retrain with `eril train-policy`"
        ) from exc
    policy.eval()
    return policy, meta


def install_checkpoint(source: str | Path, target: str | Path) -> None:
    """Copy the checkpoint directory ``source`` to ``target`` (whole or not at all: a temporary
    copy renamed), unless ``target`` already holds the same weights and config."""
    source, target = Path(source), Path(target)
    names = ("model.safetensors", "config.json")
    if target.exists() and all(
        (target / n).is_file() and (target / n).read_bytes() == (source / n).read_bytes() for n in names
    ):
        return
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source, tmp)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)
