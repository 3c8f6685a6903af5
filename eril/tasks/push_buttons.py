"""push_buttons: press n of 3 buttons in the order of their colours (RLBench, 50 variations).

Each button: a static base 0.10 x 0.10 x 0.021 m and a round plate (diameter 0.056 m) on a
spring prismatic joint (250 N/m, 6.25 N s/m, 1 cm travel); pressed at 1 mm depression. The
plate turns from red to green when pressed. Variation v: n = v % 3 + 1 buttons to press;
colour triple number v // 3 (17 triples of RLBench's colours). The buttons are placed in a
0.40 x 0.60 m area (RLBench: 0.52 x 0.68; trimmed so every button stays in the Panda's reach
at every task yaw), at least 0.1 m apart, with random yaw.
Demo: per button, 0.083 m above the plate with the gripper closed to 10 %, then down to 5 mm
above it (collisions ignored), n times. Success: the first n presses are buttons 0..n-1 in order.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.tasks.base import COLORS, Task, Waypoint, top_down_quat

N_BUTTONS = 3
BASE_HALF = (0.05, 0.05, 0.0105)
PLATE_RADIUS, PLATE_HALF_HEIGHT = 0.028, 0.005
PLATE_TOP = 2 * BASE_HALF[2] + 2 * PLATE_HALF_HEIGHT  # m above the table, at rest
PRESSED_DEPTH = 0.001  # m
SPRING_STIFFNESS = 250.0  # N/m
PLATE_MASS = 0.02  # kg
# RLBench presses 0.076 m down from 0.083 m above; our fingertips reach 9 mm past the TCP,
# so the TCP stops 5 mm above the plate: fingertips 4 mm in, beyond the 1 mm threshold.
PRESS_HEIGHT = 0.005  # m, TCP above the plate top at the press
AREA_HALF = (0.20, 0.30)  # m, half extents of the spawn area in the root frame
RED, GREEN = (0.9, 0.1, 0.1), (0.1, 0.9, 0.1)


def colour_triple(index: int) -> tuple[int, int, int]:
    """Three distinct colour indices for colour triple ``index`` (0..16)."""
    return index % 20, (index + 7) % 20, (index + 13) % 20


class PushButtons(Task):
    name = "push_buttons"
    num_variations = 50
    rlbench_keyframes = 3.8
    root_x = (0.2, 0.3)
    root_y = (-0.05, 0.05)
    root_yaw = (-np.pi / 8, np.pi / 8)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        for i in range(N_BUTTONS):
            button = root.add_body(name=f"button{i}", pos=[0.0, 0.15 * (i - 1), 0.0])
            base = button.add_geom(
                name=f"button{i}_base",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0, 0, BASE_HALF[2]],
                size=list(BASE_HALF),
                rgba=[0.5, 0.5, 0.5, 1],
            )
            base.contype, base.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
            plate = button.add_body(name=f"button{i}_plate", pos=[0, 0, 2 * BASE_HALF[2] + PLATE_HALF_HEIGHT])
            joint = plate.add_joint(
                name=f"button{i}_press",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[0, 0, 1],
                range=[-0.01, 0.0],
                stiffness=SPRING_STIFFNESS,
                damping=6.25,
            )
            # Pre-load the spring by the plate's weight so that it rests at 0 (not 0.8 mm in).
            joint.springref = PLATE_MASS * 9.81 / SPRING_STIFFNESS
            joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            geom = plate.add_geom(
                name=f"button{i}_plate_geom",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[PLATE_RADIUS, PLATE_HALF_HEIGHT, 0],
                rgba=[*RED, 1],
                mass=PLATE_MASS,
            )
            geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def describe(self, variation: int) -> str:
        n = variation % 3 + 1
        names = [COLORS[c][0] for c in colour_triple(variation // 3)[:n]]
        return "push the " + ", then the ".join(names) + " button"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.n_press = variation % 3 + 1
        positions: list[np.ndarray] = []
        while len(positions) < N_BUTTONS:  # rejection sampling with a 0.1 m minimum distance
            p = rng.uniform(-np.array(AREA_HALF), np.array(AREA_HALF))
            if all(np.linalg.norm(p - q) >= 0.1 for q in positions):
                positions.append(p)
        for i, (p, c) in enumerate(zip(positions, colour_triple(variation // 3), strict=True)):
            body = self.body_id(f"button{i}")
            sim.model.body_pos[body] = [p[0], p[1], 0.0]
            yaw = rng.uniform(-np.pi, np.pi)
            sim.model.body_quat[body] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            self.set_rgb(sim, [f"button{i}_base"], COLORS[c][1])
            self.set_rgb(sim, [f"button{i}_plate_geom"], RED)
        self.pressed_order: list[int] = []

    def on_tick(self, sim: PandaSim) -> None:
        for i in range(N_BUTTONS):
            if i not in self.pressed_order and self.joint_pos(sim, f"button{i}_press") < -PRESSED_DEPTH:
                self.pressed_order.append(i)
                self.set_rgb(sim, [f"button{i}_plate_geom"], GREEN)

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        out = []
        for i in range(self.n_press):

            def above(i: int = i, h: float = 0.083) -> tuple[np.ndarray, np.ndarray]:
                top = self.body_pos(sim, f"button{i}") + [0, 0, PLATE_TOP]
                return top + [0, 0, h], top_down_quat(self.gripper_yaw())

            def press(i: int = i) -> tuple[np.ndarray, np.ndarray]:
                return above(i, PRESS_HEIGHT)

            out.append(Waypoint(f"above_button{i}", above, gripper=0.1, ignore_collisions=True))
            out.append(Waypoint(f"press_button{i}", press, ignore_collisions=True))
        return out

    def success(self, sim: PandaSim) -> bool:
        self.on_tick(sim)
        return self.pressed_order[: self.n_press] == list(range(self.n_press))

    def object_names(self) -> list[str]:
        return [f"button{i}.{c}" for i in range(N_BUTTONS) for c in ("x", "y", "z", "press")]

    def object_state(self, sim: PandaSim) -> np.ndarray:
        parts = []
        for i in range(N_BUTTONS):
            parts.append(self.body_pos(sim, f"button{i}"))
            parts.append([self.joint_pos(sim, f"button{i}_press")])
        return np.concatenate(parts)
