import pytest
import torch

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.finetune.energy import energy_loss
from eril.finetune.finetune import FinetuneConfig, finetune_policy
from eril.policy.data import policy_batch
from eril.policy.train import BCConfig, policy_config_for, train_policy
from eril.predictor.train import PredictorConfig, task_rows, train_predictor


@pytest.fixture(scope="module")
def fixture(filtered_dataset):
    frame = load_key_actions(filtered_dataset)
    rows = frame[frame["task"] == "push_buttons"]
    config = BCConfig(max_epochs=150, patience=150, batch_size=32)
    info = read_info(filtered_dataset)["tasks"]["push_buttons"]
    policy, _ = train_policy(rows, policy_config_for("push_buttons", info, config), config)
    predictor = train_predictor(
        task_rows(frame, "push_buttons"), PredictorConfig(max_epochs=300, patience=300), ["push_buttons"]
    ).model
    return rows, policy, predictor


def predicted_work(policy, predictor, batch):
    with torch.no_grad():
        return float(predictor(batch["robot_state"], policy(batch).as_action(), batch["k"].float()).mean())


def test_energy_term_lowers_predicted_work(fixture):
    rows, policy, predictor = fixture
    batch = policy_batch(rows[rows["episode_success"]], policy.config)
    tuned, record = finetune_policy(policy, predictor, rows, FinetuneConfig(lam=50.0, max_epochs=40, patience=40))
    assert predicted_work(tuned, predictor, batch) < predicted_work(policy, predictor, batch) - 0.1
    assert record["val_after"]["energy"] < record["val_before"]["energy"]
    # the policy still imitates: its actions moved by millimetres, not metres
    with torch.no_grad():
        shift = (tuned(batch).position - policy(batch).position).norm(dim=-1).mean()
    assert 1e-4 < float(shift) < 0.05


def test_lambda_zero_is_plain_imitation(fixture):
    rows, policy, predictor = fixture
    config = FinetuneConfig(lam=0.0, max_epochs=5, patience=5)
    with_predictor, _ = finetune_policy(policy, predictor, rows, config)
    without, _ = finetune_policy(policy, None, rows, config)
    for a, b in zip(with_predictor.state_dict().values(), without.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_predictor_stays_frozen_and_policy_is_not_modified_in_place(fixture):
    rows, policy, predictor = fixture
    pred_before = {k: v.clone() for k, v in predictor.state_dict().items()}
    pol_before = {k: v.clone() for k, v in policy.state_dict().items()}
    finetune_policy(policy, predictor, rows, FinetuneConfig(lam=10.0, max_epochs=3, patience=3))
    assert all(torch.equal(v, pred_before[k]) for k, v in predictor.state_dict().items())
    assert all(torch.equal(v, pol_before[k]) for k, v in policy.state_dict().items())


def test_energy_loss_is_the_normalised_prediction(fixture):
    rows, policy, predictor = fixture
    batch = policy_batch(rows.iloc[:8], policy.config)
    out = policy(batch)
    e_hat = predictor(batch["robot_state"], out.as_action(), batch["k"].float())
    expected = ((e_hat - predictor.e_min) / (predictor.e_max - predictor.e_min)).mean()
    assert torch.allclose(energy_loss(predictor, out, batch), expected)


@pytest.mark.parametrize("formulation", ["per_waypoint", "projected", "constrained"])
def test_every_formulation_lowers_predicted_work_and_keeps_imitating(fixture, formulation):
    rows, policy, predictor = fixture
    batch = policy_batch(rows[rows["episode_success"]], policy.config)
    config = FinetuneConfig(lam=50.0, formulation=formulation, max_epochs=30, patience=30)
    tuned, record = finetune_policy(policy, predictor, rows, config)
    assert predicted_work(tuned, predictor, batch) < predicted_work(policy, predictor, batch)
    with torch.no_grad():
        shift = (tuned(batch).position - policy(batch).position).norm(dim=-1).mean()
    assert float(shift) < 0.05
    if formulation == "constrained":
        assert record["val_after"]["task"] <= record["task_budget"] * 1.5


@pytest.mark.parametrize("bad", [{"lam": float("nan")}, {"lam": -1.0}, {"formulation": "nope"}, {"max_epochs": 0}])
def test_bad_settings_are_refused(bad):
    from eril.errors import ErilError

    with pytest.raises(ErilError):
        FinetuneConfig(**bad)


def test_free_space_gating_leaves_contact_moves_alone(fixture):
    """push_buttons' key actions all ignore collisions (hover and press): gated, the term does nothing."""
    rows, policy, predictor = fixture
    assert (rows["action"].map(lambda a: a[8]) > 0.5).all()
    gated, _ = finetune_policy(
        policy, predictor, rows, FinetuneConfig(lam=50.0, energy_on="free_space", max_epochs=5, patience=5)
    )
    plain, _ = finetune_policy(policy, None, rows, FinetuneConfig(lam=50.0, max_epochs=5, patience=5))
    for a, b in zip(gated.state_dict().values(), plain.state_dict().values(), strict=True):
        assert torch.equal(a, b)
