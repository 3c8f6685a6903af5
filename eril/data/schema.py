"""The dataset on disk: the contract between collection and learning.

Layout (LeRobot-like; readable with ``pandas.read_parquet``)::

    DIR/meta/info.json                       schema version, features, counts, settings, command
    DIR/meta/filter.json                     HDBSCAN parameters and counts (after ``eril filter``)
    DIR/data/<task>/shard-<a>-<b>.parquet    one row per key action of episodes a .. b-1
    DIR/episodes/<task>/shard-<a>-<b>.parquet one row per episode a .. b-1
    DIR/images/<task>/shard-<a>-<b>.parquet  camera images at each keyframe (``--cameras``)
    DIR/manifests/<task>/shard-<a>-<b>.json  the shard's manifest: episode range, rows and sha256 of each file
    DIR/plots/filter_<task>.png              kept and removed samples (after ``eril filter``)
    DIR/meta/collect.lock                    held (flock) by the one ``eril collect`` writing into DIR

A shard is complete when its manifest exists and every file it lists exists with the listed
sha256 and row count. Files are written atomically (temporary file + rename); the manifest
last. Loaders verify every shard against its manifest and refuse a missing or mismatching file
(:class:`DatasetError` naming it); ``eril collect`` regenerates such a shard when rerun. A
program that rewrites a shard file (``eril filter`` adds a column) writes it with
:func:`write_shard_table`, which updates the manifest. Datasets collected before manifests
(no ``shard_manifests`` in info.json) are read with their episodes file as the completion mark
and their row counts checked.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from eril import measures
from eril.errors import ErilError, read_json_object
from eril.resume import file_digest

SCHEMA_VERSION = "eril-dataset/1"
MANIFEST_VERSION = "eril-shard/1"
SHARD_KINDS = ("data", "episodes", "images", "clouds", "recovery")
STATE_DIM = 21  # 7 q, 7 qd, TCP xyz, TCP quaternion xyzw
ACTION_DIM = 9  # xyz, quaternion xyzw, gripper_open, ignore_collisions
PERTURBATION_DIM = 8  # position delta, rotation vector, gripper / ignore-collisions flag changes

STATE_NAMES = (
    [f"q{j}" for j in range(1, 8)]
    + [f"qd{j}" for j in range(1, 8)]
    + ["tcp_x", "tcp_y", "tcp_z", "tcp_qx", "tcp_qy", "tcp_qz", "tcp_qw"]
)
ACTION_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open", "ignore_collisions"]

KEY_ACTION_SCHEMA = pa.schema(
    [
        ("task", pa.string()),
        ("variation", pa.int32()),
        ("episode", pa.int32()),  # episode index within the task
        ("seed", pa.int64()),  # the episode's seed
        ("attempt_seed", pa.int64()),  # the seed of the demo attempt that is recorded
        ("k", pa.int32()),  # key-action index: the step-count feature
        ("waypoint", pa.string()),
        ("observation.state", pa.list_(pa.float64(), STATE_DIM)),  # s_k at the start of the key action
        ("observation.task_state", pa.list_(pa.float64())),  # the task's low-dim object state
        ("action", pa.list_(pa.float64(), ACTION_DIM)),  # a_k
        ("action_work", pa.float64()),  # E_act(k) [J], the paper's work proxy
        # Every other energy measure of the key action (eril.measures), one column each:
        # action_positive_work, action_friction_loss, ... [J]. Datasets collected before a measure
        # existed lack its column; the loaders accept them, --measure on them says to re-collect.
        *[(m.column, pa.float64()) for m in measures.MEASURES.values() if m.column != "action_work"],
        ("arm_motion", pa.float64()),  # joint-space path length [rad]
        # TCP path length beyond the straight segment from start to end [m] (eril.robot.panda.tcp_detour):
        # the filter's detour coordinate. Datasets collected before it lack it; the loaders accept them.
        ("tcp_detour", pa.float64()),
        ("n_steps", pa.int32()),  # physics steps that executed the key action
        ("collided", pa.bool_()),
        ("motion", pa.string()),  # linear / planned / ...
        ("episode_success", pa.bool_()),
        # Counterfactual rows (``eril collect --counterfactuals K``, see eril.data.counterfactuals):
        # actions executed from the restored state of key action k; behaviour cloning drops them.
        ("counterfactual", pa.bool_()),
        # [dx, dy, dz] m, rotation vector [rx, ry, rz] rad (world), flag changes: all 0 for demo rows.
        ("perturbation", pa.list_(pa.float64(), PERTURBATION_DIM)),
    ]
)

EPISODE_SCHEMA = pa.schema(
    [
        ("task", pa.string()),
        ("variation", pa.int32()),
        ("episode", pa.int32()),
        ("seed", pa.int64()),
        ("attempt_seed", pa.int64()),
        ("attempts", pa.int32()),
        ("success", pa.bool_()),
        ("n_key_actions", pa.int32()),
        ("trajectory_work", pa.float64()),  # E [J]
        ("n_steps", pa.int32()),
        ("n_keyframes_discovered", pa.int32()),  # keypoint_discovery on the per-tick frames
        ("wall_time", pa.float64()),  # s
        ("failure", pa.string()),
    ]
)

IMAGE_SCHEMA = pa.schema(
    [
        ("task", pa.string()),
        ("episode", pa.int32()),
        ("k", pa.int32()),
        ("camera", pa.string()),
        ("rgb_png", pa.binary()),  # 128 x 128 RGB, PNG
        ("depth_mm_png", pa.binary()),  # depth in mm as 16-bit PNG (0 = no return)
    ]
)


CLOUD_SCHEMA = pa.schema(
    [
        ("task", pa.string()),
        ("episode", pa.int32()),
        ("k", pa.int32()),
        ("n_points", pa.int32()),
        ("points", pa.binary()),  # eril.sim.point_cloud.encode_cloud: float16 xyz [m] + uint8 RGB
    ]
)


# Recovery rows (``eril collect --counterfactuals K --recovery``, eril.data.counterfactuals): the
# state after a perturbed execution of demo key action k - steps (and, for steps > 1, the
# expert's key actions after it) and the expert's key action k from there. Behaviour cloning
# may imitate them; they carry no work label (nothing executed them).
# Collected with --point-cloud N, each also holds the cloud fused in the state it reached (a
# visual policy's input there; the clouds table's is the demo's state); else those two are null.
RECOVERY_SCHEMA = pa.schema(
    [
        ("task", pa.string()),
        ("variation", pa.int32()),
        ("episode", pa.int32()),
        ("seed", pa.int64()),
        ("k", pa.int32()),
        ("waypoint", pa.string()),
        ("observation.state", pa.list_(pa.float64(), STATE_DIM)),
        ("observation.task_state", pa.list_(pa.float64())),
        ("action", pa.list_(pa.float64(), ACTION_DIM)),
        ("perturbation", pa.list_(pa.float64(), PERTURBATION_DIM)),  # of key action k - steps
        ("n_points", pa.int32()),
        ("points", pa.binary()),  # as the clouds table's
        ("steps", pa.int32()),  # key actions since the perturbed one (1: it was k - 1)
    ]
)
# Datasets collected before recovery rows held clouds or steps lack these columns: read as
# null clouds and 1 step.
RECOVERY_OPTIONAL_COLUMNS = {"n_points": None, "points": None, "steps": 1}


class DatasetError(ErilError):
    """A dataset directory that cannot be read as it is: the message names the file and the problem."""


def shard_name(start: int, end: int) -> str:
    return f"shard-{start:05d}-{end:05d}.parquet"


def shard_range(name: str) -> tuple[int, int] | None:
    """(start, end) of a shard file name (``shard-00010-00020.parquet`` / ``.json``), else None."""
    match = re.fullmatch(r"shard-(\d+)-(\d+)\.(parquet|json)", name)
    return (int(match[1]), int(match[2])) if match else None


def shard_path(root: str | Path, kind: str, task: str, start: int, end: int) -> Path:
    """Path of one shard file; ``kind`` in :data:`SHARD_KINDS`."""
    return Path(root) / kind / task / shard_name(start, end)


def manifest_path(root: str | Path, task: str, start: int, end: int) -> Path:
    return Path(root) / "manifests" / task / shard_name(start, end).replace(".parquet", ".json")


def write_bytes_atomic(data: bytes, path: Path) -> None:
    """Write ``path`` so that it is either absent/old or complete (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_table_atomic(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def _file_entry(root: Path, path: Path) -> dict:
    return {
        "path": path.relative_to(root).as_posix(),
        "sha256": file_digest(path),
        "rows": pq.ParquetFile(path).metadata.num_rows,
        "bytes": path.stat().st_size,
    }


def write_manifest(root: str | Path, task: str, start: int, end: int, kinds: list[str] | tuple[str, ...]) -> dict:
    """Write the manifest of a shard whose ``kinds`` files are written: this marks it complete."""
    root = Path(root)
    files = {}
    for kind in kinds:
        entry = _file_entry(root, shard_path(root, kind, task, start, end))
        entry["collected_sha256"] = entry["sha256"]  # kept when a later pass rewrites the file
        files[kind] = entry
    manifest = {"format_version": MANIFEST_VERSION, "task": task, "start": start, "end": end, "files": files}
    write_bytes_atomic(json.dumps(manifest, indent=1).encode(), manifest_path(root, task, start, end))
    return manifest


def read_manifest(root: str | Path, task: str, start: int, end: int) -> dict | None:
    """The shard's manifest, None if it has none; DatasetError if it is unreadable."""
    path = manifest_path(root, task, start, end)
    if not path.exists():
        return None
    manifest = read_json_object(path, DatasetError, "a shard manifest")
    if manifest.get("format_version") != MANIFEST_VERSION or not isinstance(manifest.get("files"), dict):
        raise DatasetError(
            f"{path} is not a shard manifest of this eril ({MANIFEST_VERSION}); delete it and rerun the same "
            "`eril collect` command to regenerate that shard"
        )
    if (manifest.get("task"), manifest.get("start"), manifest.get("end")) != (task, start, end):
        raise DatasetError(
            f"{path} describes another shard ({manifest.get('task')}, {manifest.get('start')}.."
            f"{manifest.get('end')}); delete it and rerun the same `eril collect` command"
        )
    return manifest


REGENERATE = (
    "rerun the same `eril collect` command: it regenerates every shard whose files are missing or do not "
    "match their manifest (then rerun `eril filter` if the dataset was filtered)"
)


def verify_shard(root: str | Path, task: str, start: int, end: int, kinds: list[str] | tuple[str, ...]) -> dict:
    """The shard's manifest, after checking that its ``kinds`` files exist with the listed sha256.

    Raises DatasetError naming the file: no manifest (an interrupted shard), a file missing, or
    a file whose checksum differs (truncated, corrupt, changed by hand).
    """
    root = Path(root)
    mpath = manifest_path(root, task, start, end)
    manifest = read_manifest(root, task, start, end)
    if manifest is None:
        raise DatasetError(f"{mpath} does not exist: shard {task} {start}..{end - 1} is incomplete; {REGENERATE}")
    for kind in kinds:
        entry = manifest["files"].get(kind)
        if entry is None:
            raise DatasetError(f"{mpath} lists no {kind} file for shard {task} {start}..{end - 1}; {REGENERATE}")
        path = root / entry["path"]
        if not path.is_file():
            raise DatasetError(f"{path} is missing (listed in {mpath}); {REGENERATE}")
        if file_digest(path) != entry["sha256"]:
            raise DatasetError(
                f"{path} is truncated or corrupt: its sha256 differs from the one in {mpath} "
                f"(or the file was changed by hand); {REGENERATE}"
            )
    return manifest


def write_shard_table(root: str | Path, path: Path, table: pa.Table) -> None:
    """Rewrite one shard file (e.g. ``eril filter`` adding a column) and update its manifest.

    Use this, not a plain write, for any file under data/, episodes/ or images/: the loaders
    refuse a file whose sha256 differs from its manifest's.
    """
    root = Path(root)
    write_table_atomic(table, path)
    kind, task = path.parent.parent.name, path.parent.name
    bounds = shard_range(path.name)
    manifest = read_manifest(root, task, *bounds) if bounds else None
    if manifest is None or kind not in manifest["files"]:
        return  # a dataset collected before manifests: nothing to update
    entry = manifest["files"][kind]
    entry.update({k: v for k, v in _file_entry(root, path).items() if k != "path"})
    write_bytes_atomic(json.dumps(manifest, indent=1).encode(), manifest_path(root, task, *bounds))


def read_info(root: str | Path) -> dict:
    path = Path(root) / "meta" / "info.json"
    if not path.exists():
        raise DatasetError(f"{path} does not exist: {root} is not an eril dataset (make one with `eril collect`)")
    info = read_json_object(path, DatasetError, "the dataset metadata")
    version = info.get("schema_version")
    if version != SCHEMA_VERSION:
        raise DatasetError(
            f"{path}: schema version {version!r}, this eril reads {SCHEMA_VERSION!r}; "
            "re-collect the dataset with this version of eril"
        )
    return info


def read_table(path: Path, schema: pa.Schema, required: list[str] | None = None) -> pa.Table:
    """Read one shard, with clear errors for truncated files and missing columns."""
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(
            f"{path} is truncated or corrupt ({exc}); delete it and rerun the same `eril collect` command "
            "to regenerate that shard"
        ) from exc
    names = set(table.column_names)
    missing = [c for c in (required or schema.names) if c not in names]
    if missing:
        raise DatasetError(f"{path} lacks the columns {missing}; it was not written by this eril schema")
    return table
