"""Damaged, missing or doubled dataset files: a clear error naming the file, and a rerun that repairs.

Issue 11, cases 1 (truncated shard, "delete it and rerun" loses data), 4 (two collectors),
6 (a filtered dataset resumed) and 7 (bad settings leave a stub dataset), and the tracebacks
for binary / non-object info.json and an ``--out`` that is a file or not writable.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from eril.cli import main
from eril.data import collect as collect_mod
from eril.data import schema
from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_episodes, load_key_actions
from eril.data.schema import DatasetError

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def copy(small_dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(small_dataset[0], root)
    return root


def data_shard(root, i=0):
    return sorted((root / "data" / "push_buttons").glob("shard-*.parquet"))[i]


def same_settings(root, config) -> CollectConfig:
    return CollectConfig(**{**config.__dict__, "out": str(root)})


def snapshot(root: Path) -> dict:
    return {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(root.rglob("*"))}


# ------------------------------------------------------------------ case 1
def test_truncated_shard_then_delete_and_rerun_restores_every_key_action(one_line_error, copy, small_dataset):
    full = load_key_actions(small_dataset[0])
    path = data_shard(copy, 1)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert main(["inspect", str(copy)]) == 2
    assert path.name in one_line_error()
    path.unlink()  # what the message says: delete it (or not) and rerun the same collect
    with pytest.raises(DatasetError, match=f"{path.name} is missing"):
        load_key_actions(copy)
    summary = collect(same_settings(copy, small_dataset[1]))
    assert summary["new_episodes"] == 2  # the one shard, regenerated
    again = load_key_actions(copy)
    assert len(again) == len(full)
    np.testing.assert_array_equal(again["action_work"].to_numpy(), full["action_work"].to_numpy())


def test_a_flipped_byte_is_caught_by_the_checksum(copy, small_dataset):
    path = data_shard(copy)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same length, one byte changed
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=f"{path.name} is truncated or corrupt: its sha256 differs"):
        load_key_actions(copy)
    collect(same_settings(copy, small_dataset[1]))  # the rerun repairs it
    assert len(load_key_actions(copy)) == len(load_key_actions(small_dataset[0]))


def test_missing_episodes_file_and_missing_manifest_are_errors(copy, small_dataset):
    episodes = copy / "episodes" / "push_buttons" / data_shard(copy).name
    episodes.unlink()
    with pytest.raises(DatasetError, match=f"{episodes.name} is missing"):
        load_episodes(copy)
    collect(same_settings(copy, small_dataset[1]))
    manifest = schema.manifest_path(copy, "push_buttons", 2, 4)
    manifest.unlink()
    with pytest.raises(DatasetError, match=f"{manifest.name} does not exist: shard push_buttons 2..3 is incomplete"):
        load_key_actions(copy)
    collect(same_settings(copy, small_dataset[1]))
    assert list(load_episodes(copy)["episode"]) == list(range(6))


def test_a_deleted_task_is_an_error_not_a_smaller_dataset(copy):
    for kind in ("data", "episodes", "manifests"):
        shutil.rmtree(copy / kind / "push_buttons")
        (copy / kind).mkdir(exist_ok=True)
    with pytest.raises(DatasetError, match="is missing|does not exist"):
        load_key_actions(copy)


def test_a_shard_whose_rows_disagree_with_its_name(copy):
    path = copy / "episodes" / "push_buttons" / data_shard(copy).name
    table = pq.read_table(path)
    schema.write_shard_table(copy, path, table.slice(0, 1))  # checksum updated, one episode lost
    with pytest.raises(DatasetError, match=r"holds episodes \[0\], its name says 0..1"):
        load_episodes(copy)


def test_corrupt_manifest_names_the_file(copy):
    manifest = schema.manifest_path(copy, "push_buttons", 0, 2)
    manifest.write_bytes(b"\x00\xff binary")
    with pytest.raises(DatasetError, match=f"{manifest.name} is not text"):
        load_key_actions(copy)


# ------------------------------------------------------------------ case 4
def test_overlapping_shards_are_refused(copy):
    # What two collectors with shard sizes 2 and 4 leave: the same episodes in two shards.
    for kind in ("data", "episodes"):
        src = copy / kind / "push_buttons" / schema.shard_name(0, 2)
        shutil.copy(src, copy / kind / "push_buttons" / schema.shard_name(0, 4))
    with pytest.raises(DatasetError, match="shard-00000-00002.parquet and shard-00000-00004.parquet .* overlap"):
        load_key_actions(copy)


def test_a_second_collector_is_refused_while_the_first_holds_the_lock(copy, small_dataset):
    shutil.rmtree(copy / "manifests" / "push_buttons")  # leave work to do
    fd = collect_mod._lock(copy)
    try:
        with pytest.raises(DatasetError, match="another `eril collect` .* is writing into"):
            collect(same_settings(copy, small_dataset[1]))
    finally:
        collect_mod._unlock(fd)
    collect(same_settings(copy, small_dataset[1]))  # released: it resumes


def test_two_racing_collectors_never_duplicate_episodes(tmp_path):
    out = tmp_path / "race"
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def start(shard_size):
        cmd = [sys.executable, "-m", "eril.cli", "collect", "--tasks", "push_buttons", "--demos", "4"]
        cmd += ["--shard-size", str(shard_size), "--out", str(out)]
        return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    procs = [start(4), start(2)]  # both start before either has written info.json
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes == [0, 2], results
    refused = next(err for rc, err in results if rc == 2)
    assert "another `eril collect`" in refused or "other settings" in refused
    episodes = load_episodes(out)
    assert list(episodes["episode"]) == [0, 1, 2, 3]


# ------------------------------------------------------------------ case 6
def test_resumed_filtered_dataset_asks_for_the_filter_again(one_line_error, copy, small_dataset, tmp_path):
    from eril.data.filtering import FilterConfig, filter_dataset

    filter_dataset(copy, FilterConfig(min_cluster_size_floor=2, min_samples=2), plots=False)
    assert "atypical" in load_key_actions(copy).columns
    data_shard(copy, 2).unlink()
    summary = collect(same_settings(copy, small_dataset[1]))  # regains a shard without the column
    assert summary["filter_invalidated"] and not (copy / "meta" / "filter.json").exists()
    with pytest.warns(UserWarning, match="Re-run `eril filter`"):
        frame = load_key_actions(copy)
    assert "atypical" not in frame.columns
    rc = main(["train-predictor", str(copy), "--out", str(tmp_path / "pred"), "--max-epochs", "2"])
    assert rc == 2 and "eril filter" in one_line_error()  # not TypeError: bad operand for ~


# ------------------------------------------------------------------ case 7
@pytest.mark.parametrize(
    "args, message",
    [
        (["--cameras", "nope"], "unknown cameras"),
        (["--shard-size", "0"], "--shard-size must be"),
        (["--tasks", ""], "no tasks to collect"),
        (["--tasks", " , "], "no tasks to collect"),
        (["--workers", "0"], "--workers must be"),
        (["--demos", "0"], "--demos must be"),
        (["--demos", "-3"], "--demos must be"),
    ],
)
def test_bad_settings_write_nothing(one_line_error, tmp_path, args, message):
    out = tmp_path / "stub"
    base = ["collect", "--tasks", "push_buttons", "--demos", "2", "--out", str(out)]
    assert main(base + args) == 2
    assert message in one_line_error()
    assert not out.exists()  # no meta/info.json to block the correct command


def test_rerun_of_a_complete_dataset_writes_nothing(copy, small_dataset):
    before = snapshot(copy)
    time.sleep(0.01)
    summary = collect(same_settings(copy, small_dataset[1]))
    assert summary["new_episodes"] == 0
    assert snapshot(copy) == before  # no info.json rewrite, no lock file: a read-only copy works


def test_read_only_complete_dataset(copy, small_dataset):
    if os.geteuid() == 0:
        pytest.skip("root writes through read-only modes; covered by test_rerun_of_a_complete_dataset_writes_nothing")
    for p in [copy, *copy.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222)
    try:
        assert collect(same_settings(copy, small_dataset[1]))["new_episodes"] == 0
    finally:
        for p in [copy, *copy.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)


# ------------------------------------------------------------------ tracebacks -> one line
@pytest.mark.parametrize(
    "content, message", [(b"\x89PNG\r\n\x1a\n\x00\xff", "is not text"), (b"[1, 2]", "holds a JSON list")]
)
def test_binary_or_non_object_info_json(one_line_error, copy, content, message):
    (copy / "meta" / "info.json").write_bytes(content)
    assert main(["inspect", str(copy)]) == 2
    assert "info.json" in (err := one_line_error()) and message in err
    assert main(["collect", "--tasks", "push_buttons", "--demos", "6", "--out", str(copy)]) == 2
    assert message in one_line_error()


def test_out_is_a_file_or_not_writable(one_line_error, tmp_path):
    file = tmp_path / "a_file"
    file.write_text("x")
    assert main(["collect", "--tasks", "push_buttons", "--demos", "1", "--out", str(file)]) == 2
    assert "is a file, not a directory" in one_line_error()
    assert main(["collect", "--tasks", "push_buttons", "--demos", "1", "--out", str(file / "sub")]) == 2
    assert "cannot write into" in one_line_error()
    assert main(["collect", "--tasks", "push_buttons", "--demos", "1", "--out", "/proc/eril-not-writable"]) == 2
    assert "cannot write into" in one_line_error()


def test_resuming_a_dataset_of_an_older_eril_is_refused(copy, small_dataset):
    info = json.loads((copy / "meta" / "info.json").read_text())
    del info["episode_seeds"]  # what collections before seeds-from-names wrote
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    collect(same_settings(copy, small_dataset[1]))  # complete: nothing to resume, fine
    schema.manifest_path(copy, "push_buttons", 0, 2).unlink()
    with pytest.raises(DatasetError, match="collected by an older eril"):
        collect(same_settings(copy, small_dataset[1]))


def test_inspect_counts_the_demos_key_actions_not_counterfactual_rows(tmp_path):
    from eril.data.inspect import summarize

    out = tmp_path / "cf"
    collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(out), counterfactuals=1), command="test")
    episodes = load_episodes(out)
    row = summarize(out).iloc[0]
    assert row["key_actions"] == episodes.loc[episodes["success"], "n_key_actions"].sum()
    assert row["counterfactual_rows"] > 0
