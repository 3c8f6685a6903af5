"""Deterministic execution: the same planned action from the same snapshot gives the same work
in this process, in a new process, and while other processes load the CPU."""

import json
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from eril.sim import snapshot
from eril.sim.planner import PlannerConfig, plan_to_any
from eril.tasks.demo import DemoRecord, DemoRunner

# place_wine_at_rack_location, variation 0: key actions 0 (before_neck) and 3 (front_of_slot,
# the bottle held) are planned around the rack (seen in the d50 dataset, episode 0).
TASK, VARIATION, SEED = "place_wine_at_rack_location", 0, 3285505555
PLANNED_KS = (0, 3)

CHILD = textwrap.dedent(
    """
    import json, pickle, sys
    from eril.sim import snapshot
    from eril.tasks.demo import DemoRunner
    with open(sys.argv[1], "rb") as f:
        task, items = pickle.load(f)
    runner = DemoRunner(task)
    runner.reset(1, 999)  # an unrelated episode first: nothing of it may leak into the result
    out = []
    for snap, action in items:
        snapshot.restore(runner.sim, snap, runner.task)
        r = runner.sim.execute(action)
        out.append([r.work.hex(), r.n_steps, r.motion, float(r.trace.q[-1].sum()).hex()])
    print(json.dumps(out))
    """
)


def _result_key(r) -> list:
    return [r.work.hex(), r.n_steps, r.motion, float(r.trace.q[-1].sum()).hex()]


@pytest.fixture(scope="module")
def planned():
    """(runner, [(snapshot, action, expected key)]) for the planned key actions of one demo."""
    runner = DemoRunner(TASK)
    snaps = []
    runner.reset(VARIATION, SEED)
    record = DemoRecord(TASK, VARIATION, SEED, SEED, 1, False)
    runner.execute_waypoints(record, before_action=lambda _k: snaps.append(snapshot.take(runner.sim, runner.task)))
    items = []
    for k in PLANNED_KS:
        ka = record.key_actions[k]
        assert ka.result.motion == "planned", "the fixture needs planned key actions"
        # Executed as a policy's action (no linear-only flag): the same planning path.
        snapshot.restore(runner.sim, snaps[k], runner.task)
        first = runner.sim.execute(ka.action)
        assert first.motion == "planned"
        items.append((snaps[k], ka.action, _result_key(first)))
    return runner, items


def _run_here(runner, items) -> list:
    out = []
    for snap, action, _ in items:
        snapshot.restore(runner.sim, snap, runner.task)
        out.append(_result_key(runner.sim.execute(action)))
    return out


def test_same_process_repeat(planned):
    runner, items = planned
    assert _run_here(runner, items) == [key for *_, key in items]


def test_new_process_gives_identical_work(planned, tmp_path):
    _, items = planned
    path = tmp_path / "snaps.pkl"
    path.write_bytes(pickle.dumps((TASK, [(s, a) for s, a, _ in items])))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    child = json.loads(proc.stdout.strip().splitlines()[-1])
    assert child == [key for *_, key in items]


def test_under_cpu_load_gives_identical_work(planned):
    runner, items = planned
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(3)]
    try:
        loaded = _run_here(runner, items)
    finally:
        for p in hogs:
            p.kill()
            p.wait()
    assert loaded == [key for *_, key in items]


def test_restore_puts_back_the_executor_random_state(planned):
    """IK restarts draw from the executor's generator and plans are seeded by its plan counter: both restored."""
    runner, items = planned
    snap, action, expected = items[1]
    snapshot.restore(runner.sim, snap, runner.task)
    assert runner.sim._plan_count == snap.plan_count > 0
    runner.sim.rng.random(3)  # another position in the stream: other IK restarts, another motion
    other = _result_key(runner.sim.execute(action))
    snapshot.restore(runner.sim, snap, runner.task)
    assert _result_key(runner.sim.execute(action)) == expected
    assert other[0] != expected[0]


def test_planner_is_a_function_of_its_seed():
    """Planning is independent of what OMPL planned before in the process."""
    rng = np.random.default_rng(0)
    centre, radius = np.zeros(7), 0.6

    def valid(q: np.ndarray) -> bool:  # a ball obstacle between start and goal
        return float(np.linalg.norm(q[:3] - centre[:3])) > radius

    start = np.array([-1.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    goal = np.array([1.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    config = PlannerConfig()
    a = plan_to_any(valid, start, [goal], config, seed=5)
    plan_to_any(valid, start, [goal + rng.normal(0, 0.05, 7)], config, seed=9)  # unrelated use of OMPL's RNGs
    b = plan_to_any(valid, start, [goal], config, seed=5)
    c = plan_to_any(valid, start, [goal], config, seed=6)
    assert a is not None and b is not None and c is not None
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)
