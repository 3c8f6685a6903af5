"""sweep_to_dustpan_of_size: sweep the dirt into the tall or the short dustpan (RLBench, 2 variations).

Objects as RLBench: a broom (0.445 kg, graspable) with a 0.26 x 0.04 x 0.04 m head and a
0.011 x 0.011 x 0.60 m handle tilted 25 deg from the vertical, standing on its head with the
handle leaning on a post; 5 dirt cubes of 1 cm; a tall dustpan (0.27 x 0.22 m footprint, tall
back wall and a long handle) and a short one (0.16 x 0.13 m, low walls), both static, facing
the dirt from either side (+y tall, -y short in the root frame). Variation 0: tall, 1: short.
As in RLBench only the task frame is randomised, plus the dirt: 5 cubes in a 6 x 6 cm patch
at the centre, at least 1.5 cm apart, random yaw.
Our choices: a dustpan is a floor plate that rises at 4 deg from the table (its mouth edge
flush with the table, so dirt slides in) with side walls that start 4 cm behind the mouth
(the lip) and a back wall; the broom head, wider than the short pan, enters the lip only.
The dirt (10 g each) has friction 0.35 against everything (geom priority), so that the
broom head's face slides it instead of tipping it.
Demo (5 key actions, RLBench's about 4.6): 8.3 cm before the handle's grasp point (0.325 m
above the table), approaching from above at 70 deg down; grasp, close; lift 0.1 m; the head
to the start side of the dirt, 5 mm above the table; sweep along y until the head's face is
3 cm inside the chosen dustpan's mouth. Broom poses use the broom's actual pose in the hand.
Success: all 5 dirt cubes in the chosen dustpan's detection box (mouth to back wall).
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import wxyz_to_mat, xyzw_to_wxyz
from eril.tasks.base import Task, Waypoint, frame_quat

HEAD_HALF = (0.13, 0.02, 0.02)  # m, long along the root x axis
HANDLE_HALF, HANDLE_TILT = (0.0055, 0.0055, 0.3), np.deg2rad(25.0)  # tilted towards -y
HEAD_MASS, HANDLE_MASS = 0.3, 0.145
HANDLE_DIR = np.array([0.0, -np.sin(HANDLE_TILT), np.cos(HANDLE_TILT)])
GRASP_H = 0.325  # m above the table
GRASP_S = (GRASP_H - 2 * HEAD_HALF[2]) / np.cos(HANDLE_TILT)  # along the handle from the head top
GRASP_LOCAL = np.array([0.0, 0.0, HEAD_HALF[2]]) + GRASP_S * HANDLE_DIR  # broom frame
BROOM_XY = np.array([0.2, 0.0])  # root frame, head centre at reset
POST_H, POST_HALF = 0.18, 0.01  # the post's top edge carries the handle
APPROACH_DOWN = np.deg2rad(70.0)  # grasp approach below the horizontal, towards -y
N_DIRT, DIRT_HALF, DIRT_MASS, DIRT_FRICTION = 5, 0.005, 0.01, 0.35
DIRT_AREA_HALF, DIRT_MIN_DIST = 0.03, 0.015
MOUTH_Y = 0.12  # m, dirt centre to a dustpan's mouth
FLOOR_SLOPE, FLOOR_HALF_T, LIP, WALL_T = np.deg2rad(4.0), 0.003, 0.04, 0.006
# name, side (+1: +y), outer width, depth, side wall height, back wall height, colour
DUSTPANS = (
    ("tall", 1.0, 0.27, 0.22, 0.05, 0.12, (0.2, 0.45, 0.75)),
    ("short", -1.0, 0.16, 0.13, 0.025, 0.04, (0.85, 0.55, 0.15)),
)
START_CLEARANCE = 0.008  # m, head face to the dirt patch before the sweep
HEAD_LIFT, SWEEP_LIFT = 0.1, 0.005  # m, head above its resting height (lift, sweep)
INSIDE = 0.03  # m, how far the head's face goes past the mouth


def _geom(body: mujoco.MjsBody, **kwargs) -> mujoco.MjsGeom:
    geom = body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, **kwargs)
    geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
    return geom


def _rot_x(angle: float) -> list[float]:
    return [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]


def _build_dustpan(
    root: mujoco.MjsBody,
    name: str,
    side: float,
    width: float,
    depth: float,
    wall_h: float,
    back_h: float,
    rgb: tuple[float, float, float],
) -> None:
    """A dustpan whose mouth (at y = 0, local) faces the dirt; local +y points into it."""
    pan = root.add_body(
        name=f"{name}_dustpan", pos=[0, side * MOUTH_Y, 0], quat=[1, 0, 0, 0] if side > 0 else [0, 0, 0, 1]
    )
    rgba = [*rgb, 1]
    along = np.array([0.0, np.cos(FLOOR_SLOPE), np.sin(FLOOR_SLOPE)])
    normal = np.array([0.0, -np.sin(FLOOR_SLOPE), np.cos(FLOOR_SLOPE)])
    _geom(
        pan,
        name=f"{name}_floor",
        size=[width / 2, depth / 2, FLOOR_HALF_T],
        rgba=rgba,
        pos=list(depth / 2 * along - FLOOR_HALF_T * normal),
        quat=_rot_x(FLOOR_SLOPE),
    )
    side_len = depth - LIP
    for k, sx in enumerate((-1, 1)):
        _geom(
            pan,
            name=f"{name}_side{k}",
            size=[WALL_T / 2, side_len / 2, wall_h / 2],
            rgba=rgba,
            pos=[sx * (width - WALL_T) / 2, LIP + side_len / 2, wall_h / 2],
        )
    _geom(
        pan,
        name=f"{name}_back",
        size=[width / 2, WALL_T / 2, back_h / 2],
        rgba=rgba,
        pos=[0, depth + WALL_T / 2, back_h / 2],
    )
    if name == "tall":  # an upright dustpan's long handle
        _geom(pan, name=f"{name}_handle", size=[0.01, 0.01, 0.25], rgba=rgba, pos=[0, depth + 0.016, back_h + 0.25])
    else:
        _geom(pan, name=f"{name}_handle", size=[0.012, 0.05, 0.008], rgba=rgba, pos=[0, depth + 0.056, 0.02])
    inner = width / 2 - WALL_T
    pan.add_site(
        name=f"{name}_detector",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[0, depth / 2, 0.03],
        size=[inner, depth / 2, 0.03],
        rgba=[0, 1, 0, 0],
    )


class SweepToDustpanOfSize(Task):
    name = "sweep_to_dustpan_of_size"
    num_variations = 2
    rlbench_keyframes = 4.6
    yaw_symmetries = {f"dirt{i}": np.pi / 2 for i in range(5)}
    graspable = ("broom",)
    root_x = (0.18, 0.24)
    root_y = (-0.03, 0.05)
    root_yaw = (-np.pi / 12, np.pi / 12)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        for name, side, width, depth, wall_h, back_h, rgb in DUSTPANS:
            _build_dustpan(root, name, side, width, depth, wall_h, back_h, rgb)
        # The handle's underside at the post's height, with a 0.5 mm gap: the broom leans on it.
        edge_y = BROOM_XY[1] - (POST_H - 2 * HEAD_HALF[2]) * np.tan(HANDLE_TILT) - HANDLE_HALF[1] / np.cos(HANDLE_TILT)
        post = root.add_body(name="post", pos=[BROOM_XY[0], edge_y - POST_HALF - 0.0005, 0])
        _geom(
            post,
            name="post_geom",
            size=[POST_HALF, POST_HALF, POST_H / 2],
            pos=[0, 0, POST_H / 2],
            rgba=[0.3, 0.3, 0.3, 1],
        )
        _geom(post, name="post_foot", size=[0.04, 0.04, 0.004], pos=[0, -0.02, 0.004], rgba=[0.3, 0.3, 0.3, 1])

        broom = spec.worldbody.add_body(name="broom")
        broom.add_freejoint(name="broom_free")
        _geom(broom, name="broom_head", size=list(HEAD_HALF), rgba=[0.75, 0.15, 0.15, 1], mass=HEAD_MASS)
        _geom(
            broom,
            name="broom_handle",
            size=list(HANDLE_HALF),
            rgba=[0.6, 0.45, 0.25, 1],
            mass=HANDLE_MASS,
            pos=list(np.array([0, 0, HEAD_HALF[2]]) + HANDLE_HALF[2] * HANDLE_DIR),
            quat=_rot_x(HANDLE_TILT),
        )
        for i in range(N_DIRT):
            dirt = spec.worldbody.add_body(name=f"dirt{i}")
            dirt.add_freejoint(name=f"dirt{i}_free")
            _geom(
                dirt,
                name=f"dirt{i}_geom",
                size=[DIRT_HALF] * 3,
                rgba=[0.25, 0.2, 0.15, 1],
                mass=DIRT_MASS,
                friction=[DIRT_FRICTION, 0.005, 0.0001],
                priority=1,
            )

    def describe(self, variation: int) -> str:
        return f"sweep dirt to the {DUSTPANS[variation][0]} dustpan"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.place_free(sim, "broom", (*BROOM_XY, HEAD_HALF[2]))
        points: list[np.ndarray] = []
        while len(points) < N_DIRT:
            p = rng.uniform(-DIRT_AREA_HALF, DIRT_AREA_HALF, size=2)
            if all(np.linalg.norm(p - q) >= DIRT_MIN_DIST for q in points):
                points.append(p)
        for i, p in enumerate(points):
            self.place_free(sim, f"dirt{i}", (*p, DIRT_HALF), yaw=rng.uniform(0, np.pi / 2))

    # ------------------------------------------------------------ demo
    def _grasp_quat(self) -> np.ndarray:
        rot = self.root_rotation()
        approach = rot @ [0.0, -np.cos(APPROACH_DOWN), -np.sin(APPROACH_DOWN)]
        return frame_quat(approach, rot @ [1.0, 0.0, 0.0])

    def _broom_pose(self, sim: PandaSim, head_local: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose that puts the held broom's head flat at ``head_local`` (root frame)."""
        mujoco.mj_kinematics(sim.model, sim.data)  # poses of the current qpos, whatever ran before
        site = sim.scene.robot.tcp_site
        tcp, tcp_rot = sim.data.site_xpos[site], sim.data.site_xmat[site].reshape(3, 3)
        b = self.body_id("broom")
        rel_rot = tcp_rot.T @ sim.data.xmat[b].reshape(3, 3)
        rel_pos = tcp_rot.T @ (sim.data.xpos[b] - tcp)
        rot = self.root_rotation() @ rel_rot.T
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.ravel())
        return self.to_world(head_local) - rot @ rel_pos, np.array([*quat[1:], quat[0]])

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        side = DUSTPANS[self.variation][1]
        quat = self._grasp_quat()
        approach = wxyz_to_mat(xyzw_to_wxyz(quat))[:, 2]
        start_y = -side * (DIRT_AREA_HALF + DIRT_HALF * np.sqrt(2) + START_CLEARANCE + HEAD_HALF[1])
        end_y = side * (MOUTH_Y + INSIDE - HEAD_HALF[1])
        rest_z = HEAD_HALF[2]

        def grasp_point() -> np.ndarray:
            mujoco.mj_kinematics(sim.model, sim.data)
            b = self.body_id("broom")
            return sim.data.xpos[b] + sim.data.xmat[b].reshape(3, 3) @ GRASP_LOCAL

        def before_grasp() -> tuple[np.ndarray, np.ndarray]:
            return grasp_point() - 0.083 * approach, quat

        def grasp() -> tuple[np.ndarray, np.ndarray]:
            return grasp_point(), quat

        def lift() -> tuple[np.ndarray, np.ndarray]:
            return self._broom_pose(sim, (*BROOM_XY, rest_z + HEAD_LIFT))

        def to_start() -> tuple[np.ndarray, np.ndarray]:
            return self._broom_pose(sim, (0.0, start_y, rest_z + SWEEP_LIFT))

        def sweep() -> tuple[np.ndarray, np.ndarray]:
            return self._broom_pose(sim, (0.0, end_y, rest_z + SWEEP_LIFT))

        return [
            Waypoint("before_grasp", before_grasp, gripper=1.0),
            Waypoint("grasp_broom", grasp, gripper=0.0, linear=True, ignore_collisions=True),
            Waypoint("lift_broom", lift, linear=True, ignore_collisions=True),
            Waypoint("to_sweep_start", to_start, linear=True, ignore_collisions=True),
            Waypoint("sweep", sweep, linear=True, ignore_collisions=True),
        ]

    def dirt_in_dustpan(self, sim: PandaSim, variation: int) -> int:
        """How many dirt cubes lie in the detection box of variation's dustpan."""
        site = f"{DUSTPANS[variation][0]}_detector"
        return sum(self.inside_site(sim, site, self.body_pos(sim, f"dirt{i}")) for i in range(N_DIRT))

    def success(self, sim: PandaSim) -> bool:
        return self.dirt_in_dustpan(sim, self.variation) == N_DIRT

    def state_bodies(self) -> list[str]:
        return ["broom", *(f"dirt{i}" for i in range(N_DIRT))]
