"""Key-action execution: reaching, gripper, grasping, planning, bad input."""

import numpy as np
import pytest

from eril.errors import InvalidActionError
from eril.sim import scene
from eril.sim.executor import PandaSim
from eril.sim.rotations import angle_between, quat_mul, wxyz_to_xyzw, xyzw_to_wxyz, yaw_quat_wxyz
from eril.work import trajectory_work

TABLE = scene.TABLE_TOP_Z


def make_sim(boxes=(), walls=(), seed=0):
    spec = scene.new_scene_spec()
    for name, pos, half, mass in boxes:
        scene.add_box(spec, name, pos, half, mass=mass)
    for name, pos, half in walls:
        scene.add_box(spec, name, pos, half, mass=None)
    sim = PandaSim(scene.compile_scene(spec, graspable=[b[0] for b in boxes]), seed=seed)
    sim.settle(50)
    return sim


@pytest.fixture(scope="module")
def empty_sim():
    return make_sim()


def down(sim):
    return sim.observe().tcp_quaternion


def action(xyz, quat_xyzw, gripper_open=1, ignore=0):
    return np.concatenate([xyz, quat_xyzw, [gripper_open, ignore]])


@pytest.mark.parametrize(
    "xyz,yaw",
    [((0.4, 0.2, 0.95), 0.0), ((0.2, -0.25, 0.85), 0.6), ((0.4, 0.05, 1.1), -1.0), ((0.3, 0.3, 1.3), 1.5)],
)
def test_reachable_target_is_reached(empty_sim, xyz, yaw):
    sim = empty_sim
    sim.reset()
    quat = wxyz_to_xyzw(quat_mul(yaw_quat_wxyz(yaw), xyzw_to_wxyz(down(sim))))
    result = sim.execute(action(xyz, quat))
    state = sim.observe()
    assert np.linalg.norm(state.tcp_position - np.array(xyz)) < 0.005
    assert np.rad2deg(angle_between(xyzw_to_wxyz(state.tcp_quaternion), xyzw_to_wxyz(quat))) < 3.0
    assert result.motion == "linear"
    assert result.work > 0 and result.n_steps > 0 and result.joint_path_length > 0.1


def test_result_work_is_the_metered_trajectory_work(empty_sim):
    sim = empty_sim
    sim.reset()
    result = sim.execute(action((0.35, -0.1, 0.9), down(sim)))
    trace = result.trace
    assert trace.q.shape == (result.n_steps + 1, 7) and trace.tau.shape == (result.n_steps, 7)
    assert result.work == pytest.approx(trajectory_work(trace.tau, trace.q))
    assert result.joint_path_length == pytest.approx(np.linalg.norm(np.diff(trace.q, axis=0), axis=1).sum())
    # Moving the arm further costs more.
    sim.reset()
    far = sim.execute(action((0.35, -0.35, 0.8), down(sim)))
    assert far.work > result.work


def test_gripper_opens_and_closes(empty_sim):
    sim = empty_sim
    sim.reset()
    here = sim.observe().tcp_position
    sim.execute(action(here, down(sim), gripper_open=0))
    assert not sim.observe().gripper_open and sim.observe().finger_opening.max() < 0.002
    sim.execute(action(here, down(sim), gripper_open=1))
    assert sim.observe().gripper_open


def test_grasped_box_moves_with_hand_and_is_released():
    box_pos = (0.35, 0.1, TABLE + 0.025)
    sim = make_sim(boxes=[("box", box_pos, (0.02, 0.02, 0.025), 0.5)])
    q = down(sim)
    box = sim.scene.graspable_bodies["box"]
    sim.execute(action((0.35, 0.1, 0.95), q))
    result = sim.execute(action((0.35, 0.1, TABLE + 0.025), q, gripper_open=0, ignore=1))
    assert result.grasped == ["box"]
    lift = sim.execute(action((0.2, -0.15, 1.05), q, gripper_open=0, ignore=1))
    tcp = sim.observe().tcp_position
    assert np.linalg.norm(sim.data.xpos[box] - tcp) < 0.01
    assert sim.data.xpos[box][2] > TABLE + 0.2
    # The held box's weight loads the arm: the same move costs more work with it.
    released = sim.execute(action((0.2, -0.15, 1.05), q, gripper_open=1))
    assert released.released == ["box"]
    sim.settle(400)
    assert sim.data.xpos[box][2] < TABLE + 0.03  # fell back onto the table
    assert lift.work > 0


def test_held_box_costs_more_work():
    def carry(mass):
        sim = make_sim(boxes=[("box", (0.35, 0.1, TABLE + 0.025), (0.02, 0.02, 0.025), mass)])
        q = down(sim)
        sim.execute(action((0.35, 0.1, TABLE + 0.025), q, gripper_open=1, ignore=1))
        sim.execute(action((0.35, 0.1, TABLE + 0.025), q, gripper_open=0, ignore=1))
        return sim.execute(action((0.35, 0.1, 1.2), q, gripper_open=0, ignore=1)).work

    assert carry(2.0) > carry(0.05) + 3.0


def test_blocked_straight_line_is_replanned_around_obstacle():
    wall = ("wall", (0.35, 0.125, 1.1), (0.08, 0.02, 0.12))
    sim = make_sim(walls=[wall])
    target = action((0.35, 0.3, 0.95), down(sim), ignore=0)
    result = sim.execute(target)
    assert result.motion == "planned"
    assert not result.collided
    assert result.position_error < 0.005
    sim.checker.sync(sim.data, [])
    assert all(sim.checker.is_free(q) for q in result.trace.q[::2])


def test_ignore_collisions_takes_the_straight_line():
    wall = ("wall", (0.35, 0.125, 1.1), (0.08, 0.02, 0.12))
    sim = make_sim(walls=[wall])
    result = sim.execute(action((0.35, 0.3, 0.95), down(sim), ignore=1))
    assert result.motion == "linear"
    assert result.collided  # it went straight into the wall


def test_unreachable_target_raises_invalid_action(empty_sim):
    empty_sim.reset()
    with pytest.raises(InvalidActionError, match="out of reach"):
        empty_sim.execute(action((0.7, 0.5, 0.62), down(empty_sim)))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_action_is_rejected(empty_sim, bad):
    a = action((0.3, 0.0, 1.0), down(empty_sim))
    a[4] = bad
    with pytest.raises(InvalidActionError, match="non-finite"):
        empty_sim.execute(a)


def test_wrong_length_and_zero_quaternion_are_rejected(empty_sim):
    with pytest.raises(InvalidActionError, match="9 values"):
        empty_sim.execute(np.zeros(8))
    with pytest.raises(InvalidActionError, match="zero norm"):
        empty_sim.execute(np.array([0.3, 0, 1.0, 0, 0, 0, 0, 1, 0]))


def test_non_unit_quaternion_is_normalised(empty_sim):
    sim = empty_sim
    sim.reset()
    q = down(sim)
    result = sim.execute(action((0.4, 0.0, 1.0), 3.0 * q))
    assert result.rotation_error < np.deg2rad(1.0)
    assert result.position_error < 0.005


def test_out_of_workspace_target_is_clipped(empty_sim):
    sim = empty_sim
    sim.reset()
    result = sim.execute(action((0.3, 0.9, 1.0), down(sim)))
    assert result.clipped
    assert np.linalg.norm(sim.observe().tcp_position - np.array([0.3, scene.WORKSPACE_MAX[1], 1.0])) < 0.005
