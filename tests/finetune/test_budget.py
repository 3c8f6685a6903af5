"""The success-constrained budget (eril.finetune.budget), on real checkpoints and real rollouts."""

import json

import pytest

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.errors import ConfigError
from eril.finetune.budget import PRETRAINED, select_budget
from eril.finetune.finetune import FinetuneConfig
from eril.finetune.run import checkpoint_digest
from eril.policy.run import train_task_policy
from eril.policy.train import BCConfig
from eril.predictor.run import train_task_predictor
from eril.predictor.train import PredictorConfig, task_rows

TASK = "push_buttons"
CONFIG = FinetuneConfig(lam=10.0, formulation="constrained", max_epochs=4, patience=4)


@pytest.fixture(scope="module")
def checkpoints(filtered_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("budget")
    frame = load_key_actions(filtered_dataset)
    info = read_info(filtered_dataset)["tasks"][TASK]
    train_task_policy(frame, info, TASK, root / "policy", BCConfig(max_epochs=60, patience=60, batch_size=32))
    train_task_predictor(task_rows(frame, TASK), [TASK], root / "predictor", PredictorConfig(max_epochs=60), TASK)
    return frame, root


def _select(frame, root, out, **kwargs):
    kwargs.setdefault("episodes", 2)
    return select_budget(
        frame, TASK, root / "policy", root / "predictor", out / "chosen", out / "candidates", CONFIG, **kwargs
    )


def test_the_loosest_budget_that_keeps_success_is_kept_and_only_it_is_trained(checkpoints, tmp_path):
    frame, root = checkpoints
    # pretrained success 0 on these scenes: any candidate keeps it, so the loosest is the first tried
    record = _select(frame, root, tmp_path, budgets=[0.05, 0.5, 0.2], pretrained_success=0.0)
    assert [t["budget"] for t in record["tried"]] == [0.5] and record["chosen_budget"] == 0.5
    assert not (tmp_path / "candidates" / "budget_0.2").exists()
    assert checkpoint_digest(tmp_path / "chosen") == checkpoint_digest(tmp_path / "candidates" / "budget_0.5")
    saved = json.loads((tmp_path / "chosen" / "config.json").read_text())
    assert saved["finetune_config"]["budget"] == 0.5


def test_no_budget_that_keeps_success_keeps_the_pretrained_policy(checkpoints, tmp_path):
    frame, root = checkpoints
    # a success no policy can reach: every budget is tried (loosest first) and the baseline is kept
    record = _select(frame, root, tmp_path, budgets=[0.2, 0.5], pretrained_success=1.5, tolerance=0.0)
    assert [t["budget"] for t in record["tried"]] == [0.5, 0.2]
    assert record["chosen_budget"] == PRETRAINED
    assert checkpoint_digest(tmp_path / "chosen") == checkpoint_digest(root / "policy")


def test_a_rerun_reuses_the_record_and_other_settings_select_again(checkpoints, tmp_path):
    frame, root = checkpoints
    _select(frame, root, tmp_path, budgets=[0.5], pretrained_success=0.0)
    record_file = tmp_path / "candidates" / "selection.json"
    before = record_file.stat().st_mtime_ns
    _select(frame, root, tmp_path, budgets=[0.5], pretrained_success=0.0)
    assert record_file.stat().st_mtime_ns == before  # nothing rolled out or written again
    # the pretrained policy's own success measured here (no figure passed), on other budgets
    record = _select(frame, root, tmp_path, budgets=[0.3], tolerance=0.0)
    assert record["key"]["budgets"] == [0.3] and 0.0 <= record["pretrained_validation_success"] <= 1.0
    assert record["tried"][0]["validation_success"] >= record["pretrained_validation_success"] or (
        record["chosen_budget"] == PRETRAINED
    )


@pytest.mark.parametrize("bad", [{"budgets": []}, {"budgets": [-0.1]}, {"tolerance": 1.0}, {"episodes": 0}])
def test_bad_budget_settings_are_refused(checkpoints, tmp_path, bad):
    frame, root = checkpoints
    kwargs = {"budgets": [0.5], **bad}
    with pytest.raises(ConfigError):
        _select(frame, root, tmp_path, **kwargs)
