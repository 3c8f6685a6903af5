"""Reading a collected dataset (pandas DataFrames), with clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow as pa

from eril.data import schema
from eril.data.schema import DatasetError

REQUIRED_KEY_ACTION_COLUMNS = [
    "task",
    "variation",
    "episode",
    "k",
    "observation.state",
    "action",
    "action_work",
    "arm_motion",
    "n_steps",
    "episode_success",
]


def _shards(root: Path, kind: str, tasks: list[str] | None) -> list[Path]:
    base = root / kind
    if not base.exists():
        raise DatasetError(f"{base} does not exist: the dataset at {root} has no {kind} files")
    dirs = sorted(p for p in base.iterdir() if p.is_dir())
    if tasks is not None:
        present = {d.name for d in dirs}
        for t in tasks:
            if t not in present:
                raise DatasetError(f"task {t!r} has no {kind} in {root} (it holds {sorted(present)})")
        dirs = [d for d in dirs if d.name in tasks]
    return [f for d in dirs for f in sorted(d.glob("shard-*.parquet"))]


def _load(root: Path, kind: str, table_schema: pa.Schema, tasks: list[str] | None, required=None) -> pd.DataFrame:
    schema.read_info(root)
    files = _shards(root, kind, tasks)
    if kind == "data":
        # Only complete shards count: a data file without its episodes file is an interrupted write.
        files = [f for f in files if (root / "episodes" / f.parent.name / f.name).exists()]
    if not files:
        raise DatasetError(f"{root / kind} holds no complete shards; run `eril collect` first")
    tables = [schema.read_table(f, table_schema, required) for f in files]
    frame = pa.concat_tables(tables, promote_options="default").to_pandas()
    if tasks is not None:
        for t in tasks:
            if not (frame["task"] == t).any():
                raise DatasetError(f"task {t!r} has no rows in {root / kind}: the task is empty")
    return frame


def load_key_actions(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    """One row per key action (see :data:`eril.data.schema.KEY_ACTION_SCHEMA`)."""
    frame = _load(Path(root), "data", schema.KEY_ACTION_SCHEMA, tasks, REQUIRED_KEY_ACTION_COLUMNS)
    if "counterfactual" not in frame.columns:  # datasets collected before counterfactual rows existed
        frame["counterfactual"] = False
    return frame.sort_values(["task", "episode", "k"], kind="stable").reset_index(drop=True)


def load_episodes(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    frame = _load(Path(root), "episodes", schema.EPISODE_SCHEMA, tasks)
    return frame.sort_values(["task", "episode"], kind="stable").reset_index(drop=True)


def load_images(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    return _load(Path(root), "images", schema.IMAGE_SCHEMA, tasks)


def decode_png(data: bytes):
    """PNG bytes of the images table -> numpy array (RGB uint8 or depth in mm uint16)."""
    import io

    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)))
