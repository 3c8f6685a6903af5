"""Inverse kinematics of the tool centre point with mink (differential IK, daqp QP solver).

Works on a robot-only copy of the Panda placed where the scene puts it: the kinematics are
identical, and the QP stays 9-dimensional whatever objects the task adds.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.rotations import angle_between


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray  # (7,) joint angles [rad]
    converged: bool
    position_error: float  # m
    rotation_error: float  # rad
    iterations: int


class InverseKinematics:
    """Solves for arm joint angles that put the TCP at a world pose."""

    def __init__(
        self,
        base_pos: np.ndarray,
        position_tolerance: float = 1e-3,
        rotation_tolerance: float = np.deg2rad(0.5),
        max_iterations: int = 60,
    ):
        self.model = panda.build_panda_model(base_pos=base_pos)
        self.position_tolerance = position_tolerance
        self.rotation_tolerance = rotation_tolerance
        self.max_iterations = max_iterations
        self.configuration = mink.Configuration(self.model)
        self.frame_task = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-4)
        # A light pull towards the seed keeps solutions on the seed's branch (elbow, wrist flips).
        self.posture_task = mink.PostureTask(self.model, cost=1e-3)
        self.limits = [mink.ConfigurationLimit(self.model, gain=0.95)]
        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._q_full = np.zeros(self.model.nq)

    def tcp_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: TCP position [m] and quaternion (wxyz) at arm angles q."""
        self._q_full[:7] = q
        self._q_full[7:9] = panda.FINGER_MAX
        self.configuration.update(self._q_full)
        data = self.configuration.data
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self._site])
        return data.site_xpos[self._site].copy(), quat

    def solve(self, position: np.ndarray, quat_wxyz: np.ndarray, q_seed: np.ndarray) -> IKResult:
        """IK from ``q_seed``; ``converged`` says whether the tolerances were met."""
        target = mink.SE3.from_rotation_and_translation(
            mink.SO3(np.asarray(quat_wxyz, float)), np.asarray(position, float)
        )
        self.frame_task.set_target(target)
        self._q_full[:7] = np.clip(q_seed, panda.Q_MIN + 1e-4, panda.Q_MAX - 1e-4)
        self._q_full[7:9] = panda.FINGER_MAX
        self.configuration.update(self._q_full)
        self.posture_task.set_target(self._q_full.copy())
        dt = 1.0  # the integration step is a pure scale in position-level IK
        data = self.configuration.data
        quat = np.zeros(4)
        for it in range(self.max_iterations + 1):
            pos_err = float(np.linalg.norm(data.site_xpos[self._site] - position))
            mujoco.mju_mat2Quat(quat, data.site_xmat[self._site])
            rot_err = angle_between(quat, quat_wxyz)
            if pos_err < self.position_tolerance and rot_err < self.rotation_tolerance:
                return IKResult(self.configuration.q[:7].copy(), True, pos_err, rot_err, it)
            if it == self.max_iterations:
                break
            vel = mink.solve_ik(
                self.configuration,
                [self.frame_task, self.posture_task],
                dt,
                solver="daqp",
                damping=1e-3,
                limits=self.limits,
            )
            self.configuration.integrate_inplace(vel, dt)
        return IKResult(self.configuration.q[:7].copy(), False, pos_err, rot_err, self.max_iterations)
