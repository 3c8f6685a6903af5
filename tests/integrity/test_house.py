"""The house: seeds that do not move when tasks are added, workers that do not load torch."""

import subprocess
import sys

from eril.data import collect as collect_mod
from eril.data.collect import episode_seed, task_key
from eril.tasks import registry


def test_episode_seeds_come_from_the_task_name(monkeypatch):
    before = {t: episode_seed(0, t, 3) for t in registry.TASK_NAMES}
    # A 13th task inserted at the front reorders the list: no other task is reseeded.
    monkeypatch.setattr(registry, "TASK_NAMES", ["a_new_task", *registry.TASK_NAMES])
    monkeypatch.setattr(collect_mod, "TASK_NAMES", registry.TASK_NAMES, raising=False)
    assert {t: episode_seed(0, t, 3) for t in before} == before
    assert len({task_key(t) for t in registry.TASK_NAMES}) == len(registry.TASK_NAMES)
    assert episode_seed(0, "push_buttons", 3) != episode_seed(1, "push_buttons", 3)


def test_collection_code_does_not_import_torch(tmp_path):
    # a whole (one-episode) shard, as a collection worker runs it
    code = (
        "import sys; import eril.work, eril.tasks.env; "
        "from eril.data.collect import CollectConfig, run_shard; "
        f"run_shard((CollectConfig(['push_buttons'], 1, {str(tmp_path)!r}), 'push_buttons', 0, 1)); "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
