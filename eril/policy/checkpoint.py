"""Policy checkpoints: safetensors weights + JSON (class, config, training record)."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file

import eril
from eril.errors import ErilError
from eril.policy.base import KeyframePolicy
from eril.policy.state_mlp import StateMLPPolicy

FORMAT_VERSION = "eril-policy/1"
POLICY_CLASSES: dict[str, type[KeyframePolicy]] = {"state_mlp": StateMLPPolicy}


class PolicyCheckpointError(ErilError):
    pass


def save_policy(policy: KeyframePolicy, directory: str | Path, extra: dict | None = None) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = next(k for k, v in POLICY_CLASSES.items() if isinstance(policy, v))
    save_file({k: v.contiguous() for k, v in policy.state_dict().items()}, directory / "model.safetensors")
    meta = {
        "format_version": FORMAT_VERSION,
        "eril_version": eril.__version__,
        "policy_class": name,
        "policy": policy.config,
        **(extra or {}),
    }
    (directory / "config.json").write_text(json.dumps(meta, indent=2))
    return directory


def load_policy(directory: str | Path) -> tuple[KeyframePolicy, dict]:
    directory = Path(directory)
    if not (directory / "config.json").exists() or not (directory / "model.safetensors").exists():
        raise PolicyCheckpointError(f"{directory} is not a policy checkpoint (config.json + model.safetensors)")
    meta = json.loads((directory / "config.json").read_text())
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyCheckpointError(
            f"{directory}: policy format {meta.get('format_version')!r}, this eril reads {FORMAT_VERSION!r}"
        )
    cls = POLICY_CLASSES.get(meta.get("policy_class"))
    if cls is None:
        raise PolicyCheckpointError(f"{directory}: unknown policy class {meta.get('policy_class')!r}")
    policy = cls(**meta["policy"])
    policy.load_state_dict(load_file(directory / "model.safetensors"))
    policy.eval()
    return policy, meta
