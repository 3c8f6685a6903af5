"""Choosing the arm's motion for a key action: a straight Cartesian line, or a planned path.

As RLBench's ``EndEffectorPoseViaPlanning``: a straight line through IK first (50 points); if
that fails, or collisions are checked and the line is blocked, IK solutions from several seeds
and RRT-Connect (OMPL, deterministic: :mod:`eril.sim.planner`) to them, the shortest kept; a
collision-checked plan that fails is retried ignoring collisions; if that fails too the
action is invalid. Randomness (IK restarts, plan seeds) comes from the episode's seed only.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from eril.errors import InvalidActionError
from eril.robot import panda
from eril.sim import timing
from eril.sim.collision import CollisionChecker
from eril.sim.ik import InverseKinematics
from eril.sim.planner import plan_to_any
from eril.sim.rotations import angle_between, slerp
from eril.sim.scene import ROBOT_BASE_POS, Scene
from eril.sim.tracking import ExecutionStats

if TYPE_CHECKING:
    from eril.sim.executor import SimConfig


class MotionChooser:
    """Joint paths to a TCP target: line, plan, or plan ignoring collisions."""

    def __init__(self, scene: Scene, config: SimConfig, stats: ExecutionStats, seed: int = 0):
        self.scene = scene
        self.config = config
        self.stats = stats
        self.ik = InverseKinematics(ROBOT_BASE_POS)
        self.checker = CollisionChecker(scene)
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """A new episode's randomness: IK restarts from ``seed``, plan seeds from (seed, plan count)."""
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.plan_count = 0

    def arm_path(
        self,
        data: mujoco.MjData,
        held_bodies: list[int],
        q0: np.ndarray,
        pos: np.ndarray,
        quat: np.ndarray,
        ignore_collisions: bool,
        linear_only: bool,
    ) -> tuple[np.ndarray, str]:
        """(joint path (N, 7), motion kind) from ``q0`` to the TCP pose (``pos`` m, ``quat`` wxyz).

        The kind is "none", "linear", "planned" or "planned_ignoring_collisions"; raises
        :class:`InvalidActionError` if the target cannot be reached.
        """
        start_pos, start_quat = self.ik.tcp_pose(q0)
        if np.linalg.norm(pos - start_pos) < 5e-4 and angle_between(start_quat, quat) < np.deg2rad(0.3):
            return q0[None], "none"
        t0 = time.perf_counter()
        self.checker.sync(data, held_bodies)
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
        self.plan_count += 1
        seed = self.seed * 100003 + self.plan_count
        plan = plan_to_any(is_valid, q0, goals, self.config.planner, seed)
        if plan is None:
            return None
        return timing.densify(plan, max_step=0.05)

    def _first_collision(self, path: np.ndarray) -> str:
        for q in path:
            if not self.checker.is_free(q):
                return self.checker.describe(q)
        return "between path points"
