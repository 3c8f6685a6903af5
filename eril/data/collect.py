"""``eril collect``: scripted demos of the tasks, labelled with their measured work, on disk.

Episodes are independent and seeded by (collection seed, task, episode index), so any number
of worker processes writes the same dataset. Work is split into shards of ``shard_size``
episodes of one task; a worker writes a shard's files atomically (temporary file + rename),
the episodes file last, and a shard whose episodes file exists is complete. Running the same
command again after an interruption skips complete shards and redoes the rest: nothing is
lost and nothing is written twice.
"""

from __future__ import annotations

import io
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

import eril
from eril.data import schema
from eril.data.counterfactuals import SnapshotRecorder, counterfactual_rows
from eril.data.keyframes import keypoint_discovery, tick_frames
from eril.data.schema import DatasetError
from eril.tasks.demo import DemoRecord, DemoRunner
from eril.tasks.registry import TASK_NAMES, task_class


@dataclass
class CollectConfig:
    tasks: list[str]
    demos: int  # episodes per task
    out: str
    workers: int = 1
    seed: int = 0
    cameras: list[str] = field(default_factory=list)
    shard_size: int = 10
    max_attempts: int = 10
    counterfactuals: int = 0  # perturbed actions executed from each key action's state (eril.data.counterfactuals)

    def settings(self) -> dict:
        """What must match for a resumed collection to be the same collection."""
        out = {k: v for k, v in asdict(self).items() if k not in ("out", "workers")}
        if not self.counterfactuals:  # a collection without them is what collections were before the option
            del out["counterfactuals"]
        return out


def episode_seed(seed: int, task: str, episode: int) -> int:
    return int(np.random.SeedSequence([seed, TASK_NAMES.index(task), episode]).generate_state(1)[0])


def episode_variation(task: str, episode: int) -> int:
    """Variations in turn, so that every variation is covered (RLBench mixes all variations)."""
    return episode % task_class(task).num_variations


def plan_shards(config: CollectConfig) -> list[tuple[str, int, int]]:
    return [
        (task, start, min(start + config.shard_size, config.demos))
        for task in config.tasks
        for start in range(0, config.demos, config.shard_size)
    ]


def shard_done(root: Path, task: str, start: int, end: int) -> bool:
    return (root / "episodes" / task / schema.shard_name(start, end)).exists()


def _write_atomic(table: pa.Table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def _png(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _episode_rows(record: DemoRecord, episode: int, seed: int) -> tuple[dict, dict, int]:
    rows: dict[str, list] = {name: [] for name in schema.KEY_ACTION_SCHEMA.names}
    for ka in record.key_actions:
        r = ka.result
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
        rows["action_work"].append(r.work)
        rows["arm_motion"].append(r.joint_path_length)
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


def run_shard(job: tuple[CollectConfig, str, int, int]) -> tuple[str, int, int, int, int]:
    """Run and write one shard; returns (task, start, end, successes, physics steps)."""
    config, task, start, end = job
    root = Path(config.out)
    runner = _RUNNERS.get(task)
    if runner is None:
        runner = _RUNNERS[task] = DemoRunner(task)
    rig = None
    if config.cameras:
        from eril.sim.cameras import CameraRig

        rig = CameraRig(runner.sim.model)
    columns: dict[str, list] = {name: [] for name in schema.KEY_ACTION_SCHEMA.names}
    episodes: dict[str, list] = {name: [] for name in schema.EPISODE_SCHEMA.names}
    images: dict[str, list] = {name: [] for name in schema.IMAGE_SCHEMA.names}
    successes, steps = 0, 0
    try:
        for episode in range(start, end):
            seed = episode_seed(config.seed, task, episode)
            shots: list[tuple[int, str, bytes, bytes]] = []

            def snap(k: int, shots: list = shots) -> None:
                for cam in config.cameras:
                    frame = rig.render(runner.sim.data, cam)
                    depth_mm = np.nan_to_num(frame.depth * 1000.0, posinf=0.0).clip(0, 65535).astype(np.uint16)
                    shots.append((k, cam, _png(frame.rgb), _png(depth_mm)))

            on_attempt, before_action = (lambda _a, shots=shots: shots.clear()), (snap if rig is not None else None)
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
            rows, episode_row, n = _episode_rows(record, episode, seed)
            if recorder is not None:
                extra = counterfactual_rows(runner, record, recorder.snapshots, config.counterfactuals, episode, seed)
                for name, values in extra.items():
                    rows[name].extend(values)
            for name, values in rows.items():
                columns[name].extend(values)
            for name, value in episode_row.items():
                episodes[name].append(value)
            for k, cam, rgb, depth in shots:
                for name, value in zip(images, (task, episode, k, cam, rgb, depth), strict=True):
                    images[name].append(value)
            successes += int(record.success)
            steps += n
    finally:
        if rig is not None:
            rig.close()
    name = schema.shard_name(start, end)
    _write_atomic(pa.Table.from_pydict(columns, schema=schema.KEY_ACTION_SCHEMA), root / "data" / task / name)
    if config.cameras:
        _write_atomic(pa.Table.from_pydict(images, schema=schema.IMAGE_SCHEMA), root / "images" / task / name)
    # Last: its existence marks the shard complete.
    _write_atomic(pa.Table.from_pydict(episodes, schema=schema.EPISODE_SCHEMA), root / "episodes" / task / name)
    return task, start, end, successes, steps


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
            "action_work": {"dtype": "float64", "shape": [1], "unit": "J"},
            "arm_motion": {"dtype": "float64", "shape": [1], "unit": "rad"},
            "k": {"dtype": "int32", "shape": [1], "description": "key-action index (step-count feature)"},
        },
        "complete": False,
    }


def collect(config: CollectConfig, command: str = "") -> dict:
    """Collect (or resume collecting) a dataset; returns the final counts."""
    if config.demos < 1:
        raise DatasetError(f"--demos must be at least 1, got {config.demos}")
    if config.counterfactuals < 0:
        raise DatasetError(f"--counterfactuals must be 0 or more, got {config.counterfactuals}")
    for task in config.tasks:
        task_class(task)  # unknown names fail here, with the valid ones listed
    root = Path(config.out)
    info_path = root / "meta" / "info.json"
    if info_path.exists():
        info = schema.read_info(root)
        if info["collection"] != config.settings():
            raise DatasetError(
                f"{root} holds a collection made with other settings ({info['collection']}); "
                f"rerun with the same settings to resume it, or choose another --out"
            )
    else:
        info = _info(config, command or " ".join(sys.argv))
        info_path.parent.mkdir(parents=True, exist_ok=True)
        info_path.write_text(json.dumps(info, indent=2))
    shards = plan_shards(config)
    pending = [s for s in shards if not shard_done(root, *s)]
    done_eps = sum(e - s for _, s, e in shards) - sum(e - s for _, s, e in pending)
    total_eps = sum(e - s for _, s, e in shards)
    jobs = [(config, *s) for s in pending]
    start_time = time.perf_counter()
    steps = 0
    with tqdm(total=total_eps, initial=done_eps, unit="episode", desc="collect", dynamic_ncols=True) as bar:
        if config.workers <= 1:
            results = map(run_shard, jobs)
            pool = None
        else:
            # spawn: fresh interpreters, no GL context or OMPL state shared with the parent
            pool = mp.get_context("spawn").Pool(config.workers)
            results = pool.imap_unordered(run_shard, jobs)
        try:
            for task, start, end, _ok, n in results:
                steps += n
                bar.update(end - start)
                bar.set_postfix(task=task)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
    elapsed = time.perf_counter() - start_time
    from eril.data.dataset import load_episodes

    episodes = load_episodes(root)
    info["complete"] = True
    info["counts"] = {
        "episodes": int(len(episodes)),
        "successful_episodes": int(episodes["success"].sum()),
        "key_actions": int(episodes["n_key_actions"].sum()),
    }
    info_path.write_text(json.dumps(info, indent=2))
    return {
        "episodes": len(episodes),
        "new_episodes": total_eps - done_eps,
        "physics_steps": steps,
        "wall_s": elapsed,
        "success": float(episodes["success"].mean()),
    }
