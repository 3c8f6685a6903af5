"""The fused point cloud of the scene cameras: what a visual (RVT-style) policy sees.

RVT and RVT-2 fuse RLBench's four RGB-D cameras (front, both shoulders, wrist) into one cloud
cropped to the scene bounds. Collection (``eril collect --point-cloud N``) and the environment
(``TaskEnv(point_cloud=N)``) both call :func:`fuse_point_cloud`, so a policy trains and rolls
out on identical inputs. A cloud is a fixed number of points (N, 6): world xyz [m] and RGB in
[0, 1]; stored as float16 xyz + uint8 RGB (9 bytes a point, :func:`encode_cloud`), which keeps
a 100-demo task at a few MB instead of the ~150 KB per keyframe of four PNG image pairs.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from eril.sim.cameras import CameraFrame
from eril.sim.scene import WORKSPACE_MAX, WORKSPACE_MIN

CLOUD_CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")  # RLBench's, as RVT uses them
VOXEL_M = 0.005  # points closer than this are merged before subsampling (cameras overlap)


def fuse_point_cloud(
    frames: Iterable[CameraFrame],
    n_points: int,
    low: np.ndarray = WORKSPACE_MIN,
    high: np.ndarray = WORKSPACE_MAX,
) -> np.ndarray:
    """(n_points, 6) float32: xyz [m] and RGB [0, 1] of the cameras' points inside [low, high].

    Deterministic: one point per 5 mm voxel (the first camera's), then every i-th voxel in
    voxel order (spatially even) down to ``n_points``; fewer points than that are repeated.
    """
    if n_points < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    xyz, rgb = [], []
    for frame in frames:
        points = frame.point_cloud().reshape(-1, 3)
        inside = np.isfinite(points).all(axis=1) & (points >= low).all(axis=1) & (points <= high).all(axis=1)
        xyz.append(points[inside])
        rgb.append(frame.rgb.reshape(-1, 3)[inside])
    xyz_all = np.concatenate(xyz) if xyz else np.zeros((0, 3))
    rgb_all = np.concatenate(rgb) if rgb else np.zeros((0, 3), np.uint8)
    if len(xyz_all) == 0:  # nothing in view (should not happen: the table is always there)
        return np.zeros((n_points, 6), np.float32)
    voxels = np.floor((xyz_all - low) / VOXEL_M).astype(np.int64)
    _, first = np.unique(voxels, axis=0, return_index=True)  # sorted by voxel: x-major order
    if len(first) > n_points:
        first = first[np.linspace(0, len(first) - 1, n_points).round().astype(np.int64)]
    keep = np.resize(first, n_points)
    return np.concatenate([xyz_all[keep], rgb_all[keep] / 255.0], axis=1).astype(np.float32)


def encode_cloud(cloud: np.ndarray) -> bytes:
    """(N, 6) cloud -> bytes: float16 xyz (0.25 mm resolution near 1 m) then uint8 RGB."""
    cloud = np.asarray(cloud, dtype=np.float32)
    xyz = cloud[:, :3].astype("<f2").tobytes()
    rgb = np.clip(np.round(cloud[:, 3:6] * 255.0), 0, 255).astype(np.uint8).tobytes()
    return xyz + rgb


def decode_cloud(data: bytes) -> np.ndarray:
    """Inverse of :func:`encode_cloud`: (N, 6) float32."""
    if len(data) % 9:
        raise ValueError(f"a point cloud record is 9 bytes per point; got {len(data)} bytes")
    n = len(data) // 9
    xyz = np.frombuffer(data[: 6 * n], dtype="<f2").reshape(n, 3).astype(np.float32)
    rgb = np.frombuffer(data[6 * n :], dtype=np.uint8).reshape(n, 3).astype(np.float32) / 255.0
    return np.concatenate([xyz, rgb], axis=1)
