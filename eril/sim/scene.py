"""The shared scene: RLBench's table, the Panda on it, lights and five cameras.

Tasks add their objects to the spec that :func:`new_scene_spec` returns and then call
:func:`compile_scene`, naming the bodies the gripper may grasp. Nothing here knows what a
task means.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from eril.robot import panda

TIMESTEP = 0.002  # s, physics step
TABLE_TOP_Z = 0.752  # m, RLBench's table height
TABLE_HALF_SIZE = (0.8, 0.8, 0.02)  # m
TABLE_CENTER_XY = (0.3, 0.0)  # m
# RLBench puts joint 1 at about (-0.27, 0, 1.083): the base sits on the table top.
ROBOT_BASE_POS = np.array([-0.27, 0.0, TABLE_TOP_Z])
# Target positions are clipped to RLBench's scene bounds (world frame, m).
WORKSPACE_MIN = np.array([-0.3, -0.5, 0.6])
WORKSPACE_MAX = np.array([0.7, 0.5, 1.6])

CAMERA_NAMES = ("front", "left_shoulder", "right_shoulder", "wrist", "overhead")
# Static cameras placed like RLBench's: (position, look-at target, fovy in degrees).
STATIC_CAMERAS = {
    "front": ((1.35, 0.0, 1.58), (0.25, 0.0, 0.85), 45.0),
    "left_shoulder": ((-0.25, 0.55, 1.55), (0.35, -0.05, 0.8), 50.0),
    "right_shoulder": ((-0.25, -0.55, 1.55), (0.35, 0.05, 0.8), 50.0),
    "overhead": ((0.25, 0.0, 2.3), (0.25, 0.0, 0.75), 45.0),
}
WRIST_CAMERA = ((0.05, 0.0, 0.02), 60.0)  # position on the hand [m], fovy [deg]


def look_at_quat(pos: Sequence[float], target: Sequence[float], up: Sequence[float] = (0, 0, 1)) -> np.ndarray:
    """Quaternion (wxyz) of a MuJoCo camera at ``pos`` looking at ``target`` (camera looks along -z)."""
    z = np.asarray(pos, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    up_vec = np.asarray(up, float)
    if abs(np.dot(up_vec, z)) > 0.99:  # looking straight down: image up is +x (away from the robot)
        up_vec = np.array([1.0, 0.0, 0.0])
    x = np.cross(up_vec, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).ravel())
    return quat


def new_scene_spec() -> mujoco.MjSpec:
    """A spec with physics options, floor, table, lights, cameras and the Panda (nothing else)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.modelname = "eril_scene"
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.visual.quality.shadowsize = 0
    # No multisampling: an RGB pixel then shows the same surface as its depth (no blended edges).
    spec.visual.quality.offsamples = 0
    # Panda first, so its qpos/qvel/ctrl occupy the leading, contiguous slots.
    panda.add_panda(spec, base_pos=ROBOT_BASE_POS)

    world = spec.worldbody
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], rgba=[0.35, 0.35, 0.38, 1])
    floor.contype, floor.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
    table = world.add_body(name="table", pos=[*TABLE_CENTER_XY, TABLE_TOP_Z - TABLE_HALF_SIZE[2]])
    top = table.add_geom(
        name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(TABLE_HALF_SIZE), rgba=[0.62, 0.5, 0.38, 1]
    )
    top.contype, top.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
    spec.add_exclude(bodyname1="table", bodyname2="link0")
    world.add_light(name="key_light", pos=[0.3, 0.0, 2.5], dir=[0, 0, -1], castshadow=False, diffuse=[0.5, 0.5, 0.5])

    for name, (pos, target, fovy) in STATIC_CAMERAS.items():
        world.add_camera(name=name, pos=list(pos), quat=look_at_quat(pos, target), fovy=fovy)
    hand = spec.body("hand")
    # Looks along the hand's +z (towards the fingertips): rotate the camera's -z onto it.
    hand.add_camera(name="wrist", pos=list(WRIST_CAMERA[0]), quat=[0, 1, 0, 0], fovy=WRIST_CAMERA[1])
    return spec


@dataclass
class Scene:
    """A compiled scene and the indices the simulation needs."""

    model: mujoco.MjModel
    robot: panda.PandaIds
    graspable_bodies: dict[str, int] = field(default_factory=dict)  # name -> body id
    grasp_welds: dict[str, int] = field(default_factory=dict)  # name -> equality id (hand weld)


def compile_scene(spec: mujoco.MjSpec, graspable: Sequence[str] = ()) -> Scene:
    """Add an inactive hand weld per graspable body (activated at grasp time) and compile."""
    for name in graspable:
        if spec.body(name) is None:
            raise ValueError(f"graspable body {name!r} is not in the scene spec")
        weld = spec.add_equality(name=f"grasp_{name}", type=mujoco.mjtEq.mjEQ_WELD, name1="hand", name2=name)
        weld.objtype = mujoco.mjtObj.mjOBJ_BODY
        weld.active = False
    model = spec.compile()
    robot = panda.PandaIds.from_model(model)
    if not (np.array_equal(robot.arm_qpos, np.arange(7)) and np.array_equal(robot.arm_dof, np.arange(7))):
        raise ValueError("the Panda must be the first thing added to the scene spec")
    bodies = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in graspable}
    welds = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"grasp_{n}") for n in graspable}
    return Scene(model=model, robot=robot, graspable_bodies=bodies, grasp_welds=welds)


def add_box(
    spec: mujoco.MjSpec,
    name: str,
    pos: Sequence[float],
    half_size: Sequence[float],
    rgba: Sequence[float] = (0.8, 0.2, 0.2, 1.0),
    mass: float | None = 0.1,
    quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
) -> mujoco.MjsBody:
    """A box body on the world: free (dynamic) if ``mass`` is given, static otherwise."""
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat))
    if mass is not None:
        body.add_freejoint(name=f"{name}_free")
    geom = body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half_size), rgba=list(rgba))
    if mass is not None:
        geom.mass = mass
    geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
    return body
