"""The energy measures: each against a hand computation, on a synthetic and on real executed traces."""

import math

import numpy as np
import pytest

from eril import measures
from eril.errors import ConfigError
from eril.sim.tracking import StepTrace

# Gaz et al. 2019 friction of joint 1 and the assumed copper-loss constants of joints 1 and 5,
# written out here (not read from the module) so the test checks the numbers too.
PHI1, PHI2, PHI3 = 0.54615, 5.1181, 0.039533
R1, K1, R5, K5 = 0.5, 9.0, 1.0, 4.0
DT = 0.002


def synthetic() -> StepTrace:
    """Three steps; joint 1 moves +, +, - and joint 5 moves once; contact at step 2 only."""
    q = np.zeros((4, 7))
    q[1:, 0] = [0.01, 0.03, 0.02]  # joint 1 displacements: +0.01, +0.02, -0.01 rad
    q[2:, 4] = 0.004  # joint 5: +0.004 rad at step 2
    tau = np.zeros((3, 7))
    tau[:, 0] = [20.0, -5.0, 10.0]  # Nm
    tau[:, 4] = [0.0, 3.0, -2.0]
    qd = np.diff(q, axis=0) / DT  # what MuJoCo's Euler step gives: dq = qd dt
    return StepTrace(q, tau, qd, np.zeros((3, 2)), np.array([False, True, False]), DT)


def friction_1(v: float) -> float:
    return PHI1 / (1 + math.exp(-PHI2 * (v + PHI3))) - PHI1 / (1 + math.exp(-PHI2 * PHI3))


def friction_1_joint5(v: float) -> float:
    p1, p2, p3 = 0.83904, 8.3469, 0.026226
    return p1 / (1 + math.exp(-p2 * (v + p3))) - p1 / (1 + math.exp(-p2 * p3))


def test_each_measure_on_a_hand_computed_trace():
    got = measures.label(synthetic())
    # work: |20|*0.01 + |-5|*0.02 + |3|*0.004 + |10|*0.01 = 0.2 + 0.1 + 0.012 + 0.1
    assert got["action_work"] == pytest.approx(0.412, abs=1e-12)
    # positive: 20*0.01 = 0.2 and 3*0.004 = 0.012; -5*0.02 and 10*(-0.01) are braking
    assert got["action_positive_work"] == pytest.approx(0.212, abs=1e-12)
    friction = sum(friction_1(v) * v * DT for v in (5.0, 10.0, -5.0))
    friction += friction_1_joint5(2.0) * 2.0 * DT
    assert got["action_friction_loss"] == pytest.approx(friction, rel=1e-12)
    copper = R1 / K1**2 * (20.0**2 + 5.0**2 + 10.0**2) * DT + R5 / K5**2 * (3.0**2 + 2.0**2) * DT
    assert got["action_copper_loss"] == pytest.approx(copper, rel=1e-12)
    assert got["action_work_contact"] == pytest.approx(0.1 + 0.012, abs=1e-12)  # step 2 only
    assert got["action_work_free_space"] == pytest.approx(0.2 + 0.1, abs=1e-12)


def test_friction_dissipates_in_both_directions_and_vanishes_at_rest():
    model = measures.FrictionModel()
    v = np.linspace(-2, 2, 401)[:, None].repeat(7, axis=1)
    assert (model.torque(v) * v >= 0).all()
    np.testing.assert_allclose(model.torque(np.zeros(7)), 0.0, atol=1e-15)


def test_copper_loss_constants_are_configurable_and_recorded():
    trace = synthetic()
    base = measures.get("copper_loss")(trace)
    doubled = measures.parse_params({"copper_loss": {"resistance_ohm": [1.0, 1, 1, 1, 2, 2, 2]}})
    assert measures.get("copper_loss")(trace, doubled["copper_loss"]) == pytest.approx(2 * base, rel=1e-12)
    recorded = measures.describe(doubled)["copper_loss"]["params"]
    assert tuple(recorded["resistance_ohm"]) == (1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0)
    assert measures.dataset_params({"measures": measures.describe(doubled)})["copper_loss"] == doubled["copper_loss"]
    for bad, match in (
        ({"copper_loss": {"resistance_ohm": [1.0, 2.0]}}, "7 finite numbers"),
        ({"copper_loss": {"inductance": [1.0] * 7}}, "unknown constants"),
        ({"copper_loss": {"torque_constant_Nm_per_A": [0.0] * 7}}, "torque constants > 0"),
        ({"work": {"x": 1}}, "no constants"),
        ({"watts": {}}, "unknown measure"),
    ):
        with pytest.raises(ConfigError, match=match):
            measures.parse_params(bad)


def test_unknown_measure_lists_the_measures():
    with pytest.raises(ConfigError) as err:
        measures.get("electrical")
    message = str(err.value)
    assert "\n" not in message and all(name in message for name in measures.names())


def _loop_work(trace: StepTrace, steps) -> float:
    """The paper's work by plain loops over steps and joints."""
    total = 0.0
    for t in steps:
        for j in range(7):
            total += abs(trace.tau[t, j]) * abs(trace.q[t + 1, j] - trace.q[t, j])
    return total


@pytest.fixture(scope="module")
def bare_scene_actions():
    """A free move above a box, then down and a grasp (fingers touch the box), in the bare scene."""
    from eril.sim import scene
    from eril.sim.executor import PandaSim

    spec = scene.new_scene_spec()
    scene.add_box(spec, "box", (0.35, 0.1, 0.777), (0.02, 0.02, 0.025), mass=0.5)
    sim = PandaSim(scene.compile_scene(spec, graspable=["box"]))
    down = sim.observe().tcp_quaternion
    free = sim.execute([0.35, 0.1, 0.95, *down, 1, 0])
    grasp = sim.execute([0.35, 0.1, 0.777, *down, 0, 1])
    assert grasp.grasped == ["box"]
    return free, grasp


def test_measures_of_real_key_actions_match_a_hand_computation(bare_scene_actions):
    for result in bare_scene_actions:
        trace = result.trace
        got = measures.label(trace)
        assert got["action_work"] == result.work  # the collected label is the executor's, bit for bit
        assert got["action_work"] == pytest.approx(_loop_work(trace, range(len(trace.tau))), rel=1e-12)
        dq = np.diff(trace.q, axis=0)
        np.testing.assert_allclose(dq, trace.qd * trace.dt, atol=1e-12)  # Euler: dq = qd dt
        positive = sum(max(trace.tau[t, j] * dq[t, j], 0.0) for t in range(len(dq)) for j in range(7))
        assert got["action_positive_work"] == pytest.approx(positive, rel=1e-12)
        friction = sum(friction_1(v) * v * trace.dt for v in trace.qd[:, 0])  # joint 1 alone
        assert 0 < friction < got["action_friction_loss"]
        copper_1 = sum(R1 / K1**2 * tau**2 * trace.dt for tau in trace.tau[:, 0])
        assert 0 < copper_1 < got["action_copper_loss"]
        contact = np.flatnonzero(trace.contact)
        free = np.flatnonzero(~trace.contact)
        assert got["action_work_contact"] == pytest.approx(_loop_work(trace, contact), rel=1e-12, abs=1e-15)
        assert got["action_work_free_space"] == pytest.approx(_loop_work(trace, free), rel=1e-12)
    free_move, grasp = bare_scene_actions
    assert not free_move.trace.contact.any()  # nothing near the hand on the way above the box
    assert free_move.trace.contact.shape == (free_move.n_steps,)
    assert grasp.trace.contact.any() and not grasp.trace.contact[:50].all()  # closing on the box


def test_holding_a_mechanism_is_contact():
    """turn_tap: approaching the handle is free space; turning it (held, on a hinge) is all contact."""
    from eril.tasks.demo import DemoRunner

    record = DemoRunner("turn_tap").run(0, 0)
    assert record.success
    approach, turn = record.key_actions[0], record.key_actions[-1]
    assert turn.waypoint == "turn_handle" and turn.result.trace.contact.all()
    assert measures.label(turn.result.trace)["action_work_free_space"] == 0.0
    assert not approach.result.trace.contact[:100].any()
