"""The fused point cloud of the scene cameras: what a visual (RVT-style) policy sees.

RVT and RVT-2 fuse RLBench's four RGB-D cameras (front, both shoulders, wrist) into one cloud
cropped to the scene bounds. Collection (``eril collect --point-cloud N``) and the environment
(``TaskEnv(point_cloud=N)``) both call :func:`fuse_point_cloud`, so a policy trains and rolls
out on identical inputs. A cloud is a fixed number of points (N, 6): world xyz [m] and RGB in
[0, 1]; stored as float16 xyz + uint8 RGB (9 bytes a point, :func:`encode_cloud`), which keeps
a 100-demo task at a few MB instead of the ~150 KB per keyframe of four PNG image pairs.

Where the points go: evenly over 5 mm voxels, the table top alone would take about 90 % of them
(measured on 10 of the 12 tasks at 4096 points: 210-460 points left on the objects and the arm,
about one per 2 cm). The table plane is a known, constant background, so the cloud spends at
most :data:`TABLE_SHARE` of its points there and the rest on what stands on it (a table-plane
removal, as point-cloud pipelines do, that keeps a sparse table so flat marks on it stay visible).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from eril.sim.cameras import CameraFrame
from eril.sim.scene import TABLE_TOP_Z, WORKSPACE_MAX, WORKSPACE_MIN

CLOUD_CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")  # RLBench's, as RVT uses them
VOXEL_M = 0.005  # points closer than this are merged before subsampling (cameras overlap)
TABLE_PLANE_M = 0.003  # points less than this above the table top are the table plane
TABLE_SHARE = 0.25  # at most this fraction of the cloud on the table plane (more if nothing else is seen)
# Which rule chose the points, recorded by collection: a policy must roll out on the clouds it
# trained on. 1: evenly over all voxels (datasets before 2026-12-18); 2: the table plane capped.
CLOUD_LAYOUT = 2


def fuse_point_cloud(
    frames: Iterable[CameraFrame],
    n_points: int,
    low: np.ndarray = WORKSPACE_MIN,
    high: np.ndarray = WORKSPACE_MAX,
) -> np.ndarray:
    """(n_points, 6) float32: xyz [m] and RGB [0, 1] of the cameras' points inside [low, high].

    Deterministic: one point per 5 mm voxel (the first camera's); the voxels above the table
    plane first, every i-th in voxel order (spatially even) down to what :data:`TABLE_SHARE`
    leaves, then the table plane's voxels, evenly, in the rest; fewer points than ``n_points``
    are repeated.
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
    on_plane = xyz_all[first, 2] < TABLE_TOP_Z + TABLE_PLANE_M
    above, plane = first[~on_plane], first[on_plane]
    n_above = min(len(above), n_points - min(len(plane), round(TABLE_SHARE * n_points)))
    n_plane = min(len(plane), n_points - n_above)
    keep = np.resize(np.concatenate([_evenly(above, n_above), _evenly(plane, n_plane)]), n_points)
    return np.concatenate([xyz_all[keep], rgb_all[keep] / 255.0], axis=1).astype(np.float32)


def _evenly(index: np.ndarray, n: int) -> np.ndarray:
    """``n`` entries of ``index`` spread evenly over it (all of it if it has at most ``n``)."""
    if len(index) <= n:
        return index
    return index[np.linspace(0, len(index) - 1, n).round().astype(np.int64)]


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
