"""light_bulb_in: a bulb dropped over the socket seats in it; only the target bulb counts."""

import pytest

from eril.tasks.demo import DemoRunner
from eril.tasks.light_bulb_in import GLASS_ABOVE_BASE, LAMP_HEIGHT


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("light_bulb_in")


def drop_bulb_in_socket(runner, bulb: str) -> None:
    task, sim = runner.task, runner.sim
    socket = task.site_pos(sim, "socket_detector")
    local = task.root_rotation().T @ (socket - task.root_pos)
    local[2] = LAMP_HEIGHT + 0.005 + GLASS_ABOVE_BASE  # the base's bottom 5 mm above the rim
    task.place_free(sim, bulb, local)
    sim.forward()
    sim.settle(500)


def test_bulbs_stand_in_their_holders(runner):
    runner.reset(0, 3)
    sim = runner.sim
    before = [runner.task.body_pos(sim, f"bulb{i}") for i in range(2)]
    sim.settle(500)
    for i in range(2):
        assert runner.task.body_pos(sim, f"bulb{i}") == pytest.approx(before[i], abs=1e-3)


def test_target_bulb_dropped_over_the_socket_seats_in_it(runner):
    runner.reset(5, 3)
    drop_bulb_in_socket(runner, f"bulb{runner.task.target}")
    assert runner.task.check_success(runner.sim)


def test_other_bulb_in_the_socket_does_not_succeed(runner):
    runner.reset(6, 3)
    drop_bulb_in_socket(runner, f"bulb{1 - runner.task.target}")
    assert not runner.task.check_success(runner.sim)
