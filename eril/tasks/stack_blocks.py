"""stack_blocks: stack N blocks of the target colour on the green platform (RLBench, 60 variations).

Objects as RLBench: 4 target and 4 distractor cubes (0.05 m, 0.125 kg, graspable) and a static
green platform 0.075 x 0.075 x 0.05 m. Variation v: target colour v // 3 (RLBench's 20), N =
v % 3 + 2 blocks to stack; the distractors share one other colour, drawn per episode. The 8
blocks are placed with random yaw in a 0.36 x 0.50 m area around the platform (RLBench's
boundary is wider; trimmed to the Panda's comfortable reach), at least 0.1 m from each other
and from the platform centre.
Demo, per block k (targets 0..N-1): 0.10 m above the block, grasp yaw chosen with ``near_yaw``
among the cube's four faces so the wrist turns least (near the tower, among the two whose
finger axis keeps the 0.2 m wide hand off the tower); down to the block centre, close, IC; up
0.20 m (higher if the tower needs it), IC; above the stack with the block aligned to the
platform (again the nearest of the four yaws); down until the block bottom is 5 mm above the
top of the stack, open, IC; back up (skipped for the last block). RLBench releases each block
from a fixed height (platform + 0.08 + 0.06 k, a drop of up to 4 cm); we release it just above
the measured top of the stack so the tower stays stable and aligned.
Success: at least N target block centres in a thin column (0.06 x 0.06 m) above the platform,
and nothing grasped.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import wxyz_to_mat, xyzw_to_wxyz
from eril.tasks.base import COLORS, TABLE_Z, Task, Waypoint, near_yaw, top_down_quat

N_TARGETS, N_DISTRACTORS = 4, 4
BLOCK_HALF = 0.025  # m
BLOCK_MASS = 0.125  # kg
PLATFORM_HALF = (0.0375, 0.0375, 0.025)  # m
PLATFORM_GREEN = (0.1, 0.6, 0.1)
AREA_HALF = (0.18, 0.25)  # m, spawn area half extents (root frame)
MIN_DISTANCE = 0.1  # m
ABOVE = 0.10  # m, approach height above a block
LIFT = 0.20  # m
HOVER = 0.05  # m, above the release point
RELEASE_GAP = 0.005  # m, block bottom above the stack top at release
COLUMN_HALF = (0.03, 0.03, 0.13)  # m, detection column above the platform
TOWER_CLEARANCE = 0.17  # m, block-to-platform distance below which the hand could hit the tower


def block_names() -> list[str]:
    return [f"target{i}" for i in range(N_TARGETS)] + [f"distractor{i}" for i in range(N_DISTRACTORS)]


class StackBlocks(Task):
    name = "stack_blocks"
    num_variations = 60
    rlbench_keyframes = 14.6
    yaw_symmetries = {**{f"target{i}": np.pi / 2 for i in range(4)}, **{f"distractor{i}": np.pi / 2 for i in range(4)}}
    graspable = tuple(block_names())
    root_x = (0.26, 0.30)
    root_y = (-0.03, 0.03)
    root_yaw = (-np.pi / 12, np.pi / 12)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        platform = root.add_body(name="platform")
        geom = platform.add_geom(
            name="platform_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, PLATFORM_HALF[2]],
            size=list(PLATFORM_HALF),
            rgba=[*PLATFORM_GREEN, 1],
        )
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
        platform.add_site(
            name="stack_column",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, 2 * PLATFORM_HALF[2] + COLUMN_HALF[2]],
            size=list(COLUMN_HALF),
            rgba=[0, 1, 0, 0.1],
            group=4,
        )
        for i, name in enumerate(block_names()):
            body = spec.worldbody.add_body(name=name, pos=[0.5, -0.4 + 0.1 * i, TABLE_Z + BLOCK_HALF])
            body.add_freejoint(name=f"{name}_free")
            g = body.add_geom(
                name=f"{name}_geom",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[BLOCK_HALF] * 3,
                mass=BLOCK_MASS,
                rgba=[0.5, 0.5, 0.5, 1],
            )
            g.contype, g.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def describe(self, variation: int) -> str:
        n = variation % 3 + 2
        return f"stack {n} {COLORS[variation // 3][0]} blocks"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.n_stack = variation % 3 + 2
        target = variation // 3
        distractor = int(rng.choice([c for c in range(len(COLORS)) if c != target]))
        names = block_names()
        for name in names:
            colour = target if name.startswith("target") else distractor
            self.set_rgb(sim, [f"{name}_geom"], COLORS[colour][1])
        positions = self._sample_positions(rng, len(names))
        for name, p in zip(names, positions, strict=True):
            self.place_free(sim, name, (p[0], p[1], BLOCK_HALF), rng.uniform(-np.pi, np.pi))

    @staticmethod
    def _sample_positions(rng: np.random.Generator, n: int) -> list[np.ndarray]:
        """``n`` points in the area, MIN_DISTANCE from each other and from the platform (origin)."""
        while True:  # restart on the rare dead end of sequential rejection sampling
            points: list[np.ndarray] = [np.zeros(2)]
            for _ in range(200 * n):
                p = rng.uniform(-np.array(AREA_HALF), np.array(AREA_HALF))
                if all(np.linalg.norm(p - q) >= MIN_DISTANCE for q in points):
                    points.append(p)
                    if len(points) == n + 1:
                        return points[1:]

    # ------------------------------------------------------------------ demo
    def _tcp(self, sim: PandaSim) -> tuple[np.ndarray, np.ndarray]:
        site = self.scene.robot.tcp_site
        return sim.data.site_xpos[site].copy(), sim.data.site_xmat[site].reshape(3, 3).copy()

    def _hand_yaw(self, sim: PandaSim) -> float:
        rot = self._tcp(sim)[1]
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    def _grasp_yaw(self, sim: PandaSim, name: str) -> float:
        """Top-down grasp yaw of a block: the face pair the wrist turns least for.

        Near the tower the hand (0.2 m along the finger axis) must not reach over it: then
        only the face pair whose finger axis is across the line to the platform will do.
        """
        yaw, reference = self.body_yaw(sim, name), self._hand_yaw(sim)
        to_platform = (self.to_world((0.0, 0.0, 0.0)) - self.body_pos(sim, name))[:2]
        if np.linalg.norm(to_platform) > TOWER_CLEARANCE:
            return near_yaw(yaw, reference, np.pi / 2)
        direction = to_platform / np.linalg.norm(to_platform)
        across = min((yaw, yaw + np.pi / 2), key=lambda a: abs(np.dot([-np.sin(a), np.cos(a)], direction)))
        return near_yaw(across, reference, np.pi)

    def _stack_top(self, sim: PandaSim, k: int) -> float:
        """World z of the top of the stack before block k is placed."""
        if k == 0:
            return float(self.root_pos[2] + 2 * PLATFORM_HALF[2])
        return float(self.body_pos(sim, f"target{k - 1}")[2] + BLOCK_HALF)

    def _release_pose(self, sim: PandaSim, k: int, hover: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose that puts held block k centred and aligned on the stack, ``hover`` m above release."""
        name = f"target{k}"
        tcp, rot = self._tcp(sim)
        offset = rot.T @ (self.body_pos(sim, name) - tcp)  # block centre in the hand frame
        relative_yaw = self.body_yaw(sim, name) - self._hand_yaw(sim)
        yaw = near_yaw(self.root_yaw_rad - relative_yaw, self._hand_yaw(sim), np.pi / 2)
        quat = top_down_quat(yaw)
        centre = self.to_world((0.0, 0.0, 0.0))
        centre[2] = self._stack_top(sim, k) + RELEASE_GAP + BLOCK_HALF + hover
        return centre - wxyz_to_mat(xyzw_to_wxyz(quat)) @ offset, quat

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        out = []
        for k in range(self.n_stack):
            name = f"target{k}"

            def above(name: str = name, h: float = ABOVE) -> tuple[np.ndarray, np.ndarray]:
                return self.body_pos(sim, name) + [0, 0, h], top_down_quat(self._grasp_yaw(sim, name))

            def grasp(name: str = name) -> tuple[np.ndarray, np.ndarray]:
                return self.body_pos(sim, name), top_down_quat(self._hand_yaw(sim))

            def lift(k: int = k) -> tuple[np.ndarray, np.ndarray]:
                tcp, _ = self._tcp(sim)
                z = max(tcp[2] + LIFT, self._release_pose(sim, k, HOVER)[0][2])
                return np.array([tcp[0], tcp[1], z]), top_down_quat(self._hand_yaw(sim))

            def over_stack(k: int = k) -> tuple[np.ndarray, np.ndarray]:
                return self._release_pose(sim, k, HOVER)

            def release(k: int = k) -> tuple[np.ndarray, np.ndarray]:
                return self._release_pose(sim, k, 0.0)

            def back_up() -> tuple[np.ndarray, np.ndarray]:
                tcp, _ = self._tcp(sim)
                return tcp + [0, 0, HOVER], top_down_quat(self._hand_yaw(sim))

            out += [
                Waypoint(f"above_{name}", above, gripper=1.0),
                Waypoint(f"grasp_{name}", grasp, gripper=0.0, linear=True, ignore_collisions=True),
                Waypoint(f"lift_{name}", lift, ignore_collisions=True),
                Waypoint(f"over_stack{k}", over_stack, ignore_collisions=True),
                Waypoint(f"release_{name}", release, gripper=1.0, linear=True, ignore_collisions=True),
            ]
            if k < self.n_stack - 1:
                out.append(Waypoint(f"back_up{k}", back_up, ignore_collisions=True))
        return out

    def success(self, sim: PandaSim) -> bool:
        stacked = sum(self.inside_site(sim, "stack_column", self.body_pos(sim, f"target{i}")) for i in range(N_TARGETS))
        return stacked >= self.n_stack and not self.is_grasped(sim)

    def state_bodies(self) -> list[str]:
        return [*self.graspable, "platform"]
