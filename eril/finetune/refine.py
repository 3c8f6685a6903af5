"""Energy-aware action refinement at rollout time (issue: "leverage where work can be saved").

Fine-tuning moves the policy's actions only as far as imitation lets it, for every key action at
once, and a 1-3 mm shift of a grasp fails a task. Refinement instead takes the trained policy's
action for one key action and, only for a free-space move, descends the frozen predictor's
work g(s_k, a, k) in the action's position within a trust region (a ball of ``radius_m``
around the policy's position; orientation and flags kept). Contact moves (the action asks to
ignore collisions, as RLBench marks grasps, presses, drags and lifts off a contact) and the
hold-still actions past the demo are executed as the policy gives them.

The refined policy is any policy wrapped, evaluated with ``eril evaluate --refine-predictor DIR``
on the same scenes as the policy itself, so the paired comparison (``eril compare``) measures
what the refinement alone buys.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from eril.errors import ConfigError
from eril.predictor.checkpoint import load_predictor
from eril.predictor.model import EnergyPredictor


@dataclass(frozen=True)
class RefineConfig:
    predictor_dir: str  # directory with one energy predictor per task (<task>/model.safetensors)
    radius_m: float = 0.02  # trust region: the position moves at most this far [m]
    steps: int = 30  # projected gradient steps (Adam)
    step_m: float = 0.002  # Adam's learning rate [m]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius_m) and self.radius_m > 0):
            raise ConfigError(f"--refine-radius must be a positive number of metres, got {self.radius_m!r}")
        if self.steps < 1 or not (np.isfinite(self.step_m) and self.step_m > 0):
            raise ConfigError(f"refinement steps and step size must be positive, got {self.steps}, {self.step_m}")


def refine_position(
    predictor: EnergyPredictor, robot_state: np.ndarray, action: np.ndarray, k: int, config: RefineConfig
) -> np.ndarray:
    """The action with its position moved down predicted work within the trust region (9-D)."""
    state = torch.as_tensor(robot_state, dtype=torch.float32)[None]
    base = torch.as_tensor(action, dtype=torch.float32)[None]
    kk = torch.tensor([float(k)])
    delta = torch.zeros(1, 3, requires_grad=True)
    optimizer = torch.optim.Adam([delta], lr=config.step_m)
    for _ in range(config.steps):
        work = predictor(state, torch.cat([base[:, :3] + delta, base[:, 3:]], dim=-1), kk)
        optimizer.zero_grad()
        work.sum().backward()
        optimizer.step()
        with torch.no_grad():  # project back onto the ball
            norm = delta.norm()
            if norm > config.radius_m:
                delta.mul_(config.radius_m / norm)
    refined = np.array(action, dtype=np.float64)
    refined[:3] = action[:3] + delta.detach().numpy()[0].astype(np.float64)
    return refined


class RefinedPolicy:
    """A keyframe policy whose free-space key actions are refined with a frozen predictor."""

    def __init__(self, policy, predictor: EnergyPredictor, config: RefineConfig):
        self.policy, self.predictor, self.config = policy, _plain(predictor).freeze(), config
        self.cameras = getattr(policy, "cameras", ())
        self.point_cloud_points = getattr(policy, "point_cloud_points", 0)

    def reset(self) -> None:
        self.policy.reset()

    def select_action(self, observation: dict, variation: int, k: int) -> np.ndarray:
        action = self.policy.select_action(observation, variation, k)
        if action[8] >= 0.5:  # a contact move (or holding still): executed as the policy gives it
            return action
        return refine_position(self.predictor, observation["robot_state"], action, k, self.config)


def _plain(predictor: EnergyPredictor) -> EnergyPredictor:
    if predictor.config.get("extra_dim"):
        raise ConfigError(
            "refinement needs a predictor of (state, action, k) only; this one also reads the policy's "
            "features (the internal-features ablation)"
        )
    return predictor


def task_predictor(config: RefineConfig, task: str) -> EnergyPredictor:
    """The task's predictor under ``config.predictor_dir``; a missing, foreign or feature-reading one
    is refused with its path."""
    return _plain(load_predictor(Path(config.predictor_dir) / task, task=task)[0])


def refined(policy, task: str, config: RefineConfig) -> RefinedPolicy:
    """``policy`` (for ``task``) wrapped with the task's predictor under ``config.predictor_dir``."""
    return RefinedPolicy(policy, task_predictor(config, task), config)
