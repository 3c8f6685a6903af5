"""The dataset on disk: the contract between collection and learning.

Layout (LeRobot-like; readable with ``pandas.read_parquet``)::

    DIR/meta/info.json                       schema version, features, counts, settings, command
    DIR/meta/filter.json                     HDBSCAN parameters and counts (after ``eril filter``)
    DIR/data/<task>/shard-<a>-<b>.parquet    one row per key action of episodes a .. b-1
    DIR/episodes/<task>/shard-<a>-<b>.parquet one row per episode a .. b-1
    DIR/images/<task>/shard-<a>-<b>.parquet  camera images at each keyframe (``--cameras``)
    DIR/plots/filter_<task>.png              kept and removed samples (after ``eril filter``)

A shard is complete when its episodes file exists: it is written last, atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from eril.errors import ErilError

SCHEMA_VERSION = "eril-dataset/1"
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
        ("action_work", pa.float64()),  # E_act(k) [J]
        ("arm_motion", pa.float64()),  # joint-space path length [rad]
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


class DatasetError(ErilError):
    """A dataset directory that cannot be read as it is: the message names the file and the problem."""


def shard_name(start: int, end: int) -> str:
    return f"shard-{start:05d}-{end:05d}.parquet"


def read_info(root: str | Path) -> dict:
    path = Path(root) / "meta" / "info.json"
    if not path.exists():
        raise DatasetError(f"{path} does not exist: {root} is not an eril dataset (make one with `eril collect`)")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path} is not valid JSON ({exc}); the dataset metadata is corrupt") from exc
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
