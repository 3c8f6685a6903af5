"""close_jar: put the lid on the jar of the named colour (RLBench, 20 variations).

Two static jars (outer diameter 0.09 m, 0.11 m tall) and a free lid (diameter 0.074 m,
0.021 m tall, 1.0 kg). A jar is hollow (16 box walls and a floor, see :mod:`hollow`) with a
shoulder and a narrower neck (outer diameter 0.064, mouth 0.048 m; the spec gives only the
outer size): the lid lies flat on the neck rim if it lands within about 1 cm of the axis.
Variation v: the target jar (jar v % 2, as RLBench) is colour v, the other jar one of the
other 19 colours at random. The lid lies at the centre of a 0.30 x 0.30 m area
(RLBench: 0.33 x 0.37, trimmed so the area stays in reach at every task yaw); the jars are
sampled in the area with random yaw, 0.01 m apart, and at least 0.12 m from the lid.
Task yaw +-0.6 pi. The lid is round, so the hand's yaw is free: at the lid and at the jar it
is chosen so that the hand (0.21 m long along the finger axis, lower than the jars' tops at
the grasp and at the release) clears the other jar(s), through the +90 deg turn too.
Demo (6 key actions): 0.167 m above the lid, O; grasp it (TCP 3 mm above its centre, top
down), C, IC; lift to h 0.25; the lid 0.125 m above its place on the target jar (collision checked);
down until the lid is 2 mm above the neck, IC; the same point with the hand turned +90 deg,
IC, O (the lid drops onto the neck). Success: the lid's centre in a detection box on the
target jar's neck, and nothing grasped (RLBench's conditions).
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import yaw_quat_wxyz
from eril.sim.scene import ROBOT_BASE_POS
from eril.tasks.base import COLORS, Task, Waypoint, top_down_quat
from eril.tasks.hollow import add_hollow_cylinder

JAR_RADIUS, JAR_HEIGHT = 0.045, 0.11  # m
BODY_HEIGHT, SHOULDER = 0.095, 0.006  # m, the jar body's walls, the shoulder's thickness
NECK_RADIUS, NECK_WALL = 0.032, 0.008  # m
LID_RADIUS, LID_HALF_HEIGHT, LID_MASS = 0.037, 0.0105, 1.0
AREA_HALF = (0.15, 0.15)  # m
LID_CLEARANCE = 0.12  # m, jar axis to lid centre at least
GRASP_ABOVE_CENTRE = 0.003  # m, TCP above the lid centre at the grasp (fingertips 6 mm lower)
DROP_HEIGHT = 0.002  # m, lid bottom above the neck rim at the release
LIFT_H = 0.25  # m, TCP height after the grasp
DETECT_HALF = (0.015, 0.015, 0.01)  # m, half size of the detection box
HAND_HALF = (0.03, 0.105)  # m, half footprint of the hand (hand x, finger axis y), with margin


class CloseJar(Task):
    name = "close_jar"
    num_variations = 20
    rlbench_keyframes = 6.0
    yaw_symmetries = {"lid": 0.0, "jar0": 0.0, "jar1": 0.0}
    graspable = ("lid",)
    root_x = (0.25, 0.3)
    root_y = (-0.05, 0.05)
    root_yaw = (-0.6 * np.pi, 0.6 * np.pi)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        self.jar_geoms: list[list[str]] = []
        for i in range(2):
            jar = root.add_body(name=f"jar{i}", pos=[0.0, 0.15 * (2 * i - 1), 0.0])
            rgba = (0.5, 0.5, 0.5, 1.0)
            geoms = add_hollow_cylinder(jar, f"jar{i}_body", JAR_RADIUS, BODY_HEIGHT, 0.006, floor=0.006, rgba=rgba)
            geoms += add_hollow_cylinder(
                jar, f"jar{i}_shoulder", JAR_RADIUS, SHOULDER, JAR_RADIUS - NECK_RADIUS + NECK_WALL, z=BODY_HEIGHT
            )
            neck_height = JAR_HEIGHT - BODY_HEIGHT - SHOULDER
            geoms += add_hollow_cylinder(
                jar, f"jar{i}_neck", NECK_RADIUS, neck_height, NECK_WALL, z=BODY_HEIGHT + SHOULDER
            )
            self.jar_geoms.append(geoms)
            jar.add_site(
                name=f"jar{i}_detector",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0, 0, JAR_HEIGHT + LID_HALF_HEIGHT],
                size=list(DETECT_HALF),
                rgba=[0, 1, 0, 0.0],
            )
        lid = spec.worldbody.add_body(name="lid", pos=[0.25, 0.0, 0.8])
        lid.add_freejoint(name="lid_free")
        geom = lid.add_geom(
            name="lid_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[LID_RADIUS, LID_HALF_HEIGHT, 0],
            rgba=[0.6, 0.6, 0.62, 1],
            mass=LID_MASS,
        )
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def describe(self, variation: int) -> str:
        return f"close the {COLORS[variation][0]} jar"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.target = variation % 2
        other = int(rng.choice([c for c in range(len(COLORS)) if c != variation]))
        positions: list[np.ndarray] = []
        while len(positions) < 2:  # rejection sampling: apart from each other and from the lid
            p = rng.uniform(-np.array(AREA_HALF), np.array(AREA_HALF))
            if np.linalg.norm(p) >= LID_CLEARANCE and all(
                np.linalg.norm(p - q) >= 2 * JAR_RADIUS + 0.01 for q in positions
            ):
                positions.append(p)
        for i, p in enumerate(positions):
            body = self.body_id(f"jar{i}")
            sim.model.body_pos[body] = [p[0], p[1], 0.0]
            sim.model.body_quat[body] = yaw_quat_wxyz(rng.uniform(-np.pi, np.pi))
            colour = variation if i == self.target else other
            self.set_rgb(sim, self.jar_geoms[i], COLORS[colour][1])
        self.place_free(sim, "lid", (0.0, 0.0, LID_HALF_HEIGHT))

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        jar = f"jar{self.target}"

        def grasp_yaw() -> float:
            lid = self.body_pos(sim, "lid")
            jars = [self.body_pos(sim, f"jar{i}") for i in range(2)]
            return clear_yaw(lid, jars, preferred=float(np.arctan2(lid[1], lid[0] - ROBOT_BASE_POS[0])))

        def jar_yaw() -> float:
            # Yaw at the jar: the hand clears the other jar all through the +90 deg turn.
            here, other = self.body_pos(sim, jar), self.body_pos(sim, f"jar{1 - self.target}")
            radial = float(np.arctan2(here[1], here[0] - ROBOT_BASE_POS[0]))
            return clear_yaw(here, [other], preferred=radial - np.pi / 4, sweep=np.pi / 2)

        def over_lid(h: float) -> tuple[np.ndarray, np.ndarray]:
            mujoco.mj_kinematics(sim.model, sim.data)  # after a physics step, poses lag qpos by one
            return self.body_pos(sim, "lid") + [0, 0, h], top_down_quat(grasp_yaw())

        def tcp_for_lid(lid_target: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
            # The lid is welded to the hand: move the TCP by the lid's offset from its target.
            tcp = sim.observe()  # (runs the kinematics first)
            pos = tcp.tcp_position + lid_target - self.body_pos(sim, "lid")
            return pos, top_down_quat(yaw)

        def lift() -> tuple[np.ndarray, np.ndarray]:
            tcp = sim.observe()
            return np.array([*tcp.tcp_position[:2], self.root_pos[2] + LIFT_H]), tcp.tcp_quaternion

        def rest() -> np.ndarray:  # the lid's centre when it rests on the target neck
            return self.body_pos(sim, jar) + [0, 0, JAR_HEIGHT + LID_HALF_HEIGHT]

        return [
            Waypoint("above_lid", lambda: over_lid(0.167), gripper=1.0),
            Waypoint("grasp_lid", lambda: over_lid(GRASP_ABOVE_CENTRE), gripper=0.0, ignore_collisions=True),
            Waypoint("lift", lift, ignore_collisions=True),
            Waypoint("above_jar", lambda: tcp_for_lid(rest() + [0, 0, 0.125], jar_yaw())),
            Waypoint(
                "lid_on_jar", lambda: tcp_for_lid(rest() + [0, 0, DROP_HEIGHT], jar_yaw()), ignore_collisions=True
            ),
            Waypoint(
                "screw_lid",
                lambda: tcp_for_lid(rest() + [0, 0, DROP_HEIGHT], jar_yaw() + np.pi / 2),
                gripper=1.0,
                ignore_collisions=True,
            ),
        ]

    def success(self, sim: PandaSim) -> bool:
        lid = self.body_pos(sim, "lid")
        return self.inside_site(sim, f"jar{self.target}_detector", lid) and not self.is_grasped(sim)

    def state_bodies(self) -> list[str]:
        return ["lid", "jar0", "jar1"]


def clear_yaw(
    centre: np.ndarray, obstacles: list[np.ndarray], preferred: float, sweep: float = 0.0, radius: float = JAR_RADIUS
) -> float:
    """Top-down hand yaw [rad] over ``centre`` whose footprint clears round ``obstacles`` best.

    The hand (HAND_HALF, long along the finger axis) may turn from the yaw to yaw + ``sweep``;
    among yaws within +-pi/2 of ``preferred`` (the hand is symmetric under pi) the one with
    the largest clearance wins, the nearest to ``preferred`` if several clear by 1 cm.
    """
    best, best_score = preferred, -np.inf
    for offset in np.linspace(-np.pi / 2, np.pi / 2, 37):
        yaw = preferred + offset
        clearance = np.inf
        for turn in np.linspace(0.0, sweep, 7 if sweep else 1):
            c, s = np.cos(yaw + turn), np.sin(yaw + turn)
            for p in obstacles:
                d = np.asarray(p[:2]) - centre[:2]
                local = np.abs([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) - HAND_HALF
                outside = np.linalg.norm(np.maximum(local, 0.0)) + min(local.max(), 0.0)
                clearance = min(clearance, outside - radius)
        score = min(clearance, 0.01) - 1e-3 * abs(offset)
        if score > best_score:
            best, best_score = yaw, score
    return float(best)
