"""turn_tap: the demo turns the chosen handle outwards about its hinge; the other stays."""

import numpy as np
import pytest

from eril.tasks.demo import DemoRunner
from eril.tasks.turn_tap import HANDLES, TURN


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("turn_tap")


@pytest.mark.parametrize("variation", range(2))
def test_only_the_chosen_handle_turns(runner, variation):
    record = runner.run(variation, seed=30 + variation)
    assert record.success, record.failure
    task, sim = runner.task, runner.sim
    for i, name in enumerate(HANDLES):
        angle = task.joint_pos(sim, f"tap_{name}_hinge")
        if i == variation:
            assert angle == pytest.approx(TURN, abs=0.05)  # outwards, as far as the wrist turned
        else:
            assert abs(angle) < 0.02, f"the {name} handle turned by {angle:.3f} rad"
    # The wrist turned about the hinge axis: the TCP is still on it.
    hub = task.body_pos(sim, f"tap_{HANDLES[variation]}")
    assert np.linalg.norm(sim.observe().tcp_position[:2] - hub[:2]) < 0.003


def test_low_dim_names_match_the_state(runner):
    runner.reset(0, 0)
    names = runner.task.low_dim_names()
    assert len(names) == runner.task.low_dim_state(runner.sim).size == len(set(names))
