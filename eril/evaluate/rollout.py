"""``eril evaluate``: roll out per-task policies on held-out seeds; success rate and work [J].

RLBench's protocol: each episode starts from a fresh scene of a randomly drawn variation and
ends on success, on an invalid action, or after 25 key actions. Work[J] is the trajectory work
E (Eq. 2: the sum of the metered work of every key action), averaged over SUCCESSFUL episodes
only, as in the paper.

Evaluation seeds come from (seed, task name, episode) through a different seed sequence than
the training demos, so no evaluation scene is a training scene. They do not depend on the
policy: every policy evaluated with the same ``seed`` meets the same scenes and variations,
which is what makes paired comparisons (:mod:`eril.evaluate.compare`) possible; each record
carries ``initial_state_sha256``, a digest of the scene at reset, to check it. The task enters
the seed through a stable hash of its NAME (not its place in the registry), so adding a task
reseeds no other. Episodes are split into units of
a few episodes of one task; any number of worker processes, here or on a Ray cluster
(:mod:`eril.parallel`, ``--backend ray``), gives the same results. With
``out`` each finished unit is written atomically (temporary file + rename) to
``out/episodes/<task>/unit-<a>-<b>.json``, and a rerun skips finished units, so an
interrupted evaluation resumes where it stopped. A unit read back must hold exactly the
episodes its name says, written by the same settings, or it is refused with its path.
``reuse_from``: other evaluations' directories whose finished units of the same settings (the same
scene seed and the same weights, by digest) are copied instead of rolled out again: rollouts
are deterministic, so they hold the very episodes this evaluation would roll out (a fine-tuning
that kept the pretrained policy writes the pretrained weights, byte for byte).

Per-task summaries carry 95 % intervals (:mod:`eril.evaluate.stats`): ``pc_success_ci``
(Wilson) and ``avg_work_J_ci`` (bootstrap over the successful episodes); a task without a
success has ``avg_work_J`` and ``avg_work_J_ci`` None.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

import eril
from eril import measures
from eril.errors import ErilError
from eril.evaluate import stats
from eril.finetune.refine import RefineConfig, refined, task_predictor
from eril.parallel import ParallelConfig, die_with_parent, run_units
from eril.policy.base import KeyframePolicy
from eril.policy.checkpoint import load_policy
from eril.tasks.env import TaskEnv
from eril.tasks.registry import task_class

EVAL_STREAM = 0xE7A1  # the extra seed-sequence word that separates evaluation from training seeds
REPEAT_STRIDE = 1000  # repeat r evaluates with seed + 1000 r: fresh episodes per repeat
UNIT_SIZE = 5  # episodes per work unit


class EvaluationError(ErilError):
    """An evaluation that cannot run: no checkpoint for a task, or an ``out`` made otherwise."""


def task_word(task: str) -> int:
    """A stable 32-bit word from the task's name (SHA-256; Python's ``hash`` is salted per process)."""
    return int.from_bytes(hashlib.sha256(task.encode()).digest()[:4], "little")


def eval_seed(seed: int, task: str, episode: int) -> int:
    """The scene seed of evaluation episode ``episode`` (never one of the training demos' seeds).

    Depends on the task's name, not on its index in the registry, and not on the policy."""
    return int(np.random.SeedSequence([seed, task_word(task), episode, EVAL_STREAM]).generate_state(1)[0])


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
    # SHA-256 of the scene at reset (physics state + low-dimensional observation): two policies
    # evaluated on the same seed must show the same digest. "" in records written before it.
    initial_state_sha256: str = ""
    # Every energy measure of the episode (eril.measures), summed over its key actions [J];
    # measures_J["work"] == work_J. {} in records written before the measures.
    measures_J: dict[str, float] = field(default_factory=dict)


def initial_state_digest(env: TaskEnv, obs: dict) -> str:
    """Digest of what a policy meets at reset: the whole physics state (qpos, qvel) and the
    low-dimensional observation. Camera images are left out: they depend on the cameras a
    policy declares, the scene they show does not."""
    h = hashlib.sha256()
    for array in (env.sim.data.qpos, env.sim.data.qvel):
        h.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    for key in sorted(obs):
        value = np.asarray(obs[key])
        if value.dtype != np.uint8 and not key.endswith("_depth"):
            h.update(key.encode())
            h.update(np.ascontiguousarray(value, dtype=np.float64).tobytes())
    return h.hexdigest()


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
    digest = initial_state_digest(env, obs)
    works: list[float] = []
    totals = dict.fromkeys(measures.names(), 0.0)
    success, n_steps, invalid = False, 0, None
    done = False
    while not done:
        action = policy.select_action(obs, variation, len(works))
        obs, _, terminated, truncated, info = env.step(action)
        works.append(float(info["work"]))
        if info["invalid_action"] is None:  # an invalid action costs 0 J in every measure, as in work
            # The executor's meter still holds the trace of the key action just executed.
            labels = measures.label(env.sim.tracker.meter.trace())
            for name in totals:
                totals[name] += labels[measures.get(name).column]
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
        initial_state_sha256=digest,
        measures_J=totals,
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
def _ci(estimate: stats.Estimate | None) -> list[float] | None:
    """[lo, hi] of a 95 % interval; None without one (no episode, or a single one)."""
    if estimate is None or not (np.isfinite(estimate.lo) and np.isfinite(estimate.hi)):
        return None
    return [estimate.lo, estimate.hi]


def _task_summary(results: list[EpisodeResult]) -> dict:
    works = [r.work_J for r in results if r.success]
    n_success = len(works)
    summary = {
        "pc_success": 100.0 * n_success / len(results),
        "pc_success_ci": _ci(stats.wilson(n_success, len(results))),  # 95 %, Wilson [%]
        "avg_work_J": float(np.mean(works)) if works else None,  # successful episodes only
        "avg_work_J_ci": _ci(stats.mean_interval(works)),  # 95 %, bootstrap [J]; None without success
        "std_work_J": float(np.std(works)) if works else None,
        "n_episodes": len(results),
        "n_success": n_success,
        "avg_key_actions": float(np.mean([r.n_key_actions for r in results])),
        "invalid_actions": sum(r.invalid_action is not None for r in results),
    }
    ok = [r for r in results if r.success and r.measures_J]
    if ok and len(ok) == n_success:  # every successful record carries the measures (eril.measures)
        summary["avg_measures_J"] = {m: float(np.mean([r.measures_J[m] for r in ok])) for m in ok[0].measures_J}
    return summary


def summarize(results: list[EpisodeResult]) -> dict:
    """Per-task and aggregated success [%] and work [J] (work over successful episodes only)."""
    by_task: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_task.setdefault(r.task, []).append(r)
    per_task = {task: _task_summary(rs) for task, rs in by_task.items()}
    worked = {t: s["avg_work_J"] for t, s in per_task.items() if s["avg_work_J"] is not None}
    success = stats.success_average({t: [r.success for r in rs] for t, rs in by_task.items()})
    # The work interval only where every task in the average has 2+ successes: a single episode
    # would enter every bootstrap replicate unchanged and make the interval too narrow.
    work = stats.task_average({t: [r.work_J for r in rs if r.success] for t, rs in by_task.items()}, min_n=1)
    if any(per_task[t]["n_success"] < stats.MIN_EPISODES for t in worked):
        work = None
    aggregated = {
        "pc_success": float(np.mean([s["pc_success"] for s in per_task.values()])) if per_task else None,
        "pc_success_ci": _ci(success),  # 95 %, bootstrap stratified by task
        "pc_success_tasks": list(per_task),  # the tasks the average covers
        "avg_work_J": float(np.mean(list(worked.values()))) if worked else None,
        "avg_work_J_ci": _ci(work),
        "avg_work_J_tasks": list(worked),  # the tasks with at least one success
        "tasks_without_success": [t for t in per_task if t not in worked],  # left out of avg_work_J
        "n_tasks": len(per_task),
        "n_episodes": len(results),
        "n_success": sum(s["n_success"] for s in per_task.values()),
    }
    return {"per_task": per_task, "aggregated": aggregated}


def _with_ci(value: float | None, ci: list[float] | None) -> str:
    if value is None:
        return "-"
    return f"{value:.1f}" if ci is None else f"{value:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def markdown_table(summary: dict) -> str:
    """task | success % [95 % CI] | work [J] [95 % CI] (successful episodes) | key actions | invalid."""
    lines = [
        "| task | episodes | success % [95 % CI] | work [J] [95 % CI] (successful episodes) | key actions | invalid |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for task, s in summary["per_task"].items():
        lines.append(
            f"| {task} | {s['n_episodes']} | {_with_ci(s['pc_success'], s.get('pc_success_ci'))} | "
            f"{_with_ci(s['avg_work_J'], s.get('avg_work_J_ci'))} | {s['avg_key_actions']:.1f} | "
            f"{s['invalid_actions']} |"
        )
    agg = summary["aggregated"]
    if agg["n_tasks"]:
        invalid = sum(s["invalid_actions"] for s in summary["per_task"].values())
        keys = np.mean([s["avg_key_actions"] for s in summary["per_task"].values()])
        lines.append(
            f"| **mean** | {agg['n_episodes']} | {_with_ci(agg['pc_success'], agg.get('pc_success_ci'))} | "
            f"{_with_ci(agg['avg_work_J'], agg.get('avg_work_J_ci'))} | {keys:.1f} | {invalid} |"
        )
        note = f"\nSuccess: mean over {agg['n_tasks']} tasks. "
        if agg["tasks_without_success"]:
            note += (
                f"Work: mean over the {len(agg['avg_work_J_tasks'])} tasks with a success "
                f"(left out: {', '.join(agg['tasks_without_success'])}). "
            )
        if agg["avg_work_J"] is not None and agg.get("avg_work_J_ci") is None:
            note += "The work average has no interval: a task in it has a single success. "
        lines.append(note + "Intervals: 95 %, Wilson per task, bootstrap otherwise.")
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


_POLICIES: dict[tuple[Path, str], KeyframePolicy] = {}  # by (directory, weights digest)


def _worker_init() -> None:
    torch.set_num_threads(1)  # one rollout per process; threads would only contend


def _pool_worker_init() -> None:
    """A pool process: as this one, and it dies with the command (not the command's own process:
    that would die with the shell that started it)."""
    _worker_init()
    die_with_parent()


def check_checkpoint_inputs(directory: Path, meta: dict, task: str) -> None:
    """Refuse a checkpoint made for another task, or trained on a task state whose entries are
    not the ones this eril's environment observes (a dataset collected before a task's state
    changed): its rollouts would read shifted inputs and report a wrong success rate, rc 0."""
    trained_for = meta.get("task")
    if trained_for is not None and trained_for != task:
        raise EvaluationError(f"{directory} holds a policy trained for {trained_for!r}, not {task!r}")
    names = (meta.get("policy") or {}).get("task_state_names") or meta.get("task_state_names")
    if names is None:
        return  # older checkpoints did not record them
    observed = task_class(task)().low_dim_names()
    if list(names) != list(observed):
        diff = next(
            (i for i, (a, b) in enumerate(zip(names, observed, strict=False)) if a != b), min(len(names), len(observed))
        )
        raise EvaluationError(
            f"{directory} was trained on a {len(names)}-entry task state, but {task} now observes {len(observed)} "
            f"entries (first difference at entry {diff}: {names[diff] if diff < len(names) else None!r} vs "
            f"{observed[diff] if diff < len(observed) else None!r}); re-collect the dataset with this eril and retrain"
        )


class UnitJob(NamedTuple):
    """One work unit: episodes [start, end) of one task, rolled out by one worker."""

    policy_dir: str  # directory with <task>/config.json + model.safetensors
    digest: str  # SHA-256 of the task's weights (the policy cache key)
    task: str
    start: int
    end: int
    seed: int  # evaluation seed (with the repeat offset)
    video_dir: str | None = None  # record the first ``videos`` episodes into video_dir/<task>/
    videos: int = 0
    refine: dict | None = None  # RefineConfig fields: refine free-space actions with a predictor


_ENVS: dict[tuple[str, tuple[str, ...], int], TaskEnv] = {}


def policy_cameras(policy: KeyframePolicy) -> tuple[str, ...]:
    """The cameras a policy declares (``policy.cameras``; state policies declare none): the
    environment renders only those."""
    return tuple(getattr(policy, "cameras", ()) or ())


def policy_env(task: str, policy: KeyframePolicy) -> TaskEnv:
    """The environment of ``task`` that observes what ``policy`` reads (cameras, point cloud), cached
    per process."""
    key = (task, policy_cameras(policy), int(getattr(policy, "point_cloud_points", 0) or 0))
    if key not in _ENVS:
        _ENVS[key] = TaskEnv(task, cameras=key[1], point_cloud=key[2])
    return _ENVS[key]


def _describe_unit(job: UnitJob) -> str:
    return f"{job.task} episodes {job.start}..{job.end - 1}"


def run_unit(job: UnitJob) -> tuple[str, int, int, list[dict]]:
    """Roll out episodes [start, end) of one task; returns (task, start, end, records)."""
    directory = Path(job.policy_dir) / job.task
    policy = _POLICIES.get((directory, job.digest))
    if policy is None:
        policy = _POLICIES[(directory, job.digest)] = load_policy(directory)[0]
    if job.refine is not None:
        policy = refined(policy, job.task, RefineConfig(**job.refine))
    env = policy_env(job.task, policy)
    records = []
    for ep in range(job.start, job.end):
        video = Path(job.video_dir) / job.task / f"episode_{ep:04d}.mp4" if job.video_dir and ep < job.videos else None
        records.append(asdict(run_episode(env, policy, job.task, ep, job.seed, video)))
    return job.task, job.start, job.end, records


_RECORD_FIELDS = {f.name for f in fields(EpisodeResult)}
_REQUIRED_FIELDS = {
    f.name for f in fields(EpisodeResult) if f.name not in ("work_per_key_action", "initial_state_sha256", "measures_J")
}


def _load_unit(path: Path, settings: dict, task: str, start: int, end: int) -> list[dict]:
    """A finished unit's records, verified: readable JSON of these settings holding exactly
    episodes [start, end) of ``task``. Anything else is one EvaluationError naming the file."""
    fix = f"delete {path} and rerun the same command to roll its episodes out again"
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EvaluationError(f"{path} is not a readable evaluation unit ({exc}); {fix}") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise EvaluationError(f"{path} is not an evaluation unit (no 'episodes' list); {fix}")
    if data.get("settings") != settings:
        raise EvaluationError(
            f"{path} was written by another evaluation ({data.get('settings')}, now {settings}); "
            f"evaluate into another --out, or delete {path.parent.parent} to start over"
        )
    episodes = data["episodes"]
    found = [r.get("episode") if isinstance(r, dict) else None for r in episodes]
    if found != list(range(start, end)):
        raise EvaluationError(
            f"{path} holds {len(episodes)} episode records ({_ranges(found)}), its name says episodes "
            f"{start}..{end - 1} ({end - start}); {fix}"
        )
    for r in episodes:
        missing = _REQUIRED_FIELDS - set(r)
        if missing or r.get("task") != task or set(r) - _RECORD_FIELDS:
            raise EvaluationError(
                f"{path}: episode {r.get('episode')} is not a record of {task} ({sorted(missing)} missing); {fix}"
            )
    return episodes


def _reusable_unit(roots, settings: dict, task: str, start: int, end: int) -> tuple[str, list[dict]] | None:
    """(path, records) of unit [start, end) of ``task`` from the first of ``roots`` that holds it
    with exactly ``settings`` (scene seed and weights digest); None if none does."""
    for root in roots:
        path = unit_path(Path(root), task, start, end)
        if path.exists():
            try:
                return str(path), _load_unit(path, settings, task, start, end)
            except EvaluationError:
                continue  # other settings (or damaged: its own evaluation reports that)
    return None


def _ranges(values: list) -> str:
    shown = ", ".join(str(v) for v in values[:6])
    return f"episodes {shown}{', ...' if len(values) > 6 else ''}"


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
    backend: str = "local",
    address: str | None = None,
    refine: RefineConfig | None = None,
    reuse_from: list[str | Path] | tuple = (),
) -> dict:
    """Evaluate ``policy_dir/<task>/`` on ``episodes`` held-out episodes of each task; LeRobot's eval_info.

    ``backend``/``address``: where the units run (:mod:`eril.parallel`; a Ray cluster at ``address``),
    with the same episodes, seeds and results whatever the backend. ``refine``: roll out the
    policies with their free-space actions refined by the task's energy predictor
    (:mod:`eril.finetune.refine`), on the same scenes."""
    if episodes < 1:
        raise EvaluationError(f"--episodes must be at least 1, got {episodes}")
    parallel = ParallelConfig(backend, workers, address)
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
        # a corrupt or incompatible checkpoint fails now, not in a worker
        check_checkpoint_inputs(policy_dir / task, load_policy(policy_dir / task)[1], task)
    run_seed = seed + REPEAT_STRIDE * repeat
    settings = {t: {"seed": run_seed, "checkpoint_sha256": checkpoint_digest(policy_dir / t)} for t in tasks}
    refine_fields = None
    if refine is not None:
        refine_fields = {**asdict(refine), "predictor_dir": str(Path(refine.predictor_dir).resolve())}
        for t in tasks:  # a missing or foreign predictor fails now; its digest joins the resume key
            task_predictor(refine, t)
            digest = checkpoint_digest(Path(refine.predictor_dir) / t)
            settings[t]["refine"] = {**refine_fields, "predictor_sha256": digest}
    root = Path(out) if out is not None else None

    units = plan_units(tasks, episodes, unit_size)
    records: dict[tuple[str, int], list[dict]] = {}
    pending = []
    reused = 0
    for task, a, b in units:
        path = unit_path(root, task, a, b) if root is not None else None
        if path is not None and path.exists():
            records[(task, a)] = _load_unit(path, settings[task], task, a, b)
            reused += (b - a) * bool(json.loads(path.read_text()).get("reused_from"))
        elif (found := _reusable_unit(reuse_from, settings[task], task, a, b)) is not None:
            source, records[(task, a)] = found
            reused += b - a
            if path is not None:
                _write_json_atomic(
                    {"settings": settings[task], "episodes": records[(task, a)], "reused_from": source}, path
                )
        else:
            video_dir = str(root / "videos") if root is not None and videos > 0 else None
            pending.append(
                UnitJob(
                    str(policy_dir),
                    settings[task]["checkpoint_sha256"],
                    task,
                    a,
                    b,
                    run_seed,
                    video_dir,
                    videos,
                    refine_fields,
                )
            )
    total = sum(b - a for _, a, b in units)
    done = total - sum(job.end - job.start for job in pending)

    start_time = time.perf_counter()
    with tqdm(total=total, initial=done, unit="episode", desc="evaluate", dynamic_ncols=True) as bar:
        threads = torch.get_num_threads()
        if parallel.backend == "local":
            _worker_init()  # this process runs units too
        try:
            for task, a, b, unit_records in run_units(run_unit, pending, parallel, _pool_worker_init, _describe_unit):
                if root is not None:
                    _write_json_atomic(
                        {"settings": settings[task], "episodes": unit_records}, unit_path(root, task, a, b)
                    )
                records[(task, a)] = unit_records
                bar.update(b - a)
                bar.set_postfix(task=task)
        finally:
            torch.set_num_threads(threads)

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
            **({"backend": backend} if backend != "local" else {}),
            "unit_size": unit_size,
            # episodes copied from an evaluation of the same weights on the same scenes (reuse_from)
            "reused_episodes": reused,
            "checkpoint_sha256": {t: s["checkpoint_sha256"] for t, s in settings.items()},
            "eril_version": eril.__version__,
        },
    }
    if root is not None:
        _write_json_atomic(info, root / "eval_info.json")
        (root / "table.md").write_text(markdown_table(summary))
    return info
