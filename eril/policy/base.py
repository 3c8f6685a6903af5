"""The keyframe-policy interface.

Anything that maps observations to a differentiable 9-D key action can be fine-tuned with the
energy regulariser: a state-based MLP (built in), a visual RVT-style policy, or an adapter
around RVT-2. The regulariser only calls :meth:`KeyframePolicy.forward`,
:meth:`KeyframePolicy.imitation_loss` and :meth:`PolicyOutput.as_action`.

A batch is a dict of tensors:
- ``robot_state`` (B, 21): s_k (q, qd, TCP xyz, TCP quaternion xyzw)
- ``task_state`` (B, D): the task's low-dimensional object state
- ``variation`` (B,) long, ``k`` (B,) long: variation index and key-action index
- ``action`` (B, 9): the expert key action a*_k (training only)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class PolicyOutput:
    """A predicted key action, differentiable in every part."""

    position: torch.Tensor  # (B, 3) m, world frame
    quaternion: torch.Tensor  # (B, 4) xyzw, unit norm
    gripper_logit: torch.Tensor  # (B,) logit of "gripper open"
    collision_logit: torch.Tensor  # (B,) logit of "ignore collisions"
    features: torch.Tensor | None = None  # (B, H) the policy's last hidden features

    def as_action(self) -> torch.Tensor:
        """(B, 9) action for the energy predictor: flags as probabilities (soft, differentiable)."""
        return torch.cat(
            [
                self.position,
                self.quaternion,
                torch.sigmoid(self.gripper_logit).unsqueeze(-1),
                torch.sigmoid(self.collision_logit).unsqueeze(-1),
            ],
            dim=-1,
        )

    def hard_action(self) -> np.ndarray:
        """(B, 9) numpy action to execute: flags thresholded at 0.5."""
        with torch.no_grad():
            return torch.cat(
                [
                    self.position,
                    self.quaternion,
                    (self.gripper_logit > 0).float().unsqueeze(-1),
                    (self.collision_logit > 0).float().unsqueeze(-1),
                ],
                dim=-1,
            ).numpy()


class KeyframePolicy(nn.Module, ABC):
    """Predicts the next key action from an observation batch."""

    @abstractmethod
    def forward(self, batch: dict[str, torch.Tensor]) -> PolicyOutput: ...

    @abstractmethod
    def imitation_loss(self, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """L_task against ``batch['action']``: (loss, dict of float parts)."""

    def select_action(self, observation: dict[str, np.ndarray], variation: int, k: int) -> np.ndarray:
        """The 9-D action to execute for one environment observation."""
        batch = {
            "robot_state": torch.as_tensor(observation["robot_state"], dtype=torch.float32)[None],
            "task_state": torch.as_tensor(observation["task_state"], dtype=torch.float32)[None],
            "variation": torch.tensor([variation]),
            "k": torch.tensor([k]),
        }
        self.eval()
        with torch.no_grad():
            return self.forward(batch).hard_action()[0].astype(np.float64)

    def reset(self) -> None:
        """Called between episodes (stateless policies need nothing)."""
