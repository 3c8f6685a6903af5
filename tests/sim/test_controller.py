"""The joint controller and the work meter's torque source."""

import mujoco
import numpy as np
import pytest

from eril.robot import panda
from eril.sim import scene
from eril.sim.executor import PandaSim


@pytest.fixture(scope="module")
def sim():
    spec = scene.new_scene_spec()
    return PandaSim(scene.compile_scene(spec))


@pytest.mark.parametrize("q", [panda.Q_START, panda.Q_HOME, np.array([0.5, 0.6, -0.4, -1.2, 0.3, 1.8, 0.2])])
def test_static_hold_torque_equals_inverse_dynamics_gravity(sim, q):
    sim.reset(q=q)
    sim.settle(500)
    tau = sim.data.qfrc_actuator[:7].copy()
    # MuJoCo's inverse dynamics at rest (qvel = qacc = 0): the torque that holds the pose.
    inv = mujoco.MjData(sim.model)
    inv.qpos[:] = sim.data.qpos
    mujoco.mj_inverse(sim.model, inv)
    gravity = inv.qfrc_inverse[:7]
    big = np.abs(gravity) > 0.5
    np.testing.assert_allclose(tau[big], gravity[big], rtol=0.01)
    np.testing.assert_allclose(tau[~big], gravity[~big], atol=0.005)
    assert np.abs(sim.data.qpos[:7] - q).max() < 1e-4


def test_meter_reads_the_whole_motor_torque(sim):
    # qfrc_actuator carries the gravity support routed through the actuators.
    sim.reset(q=panda.Q_START)
    sim.settle(10)
    assert abs(sim.data.qfrc_actuator[1]) > 10.0  # shoulder holds the arm up
    assert abs(sim.data.actuator_force[:14].sum(axis=0)) < abs(sim.data.qfrc_actuator[1])


def test_physics_rate(sim):
    assert sim.model.opt.timestep <= 0.002
