"""stack_cups: stack the other two cups in the cup of the named colour (RLBench, 20 variations).

Three free cups (0.139 m tall, rim diameter 0.094 m, 0.053 kg), hollow: 16 box walls 4 mm
thick on a floor (see :mod:`hollow`; they stand on the floor alone, which keeps the contact
count and the physics cost low). RLBench's cups are meshes; ours taper to a 0.070 m bottom
(5 deg) so that identical cups nest, each 0.052 m higher than the one below it.
Variation v: the base cup (cup1 of cup0..cup2) is colour v, the other two cups distinct
other colours at random. The cups are sampled in a 0.36 x 0.56 m area (RLBench: 0.40 x 0.60;
trimmed to stay in reach), 0.05 m apart (rim to rim), without rotation; no task yaw (the
spec is silent, and the area already spans the comfortable reach).
Demo (10 key actions), the cup nearer the hand (at the episode's start) first; RLBench's demo
takes them in a fixed order, which the scene does not show when the two cups are of random
colours. Per cup to stack: 0.068 m above the grasp point, O; grasp the wall
2 cm below the rim (TCP on the wall's mid-surface, top down, fingers across the wall, at a
wall's centre on the side where the fingers and hand clear the other cups), C; lift to
h 0.294, IC; above the base cup at h 0.317 (collision checked); down until the held cup is
4 cm above where it nests, IC, O (the taper centres it as it falls). RLBench lifts, carries
and releases both cups at the same heights; ours carry the second cup 0.052 m higher (it
passes over and nests on a taller stack) and release each where the fingers end above
the rim of the cup they let go, so that the next move can start in a straight line.
Success: the bottom centres of both stacked cups in a detection box inside the base cup,
and nothing grasped.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.sim.executor import PandaSim
from eril.sim.scene import ROBOT_BASE_POS
from eril.tasks.base import COLORS, Task, Waypoint, top_down_quat
from eril.tasks.hollow import add_hollow_cylinder

CUP_HEIGHT, RIM_RADIUS, BOTTOM_RADIUS = 0.139, 0.047, 0.035  # m, outer radii
WALL, N_WALLS, CUP_MASS = 0.004, 16, 0.053  # m, -, kg
TAPER = (RIM_RADIUS - BOTTOM_RADIUS) / CUP_HEIGHT  # outer radius gained per m of height
# m, how much higher a nested cup sits: WALL / TAPER = 0.046 for round walls; the polygon's
# corners hold it higher (measured, see tests/tasks/test_stack_cups.py).
NEST_STEP = 0.052
AREA_HALF = (0.18, 0.28)  # m
MIN_GAP = 0.05  # m, rim to rim
GRASP_BELOW_RIM = 0.02  # m
GRASP_RADIUS = RIM_RADIUS - TAPER * GRASP_BELOW_RIM - 0.5 * WALL  # m, mid-wall at the grasp height
LIFT_H, CARRY_H = 0.294, 0.317  # m, TCP heights
DROP = 0.04  # m, held cup above its nested rest at the release: the fingers end above its rim
# Half footprints (along the finger axis, across it) about the TCP, with margin [m]: the open
# fingers, and the hand, whose bottom is HAND_ABOVE_TCP above the TCP.
FINGERS_HALF, HAND_HALF, HAND_ABOVE_TCP = (0.06, 0.015), (0.105, 0.03), 0.045
DETECT_HALF = (0.015, 0.015, 0.5 * CUP_HEIGHT)  # m, detection box inside the base cup
BASE = 1  # index of the base cup
STACKED = (0, 2)


class StackCups(Task):
    name = "stack_cups"
    num_variations = 20
    rlbench_keyframes = 10.0
    yaw_symmetries = {"cup0": 0.0, "cup1": 0.0, "cup2": 0.0}
    graspable = ("cup0", "cup1", "cup2")
    root_x = (0.27, 0.3)
    root_y = (-0.03, 0.03)
    root_yaw = (0.0, 0.0)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        self.cup_geoms: list[list[str]] = []
        for i in range(3):
            cup = spec.worldbody.add_body(name=f"cup{i}", pos=[0.25, 0.15 * (i - 1), 0.8])
            cup.add_freejoint(name=f"cup{i}_free")
            self.cup_geoms.append(
                add_hollow_cylinder(
                    cup,
                    f"cup{i}",
                    BOTTOM_RADIUS,
                    CUP_HEIGHT,
                    WALL,
                    floor=WALL,
                    top_radius=RIM_RADIUS,
                    n_walls=N_WALLS,
                    mass=CUP_MASS,
                    stand_on_floor=True,
                )
            )
            cup.add_site(
                name=f"cup{i}_detector",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0, 0, 0.5 * CUP_HEIGHT],
                size=list(DETECT_HALF),
                rgba=[0, 1, 0, 0.0],
            )

    def describe(self, variation: int) -> str:
        return f"stack the other cups on top of the {COLORS[variation][0]} cup"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        others = rng.choice([c for c in range(len(COLORS)) if c != variation], size=2, replace=False)
        colours = [int(others[0]), variation, int(others[1])]
        positions: list[np.ndarray] = []
        while len(positions) < 3:  # rejection sampling with the minimum gap
            p = rng.uniform(-np.array(AREA_HALF), np.array(AREA_HALF))
            if all(np.linalg.norm(p - q) >= 2 * RIM_RADIUS + MIN_GAP for q in positions):
                positions.append(p)
        for i, (p, c) in enumerate(zip(positions, colours, strict=True)):
            self.place_free(sim, f"cup{i}", (p[0], p[1], 0.0005))
            self.set_rgb(sim, self.cup_geoms[i], COLORS[c][1])
        # Decided once per episode (and kept by snapshots, as a task attribute): waypoints() is
        # also called mid-episode (diagnosis, recovery labels), where the hand is elsewhere.
        self.order = self.stacking_order(sim)

    def grasp_direction(self, sim: PandaSim, cup: str) -> float:
        """Angle [rad] of the grasp point from the cup's axis: a wall's centre, clear of the other cups."""
        centre = self.body_pos(sim, cup)
        hand_bottom = centre[2] + CUP_HEIGHT - GRASP_BELOW_RIM + HAND_ABOVE_TCP
        to_robot = float(np.arctan2(ROBOT_BASE_POS[1] - centre[1], ROBOT_BASE_POS[0] - centre[0]))
        best, best_score = 0.0, -np.inf
        for k in range(N_WALLS):
            theta = self.body_yaw(sim, cup) + 2 * np.pi * k / N_WALLS
            c, s = np.cos(theta), np.sin(theta)
            tcp = centre[:2] + GRASP_RADIUS * np.array([c, s])
            clearance = np.inf
            for i in range(3):
                other = self.body_pos(sim, f"cup{i}")
                if f"cup{i}" == cup:
                    continue
                d = other[:2] - tcp
                along, across = abs(c * d[0] + s * d[1]), abs(-s * d[0] + c * d[1])
                # A stack taller than the hand's bottom meets the hand, a lower cup only the fingers.
                tall = other[2] + CUP_HEIGHT > hand_bottom
                half = HAND_HALF if tall else FINGERS_HALF
                local = np.array([along - half[0], across - half[1]])
                outside = np.linalg.norm(np.maximum(local, 0.0)) + min(local.max(), 0.0)
                clearance = min(clearance, outside - RIM_RADIUS)
            # Clear by 2 cm, then prefer the side facing the robot.
            score = min(clearance, 0.02) - 1e-3 * abs(np.angle(np.exp(1j * (theta - to_robot))))
            if score > best_score:
                best, best_score = theta, score
        return best

    def stacking_order(self, sim: PandaSim) -> list[int]:
        """The indices of the cups to stack, the one nearer the TCP (in xy) first (at reset: ``order``).

        A rule the scene shows: the demos took cup0 first, but cup0 and cup2 are both of a
        random other colour, so which one a demo took first was a coin the policy could not see
        (the full model's heatmaps split between the two cups at the first pre-grasp)."""
        tcp = sim.observe().tcp_position[:2]  # (runs the kinematics first)
        return sorted(STACKED, key=lambda i: float(np.linalg.norm(self.body_pos(sim, f"cup{i}")[:2] - tcp)))

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        out = []
        for n, i in enumerate(self.order):
            cup = f"cup{i}"

            def grasp_pose(cup: str = cup, h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
                mujoco.mj_kinematics(sim.model, sim.data)  # after a physics step, poses lag qpos by one
                theta = self.grasp_direction(sim, cup)
                point = self.body_pos(sim, cup) + GRASP_RADIUS * np.array([np.cos(theta), np.sin(theta), 0.0])
                point[2] += CUP_HEIGHT - GRASP_BELOW_RIM + h
                return point, top_down_quat(theta - np.pi / 2)  # fingers close along the radius

            def lift(n: int = n) -> tuple[np.ndarray, np.ndarray]:
                tcp = sim.observe()
                h = LIFT_H + n * NEST_STEP
                return np.array([*tcp.tcp_position[:2], self.root_pos[2] + h]), tcp.tcp_quaternion

            def over_base(cup: str = cup, n: int = n, bottom_h: float | None = None) -> tuple[np.ndarray, np.ndarray]:
                # The cup is welded to the hand: move the TCP by the cup's offset from its target.
                tcp = sim.observe()  # (runs the kinematics first)
                pos = tcp.tcp_position + self.body_pos(sim, f"cup{BASE}") - self.body_pos(sim, cup)
                if bottom_h is None:
                    pos[2] = self.root_pos[2] + CARRY_H + n * NEST_STEP
                else:
                    pos[2] += bottom_h  # the held cup's bottom that high above the base cup's
                return pos, tcp.tcp_quaternion

            release_h = (n + 1) * NEST_STEP + DROP
            out += [
                Waypoint(f"above_cup{i}", lambda cup=cup: grasp_pose(cup, 0.068), gripper=1.0),
                Waypoint(f"grasp_cup{i}", lambda cup=cup: grasp_pose(cup), gripper=0.0),
                Waypoint(f"lift_cup{i}", lift, ignore_collisions=True),
                Waypoint(f"over_base_cup{i}", lambda cup=cup: over_base(cup)),
                Waypoint(
                    f"into_base_cup{i}",
                    lambda cup=cup, h=release_h: over_base(cup, bottom_h=h),
                    gripper=1.0,
                    ignore_collisions=True,
                ),
            ]
        return out

    def success(self, sim: PandaSim) -> bool:
        site = f"cup{BASE}_detector"
        inside = all(self.inside_site(sim, site, self.body_pos(sim, f"cup{i}")) for i in STACKED)
        return inside and not self.is_grasped(sim)

    def state_bodies(self) -> list[str]:
        return list(self.graspable)
