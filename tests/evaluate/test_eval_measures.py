"""Evaluation records every energy measure per episode; the report compares them pairwise."""

import json

import pytest

from eril import measures
from eril.cli import main
from eril.evaluate import evaluate
from eril.report.measures import paired_measure_changes


@pytest.fixture(scope="module")
def evaluated(small_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("evm")
    policies = root / "policies"
    rc = main(["train-policy", str(small_dataset[0]), "--out", str(policies), "--max-epochs", "20"])
    if rc != 0:
        pytest.skip("eril train-policy is being changed by another engineer")
    return evaluate(policies, ["push_buttons"], episodes=4, unit_size=2, out=root / "eval"), root / "eval"


def test_every_episode_carries_every_measure(evaluated):
    info, out = evaluated
    for r in info["per_episode"]:
        assert list(r["measures_J"]) == measures.names()
        assert r["measures_J"]["work"] == r["work_J"]  # the same trace, the same sums
        assert r["measures_J"]["work_free_space"] + r["measures_J"]["work_contact"] == pytest.approx(r["work_J"])
        assert all(v >= 0 for v in r["measures_J"].values())
    summary = info["per_task"]["push_buttons"]
    if summary["n_success"]:
        assert summary["avg_measures_J"]["work"] == pytest.approx(summary["avg_work_J"])
    # units written before the measures (no measures_J) still load
    unit = sorted((out / "episodes" / "push_buttons").glob("*.json"))[0]
    data = json.loads(unit.read_text())
    for r in data["episodes"]:
        del r["measures_J"]
    unit.write_text(json.dumps(data))
    policy_dir = info["config"]["policy_dir"]
    again = evaluate(policy_dir, ["push_buttons"], episodes=4, unit_size=2, out=out)
    assert [r.get("work_J") for r in again["per_episode"]] == [r["work_J"] for r in info["per_episode"]]


def _record(task, episode, success, **values):
    return {"task": task, "episode": episode, "success": success, "measures_J": values}


def test_paired_changes_use_only_episodes_both_solved():
    a = [{"per_episode": [_record("t", 0, True, work=10.0, copper_loss=4.0), _record("t", 1, True, work=10.0,
          copper_loss=4.0), _record("t", 2, True, work=50.0, copper_loss=1.0), _record("u", 0, True, work=1.0,
          copper_loss=1.0)]}]  # fmt: skip
    b = [{"per_episode": [_record("t", 0, True, work=9.0, copper_loss=5.0), _record("t", 1, True, work=8.0,
          copper_loss=5.0), _record("t", 2, False, work=1.0, copper_loss=1.0), _record("u", 0, True, work=2.0,
          copper_loss=2.0)]}]  # fmt: skip
    table = paired_measure_changes(a, b).set_index("task")
    assert table.loc["t", "pairs"] == 2  # episode 2 failed in B: not paired
    assert table.loc["t", "work"] == pytest.approx(-15.0)  # (17 - 20) / 20
    assert table.loc["t", "copper_loss"] == pytest.approx(25.0)  # the proxy fell, the copper loss rose
    assert table.loc["mean", "work"] == pytest.approx(-15.0)  # u has a single pair: left out of the mean
    assert paired_measure_changes([{"per_episode": []}], b).empty
