"""``EnergyPredictor``: an MLP from (robot state, key action, key-action index) to work in J.

Inputs are the paper's 31 values: s_k (21: q, qd, TCP xyz, TCP quaternion xyzw), a_k (9:
target xyz, target quaternion xyzw, gripper open, collision flag) and k. Inside the model,
quaternions become rotation-matrix columns (a quaternion and its negative are the same
orientation, and top-down grasps sit right at w = 0, where any sign convention flips), and
the target's offset from the TCP (xyz and the rotation angle between the two orientations)
is added: all differentiable functions of the 31 inputs, so gradients reach the action.

Why this MLP: 3 hidden layers of 256 with SiLU. The map from (state, target) to work is smooth
almost everywhere (it integrates torque along a planned motion) but strongly non-linear in the
joint configuration (gravity torques); a few hundred key actions per task fit a network of this
size in seconds on a CPU, and wider or deeper nets did not lower validation error (smooth SiLU
gives the fine-tuning a useful gradient where ReLU gives a piecewise-constant one).
"""

from __future__ import annotations

import torch
from torch import nn

from eril.geometry import quat_xyzw_to_matrix

STATE_DIM, ACTION_DIM = 21, 9
INPUT_DIM = STATE_DIM + ACTION_DIM + 1


def featurize(state: torch.Tensor, action: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """The 31 paper inputs -> the network's features (differentiable)."""
    tcp_pos, tcp_quat = state[..., 14:17], state[..., 17:21]
    target_pos, target_quat = action[..., 0:3], action[..., 3:7]
    r_tcp, r_target = quat_xyzw_to_matrix(tcp_quat), quat_xyzw_to_matrix(target_quat)
    delta = target_pos - tcp_pos
    # Rotation angle between current and target orientation, via the trace of R_tcp^T R_target.
    cos = (((r_tcp * r_target).sum(dim=(-1, -2)) - 1.0) / 2.0).clamp(-1.0 + 1e-6, 1.0 - 1e-6)
    return torch.cat(
        [
            state[..., 0:14],
            tcp_pos,
            r_tcp[..., :, 0:2].flatten(-2),
            target_pos,
            r_target[..., :, 0:2].flatten(-2),
            action[..., 7:9],
            k.reshape(*state.shape[:-1], 1).to(state.dtype),
            delta,
            delta.norm(dim=-1, keepdim=True),
            torch.arccos(cos).unsqueeze(-1),
        ],
        dim=-1,
    )


FEATURE_DIM = 14 + 3 + 6 + 3 + 6 + 2 + 1 + 3 + 1 + 1


class EnergyPredictor(nn.Module):
    """g_phi(s, a, k) -> predicted action-level work [J].

    Carries its input/label normalisation (from training statistics) and E_min / E_max (the
    min and max training label, J) for the normalised energy loss of fine-tuning.
    """

    def __init__(
        self, hidden: int = 256, layers: int = 3, num_tasks: int = 0, task_embedding_dim: int = 8, extra_dim: int = 0
    ):
        super().__init__()
        self.config = {
            "hidden": hidden,
            "layers": layers,
            "num_tasks": num_tasks,
            "task_embedding_dim": task_embedding_dim,
            "extra_dim": extra_dim,  # > 0: inputs extended with a policy's internal features
        }
        in_dim = FEATURE_DIM + (task_embedding_dim if num_tasks else 0) + extra_dim
        self.task_embedding = nn.Embedding(num_tasks, task_embedding_dim) if num_tasks else None
        blocks: list[nn.Module] = []
        for i in range(layers):
            blocks += [nn.Linear(in_dim if i == 0 else hidden, hidden), nn.SiLU()]
        blocks.append(nn.Linear(hidden, 1))
        self.net = nn.Sequential(*blocks)
        self.register_buffer("feature_mean", torch.zeros(FEATURE_DIM))
        self.register_buffer("feature_std", torch.ones(FEATURE_DIM))
        self.register_buffer("label_mean", torch.zeros(()))
        self.register_buffer("label_std", torch.ones(()))
        self.register_buffer("extra_mean", torch.zeros(extra_dim))
        self.register_buffer("extra_std", torch.ones(extra_dim))
        self.register_buffer("e_min", torch.zeros(()))
        self.register_buffer("e_max", torch.ones(()))

    @torch.no_grad()
    def fit_normalization(
        self,
        state: torch.Tensor,
        action: torch.Tensor,
        k: torch.Tensor,
        work: torch.Tensor,
        extra: torch.Tensor | None = None,
    ) -> None:
        """Set input/label statistics and E_min / E_max from the training split."""
        if extra is not None and self.config["extra_dim"]:
            std = extra.std(dim=0)
            self.extra_mean.copy_(extra.mean(dim=0))
            self.extra_std.copy_(torch.where(std < 1e-3, torch.ones_like(std), std))
        feats = featurize(state, action, k)
        self.feature_mean.copy_(feats.mean(dim=0))
        # A feature that never varies in training (a flag that is always 1 in a task) keeps unit
        # scale: dividing by its ~0 spread would turn any deviation at fine-tuning time into an
        # enormous input (and an enormous, meaningless energy gradient).
        std = feats.std(dim=0)
        self.feature_std.copy_(torch.where(std < 1e-3, torch.ones_like(std), std))
        self.label_mean.copy_(work.mean())
        self.label_std.copy_(work.std().clamp_min(1e-6))
        self.e_min.copy_(work.min())
        self.e_max.copy_(work.max())

    def forward(
        self,
        state: torch.Tensor,
        action: torch.Tensor,
        k: torch.Tensor,
        task_id: torch.Tensor | None = None,
        extra: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predicted work [J], shape (...). ``extra``: policy features, if the predictor takes them."""
        x = (featurize(state, action, k) - self.feature_mean) / self.feature_std
        if self.task_embedding is not None:
            if task_id is None:
                raise ValueError("this predictor is shared across tasks: pass task_id")
            x = torch.cat([x, self.task_embedding(task_id)], dim=-1)
        if self.config["extra_dim"]:
            if extra is None:
                raise ValueError("this predictor takes a policy's internal features: pass extra")
            x = torch.cat([x, (extra - self.extra_mean) / self.extra_std], dim=-1)
        return self.net(x).squeeze(-1) * self.label_std + self.label_mean

    def normalized_energy(self, predicted_work: torch.Tensor) -> torch.Tensor:
        """The paper's L_energy = (E_hat - E_min) / (E_max - E_min)."""
        return (predicted_work - self.e_min) / (self.e_max - self.e_min).clamp_min(1e-6)

    def freeze(self) -> EnergyPredictor:
        """No gradients for the predictor's parameters (fine-tuning changes only the policy)."""
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()
        return self
