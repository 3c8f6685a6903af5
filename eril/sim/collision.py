"""Collision checks of arm configurations against the scene, for path checking and planning.

A private ``MjData`` mirrors the scene's current object poses; a check sets the arm joints,
runs ``mj_kinematics`` + ``mj_collision`` (about 10 us) and looks for contacts between the
robot (and any object it holds) and the rest of the world. Contact pairs that already touch
at the start of a motion (a finger on the object it grasps, a held lid on the table it left)
are allowed, as a planner that refuses to leave a touching start would plan nothing.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.sim.scene import Scene


class CollisionChecker:
    def __init__(self, scene: Scene):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        robot = scene.robot
        self._is_robot_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._is_robot_geom[robot.robot_geoms] = True
        self._allowed: set[tuple[int, int]] = set()
        self._held_free_joints: list[tuple[int, np.ndarray, np.ndarray]] = []  # qposadr, rel pos, rel quat
        self._moving = self._is_robot_geom.copy()
        self.checks = 0

    def sync(self, data: mujoco.MjData, held_bodies: list[int]) -> None:
        """Copy the scene state from ``data`` and note which bodies move with the hand."""
        self.data.qpos[:] = data.qpos
        mujoco.mj_kinematics(self.model, self.data)
        self._moving = self._is_robot_geom.copy()
        self._held_free_joints = []
        hand = self.scene.robot.hand_body
        for body in held_bodies:
            self._moving[self.model.geom_bodyid == body] = True
            jnt = self.model.body_jntadr[body]
            if jnt >= 0 and self.model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE:
                # Pose of the held body in the hand frame, to carry it along in checks.
                hand_rot = self.data.xmat[hand].reshape(3, 3)
                rel_pos = hand_rot.T @ (self.data.xpos[body] - self.data.xpos[hand])
                hand_inv = np.zeros(4)
                mujoco.mju_negQuat(hand_inv, self.data.xquat[hand])
                rel_quat = np.zeros(4)
                mujoco.mju_mulQuat(rel_quat, hand_inv, self.data.xquat[body])
                self._held_free_joints.append((int(self.model.jnt_qposadr[jnt]), rel_pos, rel_quat))
        self._allowed = set(self._contact_pairs())

    def _contact_pairs(self) -> list[tuple[int, int]]:
        mujoco.mj_collision(self.model, self.data)
        ncon = self.data.ncon
        if ncon == 0:
            return []
        geoms = self.data.contact.geom[:ncon]
        moving = self._moving[geoms]
        # A contact matters when exactly one side moves with the arm.
        hits = geoms[moving[:, 0] != moving[:, 1]]
        return [(int(a), int(b)) for a, b in hits]

    def _set_arm(self, q: np.ndarray) -> None:
        self.data.qpos[:7] = q
        if self._held_free_joints:
            mujoco.mj_kinematics(self.model, self.data)
            hand = self.scene.robot.hand_body
            hand_rot = self.data.xmat[hand].reshape(3, 3)
            for adr, rel_pos, rel_quat in self._held_free_joints:
                self.data.qpos[adr : adr + 3] = self.data.xpos[hand] + hand_rot @ rel_pos
                mujoco.mju_mulQuat(self.data.qpos[adr + 3 : adr + 7], self.data.xquat[hand], rel_quat)
        mujoco.mj_kinematics(self.model, self.data)

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[int, int]]:
        """Contact pairs (geom ids) that are not allowed at arm configuration ``q``."""
        self.checks += 1
        self._set_arm(q)
        return [p for p in self._contact_pairs() if p not in self._allowed]

    def is_free(self, q: np.ndarray) -> bool:
        return not self.colliding_pairs(q)

    def path_is_free(self, path: np.ndarray, max_step: float = 0.02) -> bool:
        """Check a joint path, subdividing so that no joint moves more than ``max_step`` rad."""
        if not self.is_free(path[0]):
            return False
        for a, b in zip(path[:-1], path[1:], strict=True):
            n = max(1, int(np.ceil(np.abs(b - a).max() / max_step)))
            for s in range(1, n + 1):
                if not self.is_free(a + (b - a) * s / n):
                    return False
        return True

    def describe(self, q: np.ndarray) -> str:
        pairs = self.colliding_pairs(q)
        names = [f"{self.model.geom(a).name or a}<->{self.model.geom(b).name or b}" for a, b in pairs[:4]]
        return ", ".join(names) if names else "no collision"
