"""``eril evaluate``: roll out per-task policies on held-out seeds; success rate and work [J].

RLBench's protocol: each episode starts from a fresh scene of a randomly drawn variation and
ends on success, on an invalid action, or after 25 key actions. Work[J] is the trajectory work
E (Eq. 2: the sum of the metered work of every key action), averaged over SUCCESSFUL episodes
only, as in the paper.

Evaluation seeds come from (seed, task, episode) through a different seed sequence than the
training demos, so no evaluation scene is a training scene. Episodes are split into units of
a few episodes of one task; any number of worker processes gives the same results. With
``out`` each finished unit is written atomically (temporary file + rename) to
``out/episodes/<task>/unit-<a>-<b>.json``, and a rerun skips finished units, so an
interrupted evaluation resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import eril
from eril.errors import ErilError
from eril.policy.base import KeyframePolicy
from eril.policy.checkpoint import load_policy
from eril.tasks.env import TaskEnv
from eril.tasks.registry import TASK_NAMES, task_class

EVAL_STREAM = 0xE7A1  # the extra seed-sequence word that separates evaluation from training seeds
REPEAT_STRIDE = 1000  # repeat r evaluates with seed + 1000 r: fresh episodes per repeat
UNIT_SIZE = 5  # episodes per work unit


class EvaluationError(ErilError):
    """An evaluation that cannot run: no checkpoint for a task, or an ``out`` made otherwise."""


def eval_seed(seed: int, task: str, episode: int) -> int:
    """The scene seed of evaluation episode ``episode`` (never one of the training demos' seeds)."""
    return int(np.random.SeedSequence([seed, TASK_NAMES.index(task), episode, EVAL_STREAM]).generate_state(1)[0])


def eval_variation(task: str, scene_seed: int) -> int:
    """The variation of an evaluation episode: drawn at random (RLBench), not in turn."""
    # A stream of its own ([seed, 1]): the env draws the scene from default_rng(seed).
    return int(np.random.default_rng([scene_seed, 1]).integers(task_class(task).num_variations))


@dataclass
class EpisodeResult:
    """One evaluation rollout."""

    task: str
    episode: int
    seed: int
    variation: int
    success: bool  # success at any key action
    work_J: float  # trajectory work E (Eq. 2) [J]
    n_key_actions: int
    n_steps: int  # physics steps
    invalid_action: str | None
    wall_s: float
    work_per_key_action: list[float] = field(default_factory=list)  # [J]


def run_episode(
    env: TaskEnv, policy: KeyframePolicy, task: str, episode: int, seed: int, video: Path | None = None
) -> EpisodeResult:
    """Roll out ``policy`` for evaluation episode ``episode`` of ``task`` (collection seed ``seed``).

    ``video``: write an MP4 of the episode there (front camera, one frame per control tick).
    """
    if video is not None:
        return _with_video(env, video, lambda: run_episode(env, policy, task, episode, seed))
    start = time.perf_counter()
    scene_seed = eval_seed(seed, task, episode)
    variation = eval_variation(task, scene_seed)
    policy.reset()
    obs, _ = env.reset(seed=scene_seed, options={"variation": variation})
    works: list[float] = []
    success, n_steps, invalid = False, 0, None
    done = False
    while not done:
        action = policy.select_action(obs, variation, len(works))
        obs, _, terminated, truncated, info = env.step(action)
        works.append(float(info["work"]))
        n_steps += int(info["n_steps"])
        success = success or bool(info["success"])
        invalid = info["invalid_action"]
        done = terminated or truncated
    return EpisodeResult(
        task=task,
        episode=episode,
        seed=scene_seed,
        variation=variation,
        success=success,
        work_J=float(sum(works)),
        n_key_actions=len(works),
        n_steps=n_steps,
        invalid_action=invalid,
        wall_s=time.perf_counter() - start,
        work_per_key_action=works,
    )


def _with_video(env: TaskEnv, path: Path, rollout):
    import imageio.v2 as imageio

    from eril.sim.cameras import CameraRig

    frames: list = []
    with CameraRig(env.sim.model, size=256) as rig:
        env.sim.on_tick = lambda: frames.append(rig.render(env.sim.data, "front").rgb)
        try:
            result = rollout()
        finally:
            env.sim.on_tick = None
        frames.append(rig.render(env.sim.data, "front").rgb)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, frames, fps=20, macro_block_size=1)
    return result


# ------------------------------------------------------------------ summaries
def _task_summary(results: list[EpisodeResult]) -> dict:
    works = [r.work_J for r in results if r.success]
    n_success = len(works)
    return {
        "pc_success": 100.0 * n_success / len(results),
        "avg_work_J": float(np.mean(works)) if works else None,  # successful episodes only
        "std_work_J": float(np.std(works)) if works else None,
        "n_episodes": len(results),
        "n_success": n_success,
        "avg_key_actions": float(np.mean([r.n_key_actions for r in results])),
        "invalid_actions": sum(r.invalid_action is not None for r in results),
    }


def summarize(results: list[EpisodeResult]) -> dict:
    """Per-task and aggregated success [%] and work [J] (work over successful episodes only)."""
    by_task: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_task.setdefault(r.task, []).append(r)
    per_task = {task: _task_summary(rs) for task, rs in by_task.items()}
    worked = {t: s["avg_work_J"] for t, s in per_task.items() if s["avg_work_J"] is not None}
    aggregated = {
        "pc_success": float(np.mean([s["pc_success"] for s in per_task.values()])) if per_task else None,
        "avg_work_J": float(np.mean(list(worked.values()))) if worked else None,
        "tasks_without_success": [t for t in per_task if t not in worked],  # left out of avg_work_J
        "n_tasks": len(per_task),
        "n_episodes": len(results),
        "n_success": sum(s["n_success"] for s in per_task.values()),
    }
    return {"per_task": per_task, "aggregated": aggregated}


def markdown_table(summary: dict) -> str:
    """task | success % | work [J] (successful episodes) | key actions | invalid."""

    def work(s: dict) -> str:
        return "-" if s["avg_work_J"] is None else f"{s['avg_work_J']:.1f}"

    lines = [
        "| task | success % | work [J] (successful episodes) | key actions | invalid |",
        "|---|---:|---:|---:|---:|",
    ]
    for task, s in summary["per_task"].items():
        lines.append(
            f"| {task} | {s['pc_success']:.1f} | {work(s)} | {s['avg_key_actions']:.1f} | {s['invalid_actions']} |"
        )
    agg = summary["aggregated"]
    if agg["n_tasks"]:
        invalid = sum(s["invalid_actions"] for s in summary["per_task"].values())
        keys = np.mean([s["avg_key_actions"] for s in summary["per_task"].values()])
        lines.append(f"| **mean** | {agg['pc_success']:.1f} | {work(agg)} | {keys:.1f} | {invalid} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ work units
def plan_units(tasks: list[str], episodes: int, unit_size: int = UNIT_SIZE) -> list[tuple[str, int, int]]:
    return [(t, a, min(a + unit_size, episodes)) for t in tasks for a in range(0, episodes, unit_size)]


def unit_path(root: Path, task: str, start: int, end: int) -> Path:
    return root / "episodes" / task / f"unit-{start:05d}-{end:05d}.json"


def checkpoint_digest(directory: Path) -> str:
    """SHA-256 of a checkpoint's weights: a resumed evaluation must roll out the same policy."""
    return hashlib.sha256((directory / "model.safetensors").read_bytes()).hexdigest()


def _write_json_atomic(data: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


_ENVS: dict[str, TaskEnv] = {}
_POLICIES: dict[tuple[Path, str], KeyframePolicy] = {}  # by (directory, weights digest)


def _worker_init() -> None:
    torch.set_num_threads(1)  # one rollout per process; threads would only contend


def run_unit(job: tuple) -> tuple[str, int, int, list[dict]]:
    """Roll out episodes [start, end) of one task; returns (task, start, end, records).

    ``job`` = (policy_dir, digest, task, start, end, seed[, video_dir, videos]): the first
    ``videos`` episodes of the task are recorded into ``video_dir/<task>/``.
    """
    policy_dir, digest, task, start, end, seed = job[:6]
    video_dir, videos = (job[6], job[7]) if len(job) > 6 else (None, 0)
    directory = Path(policy_dir) / task
    policy = _POLICIES.get((directory, digest))
    if policy is None:
        policy = _POLICIES[(directory, digest)] = load_policy(directory)[0]
    env = _ENVS.get(task)
    if env is None:
        env = _ENVS[task] = TaskEnv(task)
    records = []
    for ep in range(start, end):
        video = Path(video_dir) / task / f"episode_{ep:04d}.mp4" if video_dir and ep < videos else None
        records.append(asdict(run_episode(env, policy, task, ep, seed, video)))
    return task, start, end, records


def _load_unit(path: Path, settings: dict) -> list[dict]:
    data = json.loads(path.read_text())
    if data.get("settings") != settings:
        raise EvaluationError(
            f"{path} was written by another evaluation ({data.get('settings')}, now {settings}); "
            f"evaluate into another --out, or delete {path.parent.parent} to start over"
        )
    return data["episodes"]


def evaluate(
    policy_dir: str | Path,
    tasks: list[str],
    episodes: int = 25,
    seed: int = 0,
    workers: int = 1,
    out: str | Path | None = None,
    repeat: int = 0,
    unit_size: int = UNIT_SIZE,
    videos: int = 0,
) -> dict:
    """Evaluate ``policy_dir/<task>/`` on ``episodes`` held-out episodes of each task; LeRobot's eval_info."""
    if episodes < 1:
        raise EvaluationError(f"--episodes must be at least 1, got {episodes}")
    policy_dir = Path(policy_dir).resolve()
    for task in tasks:
        task_class(task)  # unknown names fail here, with the valid ones listed
    missing = [t for t in tasks if not (policy_dir / t / "model.safetensors").exists()]
    if missing:
        raise EvaluationError(
            f"no policy checkpoint for {missing} in {policy_dir} (expected <task>/config.json + "
            f"model.safetensors); train them first with `eril train-policy`"
        )
    for task in tasks:
        load_policy(policy_dir / task)  # a corrupt or incompatible checkpoint fails now, not in a worker
    run_seed = seed + REPEAT_STRIDE * repeat
    settings = {t: {"seed": run_seed, "checkpoint_sha256": checkpoint_digest(policy_dir / t)} for t in tasks}
    root = Path(out) if out is not None else None

    units = plan_units(tasks, episodes, unit_size)
    records: dict[tuple[str, int], list[dict]] = {}
    pending = []
    for task, a, b in units:
        path = unit_path(root, task, a, b) if root is not None else None
        if path is not None and path.exists():
            records[(task, a)] = _load_unit(path, settings[task])
        else:
            video_dir = str(root / "videos") if root is not None and videos > 0 else None
            pending.append(
                (str(policy_dir), settings[task]["checkpoint_sha256"], task, a, b, run_seed, video_dir, videos)
            )
    total = sum(b - a for _, a, b in units)
    done = total - sum(job[4] - job[3] for job in pending)

    start_time = time.perf_counter()
    with tqdm(total=total, initial=done, unit="episode", desc="evaluate", dynamic_ncols=True) as bar:
        threads = torch.get_num_threads()
        if workers <= 1:
            _worker_init()
            results = map(run_unit, pending)
            pool = None
        else:
            # spawn: fresh interpreters, no GL context or OMPL state shared with the parent
            pool = mp.get_context("spawn").Pool(workers, initializer=_worker_init)
            results = pool.imap_unordered(run_unit, pending)
        try:
            for task, a, b, unit_records in results:
                if root is not None:
                    _write_json_atomic(
                        {"settings": settings[task], "episodes": unit_records}, unit_path(root, task, a, b)
                    )
                records[(task, a)] = unit_records
                bar.update(b - a)
                bar.set_postfix(task=task)
        finally:
            torch.set_num_threads(threads)
            if pool is not None:
                pool.terminate()
                pool.join()

    per_episode = [r for task, a, _ in units for r in records[(task, a)]]
    summary = summarize([EpisodeResult(**r) for r in per_episode])
    info = {
        "per_episode": per_episode,
        "per_task": summary["per_task"],
        "aggregated": {**summary["aggregated"], "eval_s": time.perf_counter() - start_time},
        "config": {
            "policy_dir": str(policy_dir),
            "tasks": list(tasks),
            "episodes": episodes,
            "seed": seed,
            "repeat": repeat,
            "eval_seed": run_seed,
            "workers": workers,
            "unit_size": unit_size,
            "checkpoint_sha256": {t: s["checkpoint_sha256"] for t, s in settings.items()},
            "eril_version": eril.__version__,
        },
    }
    if root is not None:
        _write_json_atomic(info, root / "eval_info.json")
        (root / "table.md").write_text(markdown_table(summary))
    return info
