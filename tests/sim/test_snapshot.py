"""Snapshots: restore the state before key action k, re-execute the rest: bit-identical outcome."""

import pickle

import mujoco
import numpy as np
import pytest

from eril.sim import snapshot
from eril.sim.executor import PandaSim
from eril.tasks.demo import DemoRunner
from eril.tasks.registry import TASK_NAMES


def physics_state(sim: PandaSim) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(sim.model, snapshot.STATE_SPEC))
    mujoco.mj_getState(sim.model, sim.data, out, snapshot.STATE_SPEC)
    return out


def model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Every numeric array of the model: a field a task changes that snapshots miss shows up here."""
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name)
        if isinstance(value, np.ndarray) and value.dtype != object:
            out[name] = value.copy()
    return out


def run_with_snapshots(runner: DemoRunner, variation: int, seed: int):
    snaps: list[snapshot.Snapshot] = []
    models: list[dict] = []

    def before(_k: int) -> None:
        snaps.append(snapshot.take(runner.sim, runner.task))
        models.append(model_arrays(runner.sim.model))

    def new_attempt(_a: int) -> None:
        snaps.clear()
        models.clear()

    record = runner.run(variation, seed, on_attempt=new_attempt, before_action=before)
    return record, snaps, models


@pytest.mark.parametrize("task", TASK_NAMES)
def test_restore_and_replay_is_bit_identical(task):
    runner = DemoRunner(task)
    record, snaps, models = run_with_snapshots(runner, variation=1 % runner.task.num_variations, seed=11)
    assert record.success, record.failure
    sim = runner.sim
    final_state = physics_state(sim)
    final_model = model_arrays(sim.model)
    final_task = runner.task.low_dim_state(sim).copy()
    k = len(record.key_actions) // 2
    # Another episode in between: reset moves the task root, recolours, reseeds the executor.
    runner.reset(0, 12345)
    snapshot.restore(sim, snaps[k], runner.task)
    restored = model_arrays(sim.model)
    for name, value in models[k].items():
        assert np.array_equal(restored[name], value, equal_nan=True), f"model field {name} not restored"
    ka0 = record.key_actions[k]
    np.testing.assert_array_equal(sim.observe().to_vector(), ka0.robot_state)
    np.testing.assert_array_equal(runner.task.low_dim_state(sim), ka0.task_state)
    for ka in record.key_actions[k:]:
        result = sim.execute(ka.action, linear_only=ka.linear_only, gripper_opening=ka.gripper_opening)
        assert result.motion == ka.result.motion
        assert result.n_steps == ka.result.n_steps
        assert result.work == ka.result.work, (ka.waypoint, result.work, ka.result.work)
    np.testing.assert_array_equal(physics_state(sim), final_state)
    after = model_arrays(sim.model)
    for name, value in final_model.items():
        assert np.array_equal(after[name], value, equal_nan=True), f"model field {name} differs after replay"
    np.testing.assert_array_equal(runner.task.low_dim_state(sim), final_task)
    assert runner.task.check_success(sim)


def test_snapshot_pickles_and_checks_its_scene():
    runner = DemoRunner("push_buttons")
    runner.reset(2, 4)
    snap = snapshot.take(runner.sim, runner.task)
    copy = pickle.loads(pickle.dumps(snap))
    np.testing.assert_array_equal(copy.physics, snap.physics)
    other = DemoRunner("open_drawer")
    with pytest.raises(ValueError, match="another scene"):
        snapshot.restore(other.sim, snap)
    with pytest.raises(ValueError, match="pass the object"):
        snapshot.restore(runner.sim, snap)


def test_restore_resets_what_execution_changed():
    """Without restoring, a second execution from 'the same' point differs; with it, it is identical."""
    runner = DemoRunner("push_buttons")
    runner.reset(2, 4)
    sim = runner.sim
    snap = snapshot.take(sim, runner.task)
    target = sim.observe()
    action = np.concatenate([target.tcp_position + [0.05, 0.0, -0.05], target.tcp_quaternion, [1, 0]])
    first = sim.execute(action)
    drifted = sim.execute(action)  # from where the first left the robot: (almost) no motion
    assert drifted.work != first.work
    snapshot.restore(sim, snap, runner.task)
    again = sim.execute(action)
    assert again.work == first.work and again.n_steps == first.n_steps
