"""Rotation helpers in torch, shared by the policies and the energy predictor (differentiable)."""

from __future__ import annotations

import torch


def quat_xyzw_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw (any norm) -> (..., 3, 3) rotation matrices; sign-invariant."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def matrix_to_euler_xyz(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) extrinsic x-y-z Euler angles [rad] (scipy "xyz":
    R = Rz(c) Ry(b) Rx(a)). Away from gimbal lock (b = +-90 deg) it matches scipy; at it the split
    between a and c is arbitrary, as in any Euler convention."""
    a = torch.atan2(matrix[..., 2, 1], matrix[..., 2, 2])
    b = torch.asin((-matrix[..., 2, 0]).clamp(-1.0, 1.0))
    c = torch.atan2(matrix[..., 1, 0], matrix[..., 0, 0])
    return torch.stack([a, b, c], dim=-1)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions (..., 4)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def axis_quat(angle: torch.Tensor, axis: int) -> torch.Tensor:
    """xyzw quaternion of a rotation by ``angle`` [rad] about world axis ``axis`` (0 x, 1 y, 2 z)."""
    zero = torch.zeros_like(angle)
    parts = [zero, zero, zero]
    parts[axis] = torch.sin(angle / 2)
    return torch.stack([*parts, torch.cos(angle / 2)], dim=-1)


def euler_xyz_to_quat(angles: torch.Tensor) -> torch.Tensor:
    """(..., 3) extrinsic x-y-z Euler angles [rad] (scipy "xyz") -> xyzw quaternion, w >= 0."""
    qx, qy, qz = (axis_quat(angles[..., i], i) for i in range(3))
    q = quat_multiply(qz, quat_multiply(qy, qx))
    return torch.where(q[..., 3:4] < 0, -q, q)
