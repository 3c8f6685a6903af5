import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A real push_buttons dataset: 6 episodes in shards of 2, collected by one worker."""
    from eril.data.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("ds") / "push"
    config = CollectConfig(tasks=["push_buttons"], demos=6, out=str(out), workers=1, seed=3, shard_size=2)
    collect(config, command="test")
    return out, config


@pytest.fixture(scope="session")
def filtered_dataset(tmp_path_factory):
    """A real, HDBSCAN-filtered push_buttons dataset of 16 episodes (for learning tests)."""
    from eril.data.collect import CollectConfig, collect
    from eril.data.filtering import filter_dataset

    out = tmp_path_factory.mktemp("ds") / "push16"
    collect(CollectConfig(tasks=["push_buttons"], demos=16, out=str(out), seed=5, shard_size=8), command="test")
    filter_dataset(out, plots=False)
    return out


@pytest.fixture(scope="session")
def cloud_dataset(tmp_path_factory):
    """Real push_buttons and reach_and_drag datasets of 8 episodes each, with a 1,024-point camera
    cloud at each keyframe."""
    from eril.data.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("ds") / "push_cloud"
    tasks = ["push_buttons", "reach_and_drag"]
    collect(CollectConfig(tasks=tasks, demos=8, out=str(out), seed=7, point_cloud=1024), command="test")
    return out


@pytest.fixture(scope="session")
def counterfactual_dataset(tmp_path_factory):
    """A real turn_tap dataset of 8 episodes with 4 counterfactual executions per key action."""
    from eril.data.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("cf") / "turn"
    collect(CollectConfig(tasks=["turn_tap"], demos=8, out=str(out), seed=2, counterfactuals=4), command="test")
    return out


@pytest.fixture
def one_line_error(capsys):
    """Reads the command's one error line (progress bars aside) and checks there is no traceback."""

    def read() -> str:
        err = capsys.readouterr().err
        errors = [line for line in err.replace("\r", "\n").splitlines() if line.startswith("error: ")]
        assert len(errors) == 1 and "Traceback" not in err, err
        return errors[0]

    return read
