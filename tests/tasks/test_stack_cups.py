"""stack_cups: the hollow, tapered cups really nest; one stacked cup is not enough."""

import pytest

from eril.tasks.demo import DemoRunner
from eril.tasks.stack_cups import BASE, CUP_HEIGHT, NEST_STEP


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("stack_cups")


def drop_into(runner, cup: str, below: str, height: float) -> float:
    """Drop ``cup`` with its bottom ``height`` above ``below``'s; returns where it rests (m above)."""
    task, sim = runner.task, runner.sim
    base = task.body_pos(sim, below)
    local = task.root_rotation().T @ (base + [0, 0, height] - task.root_pos)
    task.place_free(sim, cup, local)
    sim.forward()
    sim.settle(750)
    return float(task.body_pos(sim, cup)[2] - base[2])


def test_cups_nest_inside_each_other(runner):
    runner.reset(0, 5)
    first = drop_into(runner, "cup0", f"cup{BASE}", NEST_STEP + 0.03)
    assert NEST_STEP - 0.005 < first < NEST_STEP + 0.015  # inside, not resting on the rim
    second = drop_into(runner, "cup2", "cup0", NEST_STEP + 0.03)
    assert NEST_STEP - 0.005 < second < NEST_STEP + 0.015
    assert first + second < CUP_HEIGHT
    assert runner.task.check_success(runner.sim)


def test_one_stacked_cup_does_not_succeed(runner):
    runner.reset(1, 5)
    drop_into(runner, "cup0", f"cup{BASE}", NEST_STEP + 0.03)
    assert not runner.task.check_success(runner.sim)
