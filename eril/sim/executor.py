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

from eril.errors import InvalidActionError, SimulationError
from eril.robot import panda
from eril.sim import timing
from eril.sim.collision import CollisionChecker
from eril.sim.ik import InverseKinematics
from eril.sim.key_action import KeyAction
from eril.sim.planner import PlannerConfig, plan_to_any
from eril.sim.rotations import angle_between, slerp, wxyz_to_xyzw, xyzw_to_wxyz
from eril.sim.scene import ROBOT_BASE_POS, WORKSPACE_MAX, WORKSPACE_MIN, Scene
from eril.work import step_work

TICK_STEPS = 25  # physics steps per RLBench control tick (0.05 s at dt = 2 ms)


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
class ExecutionStats:
    """Cumulative wall time [s] spent in each phase of key-action execution."""

    path_s: float = 0.0  # straight-line IK and collision checks
    plan_s: float = 0.0  # IK solutions + RRT-Connect
    timing_s: float = 0.0  # toppra
    physics_s: float = 0.0  # tracking loop: control, mj_step, metering
    physics_steps: int = 0
    actions: int = 0


@dataclass
class StepTrace:
    """Per-physics-step record of one key action (T steps)."""

    q: np.ndarray  # (T + 1, 7) arm joint angles [rad], q[0] before the first step
    tau: np.ndarray  # (T, 7) arm motor torque [Nm], gravity support included
    qd: np.ndarray  # (T, 7) arm joint velocities [rad/s] after each step
    fingers: np.ndarray  # (T, 2) finger openings [m] after each step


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


class _Meter:
    """Preallocated per-step buffers that the tracking loop writes into."""

    def __init__(self, capacity: int = 4096):
        self.q = np.zeros((capacity + 1, 7))
        self.tau = np.zeros((capacity, 7))
        self.qd = np.zeros((capacity, 7))
        self.fingers = np.zeros((capacity, 2))
        self.n = 0

    def start(self, q0: np.ndarray) -> None:
        self.n = 0
        self.q[0] = q0

    def reserve(self, extra: int) -> None:
        need = self.n + extra
        if need <= len(self.tau):
            return
        cap = max(need, 2 * len(self.tau))
        for name in ("tau", "qd", "fingers"):
            old = getattr(self, name)
            new = np.zeros((cap, old.shape[1]))
            new[: self.n] = old[: self.n]
            setattr(self, name, new)
        q = np.zeros((cap + 1, 7))
        q[: self.n + 1] = self.q[: self.n + 1]
        self.q = q

    def trace(self) -> StepTrace:
        n = self.n
        return StepTrace(self.q[: n + 1].copy(), self.tau[:n].copy(), self.qd[:n].copy(), self.fingers[:n].copy())


class PandaSim:
    """The Panda in a compiled scene: reset, observe, execute key actions with metered work."""

    def __init__(self, scene: Scene, config: SimConfig | None = None, seed: int = 0):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.config = config or SimConfig()
        self.ik = InverseKinematics(ROBOT_BASE_POS)
        self.checker = CollisionChecker(scene)
        self.rng = np.random.default_rng(seed)
        self._seed = seed
        self._plan_count = 0
        self._meter = _Meter()
        self.stats = ExecutionStats()
        # Called every control tick (0.05 s) in every phase: ``task_tick`` first (a task that
        # monitors events, e.g. the order buttons are pressed in), then ``on_tick`` (videos,
        # viewers, loggers).
        self.task_tick: Callable[[], None] | None = None
        self.on_tick: Callable[[], None] | None = None
        self.held: list[str] = []
        robot = scene.robot
        self._finger_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._finger_geom[robot.finger_geoms] = True
        self._arm_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._arm_geom[robot.robot_geoms] = True
        self._arm_geom[robot.finger_geoms] = False
        self._robot_or_held = np.zeros(self.model.ngeom, dtype=bool)
        self._body_geoms = {
            name: np.flatnonzero(self.model.geom_bodyid == body) for name, body in scene.graspable_bodies.items()
        }
        self._qd_max = panda.QD_MAX * self.config.velocity_scale
        self._qdd_max = panda.QDD_MAX * self.config.acceleration_scale
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray = panda.Q_START, gripper_open: bool = True, seed: int | None = None) -> None:
        """Robot to ``q`` at rest, nothing held; objects to the model's reference pose."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self._seed = seed
            self._plan_count = 0
        mujoco.mj_resetData(self.model, self.data)
        for eq in self.scene.grasp_welds.values():
            self.data.eq_active[eq] = 0
        self.held = []
        self._update_held_mask()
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
        self._meter.start(self.data.qpos[:7].copy())
        q_hold = np.repeat(self.data.ctrl[None, 0:7], steps, axis=0)
        self._track(q_hold, np.zeros_like(q_hold), stop=None)
        self._meter.start(self.data.qpos[:7].copy())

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

    def _update_held_mask(self) -> None:
        self._robot_or_held[:] = False
        self._robot_or_held[self.scene.robot.robot_geoms] = True
        for name in self.held:
            self._robot_or_held[self._body_geoms[name]] = True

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
        self._meter.start(q0)
        self._collided = False

        path, motion = self._arm_path(q0, target_pos, target_quat, action.ignore_collisions, linear_only)
        self.stats.actions += 1
        stopped = False
        if motion != "none":
            t0 = time.perf_counter()
            q_ref, qd_ref = timing.time_parameterize(path, self._qd_max, self._qdd_max, self.model.opt.timestep)
            self.stats.timing_s += time.perf_counter() - t0
            stopped = self._track(q_ref, qd_ref, should_stop)
        q_goal = path[-1] if not stopped else self.data.qpos[:7].copy()
        if not stopped:
            self._settle_at(q_goal)

        grasped, released = self._gripper(action.gripper_open, gripper_opening, q_goal)

        mujoco.mj_kinematics(self.model, self.data)
        site = self.scene.robot.tcp_site
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[site])
        trace = self._meter.trace()
        return ActionResult(
            work=float(step_work(trace.tau, trace.q).sum()),
            n_steps=self._meter.n,
            joint_path_length=float(np.linalg.norm(np.diff(trace.q, axis=0), axis=1).sum()),
            collided=self._collided,
            motion=motion,
            clipped=clipped,
            position_error=float(np.linalg.norm(self.data.site_xpos[site] - target_pos)),
            rotation_error=angle_between(quat, target_quat),
            grasped=grasped,
            released=released,
            stopped_early=stopped,
            trace=trace,
        )

    # ------------------------------------------------------------- motion
    def _arm_path(
        self, q0: np.ndarray, pos: np.ndarray, quat: np.ndarray, ignore_collisions: bool, linear_only: bool
    ) -> tuple[np.ndarray, str]:
        start_pos, start_quat = self.ik.tcp_pose(q0)
        if np.linalg.norm(pos - start_pos) < 5e-4 and angle_between(start_quat, quat) < np.deg2rad(0.3):
            return q0[None], "none"
        t0 = time.perf_counter()
        held_ids = [self.scene.graspable_bodies[n] for n in self.held]
        self.checker.sync(self.data, held_ids)
        line, why = self._linear_path(q0, start_pos, start_quat, pos, quat)
        if line is not None and not ignore_collisions and not self.checker.path_is_free(line):
            why = "the straight line is blocked (" + self._first_collision(line) + ")"
            line = None
        t1 = time.perf_counter()
        self.stats.path_s += t1 - t0
        if line is not None:
            return line, "linear"
        try:
            return self._planned_path(q0, pos, quat, ignore_collisions, linear_only, why)
        finally:
            self.stats.plan_s += time.perf_counter() - t1

    def _planned_path(
        self, q0: np.ndarray, pos: np.ndarray, quat: np.ndarray, ignore_collisions: bool, linear_only: bool, why: str
    ) -> tuple[np.ndarray, str]:
        if linear_only:
            raise InvalidActionError(f"no straight-line path to {np.round(pos, 4).tolist()}: {why}")
        goals = self._ik_solutions(q0, pos, quat, check_collisions=not ignore_collisions)
        if goals and not ignore_collisions:
            plan = self._plan(q0, goals, self.checker.is_free)
            if plan is not None:
                return plan, "planned"
        if not ignore_collisions:
            # As RLBench: a collision-checked plan that fails (or finds every IK solution of the
            # target in collision) is retried ignoring collisions.
            goals = self._ik_solutions(q0, pos, quat, check_collisions=False)
        if not goals:
            raise InvalidActionError(
                f"target {np.round(pos, 4).tolist()} (quat wxyz {np.round(quat, 3).tolist()}) has no IK solution "
                f"within the Panda's joint limits: it is out of reach; straight line: {why}"
            )
        # Ignoring collisions, RRT-Connect connects start and goal directly: the straight
        # joint-space segment to the nearest IK solution is that plan.
        nearest = min(goals, key=lambda g: float(np.linalg.norm(g - q0)))
        return timing.densify(np.array([q0, nearest])), (
            "planned" if ignore_collisions else "planned_ignoring_collisions"
        )

    def _linear_path(
        self, q0: np.ndarray, p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray
    ) -> tuple[np.ndarray | None, str]:
        n = self.config.linear_points
        path = [q0]
        q = q0
        for i in range(1, n + 1):
            s = i / n
            result = self.ik.solve(p0 + s * (p1 - p0), slerp(r0, r1, s), q)
            if not result.converged:
                return None, f"IK failed at {100 * s:.0f} % of the line (error {result.position_error:.4f} m)"
            if np.abs(result.q - q).max() > self.config.max_joint_jump:
                return None, f"IK jumps {np.abs(result.q - q).max():.2f} rad at {100 * s:.0f} % of the line"
            q = result.q
            path.append(q)
        return np.asarray(path), ""

    def _ik_solutions(
        self, q0: np.ndarray, pos: np.ndarray, quat: np.ndarray, check_collisions: bool
    ) -> list[np.ndarray]:
        seeds = [q0] + [self.rng.uniform(panda.Q_MIN, panda.Q_MAX) for _ in range(self.config.ik_seeds)]
        solutions: list[np.ndarray] = []
        for seed in seeds:
            result = self.ik.solve(pos, quat, seed)
            if not result.converged:
                continue
            if any(np.linalg.norm(result.q - s) < 0.1 for s in solutions):
                continue
            if check_collisions and not self.checker.is_free(result.q):
                continue
            solutions.append(result.q)
            if len(solutions) >= self.config.ik_solutions:
                break
        return solutions

    def _plan(
        self, q0: np.ndarray, goals: list[np.ndarray], is_valid: Callable[[np.ndarray], bool]
    ) -> np.ndarray | None:
        self._plan_count += 1
        seed = self._seed * 100003 + self._plan_count
        plan = plan_to_any(is_valid, q0, goals, self.config.planner, seed)
        if plan is None:
            return None
        return timing.densify(plan, max_step=0.05)

    def _first_collision(self, path: np.ndarray) -> str:
        for q in path:
            if not self.checker.is_free(q):
                return self.checker.describe(q)
        return "between path points"

    # ------------------------------------------------------------ tracking
    def _track(self, q_ref: np.ndarray, qd_ref: np.ndarray, stop: Callable[[], bool] | None) -> bool:
        """Step the physics along a reference, metering every step. True if ``stop`` fired."""
        m, d = self.model, self.data
        meter = self._meter
        meter.reserve(len(q_ref))
        ctrl_arm = d.ctrl[0:14]  # [q_ref, qd_ref]: one contiguous view, one copy per step
        reference = np.concatenate([q_ref, qd_ref], axis=1)
        qpos_arm, qpos_fingers, qvel_arm, tau_arm = d.qpos[0:7], d.qpos[7:9], d.qvel[0:7], d.qfrc_actuator[0:7]
        q_buf, tau_buf, qd_buf, f_buf = meter.q, meter.tau, meter.qd, meter.fingers
        check_every = self.config.collision_check_every
        n0 = meter.n
        bad_qacc = mujoco.mjtWarning.mjWARN_BADQACC
        warnings_before = d.warning[bad_qacc].number
        stopped = False
        step = mujoco.mj_step
        t0 = time.perf_counter()
        for i in range(len(reference)):
            ctrl_arm[:] = reference[i]
            step(m, d)
            k = n0 + i
            tau_buf[k] = tau_arm
            q_buf[k + 1] = qpos_arm
            qd_buf[k] = qvel_arm
            f_buf[k] = qpos_fingers
            if i % check_every == 0 and d.ncon:
                self._check_arm_contacts()
            if (i + 1) % TICK_STEPS == 0:
                if self.task_tick is not None:
                    self.task_tick()
                if self.on_tick is not None:
                    self.on_tick()
                if d.warning[bad_qacc].number != warnings_before or not np.isfinite(qvel_arm).all():
                    meter.n = k + 1
                    raise SimulationError(
                        f"the simulation became unstable at t = {d.time:.3f} s (bad accelerations); "
                        "the episode cannot continue: reset it"
                    )
                if stop is not None and stop():
                    stopped = True
                    meter.n = k + 1
                    break
        else:
            meter.n = n0 + len(q_ref)
        self.stats.physics_s += time.perf_counter() - t0
        self.stats.physics_steps += meter.n - n0
        return stopped

    def _check_arm_contacts(self) -> None:
        geoms = self.data.contact.geom[: self.data.ncon]
        arm0, arm1 = self._arm_geom[geoms[:, 0]], self._arm_geom[geoms[:, 1]]
        own0, own1 = self._robot_or_held[geoms[:, 0]], self._robot_or_held[geoms[:, 1]]
        if np.any((arm0 & ~own1) | (arm1 & ~own0)):
            self._collided = True

    def _settle_at(self, q_goal: np.ndarray) -> None:
        max_ticks = max(1, int(round(self.config.settle_time / (TICK_STEPS * self.model.opt.timestep))))
        hold = np.repeat(q_goal[None], TICK_STEPS, axis=0)
        zeros = np.zeros_like(hold)
        for _ in range(max_ticks):
            self._track(hold, zeros, None)
            if np.abs(self.data.qvel[:7]).max() < self.config.settle_velocity:
                break

    # ------------------------------------------------------------- gripper
    def _gripper(self, open_: bool, opening: float | None, q_goal: np.ndarray) -> tuple[list[str], list[str]]:
        fraction = (1.0 if open_ else 0.0) if opening is None else float(np.clip(opening, 0.0, 1.0))
        target = fraction * panda.FINGER_MAX
        previous = float(self.data.ctrl[14])
        grasped: list[str] = []
        released: list[str] = []
        if abs(previous - target) < 1e-6:  # no change of the gripper command: nothing to do
            return grasped, released
        closing = target < previous
        if not closing and fraction > 0.5 and self.held:  # opening releases what the hand holds
            for name in self.held:
                self.data.eq_active[self.scene.grasp_welds[name]] = 0
            released = list(self.held)
            self.held = []
            self._update_held_mask()
        self.data.ctrl[14:16] = target
        hold = np.repeat(q_goal[None], TICK_STEPS, axis=0)
        zeros = np.zeros_like(hold)
        max_ticks = max(1, int(round(self.config.gripper_time / (TICK_STEPS * self.model.opt.timestep))))
        for tick in range(max_ticks):
            before = self.data.qpos[7:9].copy()
            self._track(hold, zeros, None)
            if tick >= 1 and np.abs(self.data.qpos[7:9] - before).max() < 2e-5:
                break
        if closing and fraction <= 0.5:
            grasped = self._grasp()
        elif fraction > 0.5 and released:
            for _ in range(self.config.release_ticks):
                self._track(hold, zeros, None)
        return grasped, released

    def _grasp(self) -> list[str]:
        """Attach graspable bodies that the fingers touch between them (RLBench's fake grasp)."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        hand = self.scene.robot.hand_body
        hand_pos, hand_rot = d.xpos[hand], d.xmat[hand].reshape(3, 3)
        ncon = d.ncon
        geoms = d.contact.geom[:ncon]
        points = d.contact.pos[:ncon]
        grasped = []
        for name, body_geoms in self._body_geoms.items():
            if name in self.held:
                continue
            touching = np.isin(geoms, body_geoms) & self._finger_geom[geoms][:, ::-1]
            hits = np.flatnonzero(touching.any(axis=1))
            if len(hits) == 0:
                continue
            local = (points[hits] - hand_pos) @ hand_rot
            between = (
                (np.abs(local[:, 0]) < 0.03)
                & (np.abs(local[:, 1]) < panda.FINGER_MAX + 0.005)
                & (local[:, 2] > panda.FINGER_OFFSET - 0.01)
                & (local[:, 2] < panda.FINGER_OFFSET + 0.065)
            )
            if not between.any():
                continue
            body = self.scene.graspable_bodies[name]
            eq = self.scene.grasp_welds[name]
            hand_inv = np.zeros(4)
            mujoco.mju_negQuat(hand_inv, d.xquat[hand])
            rel_quat = np.zeros(4)
            mujoco.mju_mulQuat(rel_quat, hand_inv, d.xquat[body])
            # Weld at the current relative pose (body2 in body1's frame), so nothing jumps.
            m.eq_data[eq, 0:3] = 0.0
            m.eq_data[eq, 3:6] = hand_rot.T @ (d.xpos[body] - hand_pos)
            m.eq_data[eq, 6:10] = rel_quat
            m.eq_data[eq, 10] = 1.0
            d.eq_active[eq] = 1
            self.held.append(name)
            grasped.append(name)
        self._update_held_mask()
        return grasped
