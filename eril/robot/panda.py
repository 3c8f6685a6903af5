"""The Franka Emika Panda, built in code with ``mujoco.MjSpec`` from published numbers.

Kinematics: modified DH (Craig) from Franka's control-parameters documentation.
Inertials: Gaz et al., "Dynamic identification of the Franka Emika Panda robot with
retrieval of feasible parameters using penalty-based optimization", RA-L 2019
(the same values franka_ros and MuJoCo Menagerie use). Limits: Franka's "Limits for Panda".

Collision geometry is capsules (arm) and boxes (hand, fingers): cheap contacts for
planning checks and physics. The arm has no self-collision in physics (contype/conaffinity
bits below); joint limits keep it out of most self-contact, as RLBench's planner does.

Actuation (the controller lives in the model, so no Python runs per physics step):
each arm joint has a position-gain actuator (ctrl = q_ref, force kp (q_ref - q)) and a
velocity-gain actuator (ctrl = qd_ref, force kv (qd_ref - qd)); MuJoCo's own gravity
compensation is routed through the actuators (body ``gravcomp`` + joint ``actgravcomp``),
and the joint's ``actfrcrange`` clamps the sum (PD + gravity) to the Panda's torque limits.
The whole motor torque on the joint, gravity support included, is ``qfrc_actuator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# Modified DH rows (a [m], d [m], alpha [rad]) for joints 1..7 and the flange.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0])

# Identified inertials (Gaz et al. 2019): mass [kg], COM [m], (Ixx Iyy Izz Ixy Ixz Iyz) [kg m^2].
LINK_MASS = np.array([0.629769, 4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522])
LINK_COM = np.array(
    [
        [-0.041018, -0.00014, 0.049974],
        [0.003875, 0.002081, -0.04762],
        [-0.003141, -0.02872, 0.003495],
        [0.027518, 0.039252, -0.066502],
        [-0.05317, 0.104419, 0.027454],
        [-0.011953, 0.041065, -0.038437],
        [0.060149, -0.014117, -0.010517],
        [0.010517, -0.004252, 0.061597],
    ]
)
LINK_INERTIA = np.array(
    [
        [0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6],
        [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169],
        [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704],
        [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805],
        [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641],
        [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229],
        [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341],
        [0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741],
    ]
)
HAND_MASS = 0.73
HAND_COM = np.array([-0.01, 0.0, 0.03])
HAND_DIAG_INERTIA = np.array([0.001, 0.0025, 0.0017])
FINGER_MASS = 0.015
FINGER_DIAG_INERTIA = np.array([2.375e-6, 2.375e-6, 7.5e-7])
FINGER_COM = np.zeros(3)  # m, in the finger frame (Gaz et al. / Menagerie): at the finger body's origin

# Limits (Franka documentation).
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # rad/s
QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # rad/s^2
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # Nm
FINGER_MAX = 0.04  # m, opening of each finger
FINGER_FORCE = 20.0  # N per finger, as RLBench

Q_START = np.array([0.0, 0.1745, 0.0, -0.8727, 0.0, 1.2217, 0.7854])  # RLBench start pose
Q_HOME = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])  # Menagerie "home"

ARMATURE = 0.1  # kg m^2, as Menagerie
JOINT_DAMPING = 1.0  # Nm s/rad, as Menagerie

# Feedback gains of the joint controller (Nm/rad, Nm s/rad). Stiff enough that a 1 kg
# payload at arm's length sags by about a millimetre; damped near critically for the
# identified inertias plus armature at dt = 2 ms.
KP = np.array([4500.0, 4500.0, 3500.0, 3500.0, 1500.0, 1500.0, 1000.0])
KV = np.array([300.0, 300.0, 220.0, 220.0, 50.0, 50.0, 40.0])
FINGER_KP = 800.0  # N/m
FINGER_KV = 8.0  # N s/m

HAND_QUAT_ON_FLANGE = np.array([0.9238795, 0.0, 0.0, -0.3826834])  # wxyz, -45 deg about z
FINGER_OFFSET = 0.0584  # m along the hand z axis
TCP_OFFSET = 0.1034  # m from the flange to the point between the fingertips
# m, half footprint of the hand seen from above (hand x, finger axis y): the hand box
# (0.025 x 0.1 half size) with 5 mm margin. What a top-down grasp must keep clear of.
HAND_FOOTPRINT_HALF = (0.03, 0.105)

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
LINK_BODIES = tuple(f"link{i}" for i in range(8))

# Collision bits: robot geoms collide with the environment but not with each other.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 0
ENV_CONTYPE, ENV_CONAFFINITY = 2, 3

# Capsules per link in the link frame: (from xyz, to xyz, radius) [m]. Fitted by eye to the
# Panda's outline in the DH frames (each link's frame sits at its proximal joint).
LINK_CAPSULES: dict[int, list[tuple[tuple[float, ...], tuple[float, ...], float]]] = {
    0: [((-0.05, 0.0, 0.04), (0.0, 0.0, 0.12), 0.065)],
    1: [((0.0, 0.0, -0.19), (0.0, 0.0, -0.04), 0.06)],
    2: [((0.0, 0.0, -0.06), (0.0, 0.0, 0.06), 0.06), ((0.0, 0.0, 0.0), (0.0, -0.15, 0.0), 0.06)],
    3: [((0.0, 0.0, -0.17), (0.0, 0.0, -0.04), 0.06), ((0.0, 0.0, 0.0), (0.08, 0.0, 0.0), 0.055)],
    4: [((0.0, 0.0, -0.05), (0.0, 0.0, 0.05), 0.06), ((0.0, 0.0, 0.0), (-0.08, 0.09, 0.0), 0.055)],
    5: [((0.0, 0.0, -0.27), (0.0, 0.0, -0.1), 0.055), ((0.0, 0.07, -0.22), (0.0, 0.07, -0.06), 0.04)],
    6: [((0.0, 0.0, -0.04), (0.0, 0.0, 0.02), 0.055), ((0.0, 0.0, 0.0), (0.088, 0.0, 0.0), 0.05)],
    7: [((0.0, 0.0, -0.01), (0.0, 0.0, 0.08), 0.045)],
}
ARM_RGBA = (0.95, 0.95, 0.95, 1.0)
HAND_RGBA = (0.25, 0.25, 0.25, 1.0)


def dh_link_pose(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and quaternion (wxyz) of DH frame i+1 in frame i, at zero joint angle."""
    a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
    pos = np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])
    quat = np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0])
    return pos, quat


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """4x4 pose of the flange in the base frame, from the modified DH chain (numpy only).

    ``q``: one configuration (7,) -> (4, 4), or a batch (n, 7) -> (n, 4, 4)."""
    q = np.asarray(q, dtype=np.float64)
    batch = np.atleast_2d(q)
    n = len(batch)
    pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(8):
        a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
        theta = batch[:, i] if i < 7 else np.zeros(n)
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        # Craig: RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i)
        step = np.zeros((n, 4, 4))
        step[:, 0, 0], step[:, 0, 1], step[:, 0, 3] = ct, -st, a
        step[:, 1, 0], step[:, 1, 1], step[:, 1, 2], step[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
        step[:, 2, 0], step[:, 2, 1], step[:, 2, 2], step[:, 2, 3] = st * sa, ct * sa, ca, ca * d
        step[:, 3, 3] = 1.0
        pose = pose @ step
    return pose if q.ndim == 2 else pose[0]


def tcp_positions(q: np.ndarray) -> np.ndarray:
    """TCP positions [m, base frame] of joint configurations ``q`` (n, 7)."""
    pose = dh_forward_kinematics(np.atleast_2d(q))
    return pose[:, :3, 3] + pose[:, :3, 2] * TCP_OFFSET


def tcp_detour(q: np.ndarray, stride: int = 25) -> float:
    """TCP path length beyond the straight segment from its first to its last position [m].

    ``q``: a key action's joint trace (n, 7), one row per physics step; the path is sampled
    every ``stride`` steps (25: RLBench's 0.05 s control tick) and at its end. About 0 for a
    straight Cartesian move, however long; a roundabout path, an overshoot and return, or a
    planned path around an obstacle adds its extra length. The filter's detour coordinate for
    every key action, the last of a demo included (whose end state no later row holds).
    """
    q = np.asarray(q, dtype=np.float64)
    if len(q) < 2:
        return 0.0
    index = np.unique(np.append(np.arange(0, len(q), stride), len(q) - 1))
    p = tcp_positions(q[index])
    path = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    return max(0.0, path - float(np.linalg.norm(p[-1] - p[0])))


@dataclass(frozen=True)
class PandaIds:
    """Indices of the Panda's parts in a compiled model that contains it."""

    arm_qpos: np.ndarray  # (7,) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (7,) dof addresses of the arm joints
    finger_qpos: np.ndarray  # (2,)
    finger_dof: np.ndarray  # (2,)
    act_pos: np.ndarray  # (7,) position-gain actuators (ctrl = q_ref)
    act_vel: np.ndarray  # (7,) velocity-gain actuators (ctrl = qd_ref)
    act_finger: np.ndarray  # (2,) finger position actuators (ctrl = opening per finger, m)
    tcp_site: int
    hand_body: int
    finger_bodies: np.ndarray  # (2,)
    robot_bodies: np.ndarray  # every body of the robot, link0 .. fingers
    robot_geoms: np.ndarray  # every collision geom of the robot
    finger_geoms: np.ndarray

    @staticmethod
    def from_model(model: mujoco.MjModel, prefix: str = "") -> PandaIds:
        def jid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + name)

        def aid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, prefix + name)

        def bid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + name)

        arm = [jid(n) for n in ARM_JOINTS]
        fingers = [jid(n) for n in FINGER_JOINTS]
        bodies = [bid(n) for n in LINK_BODIES] + [bid("hand"), bid("left_finger"), bid("right_finger")]
        if min(arm + fingers + bodies) < 0:
            raise ValueError("model does not contain a complete Panda (see eril.robot.panda)")
        body_set = set(bodies)
        geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in body_set and model.geom_contype[g]])
        finger_bodies = np.array([bid("left_finger"), bid("right_finger")])
        return PandaIds(
            arm_qpos=model.jnt_qposadr[arm].copy(),
            arm_dof=model.jnt_dofadr[arm].copy(),
            finger_qpos=model.jnt_qposadr[fingers].copy(),
            finger_dof=model.jnt_dofadr[fingers].copy(),
            act_pos=np.array([aid(f"pos{i}") for i in range(1, 8)]),
            act_vel=np.array([aid(f"vel{i}") for i in range(1, 8)]),
            act_finger=np.array([aid("finger1"), aid("finger2")]),
            tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, prefix + "tcp"),
            hand_body=bid("hand"),
            finger_bodies=finger_bodies,
            robot_bodies=np.array(bodies),
            robot_geoms=geoms,
            finger_geoms=np.array([g for g in geoms if model.geom_bodyid[g] in set(finger_bodies)]),
        )


def _collision_geom(body: mujoco.MjsBody, **kwargs) -> mujoco.MjsGeom:
    geom = body.add_geom(**kwargs)
    geom.contype = ROBOT_CONTYPE
    geom.conaffinity = ROBOT_CONAFFINITY
    return geom


def add_panda(
    spec: mujoco.MjSpec,
    base_pos: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    base_quat: np.ndarray | tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    gravity_compensation: bool = True,
) -> mujoco.MjsBody:
    """Add the Panda (arm, hand, fingers, actuators, sensors) to ``spec``; returns link0.

    ``spec.compiler.degree`` must be False (all angles here are radians).
    """
    spec.compiler.degree = False
    parent = spec.worldbody.add_body(name="link0", pos=list(base_pos), quat=list(base_quat))
    links = [parent]
    for i in range(8):
        body = links[-1]
        body.mass = LINK_MASS[i]
        body.ipos = LINK_COM[i]
        body.fullinertia = LINK_INERTIA[i]
        body.explicitinertial = True
        body.gravcomp = 1.0 if gravity_compensation else 0.0
        for p0, p1, r in LINK_CAPSULES.get(i, []):
            _collision_geom(
                body,
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=list(p0) + list(p1),
                size=[r, 0, 0],
                rgba=list(ARM_RGBA),
            )
        if i == 7:
            break
        pos, quat = dh_link_pose(i)
        child = body.add_body(name=f"link{i + 1}", pos=pos, quat=quat)
        joint = child.add_joint(
            name=ARM_JOINTS[i],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[Q_MIN[i], Q_MAX[i]],
            armature=ARMATURE,
            damping=JOINT_DAMPING,
        )
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = [-TAU_MAX[i], TAU_MAX[i]]
        joint.actgravcomp = gravity_compensation
        links.append(child)

    flange_pos, _ = dh_link_pose(7)
    hand = links[-1].add_body(name="hand", pos=flange_pos, quat=HAND_QUAT_ON_FLANGE)
    hand.mass = HAND_MASS
    hand.ipos = HAND_COM
    hand.inertia = HAND_DIAG_INERTIA
    hand.explicitinertial = True
    hand.gravcomp = 1.0 if gravity_compensation else 0.0
    _collision_geom(
        hand, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, 0.03], size=[0.025, 0.1, 0.028], rgba=list(HAND_RGBA)
    )
    hand.add_site(name="tcp", pos=[0, 0, TCP_OFFSET], size=[0.005, 0, 0], rgba=[1, 0, 0, 0.5], group=4)

    for name, joint_name, sign in (("left_finger", FINGER_JOINTS[0], 1.0), ("right_finger", FINGER_JOINTS[1], -1.0)):
        finger = hand.add_body(name=name, pos=[0, 0, FINGER_OFFSET])
        finger.mass = FINGER_MASS
        # Explicit: an MjsBody left without ipos had its centre of mass put at the body offset
        # once more by the compiler (0.0584 m too far along the hand axis).
        finger.ipos = FINGER_COM
        finger.inertia = FINGER_DIAG_INERTIA
        finger.explicitinertial = True
        finger.gravcomp = 1.0 if gravity_compensation else 0.0
        joint = finger.add_joint(
            name=joint_name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, sign, 0], range=[0, FINGER_MAX], armature=0.01
        )
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        # Fingertip pad: the inner face sits on the hand's y = 0 plane when the finger is closed.
        pad = _collision_geom(
            finger,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, sign * 0.009, 0.027],
            size=[0.01, 0.009, 0.027],
            rgba=list(HAND_RGBA),
            friction=[1.5, 0.01, 0.001],
        )
        pad.condim = 4

    # Order matters: ctrl[0:7] = q_ref and ctrl[7:14] = qd_ref are contiguous views.
    for i in range(7):
        act = spec.add_actuator(name=f"pos{i + 1}", target=ARM_JOINTS[i], trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm[0] = KP[i]
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.biasprm[:3] = [0.0, -KP[i], 0.0]
    for i in range(7):
        act = spec.add_actuator(name=f"vel{i + 1}", target=ARM_JOINTS[i], trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm[0] = KV[i]
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.biasprm[:3] = [0.0, 0.0, -KV[i]]
    for i, joint_name in enumerate(FINGER_JOINTS):
        act = spec.add_actuator(name=f"finger{i + 1}", target=joint_name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm[0] = FINGER_KP
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.biasprm[:3] = [0.0, -FINGER_KP, -FINGER_KV]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [0.0, FINGER_MAX]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-FINGER_FORCE, FINGER_FORCE]
    return parent


def build_panda_model(
    base_pos: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0), gravity_compensation: bool = True
) -> mujoco.MjModel:
    """The Panda alone with its base at ``base_pos`` (used for IK and for model validation)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    add_panda(spec, base_pos=base_pos, gravity_compensation=gravity_compensation)
    return spec.compile()


def total_mass() -> float:
    """Mass of the Panda model in kg: links 0-7, hand and two fingers."""
    return float(LINK_MASS.sum() + HAND_MASS + 2 * FINGER_MASS)
