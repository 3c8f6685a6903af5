"""Configuration of :class:`~eril.policy.state_mlp.modeling_state_mlp.StateMLPPolicy`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from eril.policy.base import PolicyConfig


@dataclass
class StateMLPConfig(PolicyConfig):
    type: ClassVar[str] = "state_mlp"

    hidden: int = 256
    layers: int = 3
    position_scale: float = 0.01  # m: a position error this large costs 1
    rotation_scale_deg: float | None = None  # None: 1 - <q, q*>^2 unweighted (a 35 deg error costs 1)
