"""stack_cups: the hollow, tapered cups really nest; one stacked cup is not enough."""

import numpy as np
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


def test_the_demo_takes_the_cup_nearer_the_hand_first(runner):
    """Which cup a demo stacks first is a rule the scene shows, not the cups' index order."""
    task, sim = runner.task, runner.sim
    firsts = set()
    for seed in range(6):
        runner.reset(seed, seed)
        tcp = sim.observe().tcp_position[:2]
        distance = {i: np.linalg.norm(task.body_pos(sim, f"cup{i}")[:2] - tcp) for i in (0, 2)}
        nearer = min(distance, key=distance.get)
        names = [wp.name for wp in task.waypoints(sim)]
        assert names[0] == f"above_cup{nearer}" and names[5] == f"above_cup{2 - nearer}"
        firsts.add(nearer)
        # Decided at reset: the other cup moved under the hand later does not change it.
        local = task.root_rotation().T @ (np.array([*tcp, task.root_pos[2]]) - task.root_pos)
        task.place_free(sim, f"cup{2 - nearer}", (local[0], local[1], 0.0005))
        sim.forward()
        assert task.waypoints(sim)[0].name == f"above_cup{nearer}"
    assert firsts == {0, 2}  # both orders occur in six scenes
