import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.filtering import FilterConfig, atypical_mask, filter_dataset
from eril.data.schema import DatasetError, write_shard_table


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
    assert meta["per_task"]["push_buttons"]["min_cluster_size"] >= 5
    assert (root / "plots" / "filter_push_buttons.png").stat().st_size > 1000
    filter_dataset(root)  # idempotent: the column is replaced, not duplicated
    assert load_key_actions(root).columns.tolist().count("atypical") == 1


def test_atypical_mask_on_a_dense_line_with_far_points():
    rng = np.random.default_rng(0)
    motion = rng.uniform(0.2, 2.0, 300)
    work = 25 * motion + rng.normal(0, 0.5, 300)
    motion = np.concatenate([motion, [0.3, 0.25]])
    work = np.concatenate([work, [60.0, 70.0]])  # high torque, little motion
    mask, params = atypical_mask(motion, work, FilterConfig())
    assert mask[-2:].all() and mask[:-2].mean() < 0.1


def test_too_few_samples_is_a_clear_error():
    with pytest.raises(DatasetError, match="too few"):
        atypical_mask(np.ones(4), np.ones(4), FilterConfig())
