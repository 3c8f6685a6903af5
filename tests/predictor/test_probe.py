"""The predictor probe: ranking, steps along directions, and the metrics on a real counterfactual dataset."""

import math

import numpy as np
import pandas as pd
import pytest
import torch

from eril.predictor.probe import (
    POSITION_STEP_M,
    ROTATION_STEP_RAD,
    ProbeConfig,
    dataset_metrics,
    descent_direction,
    probe_table,
    ranking_accuracy,
    step_action,
)


def test_ranking_accuracy_counts_same_state_pairs_and_skips_ties():
    rows = pd.DataFrame({"episode": [0, 0, 0, 1, 1], "k": [0, 0, 0, 0, 0], "action_work": [1.0, 2.0, 2.1, 5.0, 3.0]})
    perfect = rows["action_work"].to_numpy()
    assert ranking_accuracy(rows, perfect, tie_J=0.5) == (1.0, 3)  # (1,2), (1,2.1), (5,3); 2 vs 2.1 is a tie
    reversed_ = -perfect
    assert ranking_accuracy(rows, reversed_, tie_J=0.5)[0] == 0.0


def test_step_action_moves_by_the_stated_sizes():
    action = torch.tensor([[0.3, 0.0, 0.9, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]])
    moved = step_action(action, torch.tensor([[1.0, 0, 0, 0, 0, 0]]))
    assert torch.allclose(moved[0, 0:3] - action[0, 0:3], torch.tensor([POSITION_STEP_M, 0, 0]))
    turned = step_action(action, torch.tensor([[0, 0, 0, 0, 0, 1.0]]))
    angle = 2 * math.acos(min(1.0, abs(float((turned[0, 3:7] * action[0, 3:7]).sum()))))
    assert angle == pytest.approx(ROTATION_STEP_RAD, abs=1e-5)


def test_descent_direction_follows_a_known_gradient():
    class Linear(torch.nn.Module):  # predicted work = 10 * x: the steepest descent is -x
        config: dict = {}

        def forward(self, state, action, k, **_):
            return 10 * action[:, 0]

    d = descent_direction(Linear(), torch.zeros(1, 21), torch.tensor([[0.3, 0, 0.9, 0, 0, 0, 1, 1, 0]]), torch.zeros(1))
    assert torch.allclose(d, torch.tensor([[-1.0, 0, 0, 0, 0, 0]]), atol=1e-6)


def test_probe_metrics_on_a_real_counterfactual_dataset(counterfactual_dataset):
    from eril.data.dataset import load_key_actions
    from eril.predictor.train import PredictorConfig, task_rows, train_predictor

    frame = load_key_actions(counterfactual_dataset)
    config = PredictorConfig(max_epochs=200, patience=200, filtered=False, test_fraction=0.25)
    result = train_predictor(task_rows(frame, "turn_tap"), config, ["turn_tap"])
    assert np.isfinite(result.metrics["turn_tap"]["mae_counterfactual_J"])
    rows = frame[frame["episode"].isin(range(8))]
    metrics = dataset_metrics(result.model, rows[np.isfinite(rows["action_work"])], ProbeConfig().tie_J)
    assert metrics["ranked_pairs"] > 0 and 0.0 <= metrics["ranking_accuracy"] <= 1.0
    assert {"mae_expert_J", "mae_reference_J", "mae_2cm_10deg_J"} <= set(metrics)
    row = next(line for line in probe_table({"turn_tap": metrics}).splitlines() if line.startswith("| turn_tap |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # the ratio's denominator is printed beside it: the reference rows' MAE
    assert cells[2] == f"{metrics['mae_reference_J']:.2f}"
    assert cells[4] == f"{metrics['mae_2cm_10deg_J'] / metrics['mae_reference_J']:.2f}"
    expert_only = frame[~frame["counterfactual"]]
    with pytest.raises(Exception, match="no counterfactual rows"):
        dataset_metrics(result.model, expert_only, 0.5)
