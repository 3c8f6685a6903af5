"""Reading a collected dataset (pandas DataFrames), with clear errors for bad input.

Every shard is verified before it is read (see :mod:`eril.data.schema`): its files exist and
match the sha256 and row counts of its manifest, its episodes are exactly its range, and no two
shards of a task overlap. A complete dataset (info.json ``complete``) must hold every shard its
collection planned; a missing or damaged one is a :class:`DatasetError` naming the file, never
a silently smaller dataset. An incomplete dataset (collection still running or interrupted)
loads its complete shards with a warning.
"""

from __future__ import annotations

import warnings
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

_SCHEMAS = {
    "data": schema.KEY_ACTION_SCHEMA,
    "episodes": schema.EPISODE_SCHEMA,
    "images": schema.IMAGE_SCHEMA,
    "clouds": schema.CLOUD_SCHEMA,
    "recovery": schema.RECOVERY_SCHEMA,
}


def planned_shards(collection: dict) -> list[tuple[str, int, int]]:
    """(task, start, end) of every shard a collection with these settings writes."""
    size, demos = int(collection["shard_size"]), int(collection["demos"])
    return [(t, s, min(s + size, demos)) for t in collection["tasks"] for s in range(0, demos, size)]


def _present_ranges(root: Path, task: str) -> list[tuple[int, int]]:
    """Shard ranges of ``task`` that any file on disk names, checked for overlaps."""
    ranges: set[tuple[int, int]] = set()
    for kind in (*schema.SHARD_KINDS, "manifests"):
        base = root / kind / task
        if base.is_dir():
            ranges.update(r for f in base.iterdir() if (r := schema.shard_range(f.name)) is not None)
    ordered = sorted(ranges)
    for (a0, a1), (b0, b1) in zip(ordered[:-1], ordered[1:], strict=True):
        if b0 < a1:
            raise DatasetError(
                f"{root}: shards {schema.shard_name(a0, a1)} and {schema.shard_name(b0, b1)} of {task!r} overlap "
                f"(episodes {b0}..{min(a1, b1) - 1} twice): two collections with different shard sizes wrote "
                "into this directory; re-collect into an empty --out"
            )
    return ordered


def _legacy_shard_ok(root: Path, task: str, start: int, end: int, kinds: tuple[str, ...]) -> bool:
    """A shard of a dataset collected before manifests: complete when its episodes file exists."""
    episodes = schema.shard_path(root, "episodes", task, start, end)
    if not episodes.exists():
        return False
    for kind in kinds:
        path = schema.shard_path(root, kind, task, start, end)
        if not path.is_file():
            raise DatasetError(f"{path} is missing but {episodes} exists; {schema.REGENERATE}")
    return True


def complete_shards(
    root: Path, info: dict, tasks: list[str] | None, kinds: tuple[str, ...]
) -> list[tuple[str, int, int, dict | None]]:
    """(task, start, end, manifest) of every complete shard, each verified for ``kinds``.

    Raises DatasetError for a damaged shard, overlapping shards, or a complete dataset that
    lacks a planned shard. The manifest is None for datasets collected before manifests.
    """
    manifests = info.get("shard_manifests") == schema.MANIFEST_VERSION
    collection = info.get("collection")
    planned = planned_shards(collection) if isinstance(collection, dict) and "shard_size" in collection else None
    present = sorted(
        {
            d.name
            for kind in ("episodes", "manifests")
            if (root / kind).is_dir()
            for d in (root / kind).iterdir()
            if d.is_dir()
        }
    )
    if tasks is not None:
        missing = [t for t in tasks if t not in present and not (planned and any(p[0] == t for p in planned))]
        if missing:
            kind = kinds[-1]
            raise DatasetError(f"task {missing[0]!r} has no {kind} in {root} (it holds {present})")
    wanted = tasks if tasks is not None else present
    if tasks is None and info.get("complete") and planned is not None:
        wanted = sorted(set(present) | {t for t, _, _ in planned})  # a task whose files were all deleted
    out: list[tuple[str, int, int, dict | None]] = []
    skipped = 0
    for task in wanted:
        ranges = _present_ranges(root, task)
        if info.get("complete") and planned is not None:
            expected = [(s, e) for t, s, e in planned if t == task]
            extra = sorted(set(ranges) - set(expected))
            if extra:
                raise DatasetError(
                    f"{root}: shard {schema.shard_name(*extra[0])} of {task!r} is not part of this collection "
                    f"({collection}); it was written by another collection into the same directory"
                )
            ranges = expected
        for start, end in ranges:
            has_manifest = schema.manifest_path(root, task, start, end).exists()
            if has_manifest or (manifests and info.get("complete")):
                out.append((task, start, end, schema.verify_shard(root, task, start, end, kinds)))
            elif not manifests and _legacy_shard_ok(root, task, start, end, kinds):
                out.append((task, start, end, None))
            elif not manifests and info.get("complete") and planned is not None:
                path = schema.shard_path(root, "episodes", task, start, end)
                raise DatasetError(f"{path} is missing; {schema.REGENERATE}")
            else:
                skipped += 1  # an interrupted (or running) collection's unfinished shard
    if skipped:
        warnings.warn(
            f"{root}: {skipped} shard(s) are not complete (collection interrupted or still running); they are "
            "left out. Rerun the same `eril collect` command to finish the dataset",
            stacklevel=3,
        )
    return out


def _read_shard(root: Path, kind: str, task: str, start: int, end: int, manifest: dict | None, required) -> pa.Table:
    path = schema.shard_path(root, kind, task, start, end)
    table = schema.read_table(path, _SCHEMAS[kind], required)
    if manifest is not None and table.num_rows != manifest["files"][kind]["rows"]:
        raise DatasetError(f"{path} has {table.num_rows} rows, its manifest lists {manifest['files'][kind]['rows']}")
    if "episode" in table.column_names:
        episodes = table["episode"].to_numpy()
        if kind == "episodes" and sorted(episodes.tolist()) != list(range(start, end)):
            raise DatasetError(
                f"{path} holds episodes {sorted(set(episodes.tolist()))}, its name says {start}..{end - 1}; "
                f"{schema.REGENERATE}"
            )
        if len(episodes) and (episodes.min() < start or episodes.max() >= end):
            raise DatasetError(f"{path} holds episodes outside {start}..{end - 1}; {schema.REGENERATE}")
    if "task" in table.column_names and len(table) and set(table["task"].to_pylist()) != {task}:
        raise DatasetError(f"{path} holds rows of other tasks than {task!r}")
    return table


def _load(root: Path, kind: str, tasks: list[str] | None, required=None) -> tuple[pd.DataFrame, list[pa.Table]]:
    info = schema.read_info(root)
    base = root / kind
    if not base.is_dir():
        raise DatasetError(f"{base} does not exist: the dataset at {root} has no {kind} files")
    kinds = ("episodes",) if kind == "episodes" else ("episodes", kind)
    shards = complete_shards(root, info, tasks, kinds)
    if not shards:
        raise DatasetError(f"{root / kind} holds no complete shards; run `eril collect` first")
    tables = [_read_shard(root, kind, t, s, e, m, required) for t, s, e, m in shards]
    frame = pa.concat_tables(tables, promote_options="default").to_pandas()
    if tasks is not None:
        for t in tasks:
            if not (frame["task"] == t).any():
                raise DatasetError(f"task {t!r} has no rows in {root / kind}: the task is empty")
    return frame, tables


def _drop_stale_filter(root: Path, frame: pd.DataFrame, tables: list[pa.Table]) -> pd.DataFrame:
    """Keep ``atypical`` only where ``eril filter`` labelled every shard (filter.json present)."""
    if "atypical" not in frame.columns:
        return frame
    labelled = sum("atypical" in t.column_names for t in tables)
    if labelled == len(tables) and (root / "meta" / "filter.json").exists():
        return frame
    warnings.warn(
        f"{root}: the HDBSCAN 'atypical' flags are stale ({len(tables) - labelled} of {len(tables)} shards were "
        "collected after `eril filter`); they are ignored. Re-run `eril filter` on the dataset",
        stacklevel=3,
    )
    return frame.drop(columns=["atypical"])


def load_key_actions(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    """One row per key action (see :data:`eril.data.schema.KEY_ACTION_SCHEMA`)."""
    root = Path(root)
    frame, tables = _load(root, "data", tasks, REQUIRED_KEY_ACTION_COLUMNS)
    frame = _drop_stale_filter(root, frame, tables)
    if "counterfactual" not in frame.columns:  # datasets collected before counterfactual rows existed
        frame["counterfactual"] = False
    return frame.sort_values(["task", "episode", "k"], kind="stable").reset_index(drop=True)


def load_episodes(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    frame, _ = _load(Path(root), "episodes", tasks)
    duplicated = frame.duplicated(["task", "episode"])
    if duplicated.any():
        first = frame[duplicated].iloc[0]
        raise DatasetError(f"{root}: episode {first['episode']} of {first['task']!r} is stored twice")
    return frame.sort_values(["task", "episode"], kind="stable").reset_index(drop=True)


def load_images(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    return _load(Path(root), "images", tasks)[0]


def load_clouds(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    """The fused point cloud at the start of every expert key action (``eril collect --point-cloud N``)."""
    return _load(Path(root), "clouds", tasks)[0]


def load_recovery(root: str | Path, tasks: list[str] | None = None) -> pd.DataFrame:
    """The recovery rows (``eril collect --counterfactuals K --recovery``): states a perturbed key
    action reached and the expert's next key action from each (see eril.data.counterfactuals)."""
    required = [c for c in schema.RECOVERY_SCHEMA.names if c not in schema.RECOVERY_OPTIONAL_COLUMNS]
    frame = _load(Path(root), "recovery", tasks, required)[0]
    for column, default in schema.RECOVERY_OPTIONAL_COLUMNS.items():
        if column not in frame.columns:
            frame[column] = default
        elif default is not None:  # a shard without the column, concatenated with one that has it
            frame[column] = frame[column].fillna(default).astype(int)
    return frame.sort_values(["task", "episode", "k"], kind="stable").reset_index(drop=True)


def decode_png(data: bytes):
    """PNG bytes of the images table -> numpy array (RGB uint8 or depth in mm uint16)."""
    import io

    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)))
