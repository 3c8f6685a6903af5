"""Counterfactual work labels: from the state at each demo key action, execute perturbed actions.

An expert-only dataset pairs every state with one action, so a work predictor trained on it
never sees how work changes with the action. Here, for each key action k of a recorded demo,
the complete simulator state before k (:mod:`eril.sim.snapshot`) is restored and other actions
are executed from it, each labelled with its measured work:

- row j = 0, the *reference*: the expert action itself, executed as a policy's action is
  (below), perturbation all zero;
- rows j = 1 .. K, *perturbed*: kinds in turn position / rotation / both, the position moved by
  exactly 1, 2 or 5 cm in a uniformly random direction, the orientation turned by exactly 5, 10
  or 15 deg about a uniformly random axis (world frame, ``q' = exp(r) q``), and each binary
  flag (gripper_open, ignore_collisions) flipped with probability 0.1 - the scale of a
  keyframe policy's errors.

Every execution starts from the restored snapshot and runs as ``TaskEnv.step`` executes a
policy's action: a straight line first, else planning; gripper fully open or closed; the
motion stops when the task succeeds. (Expert rows were executed by the demo, which may
restrict a waypoint to a straight line or close the gripper to a fraction: compare actions
from one state by the reference row and the perturbed rows, which are executed alike.)

Perturbations are seeded by (episode seed, k, j), and execution is deterministic, so a
dataset is reproducible row by row. An action that cannot be executed (no IK solution, no
plan, unstable physics) is kept as a row with ``motion = "invalid"``, ``action_work`` (and every
other energy measure) and ``arm_motion`` NaN and ``n_steps`` 0: a policy issuing it would fail the episode, which is
information; code that regresses work drops those rows (``np.isfinite(action_work)``).

Columns (:data:`eril.data.schema.KEY_ACTION_SCHEMA`): ``counterfactual`` is True for these rows
(False for the demo's own), ``perturbation`` is the 8-D :data:`PERTURBATION_NAMES` vector.
All rows of one (task, episode, k) share the state ``observation.state`` / ``observation.task_state``.

*Recovery rows* (``recovery``, :data:`eril.data.schema.RECOVERY_SCHEMA`): after a perturbed
execution of key action k that changed no flag, was executable, did not end the task and left the
same body in the hand as the demo's k did, the state reached and the expert's key action k + 1
from there (the task's waypoint evaluated in that state; the demo's flags). This is noise
injection for behaviour cloning (DART, Laskey et al. 2017) at no extra simulation: the demos alone
reach every key action from the expert's own previous one, so a frame tied to the TCP ("12 cm
down from here") and one tied to the target ("2 mm above the jar's neck") explain them equally,
and part only in a rollout, where the previous action was off. Collected with a point cloud,
each recovery row also holds the cloud fused in the state it reached (one render of the cloud
cameras per row): the visual policy sees, for example, a lid grasped 10 deg off or a cup
stacked 2 cm off, which no demo shows, and the expert's next key action from there. With
``recovery_steps`` H > 1 the expert's key actions are executed on from there and the next H are
labelled (``steps`` 1 .. H), since a grasp that is off stays off after the next key action.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from eril import measures
from eril.data.schema import KEY_ACTION_SCHEMA, PERTURBATION_DIM
from eril.errors import ErilError
from eril.robot import panda
from eril.sim import snapshot
from eril.sim.rotations import quat_mul, wxyz_to_xyzw, xyzw_to_wxyz
from eril.tasks.demo import DemoRecord, DemoRunner

# [dx, dy, dz] m (world), [rx, ry, rz] rad (rotation vector, world frame), flag changes (-1, 0, +1).
PERTURBATION_NAMES = ("dx", "dy", "dz", "rx", "ry", "rz", "d_gripper_open", "d_ignore_collisions")
KINDS = ("position", "rotation", "both")


@dataclass(frozen=True)
class PerturbationConfig:
    """Sizes of the perturbations: positions in m, angles in deg, probabilities per flag."""

    position_radii: tuple[float, ...] = (0.01, 0.02, 0.05)
    rotation_angles_deg: tuple[float, ...] = (5.0, 10.0, 15.0)
    flip_probability: float = 0.1


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _rotvec_quat_wxyz(r: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(r))
    if angle == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * r / angle])


def perturbation_rng(episode_seed: int, k: int, j: int) -> np.random.Generator:
    """The generator of perturbation j at key action k of an episode: independent streams."""
    return np.random.default_rng(np.random.SeedSequence([int(episode_seed), int(k), int(j)]))


def perturb(
    action: np.ndarray, j: int, rng: np.random.Generator, config: PerturbationConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Perturbation j (>= 1) of a 9-D action: (perturbed action, 8-D perturbation vector)."""
    config = config or PerturbationConfig()
    a = np.asarray(action, dtype=np.float64).copy()
    kind = KINDS[(j - 1) % len(KINDS)]
    delta = np.zeros(PERTURBATION_DIM)
    if kind in ("position", "both"):
        delta[0:3] = _unit(rng) * float(rng.choice(config.position_radii))
    if kind in ("rotation", "both"):
        delta[3:6] = _unit(rng) * np.deg2rad(float(rng.choice(config.rotation_angles_deg)))
    a[0:3] += delta[0:3]
    q = xyzw_to_wxyz(a[3:7] / np.linalg.norm(a[3:7]))
    q = quat_mul(_rotvec_quat_wxyz(delta[3:6]), q)
    a[3:7] = wxyz_to_xyzw(q if q[0] >= 0 else -q)
    for i, index in enumerate((7, 8)):
        if rng.random() < config.flip_probability:
            flipped = 0.0 if a[index] > 0.5 else 1.0
            delta[6 + i] = flipped - a[index]
            a[index] = flipped
    return a, delta


class SnapshotRecorder:
    """``DemoRunner.run`` callbacks that snapshot the state before every key action of the last attempt.

    ``before_action`` / ``on_attempt``: callbacks to chain (e.g. camera renders).
    """

    def __init__(
        self,
        runner: DemoRunner,
        before_action: Callable[[int], None] | None = None,
        on_attempt: Callable[[int], None] | None = None,
    ):
        self.runner = runner
        self.snapshots: list[snapshot.Snapshot] = []
        self._before, self._attempt = before_action, on_attempt

    def before_action(self, k: int) -> None:
        self.snapshots.append(snapshot.take(self.runner.sim, self.runner.task))
        if self._before is not None:
            self._before(k)

    def on_attempt(self, attempt: int) -> None:
        self.snapshots.clear()
        if self._attempt is not None:
            self._attempt(attempt)


def counterfactual_rows(
    runner: DemoRunner,
    record: DemoRecord,
    snapshots: list[snapshot.Snapshot],
    n_perturbed: int,
    episode: int,
    seed: int,
    config: PerturbationConfig | None = None,
    measure_params: dict | None = None,
    recovery: dict[str, list] | None = None,
    recovery_cloud: Callable[[], tuple[int, bytes]] | None = None,
    recovery_steps: int = 1,
) -> dict[str, list]:
    """Rows (columns of the key-action schema) of the counterfactuals of one recorded demo.

    ``snapshots[k]`` is the state before key action k (from :class:`SnapshotRecorder`);
    ``seed`` is the episode's seed. 1 + ``n_perturbed`` rows per key action (see the module
    docstring), each labelled with every energy measure (:mod:`eril.measures`, constants
    ``measure_params``). The simulator is left in the state after the last execution.
    ``recovery`` (columns of the recovery schema): the recovery rows are appended to it, each
    with ``recovery_cloud()`` (points, encoded cloud) fused in the state it reached, if given,
    for up to ``recovery_steps`` key actions after each perturbed one.
    """
    if len(snapshots) < len(record.key_actions):
        raise ValueError(f"{len(snapshots)} snapshots for {len(record.key_actions)} key actions: record them all")
    sim, task = runner.sim, runner.task
    rows: dict[str, list] = {name: [] for name in KEY_ACTION_SCHEMA.names}
    for ka in record.key_actions:
        for j in range(n_perturbed + 1):
            if j == 0:
                action, delta = ka.action.copy(), np.zeros(PERTURBATION_DIM)
            else:
                action, delta = perturb(ka.action, j, perturbation_rng(seed, ka.k, j), config)
            snapshot.restore(sim, snapshots[ka.k], task)
            try:
                r = sim.execute(action, should_stop=lambda: task.success(sim))
                labels = measures.label(r.trace, measure_params)
                motion_len, detour, steps, collided, motion = (
                    r.joint_path_length,
                    panda.tcp_detour(r.trace.q),
                    r.n_steps,
                    r.collided,
                    r.motion,
                )
            except ErilError:
                labels = measures.invalid_labels()
                motion_len, detour, steps, collided, motion = float("nan"), float("nan"), 0, False, "invalid"
            if recovery is not None and j > 0 and motion != "invalid" and not delta[6:].any():
                _append_recovery(
                    recovery, runner, record, snapshots, ka.k, delta, episode, seed, recovery_cloud, recovery_steps
                )
            values = {
                "task": record.task,
                "variation": record.variation,
                "episode": episode,
                "seed": seed,
                "attempt_seed": record.attempt_seed,
                "k": ka.k,
                "waypoint": ka.waypoint,
                "observation.state": ka.robot_state.tolist(),
                "observation.task_state": ka.task_state.tolist(),
                "action": action.tolist(),
                **labels,
                "arm_motion": motion_len,
                "tcp_detour": detour,
                "n_steps": steps,
                "collided": collided,
                "motion": motion,
                "episode_success": record.success,
                "counterfactual": True,
                "perturbation": delta.tolist(),
            }
            for name in rows:
                rows[name].append(values[name])
    return rows


def _append_recovery(
    rows: dict[str, list],
    runner: DemoRunner,
    record: DemoRecord,
    snapshots: list[snapshot.Snapshot],
    k: int,
    delta: np.ndarray,
    episode: int,
    seed: int,
    cloud: Callable[[], tuple[int, bytes]] | None = None,
    steps: int = 1,
) -> None:
    """The recovery rows after the perturbed execution of key action ``k`` just run (see the module
    docstring): for h = 1 .. ``steps``, while each qualifies (a next key action, the task not
    solved, the same body in the hand as the demo's), the expert's key action k + h from the state
    reached; before the next h that action is executed, as a policy's action is."""
    sim, task = runner.sim, runner.task
    for h in range(1, steps + 1):
        target = k + h
        if target >= len(record.key_actions) or task.success(sim):
            return
        if sorted(sim.held) != sorted(snapshots[target].held):  # a grasp missed or lost: another episode now
            return
        mujoco.mj_kinematics(sim.model, sim.data)  # body poses lag the state by one step after mj_step
        try:
            position, quaternion = task.waypoints(sim)[target].pose()
        except Exception:  # a waypoint the script cannot compute from this state: no label, not a failure
            return
        following = record.key_actions[target]
        action = np.array([*np.asarray(position, float), *np.asarray(quaternion, float), *following.action[7:9]])
        n_points, points = cloud() if cloud is not None else (None, None)
        values = {
            "task": record.task,
            "variation": record.variation,
            "episode": episode,
            "seed": seed,
            "k": target,
            "waypoint": following.waypoint,
            "observation.state": sim.observe().to_vector().tolist(),
            "observation.task_state": task.low_dim_state(sim).tolist(),
            "action": action.tolist(),
            "perturbation": delta.tolist(),
            "n_points": n_points,
            "points": points,
            "steps": h,
        }
        for name in rows:
            rows[name].append(values[name])
        if h < steps:
            try:
                sim.execute(action, should_stop=lambda: task.success(sim))
            except ErilError:  # the expert's action cannot be executed from here: the rows so far stand
                return
