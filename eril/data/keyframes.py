"""Keyframe discovery the way PerAct and RVT find key actions in RLBench demos.

``keypoint_discovery`` runs over per-tick observations (one per 0.05 s control tick, as
RLBench records them). Frame i > 0 is a keyframe if the gripper's open state changed from
frame i - 1, if it is the last frame, or if the arm is stopped: every joint velocity within
``stopping_delta`` rad/s of zero, the 4-frame stop buffer expired, i != len - 2, and the
gripper state equal over frames i - 2 .. i + 1. If the last two keyframes are adjacent, the
second to last is dropped.
"""

from __future__ import annotations

import numpy as np

from eril.robot import panda
from eril.sim.executor import TICK_STEPS

STOP_BUFFER = 4  # frames during which a second "stopped" keyframe is not taken


def keypoint_discovery(
    joint_velocities: np.ndarray, gripper_open: np.ndarray, stopping_delta: float = 0.1
) -> list[int]:
    """Indices of the keyframes of a demo given per-frame joint velocities (N, 7) and open flags (N,)."""
    qd = np.asarray(joint_velocities, dtype=np.float64)
    grip = np.asarray(gripper_open).astype(bool)
    n = len(grip)
    if qd.shape[0] != n:
        raise ValueError(f"joint_velocities has {qd.shape[0]} frames, gripper_open {n}")
    keyframes: list[int] = []
    buffer = 0
    for i in range(n):
        gripper_steady = 2 <= i < n - 2 and grip[i] == grip[i + 1] == grip[i - 1] == grip[i - 2]
        small = bool(np.all(np.abs(qd[i]) <= stopping_delta))
        stopped = buffer <= 0 and small and i != n - 2 and gripper_steady
        buffer = STOP_BUFFER if stopped else buffer - 1
        if i > 0 and (grip[i] != grip[i - 1] or i == n - 1 or stopped):
            keyframes.append(i)
    if len(keyframes) > 1 and keyframes[-1] - 1 == keyframes[-2]:
        keyframes.pop(-2)
    return keyframes


def tick_frames(
    qd_steps: np.ndarray, fingers_steps: np.ndarray, qd0: np.ndarray, fingers0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick frames from per-physics-step recordings: frame 0 is the state before the first
    step, frame j the state after step j * TICK_STEPS. Returns joint velocities (N, 7) and
    gripper-open flags (N,) with RLBench's rule (open if more than 95 % open)."""
    idx = np.arange(TICK_STEPS - 1, len(qd_steps), TICK_STEPS)
    qd = np.concatenate([np.asarray(qd0)[None], qd_steps[idx]])
    fingers = np.concatenate([np.asarray(fingers0)[None], fingers_steps[idx]])
    return qd, fingers.mean(axis=1) > 0.95 * panda.FINGER_MAX
