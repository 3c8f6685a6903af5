"""Joint-space mechanical work, the paper's energy target (Eqs. 1-3).

    e_t      = sum_j |tau_tj| |q_tj - q_(t-1)j|          (step work, J)
    E        = sum_t e_t                                   (trajectory work, J)
    E_act(k) = sum_{t in T_k} e_t                          (action-level work, J)

tau is the whole motor torque on each joint (gravity support included), paired with the
joint displacement of the same physics step. One implementation in numpy (the simulator's
meter) and one in torch (batched, for learning code); tests hold them equal.

The simulator meters tau = MuJoCo's ``qfrc_actuator`` (PD + gravity support, what the motor
commands). That is the torque *before* the implicit integrator's damping correction: with
``implicitfast`` the velocity-dependent part of the actuator force is integrated implicitly,
so the torque that acts over the step differs from ``qfrc_actuator`` by up to about 1.9 Nm per
step, which changes an episode's work by 0.1-0.4 %. Collected labels and evaluation use the
same meter, so comparisons between policies are unaffected.

torch is imported inside the torch functions only: collection workers use the numpy meter
and must not pay for loading torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch


def step_work(tau: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per-step work e_t in J.

    tau: (T, J) torques [Nm] at steps 1..T; q: (T + 1, J) joint angles [rad] at steps 0..T.
    Returns (T,).
    """
    tau = np.asarray(tau, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or tau.ndim != 2 or q.shape[0] != tau.shape[0] + 1 or q.shape[1] != tau.shape[1]:
        raise ValueError(f"expected tau (T, J) and q (T + 1, J), got {tau.shape} and {q.shape}")
    return (np.abs(tau) * np.abs(np.diff(q, axis=0))).sum(axis=1)


def trajectory_work(tau: np.ndarray, q: np.ndarray) -> float:
    """Trajectory-level work E in J (Eq. 2); shapes as in :func:`step_work`."""
    return float(step_work(tau, q).sum())


def action_work(e: np.ndarray, action_index: np.ndarray, n_actions: int) -> np.ndarray:
    """Action-level work E_act(k) in J (Eq. 3).

    e: (T,) per-step work; action_index: (T,) the key action k each step executes.
    Returns (n_actions,).
    """
    return np.bincount(np.asarray(action_index), weights=np.asarray(e, dtype=np.float64), minlength=n_actions)


def step_work_torch(tau: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Batched per-step work in J: tau (..., T, J), q (..., T + 1, J) -> (..., T)."""
    if q.shape[-2] != tau.shape[-2] + 1 or q.shape[-1] != tau.shape[-1]:
        raise ValueError(f"expected tau (..., T, J) and q (..., T + 1, J), got {tuple(tau.shape)}, {tuple(q.shape)}")
    return (tau.abs() * (q[..., 1:, :] - q[..., :-1, :]).abs()).sum(dim=-1)


def trajectory_work_torch(tau: torch.Tensor, q: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Batched trajectory work in J: (..., T, J), (..., T + 1, J) -> (...).

    ``mask`` (..., T), if given, selects the valid steps of padded trajectories.
    """
    e = step_work_torch(tau, q)
    if mask is not None:
        e = e * mask.to(e.dtype)
    return e.sum(dim=-1)
