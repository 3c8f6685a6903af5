"""``eril export DATASET --format lerobot --out DIR``: a collected dataset in LeRobot's v3.0 format.

One LeRobot dataset per task, ``DIR/<task>/`` (a task's object state has its own size and
names, and a LeRobot feature has one shape), in the layout and names of ``LeRobotDataset``
v3.0 (``codebase_version`` "v3.0")::

    DIR/<task>/meta/info.json                          schema: features, fps, counts, paths
    DIR/<task>/meta/stats.json                         per feature: min, max, mean, std, count, q01..q99
    DIR/<task>/meta/tasks.parquet                      language task (index) -> task_index
    DIR/<task>/meta/episodes/chunk-000/file-000.parquet one row per episode: length, frame ranges,
                                                       file indices, per-episode stats, eril ids
    DIR/<task>/data/chunk-000/file-000.parquet         one row per frame
    DIR/<task>/videos/observation.images.<camera>/chunk-000/file-000.mp4   (datasets with --cameras)
    DIR/<task>/meta/eril_source.json                   where it came from: source dataset, fingerprint

eril's datasets are keyframe datasets: a *frame* here is one key action k of a successful
demo: ``observation.state`` = s_k (21), ``observation.environment_state`` = the task's object
state at k (names from the task), ``action`` = a_k (9), ``frame_index`` = k, and one
``energy.<measure>`` column per energy measure the dataset labels (J; :mod:`eril.measures`),
``next.done`` on the last key action, ``eril.atypical`` where ``eril filter`` ran. Key actions are not
evenly spaced in time: ``fps`` is 1, so ``timestamp`` = k s counts key actions, not seconds.
``task_index`` points at the variation's language instruction (RLBench's first description).
Failed demos and counterfactual rows are not exported (they are no demonstration).
Floats are stored as float32, LeRobot's convention. Camera frames (RGB, 128 x 128) become one
H.264 video per camera and data file, one frame per key action; depth images are not exported.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import eril
from eril import measures
from eril.data import schema
from eril.data.dataset import decode_png, load_episodes, load_images, load_key_actions
from eril.data.schema import DatasetError

CODEBASE_VERSION = "v3.0"
FPS = 1  # one frame per key action
CHUNKS_SIZE = 1000  # files per chunk directory (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
_ARROW = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}


class ExportError(DatasetError):
    """An export that cannot be written as asked (the output exists, an unknown format)."""


@dataclass(frozen=True)
class ExportConfig:
    dataset: str
    out: str
    format: str = "lerobot"
    tasks: list[str] | None = None  # default: every task in the dataset
    frames_per_file: int = 100_000  # frames of one data file (LeRobot's limit is 100 MB; eril's frames are small)


def _video_feature(size: int) -> dict:
    return {
        "dtype": "video",
        "shape": [size, size, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": size,
            "video.width": size,
            "video.codec": "h264",
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": FPS,
            "video.channels": 3,
            "has_audio": False,
        },
    }


def _features(task_state_names: list[str], measure_names: list[str], atypical: bool, cameras: dict) -> dict:
    features = {
        "observation.state": {"dtype": "float32", "shape": [schema.STATE_DIM], "names": list(schema.STATE_NAMES)},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": [len(task_state_names)],
            "names": list(task_state_names),
        },
        "action": {"dtype": "float32", "shape": [schema.ACTION_DIM], "names": list(schema.ACTION_NAMES)},
    }
    for name in measure_names:
        m = measures.get(name)
        features[f"energy.{name}"] = {"dtype": "float32", "shape": [1], "names": None, "unit": m.unit}
    features["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    if atypical:
        features["eril.atypical"] = {"dtype": "bool", "shape": [1], "names": None}
    for camera, size in cameras.items():
        features[f"observation.images.{camera}"] = _video_feature(size)
    return {**features, **DEFAULT_FEATURES}


def _stats(array: np.ndarray, axis: int | tuple[int, ...] = 0, keepdims: bool = False) -> dict[str, list]:
    """LeRobot's per-feature statistics (min, max, mean, std, count, quantiles) as JSON lists."""
    array = np.asarray(array, dtype=np.float64)
    out = {
        "min": np.min(array, axis=axis, keepdims=keepdims),
        "max": np.max(array, axis=axis, keepdims=keepdims),
        "mean": np.mean(array, axis=axis, keepdims=keepdims),
        "std": np.std(array, axis=axis, keepdims=keepdims),
        "count": np.array([array.shape[0]]),
    }
    for q in QUANTILES:
        out[f"q{round(100 * q):02d}"] = np.quantile(array, q, axis=axis, keepdims=keepdims)
    return {k: np.atleast_1d(v).tolist() for k, v in out.items()}


def _frame_table(rows: pd.DataFrame, features: dict) -> pa.Table:
    columns = {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        values = rows[key].to_numpy()
        if ft["shape"] == [1]:
            columns[key] = pa.array(values.astype(ft["dtype"]), type=_ARROW[ft["dtype"]])
        else:
            flat = np.stack(values).astype(np.float32).reshape(-1)
            columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=pa.float32()), ft["shape"][0])
    return pa.table(columns)


def _encode_video(frames: list[np.ndarray], path: Path) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    # yuv420p H.264 at 1 fps: frame i of the file at pts i s, as LeRobot's decoders seek it.
    writer = imageio.get_writer(
        path, fps=FPS, codec="libx264", pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error"
    )
    try:
        for frame in frames:
            writer.append_data(frame)
    finally:
        writer.close()


def _task_frames(root: Path, task: str, info: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The successful demos' own key actions of ``task`` with LeRobot's indices, and their episodes."""
    from eril.tasks.registry import task_class

    actions = load_key_actions(root, [task])
    episodes = load_episodes(root, [task])
    ok = episodes[episodes["success"].astype(bool)].sort_values("episode").reset_index(drop=True)
    if ok.empty:
        raise ExportError(f"task {task!r} in {root} has no successful demos to export")
    rows = actions[actions["episode_success"].astype(bool) & ~actions["counterfactual"].astype(bool)]
    rows = rows.sort_values(["episode", "k"]).reset_index(drop=True)
    renumber = {int(e): i for i, e in enumerate(ok["episode"])}
    rows["episode_index"] = rows["episode"].map(renumber).astype(np.int64)
    rows["frame_index"] = rows["k"].astype(np.int64)
    rows["index"] = np.arange(len(rows), dtype=np.int64)
    rows["timestamp"] = (rows["frame_index"] / FPS).astype(np.float32)
    lengths = rows.groupby("episode_index")["k"].transform("size")
    if (rows.groupby("episode_index")["k"].apply(lambda k: list(k) != list(range(len(k))))).any():
        raise ExportError(f"{root}: an episode of {task!r} has key actions missing (k not 0..n-1); re-collect it")
    rows["next.done"] = rows["frame_index"] == lengths - 1
    descriptions = {v: task_class(task)().describe(v) for v in sorted(set(ok["variation"]))}
    order = list(dict.fromkeys(descriptions[v] for v in ok["variation"]))  # first appearance
    task_index = {d: i for i, d in enumerate(order)}
    rows["task_index"] = rows["variation"].map(lambda v: task_index[descriptions[v]]).astype(np.int64)
    rows["task_description"] = rows["variation"].map(descriptions)
    rows["observation.environment_state"] = rows["observation.task_state"]
    for name in measures.names():
        if measures.get(name).column in rows.columns:
            rows[f"energy.{name}"] = rows[measures.get(name).column]
    if "atypical" in rows.columns:
        rows["eril.atypical"] = rows["atypical"].fillna(False).astype(bool)
    return rows, ok


def export_lerobot_task(root: Path, task: str, out: Path, info: dict, frames_per_file: int = 100_000) -> dict:
    """Write ``task`` of the eril dataset at ``root`` as a LeRobot v3.0 dataset in ``out``; returns its info."""
    rows, episodes = _task_frames(root, task, info)
    state_names = (info.get("tasks", {}).get(task) or {}).get("task_state_names")
    width = len(rows["observation.environment_state"].iloc[0])
    if not state_names or len(state_names) != width:
        state_names = [f"s{i}" for i in range(width)]
    labelled = [n for n in measures.names() if f"energy.{n}" in rows.columns and rows[f"energy.{n}"].notna().all()]
    cameras: dict[str, int] = {}
    images = None
    if (root / "images").is_dir() and info.get("collection", {}).get("cameras"):
        images = load_images(root, [task])
        images = images[images["episode"].isin(episodes["episode"])]
        for camera in info["collection"]["cameras"]:
            first = images[images["camera"] == camera]
            if len(first):
                cameras[camera] = int(decode_png(first.iloc[0]["rgb_png"]).shape[0])
    features = _features(state_names, labelled, "eril.atypical" in rows.columns, cameras)

    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    # Files: whole episodes, at most frames_per_file frames each (at least one episode).
    groups: list[list[int]] = [[]]
    count = 0
    for ep, n in rows.groupby("episode_index").size().items():
        if groups[-1] and count + n > frames_per_file:
            groups.append([])
            count = 0
        groups[-1].append(int(ep))
        count += int(n)
    episode_meta: list[dict] = []
    frames_by_camera: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
    for file_number, group in enumerate(groups):
        chunk, file_index = divmod(file_number, CHUNKS_SIZE)
        part = rows[rows["episode_index"].isin(group)]
        path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_frame_table(part, features), path, compression="snappy")
        video_time = {c: 0.0 for c in cameras}
        file_frames: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
        for ep in group:
            ep_rows = part[part["episode_index"] == ep]
            source = episodes.iloc[ep]
            meta = {
                "episode_index": ep,
                "tasks": [ep_rows["task_description"].iloc[0]],
                "length": len(ep_rows),
                "data/chunk_index": chunk,
                "data/file_index": file_index,
                "dataset_from_index": int(ep_rows["index"].iloc[0]),
                "dataset_to_index": int(ep_rows["index"].iloc[-1]) + 1,
            }
            for camera in cameras:
                shots = images[(images["episode"] == source["episode"]) & (images["camera"] == camera)]
                by_k = {int(k): png for k, png in zip(shots["k"], shots["rgb_png"], strict=True)}
                missing = [k for k in ep_rows["frame_index"] if int(k) not in by_k]
                if missing:
                    raise ExportError(
                        f"{root}: episode {source['episode']} of {task} has no {camera} image at k = {missing}"
                    )
                frames = [decode_png(by_k[int(k)]) for k in ep_rows["frame_index"]]
                file_frames[camera].extend(frames)
                frames_by_camera[camera].extend(frames)
                key = f"observation.images.{camera}"
                meta[f"videos/{key}/chunk_index"] = chunk
                meta[f"videos/{key}/file_index"] = file_index
                meta[f"videos/{key}/from_timestamp"] = video_time[camera]
                video_time[camera] += len(frames) / FPS
                meta[f"videos/{key}/to_timestamp"] = video_time[camera]
            for key, ft in features.items():
                if ft["dtype"] != "video":
                    for stat, value in _feature_stats(ep_rows, key, ft).items():
                        meta[f"stats/{key}/{stat}"] = value
            meta["meta/episodes/chunk_index"] = 0
            meta["meta/episodes/file_index"] = 0
            meta.update(
                {
                    "eril/episode": int(source["episode"]),
                    "eril/seed": int(source["seed"]),
                    "eril/variation": int(source["variation"]),
                    "eril/trajectory_work_J": float(source["trajectory_work"]),
                }
            )
            episode_meta.append(meta)
        for camera, frames in file_frames.items():
            key = f"observation.images.{camera}"
            _encode_video(frames, tmp / VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file_index))
    episodes_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_meta), episodes_path, compression="snappy")
    order = rows.drop_duplicates("task_index").sort_values("task_index")
    tasks = pd.DataFrame({"task_index": order["task_index"].to_numpy()}, index=order["task_description"].to_numpy())
    tasks.to_parquet(tmp / "meta" / "tasks.parquet")
    stats = {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            # LeRobot's image statistics: per channel over all frames, scaled to [0, 1], shape (3, 1, 1).
            frames = frames_by_camera[key.removeprefix("observation.images.")]
            pixels = np.stack(frames).transpose(0, 3, 1, 2) / 255.0
            per_channel = _stats(pixels, axis=(0, 2, 3), keepdims=True)
            stats[key] = {k: v if k == "count" else v[0] for k, v in per_channel.items()}  # (1, 3, 1, 1) -> (3, 1, 1)
        else:
            stats[key] = _feature_stats(rows, key, ft)
    n_episodes, n_frames = len(episodes), len(rows)
    lerobot_info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "franka_panda",
        "total_episodes": n_episodes,
        "total_frames": n_frames,
        "total_tasks": int(rows["task_index"].nunique()),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {"train": f"0:{n_episodes}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if cameras else None,
        "features": features,
    }
    (tmp / "meta" / "info.json").write_text(json.dumps(lerobot_info, indent=4))
    (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    from eril.resume import dataset_fingerprint

    source = {
        "eril_version": eril.__version__,
        "source_dataset": str(root),
        "source_fingerprint": dataset_fingerprint(root, [task]),
        "task": task,
        "frame": "one key action of a successful demo; timestamp = key-action index k (fps 1), not seconds",
        "eril_episode_of_episode_index": [int(e) for e in episodes["episode"]],
        "measures": {n: (info.get("measures") or {}).get(n, {}) for n in labelled},
    }
    (tmp / "meta" / "eril_source.json").write_text(json.dumps(source, indent=2))
    tmp.rename(out)  # complete, or absent
    return lerobot_info


def _feature_stats(rows: pd.DataFrame, key: str, ft: dict) -> dict[str, list]:
    """Statistics of a feature as stored (float32 values, so they describe the exported data)."""
    values = rows[key].to_numpy()
    array = np.stack(values) if ft["shape"] != [1] else values[:, None]
    return _stats(array.astype(ft["dtype"]).astype(np.float64))


def export_dataset(config: ExportConfig) -> dict[str, dict]:
    """Export the dataset (each task into ``out/<task>``); returns each task's LeRobot info.json.

    Refuses (ExportError) an unknown format or an ``out/<task>`` that exists, before writing.
    """
    if config.format != "lerobot":
        raise ExportError(f"unknown export format {config.format!r}; the formats are: lerobot")
    if config.frames_per_file < 1:
        raise ExportError(f"frames_per_file must be at least 1, got {config.frames_per_file}")
    root = Path(config.dataset)
    info = schema.read_info(root)
    tasks = config.tasks or sorted(load_episodes(root)["task"].unique())
    out = Path(config.out)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out} is a file, not a directory")
    taken = [t for t in tasks if (out / t).exists()]
    if taken:
        raise ExportError(f"{out / taken[0]} exists: export into another --out, or delete it first")
    out.mkdir(parents=True, exist_ok=True)
    return {task: export_lerobot_task(root, task, out / task, info, config.frames_per_file) for task in tasks}
