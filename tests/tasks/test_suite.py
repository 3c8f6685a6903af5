"""Every task: scripted demos succeed, the success check flips, doing nothing fails."""

import importlib.util

import numpy as np
import pytest

from eril.tasks import TASK_NAMES, make_task
from eril.tasks.demo import DemoRecord, DemoRunner

IMPLEMENTED = [n for n in TASK_NAMES if importlib.util.find_spec(f"eril.tasks.{n}") is not None]


def test_all_twelve_tasks_exist():
    assert IMPLEMENTED == list(TASK_NAMES)


SEEDS = (0, 1, 2)


def variation_for(name: str, seed: int) -> int:
    n = make_task(name).num_variations
    return (seed * 7919) % n  # spread over the variations


@pytest.fixture(scope="module", params=IMPLEMENTED)
def runner(request):
    return DemoRunner(request.param)


def test_demos_succeed_and_success_flips(runner):
    name = runner.task.name
    for seed in SEEDS:
        variation = variation_for(name, seed)
        record = runner.run(variation, seed)
        assert record.success, f"{name} v{variation} seed {seed}: {record.failure}"
        assert len(record.key_actions) >= 2
        assert record.work > 0
        # Replay the successful attempt: not solved at reset, solved after the waypoints.
        runner.reset(variation, record.attempt_seed)
        assert not runner.task.check_success(runner.sim), f"{name}: solved before the demo"
        replay = DemoRecord(name, variation, seed, record.attempt_seed, 1, False)
        runner.execute_waypoints(replay)
        assert runner.task.check_success(runner.sim), f"{name}: replay of a successful demo failed"
        assert replay.work == pytest.approx(record.work, rel=1e-9)  # deterministic


def test_doing_nothing_or_wandering_does_not_succeed(runner):
    name = runner.task.name
    runner.reset(variation_for(name, 0), 123)
    sim = runner.sim
    start = sim.observe()
    sim.settle(500)
    assert not runner.task.check_success(sim), f"{name}: solved by waiting"
    up = np.concatenate([start.tcp_position + [0.05, 0.05, -0.12], start.tcp_quaternion, [1, 1]])
    sim.execute(up)
    closed = np.concatenate([start.tcp_position, start.tcp_quaternion, [0, 1]])
    sim.execute(closed)
    assert not runner.task.check_success(sim), f"{name}: solved by moving in the air"


def test_task_declares_its_spec(runner):
    task = runner.task
    assert task.num_variations >= 1 and task.rlbench_keyframes > 0
    for v in (0, task.num_variations - 1):
        assert isinstance(task.describe(v), str) and task.describe(v)
    runner.reset(0, 0)
    state = task.low_dim_state(runner.sim)
    assert state.ndim == 1 and state.size > 0 and np.all(np.isfinite(state))
    names = task.low_dim_names()
    assert len(names) == state.size and len(set(names)) == len(names)
    runner.reset(task.num_variations - 1, 1)
    assert task.low_dim_state(runner.sim).shape == state.shape
    with pytest.raises(ValueError, match="variations"):
        runner.reset(task.num_variations, 0)
