"""open_drawer: open the bottom, middle or top drawer of a chest (RLBench, 3 variations).

The chest is :mod:`eril.tasks.chest` (0.38 m cube on short legs, 3 drawers on prismatic
joints opening along the root's +y, handles at h 0.163 / 0.283 / 0.403 m). As RLBench: no
object randomisation, the task placed at random. The chest stands to the robot's right
(centre at world x 0.27..0.33, y -0.26..-0.21) with its drawers opening towards the robot's
left, so that the handles start near y = 0 and the pulled drawer stays in the Panda's reach;
its yaw is drawn from 0..0.68 rad (RLBench: +-pi/8), turned towards the robot, because a
drawer that faces away from it ends where the Panda cannot hold a handle horizontally.
Demo: 8.7 cm before the handle, gripper horizontal, open; the handle bar, close (the drawer is
grasped: welded to the hand); pull 0.237 m along the drawer's axis, straight line only,
collisions ignored. Success: the chosen drawer opened more than 0.15 m.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.sim.executor import PandaSim
from eril.tasks import chest
from eril.tasks.base import Task, Waypoint

PRE_GRASP = 0.087  # m before the handle
PULL = 0.237  # m
OPENED = 0.15  # m, the success threshold


class OpenDrawer(Task):
    name = "open_drawer"
    num_variations = 3
    rlbench_keyframes = 3.0
    graspable = tuple(f"drawer_{d}" for d in chest.DRAWERS)
    root_x, root_y, root_yaw = chest.ROOT_X, chest.ROOT_Y, chest.ROOT_YAW

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        chest.add_chest(root)

    def describe(self, variation: int) -> str:
        return f"open the {chest.DRAWERS[variation]} drawer"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.drawer = chest.DRAWERS[variation]

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        quat = chest.handle_grasp_quat(self.root_rotation())
        out = chest.pull_direction(self.root_rotation())
        handle = f"drawer_{self.drawer}_handle"

        def at_handle(offset: float) -> tuple[np.ndarray, np.ndarray]:
            return self.site_pos(sim, handle) + offset * out, quat

        return [
            Waypoint("pre_grasp_handle", lambda: at_handle(PRE_GRASP), gripper=1.0),
            Waypoint("grasp_handle", lambda: at_handle(0.0), gripper=0.0),
            Waypoint("pull", lambda: at_handle(PULL), linear=True, ignore_collisions=True),
        ]

    def success(self, sim: PandaSim) -> bool:
        return self.joint_pos(sim, f"drawer_{self.drawer}_slide") > OPENED

    def object_names(self) -> list[str]:
        return chest.chest_state_names()

    def object_state(self, sim: PandaSim) -> np.ndarray:
        return np.concatenate(chest.chest_state(self, sim))
