import json

import numpy as np
import pytest
import torch

from eril.cli import main
from eril.data.dataset import load_key_actions
from eril.predictor.checkpoint import load_predictor, save_predictor
from eril.predictor.model import EnergyPredictor, quat_xyzw_to_matrix
from eril.predictor.train import PredictorConfig, PredictorError, split_episodes, task_rows, tensors, train_predictor

QUICK = PredictorConfig(max_epochs=150, patience=150)


@pytest.fixture(scope="module")
def rows(filtered_dataset):
    return task_rows(load_key_actions(filtered_dataset), "push_buttons")


@pytest.fixture(scope="module")
def trained(rows):
    return train_predictor(rows, QUICK, ["push_buttons"])


def test_loss_decreases(trained):
    loss = trained.history["train_loss"]
    assert loss[-1] < 0.2 * loss[0]
    m = trained.metrics["push_buttons"]
    assert m["train_mae_J"] < 0.5 * m["mean_work_J"]


def test_gradient_wrt_action_is_finite_and_nonzero(trained, rows):
    state, action, k, *_ = tensors(rows.iloc[:32])
    action = action.clone().requires_grad_(True)
    trained.model(state, action, k).sum().backward()
    grad = action.grad
    assert torch.isfinite(grad).all()
    assert grad[:, :3].abs().sum() > 0  # target position moves the predicted work


def test_frozen_predictor_does_not_change(rows):
    model = EnergyPredictor()
    state, action, k, work, _ = tensors(rows)
    model.fit_normalization(state, action, k, work)
    model.freeze()
    before = {n: p.clone() for n, p in model.state_dict().items()}
    proposal = action.clone().requires_grad_(True)  # stands in for a policy's output
    optimizer = torch.optim.SGD([proposal, *model.parameters()], lr=0.1)
    loss = model.normalized_energy(model(state, proposal, k)).mean()
    loss.backward()
    optimizer.step()
    assert all(p.grad is None for p in model.parameters())
    for name, value in model.state_dict().items():
        assert torch.equal(value, before[name]), name
    assert not torch.equal(proposal, action)  # the gradient reached the action


def test_save_and_reload_gives_identical_outputs(trained, rows, tmp_path):
    save_predictor(trained.model, tmp_path / "p", {"tasks": ["push_buttons"]})
    reloaded, meta = load_predictor(tmp_path / "p")
    data = tensors(rows)
    with torch.no_grad():
        assert torch.equal(trained.model(*data[:3]), reloaded(*data[:3]))
    assert float(reloaded.e_min) == pytest.approx(float(trained.model.e_min))
    assert meta["tasks"] == ["push_buttons"]
    assert not list(tmp_path.glob("p/*.pt")) and not list(tmp_path.glob("p/*.pkl"))


def test_split_never_shares_an_episode():
    episodes = np.repeat(np.arange(40), 5)
    for seed in range(5):
        split = split_episodes(episodes, PredictorConfig(seed=seed), "t")
        sets = [set(split.train), set(split.val), set(split.test)]
        assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
        assert set().union(*sets) == set(range(40))


def test_quaternion_features_are_sign_invariant():
    q = torch.tensor([[0.99, 0.05, -0.02, 0.1]])
    assert torch.allclose(quat_xyzw_to_matrix(q), quat_xyzw_to_matrix(-q))


def test_bad_inputs(rows, tmp_path):
    with pytest.raises(PredictorError, match="lacks the columns"):
        task_rows(rows.drop(columns=["action_work"]), "push_buttons")
    few = rows[rows["episode"].isin([0, 1])]
    with pytest.raises(PredictorError, match="at least 3"):
        train_predictor(few, QUICK, ["push_buttons"])
    nan = rows.copy()
    nan.loc[nan.index[3], "action_work"] = np.nan
    with pytest.raises(PredictorError, match="non-finite work labels"):
        task_rows(nan, "push_buttons")
    save_predictor(EnergyPredictor(), tmp_path / "old")
    meta = json.loads((tmp_path / "old" / "config.json").read_text())
    meta["format_version"] = "eril-predictor/0"
    (tmp_path / "old" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(PredictorError, match="checkpoint format"):
        load_predictor(tmp_path / "old")


def test_cli_writes_the_accuracy_table(filtered_dataset, tmp_path, capsys):
    out = tmp_path / "pred"
    assert main(["train-predictor", str(filtered_dataset), "--out", str(out), "--max-epochs", "60", "--ablation"]) == 0
    table = (out / "table1.md").read_text()
    assert "Push Buttons" in table and "Average" in table
    assert (out / "table1.tex").read_text().startswith("\\begin{table}")
    assert "MAE unfiltered" in (out / "ablation_filtering.md").read_text()
    assert (out / "filtered" / "push_buttons" / "model.safetensors").exists()
    assert (out / "filtered" / "push_buttons" / "curve.png").exists()
    # resuming does not retrain
    mtime = (out / "filtered" / "push_buttons" / "model.safetensors").stat().st_mtime
    assert main(["train-predictor", str(filtered_dataset), "--out", str(out), "--max-epochs", "60", "--ablation"]) == 0
    assert (out / "filtered" / "push_buttons" / "model.safetensors").stat().st_mtime == mtime
