"""turn_tap: turn the left or the right handle of a tap by more than 90 deg (RLBench, 2 variations).

RLBench's tap model is not public, so this one is built to be plausible: a base plate
0.12 x 0.40 x 0.02 m, a spout (a column 0.17 m tall, its arm towards the robot) and, 0.12 m
to either side of it, a lever handle on a vertical hinge: a hub (diameter 0.03 m, 0.06 m
tall) with a lever 0.10 m long pointing towards the robot, turning outwards (left handle red,
right handle blue). The task is placed at random with yaw +-pi/4 (the spec gives no range).
Demo (RLBench's 2 waypoints): grasp the hub top-down with the TCP on the hinge axis, close (the
handle is welded to the hand); turn the wrist 1.75 rad about that vertical axis, straight
line only (the line slerps the orientation about the TCP, so the handle turns about its hinge).
The grasp yaw is chosen so that the turn is centred in wrist joint 7's range.
Success: the chosen handle's hinge turned more than 1.57 rad from its start.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.scene import ROBOT_BASE_POS
from eril.tasks.base import Task, Waypoint, top_down_quat

HANDLES = ("left", "right")
HANDLE_Y = 0.12  # m, hinge axes either side of the spout (root frame)
HINGE_H = 0.02  # m, hinge base above the table (the base plate's top)
HUB_RADIUS, HUB_HALF = 0.015, 0.03  # m
LEVER_LENGTH = 0.10  # m
GRASP_BELOW_TOP = 0.02  # m, TCP below the hub top: the fingertips stay above the lever
TURN = 1.75  # rad
TURNED = 1.57  # rad, the success threshold (RLBench's JointCondition)
# The Panda's start pose has the hand at yaw 0 with joint 7 at 0.785 rad; joint 7 spans
# +-2.9 rad, so hand yaws about 0.785 rad (plus the arm's azimuth) are the most central.
WRIST_CENTRE_YAW = 0.785  # rad
COLOURS = {"left": (0.85, 0.15, 0.15), "right": (0.15, 0.3, 0.9)}
METAL = (0.75, 0.75, 0.78, 1.0)


def _geom(body: mujoco.MjsBody, **kwargs) -> mujoco.MjsGeom:
    geom = body.add_geom(**kwargs)
    geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
    return geom


class TurnTap(Task):
    name = "turn_tap"
    num_variations = 2
    rlbench_keyframes = 2.0
    graspable = tuple(f"tap_{h}" for h in HANDLES)
    root_x = (0.25, 0.40)
    root_y = (-0.15, 0.15)
    root_yaw = (-np.pi / 4, np.pi / 4)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        box, cyl, cap = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE
        tap = root.add_body(name="tap")
        _geom(tap, name="tap_base", type=box, pos=[0.02, 0, HINGE_H / 2], size=[0.06, 0.2, HINGE_H / 2], rgba=METAL)
        _geom(tap, name="tap_column", type=cyl, pos=[0.05, 0, 0.095], size=[0.018, 0.075, 0], rgba=METAL)
        _geom(tap, name="tap_spout", type=cap, fromto=[0.05, 0, 0.16, -0.04, 0, 0.16], size=[0.012, 0, 0], rgba=METAL)
        _geom(tap, name="tap_nozzle", type=cyl, pos=[-0.04, 0, 0.145], size=[0.01, 0.015, 0], rgba=METAL)
        for name, side in zip(HANDLES, (1, -1), strict=True):
            handle = tap.add_body(name=f"tap_{name}", pos=[0, side * HANDLE_Y, HINGE_H])
            # Both handles turn outwards for a positive joint angle (left clockwise from above).
            joint = handle.add_joint(
                name=f"tap_{name}_hinge",
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, -side],
                range=[-0.3, 2.8],
                damping=0.1,
                frictionloss=0.02,
            )
            joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            rgba = [*COLOURS[name], 1.0]
            hub_size, hub_pos = [HUB_RADIUS, HUB_HALF, 0], [0, 0, HUB_HALF]
            _geom(handle, name=f"tap_{name}_hub", type=cyl, pos=hub_pos, size=hub_size, rgba=rgba, mass=0.05)
            # The lever lies low on the hub, below the fingertips of the hub grasp.
            lever_size, lever_pos = [LEVER_LENGTH / 2, 0.008, 0.006], [-LEVER_LENGTH / 2 - 0.005, 0, 0.012]
            _geom(handle, name=f"tap_{name}_lever", type=box, pos=lever_pos, size=lever_size, rgba=rgba, mass=0.03)
            grasp_h = 2 * HUB_HALF - GRASP_BELOW_TOP
            handle.add_site(name=f"tap_{name}_grasp", pos=[0, 0, grasp_h], size=[0.005, 0, 0], group=4)

    def describe(self, variation: int) -> str:
        return f"turn {HANDLES[variation]} tap"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.handle = HANDLES[variation]

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        grasp_pos = self.site_pos(sim, f"tap_{self.handle}_grasp")
        # World yaw rate of the hand that turns the handle outwards (left: clockwise from above).
        turn = -TURN if self.handle == "left" else TURN
        azimuth = np.arctan2(grasp_pos[1] - ROBOT_BASE_POS[1], grasp_pos[0] - ROBOT_BASE_POS[0])
        start_yaw = WRIST_CENTRE_YAW + azimuth - turn / 2

        def grasp() -> tuple[np.ndarray, np.ndarray]:
            return self.site_pos(sim, f"tap_{self.handle}_grasp"), top_down_quat(start_yaw)

        def turned() -> tuple[np.ndarray, np.ndarray]:
            return self.site_pos(sim, f"tap_{self.handle}_grasp"), top_down_quat(start_yaw + turn)

        return [
            Waypoint("grasp_handle", grasp, gripper=0.0),
            Waypoint("turn_handle", turned, linear=True, ignore_collisions=True),
        ]

    def success(self, sim: PandaSim) -> bool:
        return abs(self.joint_pos(sim, f"tap_{self.handle}_hinge")) > TURNED

    def object_names(self) -> list[str]:
        names = [f"tap.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        for h in HANDLES:
            names += [f"tap_{h}.{c}" for c in ("x", "y", "z")] + [f"tap_{h}_hinge.q"]
        return names

    def object_state(self, sim: PandaSim) -> np.ndarray:
        parts = [self.body_pos(sim, "tap"), sim.data.xquat[self.body_id("tap")]]
        for h in HANDLES:
            parts.append(self.body_pos(sim, f"tap_{h}"))
            parts.append([self.joint_pos(sim, f"tap_{h}_hinge")])
        return np.concatenate(parts)
