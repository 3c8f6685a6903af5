"""Skipping finished work, and knowing when finished work belongs to other inputs.

Long jobs write one checkpoint directory per unit of work (``config.json`` + ``model.safetensors``).
A rerun skips a unit only if the checkpoint there was made from the *same inputs and settings*:
the resume key (a dict stored in config.json) holds the settings *and the identity of every
input* - a fingerprint of the training rows or dataset, the digest of a predictor or pretrained
checkpoint - never a path string (a file retrained in place keeps its path).

For trainers (the policy, predictor and fine-tuning commands use the same rule)::

    from eril.resume import check_or_retrain, dataset_fingerprint, file_digest, frame_fingerprint

    key = {"bc_config": asdict(config), "data": frame_fingerprint(rows)}
    if not check_or_retrain(directory, key, overwrite=args.overwrite):
        train(...)
        save(directory, extra={**key, ...})   # the key goes into config.json

- :func:`check_or_retrain` returns True (skip: the checkpoint is complete and records ``key``),
  False (train: nothing complete there, or ``overwrite``), or raises :class:`ResumeError` naming
  what differs (a complete checkpoint from other inputs or settings is never silently kept, nor
  silently replaced: the user passes ``--overwrite`` or another ``--out``).
- :func:`file_digest`: sha256 of one file (e.g. ``predictor_dir / "model.safetensors"``).
- :func:`frame_fingerprint`: sha256 of a pandas DataFrame's contents (what a model trains on).
- :func:`dataset_fingerprint`: sha256 of a dataset's shards (from their manifests), optionally
  for some tasks only, with or without the HDBSCAN ``atypical`` flags.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from eril.errors import ResumeError

_CHUNK = 1 << 20


def file_digest(path: str | Path) -> str:
    """sha256 (hex) of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def frame_fingerprint(frame: Any) -> str:
    """sha256 (hex) of a pandas DataFrame's column names, dtypes and values, in row order.

    Array-valued cells (``observation.state``, ``action``) are hashed as float64 bytes, so the
    fingerprint is the same however the frame was loaded; sort the frame first if its row order
    is not meaningful.
    """
    import numpy as np

    h = hashlib.sha256()
    h.update(str(len(frame)).encode())
    for name in sorted(frame.columns, key=str):
        column = frame[name]
        h.update(f"\0{name}\0{column.dtype}\0".encode())
        values = column.to_numpy()
        if values.dtype.kind not in "biufcmM":  # objects, strings (pandas' str dtype): hash values, not pointers
            for value in values:
                if isinstance(value, (list, tuple, np.ndarray)):
                    h.update(b"a" + np.asarray(value, dtype=np.float64).tobytes())
                else:
                    h.update(b"s" + repr(value).encode() + b"\0")
        else:
            h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()


def dataset_fingerprint(root: str | Path, tasks: list[str] | None = None, include_filter: bool = True) -> str:
    """sha256 (hex) identifying the contents of the dataset at ``root`` (or of ``tasks`` in it).

    Built from every complete shard's files, verified against their manifests: the collected
    data and episodes, and with ``include_filter`` the HDBSCAN ``atypical`` flags as they are
    now (``eril filter`` rewrites the data files). Without it, only what collection wrote counts,
    so running ``eril filter`` does not change the fingerprint (for learners that ignore the flags).
    Raises :class:`eril.data.schema.DatasetError` for a damaged or incomplete dataset.
    """
    from eril.data.dataset import complete_shards
    from eril.data.schema import read_info

    root = Path(root)
    info = read_info(root)
    h = hashlib.sha256()
    for task, start, end, manifest in complete_shards(root, info, tasks, ("episodes", "data")):
        h.update(f"{task}/{start}-{end}\0".encode())
        for kind in ("episodes", "data"):
            if manifest is not None:
                entry = manifest["files"][kind]
                digest = entry["sha256"] if include_filter else entry.get("collected_sha256", entry["sha256"])
            else:  # a dataset collected before manifests: its files as they are
                from eril.data.schema import shard_path

                digest = file_digest(shard_path(root, kind, task, start, end))
            h.update(f"{kind}:{digest}\0".encode())
    return h.hexdigest()


def _config(directory: Path) -> dict | None:
    """config.json of a complete checkpoint (weights written first), or None."""
    config = directory / "config.json"
    if not config.exists() or not (directory / "model.safetensors").exists():
        return None
    try:
        meta = json.loads(config.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError, OSError):
        return None  # an unreadable config is an interrupted or damaged save: train again
    return meta if isinstance(meta, dict) else None


def checkpoint_done(directory: str | Path, **expected: object) -> bool:
    """Whether ``directory`` holds a complete checkpoint whose config.json records ``expected``.

    Weights are written before config.json, so a config without weights is an interrupted save;
    a config with other settings (another lambda, another predictor) is other work.
    (Prefer :func:`check_or_retrain`, which refuses instead of overwriting other work.)
    """
    meta = _config(Path(directory))
    return meta is not None and all(meta.get(key) == value for key, value in expected.items())


def _short(value: object) -> str:
    """repr, with digests cut to 12 characters (messages stay one readable line)."""
    if isinstance(value, str) and len(value) >= 40:
        return repr(value[:12] + "...")
    return repr(value)


def _differences(meta: dict, expected: dict, added: dict | None = None) -> list[str]:
    out = []
    for key, value in expected.items():
        old = meta.get(key)
        if isinstance(old, dict) and key in (added or {}):
            old = {**added[key], **old}  # settings added since: the checkpoint had their defaults
        if old == value:
            continue
        if isinstance(old, dict) and isinstance(value, dict):
            parts = [
                f"{k}: {_short(old.get(k))} -> {_short(value.get(k))}"
                for k in sorted(set(old) | set(value), key=str)
                if old.get(k) != value.get(k)
            ]
            out.append(f"{key} ({', '.join(parts)})")
        else:
            out.append(f"{key}: {_short(old)} -> {_short(value)}")
    return out


def check_or_retrain(
    directory: str | Path, expected: dict, overwrite: bool = False, added: dict[str, dict] | None = None
) -> bool:
    """True: ``directory`` holds a complete checkpoint made with ``expected``: skip the work.

    False: train (and save ``expected`` into config.json): nothing complete is there, or
    ``overwrite`` is set. Raises :class:`eril.errors.ResumeError` when a complete checkpoint
    records other values of ``expected``'s keys (other settings, another dataset, another
    predictor): keeping it would report a model that does not belong to this command.

    ``added``: for a settings dict of the key (e.g. ``"policy"``), the default of every setting
    it has: a setting the checkpoint does not record was added to eril after it was made, and
    the checkpoint counts as made with that setting's default. (So a new setting must default to
    the old behaviour; changing a default afterwards does invalidate checkpoints.)
    """
    directory = Path(directory)
    meta = _config(directory)
    if meta is None or overwrite:
        return False
    diffs = _differences(meta, expected, added)
    if not diffs:
        return True
    reason = f"{directory / 'config.json'} was made from other inputs or settings: {'; '.join(diffs)}"
    raise ResumeError(f"{reason}. Pass --overwrite to retrain it, or write into another --out", reason)
