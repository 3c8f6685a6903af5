"""Counterfactual labels: perturbation sizes, determinism, rows, and `collect --counterfactuals`."""

import numpy as np
import pandas as pd
import pytest

from eril.data import counterfactuals as cf
from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.schema import DatasetError
from eril.sim.rotations import angle_between, xyzw_to_wxyz
from eril.tasks.demo import DemoRunner

ACTION = np.array([0.4, 0.1, 0.9, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])


def test_perturbations_have_the_stated_sizes_and_are_seeded():
    config = cf.PerturbationConfig()
    kinds = {"position": 0, "rotation": 0, "both": 0}
    for j in range(1, 31):
        a, d = cf.perturb(ACTION, j, cf.perturbation_rng(7, 2, j))
        b, e = cf.perturb(ACTION, j, cf.perturbation_rng(7, 2, j))
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(d, e)
        kind = cf.KINDS[(j - 1) % 3]
        kinds[kind] += 1
        moved, turned = np.linalg.norm(d[0:3]), np.linalg.norm(d[3:6])
        np.testing.assert_allclose(a[0:3] - ACTION[0:3], d[0:3])
        if kind == "rotation":
            assert moved == 0.0
        else:
            assert min(abs(moved - r) for r in config.position_radii) < 1e-12
        measured = angle_between(xyzw_to_wxyz(a[3:7]), xyzw_to_wxyz(ACTION[3:7]))
        if kind == "position":
            assert turned == 0.0 and measured < 1e-9
        else:
            assert min(abs(np.rad2deg(turned) - x) for x in config.rotation_angles_deg) < 1e-9
            assert measured == pytest.approx(turned, abs=1e-7)
        np.testing.assert_array_equal(a[7:9] - ACTION[7:9], d[6:8])
        assert set(a[7:9]) <= {0.0, 1.0}
    assert cf.perturb(ACTION, 1, cf.perturbation_rng(7, 2, 1))[0].tolist() != (
        cf.perturb(ACTION, 1, cf.perturbation_rng(7, 3, 1))[0].tolist()
    )
    flips = [cf.perturb(ACTION, j, cf.perturbation_rng(1, 0, j))[1][6:8] for j in range(1, 400)]
    assert 0.05 < np.mean(np.abs(flips)) < 0.15  # each flag flipped with probability 0.1


@pytest.fixture(scope="module")
def demo_rows():
    runner = DemoRunner("push_buttons")
    recorder = cf.SnapshotRecorder(runner)
    record = runner.run(2, 21, on_attempt=recorder.on_attempt, before_action=recorder.before_action)
    assert record.success
    first = cf.counterfactual_rows(runner, record, recorder.snapshots, 3, episode=0, seed=21)
    second = cf.counterfactual_rows(runner, record, recorder.snapshots, 3, episode=0, seed=21)
    return record, pd.DataFrame(first), pd.DataFrame(second)


def test_rows_share_the_state_and_are_deterministic(demo_rows):
    record, rows, again = demo_rows
    assert len(rows) == 4 * len(record.key_actions)
    assert rows["counterfactual"].all()
    pd.testing.assert_frame_equal(rows, again)  # same snapshot, same seeds: the same labels, bit for bit
    for ka in record.key_actions:
        at_k = rows[rows["k"] == ka.k]
        for state in at_k["observation.state"]:
            np.testing.assert_array_equal(state, ka.robot_state)
        ref = at_k.iloc[0]
        assert np.all(np.asarray(ref["perturbation"]) == 0.0)
        np.testing.assert_array_equal(ref["action"], ka.action)
        # The demo closes push_buttons' gripper to 10 %, a policy's action closes it fully: the same
        # arm motion, a slightly different gripper phase (the last one may also stop on success).
        assert ref["motion"] == ka.result.motion
        assert ref["action_work"] == pytest.approx(ka.result.work, abs=0.05)
    perturbed = rows[[np.any(np.asarray(p) != 0) for p in rows["perturbation"]]]
    assert len(perturbed) == 3 * len(record.key_actions)
    valid = perturbed[perturbed["motion"] != "invalid"]
    assert len(valid) > 0 and np.isfinite(valid["action_work"]).all()
    invalid = perturbed[perturbed["motion"] == "invalid"]
    assert invalid["action_work"].isna().all() and (invalid["n_steps"] == 0).all()
    # perturbed actions cost something else than the expert's
    assert (valid["action_work"].to_numpy() != rows.iloc[0]["action_work"]).any()


def test_collect_with_counterfactuals_keeps_the_expert_rows(tmp_path):
    plain, with_cf = tmp_path / "plain", tmp_path / "cf"
    collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(plain), seed=4, shard_size=2), command="test")
    config = CollectConfig(tasks=["push_buttons"], demos=2, out=str(with_cf), seed=4, shard_size=2, counterfactuals=2)
    collect(config, command="test")
    a, b = load_key_actions(plain), load_key_actions(with_cf)
    assert not a["counterfactual"].any()
    expert = b[~b["counterfactual"]].reset_index(drop=True)
    # the counterfactual executions after each demo change nothing of the demos themselves
    pd.testing.assert_frame_equal(expert, a)
    extra = b[b["counterfactual"]]
    assert len(extra) == 3 * len(a)
    assert (extra.groupby(["episode", "k"]).size() == 3).all()
    # the expert row of each state comes first, then its counterfactuals
    assert not b.groupby(["episode", "k"])["counterfactual"].first().any()
    with pytest.raises(DatasetError, match="other settings"):  # K is part of what a resume must match
        collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(with_cf), seed=4, shard_size=2), command="t")
    with pytest.raises(DatasetError, match="0 or more"):
        collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(tmp_path / "x"), counterfactuals=-1))


def test_recovery_rows_label_the_reached_state_with_the_experts_next_key_action():
    from eril.data.schema import RECOVERY_SCHEMA

    runner = DemoRunner("close_jar")
    recorder = cf.SnapshotRecorder(runner)
    record = runner.run(3, 5, on_attempt=recorder.on_attempt, before_action=recorder.before_action)
    assert record.success

    def run() -> tuple[pd.DataFrame, pd.DataFrame]:
        recovery = {name: [] for name in RECOVERY_SCHEMA.names}
        rows = cf.counterfactual_rows(runner, record, recorder.snapshots, 3, episode=0, seed=5, recovery=recovery)
        return pd.DataFrame(rows), pd.DataFrame(recovery)

    rows, rec = run()
    pd.testing.assert_frame_equal(rec, run()[1])  # seeded and deterministic, as the counterfactuals
    last = record.key_actions[-1].k
    assert len(rec) > 0 and rec["k"].between(1, last).all()
    # Each comes from a perturbed, executable execution of key action k - 1 that kept the flags.
    perturbed = {(r.k, tuple(r.perturbation)) for r in rows.itertuples() if r.motion != "invalid"}
    for _, r in rec.iterrows():
        assert (r["k"] - 1, tuple(r["perturbation"])) in perturbed
        assert np.any(np.asarray(r["perturbation"][:6]) != 0) and not np.any(np.asarray(r["perturbation"][6:]))
        demo = record.key_actions[r["k"]]
        assert r["waypoint"] == demo.waypoint
        np.testing.assert_array_equal(r["action"][7:9], demo.action[7:9])  # the demo's flags
        assert not np.allclose(r["observation.state"], demo.robot_state)  # the state reached, not the demo's
    # The expert lifts the lid straight up from wherever the TCP is: the label follows the state.
    lifts = rec[rec["waypoint"] == "lift"]
    assert len(lifts) > 0
    for action, state in zip(lifts["action"], lifts["observation.state"], strict=True):
        np.testing.assert_allclose(action[0:2], state[14:16], atol=1e-9)

    # Two steps: the first-step rows are the same; each second-step row follows the expert's next
    # key action from the reached state, so a grasp that is off is seen again one key action on.
    recovery2 = {name: [] for name in RECOVERY_SCHEMA.names}
    cf.counterfactual_rows(runner, record, recorder.snapshots, 3, 0, 5, recovery=recovery2, recovery_steps=2)
    rec2 = pd.DataFrame(recovery2)
    assert set(rec["steps"]) == {1} and set(rec2["steps"]) == {1, 2}
    first = rec2[rec2["steps"] == 1].reset_index(drop=True)
    pd.testing.assert_frame_equal(first, rec)
    second = rec2[rec2["steps"] == 2]
    assert len(second) > 0 and second["k"].between(2, last).all()
    for _, r in second.iterrows():
        assert (r["k"] - 2, tuple(r["perturbation"])) in perturbed
        assert r["waypoint"] == record.key_actions[r["k"]].waypoint
        np.testing.assert_array_equal(r["action"][7:9], record.key_actions[r["k"]].action[7:9])
    # the second step starts where the first step's expert action left the arm: its TCP near that target
    for _, r in second.iterrows():
        parent = first[(first["k"] == r["k"] - 1) & first["perturbation"].map(lambda p, r=r: p == r["perturbation"])]
        assert len(parent) == 1
        np.testing.assert_allclose(r["observation.state"][14:17], parent.iloc[0]["action"][0:3], atol=0.01)


def test_collect_recovery_needs_counterfactuals_and_stores_a_verified_table(tmp_path):
    from eril.data.dataset import load_recovery
    from eril.policy.data import expert_rows, with_recovery

    with pytest.raises(DatasetError, match="--counterfactuals"):
        collect(CollectConfig(tasks=["push_buttons"], demos=1, out=str(tmp_path / "x"), recovery=True))
    assert not (tmp_path / "x").exists()  # refused before anything was written
    one = {"tasks": ["push_buttons"], "demos": 1, "out": str(tmp_path / "x"), "counterfactuals": 1}
    with pytest.raises(DatasetError, match="--recovery too"):
        collect(CollectConfig(**one, recovery_steps=2))
    with pytest.raises(DatasetError, match="at least 1"):
        collect(CollectConfig(**one, recovery=True, recovery_steps=0))
    out = tmp_path / "rec"
    config = CollectConfig(tasks=["push_buttons"], demos=2, out=str(out), seed=4, counterfactuals=1, recovery=True)
    collect(config, command="test")
    rec = load_recovery(out, ["push_buttons"])
    assert len(rec) > 0 and set(rec["episode"]) <= {0, 1}
    expert = expert_rows(load_key_actions(out, ["push_buttons"]))
    both = with_recovery(expert, out, "push_buttons")
    assert len(both) == len(expert) + len(rec)
    with pytest.raises(DatasetError, match="other settings"):  # recovery is part of what a resume must match
        collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(out), seed=4, counterfactuals=1), command="t")
    # A truncated recovery file makes the shard incomplete: loaders refuse it, naming the file.
    path = next((out / "recovery" / "push_buttons").glob("*.parquet"))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        load_recovery(out, ["push_buttons"])
