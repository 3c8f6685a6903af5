import json
import shutil

import pyarrow.parquet as pq
import pytest

from eril.cli import main
from eril.data.dataset import load_episodes, load_key_actions
from eril.data.schema import DatasetError, write_shard_table


@pytest.fixture()
def copy(small_dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(small_dataset[0], root)
    return root


def first_shard(root):
    return sorted((root / "data" / "push_buttons").glob("shard-*.parquet"))[0]


def test_truncated_shard_names_the_file(copy):
    path = first_shard(copy)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=f"{path.name}.*truncated or corrupt"):
        load_key_actions(copy)


def test_other_schema_version(copy):
    info_path = copy / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["schema_version"] = "eril-dataset/0"
    info_path.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="schema version 'eril-dataset/0'"):
        load_episodes(copy)


def test_missing_column(copy):
    path = first_shard(copy)
    table = pq.read_table(path)
    # rewritten through the manifest-aware writer (as `eril filter` does): the checksum agrees,
    # the column check is what fails
    write_shard_table(copy, path, table.drop(["action_work"]))
    with pytest.raises(DatasetError, match=r"lacks the columns \['action_work'\]"):
        load_key_actions(copy)


def test_empty_or_absent_task(copy):
    with pytest.raises(DatasetError, match="task 'close_jar' has no data"):
        load_key_actions(copy, tasks=["close_jar"])


def test_not_a_dataset(tmp_path, capsys):
    assert main(["inspect", str(tmp_path)]) == 2
    assert "is not an eril dataset" in capsys.readouterr().err


def test_inspect_prints_the_summary(small_dataset, capsys):
    assert main(["inspect", str(small_dataset[0])]) == 0
    out = capsys.readouterr().out
    assert "push_buttons" in out and "work_mean_J" in out
