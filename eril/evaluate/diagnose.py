"""``eril diagnose``: where a policy departs from the scripted expert, key action by key action.

A success rate says how often a policy fails, not why. Here every evaluation episode (the
same seeds as :func:`eril.evaluate.rollout.run_episode`) is rolled out with the policy, and
before each of its key actions the task's own waypoint hook is evaluated on the live state:
that is the key action the scripted expert would take from there. The difference (position
[mm], rotation [deg], the two flags) is recorded per key action. A failed episode is
attributed to its first key action that departs by more than a tolerance (or to "no
departure": the policy matched the expert and the failure lies elsewhere), which names the
waypoint to fix. Past the end of the demo there is no expert action and nothing is compared.

The rotation error is the smaller of the two hand orientations that differ by a half turn
about the approach axis: the Panda's fingers are symmetric, and the expert's choice between
them is a convention.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from eril.evaluate.rollout import eval_seed, eval_variation, policy_cameras
from eril.policy.checkpoint import load_policy
from eril.sim.rotations import quat_mul, xyzw_to_wxyz
from eril.tasks.env import TaskEnv

POSITION_TOLERANCE_MM = 10.0
ROTATION_TOLERANCE_DEG = 10.0


@dataclass
class Departure:
    """The policy's key action k against the expert's from the same state."""

    k: int
    waypoint: str
    position_mm: float
    rotation_deg: float
    gripper_differs: bool
    collision_flag_differs: bool

    def departs(self, position_mm: float, rotation_deg: float) -> bool:
        return (
            self.position_mm > position_mm
            or self.rotation_deg > rotation_deg
            or self.gripper_differs
            or self.collision_flag_differs
        )


@dataclass
class EpisodeDiagnosis:
    task: str
    episode: int
    variation: int
    success: bool
    invalid_action: str | None
    departures: list[Departure] = field(default_factory=list)


def rotation_error_deg(q_xyzw: np.ndarray, r_xyzw: np.ndarray) -> float:
    """Angle [deg] between two hand orientations, the smaller over a half turn about hand z."""
    q = xyzw_to_wxyz(np.asarray(q_xyzw, float))
    r = xyzw_to_wxyz(np.asarray(r_xyzw, float))
    q, r = q / np.linalg.norm(q), r / np.linalg.norm(r)
    flipped = quat_mul(r, np.array([0.0, 0.0, 0.0, 1.0]))  # r turned by pi about its own z
    angles = [2.0 * np.degrees(np.arccos(min(1.0, abs(float(np.dot(q, c)))))) for c in (r, flipped)]
    return float(min(angles))


def diagnose_episode(env: TaskEnv, policy, task: str, episode: int, seed: int) -> EpisodeDiagnosis:
    """One evaluation episode (the seeds of ``eval_seed``), compared with the expert at every key action."""
    scene_seed = eval_seed(seed, task, episode)
    variation = eval_variation(task, scene_seed)
    policy.reset()
    obs, _ = env.reset(seed=scene_seed, options={"variation": variation})
    waypoints = env.task.waypoints(env.sim)
    diagnosis = EpisodeDiagnosis(task, episode, variation, False, None)
    command = 1.0
    done, k = False, 0
    while not done:
        action = np.asarray(policy.select_action(obs, variation, k), float)
        if k < len(waypoints):
            wp = waypoints[k]
            mujoco.mj_kinematics(env.sim.model, env.sim.data)
            try:
                pos, quat = wp.pose()
            except Exception:  # the expert's hook needs a state the policy never reached
                pos, quat = None, None
            if wp.gripper is not None:
                command = float(wp.gripper)
            if pos is not None:
                diagnosis.departures.append(
                    Departure(
                        k=k,
                        waypoint=wp.name,
                        position_mm=float(np.linalg.norm(action[:3] - pos) * 1000.0),
                        rotation_deg=rotation_error_deg(action[3:7], quat),
                        gripper_differs=bool((action[7] > 0.5) != (command > 0.5)),
                        collision_flag_differs=bool((action[8] > 0.5) != bool(wp.ignore_collisions)),
                    )
                )
        obs, _, terminated, truncated, info = env.step(action)
        diagnosis.success = diagnosis.success or bool(info["success"])
        diagnosis.invalid_action = info["invalid_action"]
        done = terminated or truncated
        k += 1
    return diagnosis


def first_departure(
    d: EpisodeDiagnosis, position_mm: float = POSITION_TOLERANCE_MM, rotation_deg: float = ROTATION_TOLERANCE_DEG
) -> Departure | None:
    return next((x for x in d.departures if x.departs(position_mm, rotation_deg)), None)


def summarize(diagnoses: list[EpisodeDiagnosis], position_mm: float, rotation_deg: float) -> str:
    """Markdown: per task, per waypoint error quantiles, and what each failure is attributed to."""
    lines = [
        f"Tolerance: {position_mm:g} mm, {rotation_deg:g} deg, flags equal. Errors against the expert's key "
        "action from the same state (median / 90th percentile).",
        "",
    ]
    for task in sorted({d.task for d in diagnoses}):
        ds = [d for d in diagnoses if d.task == task]
        failed = [d for d in ds if not d.success]
        lines += [f"## {task}: {len(ds) - len(failed)}/{len(ds)} succeeded", ""]
        lines += ["| k | waypoint | n | position mm | rotation deg | gripper differs | collision flag differs |"]
        lines += ["|---:|---|---:|---:|---:|---:|---:|"]
        by_k: dict[tuple[int, str], list[Departure]] = {}
        for d in ds:
            for x in d.departures:
                by_k.setdefault((x.k, x.waypoint), []).append(x)
        for (k, name), xs in sorted(by_k.items()):
            p = np.array([x.position_mm for x in xs])
            r = np.array([x.rotation_deg for x in xs])
            g = sum(x.gripper_differs for x in xs)
            c = sum(x.collision_flag_differs for x in xs)
            lines.append(
                f"| {k} | {name} | {len(xs)} | {np.median(p):.1f} / {np.quantile(p, 0.9):.1f} | "
                f"{np.median(r):.1f} / {np.quantile(r, 0.9):.1f} | {g} | {c} |"
            )
        causes = Counter()
        for d in failed:
            x = first_departure(d, position_mm, rotation_deg)
            if x is None:
                causes["no departure" + (" (invalid action)" if d.invalid_action else "")] += 1
            else:
                what = []
                if x.position_mm > position_mm:
                    what.append(f"position {x.position_mm:.0f} mm")
                if x.rotation_deg > rotation_deg:
                    what.append("rotation")
                if x.gripper_differs:
                    what.append("gripper")
                if x.collision_flag_differs:
                    what.append("collision flag")
                causes[f"k={x.k} {x.waypoint}: " + ", ".join(w.split(" ")[0] for w in what)] += 1
        if failed:
            lines += ["", "Failures attributed to the first departure:", ""]
            lines += [f"- {cause}: {n}" for cause, n in causes.most_common()]
        lines.append("")
    return "\n".join(lines)


def diagnose(
    policy_dir: Path,
    tasks: list[str],
    episodes: int,
    seed: int = 0,
    out: Path | None = None,
    position_mm: float = POSITION_TOLERANCE_MM,
    rotation_deg: float = ROTATION_TOLERANCE_DEG,
) -> str:
    """Diagnose the policies under ``policy_dir/<task>`` on ``episodes`` evaluation episodes each."""
    diagnoses: list[EpisodeDiagnosis] = []
    for task in tasks:
        policy, _ = load_policy(Path(policy_dir) / task, task=task)
        policy.eval()
        env = TaskEnv(task, cameras=policy_cameras(policy), point_cloud=policy.point_cloud_points)
        for episode in tqdm(range(episodes), desc=f"diagnose {task}", leave=False):
            diagnoses.append(diagnose_episode(env, policy, task, episode, seed))
        env.close()
    table = summarize(diagnoses, position_mm, rotation_deg)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "diagnosis.md").write_text(table + "\n")
        (out / "diagnosis.json").write_text(json.dumps([asdict(d) for d in diagnoses], indent=1))
    return table
