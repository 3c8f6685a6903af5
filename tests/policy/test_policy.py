import numpy as np
import pytest
import torch

from eril.cli import main
from eril.data.dataset import load_key_actions
from eril.policy.checkpoint import PolicyCheckpointError, load_policy, save_policy
from eril.policy.data import policy_batch
from eril.policy.train import BCConfig, anchor_triples, train_policy
from eril.tasks import make_task

ANCHORS = anchor_triples(make_task("push_buttons").low_dim_names())


@pytest.fixture(scope="module")
def rows(filtered_dataset):
    frame = load_key_actions(filtered_dataset)
    return frame[frame["task"] == "push_buttons"]


@pytest.fixture(scope="module")
def trained(rows):
    return train_policy(rows, 50, BCConfig(max_epochs=200, patience=200), anchors=ANCHORS)


def test_anchor_triples_find_object_positions():
    assert ANCHORS == [[0, 1, 2], [4, 5, 6], [8, 9, 10]]
    assert anchor_triples(["a.x", "a.y", "b.q", "c.x", "c.y", "c.z"]) == [[3, 4, 5]]


def test_behaviour_cloning_learns(trained):
    policy, record = trained
    history = record["history"]
    assert history["train_loss"][-1] < 0.1 * history["train_loss"][0]
    assert set(record["train_episodes"]).isdisjoint(record["val_episodes"])


def test_outputs_are_valid_and_differentiable(trained, rows):
    policy, _ = trained
    batch = policy_batch(rows.iloc[:16])
    out = policy(batch)
    assert torch.allclose(out.quaternion.norm(dim=-1), torch.ones(16), atol=1e-5)
    action = out.as_action()
    assert action.shape == (16, 9) and action.requires_grad
    action.sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.parameters())
    hard = out.hard_action()
    assert set(np.unique(hard[:, 7:9])) <= {0.0, 1.0}


def test_select_action_for_an_env_observation(trained, rows):
    policy, _ = trained
    row = rows.iloc[0]
    obs = {"robot_state": np.asarray(row["observation.state"]), "task_state": np.asarray(row["observation.task_state"])}
    action = policy.select_action(obs, int(row["variation"]), 0)
    assert action.shape == (9,) and np.all(np.isfinite(action))
    assert np.linalg.norm(action[:3] - np.asarray(row["action"])[:3]) < 0.05


def test_checkpoint_round_trip(trained, rows, tmp_path):
    policy, _ = trained
    save_policy(policy, tmp_path / "p", {"task": "push_buttons"})
    loaded, meta = load_policy(tmp_path / "p")
    batch = policy_batch(rows)
    with torch.no_grad():
        assert torch.equal(policy(batch).position, loaded(batch).position)
    assert meta["policy"]["anchors"] == ANCHORS
    with pytest.raises(PolicyCheckpointError, match="not a policy checkpoint"):
        load_policy(tmp_path / "missing")


def test_train_policy_cli(filtered_dataset, tmp_path, capsys):
    assert main(["train-policy", str(filtered_dataset), "--out", str(tmp_path / "pol"), "--max-epochs", "30"]) == 0
    assert (tmp_path / "pol" / "push_buttons" / "model.safetensors").exists()
    assert "Push Buttons" in capsys.readouterr().out
