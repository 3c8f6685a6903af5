"""Headless RGB-D rendering of the scene's cameras and conversion to world-frame point clouds.

The GL backend is chosen when mujoco is first imported: ``import eril`` defaults it to EGL on
a machine without a display (``MUJOCO_GL=osmesa`` selects OSMesa).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

IMAGE_SIZE = 128  # px, RLBench / RVT camera resolution


@dataclass
class CameraFrame:
    """One camera's observation: RGB (H, W, 3) uint8, depth (H, W) float32 in m, pose, intrinsics."""

    rgb: np.ndarray
    depth: np.ndarray
    position: np.ndarray  # (3,) camera centre in world [m]
    rotation: np.ndarray  # (3, 3) camera-to-world rotation (MuJoCo convention: looks along -z)
    intrinsics: np.ndarray  # (3, 3) pinhole matrix K [px]

    def point_cloud(self) -> np.ndarray:
        """World-frame points (H, W, 3) in m; pixels without geometry are NaN."""
        return depth_to_world(self.depth, self.intrinsics, self.position, self.rotation)


def intrinsics_matrix(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole matrix for a MuJoCo camera with vertical field of view ``fovy_deg``."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def depth_to_world(depth: np.ndarray, intrinsics: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Back-project a depth image (distance along the optical axis, m) into world points."""
    height, width = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    depth = np.where(valid, depth, 0.0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    # Image rows grow downward, camera y grows upward; the camera looks along its -z.
    cam = np.stack([(u - cx) * depth / fx, -(v - cy) * depth / fy, -depth], axis=-1)
    world = cam @ rotation.T + position
    world[~valid] = np.nan
    return world


class CameraRig:
    """Renders the named cameras of a model headlessly; use as a context manager."""

    def __init__(self, model: mujoco.MjModel, size: int = IMAGE_SIZE, far_clip: float = 5.0):
        self.model = model
        self.size = size
        self.far_clip = far_clip
        self._renderer = mujoco.Renderer(model, size, size)

    def __enter__(self) -> CameraRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _update(self, data: mujoco.MjData, camera: str) -> None:
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the scene has {names}")
        self._renderer.update_scene(data, camera=camera)
        # Shadows and reflections cost 5-10x in software GL and add nothing to a policy's input.
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def render(self, data: mujoco.MjData, camera: str) -> CameraFrame:
        """RGB + depth of one camera at the current state of ``data``."""
        self._update(data, camera)
        self._renderer.disable_depth_rendering()
        rgb = self._renderer.render().copy()
        self._renderer.enable_depth_rendering()
        depth = self._renderer.render().astype(np.float32)
        self._renderer.disable_depth_rendering()
        depth[depth >= self.far_clip] = np.inf
        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        return CameraFrame(
            rgb=rgb,
            depth=depth,
            position=data.cam_xpos[cam_id].copy(),
            rotation=data.cam_xmat[cam_id].reshape(3, 3).copy(),
            intrinsics=intrinsics_matrix(self.model.cam_fovy[cam_id], self.size, self.size),
        )

    def render_all(self, data: mujoco.MjData, cameras: tuple[str, ...]) -> dict[str, CameraFrame]:
        return {name: self.render(data, name) for name in cameras}
