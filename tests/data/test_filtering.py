import json
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.filtering import FilterConfig, atypical_mask, filter_dataset, flag_atypical, straight_line_detour
from eril.data.schema import DatasetError, write_shard_table
from eril.errors import ConfigError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("filter") / "push"
    collect(CollectConfig(tasks=["push_buttons"], demos=30, out=str(out), shard_size=10, seed=11), command="test")
    return out


def plant_outliers(root, rows_per_shard=1):
    """Turn a few real key actions into stuck states: 5x the work for the same motion."""
    planted = []
    for path in sorted((root / "data" / "push_buttons").glob("shard-*.parquet")):
        table = pq.read_table(path)
        work = table["action_work"].to_numpy().copy()
        idx = np.argsort(table["arm_motion"].to_numpy())[:rows_per_shard]  # small motions
        work[idx] = work[idx] * 5.0 + 60.0
        table = table.set_column(table.column_names.index("action_work"), "action_work", pa.array(work))
        write_shard_table(root, path, table)  # keeps the shard manifest in agreement (loaders verify it)
        for i in idx:
            planted.append((int(table["episode"][int(i)].as_py()), int(table["k"][int(i)].as_py())))
    return planted


def test_planted_outliers_are_flagged_and_nothing_is_deleted(dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    before = load_key_actions(root)
    planted = plant_outliers(root)
    summary = filter_dataset(root)
    after = load_key_actions(root)
    assert len(after) == len(before) and "atypical" in after.columns
    flagged = set(map(tuple, after.loc[after["atypical"], ["episode", "k"]].to_numpy().tolist()))
    assert set(planted) <= flagged
    assert after["atypical"].mean() < 0.2  # typical samples are kept
    assert int(summary.loc[0, "atypical"]) == len(flagged)
    meta = json.loads((root / "meta" / "filter.json").read_text())
    per_waypoint = meta["per_task"]["push_buttons"]
    assert {"above_button0", "press_button0"} <= set(per_waypoint)
    assert all(p["n"] >= 1 for p in per_waypoint.values())
    assert (root / "plots" / "filter_push_buttons.png").stat().st_size > 1000
    filter_dataset(root)  # idempotent: the column is replaced, not duplicated
    assert load_key_actions(root).columns.tolist().count("atypical") == 1


def test_atypical_mask_on_a_dense_line_with_far_points():
    rng = np.random.default_rng(0)
    motion = rng.uniform(0.2, 2.0, 300)
    work = 25 * motion + rng.normal(0, 0.5, 300)
    motion = np.concatenate([motion, [0.3, 0.25]])
    # High torque for little motion: far apart, by several of the step's work spreads (off-trend
    # points closer than ~4 robust spreads of a line-shaped step hide in it: the filter's limit).
    work = np.concatenate([work, [150.0, 160.0]])
    mask, params = atypical_mask(motion, work, FilterConfig())
    assert mask[-2:].all() and mask[:-2].mean() < 0.1


def test_small_groups_fall_back_to_robust_deviation():
    motion = np.array([0.50, 0.52, 0.49, 0.51, 0.50, 1.60])
    work = np.array([10.0, 10.3, 9.9, 10.1, 10.2, 31.0])
    mask, params = atypical_mask(motion, work, FilterConfig())
    assert mask.tolist() == [False] * 5 + [True]
    assert "too small" in params["method"]
    calm, _ = atypical_mask(motion[:5], work[:5], FilterConfig())
    assert not calm.any()
    with pytest.raises(DatasetError, match="no key actions"):
        atypical_mask(np.ones(0), np.ones(0), FilterConfig())


def test_repeatable_steps_are_not_flagged_for_metering_noise():
    """A step that repeats to 1e-3 J: deviations below the spread floors are not atypical."""
    rng = np.random.default_rng(1)
    motion = 0.2 + rng.normal(0, 1e-4, 60)
    work = 4.0 + rng.normal(0, 1e-3, 60)
    work[0] += 0.05  # 50 standard deviations, but 0.05 J
    mask, _ = atypical_mask(motion, work, FilterConfig())
    assert not mask.any()


def synthetic_frame(rng, n_episodes=60):
    """Two waypoints per episode: a short approach and a long, rarer kind of move (every 8th episode)."""
    rows = []
    for e in range(n_episodes):
        rows.append(("t", e, 0, "approach", rng.normal(0.3, 0.03), rng.normal(8.0, 0.4), False))
        if e % 8 == 0:
            rows.append(("t", e, 1, "transfer", rng.normal(2.5, 0.2), rng.normal(60.0, 4.0), False))
    rows.append(("t", 3, 0, "approach", 0.3, 8.0, True))  # counterfactual rows are never flagged...
    rows.append(("t", 5, 0, "approach", 3.0, 90.0, True))  # ... however far they lie
    frame = pd.DataFrame(rows, columns=["task", "episode", "k", "waypoint", "arm_motion", "action_work", "cf"])
    frame["episode_success"] = True
    return frame.rename(columns={"cf": "counterfactual"})


def test_clean_straight_moves_have_a_small_tcp_detour(dataset):
    rows = load_key_actions(dataset)
    linear = rows[rows["motion"] == "linear"]
    assert len(linear) > 100 and (rows["tcp_detour"] >= 0).all()
    assert linear["tcp_detour"].median() < 0.005  # m: a straight Cartesian line, tracked


def test_the_tcp_detour_finds_an_overshoot_that_motion_and_work_hide():
    """Long moves whose length varies: an overshoot and return adds motion and work within the
    spread of ordinary moves, and only the TCP detour coordinate sets it apart."""
    rng = np.random.default_rng(4)
    motion = rng.uniform(1.0, 3.0, 80)
    work = 20 * motion + rng.normal(0, 1.0, 80)
    detour = np.abs(rng.normal(0.0, 0.002, 80))
    motion[0], work[0], detour[0] = 2.0, 41.0, 0.16  # 8 cm past the target and back
    without, _ = atypical_mask(motion, work, FilterConfig())
    with_detour, _ = atypical_mask(motion, work, FilterConfig(), detour=detour)
    assert not without[0]
    assert with_detour[0] and with_detour[1:].mean() < 0.05


def test_only_straight_line_moves_are_judged_by_their_tcp_detour():
    """A planned path around an obstacle is long by nature; a straight-line move that detours is not."""
    rng = np.random.default_rng(5)
    n = 60
    frame = pd.DataFrame(
        {
            "task": "t",
            "episode": np.arange(n),
            "k": 0,
            "waypoint": "approach",
            "arm_motion": rng.normal(1.5, 0.1, n),
            "action_work": rng.normal(30.0, 1.5, n),
            "tcp_detour": np.abs(rng.normal(0.0, 0.002, n)),
            "motion": "linear",
            "episode_success": True,
            "counterfactual": False,
        }
    )
    frame.loc[:4, "motion"] = "planned"  # 5 planned paths, each its own long way round
    frame.loc[:4, "tcp_detour"] = [0.2, 0.5, 0.9, 0.3, 1.2]
    frame.loc[10, "tcp_detour"] = 0.15  # a straight-line move that went 15 cm out of its way
    assert np.isnan(straight_line_detour(frame)[:5]).all()
    flags, _ = flag_atypical(frame)
    assert flags[flags].index.tolist() == [10]
    assert not flag_atypical(frame, FilterConfig(use_tcp_detour=False))[0].any()


def test_a_rare_kind_of_key_action_is_not_atypical_but_a_detour_is():
    rng = np.random.default_rng(2)
    frame = synthetic_frame(rng)
    flags, params = flag_atypical(frame)
    assert not flags.any()  # the rare long transfer is a waypoint of its own, typical for it
    assert set(params["t"]) == {"approach", "transfer"}
    frame.loc[10, ["arm_motion", "action_work"]] = [1.1, 25.0]  # an approach that took a detour
    frame.loc[frame.index[frame.waypoint == "transfer"][2], "action_work"] = 140.0  # a transfer with a collision
    flags, _ = flag_atypical(frame)
    assert sorted(flags[flags].index.tolist()) == sorted([10, frame.index[frame.waypoint == "transfer"][2]])
    assert not flags[frame["counterfactual"]].any()
    failed = frame.assign(episode_success=frame.index == 10)
    assert not flag_atypical(failed)[0].any()  # failed demos are neither clustered nor flagged


@pytest.mark.parametrize(
    "config,match",
    [
        (FilterConfig(min_cluster_fraction=0.0), "min-cluster-fraction"),
        (FilterConfig(min_cluster_fraction=1.5), "min-cluster-fraction"),
        (FilterConfig(min_samples=0), "min-samples"),
    ],
)
def test_bad_parameters_are_refused(dataset, config, match):
    with pytest.raises(ConfigError, match=match):
        filter_dataset(dataset, config, plots=False)


def test_injected_atypical_executions_are_found(dataset, tmp_path):
    """End to end: real demos with a detour / a collision / an overshoot injected, then filtered."""
    from eril.data.inject import ground_truth, inject_dataset

    root = tmp_path / "injected"
    shutil.copytree(dataset, root)
    before = load_key_actions(root)
    injected = inject_dataset(root, fraction=0.1, seed=3)
    assert len(injected) == 3 and {x.kind for x in injected} == {"detour", "collision", "overshoot"}
    after = load_key_actions(root)
    assert len(after) == len(before)
    truth = ground_truth(root)
    assert truth == {(x.task, x.episode, x.k) for x in injected}
    for x in injected:
        row = after[(after.episode == x.episode) & (after.k == x.k)].iloc[0]
        old = before[(before.episode == x.episode) & (before.k == x.k)].iloc[0]
        assert row["arm_motion"] > old["arm_motion"] and row["action_work"] > old["action_work"]
        if x.kind == "detour":  # a via point 12-20 cm to the side and 10 cm up: that much extra TCP path [m]
            assert row["tcp_detour"] > old["tcp_detour"] + 0.05
        elif x.kind == "overshoot":  # 6-10 cm past the target, in any direction (back along the way: little)
            assert row["tcp_detour"] > old["tcp_detour"]
        np.testing.assert_array_equal(row["action"], old["action"])  # the same key action, executed otherwise
    filter_dataset(root, plots=False)
    flagged = load_key_actions(root)
    hits = {(t, e, k) for t, e, k in zip(flagged.task, flagged.episode, flagged.k, strict=True)} & truth
    found = {key for key in hits if flagged[(flagged.episode == key[1]) & (flagged.k == key[2])]["atypical"].iloc[0]}
    assert len(found) >= 2  # precision and recall over many tasks: benchmarks/bench_filter.py


def test_a_dataset_from_before_the_tcp_detour_is_injected_and_filtered(dataset, tmp_path):
    from eril.data.inject import ground_truth, inject_dataset

    root = tmp_path / "old"
    shutil.copytree(dataset, root)
    for path in sorted((root / "data" / "push_buttons").glob("shard-*.parquet")):
        table = pq.read_table(path)
        write_shard_table(root, path, table.drop(["tcp_detour"]))
    assert "tcp_detour" not in load_key_actions(root).columns
    _, params = flag_atypical(load_key_actions(root))  # clustered without the coordinate
    assert params["push_buttons"]
    inject_dataset(root, fraction=0.1, seed=3)
    rows = load_key_actions(root)
    replaced = rows["episode"].isin({e for _, e, _ in ground_truth(root)}).to_numpy()
    assert replaced.any() and rows.loc[replaced, "tcp_detour"].notna().all()  # re-executed: every column
    assert rows.loc[~replaced, "tcp_detour"].isna().all()
    filter_dataset(root, plots=False)
    assert load_key_actions(root)["atypical"].any()
