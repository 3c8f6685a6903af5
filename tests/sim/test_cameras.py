import numpy as np
import pytest

from eril.sim import scene
from eril.sim.cameras import CameraRig, depth_to_world, intrinsics_matrix
from eril.sim.executor import PandaSim

BOX_TOP = np.array([0.35, -0.2, scene.TABLE_TOP_Z + 0.1])


@pytest.fixture(scope="module")
def sim():
    spec = scene.new_scene_spec()
    scene.add_box(spec, "box", BOX_TOP - [0, 0, 0.05], (0.05, 0.05, 0.05), rgba=(0, 0, 1, 1), mass=None)
    return PandaSim(scene.compile_scene(spec))


def test_five_cameras_render_rgb_and_depth(sim):
    with CameraRig(sim.model) as rig:
        frames = rig.render_all(sim.data, scene.CAMERA_NAMES)
    assert set(frames) == {"front", "left_shoulder", "right_shoulder", "wrist", "overhead"}
    for frame in frames.values():
        assert frame.rgb.shape == (128, 128, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.shape == (128, 128)
        assert frame.rgb.std() > 5  # not a blank image
        assert np.isfinite(frame.depth).mean() > 0.5


@pytest.mark.parametrize("camera", ["front", "left_shoulder", "right_shoulder", "overhead"])
def test_point_cloud_is_in_the_world_frame(sim, camera):
    with CameraRig(sim.model) as rig:
        frame = rig.render(sim.data, camera)
    points = frame.point_cloud().reshape(-1, 3)
    rgb = frame.rgb.reshape(-1, 3).astype(int)
    blue = (rgb[:, 2] > rgb[:, 0] + 60) & (rgb[:, 2] > rgb[:, 1] + 60)
    assert blue.sum() > 10
    box_points = points[blue]
    # Every blue pixel lies on the box surface: inside its bounds (within a pixel's footprint).
    lo = BOX_TOP - [0.05, 0.05, 0.1] - 0.01
    hi = BOX_TOP + [0.05, 0.05, 0.0] + 0.01
    assert np.all((box_points >= lo) & (box_points <= hi))
    table = points[np.isfinite(points[:, 0]) & ~blue]
    assert np.min(table[:, 2]) > -0.01  # nothing below the floor


def test_depth_to_world_hand_computed():
    k = intrinsics_matrix(90.0, 2, 2)  # f = 1 px, centre (1, 1)
    depth = np.full((2, 2), 2.0)
    world = depth_to_world(depth, k, np.zeros(3), np.eye(3))
    # pixel (0, 0) centre at (0.5, 0.5): x = -0.5 * 2, y = +0.5 * 2, z = -2
    np.testing.assert_allclose(world[0, 0], [-1.0, 1.0, -2.0])
    depth[1, 1] = np.inf
    assert np.isnan(depth_to_world(depth, k, np.zeros(3), np.eye(3))[1, 1]).all()


def test_unknown_camera_is_a_clear_error(sim):
    with CameraRig(sim.model) as rig, pytest.raises(ValueError, match="unknown camera"):
        rig.render(sim.data, "ceiling")


def test_fused_cloud_spends_its_points_on_what_stands_on_the_table(sim):
    """What stands on the table keeps one point per 5 mm voxel when those fit in the cloud less
    TABLE_SHARE (evenly over 5 mm voxels, the box kept about one in ten); the table plane gets
    the rest."""
    from eril.sim.point_cloud import CLOUD_CAMERAS, TABLE_PLANE_M, TABLE_SHARE, VOXEL_M, fuse_point_cloud

    with CameraRig(sim.model) as rig:
        frames = [rig.render(sim.data, c) for c in CLOUD_CAMERAS]
    n = 4096
    cloud = fuse_point_cloud(frames, n)
    assert cloud.shape == (n, 6)
    on_plane = cloud[:, 2] < scene.TABLE_TOP_Z + TABLE_PLANE_M
    # Every 5 mm voxel above the plane that the cameras see is in the cloud.
    seen = np.concatenate([f.point_cloud().reshape(-1, 3) for f in frames])
    seen = seen[np.isfinite(seen).all(axis=1) & (seen >= scene.WORKSPACE_MIN).all(axis=1)]
    seen = seen[(seen <= scene.WORKSPACE_MAX).all(axis=1) & (seen[:, 2] >= scene.TABLE_TOP_Z + TABLE_PLANE_M)]
    voxels = {tuple(v) for v in np.floor((seen - scene.WORKSPACE_MIN) / VOXEL_M).astype(int)}
    assert len(voxels) < n - round(TABLE_SHARE * n)  # the case the test is about: they fit
    # One point per voxel (compared by count: float32 rounding moves points across voxel faces).
    assert len(np.unique(cloud[~on_plane, :3], axis=0)) == (~on_plane).sum() == len(voxels)
    assert on_plane.sum() == n - len(voxels)
    box = (np.abs(cloud[:, :3] - (BOX_TOP - [0, 0, 0.05])) <= [0.051, 0.051, 0.051]).all(axis=1)
    assert box.sum() >= 200  # the box's visible faces at 5 mm (the even cloud kept ~40)
