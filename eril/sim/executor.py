"""Executing key actions on the simulated Panda, with the work meter running at every step.

One key action, the way RLBench executes it (``EndEffectorPoseViaPlanning`` + gripper):

1. clip the target to the workspace; try a straight Cartesian line (IK at 50 points);
2. if that fails, or collisions are checked and the line is blocked: IK solutions from
   several seeds, RRT-Connect (OMPL) to them, keep the shortest; a collision-checked plan
   that fails is retried ignoring collisions; if that fails too the action is invalid;
3. time-parameterise the joint path under the Panda's velocity/acceleration limits (toppra)
   and track it with the in-model joint controller (PD + gravity compensation, see
   :mod:`eril.robot.panda`), then let the arm settle;
4. open or close the gripper if its state changes; closing grasps a graspable object between
   the fingers (a weld to the hand, as RLBench attaches it), opening releases it.

Every physics step of all four phases is metered: tau = ``qfrc_actuator`` and q of the 7 arm
joints, so E_act(k) (paper Eq. 3) is exact for the steps that execute action k. ``qfrc_actuator``
is the torque before the implicit integrator's damping correction (the acting torque differs by
up to 1.9 Nm per step, 0.1-0.4 % of an episode's work; see :mod:`eril.work`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim import timing
from eril.sim.collision import CollisionChecker
from eril.sim.gripper import Gripper
from eril.sim.ik import InverseKinematics
from eril.sim.key_action import KeyAction
from eril.sim.motion import MotionChooser
from eril.sim.planner import PlannerConfig
from eril.sim.rotations import angle_between, wxyz_to_xyzw, xyzw_to_wxyz
from eril.sim.scene import WORKSPACE_MAX, WORKSPACE_MIN, Scene
from eril.sim.tracking import TICK_STEPS, ExecutionStats, Meter, StepTrace, Tracker
from eril.work import step_work

__all__ = [
    "TICK_STEPS",
    "ActionResult",
    "ExecutionStats",
    "PandaSim",
    "RobotState",
    "SimConfig",
    "StepTrace",
]


@dataclass(frozen=True)
class SimConfig:
    """How key actions are executed. Times in s, angles in rad."""

    velocity_scale: float = 0.5  # fraction of the Panda's joint velocity limits
    acceleration_scale: float = 0.3  # fraction of the Panda's joint acceleration limits
    linear_points: int = 50  # IK points of a straight Cartesian line, as RLBench
    max_joint_jump: float = 0.35  # rad between consecutive line points (IK branch flips)
    ik_seeds: int = 30  # random IK restarts when collecting goal configurations
    ik_solutions: int = 10  # IK solutions handed to the planner, as RLBench
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    settle_time: float = 0.4  # s, at most, after a motion
    settle_velocity: float = 0.02  # rad/s, max joint speed that counts as settled
    gripper_time: float = 1.0  # s, at most, for the fingers to stop
    release_ticks: int = 10  # extra ticks after opening, as RLBench
    collision_check_every: int = 5  # physics steps between arm-contact checks


@dataclass
class ActionResult:
    """What executing one key action did and cost."""

    work: float  # E_act(k) [J]
    n_steps: int  # physics steps
    joint_path_length: float  # rad, sum over steps of ||q_t - q_(t-1)||, the arm-motion magnitude
    collided: bool  # an arm link or the hand touched the environment (fingers excluded)
    motion: str  # "linear", "planned", "planned_ignoring_collisions" or "none"
    clipped: bool  # the target was outside the workspace box and was clipped
    position_error: float  # m, TCP to target after settling
    rotation_error: float  # rad
    grasped: list[str]
    released: list[str]
    stopped_early: bool
    trace: StepTrace


@dataclass(frozen=True)
class RobotState:
    """The paper's 21-D robot state s_k."""

    q: np.ndarray  # (7,) rad
    qd: np.ndarray  # (7,) rad/s
    tcp_position: np.ndarray  # (3,) m
    tcp_quaternion: np.ndarray  # (4,) xyzw
    finger_opening: np.ndarray  # (2,) m (not part of s_k)

    def to_vector(self) -> np.ndarray:
        return np.concatenate([self.q, self.qd, self.tcp_position, self.tcp_quaternion])

    @property
    def gripper_open(self) -> bool:
        """RLBench's rule: open when the fingers are more than 95 % open."""
        return bool(self.finger_opening.mean() > 0.95 * panda.FINGER_MAX)


class PandaSim:
    """The Panda in a compiled scene: reset, observe, execute key actions with metered work."""

    def __init__(self, scene: Scene, config: SimConfig | None = None, seed: int = 0):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.config = config or SimConfig()
        self.stats = ExecutionStats()
        self.tracker = Tracker(scene, self.data, self.config, self.stats)
        self.motion = MotionChooser(scene, self.config, self.stats, seed)
        self.gripper = Gripper(scene, self.data, self.tracker, self.config)
        self._qd_max = panda.QD_MAX * self.config.velocity_scale
        self._qdd_max = panda.QDD_MAX * self.config.acceleration_scale
        self.reset()

    # ------------------------------------------------- the parts' state, as attributes
    @property
    def ik(self) -> InverseKinematics:
        return self.motion.ik

    @property
    def checker(self) -> CollisionChecker:
        return self.motion.checker

    @property
    def rng(self) -> np.random.Generator:
        """The episode's generator of IK restarts."""
        return self.motion.rng

    @rng.setter
    def rng(self, value: np.random.Generator) -> None:
        self.motion.rng = value

    @property
    def _seed(self) -> int:
        return self.motion.seed

    @_seed.setter
    def _seed(self, value: int) -> None:
        self.motion.seed = value

    @property
    def _plan_count(self) -> int:
        return self.motion.plan_count

    @_plan_count.setter
    def _plan_count(self, value: int) -> None:
        self.motion.plan_count = value

    @property
    def held(self) -> list[str]:
        """Names of the graspable bodies the hand holds."""
        return self.gripper.held

    @held.setter
    def held(self, names: list[str]) -> None:
        self.gripper.held = names

    @property
    def task_tick(self) -> Callable[[], None] | None:
        """Called every control tick (0.05 s) in every phase, first (a task monitoring events)."""
        return self.tracker.task_tick

    @task_tick.setter
    def task_tick(self, fn: Callable[[], None] | None) -> None:
        self.tracker.task_tick = fn

    @property
    def on_tick(self) -> Callable[[], None] | None:
        """Called every control tick after ``task_tick`` (videos, viewers, loggers)."""
        return self.tracker.on_tick

    @on_tick.setter
    def on_tick(self, fn: Callable[[], None] | None) -> None:
        self.tracker.on_tick = fn

    @property
    def _meter(self) -> Meter:
        return self.tracker.meter

    def _update_held_mask(self) -> None:
        self.gripper.sync_held()

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray = panda.Q_START, gripper_open: bool = True, seed: int | None = None) -> None:
        """Robot to ``q`` at rest, nothing held; objects to the model's reference pose."""
        if seed is not None:
            self.motion.reseed(seed)
        mujoco.mj_resetData(self.model, self.data)
        self.gripper.release_all_welds()
        opening = panda.FINGER_MAX if gripper_open else 0.0
        self.data.qpos[:7] = q
        self.data.qpos[7:9] = opening
        self.data.ctrl[0:7] = q
        self.data.ctrl[7:14] = 0.0
        self.data.ctrl[14:16] = opening
        mujoco.mj_forward(self.model, self.data)

    def forward(self) -> None:
        """Recompute derived quantities after editing qpos (e.g. a task placing objects)."""
        mujoco.mj_forward(self.model, self.data)

    def settle(self, steps: int) -> None:
        """Step with the robot holding its pose (objects come to rest); not metered."""
        meter = self.tracker.meter
        meter.start(self.data.qpos[:7].copy())
        q_hold = np.repeat(self.data.ctrl[None, 0:7], steps, axis=0)
        self.tracker.track(q_hold, np.zeros_like(q_hold), stop=None)
        meter.start(self.data.qpos[:7].copy())

    def observe(self) -> RobotState:
        mujoco.mj_kinematics(self.model, self.data)
        site = self.scene.robot.tcp_site
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[site])
        if quat[0] < 0:  # one sign convention for learning: w >= 0
            quat = -quat
        return RobotState(
            q=self.data.qpos[:7].copy(),
            qd=self.data.qvel[:7].copy(),
            tcp_position=self.data.site_xpos[site].copy(),
            tcp_quaternion=wxyz_to_xyzw(quat),
            finger_opening=self.data.qpos[7:9].copy(),
        )

    # ------------------------------------------------------------ execution
    def execute(
        self,
        action: KeyAction | np.ndarray,
        *,
        linear_only: bool = False,
        gripper_opening: float | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> ActionResult:
        """Execute one key action; raises :class:`InvalidActionError` if it cannot be reached.

        ``linear_only``: only the straight line is allowed (a waypoint's ``linear`` flag).
        ``gripper_opening``: finger opening fraction in [0, 1] instead of the 0/1 of the action
        (RLBench's "close to 10 %"). ``should_stop`` is polled every control tick (0.05 s);
        True ends the motion early (RLBench stops a move when the task succeeds).
        """
        if not isinstance(action, KeyAction):
            action = KeyAction.from_array(action)
        target_pos = np.clip(action.position, WORKSPACE_MIN, WORKSPACE_MAX)
        clipped = bool(np.any(target_pos != action.position))
        target_quat = xyzw_to_wxyz(action.quaternion)
        q0 = self.data.qpos[:7].copy()
        tracker = self.tracker
        tracker.meter.start(q0)
        tracker.collided = False

        held_ids = [self.scene.graspable_bodies[n] for n in self.held]
        path, motion = self.motion.arm_path(
            self.data, held_ids, q0, target_pos, target_quat, action.ignore_collisions, linear_only
        )
        self.stats.actions += 1
        stopped = False
        if motion != "none":
            t0 = time.perf_counter()
            q_ref, qd_ref = timing.time_parameterize(path, self._qd_max, self._qdd_max, self.model.opt.timestep)
            self.stats.timing_s += time.perf_counter() - t0
            stopped = tracker.track(q_ref, qd_ref, should_stop)
        q_goal = path[-1] if not stopped else self.data.qpos[:7].copy()
        if not stopped:
            tracker.settle_at(q_goal)

        grasped, released = self.gripper.actuate(action.gripper_open, gripper_opening, q_goal)

        mujoco.mj_kinematics(self.model, self.data)
        site = self.scene.robot.tcp_site
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[site])
        trace = tracker.meter.trace()
        return ActionResult(
            work=float(step_work(trace.tau, trace.q).sum()),
            n_steps=tracker.meter.n,
            joint_path_length=float(np.linalg.norm(np.diff(trace.q, axis=0), axis=1).sum()),
            collided=tracker.collided,
            motion=motion,
            clipped=clipped,
            position_error=float(np.linalg.norm(self.data.site_xpos[site] - target_pos)),
            rotation_error=angle_between(quat, target_quat),
            grasped=grasped,
            released=released,
            stopped_early=stopped,
            trace=trace,
        )
