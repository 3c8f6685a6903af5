"""The task base class: the few things a task defines, as RLBench's ``Task`` does.

A task builds its objects into the shared scene, says how many variations it has and what
they mean, randomises its objects at reset, lists the demo waypoints (with their gripper
and collision instructions, computed at run time where RLBench uses a hook), and checks
success. Everything else (robot, executor, work meter, environment, demos) is shared.

Frames: static task objects hang under the body ``task_root``, which :meth:`Task.reset`
places and yaws at random on the table (RLBench places the whole task at every reset); free
(dynamic) objects are top-level bodies placed in the root frame with :meth:`Task.place_free`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from eril.sim import scene as scene_lib
from eril.sim.executor import PandaSim
from eril.sim.rotations import mat_to_wxyz, quat_mul, wxyz_to_mat, wxyz_to_xyzw, yaw_quat_wxyz

# RLBench's 20 named colours (rlbench/const.py), RGB in [0, 1].
COLORS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("red", (1.0, 0.0, 0.0)),
    ("maroon", (0.5, 0.0, 0.0)),
    ("lime", (0.0, 1.0, 0.0)),
    ("green", (0.0, 0.5, 0.0)),
    ("blue", (0.0, 0.0, 1.0)),
    ("navy", (0.0, 0.0, 0.5)),
    ("yellow", (1.0, 1.0, 0.0)),
    ("cyan", (0.0, 1.0, 1.0)),
    ("magenta", (1.0, 0.0, 1.0)),
    ("silver", (0.75, 0.75, 0.75)),
    ("gray", (0.5, 0.5, 0.5)),
    ("orange", (1.0, 0.5, 0.0)),
    ("olive", (0.5, 0.5, 0.0)),
    ("purple", (0.5, 0.0, 0.5)),
    ("teal", (0, 0.5, 0.5)),
    ("azure", (0.0, 0.5, 1.0)),
    ("violet", (0.5, 0.0, 1.0)),
    ("rose", (1.0, 0.0, 0.5)),
    ("black", (0.0, 0.0, 0.0)),
    ("white", (1.0, 1.0, 1.0)),
)

TABLE_Z = scene_lib.TABLE_TOP_Z
GripperCommand = float | None  # None: keep; 1.0 open; 0.0 close; a fraction in between


@dataclass(frozen=True)
class Waypoint:
    """One demo waypoint: a TCP pose and what to do there.

    ``pose`` is evaluated when the demo reaches the waypoint (RLBench's per-waypoint hooks
    compute poses at run time from where objects are then): it returns a world position [m]
    and a quaternion (xyzw).
    """

    name: str
    pose: Callable[[], tuple[np.ndarray, np.ndarray]]
    gripper: GripperCommand = None
    linear: bool = False
    ignore_collisions: bool = False


def top_down_quat(yaw: float) -> np.ndarray:
    """TCP quaternion (xyzw) pointing straight down, fingers closing along world (-sin, cos) * yaw."""
    down = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz: 180 deg about x, so hand z points to -z
    return wxyz_to_xyzw(quat_mul(yaw_quat_wxyz(yaw), down))


def frame_quat(approach: np.ndarray, finger_axis: np.ndarray) -> np.ndarray:
    """TCP quaternion (xyzw) whose z (approach) and y (finger closing axis) are given (world)."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(finger_axis, float)
    y = y - np.dot(y, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return wxyz_to_xyzw(mat_to_wxyz(np.column_stack([x, y, z])))


class Task(ABC):
    """Base class of the 12 tasks. Subclasses set the class variables and the five methods."""

    name: ClassVar[str]
    num_variations: ClassVar[int]
    rlbench_keyframes: ClassVar[float]  # mean keyframes per demo in RLBench (the spec)
    graspable: ClassVar[tuple[str, ...]] = ()
    # Yaw symmetry (rad) of bodies of the object state: pi / 2 for a cube, 0 for a body of
    # revolution (any yaw). Policies use it to treat equivalent grasps as one.
    yaw_symmetries: ClassVar[dict[str, float]] = {}
    # Where the task root may be placed (world x, y ranges, m) and yawed (rad).
    root_x: ClassVar[tuple[float, float]] = (0.2, 0.3)
    root_y: ClassVar[tuple[float, float]] = (-0.1, 0.1)
    root_yaw: ClassVar[tuple[float, float]] = (0.0, 0.0)

    def __init__(self) -> None:
        self.scene: scene_lib.Scene | None = None
        self.root_pos = np.array([0.25, 0.0, TABLE_Z])
        self.root_yaw_rad = 0.0
        self.variation = 0

    # ------------------------------------------------------- to define
    @abstractmethod
    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        """Add the task's objects: static ones under ``root``, free ones on the world body."""

    @abstractmethod
    def describe(self, variation: int) -> str:
        """The language instruction of a variation (RLBench's first description)."""

    @abstractmethod
    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        """Randomise the objects for a new episode (the root is already placed)."""

    @abstractmethod
    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        """The scripted demo of the current episode, in order, repeats unrolled."""

    @abstractmethod
    def success(self, sim: PandaSim) -> bool:
        """Whether the task is solved in the current state (kinematics are up to date)."""

    def on_tick(self, sim: PandaSim) -> None:  # noqa: B027  (optional hook, empty by default)
        """Called every control tick (0.05 s) during execution; override to monitor events."""

    def low_dim_state(self, sim: PandaSim) -> np.ndarray:
        """Object state a state-based policy observes (fixed size per task).

        The task root's pose first (position, 3, and quaternion wxyz, 4: static objects such as a
        rack or a dustpan hang under it, so it is where they are), then :meth:`object_state`.
        """
        root = self.body_id("task_root")
        return np.concatenate([sim.data.xpos[root], sim.data.xquat[root], self.object_state(sim)])

    def low_dim_names(self) -> list[str]:
        """A name per entry of :meth:`low_dim_state` (as LeRobot's feature names).

        Positions are named ``<object>.x``, ``<object>.y``, ``<object>.z`` and orientations
        ``<object>.qw`` .. ``<object>.qz``: learning code uses them as object frames (demo targets
        are poses relative to objects, as RLBench's waypoints are).
        """
        return [f"task_root.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")] + self.object_names()

    def object_state(self, sim: PandaSim) -> np.ndarray:
        """The task's objects: position (3) and quaternion (wxyz, 4) of every body in
        :meth:`state_bodies`, then the position of every joint in :meth:`state_joints`."""
        parts = []
        for body in self.state_bodies():
            b = self.body_id(body)
            parts.append(sim.data.xpos[b])
            parts.append(sim.data.xquat[b])
        for joint in self.state_joints():
            parts.append(sim.data.qpos[self.qpos_adr(joint) : self.qpos_adr(joint) + 1])
        return np.concatenate(parts) if parts else np.zeros(0)

    def object_names(self) -> list[str]:
        """A name per entry of :meth:`object_state`; tasks that override one override both."""
        names = []
        for body in self.state_bodies():
            names += [f"{body}.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        names += [f"{joint}.q" for joint in self.state_joints()]
        return names

    def state_bodies(self) -> list[str]:
        return list(self.graspable)

    def state_joints(self) -> list[str]:
        return []

    # ------------------------------------------------------- shared
    def build_scene(self) -> scene_lib.Scene:
        spec = scene_lib.new_scene_spec()
        root = spec.worldbody.add_body(name="task_root", pos=list(self.root_pos))
        self.build(spec, root)
        self.scene = scene_lib.compile_scene(spec, graspable=self.graspable)
        return self.scene

    def reset(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        """A new episode: robot to the start pose, root placed at random, objects randomised."""
        if not 0 <= variation < self.num_variations:
            raise ValueError(f"{self.name} has variations 0..{self.num_variations - 1}, got {variation}")
        self.variation = variation
        sim.reset(seed=int(rng.integers(2**31)))
        model = sim.model
        root = self.body_id("task_root")
        self.root_pos = np.array([rng.uniform(*self.root_x), rng.uniform(*self.root_y), TABLE_Z])
        self.root_yaw_rad = float(rng.uniform(*self.root_yaw))
        model.body_pos[root] = self.root_pos
        model.body_quat[root] = yaw_quat_wxyz(self.root_yaw_rad)
        mujoco.mj_kinematics(model, sim.data)
        sim.task_tick = (lambda: self.on_tick(sim)) if type(self).on_tick is not Task.on_tick else None
        self.init_episode(sim, variation, rng)
        sim.forward()
        sim.settle(10 * 25)  # RLBench's 10 settle ticks

    def check_success(self, sim: PandaSim) -> bool:
        mujoco.mj_kinematics(sim.model, sim.data)
        return bool(self.success(sim))

    # ------------------------------------------------------- helpers
    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        if self.scene is None:
            raise RuntimeError(f"{self.name}: build_scene() first")
        idx = mujoco.mj_name2id(self.scene.model, kind, name)
        if idx < 0:
            raise KeyError(f"{self.name}: no {kind.name[6:].lower()} named {name!r} in the scene")
        return idx

    def body_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_BODY, name)

    def site_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_SITE, name)

    def geom_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_GEOM, name)

    def joint_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_JOINT, name)

    def qpos_adr(self, joint: str) -> int:
        return int(self.scene.model.jnt_qposadr[self.joint_id(joint)])

    def joint_pos(self, sim: PandaSim, joint: str) -> float:
        return float(sim.data.qpos[self.qpos_adr(joint)])

    def root_rotation(self) -> np.ndarray:
        return wxyz_to_mat(yaw_quat_wxyz(self.root_yaw_rad))

    def to_world(self, local: np.ndarray | tuple[float, ...]) -> np.ndarray:
        """A point given in the task root frame (h = height above the table), in world."""
        return self.root_pos + self.root_rotation() @ np.asarray(local, float)

    def place_free(self, sim: PandaSim, body: str, local: tuple[float, ...] | np.ndarray, yaw: float = 0.0) -> None:
        """Put a free body at ``local`` (root frame, m) with ``yaw`` (rad, about z, root frame)."""
        jnt = self.scene.model.body_jntadr[self.body_id(body)]
        adr = int(self.scene.model.jnt_qposadr[jnt])
        sim.data.qpos[adr : adr + 3] = self.to_world(local)
        sim.data.qpos[adr + 3 : adr + 7] = yaw_quat_wxyz(self.root_yaw_rad + yaw)
        dof = int(self.scene.model.jnt_dofadr[jnt])
        sim.data.qvel[dof : dof + 6] = 0.0

    def set_rgb(self, sim: PandaSim, geoms: list[str], rgb: tuple[float, float, float]) -> None:
        for g in geoms:
            sim.model.geom_rgba[self.geom_id(g), :3] = rgb

    def body_pos(self, sim: PandaSim, body: str) -> np.ndarray:
        return sim.data.xpos[self.body_id(body)].copy()

    def body_yaw(self, sim: PandaSim, body: str) -> float:
        """Yaw (rad) of a body's x axis in the world xy plane."""
        mat = sim.data.xmat[self.body_id(body)].reshape(3, 3)
        return float(np.arctan2(mat[1, 0], mat[0, 0]))

    def site_pos(self, sim: PandaSim, site: str) -> np.ndarray:
        return sim.data.site_xpos[self.site_id(site)].copy()

    def inside_site(self, sim: PandaSim, site: str, point: np.ndarray) -> bool:
        """Whether a world point lies in a box site (RLBench's detection volumes)."""
        s = self.site_id(site)
        local = sim.data.site_xmat[s].reshape(3, 3).T @ (np.asarray(point) - sim.data.site_xpos[s])
        return bool(np.all(np.abs(local) <= sim.model.site_size[s]))

    def is_grasped(self, sim: PandaSim, body: str | None = None) -> bool:
        """Whether the gripper holds ``body`` (or anything, if None)."""
        return bool(sim.held) if body is None else body in sim.held

    def gripper_yaw(self) -> float:
        """Root yaw: a top-down grasp aligned with the task frame."""
        return self.root_yaw_rad


def near_yaw(yaw: float, reference: float, symmetry: float) -> float:
    """The yaw equivalent to ``yaw`` under a ``symmetry`` (rad) closest to ``reference``.

    Grasping a cube, any of its four faces will do: choose the yaw the wrist turns least for.
    """
    k = np.round((reference - yaw) / symmetry)
    return float(yaw + k * symmetry)
