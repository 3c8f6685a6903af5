"""place_wine_at_rack_location: lay the wine bottle in the chosen slot of the rack (RLBench, 3 variations).

Bottle as RLBench: body 0.06 m diameter x 0.18 m, neck 0.024 x 0.073 m (0.253 m tall),
0.54 kg, graspable, standing upright at root (0, -0.18). Rack (static, wooden): three slots
side by side along root x (x = -0.09, 0, 0.09), each a cradle that holds the bottle lying
along root +y; built from convex boxes: a front and a back plank (0.34 m wide, under the
body at 0.10 and 0.02 m from its bottom, so the forearm that follows the hand at the neck
clears them) whose tops carry the bottle at h 0.14, posts between the slots up to h 0.175,
and a back stop. RLBench's rack has its tiers at h 0.036 and 0.107; ours holds the bottle
higher (axis at h 0.17)
because a horizontal bottle held by the neck turns the Panda's hand (0.2 m along the finger
axis) vertical, so the neck must be at least ~0.15 m up for the hand to clear the table;
RLBench's own demo carries the bottle at h 0.174. Slots named as seen looking into them
(along +y): left is -x. Variation v: slot ("middle", "left", "right")[v]. No object
randomisation; the task frame is yawed by +-pi/4 as in RLBench, at world x 0.32..0.36 (nearer
the robot the horizontal grasp runs out of joint range).
Demo: 5 cm before the neck at h 0.22, gripper horizontal (approach +x, fingers along +y or
-y, whichever keeps the later wrist roll within joint 7's range), O;
the neck, C; lift 2.5 cm, IC; roll the wrist 90 deg so the bottle lies along +y, body first,
0.20 m in front of its resting place in the slot, IC; slide 0.20 m into the slot, O, IC.
The held bottle's offset from the gripper is measured at run time so it slides in centred.
Success: the bottle body centre in the chosen slot's detection volume, nothing grasped.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import wxyz_to_mat, xyzw_to_wxyz
from eril.tasks.base import Task, Waypoint, frame_quat

LOCATIONS = ("middle", "left", "right")
SLOT_X = {"left": -0.09, "middle": 0.0, "right": 0.09}  # m, root frame
BODY_RADIUS, BODY_LENGTH = 0.03, 0.18  # m
NECK_RADIUS, NECK_LENGTH = 0.012, 0.073  # m
BODY_MASS, NECK_MASS = 0.50, 0.04  # kg
BOTTLE_START = (0.0, -0.18)  # m, root frame
GRASP_H = 0.22  # m, neck grasp height above the bottle's bottom
APPROACH = 0.05  # m, pre-grasp distance before the neck
LIFT = 0.025  # m
SLIDE = 0.20  # m
CRADLE_TOP = 0.14  # m, height of the plank tops the bottle rests on
POST_TOP = 0.175  # m
BOTTOM_Y = 0.15  # m, root y of the bottle's bottom when in the slot
PLANK_Y = (0.05, 0.13)  # m, front and back plank centres (the front one well clear of the forearm)
RACK_HALF_WIDTH = 0.17  # m
WOOD = (0.55, 0.35, 0.2)
RELEASE_GAP = 0.003  # m, bottle above the cradle when released


class PlaceWineAtRackLocation(Task):
    name = "place_wine_at_rack_location"
    num_variations = 3
    rlbench_keyframes = 5.0
    graspable = ("wine_bottle",)
    root_x = (0.32, 0.36)
    root_y = (-0.05, 0.05)
    root_yaw = (-np.pi / 4, np.pi / 4)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        rack = root.add_body(name="rack")

        def box(name: str, centre: tuple[float, float, float], half: tuple[float, float, float]) -> None:
            g = rack.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(centre), size=list(half))
            g.rgba = [*WOOD, 1]
            g.contype, g.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

        post_half_h = (POST_TOP - CRADLE_TOP) / 2
        for j, y in enumerate(PLANK_Y):
            box(f"plank{j}", (0, y, CRADLE_TOP / 2), (RACK_HALF_WIDTH, 0.01, CRADLE_TOP / 2))
            for k, x in enumerate((-0.135, -0.045, 0.045, 0.135)):
                box(f"post{j}_{k}", (x, y, CRADLE_TOP + post_half_h), (0.01, 0.01, post_half_h))
        box("back_stop", (0, BOTTOM_Y + 0.015, POST_TOP / 2), (RACK_HALF_WIDTH, 0.005, POST_TOP / 2))
        axis_h = CRADLE_TOP + BODY_RADIUS
        for loc, x in SLOT_X.items():
            rack.add_site(
                name=f"slot_{loc}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, BOTTOM_Y - BODY_LENGTH / 2, axis_h],
                size=[0.03, 0.07, 0.03],
                rgba=[0, 1, 0, 0.1],
                group=4,
            )

        bottle = spec.worldbody.add_body(name="wine_bottle", pos=[0.3, -0.3, 0.752])
        bottle.add_freejoint(name="wine_bottle_free")
        for name, r, z0, length, mass, rgb in (
            ("bottle_body", BODY_RADIUS, 0.0, BODY_LENGTH, BODY_MASS, (0.15, 0.35, 0.15)),
            ("bottle_neck", NECK_RADIUS, BODY_LENGTH, NECK_LENGTH, NECK_MASS, (0.1, 0.25, 0.1)),
        ):
            g = bottle.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                pos=[0, 0, z0 + length / 2],
                size=[r, length / 2, 0],
                mass=mass,
                rgba=[*rgb, 1],
            )
            g.contype, g.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
        bottle.add_site(name="bottle_centre", pos=[0, 0, BODY_LENGTH / 2], size=[0.005, 0, 0], group=4)

    def describe(self, variation: int) -> str:
        return f"stack the wine bottle to the {LOCATIONS[variation]} of the rack"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.location = LOCATIONS[variation]
        self.place_free(sim, "wine_bottle", (*BOTTLE_START, 0.0))

    # ------------------------------------------------------------------ demo
    def _axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rot = self.root_rotation()
        return rot[:, 0], rot[:, 1], rot[:, 2]

    def _slot_pose(self, sim: PandaSim, back: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose that puts the held bottle in the slot (bottom at BOTTOM_Y - ``back``), lying along +y."""
        x, _, z = self._axes()
        quat = frame_quat(x, self.finger_sign * z)  # approach +x, fingers vertical: the bottle lies along +y
        site = self.scene.robot.tcp_site
        tcp, rot = sim.data.site_xpos[site], sim.data.site_xmat[site].reshape(3, 3)
        offset = rot.T @ (self.body_pos(sim, "wine_bottle") - tcp)  # bottle bottom in the hand frame
        bottom = self.to_world((SLOT_X[self.location], BOTTOM_Y - back, CRADLE_TOP + BODY_RADIUS + RELEASE_GAP))
        return bottom - wxyz_to_mat(xyzw_to_wxyz(quat)) @ offset, quat

    def _choose_finger_sign(self, sim: PandaSim) -> None:
        """Fingers along +y or -y (joint 7 differs by pi): the grasp the arm reaches with the least
        joint motion and from which the 90 deg roll to the slot stays within the joint limits."""
        x, y, z = self._axes()
        point = self.body_pos(sim, "wine_bottle") + GRASP_H * z
        lying = self.to_world((SLOT_X[self.location], BOTTOM_Y - SLIDE - GRASP_H, CRADLE_TOP + BODY_RADIUS))
        best = np.inf
        for sign in (1.0, -1.0):
            grasp = sim.ik.solve(point, xyzw_to_wxyz(frame_quat(x, sign * y)), sim.data.qpos[:7])
            if not grasp.converged:
                continue
            slot = sim.ik.solve(lying, xyzw_to_wxyz(frame_quat(x, sign * z)), grasp.q)
            cost = np.abs(grasp.q - sim.data.qpos[:7]).max() + (
                np.abs(slot.q - grasp.q).max() if slot.converged else 10
            )
            if cost < best:
                best, self.finger_sign = cost, sign

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        self.finger_sign = 1.0

        def neck(before: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
            x, y, z = self._axes()
            point = self.body_pos(sim, "wine_bottle") + GRASP_H * z - before * x
            return point, frame_quat(x, self.finger_sign * y)

        def before_neck() -> tuple[np.ndarray, np.ndarray]:
            self._choose_finger_sign(sim)
            return neck(APPROACH)

        def lift() -> tuple[np.ndarray, np.ndarray]:
            pos, quat = neck()
            return pos + [0, 0, LIFT], quat

        return [
            Waypoint("before_neck", before_neck, gripper=1.0),
            Waypoint("grasp_neck", neck, gripper=0.0, linear=True, ignore_collisions=True),
            Waypoint("lift", lift, ignore_collisions=True),
            Waypoint("front_of_slot", lambda: self._slot_pose(sim, SLIDE), ignore_collisions=True),
            Waypoint("into_slot", lambda: self._slot_pose(sim, 0.0), gripper=1.0, linear=True, ignore_collisions=True),
        ]

    def success(self, sim: PandaSim) -> bool:
        centre = self.site_pos(sim, "bottle_centre")
        return self.inside_site(sim, f"slot_{self.location}", centre) and not self.is_grasped(sim)
