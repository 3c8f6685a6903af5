"""light_bulb_in: screw the bulb from the holder of the named colour into the lamp (RLBench, 20 variations).

A static lamp (base diameter 0.094 m, 0.273 m tall): base disc, pole and a hollow socket on
top (outer diameter 0.051 m, mouth 0.041 m, 0.036 m deep). Two static holders (diameter
0.099 m, 0.074 m tall, a 0.032 m hole) each hold a free bulb (1.0 kg, 0.106 m tall): a
glass sphere (diameter 0.068 m) on a screw base (diameter 0.028 m, 0.038 m below the
sphere). The holder's floor sits 0.044 m up, so that the glass stands 1 cm clear of the
holder's rim and the fingers reach the glass's equator well above the holder.
Variation v: the target holder (holder v % 2) is colour v, the other one of the other 19
colours at random. The lamp sits at (0, -0.16) in the task frame; the holders are sampled
with random yaw in a 0.28 x 0.24 m area beside it (RLBench: 0.33 x 0.30; trimmed to stay in
reach), 0.02 m apart (rim to rim) and 0.14 m from the lamp's axis (so that the hand, 0.21 m
long along the finger axis, clears the lamp's pole and socket at any yaw). Task yaw +-pi/4
(the spec is silent; lamp and holders stay in reach).
Demo (7 key actions; when held, the TCP is 8 mm above the glass centre, RLBench's 1 cm, and
our pad tips, 9 mm past the TCP, reach just below the glass's equator): 0.15 m above the
bulb, O; grasp, C, IC; via point at h 0.421, IC; the screw base 0.07 m above the socket
(collision checked); down to 6 mm above the rim, IC; down to 6 mm above the socket floor
turning +2.89 rad (the "screw"), IC, O (the bulb drops into the socket); retreat to
h 0.421. The wrist's yaw is chosen so that the +2.89 rad turn stays inside joint 7's range.
Success: the target bulb's screw base in the socket's detection box, and nothing grasped.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import wxyz_to_mat
from eril.sim.scene import ROBOT_BASE_POS
from eril.tasks.base import COLORS, Task, Waypoint, top_down_quat
from eril.tasks.hollow import add_hollow_cylinder

LAMP_XY = (0.0, -0.16)  # m, root frame
LAMP_BASE_RADIUS, LAMP_BASE_HEIGHT, POLE_RADIUS = 0.047, 0.02, 0.012  # m
SOCKET_RADIUS, SOCKET_WALL, SOCKET_DEPTH, SOCKET_FLOOR = 0.0255, 0.005, 0.036, 0.004  # m
LAMP_HEIGHT = 0.273  # m, the socket rim
SOCKET_BOTTOM = LAMP_HEIGHT - SOCKET_DEPTH - SOCKET_FLOOR  # m, where the socket starts
HOLDER_RADIUS, HOLDER_HEIGHT, HOLDER_HOLE, HOLDER_FLOOR = 0.0495, 0.074, 0.016, 0.044  # m
GLASS_RADIUS, BASE_RADIUS, BASE_LENGTH = 0.034, 0.014, 0.038  # m: bulb glass, screw base below it
BULB_MASS = 1.0  # kg
GLASS_ABOVE_BASE = BASE_LENGTH + GLASS_RADIUS  # m, glass centre above the base's bottom
GRASP_ABOVE_GLASS = 0.008  # m, TCP above the glass centre when held
AREA_CENTRE, AREA_HALF = (0.0, 0.04), (0.14, 0.12)  # m, holder spawn area (root frame)
HOLDER_SPACING, LAMP_CLEARANCE = 2 * HOLDER_RADIUS + 0.02, 0.14  # m
VIA_H = 0.421  # m, TCP height of the via and retreat points
SCREW_TURN = 2.89  # rad
DETECT_HALF = (0.008, 0.008, 0.012)  # m, half size of the socket's detection box
DETECT_H = SOCKET_BOTTOM + SOCKET_FLOOR + 0.5 * BASE_LENGTH  # m, the base's centre when seated


class LightBulbIn(Task):
    name = "light_bulb_in"
    num_variations = 20
    rlbench_keyframes = 7.0
    yaw_symmetries = {"bulb0": 0.0, "bulb1": 0.0, "holder0": 0.0, "holder1": 0.0}
    graspable = ("bulb0", "bulb1")
    root_x = (0.25, 0.3)
    root_y = (-0.05, 0.05)
    root_yaw = (-np.pi / 4, np.pi / 4)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        grey = (0.55, 0.55, 0.58, 1.0)
        lamp = root.add_body(name="lamp", pos=[*LAMP_XY, 0.0])
        for name, radius, z0, z1 in (
            ("lamp_base", LAMP_BASE_RADIUS, 0.0, LAMP_BASE_HEIGHT),
            ("lamp_pole", POLE_RADIUS, LAMP_BASE_HEIGHT, SOCKET_BOTTOM + 0.001),
        ):
            geom = lamp.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[radius, 0.5 * (z1 - z0), 0],
                pos=[0, 0, 0.5 * (z0 + z1)],
                rgba=list(grey),
            )
            geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
        height = LAMP_HEIGHT - SOCKET_BOTTOM
        add_hollow_cylinder(
            lamp, "socket", SOCKET_RADIUS, height, SOCKET_WALL, floor=SOCKET_FLOOR, z=SOCKET_BOTTOM, rgba=grey
        )
        lamp.add_site(
            name="socket_detector",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, DETECT_H],
            size=list(DETECT_HALF),
            rgba=[0, 1, 0, 0.0],
        )
        self.holder_geoms: list[list[str]] = []
        for i in range(2):
            holder = root.add_body(name=f"holder{i}", pos=[0.15 * (2 * i - 1), 0.05, 0.0])
            self.holder_geoms.append(
                add_hollow_cylinder(
                    holder,
                    f"holder{i}",
                    HOLDER_RADIUS,
                    HOLDER_HEIGHT,
                    HOLDER_RADIUS - HOLDER_HOLE,
                    floor=HOLDER_FLOOR,
                    n_walls=12,
                )
            )
            bulb = spec.worldbody.add_body(name=f"bulb{i}", pos=[0.25, 0.1 * i, 0.9])
            bulb.add_freejoint(name=f"bulb{i}_free")
            # Origin at the glass centre; the mass is shared by volume (glass about 90 %).
            base_half = 0.5 * (BASE_LENGTH + 0.008)  # the base reaches 8 mm into the glass
            parts = (
                ("glass", mujoco.mjtGeom.mjGEOM_SPHERE, [GLASS_RADIUS, 0, 0], 0.0, (1.0, 1.0, 0.85, 1.0)),
                (
                    "base",
                    mujoco.mjtGeom.mjGEOM_CYLINDER,
                    [BASE_RADIUS, base_half, 0],
                    -GLASS_ABOVE_BASE + base_half,
                    grey,
                ),
            )
            volumes = (4 / 3 * np.pi * GLASS_RADIUS**3, np.pi * BASE_RADIUS**2 * 2 * base_half)
            for (part, kind, size, z, rgba), volume in zip(parts, volumes, strict=True):
                geom = bulb.add_geom(name=f"bulb{i}_{part}", type=kind, size=size, pos=[0, 0, z], rgba=list(rgba))
                geom.mass = BULB_MASS * volume / sum(volumes)
                geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
            bulb.add_site(name=f"bulb{i}_base", pos=[0, 0, -GLASS_ABOVE_BASE + 0.5 * BASE_LENGTH], size=[0.003, 0, 0])

    def describe(self, variation: int) -> str:
        return f"screw in the {COLORS[variation][0]} light bulb"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.target = variation % 2
        other = int(rng.choice([c for c in range(len(COLORS)) if c != variation]))
        positions: list[np.ndarray] = []
        while len(positions) < 2:  # rejection sampling: apart from each other and from the lamp
            p = np.array(AREA_CENTRE) + rng.uniform(-np.array(AREA_HALF), np.array(AREA_HALF))
            if np.linalg.norm(p - LAMP_XY) >= LAMP_CLEARANCE and all(
                np.linalg.norm(p - q) >= HOLDER_SPACING for q in positions
            ):
                positions.append(p)
        for i, p in enumerate(positions):
            body = self.body_id(f"holder{i}")
            yaw = rng.uniform(-np.pi, np.pi)
            sim.model.body_pos[body] = [p[0], p[1], 0.0]
            sim.model.body_quat[body] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            self.set_rgb(sim, self.holder_geoms[i], COLORS[variation if i == self.target else other][1])
            self.place_free(sim, f"bulb{i}", (p[0], p[1], HOLDER_FLOOR + GLASS_ABOVE_BASE), yaw)

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        bulb = f"bulb{self.target}"

        def wrist_yaw() -> float:
            # Top-down, joint 7 is about q1 + pi/4 - yaw: start the screw at q7 = +1.45 rad,
            # so that the +2.89 rad turn ends at -1.44 (joint 7 range +-2.90).
            socket = self.site_pos(sim, "socket_detector")
            return float(np.arctan2(socket[1], socket[0] - ROBOT_BASE_POS[0]) + np.pi / 4 - 0.5 * SCREW_TURN)

        def above_bulb(h: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
            mujoco.mj_kinematics(sim.model, sim.data)  # after a physics step, poses lag qpos by one
            return self.body_pos(sim, bulb) + [0, 0, h], top_down_quat(wrist_yaw())

        def via() -> tuple[np.ndarray, np.ndarray]:
            tcp = sim.observe()
            return np.array([*tcp.tcp_position[:2], self.root_pos[2] + VIA_H]), tcp.tcp_quaternion

        def base_to(h: float, turn: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
            # The bulb is welded to the hand: move the TCP by the base's offset from its target.
            tcp = sim.observe()  # (runs the kinematics first)
            socket = self.site_pos(sim, "socket_detector")
            bottom = self.site_pos(sim, f"{bulb}_base") - 0.5 * BASE_LENGTH * self.bulb_axis(sim, bulb)
            target = np.array([socket[0], socket[1], self.root_pos[2] + h])
            return tcp.tcp_position + target - bottom, top_down_quat(wrist_yaw() + turn)

        floor = SOCKET_BOTTOM + SOCKET_FLOOR
        return [
            Waypoint("above_bulb", above_bulb, gripper=1.0),
            Waypoint("grasp_bulb", lambda: above_bulb(GRASP_ABOVE_GLASS), gripper=0.0, ignore_collisions=True),
            Waypoint("lift", via, ignore_collisions=True),
            Waypoint("above_socket", lambda: base_to(LAMP_HEIGHT + 0.07)),
            Waypoint("into_socket", lambda: base_to(LAMP_HEIGHT + 0.006), ignore_collisions=True),
            Waypoint("screw", lambda: base_to(floor + 0.006, SCREW_TURN), gripper=1.0, ignore_collisions=True),
            Waypoint("retreat", via, ignore_collisions=True),
        ]

    def bulb_axis(self, sim: PandaSim, bulb: str) -> np.ndarray:
        """The bulb's axis (world unit vector, base to glass)."""
        return wxyz_to_mat(sim.data.xquat[self.body_id(bulb)])[:, 2]

    def success(self, sim: PandaSim) -> bool:
        base = self.site_pos(sim, f"bulb{self.target}_base")
        return self.inside_site(sim, "socket_detector", base) and not self.is_grasped(sim)

    def state_bodies(self) -> list[str]:
        return ["bulb0", "bulb1", "holder0", "holder1"]
