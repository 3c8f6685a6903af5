"""Quaternion helpers. The public API (key actions, observations) uses xyzw, as RLBench
and RVT do; MuJoCo uses wxyz internally."""

from __future__ import annotations

import mujoco
import numpy as np


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]], dtype=np.float64)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]], dtype=np.float64)


def mat_to_wxyz(mat: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(9))
    return quat


def wxyz_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat.reshape(3, 3)


def angle_between(q1_wxyz: np.ndarray, q2_wxyz: np.ndarray) -> float:
    """Rotation angle in rad between two orientations (sign-invariant)."""
    dot = abs(float(np.dot(q1_wxyz, q2_wxyz)) / (np.linalg.norm(q1_wxyz) * np.linalg.norm(q2_wxyz)))
    return 2.0 * float(np.arccos(min(1.0, dot)))


def slerp(q1_wxyz: np.ndarray, q2_wxyz: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation along the shorter arc, t in [0, 1]."""
    q1 = np.asarray(q1_wxyz, float) / np.linalg.norm(q1_wxyz)
    q2 = np.asarray(q2_wxyz, float) / np.linalg.norm(q2_wxyz)
    dot = float(np.dot(q1, q2))
    if dot < 0.0:
        q2, dot = -q2, -dot
    if dot > 0.9995:
        out = q1 + t * (q2 - q1)
        return out / np.linalg.norm(out)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q1 + np.sin(t * theta) * q2) / np.sin(theta)


def yaw_quat_wxyz(yaw: float) -> np.ndarray:
    """Rotation about world z by ``yaw`` rad."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_mul(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a_wxyz, float), np.asarray(b_wxyz, float))
    return out
