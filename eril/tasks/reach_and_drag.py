"""reach_and_drag: use a stick to drag a cube onto the target square (RLBench, 20 variations).

Objects as RLBench: a 0.08 m cube (0.51 kg, not graspable), a stick 0.0128 x 0.0128 x 0.36 m
(0.059 kg, graspable) lying on the table, and 4 flat 0.13 x 0.13 m squares; variation v colours
the target square with colour v and the 3 distractors with 3 other colours drawn at random.
As in RLBench nothing but the task frame is randomised: the cube, the stick and the squares
keep their places in the root frame, the target square lies 0.25 m from the cube in -y.
Our choices: the squares are visual only (no collision), so the sliding cube cannot catch on
their edges; the cube-table friction is 0.4 (the cube geom's priority wins over the table's
1.0), so that the pushing stick, which touches the cube's face up to 7 cm high, slides the
cube rather than tipping it.
Demo (6 key actions, RLBench's about 6): above the stick's near end, open; down to it, close
(grasp, the stick along the hand x axis); lift; the wrist rolled by 0.56 rad about the finger
axis (stick tip pointing away from the robot and down) with the tip 0.11 m above the table
just beyond the cube's far side; down until the tip is 1.2 cm above the table, the stick now
behind the cube's +y face; drag 0.265 m along -y, pushing the cube onto the target.
The tip poses use the stick's actual pose in the hand, measured after the grasp.
Success: the cube's centre in the detection box above the target square.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.tasks.base import COLORS, Task, Waypoint, frame_quat, top_down_quat

CUBE_HALF, CUBE_MASS, CUBE_FRICTION = 0.04, 0.51, 0.4
STICK_HALF = (0.18, 0.0064, 0.0064)  # m, long axis along the root x axis
STICK_MASS = 0.059
SQUARE_HALF = 0.065
CUBE_XY = np.array([0.2, 0.06])  # root frame, m
STICK_XY = np.array([0.04, 0.24])
DRAG = np.array([0.0, -0.25])  # cube start to target square centre
SQUARE_XY = (CUBE_XY + DRAG, np.array([0.02, -0.19]), np.array([-0.15, -0.19]), np.array([0.02, 0.06]))
GRASP_FROM_END = 0.03  # m, grasp point from the stick's near (-x) end
ROLL = 0.56  # rad, wrist roll that tilts the stick down
TIP_BEYOND = 0.02  # m, tip beyond the cube's far (+x) face
GAP = 0.012  # m, between the stick and the cube face before the drag
TIP_LOW, TIP_HIGH = 0.012, 0.11  # m, tip above the table (drag, approach)


class ReachAndDrag(Task):
    name = "reach_and_drag"
    num_variations = 20
    rlbench_keyframes = 6.0
    yaw_symmetries = {"cube": np.pi / 2}
    graspable = ("stick",)
    root_x = (0.2, 0.27)
    root_y = (-0.05, 0.05)
    root_yaw = (-np.pi / 10, np.pi / 10)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        for i, xy in enumerate(SQUARE_XY):
            square = root.add_geom(
                name=f"square{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[*xy, 0.0005],
                size=[SQUARE_HALF, SQUARE_HALF, 0.0005],
                rgba=[1, 1, 1, 1],
            )
            square.contype = square.conaffinity = 0
        root.add_site(
            name="target_detector",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[*SQUARE_XY[0], 0.05],
            size=[SQUARE_HALF, SQUARE_HALF, 0.05],
            rgba=[0, 1, 0, 0.0],
        )
        cube = spec.worldbody.add_body(name="cube")
        cube.add_freejoint(name="cube_free")
        geom = cube.add_geom(
            name="cube_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[CUBE_HALF] * 3,
            rgba=[0.85, 0.2, 0.2, 1],
            mass=CUBE_MASS,
            friction=[CUBE_FRICTION, 0.005, 0.0001],
            priority=1,
        )
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
        stick = spec.worldbody.add_body(name="stick")
        stick.add_freejoint(name="stick_free")
        geom = stick.add_geom(
            name="stick_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(STICK_HALF), rgba=[0.55, 0.35, 0.2, 1]
        )
        geom.mass = STICK_MASS
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def describe(self, variation: int) -> str:
        return f"use the stick to drag the cube onto the {COLORS[variation][0]} target"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        others = rng.choice([c for c in range(len(COLORS)) if c != variation], size=3, replace=False)
        for i, c in enumerate([variation, *others]):
            self.set_rgb(sim, [f"square{i}"], COLORS[c][1])
        self.place_free(sim, "cube", (*CUBE_XY, CUBE_HALF))
        self.place_free(sim, "stick", (*STICK_XY, STICK_HALF[2]))

    # ------------------------------------------------------------ demo
    def _tcp(self, sim: PandaSim) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_kinematics(sim.model, sim.data)  # poses of the current qpos, whatever ran before
        site = sim.scene.robot.tcp_site
        return sim.data.site_xpos[site].copy(), sim.data.site_xmat[site].reshape(3, 3).copy()

    def _tip(self, sim: PandaSim) -> np.ndarray:
        b = self.body_id("stick")
        return sim.data.xpos[b] + sim.data.xmat[b].reshape(3, 3) @ [STICK_HALF[0], 0, 0]

    def _rolled_quat(self) -> np.ndarray:
        """Top-down, then rolled about the finger axis so the stick (hand x) points down by ROLL."""
        rot = self.root_rotation()
        approach = rot @ [-np.sin(ROLL), 0.0, -np.cos(ROLL)]
        return frame_quat(approach, rot @ [0.0, -1.0, 0.0])

    def _tip_pose(self, sim: PandaSim, tip_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose (rolled) that puts the stick tip at ``tip_local`` (root frame)."""
        tcp, tcp_rot = self._tcp(sim)
        tip_in_hand = tcp_rot.T @ (self._tip(sim) - tcp)
        quat = self._rolled_quat()
        x, y, z, w = quat
        rolled = np.zeros(9)
        mujoco.mju_quat2Mat(rolled, [w, x, y, z])
        return self.to_world(tip_local) - rolled.reshape(3, 3) @ tip_in_hand, quat

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        grasp_local = (STICK_XY[0] - STICK_HALF[0] + GRASP_FROM_END, STICK_XY[1], 2 * STICK_HALF[2])
        down = top_down_quat(self.gripper_yaw())
        tip_x = CUBE_XY[0] + CUBE_HALF + TIP_BEYOND
        tip_y = CUBE_XY[1] + CUBE_HALF + GAP + STICK_HALF[1]
        self.tip_drag = (tip_x, tip_y, TIP_LOW)

        def above_stick() -> tuple[np.ndarray, np.ndarray]:
            return self.to_world(grasp_local) + [0, 0, 0.1], down

        def grasp() -> tuple[np.ndarray, np.ndarray]:
            # The TCP level with the stick's top: the fingertips (9 mm past it) 4 mm above the table.
            return self.to_world(grasp_local), down

        def lift() -> tuple[np.ndarray, np.ndarray]:
            return self.to_world(grasp_local) + [0, 0, 0.2], down

        def over() -> tuple[np.ndarray, np.ndarray]:
            return self._tip_pose(sim, (tip_x, tip_y, TIP_HIGH))

        def lower() -> tuple[np.ndarray, np.ndarray]:
            return self._tip_pose(sim, (tip_x, tip_y, TIP_LOW))

        def drag() -> tuple[np.ndarray, np.ndarray]:
            pos, quat = self._tcp(sim)[0], self._rolled_quat()
            return pos + self.root_rotation() @ [DRAG[0], DRAG[1] - GAP, 0.0], quat

        return [
            Waypoint("above_stick", above_stick, gripper=1.0),
            Waypoint("grasp_stick", grasp, gripper=0.0, linear=True, ignore_collisions=True),
            Waypoint("lift_stick", lift, ignore_collisions=True),
            Waypoint("over_cube", over),
            Waypoint("lower_tip", lower, linear=True, ignore_collisions=True),
            Waypoint("drag_cube", drag, linear=True, ignore_collisions=True),
        ]

    def success(self, sim: PandaSim) -> bool:
        return self.inside_site(sim, "target_detector", self.body_pos(sim, "cube"))

    def state_bodies(self) -> list[str]:
        return ["stick", "cube"]
