import pytest

from eril.data.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A real push_buttons dataset: 6 episodes in shards of 2, collected by one worker."""
    out = tmp_path_factory.mktemp("ds") / "push"
    config = CollectConfig(tasks=["push_buttons"], demos=6, out=str(out), workers=1, seed=3, shard_size=2)
    collect(config, command="test")
    return out, config
