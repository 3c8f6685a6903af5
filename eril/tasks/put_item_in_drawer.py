"""put_item_in_drawer: open a drawer and put the cube from the chest's top into it (RLBench, 3 variations).

The chest is :mod:`eril.tasks.chest`, placed as in open_drawer; a 0.04 m cube (0.064 kg)
lies on the chest's top near its front corner on the robot's side (RLBench: on the top, no
randomisation; our corner keeps the grasp 0.086 m above it in the Panda's reach).
Variation v: drawer bottom, middle, top.
Demo (RLBench's waypoints less its first via point, 10 key actions): 8.7 cm before the
handle, gripper horizontal, open; the handle, close; pull 0.20 m (straight line, collisions
ignored), open; back off 8.7 cm; a via point above that, 0.1 m above the chest top, gripper
turned down; 0.086 m above the cube; grasp it, close; lift 0.1 m; a via point above the
opened drawer, 0.1 m above the chest top; 3.8 cm above the drawer's rim, open (the cube drops
in). Over the drawer the gripper's narrow side lies along the drawer's axis, so the hand fits
in the opening. Success: the cube's centre inside the chosen drawer's detection volume (which
moves with the drawer).
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.tasks import chest
from eril.tasks.base import Task, Waypoint, near_yaw, top_down_quat

CUBE_HALF = 0.02  # m
CUBE_MASS = 0.064  # kg
CUBE_LOCAL = (-0.08, 0.08)  # m, on the chest top (root frame; the chest is centred on the root)
PRE_GRASP = 0.087  # m before the handle
PULL = 0.20  # m
ABOVE_CUBE = 0.086  # m
LIFT = 0.10  # m
VIA_HEIGHT = 0.10  # m above the chest top, for the via points
DROP_ABOVE_RIM = 0.038  # m, TCP above the drawer's rim when the cube is released


class PutItemInDrawer(Task):
    name = "put_item_in_drawer"
    num_variations = 3
    rlbench_keyframes = 12.0
    yaw_symmetries = {"cube": np.pi / 2}
    graspable = (*(f"drawer_{d}" for d in chest.DRAWERS), "cube")
    root_x, root_y, root_yaw = chest.ROOT_X, chest.ROOT_Y, chest.ROOT_YAW

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        chest.add_chest(root)
        cube = spec.worldbody.add_body(name="cube", pos=[0.3, 0.0, 1.3])
        cube.add_freejoint(name="cube_free")
        geom = cube.add_geom(
            name="cube_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[CUBE_HALF] * 3,
            rgba=[0.1, 0.3, 0.9, 1],
            mass=CUBE_MASS,
        )
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def describe(self, variation: int) -> str:
        return f"put the item in the {chest.DRAWERS[variation]} drawer"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.drawer = chest.DRAWERS[variation]
        self.place_free(sim, "cube", (*CUBE_LOCAL, chest.TOP_H + CUBE_HALF))

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        rot = self.root_rotation()
        side_quat = chest.handle_grasp_quat(rot)
        out = chest.pull_direction(rot)
        # Fingers across the drawer (root x): the hand's narrow side along the drawer's axis.
        down_quat = top_down_quat(near_yaw(self.root_yaw_rad + np.pi / 2, 0.0, np.pi))
        handle = f"drawer_{self.drawer}_handle"
        up = np.array([0.0, 0.0, 1.0])

        def at_handle(offset: float) -> tuple[np.ndarray, np.ndarray]:
            return self.site_pos(sim, handle) + offset * out, side_quat

        def above_back_off() -> tuple[np.ndarray, np.ndarray]:
            pos = self.site_pos(sim, handle) + PRE_GRASP * out
            return np.array([*pos[:2], self.root_pos[2] + chest.TOP_H + VIA_HEIGHT]), down_quat

        def at_cube(h: float) -> tuple[np.ndarray, np.ndarray]:
            return self.body_pos(sim, "cube") + h * up, down_quat

        def over_drawer(h: float | None = None) -> tuple[np.ndarray, np.ndarray]:
            # Centre of the part of the drawer that sticks out of the chest; h above its rim,
            # or (None) the via height above the chest top.
            opened = self.joint_pos(sim, f"drawer_{self.drawer}_slide")
            local_y = chest.HALF + (opened - chest.FRONT_THICKNESS) / 2
            rim = chest.RIM_H[chest.DRAWERS.index(self.drawer)]
            height = chest.TOP_H + VIA_HEIGHT if h is None else rim + h
            return self.to_world((0.0, local_y, height)), down_quat

        return [
            Waypoint("pre_grasp_handle", lambda: at_handle(PRE_GRASP), gripper=1.0),
            Waypoint("grasp_handle", lambda: at_handle(0.0), gripper=0.0),
            Waypoint("pull", lambda: at_handle(PULL), gripper=1.0, linear=True, ignore_collisions=True),
            Waypoint("back_off", lambda: at_handle(PRE_GRASP)),
            Waypoint("above_back_off", above_back_off),
            Waypoint("above_cube", lambda: at_cube(ABOVE_CUBE)),
            Waypoint("grasp_cube", lambda: at_cube(0.0), gripper=0.0, ignore_collisions=True),
            Waypoint("lift_cube", lambda: at_cube(LIFT), ignore_collisions=True),
            Waypoint("via_above_drawer", over_drawer),
            Waypoint("drop", lambda: over_drawer(DROP_ABOVE_RIM), gripper=1.0),
        ]

    def success(self, sim: PandaSim) -> bool:
        return self.inside_site(sim, f"drawer_{self.drawer}_volume", self.body_pos(sim, "cube"))

    def object_names(self) -> list[str]:
        return chest.chest_state_names() + [f"cube.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]

    def object_state(self, sim: PandaSim) -> np.ndarray:
        cube = [self.body_pos(sim, "cube"), sim.data.xquat[self.body_id("cube")]]
        return np.concatenate(chest.chest_state(self, sim) + cube)
