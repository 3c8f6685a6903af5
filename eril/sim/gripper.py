"""The Panda gripper: finger commands and RLBench's fake grasp (a weld between hand and object).

Closing the fingers on a graspable object welds it to the hand at its current relative pose
(RLBench attaches the object to the gripper); opening releases what the hand holds. The
fingers move under the in-model position actuators while the arm holds its pose, tracked and
metered like any motion (:class:`eril.sim.tracking.Tracker`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.scene import Scene
from eril.sim.tracking import TICK_STEPS, Tracker

if TYPE_CHECKING:
    from eril.sim.executor import SimConfig


class Gripper:
    """Finger commands, grasp welds and what the hand holds."""

    def __init__(self, scene: Scene, data: mujoco.MjData, tracker: Tracker, config: SimConfig):
        self.scene = scene
        self.model = scene.model
        self.data = data
        self.tracker = tracker
        self.config = config
        self._held: list[str] = []
        self._finger_geom = np.zeros(self.model.ngeom, dtype=bool)
        self._finger_geom[scene.robot.finger_geoms] = True
        self._body_geoms = {
            name: np.flatnonzero(self.model.geom_bodyid == body) for name, body in scene.graspable_bodies.items()
        }
        # A graspable body without a free joint on its way to the world is part of a mechanism
        # (a drawer, a tap handle): holding it, the hand pushes or pulls against its surroundings.
        self._mechanism = {name: not self._floats(body) for name, body in scene.graspable_bodies.items()}

    def _floats(self, body: int) -> bool:
        """Whether ``body`` or one of its ancestors has a free joint (a loose object)."""
        m = self.model
        while body > 0:
            adr, num = m.body_jntadr[body], m.body_jntnum[body]
            if num and (m.jnt_type[adr : adr + num] == mujoco.mjtJoint.mjJNT_FREE).any():
                return True
            body = m.body_parentid[body]
        return False

    @property
    def held(self) -> list[str]:
        """Names of the graspable bodies welded to the hand."""
        return self._held

    @held.setter
    def held(self, names: list[str]) -> None:
        self._held = list(names)
        self.sync_held()

    def sync_held(self) -> None:
        """Tell the tracker which geoms move with the hand (after ``held`` changed)."""
        self.tracker.set_held_geoms(
            [self._body_geoms[name] for name in self._held], mechanism=any(self._mechanism[n] for n in self._held)
        )

    def release_all_welds(self) -> None:
        """Deactivate every grasp weld; nothing is held (reset)."""
        for eq in self.scene.grasp_welds.values():
            self.data.eq_active[eq] = 0
        self.held = []

    def actuate(self, open_: bool, opening: float | None, q_goal: np.ndarray) -> tuple[list[str], list[str]]:
        """Move the fingers to the action's command, holding the arm at ``q_goal``.

        ``opening``: a fraction in [0, 1] instead of the action's 0/1. Returns the bodies grasped
        and released.
        """
        fraction = (1.0 if open_ else 0.0) if opening is None else float(np.clip(opening, 0.0, 1.0))
        target = fraction * panda.FINGER_MAX
        previous = float(self.data.ctrl[14])
        grasped: list[str] = []
        released: list[str] = []
        if abs(previous - target) < 1e-6:  # no change of the gripper command: nothing to do
            return grasped, released
        closing = target < previous
        if not closing and fraction > 0.5 and self._held:  # opening releases what the hand holds
            for name in self._held:
                self.data.eq_active[self.scene.grasp_welds[name]] = 0
            released = list(self._held)
            self.held = []
        self.data.ctrl[14:16] = target
        max_ticks = max(1, int(round(self.config.gripper_time / (TICK_STEPS * self.model.opt.timestep))))
        for tick in range(max_ticks):
            before = self.data.qpos[7:9].copy()
            self.tracker.hold(q_goal)
            if tick >= 1 and np.abs(self.data.qpos[7:9] - before).max() < 2e-5:
                break
        if closing and fraction <= 0.5:
            grasped = self._grasp()
        elif fraction > 0.5 and released:
            for _ in range(self.config.release_ticks):
                self.tracker.hold(q_goal)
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
            if name in self._held:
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
            self._held.append(name)
            grasped.append(name)
        self.sync_held()
        return grasped
