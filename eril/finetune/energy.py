"""The energy regulariser: the frozen predictor's normalised work of the policy's action."""

from __future__ import annotations

import torch

from eril.policy.base import PolicyOutput
from eril.predictor.model import EnergyPredictor


def predicted_work(predictor: EnergyPredictor, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """E_hat = g(s_k, a_hat_k, k) [J], (B,): differentiable in the policy's action, and in nothing else.

    The internal-features ablation's predictor also reads the policy's hidden features; they are
    its context, like the state, and pass detached. With the gradient through them the policy
    learned to fool the predictor instead of saving work (measured in the full run at seed 0:
    predicted work fell to -12.5 on stack_blocks and -1.3 on put_item_in_drawer, normalised, i.e.
    below every label, for 300 epochs, while the action term moved as little as the others')."""
    extra = output.features.detach() if predictor.config.get("extra_dim") else None  # internal-features ablation
    return predictor(batch["robot_state"], output.as_action(), batch["k"].to(batch["robot_state"].dtype), extra=extra)


def energy_loss(predictor: EnergyPredictor, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """L_energy = mean over the batch of (E_hat - E_min) / (E_max - E_min), E_hat = g(s_k, a_hat_k, k).

    Gradients flow into the policy's action (position, quaternion, soft flags), never into the
    predictor: freeze it first (:meth:`EnergyPredictor.freeze`).
    """
    return predictor.normalized_energy(predicted_work(predictor, output, batch)).mean()
