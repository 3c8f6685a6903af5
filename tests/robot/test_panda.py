import mujoco
import numpy as np
import pytest

from eril.robot import panda


@pytest.fixture(scope="module")
def model():
    return panda.build_panda_model()


def test_forward_kinematics_matches_independent_dh_chain(model):
    data = mujoco.MjData(model)
    flange_in_hand = np.array([0.0, 0.0, 0.0])  # the hand body origin is the flange
    hand = model.body("hand").id
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(panda.Q_MIN, panda.Q_MAX)
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        pose = panda.dh_forward_kinematics(q)
        np.testing.assert_allclose(data.xpos[hand], pose[:3, 3] + flange_in_hand, atol=1e-12)
        # The hand is the flange rotated -45 deg about z.
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, panda.HAND_QUAT_ON_FLANGE)
        np.testing.assert_allclose(data.xmat[hand].reshape(3, 3), pose[:3, :3] @ rot.reshape(3, 3), atol=1e-12)


def test_tcp_is_between_the_fingertips(model):
    data = mujoco.MjData(model)
    data.qpos[:7] = panda.Q_HOME
    mujoco.mj_kinematics(model, data)
    pose = panda.dh_forward_kinematics(panda.Q_HOME)
    tcp = data.site("tcp").xpos
    np.testing.assert_allclose(tcp, pose[:3, 3] + pose[:3, 2] * panda.TCP_OFFSET, atol=1e-12)


def test_total_mass_is_the_identified_panda(model):
    # links 0-7 (Gaz et al.) + hand 0.73 + two fingers 0.015
    assert model.body_mass.sum() == pytest.approx(17.451901, abs=1e-6)
    assert panda.total_mass() == pytest.approx(model.body_mass.sum())


def test_limits_are_in_the_model(model):
    for i in range(7):
        np.testing.assert_allclose(model.jnt_range[i], [panda.Q_MIN[i], panda.Q_MAX[i]])
        np.testing.assert_allclose(model.jnt_actfrcrange[i], [-panda.TAU_MAX[i], panda.TAU_MAX[i]])
        assert model.jnt_actfrclimited[i]


def test_torque_limits_are_enforced(model):
    data = mujoco.MjData(model)
    data.qpos[:7] = panda.Q_HOME
    data.ctrl[:7] = panda.Q_HOME + np.array([1.5, -1.0, 1.5, 1.0, -1.5, 1.0, 1.5])  # huge errors
    peak = np.zeros(7)
    for _ in range(50):
        mujoco.mj_step(model, data)
        peak = np.maximum(peak, np.abs(data.qfrc_actuator[:7]))
    assert np.all(peak <= panda.TAU_MAX + 1e-9)
    assert np.all(peak >= panda.TAU_MAX - 1e-6)  # every joint saturated at its limit


def test_hand_and_fingers_centre_of_mass_is_the_reference(model):
    # Reference (/work/shared/reference/panda.md, Gaz et al. 2019): hand 0.73 kg with its COM at
    # (-0.01, 0, 0.03) m in the hand frame; each finger 0.015 kg with its COM at its own origin,
    # which sits 0.0584 m along the hand's z axis and slides along +-y by the finger opening.
    # Numbers written out here, not taken from the module, so that a wrong constant fails.
    hand_mass, hand_com = 0.73, np.array([-0.01, 0.0, 0.03])
    finger_mass, finger_z = 0.015, 0.0584
    data = mujoco.MjData(model)
    hand = model.body("hand").id
    finger_qpos = [model.jnt_qposadr[model.joint(n).id] for n in panda.FINGER_JOINTS]
    rng = np.random.default_rng(1)
    for opening in (0.0, 0.013, 0.04):
        data.qpos[:7] = rng.uniform(panda.Q_MIN, panda.Q_MAX)
        data.qpos[finger_qpos] = opening
        mujoco.mj_forward(model, data)
        local = (
            hand_mass * hand_com
            + finger_mass * np.array([0.0, opening, finger_z])
            + finger_mass * np.array([0.0, -opening, finger_z])
        ) / (hand_mass + 2 * finger_mass)
        expected = data.xpos[hand] + data.xmat[hand].reshape(3, 3) @ local
        # subtree_com of the hand: hand + both fingers (before the fix, 2.3 mm off along the hand axis)
        np.testing.assert_allclose(data.subtree_com[hand], expected, atol=1e-12)
        for name, sign in (("left_finger", 1.0), ("right_finger", -1.0)):
            finger = model.body(name).id
            np.testing.assert_allclose(
                data.xipos[finger],
                data.xpos[hand] + data.xmat[hand].reshape(3, 3) @ np.array([0.0, sign * opening, finger_z]),
                atol=1e-12,
            )


def test_batched_tcp_positions_are_the_models_tcp_site(model):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q = rng.uniform(panda.Q_MIN, panda.Q_MAX, (50, 7))
    batched = panda.tcp_positions(q)
    for qi, p in zip(q, batched, strict=True):
        data.qpos[:7] = qi
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(p, data.site("tcp").xpos, atol=1e-12)


def test_tcp_detour_is_the_extra_path_length():
    q0, q1 = panda.Q_HOME, panda.Q_START
    assert panda.tcp_detour(np.tile(q0, (100, 1))) == 0.0
    there = np.linspace(q0, q1, 500)
    # Out and back: the whole path is extra (the TCP ends where it started).
    trace = np.concatenate([there, there[::-1][1:]])
    one_way = np.linalg.norm(np.diff(panda.tcp_positions(there), axis=0), axis=1).sum()
    assert one_way > 0.05
    np.testing.assert_allclose(panda.tcp_detour(trace), 2 * one_way, rtol=0.01)
    # One way along a joint-space line: a slightly curved TCP path, so a small positive detour.
    assert 0.0 <= panda.tcp_detour(there) < 0.1 * one_way
