"""put_item_in_drawer: the cube ends resting on the chosen drawer's floor, released."""

import pytest

from eril.tasks import chest
from eril.tasks.demo import DemoRunner
from eril.tasks.put_item_in_drawer import CUBE_HALF, PULL


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("put_item_in_drawer")


@pytest.mark.parametrize("variation", range(3))
def test_cube_rests_in_the_opened_drawer(runner, variation):
    record = runner.run(variation, seed=20 + variation)
    assert record.success, record.failure
    task, sim = runner.task, runner.sim
    name = chest.DRAWERS[variation]
    assert task.joint_pos(sim, f"drawer_{name}_slide") == pytest.approx(PULL, abs=0.02)
    assert not task.is_grasped(sim)
    sim.settle(250)
    cube = task.body_pos(sim, "cube")
    floor = task.root_pos[2] + chest.FLOOR_H[variation]
    assert cube[2] == pytest.approx(floor + CUBE_HALF, abs=0.004)  # lying flat on the floor
    assert task.check_success(sim)
    others = [d for d in chest.DRAWERS if d != name]
    assert not any(task.inside_site(sim, f"drawer_{d}_volume", cube) for d in others)


def test_low_dim_names_match_the_state(runner):
    runner.reset(0, 0)
    names = runner.task.low_dim_names()
    assert len(names) == runner.task.low_dim_state(runner.sim).size == len(set(names))
