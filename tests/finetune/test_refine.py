"""Rollout-time refinement: free-space actions move down predicted work within the trust region."""

import numpy as np
import pytest
import torch

from eril.errors import ConfigError
from eril.finetune.refine import RefineConfig, RefinedPolicy, refine_position
from eril.predictor.model import EnergyPredictor


def predictor() -> EnergyPredictor:
    torch.manual_seed(0)
    return EnergyPredictor(hidden=32, layers=2).freeze()


class FixedPolicy:
    def __init__(self, action):
        self.action, self.cameras, self.resets = np.asarray(action, float), (), 0

    def reset(self):
        self.resets += 1

    def select_action(self, observation, variation, k):
        return self.action.copy()


STATE = np.zeros(21)
STATE[14:17] = [0.3, 0.0, 1.0]
STATE[17:21] = [1.0, 0.0, 0.0, 0.0]
FREE = np.array([0.4, 0.1, 0.9, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # collisions checked: a free-space move


def work(g, action, k=1):
    with torch.no_grad():
        state, a = torch.tensor(STATE, dtype=torch.float32)[None], torch.tensor(action, dtype=torch.float32)[None]
        return float(g(state, a, torch.tensor([float(k)])))


def test_a_free_space_action_moves_down_predicted_work_within_the_radius():
    g, config = predictor(), RefineConfig("unused", radius_m=0.01)
    out = refine_position(g, STATE, FREE, 1, config)
    assert np.linalg.norm(out[:3] - FREE[:3]) <= 0.01 + 1e-6
    assert np.array_equal(out[3:], FREE[3:])  # orientation and flags kept
    assert work(g, out) < work(g, FREE)


def test_contact_moves_are_executed_as_the_policy_gives_them():
    contact = FREE.copy()
    contact[8] = 1.0  # ignore collisions: a grasp, press or drag
    policy = RefinedPolicy(FixedPolicy(contact), predictor(), RefineConfig("unused"))
    assert np.array_equal(policy.select_action({"robot_state": STATE}, 0, 1), contact)
    policy.reset()
    assert policy.policy.resets == 1


@pytest.mark.parametrize("bad", [dict(radius_m=0.0), dict(radius_m=float("nan")), dict(steps=0), dict(step_m=-1.0)])
def test_bad_refinement_settings_are_refused(bad):
    with pytest.raises(ConfigError):
        RefineConfig("unused", **bad)


def test_a_predictor_that_reads_policy_features_is_refused():
    with pytest.raises(ConfigError, match="features"):
        RefinedPolicy(FixedPolicy(FREE), EnergyPredictor(hidden=8, layers=1, extra_dim=4), RefineConfig("unused"))
