"""``eril collect``: scripted demos of the tasks, labelled with their measured work, on disk.

Episodes are independent and seeded by (collection seed, task, episode index), so any number
of worker processes, here or on a Ray cluster (:mod:`eril.parallel`, ``--backend ray``), writes
the same dataset: workers collect shards, this process writes them. Work is split into shards of ``shard_size``
episodes of one task; a worker writes a shard's files atomically (temporary file + rename),
then its manifest (episode range, row counts, sha256 of each file), and a shard is complete
when its manifest and files agree (:func:`eril.data.schema.verify_shard`). Running the same
command again after an interruption (or after deleting a damaged file) skips complete shards
and redoes the rest: nothing is lost and nothing is written twice.

One collector at a time: ``collect`` holds an exclusive ``flock`` on ``DIR/meta/collect.lock``
while it writes (released by the OS if the process dies, so a killed collection resumes);
a second collector into the same directory is refused. Settings are validated before anything
is written, and a rerun with nothing to do writes nothing (a complete read-only dataset is fine).
New shards added to a filtered dataset make the HDBSCAN flags stale: ``meta/filter.json`` is
removed, so that ``eril filter`` (and ``eril reproduce``) runs again.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
from tqdm import tqdm

import eril
from eril import measures
from eril.data import schema
from eril.data.counterfactuals import SnapshotRecorder, counterfactual_rows
from eril.data.keyframes import keypoint_discovery, tick_frames
from eril.data.schema import DatasetError
from eril.parallel import ParallelConfig, die_with_parent, run_units
from eril.robot import panda
from eril.sim.point_cloud import CLOUD_CAMERAS, CLOUD_LAYOUT, encode_cloud, fuse_point_cloud
from eril.tasks.demo import DemoRecord, DemoRunner
from eril.tasks.registry import task_class


@dataclass
class CollectConfig:
    tasks: list[str]
    demos: int  # episodes per task
    out: str
    workers: int = 1
    seed: int = 0
    backend: str = "local"  # where shards run (eril.parallel): a local process pool, or "ray"
    address: str | None = None  # ray: the cluster's address; None: a local Ray instance with `workers` CPUs
    cameras: list[str] = field(default_factory=list)
    # Points of the fused cloud of RLBench's four cameras stored at each keyframe (0: none), the
    # input of the visual policy (eril.sim.point_cloud).
    point_cloud: int = 0
    shard_size: int = 10
    max_attempts: int = 10
    counterfactuals: int = 0  # perturbed actions executed from each key action's state (eril.data.counterfactuals)
    # Also store, after each flag-keeping perturbed execution, the expert's next key action from
    # the state it reached (recovery rows, eril.data.counterfactuals): noise injection for
    # behaviour cloning at no extra simulation. Needs counterfactuals. With point_cloud, each row
    # also holds the cloud fused in the state it reached (one more render of the cloud cameras).
    recovery: bool = False
    # Recovery rows for this many key actions after the perturbed one: the expert's key actions
    # are executed from the state it reached, and each next one labelled (1: the next only; 2: a
    # grasp that is off is also seen at the key action after the lift). Each step past the first
    # costs one more execution per recovery row.
    recovery_steps: int = 1
    # Constants of the energy measures, {measure: {field: values}} (eril.measures), e.g. the
    # assumed motor constants of copper_loss; empty: the documented defaults.
    measure_params: dict = field(default_factory=dict)

    def validate(self) -> None:
        """Refuse settings that cannot make a dataset, before anything is written (DatasetError)."""
        from eril.sim.scene import CAMERA_NAMES

        if not self.tasks:
            raise DatasetError("no tasks to collect: give --tasks all or comma-separated task names")
        for task in self.tasks:
            task_class(task)  # unknown names fail here, with the valid ones listed
        if len(set(self.tasks)) != len(self.tasks):
            raise DatasetError(f"--tasks names a task twice: {self.tasks}")
        for name, value in (("demos", self.demos), ("shard-size", self.shard_size), ("workers", self.workers)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise DatasetError(f"--{name} must be an integer of at least 1, got {value!r}")
        if self.max_attempts < 1:
            raise DatasetError(f"max_attempts must be at least 1, got {self.max_attempts}")
        unknown = [c for c in self.cameras if c not in CAMERA_NAMES]
        if unknown:
            raise DatasetError(f"unknown cameras {unknown}; available: {', '.join(CAMERA_NAMES)}")
        if len(set(self.cameras)) != len(self.cameras):
            raise DatasetError(f"--cameras names a camera twice: {self.cameras}")
        if isinstance(self.point_cloud, bool) or not isinstance(self.point_cloud, int) or self.point_cloud < 0:
            raise DatasetError(f"--point-cloud must be a number of points (0: none), got {self.point_cloud!r}")
        if self.recovery and not self.counterfactuals:
            raise DatasetError("--recovery labels the states that perturbed executions reach: give --counterfactuals K")
        if isinstance(self.recovery_steps, bool) or not isinstance(self.recovery_steps, int) or self.recovery_steps < 1:
            raise DatasetError(f"--recovery-steps must be an integer of at least 1, got {self.recovery_steps!r}")
        if self.recovery_steps > 1 and not self.recovery:
            raise DatasetError("--recovery-steps sets how far recovery rows reach: give --recovery too")
        measures.parse_params(self.measure_params)
        self.parallel()

    def parallel(self) -> ParallelConfig:
        """Where the shards run (ConfigError for an unknown backend, or Ray not installed)."""
        return ParallelConfig(self.backend, self.workers, self.address)

    def settings(self) -> dict:
        """What must match for a resumed collection to be the same collection."""
        out = {k: v for k, v in asdict(self).items() if k not in ("out", "workers", "backend", "address")}
        if not self.counterfactuals:  # a collection without them is what collections were before the option
            del out["counterfactuals"]
        if not self.point_cloud:  # a collection without clouds is what collections were before the option
            del out["point_cloud"]
        else:
            out["cloud_layout"] = CLOUD_LAYOUT  # which points the clouds keep (eril.sim.point_cloud)
        if not self.recovery:  # likewise
            del out["recovery"]
        if self.recovery_steps == 1:  # one step: what recovery rows were before the option
            del out["recovery_steps"]
        if not self.measure_params:  # the default constants: what collections were before the option
            del out["measure_params"]
        return out


# Recorded in info.json: how episode seeds are derived. A dataset whose seeds came from the
# task's index in TASK_NAMES (before) cannot be resumed by this eril without mixing the schemes.
EPISODE_SEEDS = "sha256(task name)"


def task_key(task: str) -> int:
    """A stable integer from the task's name (sha256): adding or reordering tasks reseeds none."""
    return int.from_bytes(hashlib.sha256(task.encode()).digest()[:8], "little")


def episode_seed(seed: int, task: str, episode: int) -> int:
    """Seed of one collection episode, from (collection seed, task name, episode index)."""
    return int(np.random.SeedSequence([seed, task_key(task), episode]).generate_state(1)[0])


def episode_variation(task: str, episode: int) -> int:
    """Variations in turn, so that every variation is covered (RLBench mixes all variations)."""
    return episode % task_class(task).num_variations


def plan_shards(config: CollectConfig) -> list[tuple[str, int, int]]:
    return [
        (task, start, min(start + config.shard_size, config.demos))
        for task in config.tasks
        for start in range(0, config.demos, config.shard_size)
    ]


def shard_kinds(config: CollectConfig) -> tuple[str, ...]:
    kinds = ["data"] + (["images"] if config.cameras else []) + (["clouds"] if config.point_cloud else [])
    return (*kinds, *(["recovery"] if config.recovery else []), "episodes")


def shard_done(root: Path, task: str, start: int, end: int, kinds: tuple[str, ...] = ("data", "episodes")) -> bool:
    """Whether the shard is complete: its manifest exists and its ``kinds`` files match it.

    A shard with a missing, truncated or corrupt file is not done, and is regenerated.
    Datasets collected before manifests: done when the episodes file and ``kinds`` files exist.
    """
    try:
        if schema.manifest_path(root, task, start, end).exists():
            schema.verify_shard(root, task, start, end, kinds)
            return True
    except DatasetError:
        return False
    if (root / "meta" / "info.json").exists():
        try:
            legacy = schema.read_info(root).get("shard_manifests") != schema.MANIFEST_VERSION
        except DatasetError:
            return False
        if legacy:
            return all(schema.shard_path(root, k, task, start, end).is_file() for k in kinds)
    return False


_write_atomic = schema.write_table_atomic


def _png(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _episode_rows(
    record: DemoRecord, episode: int, seed: int, measure_params: dict | None = None
) -> tuple[dict, dict, int]:
    """Key-action rows (every energy measure labelled from each action's trace) and the episode row.

    ``measure_params``: constants of the measures, as :func:`eril.measures.parse_params` returns."""
    rows: dict[str, list] = {name: [] for name in schema.KEY_ACTION_SCHEMA.names}
    for ka in record.key_actions:
        r = ka.result
        for name, value in measures.label(r.trace, measure_params).items():
            rows[name].append(value)
        rows["task"].append(record.task)
        rows["variation"].append(record.variation)
        rows["episode"].append(episode)
        rows["seed"].append(seed)
        rows["attempt_seed"].append(record.attempt_seed)
        rows["k"].append(ka.k)
        rows["waypoint"].append(ka.waypoint)
        rows["observation.state"].append(ka.robot_state.tolist())
        rows["observation.task_state"].append(ka.task_state.tolist())
        rows["action"].append(ka.action.tolist())
        rows["arm_motion"].append(r.joint_path_length)
        rows["tcp_detour"].append(panda.tcp_detour(r.trace.q))
        rows["n_steps"].append(r.n_steps)
        rows["collided"].append(r.collided)
        rows["motion"].append(r.motion)
        rows["episode_success"].append(record.success)
        rows["counterfactual"].append(False)
        rows["perturbation"].append([0.0] * schema.PERTURBATION_DIM)
    n_keyframes = 0
    if record.key_actions:
        first = record.key_actions[0]
        qd, grip = tick_frames(
            np.concatenate([ka.result.trace.qd for ka in record.key_actions]),
            np.concatenate([ka.result.trace.fingers for ka in record.key_actions]),
            first.robot_state[7:14],
            np.full(2, 0.04),  # demos start with the gripper open
        )
        n_keyframes = len(keypoint_discovery(qd, grip))
    episode_row = {
        "task": record.task,
        "variation": record.variation,
        "episode": episode,
        "seed": seed,
        "attempt_seed": record.attempt_seed,
        "attempts": record.attempts,
        "success": record.success,
        "n_key_actions": len(record.key_actions),
        "trajectory_work": record.work,
        "n_steps": record.n_steps,
        "n_keyframes_discovered": n_keyframes,
        "wall_time": record.wall_time,
        "failure": record.failure or "",
    }
    return rows, episode_row, record.n_steps


_RUNNERS: dict[str, DemoRunner] = {}


@dataclass
class Shard:
    """One collected shard, ready to be written: its tables by kind (data, images, episodes)."""

    task: str
    start: int
    end: int
    tables: dict[str, pa.Table]
    successes: int
    steps: int  # physics steps


def collect_shard(job: tuple[CollectConfig, str, int, int]) -> Shard:
    """Run the episodes of one shard (a work unit: any process, any machine); nothing is written."""
    config, task, start, end = job
    params = measures.parse_params(config.measure_params)
    runner = _RUNNERS.get(task)
    if runner is None:
        runner = _RUNNERS[task] = DemoRunner(task)
    rig = None
    if config.cameras or config.point_cloud:
        from eril.sim.cameras import CameraRig

        rig = CameraRig(runner.sim.model)
    columns: dict[str, list] = {name: [] for name in schema.KEY_ACTION_SCHEMA.names}
    episodes: dict[str, list] = {name: [] for name in schema.EPISODE_SCHEMA.names}
    images: dict[str, list] = {name: [] for name in schema.IMAGE_SCHEMA.names}
    clouds: dict[str, list] = {name: [] for name in schema.CLOUD_SCHEMA.names}
    recovery: dict[str, list] | None = {name: [] for name in schema.RECOVERY_SCHEMA.names} if config.recovery else None
    successes, steps = 0, 0
    try:
        for episode in range(start, end):
            seed = episode_seed(config.seed, task, episode)
            shots: list[tuple[int, str, bytes, bytes]] = []
            fused: list[tuple[int, bytes]] = []

            def snap(k: int, shots: list = shots, fused: list = fused) -> None:
                frames = {}
                for cam in dict.fromkeys([*config.cameras, *(CLOUD_CAMERAS if config.point_cloud else ())]):
                    frames[cam] = rig.render(runner.sim.data, cam)
                for cam in config.cameras:
                    frame = frames[cam]
                    depth_mm = np.nan_to_num(frame.depth * 1000.0, posinf=0.0).clip(0, 65535).astype(np.uint16)
                    shots.append((k, cam, _png(frame.rgb), _png(depth_mm)))
                if config.point_cloud:
                    cloud = fuse_point_cloud([frames[c] for c in CLOUD_CAMERAS], config.point_cloud)
                    fused.append((k, encode_cloud(cloud)))

            def new_attempt(_a, shots: list = shots, fused: list = fused) -> None:
                shots.clear()
                fused.clear()

            def cloud_now() -> tuple[int, bytes]:  # in the state a perturbed execution reached
                frames = [rig.render(runner.sim.data, cam) for cam in CLOUD_CAMERAS]
                return config.point_cloud, encode_cloud(fuse_point_cloud(frames, config.point_cloud))

            on_attempt, before_action = new_attempt, (snap if rig is not None else None)
            recorder = None
            if config.counterfactuals:
                recorder = SnapshotRecorder(runner, before_action, on_attempt)
                on_attempt, before_action = recorder.on_attempt, recorder.before_action
            record = runner.run(
                episode_variation(task, episode),
                seed,
                max_attempts=config.max_attempts,
                on_attempt=on_attempt,
                before_action=before_action,
            )
            rows, episode_row, n = _episode_rows(record, episode, seed, params)
            if recorder is not None:
                extra = counterfactual_rows(
                    runner,
                    record,
                    recorder.snapshots,
                    config.counterfactuals,
                    episode,
                    seed,
                    measure_params=params,
                    recovery=recovery if record.success else None,  # only where the expert's labels are good
                    recovery_cloud=cloud_now if config.point_cloud else None,
                    recovery_steps=config.recovery_steps,
                )
                for name, values in extra.items():
                    rows[name].extend(values)
            for name, values in rows.items():
                columns[name].extend(values)
            for name, value in episode_row.items():
                episodes[name].append(value)
            for k, cam, rgb, depth in shots:
                for name, value in zip(images, (task, episode, k, cam, rgb, depth), strict=True):
                    images[name].append(value)
            for k, points in fused:
                for name, value in zip(clouds, (task, episode, k, config.point_cloud, points), strict=True):
                    clouds[name].append(value)
            successes += int(record.success)
            steps += n
    finally:
        if rig is not None:
            rig.close()
    tables = {"data": pa.Table.from_pydict(columns, schema=schema.KEY_ACTION_SCHEMA)}
    if config.cameras:
        tables["images"] = pa.Table.from_pydict(images, schema=schema.IMAGE_SCHEMA)
    if config.point_cloud:
        tables["clouds"] = pa.Table.from_pydict(clouds, schema=schema.CLOUD_SCHEMA)
    if recovery is not None:
        tables["recovery"] = pa.Table.from_pydict(recovery, schema=schema.RECOVERY_SCHEMA)
    tables["episodes"] = pa.Table.from_pydict(episodes, schema=schema.EPISODE_SCHEMA)
    return Shard(task, start, end, tables, successes, steps)


def write_shard(root: Path, shard: Shard) -> None:
    """Write a collected shard's files atomically, then its manifest (which marks it complete)."""
    name = schema.shard_name(shard.start, shard.end)
    for kind, table in shard.tables.items():  # data, images, episodes: the episodes file last
        _write_atomic(table, root / kind / shard.task / name)
    # Last: the manifest (rows and sha256 of the files above) marks the shard complete.
    schema.write_manifest(root, shard.task, shard.start, shard.end, tuple(shard.tables))


def run_shard(job: tuple[CollectConfig, str, int, int]) -> tuple[str, int, int, int, int]:
    """Run and write one shard; returns (task, start, end, successes, physics steps)."""
    shard = collect_shard(job)
    write_shard(Path(job[0].out), shard)
    return shard.task, shard.start, shard.end, shard.successes, shard.steps


def _describe_shard(job: tuple[CollectConfig, str, int, int]) -> str:
    return f"{job[1]} episodes {job[2]}..{job[3] - 1}"


def _info(config: CollectConfig, command: str) -> dict:
    from eril.sim.executor import SimConfig
    from eril.sim.scene import TIMESTEP

    return {
        "schema_version": schema.SCHEMA_VERSION,
        "codebase_version": eril.__version__,
        "robot": "franka_panda (eril MjSpec model, Gaz et al. 2019 inertials)",
        "command": command,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "python": platform.python_version(),
        "collection": config.settings(),
        "simulator": {
            "engine": "mujoco",
            "timestep_s": TIMESTEP,
            "control_tick_s": 0.05,
            "execution": asdict(SimConfig()),
        },
        "tasks": {
            t: {"num_variations": task_class(t).num_variations, "task_state_names": task_class(t)().low_dim_names()}
            for t in config.tasks
        },
        "features": {
            "observation.state": {"dtype": "float64", "shape": [schema.STATE_DIM], "names": schema.STATE_NAMES},
            "observation.task_state": {"dtype": "float64", "shape": ["task-specific"]},
            "action": {"dtype": "float64", "shape": [schema.ACTION_DIM], "names": schema.ACTION_NAMES},
            **{
                m["column"]: {"dtype": "float64", "shape": [1], "unit": m["unit"], "description": m["description"]}
                for m in measures.describe().values()
            },
            "arm_motion": {"dtype": "float64", "shape": [1], "unit": "rad"},
            "tcp_detour": {"dtype": "float64", "shape": [1], "unit": "m"},
            "k": {"dtype": "int32", "shape": [1], "description": "key-action index (step-count feature)"},
        },
        # The energy measures labelled (one column each) and the constants they were labelled with.
        "measures": measures.describe(measures.parse_params(config.measure_params)),
        "shard_manifests": schema.MANIFEST_VERSION,
        "episode_seeds": EPISODE_SEEDS,
        "complete": False,
    }


def _lock(root: Path) -> int:
    """Take the dataset's collection lock (exclusive flock); returns its file descriptor.

    flock, not a lock file that exists or not: the OS releases it when the holder dies, so a
    collection killed by SIGKILL resumes without anyone deleting a stale lock.
    """
    path = root / "meta" / "collect.lock"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise DatasetError(f"cannot write into {root} ({exc.strerror or exc}): choose a writable --out") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise DatasetError(
            f"another `eril collect` ({holder}) is writing into {root}; two collectors into one --out would "
            "write episodes twice: wait for it to finish (then rerun to check), or collect into another --out"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {platform.node()}, since {time.strftime('%Y-%m-%dT%H:%M:%S%z')}".encode(), 0)
    return fd


def _unlock(fd: int) -> None:
    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)


def _check_settings(root: Path, info: dict, config: CollectConfig) -> None:
    if info.get("collection") != config.settings():
        raise DatasetError(
            f"{root} holds a collection made with other settings ({info.get('collection')}); "
            f"rerun with the same settings to resume it, or choose another --out"
        )


def _pending(root: Path, config: CollectConfig) -> list[tuple[str, int, int]]:
    kinds = shard_kinds(config)
    return [s for s in plan_shards(config) if not shard_done(root, *s, kinds=kinds)]


def _worker_init() -> None:
    """Pool workers die with the collector (Linux): none goes on writing after a kill -9."""
    die_with_parent()


def _write_info(info_path: Path, info: dict) -> None:
    schema.write_bytes_atomic(json.dumps(info, indent=2).encode(), info_path)


def collect(config: CollectConfig, command: str = "") -> dict:
    """Collect (or resume collecting) a dataset; returns the final counts.

    Raises DatasetError for invalid settings (before writing anything), an ``--out`` that is
    not a writable directory, a directory holding another collection, or another collector
    writing into it.
    """
    config.validate()
    if config.counterfactuals < 0:
        raise DatasetError(f"--counterfactuals must be 0 or more, got {config.counterfactuals}")
    root = Path(config.out)
    if root.exists() and not root.is_dir():
        raise DatasetError(f"--out {root} is a file, not a directory: choose a directory for the dataset")
    info_path = root / "meta" / "info.json"
    shards = plan_shards(config)
    total_eps = sum(e - s for _, s, e in shards)
    if info_path.exists():
        info = schema.read_info(root)
        _check_settings(root, info, config)
        if info.get("complete") and not _pending(root, config):
            # Nothing to do: read only (no lock, no rewrite), so a read-only dataset can be rerun.
            return _summary(root, info_path, info, total_eps, 0, 0, 0.0)
    fd = _lock(root)
    try:
        if info_path.exists():  # re-read under the lock: another collector may have written it
            info = schema.read_info(root)
            _check_settings(root, info, config)
        else:
            info = _info(config, command or " ".join(sys.argv))
            _write_info(info_path, info)
        pending = _pending(root, config)
        if pending and info.get("episode_seeds") != EPISODE_SEEDS:
            raise DatasetError(
                f"{root} was collected by an older eril (episode seeds from the task's list index, an earlier "
                "robot model); resuming it would mix two kinds of episodes: collect into a new --out"
            )
        filter_json = root / "meta" / "filter.json"
        stale_filter = bool(pending) and filter_json.exists()
        if stale_filter:
            filter_json.unlink()  # new shards have no HDBSCAN flags: the filter must run again
        if pending and info.get("complete"):
            info["complete"] = False  # files were missing or damaged: regenerating them
            _write_info(info_path, info)
        done_eps = total_eps - sum(e - s for _, s, e in pending)
        # Longest tasks' shards first, so that the last shard left to a worker is a short one.
        pending = sorted(pending, key=lambda s: -task_class(s[0]).rlbench_keyframes * (s[2] - s[1]))
        jobs = [(config, *s) for s in pending]
        start_time = time.perf_counter()
        steps = 0
        parallel = config.parallel()
        with tqdm(total=total_eps, initial=done_eps, unit="episode", desc="collect", dynamic_ncols=True) as bar:
            # Workers collect; this process writes (a Ray worker may be on another machine).
            for shard in run_units(collect_shard, jobs, parallel, _worker_init, _describe_shard):
                write_shard(root, shard)
                steps += shard.steps
                bar.update(shard.end - shard.start)
                bar.set_postfix(task=shard.task)
        summary = _summary(
            root, info_path, info, total_eps, total_eps - done_eps, steps, time.perf_counter() - start_time
        )
        summary["filter_invalidated"] = stale_filter
        return summary
    finally:
        _unlock(fd)


def _summary(root: Path, info_path: Path, info: dict, total: int, new: int, steps: int, elapsed: float) -> dict:
    """Verify the whole dataset by loading it; record its counts in info.json if they changed."""
    from eril.data.dataset import load_episodes

    episodes = load_episodes(root)
    if len(episodes) != total:
        raise DatasetError(f"{root} holds {len(episodes)} episodes after collection, {total} were planned")
    counts = {
        "episodes": int(len(episodes)),
        "successful_episodes": int(episodes["success"].sum()),
        "key_actions": int(episodes["n_key_actions"].sum()),
    }
    if not info.get("complete") or info.get("counts") != counts:
        info["complete"] = True
        info["counts"] = counts
        _write_info(info_path, info)
    return {
        "episodes": len(episodes),
        "new_episodes": new,
        "physics_steps": steps,
        "wall_s": elapsed,
        "success": float(episodes["success"].mean()),
        "filter_invalidated": False,
    }
