import torch

from eril.finetune.energy import predicted_work
from eril.policy.base import PolicyOutput
from eril.predictor.model import STATE_DIM, EnergyPredictor


def test_the_energy_gradient_reaches_the_policy_through_its_action_only():
    """The internal-features predictor reads the policy's features as context: a policy that could
    move them would lower predicted work without changing what the robot does."""
    torch.manual_seed(0)
    predictor = EnergyPredictor(hidden=8, layers=1, extra_dim=4)
    b = 6
    state = torch.randn(b, STATE_DIM)
    state[:, 17:21] = torch.nn.functional.normalize(state[:, 17:21], dim=-1)
    position = torch.randn(b, 3, requires_grad=True)
    quaternion = torch.nn.functional.normalize(torch.randn(b, 4), dim=-1).requires_grad_()
    features = torch.randn(b, 4, requires_grad=True)
    output = PolicyOutput(position, quaternion, torch.zeros(b), torch.zeros(b), features=features)
    work = predicted_work(predictor, output, {"robot_state": state, "k": torch.zeros(b)})
    work.sum().backward()
    assert features.grad is None
    assert position.grad.abs().sum() > 0 and quaternion.grad.abs().sum() > 0
    # the features still enter the prediction
    other = PolicyOutput(position, quaternion, torch.zeros(b), torch.zeros(b), features=features + 1.0)
    assert not torch.allclose(work, predicted_work(predictor, other, {"robot_state": state, "k": torch.zeros(b)}))
