"""The keyframe-policy interface, in LeRobot's shape: a typed configuration and a model.

Anything that maps observations to a differentiable 9-D key action can be fine-tuned with the
energy regulariser: the state policies in this package, a visual RVT-style policy, or an
adapter around RVT-2. The regulariser only calls :meth:`KeyframePolicy.forward`,
:meth:`KeyframePolicy.imitation_loss` and :meth:`PolicyOutput.as_action`.

Every policy lives in ``eril/policy/<name>/`` as ``configuration_<name>.py`` (a
:class:`PolicyConfig` subclass: its sizes and the inputs it declares) and ``modeling_<name>.py``
(a :class:`KeyframePolicy` subclass); :mod:`eril.policy.factory` finds the folders. A batch is
a dict of tensors, built from the inputs the config declares (:mod:`eril.policy.data`):

- ``robot_state`` (B, 21): s_k (q, qd, TCP xyz, TCP quaternion xyzw)
- ``task_state`` (B, D): the task's low-dimensional object state (names in the config)
- ``variation`` (B,) long, ``k`` (B,) long: variation index and key-action index
- ``<camera>_rgb`` (B, H, W, 3) uint8 and ``<camera>_depth`` (B, H, W) float [m], per declared camera
- ``point_cloud`` (B, N, 6) float: the fused camera cloud, xyz [m] + RGB [0, 1]
  (:mod:`eril.sim.point_cloud`), if the config declares ``point_cloud_points``
- ``action`` (B, 9): the expert key action a*_k (training only)
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from eril.errors import ErilError

MAX_KEY_ACTIONS = 25  # RLBench's episode limit: key-action indices are 0..24
STATE_INPUTS = ("robot_state", "task_state", "variation", "k")


class PolicyConfigError(ErilError):
    """A policy configuration that cannot describe a policy (unknown input, bad size)."""


@dataclass
class PolicyConfig:
    """What every policy declares: the task it is for and the inputs it reads.

    Subclasses add their sizes and set ``type`` (the registered name, e.g. ``"state_mlp"``).
    """

    type: ClassVar[str] = ""
    # Behaviour-cloning settings (eril.policy.train.BCConfig fields) this policy trains with where
    # the user leaves BCConfig's default: e.g. a time budget for a policy that is slow to train.
    bc_defaults: ClassVar[dict] = {}
    # True: behaviour cloning trains one model on all the tasks asked for (eril.policy.multitask).
    multitask: ClassVar[bool] = False
    # Settings added after checkpoints were saved, with the value those checkpoints were made
    # with where it is not the new default (load_policy and the retrain check read them so).
    saved_before: ClassVar[dict] = {}

    task: str = ""
    num_variations: int = 1
    task_state_names: list[str] = field(default_factory=list)  # one per entry of task_state
    inputs: list[str] = field(default_factory=lambda: list(STATE_INPUTS))
    cameras: list[str] = field(default_factory=list)  # camera names whose images the policy reads
    point_cloud_points: int = 0  # points of the fused camera cloud the policy reads (0: none)
    max_key_actions: int = MAX_KEY_ACTIONS

    def __post_init__(self) -> None:
        unknown = [i for i in self.inputs if i not in STATE_INPUTS]
        if unknown:
            raise PolicyConfigError(f"unknown policy inputs {unknown}; known: {list(STATE_INPUTS)} (+ cameras)")
        if self.point_cloud_points < 0:
            raise PolicyConfigError(f"point_cloud_points must be at least 0, got {self.point_cloud_points}")
        if self.num_variations < 1:
            raise PolicyConfigError(f"num_variations must be at least 1, got {self.num_variations}")

    @property
    def task_state_dim(self) -> int:
        return len(self.task_state_names)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PolicyOutput:
    """A predicted key action, differentiable in every part."""

    position: torch.Tensor  # (B, 3) m, world frame
    quaternion: torch.Tensor  # (B, 4) xyzw, unit norm
    gripper_logit: torch.Tensor  # (B,) logit of "gripper open"
    collision_logit: torch.Tensor  # (B,) logit of "ignore collisions"
    features: torch.Tensor | None = None  # (B, H) the policy's last hidden features
    extras: dict | None = None  # what a policy's own imitation loss needs (e.g. every frame's prediction)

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
            return (
                torch.cat(
                    [
                        self.position,
                        self.quaternion,
                        (self.gripper_logit > 0).float().unsqueeze(-1),
                        (self.collision_logit > 0).float().unsqueeze(-1),
                    ],
                    dim=-1,
                )
                .cpu()
                .numpy()
            )


def rotation_weight(rotation_scale_deg: float | None) -> float:
    """Weight of the 1 - <q, q*>^2 rotation term so that an r-degree error costs 1 (None: weight 1)."""
    return 1.0 / math.sin(math.radians(rotation_scale_deg) / 2) ** 2 if rotation_scale_deg else 1.0


class KeyframePolicy(nn.Module, ABC):
    """Predicts the next key action from an observation batch."""

    config_class: ClassVar[type[PolicyConfig]] = PolicyConfig

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        # Length of the demonstration per variation (key actions), learned from the data: past
        # it the policy holds still instead of inventing targets it never saw (-1: unknown).
        self.register_buffer("demo_length", torch.full((config.num_variations,), -1, dtype=torch.long))

    @property
    def cameras(self) -> tuple[str, ...]:
        """Cameras the policy reads: evaluation renders these and no others."""
        return tuple(self.config.cameras)

    @property
    def point_cloud_points(self) -> int:
        """Points of the fused camera cloud the policy reads (0: none): evaluation fuses only then."""
        return int(self.config.point_cloud_points)

    @abstractmethod
    def forward(self, batch: dict[str, torch.Tensor]) -> PolicyOutput: ...

    @abstractmethod
    def imitation_loss(self, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """L_task against ``batch['action']``: (loss, dict of float parts)."""

    def fit_normalization(self, batch: dict[str, torch.Tensor]) -> None:  # noqa: B027 (optional hook)
        """Set input/output statistics from the training split before training (optional)."""

    def prepare_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``batch`` with whatever the policy computes from observations alone added, so that a
        training loop computes it once (optional; after :meth:`fit_normalization`; every added
        tensor has one row per sample, so ``index_batch`` keeps it)."""
        return batch

    def on_epoch_start(self, epoch: int) -> None:  # noqa: B027 (optional hook)
        """Called by behaviour cloning before every epoch, a resumed one included (optional)."""

    def on_epoch_end(self, epoch: int, train: dict[str, torch.Tensor]) -> None:  # noqa: B027 (optional hook)
        """Called by behaviour cloning after every epoch with the training split (optional)."""

    @torch.no_grad()
    def fit_demo_length(self, variation: torch.Tensor, k: torch.Tensor) -> None:
        """Record, per variation, how many key actions its demonstrations take."""
        for v in torch.unique(variation):
            self.demo_length[v] = int(k[variation == v].max()) + 1
        known = self.demo_length[self.demo_length >= 0]
        # Variations never seen in training: assume the longest demonstration.
        self.demo_length[self.demo_length < 0] = int(known.max()) if len(known) else self.config.max_key_actions

    def select_action(self, observation: dict[str, np.ndarray], variation: int, k: int) -> np.ndarray:
        """The 9-D action to execute for one environment observation.

        Past the demonstration's length the policy holds the TCP where it is (a key action
        with no motion and an unchanged gripper): the episode then ends at RLBench's limit.
        """
        from eril.policy.data import observation_batch

        length = int(self.demo_length[variation]) if 0 <= variation < len(self.demo_length) else -1
        if length > 0 and k >= length:
            state = observation["robot_state"]
            return np.concatenate([state[14:21], [float(observation["gripper_open"][0]), 1.0]]).astype(np.float64)
        self.eval()
        with torch.no_grad():
            return (
                self.forward(observation_batch(observation, variation, k, self.config))
                .hard_action()[0]
                .astype(np.float64)
            )

    def reset(self) -> None:
        """Called between episodes (stateless policies need nothing)."""
