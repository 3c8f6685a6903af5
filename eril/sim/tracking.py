"""Tracking a joint reference with the in-model controller, and the work meter.

The tracker steps MuJoCo along a time-parameterised joint path (the controller itself, PD +
velocity feed-forward + gravity compensation, lives in the model: see :mod:`eril.robot.panda`),
and at every physics step records tau = ``qfrc_actuator`` and q of the 7 arm joints (the meter),
so that E_act(k) (paper Eq. 3) is exact for the steps that execute a key action. It also
watches for contacts with the environment (every ``collision_check_every`` steps: the arm's,
which mark a key action ``collided``, and the robot's or a held object's, which the meter
records per step for the contact-phase measures of :mod:`eril.measures`), calls the per-tick
hooks and stops a motion early when asked.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from eril.errors import SimulationError
from eril.sim.scene import Scene

if TYPE_CHECKING:
    from eril.sim.executor import SimConfig

TICK_STEPS = 25  # physics steps per RLBench control tick (0.05 s at dt = 2 ms)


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
    """Per-physics-step record of one key action (T steps): what every energy measure reads."""

    q: np.ndarray  # (T + 1, 7) arm joint angles [rad], q[0] before the first step
    tau: np.ndarray  # (T, 7) arm motor torque [Nm], gravity support included
    qd: np.ndarray  # (T, 7) arm joint velocities [rad/s] after each step
    fingers: np.ndarray  # (T, 2) finger openings [m] after each step
    # (T,) the robot (arm, hand, fingers) or a held object touches something that is neither, or
    # the hand holds part of a mechanism (a drawer, a tap): sampled every collision_check_every
    # steps, held until the next sample. None: not recorded.
    contact: np.ndarray | None = None
    dt: float = 0.002  # s, the physics step


class Meter:
    """Preallocated per-step buffers that the tracking loop writes into."""

    def __init__(self, capacity: int = 4096, dt: float = 0.002):
        self.q = np.zeros((capacity + 1, 7))
        self.tau = np.zeros((capacity, 7))
        self.qd = np.zeros((capacity, 7))
        self.fingers = np.zeros((capacity, 2))
        self.contact = np.zeros(capacity, dtype=bool)
        self.dt = dt
        self.n = 0

    def start(self, q0: np.ndarray) -> None:
        self.n = 0
        self.q[0] = q0

    def reserve(self, extra: int) -> None:
        need = self.n + extra
        if need <= len(self.tau):
            return
        cap = max(need, 2 * len(self.tau))
        for name in ("tau", "qd", "fingers", "contact"):
            old = getattr(self, name)
            new = np.zeros((cap, *old.shape[1:]), dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)
        q = np.zeros((cap + 1, 7))
        q[: self.n + 1] = self.q[: self.n + 1]
        self.q = q

    def trace(self) -> StepTrace:
        n = self.n
        return StepTrace(
            self.q[: n + 1].copy(),
            self.tau[:n].copy(),
            self.qd[:n].copy(),
            self.fingers[:n].copy(),
            self.contact[:n].copy(),
            self.dt,
        )


class Tracker:
    """Steps the physics along joint references, metering every step and watching arm contacts."""

    def __init__(self, scene: Scene, data: mujoco.MjData, config: SimConfig, stats: ExecutionStats):
        self.model = scene.model
        self.data = data
        self.config = config
        self.stats = stats
        self.meter = Meter(dt=float(self.model.opt.timestep))
        self.collided = False  # an arm link touched the environment since the last reset_contacts()
        # Called every control tick (0.05 s): ``task_tick`` first (a task that monitors events),
        # then ``on_tick`` (videos, viewers, loggers).
        self.task_tick: Callable[[], None] | None = None
        self.on_tick: Callable[[], None] | None = None
        robot = scene.robot
        self._arm_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._arm_geom[robot.robot_geoms] = True
        self._arm_geom[robot.finger_geoms] = False
        self._robot_geoms = robot.robot_geoms
        self._robot_or_held = np.zeros(self.model.ngeom, dtype=bool)
        self.set_held_geoms([])

    def set_held_geoms(self, geoms: list[np.ndarray], mechanism: bool = False) -> None:
        """Geoms that move with the robot (held objects): touching them is no collision.

        ``mechanism``: a held body is part of a mechanism (a drawer, a tap): the robot is in
        contact with its surroundings through it for as long as it holds it."""
        self._holds_mechanism = mechanism
        self._robot_or_held[:] = False
        self._robot_or_held[self._robot_geoms] = True
        for g in geoms:
            self._robot_or_held[g] = True

    def track(self, q_ref: np.ndarray, qd_ref: np.ndarray, stop: Callable[[], bool] | None) -> bool:
        """Step the physics along a reference, metering every step. True if ``stop`` fired."""
        m, d = self.model, self.data
        meter = self.meter
        meter.reserve(len(q_ref))
        ctrl_arm = d.ctrl[0:14]  # [q_ref, qd_ref]: one contiguous view, one copy per step
        reference = np.concatenate([q_ref, qd_ref], axis=1)
        qpos_arm, qpos_fingers, qvel_arm, tau_arm = d.qpos[0:7], d.qpos[7:9], d.qvel[0:7], d.qfrc_actuator[0:7]
        q_buf, tau_buf, qd_buf, f_buf, c_buf = meter.q, meter.tau, meter.qd, meter.fingers, meter.contact
        touching = False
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
            if i % check_every == 0:
                touching = (bool(d.ncon) and self._check_contacts()) or self._holds_mechanism
            c_buf[k] = touching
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

    def hold(self, q_goal: np.ndarray) -> None:
        """One control tick holding the arm at ``q_goal`` (zero velocity reference)."""
        hold = np.repeat(q_goal[None], TICK_STEPS, axis=0)
        self.track(hold, np.zeros_like(hold), None)

    def settle_at(self, q_goal: np.ndarray) -> None:
        """Hold ``q_goal`` until the arm is still (``settle_velocity``) or ``settle_time`` has passed."""
        max_ticks = max(1, int(round(self.config.settle_time / (TICK_STEPS * self.model.opt.timestep))))
        for _ in range(max_ticks):
            self.hold(q_goal)
            if np.abs(self.data.qvel[:7]).max() < self.config.settle_velocity:
                break

    def _check_contacts(self) -> bool:
        """Whether the robot or a held object touches anything else; marks ``collided`` if an
        arm link (fingers excluded) is among them."""
        geoms = self.data.contact.geom[: self.data.ncon]
        own0, own1 = self._robot_or_held[geoms[:, 0]], self._robot_or_held[geoms[:, 1]]
        touching = own0 != own1
        if not touching.any():
            return False
        arm0, arm1 = self._arm_geom[geoms[:, 0]], self._arm_geom[geoms[:, 1]]
        if np.any((arm0 & ~own1) | (arm1 & ~own0)):
            self.collided = True
        return True
