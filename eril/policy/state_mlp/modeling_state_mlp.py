"""``StateMLPPolicy``: the first built-in keyframe policy, trained by behaviour cloning on a CPU.

Observes the robot state s_k, the task's low-dimensional object state, the variation and the
key-action index k (both one-hot: the variation says which object is the target, k where in
the demo we are), and predicts the next key action: target position (standardised output),
quaternion (normalised 4-vector), gripper and collision logits. One policy per task, as the
tasks' object states differ in size and meaning.

Target positions are predicted as a soft choice among anchor points plus an offset: the mean
target, the current TCP, and every object position in the task state (named ``<obj>.x/y/z`` in
the dataset's metadata). Demo targets are mostly "above / at / in front of object i", so this
generalises to new object placements where a plain regression memorises the training scenes.

L_task = ||dp||^2 / (3 s^2) + w_rot (1 - <q, q*>^2) + BCE(gripper) + BCE(collision), with the
position scale s = 1 cm; the quaternion term is sign-invariant (q and -q are the same
orientation). w_rot = 1 by default (a 35 deg error costs as much as 1 cm); with
``rotation_scale_deg`` = r it is 1 / sin^2(r / 2), so that an r-degree error costs 1 (RVT-2's
rotation bins are 5 deg). Behaviour cloning uses w_rot = 1: a heavier rotation term did not make
the yaw generalise (val error stays ~13 deg, it depends on object poses the MLP only sees through
quaternions) and tripled the position error. Fine-tuning uses r = 5 deg (FinetuneConfig): with
w_rot = 1 the energy term rotated targets by tens of degrees at almost no imitation cost,
skipping the very turn a task needs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from eril.policy.base import KeyframePolicy, PolicyOutput, rotation_weight
from eril.policy.state_mlp.configuration_state_mlp import StateMLPConfig


def anchor_triples(names: list[str]) -> list[list[int]]:
    """Index triples of the ``<obj>.x, <obj>.y, <obj>.z`` entries of a task state."""
    index = {n: i for i, n in enumerate(names)}
    triples = []
    for name in names:
        if name.endswith(".x"):
            stem = name[:-2]
            if f"{stem}.y" in index and f"{stem}.z" in index:
                triples.append([index[name], index[f"{stem}.y"], index[f"{stem}.z"]])
    return triples


class StateMLPPolicy(KeyframePolicy):
    config_class = StateMLPConfig

    def __init__(self, config: StateMLPConfig):
        super().__init__(config)
        anchors = anchor_triples(config.task_state_names)
        self.register_buffer("anchor_index", torch.tensor(anchors, dtype=torch.long).reshape(-1, 3))
        self.num_anchors = 2 + len(anchors)  # mean target, current TCP, objects
        task_dim = config.task_state_dim
        in_dim = 21 + task_dim + config.num_variations + config.max_key_actions
        blocks: list[nn.Module] = []
        for i in range(config.layers):
            blocks += [nn.Linear(in_dim if i == 0 else config.hidden, config.hidden), nn.SiLU()]
        self.trunk = nn.Sequential(*blocks)
        self.head = nn.Linear(config.hidden, 3 + 4 + 2 + self.num_anchors)
        self.register_buffer("input_mean", torch.zeros(21 + task_dim))
        self.register_buffer("input_std", torch.ones(21 + task_dim))
        self.register_buffer("position_mean", torch.zeros(3))
        self.register_buffer("position_std", torch.ones(3))

    @torch.no_grad()
    def fit_normalization(self, batch: dict[str, torch.Tensor]) -> None:
        x = torch.cat([batch["robot_state"], batch["task_state"]], dim=-1)
        self.input_mean.copy_(x.mean(dim=0))
        std = x.std(dim=0)
        self.input_std.copy_(torch.where(std < 1e-3, torch.ones_like(std), std))  # constants keep unit scale
        self.position_mean.copy_(batch["action"][:, :3].mean(dim=0))
        self.position_std.copy_(batch["action"][:, :3].std(dim=0).clamp_min(1e-3))

    def forward(self, batch: dict[str, torch.Tensor]) -> PolicyOutput:
        config = self.config
        x = torch.cat([batch["robot_state"], batch["task_state"]], dim=-1)
        x = (x - self.input_mean) / self.input_std
        variation = F.one_hot(batch["variation"].long(), config.num_variations).to(x.dtype)
        k = F.one_hot(batch["k"].long().clamp(max=config.max_key_actions - 1), config.max_key_actions)
        features = self.trunk(torch.cat([x, variation, k.to(x.dtype)], dim=-1))
        out = self.head(features)
        quat = out[:, 3:7]
        batch_size = x.shape[0]
        anchors = [self.position_mean.expand(batch_size, 3), batch["robot_state"][:, 14:17]]
        if len(self.anchor_index):
            anchors += list(batch["task_state"][:, self.anchor_index].unbind(1))
        weights = torch.softmax(out[:, 9:], dim=-1)
        anchor = (weights.unsqueeze(-1) * torch.stack(anchors, dim=1)).sum(dim=1)
        return PolicyOutput(
            position=anchor + self.position_std * out[:, 0:3],
            quaternion=quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-6),
            gripper_logit=out[:, 7],
            collision_logit=out[:, 8],
            features=features,
        )

    def imitation_loss(self, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        target = batch["action"]
        scale = self.config.position_scale
        position = ((output.position - target[:, 0:3]) ** 2).sum(dim=-1).mean() / (3 * scale**2)
        target_quat = target[:, 3:7] / target[:, 3:7].norm(dim=-1, keepdim=True)
        weight = rotation_weight(self.config.rotation_scale_deg)
        rotation = weight * (1.0 - (output.quaternion * target_quat).sum(dim=-1) ** 2).mean()
        gripper = F.binary_cross_entropy_with_logits(output.gripper_logit, target[:, 7])
        collision = F.binary_cross_entropy_with_logits(output.collision_logit, target[:, 8])
        loss = position + rotation + gripper + collision
        parts = {
            "position": position.item(),
            "rotation": rotation.item(),
            "gripper": gripper.item(),
            "collision": collision.item(),
            "position_error_m": (output.position - target[:, 0:3]).norm(dim=-1).mean().item(),
        }
        return loss, parts
