"""open_drawer: the demo pulls out the chosen drawer only, by about the pull distance."""

import pytest

from eril.tasks import chest
from eril.tasks.demo import DemoRunner
from eril.tasks.open_drawer import PULL


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("open_drawer")


@pytest.mark.parametrize("variation", range(3))
def test_only_the_chosen_drawer_opens(runner, variation):
    record = runner.run(variation, seed=10 + variation)
    assert record.success, record.failure
    task, sim = runner.task, runner.sim
    for i, name in enumerate(chest.DRAWERS):
        opened = task.joint_pos(sim, f"drawer_{name}_slide")
        if i == variation:
            assert opened == pytest.approx(PULL, abs=0.02)
        else:
            assert abs(opened) < 0.005, f"the {name} drawer moved by {opened:.3f} m"
    assert task.is_grasped(sim, f"drawer_{chest.DRAWERS[variation]}")


def test_low_dim_names_match_the_state(runner):
    runner.reset(0, 0)
    names = runner.task.low_dim_names()
    assert len(names) == runner.task.low_dim_state(runner.sim).size == len(set(names))
