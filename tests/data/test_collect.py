import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from eril.data import collect as collect_mod
from eril.data.collect import CollectConfig, collect, episode_seed, run_shard
from eril.data.dataset import decode_png, load_episodes, load_images, load_key_actions
from eril.data.schema import SCHEMA_VERSION
from eril.tasks.demo import DemoRunner


def test_schema_round_trip(small_dataset):
    root, config = small_dataset
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["schema_version"] == SCHEMA_VERSION and info["complete"]
    assert info["features"]["observation.state"]["shape"] == [21]
    assert info["counts"]["episodes"] == 6
    actions = pd.read_parquet(root / "data")  # outside tools read it directly
    assert len(actions) == info["counts"]["key_actions"]
    frame = load_key_actions(root)
    episodes = load_episodes(root)
    assert list(episodes["episode"]) == list(range(6))
    # The stored labels are what the simulator measured for that seed.
    ep = episodes.iloc[4]
    record = DemoRunner("push_buttons").run(int(ep["variation"]), int(ep["seed"]))
    rows = frame[frame["episode"] == 4]
    np.testing.assert_allclose(rows["action_work"].to_numpy(), [k.result.work for k in record.key_actions])
    np.testing.assert_allclose(
        np.stack(rows["observation.state"]), np.stack([k.robot_state for k in record.key_actions])
    )
    np.testing.assert_allclose(np.stack(rows["action"]), np.stack([k.action for k in record.key_actions]))
    assert ep["trajectory_work"] == pytest.approx(rows["action_work"].sum())
    assert ep["seed"] == episode_seed(3, "push_buttons", 4)
    assert (rows["k"].to_numpy() == np.arange(len(rows))).all()


def test_same_dataset_with_two_workers(small_dataset, tmp_path):
    root, config = small_dataset
    other = CollectConfig(**{**config.__dict__, "out": str(tmp_path / "w2"), "workers": 2})
    collect(other, command="test")
    a, b = load_key_actions(root), load_key_actions(tmp_path / "w2")
    assert a["action_work"].to_numpy().tobytes() == b["action_work"].to_numpy().tobytes()  # bit-identical
    np.testing.assert_array_equal(np.stack(a["observation.state"]), np.stack(b["observation.state"]))


def test_resume_after_kill(small_dataset, tmp_path):
    root, config = small_dataset
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "eril.cli",
        "collect",
        "--tasks",
        "push_buttons",
        "--demos",
        "6",
        "--shard-size",
        "2",
        "--seed",
        "3",
        "--out",
        str(out),
    ]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "episodes").glob("*/shard-*.parquet")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = list((out / "episodes").glob("*/shard-*.parquet"))
    assert 1 <= len(done) < 3, "kill the collection midway"
    assert not json.loads((out / "meta" / "info.json").read_text())["complete"]
    assert subprocess.run(cmd, env=env, capture_output=True).returncode == 0
    resumed, full = load_key_actions(out), load_key_actions(root)
    assert len(resumed) == len(full)
    assert not resumed.duplicated(["episode", "k"]).any()
    np.testing.assert_array_equal(resumed["action_work"].to_numpy(), full["action_work"].to_numpy())
    assert list(load_episodes(out)["episode"]) == list(range(6))


def test_resume_with_other_settings_is_refused(small_dataset):
    root, config = small_dataset
    from eril.data.schema import DatasetError

    with pytest.raises(DatasetError, match="other settings"):
        collect(CollectConfig(**{**config.__dict__, "seed": 4}))


def test_cameras_are_stored_at_keyframes(tmp_path):
    config = CollectConfig(tasks=["push_buttons"], demos=1, out=str(tmp_path / "cam"), cameras=["front", "wrist"])
    collect(config, command="test")
    images = load_images(tmp_path / "cam")
    n_actions = len(load_key_actions(tmp_path / "cam"))
    assert len(images) == 2 * n_actions
    rgb = decode_png(images.iloc[0]["rgb_png"])
    depth = decode_png(images.iloc[0]["depth_mm_png"])
    assert rgb.shape == (128, 128, 3) and depth.shape == (128, 128) and depth.max() > 500


def test_failed_demo_is_recorded_not_dropped(tmp_path, monkeypatch):
    runner = DemoRunner("push_buttons")
    original = runner.task.waypoints

    def unreachable(sim):
        wps = original(sim)
        far = type(wps[0])("unreachable", lambda: (np.array([0.7, 0.5, 0.62]), np.array([1.0, 0, 0, 0])))
        return [wps[0], far]

    runner.task.waypoints = unreachable
    monkeypatch.setitem(collect_mod._RUNNERS, "push_buttons", runner)
    config = CollectConfig(tasks=["push_buttons"], demos=2, out=str(tmp_path / "fail"), max_attempts=2)
    (tmp_path / "fail" / "meta").mkdir(parents=True)
    run_shard((config, "push_buttons", 0, 2))
    (tmp_path / "fail" / "meta" / "info.json").write_text(json.dumps({"schema_version": SCHEMA_VERSION}))
    episodes = load_episodes(tmp_path / "fail")
    assert len(episodes) == 2 and not episodes["success"].any()
    assert (episodes["attempts"] == 2).all() and episodes["failure"].str.contains("InvalidActionError").all()
    actions = load_key_actions(tmp_path / "fail")
    assert not actions["episode_success"].any()
