"""Every energy measure as a dataset column; datasets collected before the measures still load."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from eril import measures
from eril.cli import main
from eril.data import schema
from eril.data.dataset import load_episodes, load_key_actions
from eril.data.schema import DatasetError

NEW = [m.column for m in measures.MEASURES.values() if m.column != "action_work"]


def test_collection_labels_every_measure_in_its_own_column(small_dataset):
    root, _ = small_dataset
    columns = set(pq.read_schema(next((root / "data").glob("*/shard-*.parquet"))).names)
    assert {m.column for m in measures.MEASURES.values()} <= columns
    info = schema.read_info(root)
    assert list(info["measures"]) == measures.names()
    assert info["measures"]["copper_loss"]["params"]["torque_constant_Nm_per_A"][0] == 9.0
    assert all(m.column in info["features"] for m in measures.MEASURES.values())
    frame = load_key_actions(root)
    for col in ("action_work", *NEW):
        assert np.isfinite(frame[col]).all() and (frame[col] >= 0).all(), col
    np.testing.assert_allclose(frame["action_work_free_space"] + frame["action_work_contact"], frame["action_work"])
    assert (frame["action_positive_work"] <= frame["action_work"] + 1e-12).all()
    assert frame["action_work_contact"].gt(0).any()  # push_buttons presses buttons
    # the default column is unchanged: it still adds up to the episodes' trajectory work
    per_episode = frame.groupby("episode")["action_work"].sum().to_numpy()
    np.testing.assert_allclose(per_episode, load_episodes(root)["trajectory_work"].to_numpy(), rtol=1e-12)


def _as_before_measures(root, keep_shards=()) -> None:
    """Rewrite a dataset as eril wrote it before the measures: no measure columns but action_work."""
    for path in sorted((root / "data").glob("*/shard-*.parquet")):
        if path.name in keep_shards:
            continue
        table = pq.read_table(path)
        schema.write_shard_table(root, path, table.drop_columns([c for c in NEW if c in table.column_names]))
    info = json.loads((root / "meta" / "info.json").read_text())
    info.pop("measures")
    info["features"] = {k: v for k, v in info["features"].items() if k not in NEW}
    (root / "meta" / "info.json").write_text(json.dumps(info))


@pytest.fixture()
def old_dataset(small_dataset, tmp_path):
    copy = tmp_path / "old"
    shutil.copytree(small_dataset[0], copy)
    _as_before_measures(copy)
    return copy


def test_a_dataset_from_before_the_measures_loads_and_refuses_other_measures(
    one_line_error, old_dataset, tmp_path, capsys
):
    frame = load_key_actions(old_dataset)
    assert "action_work" in frame.columns and not set(NEW) & set(frame.columns)
    assert measures.require_column(frame, "work") == "action_work"  # the paper's measure works as before
    assert main(["inspect", str(old_dataset)]) == 0
    assert main(["measures", str(old_dataset)]) == 0
    assert "labels only the paper's work" in capsys.readouterr().out
    commands = [
        ["filter", str(old_dataset), "--measure", "friction_loss"],
        ["inspect", str(old_dataset), "--measure", "copper_loss"],
        ["train-predictor", str(old_dataset), "--out", str(tmp_path / "p"), "--measure", "positive_work"],
        ["finetune", str(old_dataset), "--policy", str(tmp_path), "--predictor", str(tmp_path), "--out",
         str(tmp_path / "f"), "--measure", "work_contact"],
    ]  # fmt: skip
    for command in commands:
        assert main(command) == 2
        line = one_line_error()
        assert "collected before" in line and "re-collect" in line and command[-1] in line, line
    assert not (tmp_path / "p").exists() and not (tmp_path / "f").exists()  # refused before writing


def test_a_resumed_old_collection_with_new_shards_is_refused_for_new_measures(small_dataset, tmp_path):
    """Some shards with the columns, some without (an old collection resumed by this eril)."""
    copy = tmp_path / "mixed"
    shutil.copytree(small_dataset[0], copy)
    first = sorted((copy / "data" / "push_buttons").glob("shard-*.parquet"))[0].name
    _as_before_measures(copy, keep_shards=(first,))
    frame = load_key_actions(copy)
    with pytest.raises(DatasetError, match=r"\d+ of \d+ key actions lack 'action_copper_loss'.*re-collect"):
        measures.require_column(frame, "copper_loss", copy)


@pytest.mark.parametrize(
    "command",
    [
        ["filter", "DATA", "--measure", "joules"],
        ["inspect", "DATA", "--measure", "joules"],
        ["train-predictor", "DATA", "--out", "OUT", "--measure", "joules"],
        ["finetune", "DATA", "--policy", "OUT", "--predictor", "OUT", "--out", "OUT", "--measure", "joules"],
    ],
)
def test_an_unknown_measure_is_one_line_listing_the_measures(one_line_error, small_dataset, tmp_path, command):
    command = [str(small_dataset[0]) if c == "DATA" else str(tmp_path / "o") if c == "OUT" else c for c in command]
    assert main(command) == 2
    line = one_line_error()
    assert "unknown measure 'joules'" in line and all(name in line for name in measures.names())
    assert not (tmp_path / "o").exists()


def test_bad_measure_constants_are_refused_before_collecting(one_line_error, tmp_path):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"copper_loss": {"resistance_ohm": [1.0]}}))
    out = tmp_path / "ds"
    assert main(["collect", "--tasks", "push_buttons", "--demos", "1", "--out", str(out), "--measure-params",
                 str(params)]) == 2  # fmt: skip
    assert "7 finite numbers" in one_line_error()
    assert not out.exists()


def test_schema_has_one_float_column_per_measure():
    for m in measures.MEASURES.values():
        assert schema.KEY_ACTION_SCHEMA.field(m.column).type == pa.float64()
