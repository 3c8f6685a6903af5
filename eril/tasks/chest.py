"""The chest of drawers that open_drawer and put_item_in_drawer share (RLBench's ``drawer`` scene).

A static carcass 0.38 x 0.38 x 0.38 m on four legs 0.093 m tall, with three drawers (bottom,
middle, top; outer 0.354 x 0.367 x 0.114 m, 0.34 kg) on prismatic joints that open 0..0.30 m
along the root frame's +y, as RLBench's. The handle centres sit at h = 0.163 / 0.283 / 0.403 m,
as RLBench's; each handle is a horizontal bar 0.09 m long standing 3 cm off the drawer front,
grasped with the gripper horizontal and its fingers closing vertically. Every drawer carries
a box site (its detection volume) covering its inside, which moves with it, and a site at its
handle bar's centre (the grasp point).
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.tasks.base import Task, frame_quat

DRAWERS = ("bottom", "middle", "top")
HALF = 0.19  # m, half the carcass width and depth
LEG_HEIGHT = 0.093  # m: the carcass spans h 0.093..0.473
PANEL = 0.01  # m, carcass panel thickness
SLOT = 0.12  # m, height of a drawer slot
HANDLE_H = (0.163, 0.283, 0.403)  # m above the table
HANDLE_OFFSET = 0.03  # m, bar centre in front of the drawer front
TOP_H = LEG_HEIGHT + 2 * PANEL + 3 * SLOT  # m, the chest top above the table (0.473)
RIM_H = tuple(h + SLOT / 2 - 0.003 for h in HANDLE_H)  # m, top edge of each drawer's walls
FRONT_THICKNESS = 0.012  # m, of a drawer's front panel
WALL = 0.008  # m, a drawer's floor, sides and back
FLOOR_H = tuple(h - SLOT / 2 + 0.003 + WALL for h in HANDLE_H)  # m, top of each drawer's floor (closed)
TRAVEL = 0.30  # m, how far a drawer opens
# Where the tasks place the chest (world x, y of its centre, m; yaw, rad). It stands to the
# robot's right with the drawers opening towards its left, so that the handles start near
# y = 0 and the pulled drawer stays in reach. The yaw range is as wide as RLBench's +-pi/8 but
# turned towards the robot: a drawer facing away from it (negative yaw) ends where the Panda
# can no longer hold its handle horizontally.
ROOT_X, ROOT_Y, ROOT_YAW = (0.27, 0.33), (-0.26, -0.21), (0.0, 0.68)
WOOD = (0.55, 0.38, 0.22, 1.0)
DRAWER_RGBA = (0.78, 0.62, 0.42, 1.0)
METAL = (0.7, 0.7, 0.72, 1.0)


def _box(body: mujoco.MjsBody, name: str, pos, half, rgba, mass: float | None = None) -> None:
    geom = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(half), rgba=list(rgba))
    if mass is not None:
        geom.mass = mass
    geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY


def add_chest(root: mujoco.MjsBody, pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> mujoco.MjsBody:
    """Build the chest under ``root`` (its centre at ``pos`` on the table); returns the carcass body.

    Bodies ``drawer_<name>``, joints ``drawer_<name>_slide`` (0 = closed, m), sites
    ``drawer_<name>_volume`` and ``drawer_<name>_handle`` for name in :data:`DRAWERS`.
    """
    chest = root.add_body(name="chest", pos=list(pos))
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _box(chest, f"chest_leg{i}", (sx * 0.17, sy * 0.17, LEG_HEIGHT / 2), (0.015, 0.015, LEG_HEIGHT / 2), WOOD)
    _box(chest, "chest_bottom", (0, 0, LEG_HEIGHT + PANEL / 2), (HALF, HALF, PANEL / 2), WOOD)
    _box(chest, "chest_top", (0, 0, TOP_H - PANEL / 2), (HALF, HALF, PANEL / 2), WOOD)
    inner_half_h = 1.5 * SLOT
    mid_h = LEG_HEIGHT + PANEL + inner_half_h
    for side in (1, -1):
        _box(
            chest, f"chest_side{side:+d}", (side * (HALF - PANEL / 2), 0, mid_h), (PANEL / 2, HALF, inner_half_h), WOOD
        )
    _box(chest, "chest_back", (0, -(HALF - PANEL / 2), mid_h), (HALF - PANEL, PANEL / 2, inner_half_h), WOOD)

    # Drawers: children of the carcass (MuJoCo filters parent-child contacts); 3 mm clearances.
    hw, hh = HALF - PANEL - 0.003, SLOT / 2 - 0.003  # half width 0.177, half height 0.057
    front_t, wall = FRONT_THICKNESS, WALL
    y_front, y_back = HALF, -(HALF - PANEL - 0.003)  # 0.19 .. -0.177
    inner_y0, inner_y1 = y_back + wall, y_front - front_t
    depth_half = (inner_y1 - inner_y0) / 2
    cy = (inner_y0 + inner_y1) / 2
    bar_y = y_front + HANDLE_OFFSET
    post_half = (HANDLE_OFFSET - 0.006) / 2
    for name, h in zip(DRAWERS, HANDLE_H, strict=True):
        drawer = chest.add_body(name=f"drawer_{name}", pos=[0, 0, h])
        joint = drawer.add_joint(
            name=f"drawer_{name}_slide",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, 1, 0],
            range=[0.0, TRAVEL],
            damping=2.0,
            frictionloss=0.2,
        )
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        parts = {
            "front": ((0, y_front - front_t / 2, 0), (hw, front_t / 2, hh), 0.10),
            "floor": ((0, cy, -hh + wall / 2), (hw - wall, depth_half, wall / 2), 0.12),
            "side+1": ((hw - wall / 2, cy, 0), (wall / 2, depth_half, hh), 0.04),
            "side-1": ((-(hw - wall / 2), cy, 0), (wall / 2, depth_half, hh), 0.04),
            "back": ((0, y_back + wall / 2, 0), (hw, wall / 2, hh), 0.03),
        }
        for part, (pos, half, mass) in parts.items():
            _box(drawer, f"drawer_{name}_{part}", pos, half, DRAWER_RGBA, mass)
        _box(drawer, f"drawer_{name}_bar", (0, bar_y, 0), (0.045, 0.006, 0.006), METAL, 0.006)
        for k, x in enumerate((0.035, -0.035)):
            _box(drawer, f"drawer_{name}_post{k}", (x, y_front + post_half, 0), (0.004, post_half, 0.005), METAL, 0.002)
        drawer.add_site(name=f"drawer_{name}_handle", pos=[0, bar_y, 0], size=[0.005, 0, 0], group=4)
        drawer.add_site(
            name=f"drawer_{name}_volume",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, cy, wall / 2],
            size=[hw - wall, depth_half, hh - wall / 2],
            rgba=[0, 1, 0, 0.1],
            group=4,
        )
    return chest


def handle_grasp_quat(root_rotation: np.ndarray) -> np.ndarray:
    """TCP quaternion (xyzw) for grasping a handle bar: horizontal, into the drawer front, fingers vertical."""
    return frame_quat(root_rotation @ np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))


def pull_direction(root_rotation: np.ndarray) -> np.ndarray:
    """World direction in which the drawers open (unit): the root frame's +y."""
    return root_rotation @ np.array([0.0, 1.0, 0.0])


def chest_state(task: Task, sim: PandaSim) -> list[np.ndarray]:
    """The chest's pose (7), then per drawer its handle position (3) and opening (1)."""
    parts = [task.body_pos(sim, "chest"), sim.data.xquat[task.body_id("chest")].copy()]
    for d in DRAWERS:
        parts.append(task.site_pos(sim, f"drawer_{d}_handle"))
        parts.append(np.array([task.joint_pos(sim, f"drawer_{d}_slide")]))
    return parts


def chest_state_names() -> list[str]:
    """Names of the entries of :func:`chest_state`."""
    names = [f"chest.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    for d in DRAWERS:
        names += [f"drawer_{d}_handle.{c}" for c in ("x", "y", "z")] + [f"drawer_{d}_slide.q"]
    return names
