"""``eril export --format lerobot``: LeRobot v3.0 layout, names and values, checked with pyarrow and,
where it can be imported, with LeRobot's own loader."""

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from eril import measures
from eril.cli import main
from eril.data.collect import CollectConfig, collect
from eril.data.dataset import decode_png, load_episodes, load_images, load_key_actions
from eril.data.export import ExportConfig, ExportError, export_dataset
from eril.tasks.registry import task_class

LEROBOT_DEFAULTS = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


@pytest.fixture(scope="module")
def exported(small_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "export"
    assert main(["export", str(small_dataset[0]), "--format", "lerobot", "--out", str(out)]) == 0
    return small_dataset[0], out / "push_buttons"


@pytest.fixture(scope="module")
def with_cameras(tmp_path_factory):
    """push_buttons, 2 demos with the front camera, and its export."""
    root = tmp_path_factory.mktemp("cams") / "ds"
    collect(CollectConfig(tasks=["push_buttons"], demos=2, out=str(root), cameras=["front"], seed=1), command="t")
    out = tmp_path_factory.mktemp("cams") / "export"
    export_dataset(ExportConfig(dataset=str(root), out=str(out)))
    return root, out / "push_buttons"


def source_frames(root) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows = load_key_actions(root)
    rows = rows[rows["episode_success"] & ~rows["counterfactual"]].sort_values(["episode", "k"])
    episodes = load_episodes(root)
    return rows.reset_index(drop=True), episodes[episodes["success"]].reset_index(drop=True)


def test_layout_and_info_follow_lerobot_v3(exported):
    root, out = exported
    for path in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                 "data/chunk-000/file-000.parquet"):  # fmt: skip
        assert (out / path).is_file(), path
    info = json.loads((out / "meta" / "info.json").read_text())
    rows, episodes = source_frames(root)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1 and info["robot_type"] == "franka_panda"
    assert info["total_episodes"] == len(episodes) and info["total_frames"] == len(rows)
    assert info["splits"] == {"train": f"0:{len(episodes)}"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    features = info["features"]
    assert LEROBOT_DEFAULTS | {"observation.state", "observation.environment_state", "action"} <= set(features)
    assert features["observation.state"]["shape"] == [21] and features["action"]["shape"] == [9]
    assert features["observation.environment_state"]["names"] == task_class("push_buttons")().low_dim_names()
    assert {f"energy.{n}" for n in measures.names()} <= set(features)


def test_frames_match_the_source_row_for_row(exported):
    root, out = exported
    info = json.loads((out / "meta" / "info.json").read_text())
    table = pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")
    assert set(table.column_names) == set(info["features"])  # no video features here
    for key, ft in info["features"].items():
        expected = pa.float32() if ft["dtype"] == "float32" else {"int64": pa.int64(), "bool": pa.bool_()}[ft["dtype"]]
        if ft["shape"] != [1]:
            expected = pa.list_(pa.float32(), ft["shape"][0])
        assert table.schema.field(key).type == expected, key
    data = table.to_pandas()
    rows, episodes = source_frames(root)
    assert len(data) == len(rows)
    np.testing.assert_array_equal(data["index"], np.arange(len(rows)))
    np.testing.assert_array_equal(data["frame_index"], rows["k"])
    np.testing.assert_array_equal(data["timestamp"], rows["k"].astype(np.float32))
    renumber = {e: i for i, e in enumerate(episodes["episode"])}
    np.testing.assert_array_equal(data["episode_index"], rows["episode"].map(renumber))
    for ours, theirs in (("observation.state", "observation.state"), ("action", "action"),
                         ("observation.environment_state", "observation.task_state")):  # fmt: skip
        np.testing.assert_array_equal(np.stack(data[ours]), np.stack(rows[theirs]).astype(np.float32))
    for name in measures.names():
        np.testing.assert_array_equal(data[f"energy.{name}"], rows[measures.get(name).column].astype(np.float32))
    last = rows.groupby("episode")["k"].transform("max") == rows["k"]
    np.testing.assert_array_equal(data["next.done"], last)
    tasks = pd.read_parquet(out / "meta" / "tasks.parquet")
    described = [tasks.index[tasks["task_index"] == i][0] for i in data["task_index"]]
    assert described == [task_class("push_buttons")().describe(v) for v in rows["variation"]]


def test_episodes_and_stats_metadata(exported):
    root, out = exported
    rows, episodes = source_frames(root)
    meta = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pandas()
    assert list(meta["episode_index"]) == list(range(len(episodes)))
    assert list(meta["length"]) == rows.groupby("episode").size().tolist()
    assert list(meta["dataset_from_index"]) == [0, *np.cumsum(meta["length"])[:-1].tolist()]
    np.testing.assert_array_equal(meta["dataset_to_index"], np.cumsum(meta["length"]))
    assert list(meta["eril/episode"]) == list(episodes["episode"])
    assert (meta["data/chunk_index"] == 0).all() and (meta["data/file_index"] == 0).all()
    describe = task_class("push_buttons")().describe
    assert [list(t) for t in meta["tasks"]] == [[describe(v)] for v in episodes["variation"]]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    state = np.stack(rows["observation.state"]).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats["observation.state"]["q50"], np.median(state, axis=0), rtol=1e-12)
    assert stats["action"]["count"] == [len(rows)] and len(stats["action"]["min"]) == 9
    work = rows["action_work"].astype(np.float32).astype(np.float64)
    assert stats["energy.work"]["max"] == [pytest.approx(work.max())]
    first = rows[rows["episode"] == episodes["episode"][0]]
    assert meta.loc[0, "stats/action/count"].tolist() == [len(first)]


def test_files_split_by_whole_episodes(small_dataset, tmp_path):
    infos = export_dataset(ExportConfig(dataset=str(small_dataset[0]), out=str(tmp_path / "x"), frames_per_file=4))
    out = tmp_path / "x" / "push_buttons"
    files = sorted((out / "data" / "chunk-000").glob("file-*.parquet"))
    assert len(files) > 1
    meta = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pandas()
    for i, path in enumerate(files):
        data = pq.read_table(path).to_pandas()
        mine = meta[meta["data/file_index"] == i]
        assert sorted(set(data["episode_index"])) == list(mine["episode_index"])
        assert data["index"].min() == mine["dataset_from_index"].min()
        assert data["index"].max() + 1 == mine["dataset_to_index"].max()
    assert sum(pq.read_metadata(p).num_rows for p in files) == infos["push_buttons"]["total_frames"]


def test_export_refuses_an_existing_output_and_an_unknown_format(exported, tmp_path, capsys):
    root, out = exported
    with pytest.raises(ExportError, match="exists"):
        export_dataset(ExportConfig(dataset=str(root), out=str(out.parent)))
    assert main(["export", str(root), "--format", "rlds", "--out", str(tmp_path / "y")]) == 2
    assert "unknown export format 'rlds'" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_camera_frames_become_videos(with_cameras):
    import imageio.v3 as iio

    root, out = with_cameras
    info = json.loads((out / "meta" / "info.json").read_text())
    feature = info["features"]["observation.images.front"]
    assert feature["dtype"] == "video" and feature["shape"] == [128, 128, 3]
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    video = out / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4"
    frames = iio.imread(video)
    images = load_images(root)
    source = np.stack([decode_png(p) for p in images.sort_values(["episode", "k"])["rgb_png"]])
    assert frames.shape == source.shape == (info["total_frames"], 128, 128, 3)
    assert np.abs(frames.astype(float) - source).mean() < 6.0  # H.264, lossy
    meta = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pandas()
    key = "videos/observation.images.front"
    assert list(meta[f"{key}/from_timestamp"]) == [0.0, float(meta["length"][0])]
    np.testing.assert_array_equal(meta[f"{key}/to_timestamp"], np.cumsum(meta["length"]).astype(float))
    stats = json.loads((out / "meta" / "stats.json").read_text())["observation.images.front"]
    assert np.shape(stats["mean"]) == (3, 1, 1) and 0 < np.min(stats["mean"]) < np.max(stats["max"]) <= 1.0
    assert "observation.images.front" not in pq.read_schema(out / "data" / "chunk-000" / "file-000.parquet").names


def _lerobot_dataset_class():
    """LeRobot's LeRobotDataset (the ``lerobot`` or standalone ``lerobot-dataset`` package), or a skip.

    Both import torchvision at module level; PyPI's torchvision wheels are CUDA builds whose
    operators do not load with a CPU-only torch (RuntimeError, not ImportError): skip then too."""
    for module in ("lerobot.datasets.lerobot_dataset", "ledataset.datasets.lerobot_dataset"):
        try:
            return __import__(module, fromlist=["LeRobotDataset"]).LeRobotDataset
        except ImportError:
            continue
        except (RuntimeError, OSError) as exc:
            pytest.skip(f"{module} is installed but cannot be imported here: {exc}")
    pytest.skip("LeRobot is not installed (optional: pip install lerobot-dataset)")


@pytest.mark.parametrize("which", ["exported", "with_cameras"])
def test_lerobot_loads_the_export(which, request, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf"))
    dataset_class = _lerobot_dataset_class()
    root, out = request.getfixturevalue(which)
    rows, episodes = source_frames(root)
    ds = dataset_class("eril/push_buttons", root=out)
    assert len(ds) == len(rows) and ds.num_episodes == len(episodes)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert set(ds.features) == set(info["features"])
    for i in (0, len(rows) - 1):
        item = ds[i]
        np.testing.assert_array_equal(item["observation.state"].numpy(), np.float32(rows["observation.state"][i]))
        np.testing.assert_array_equal(item["action"].numpy(), np.float32(rows["action"][i]))
        assert item["task"] == task_class("push_buttons")().describe(int(rows["variation"][i]))
        if which == "with_cameras":
            assert tuple(item["observation.images.front"].shape) == (3, 128, 128)


def test_hugging_face_datasets_reads_the_frames_with_lerobots_features(exported, tmp_path, monkeypatch):
    """What LeRobot's loader does first (``load_nested_dataset``): ``datasets.Dataset.from_parquet``
    with the features that ``get_hf_features_from_features`` derives from info.json."""
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf"))
    datasets = pytest.importorskip("datasets")
    root, out = exported
    info = json.loads((out / "meta" / "info.json").read_text())
    features = {}
    for key, ft in info["features"].items():  # get_hf_features_from_features, for the shapes eril exports
        value = datasets.Value(dtype=ft["dtype"])
        features[key] = value if ft["shape"] == [1] else datasets.Sequence(length=ft["shape"][0], feature=value)
    paths = [str(p) for p in sorted((out / "data").glob("*/*.parquet"))]
    ds = datasets.Dataset.from_parquet(paths, features=datasets.Features(features), cache_dir=str(tmp_path / "hf"))
    rows, _ = source_frames(root)
    assert len(ds) == len(rows) and set(ds.column_names) == set(info["features"])
    np.testing.assert_array_equal(np.asarray(ds[3]["observation.state"], dtype=np.float32),
                                  np.float32(rows["observation.state"][3]))  # fmt: skip
