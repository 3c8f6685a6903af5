"""Rotation as 3 x n Euler bins (scipy "xyz", RVT's), decoded as a chain: x, then y given x, then
z given x and y.

RVT scores each axis's bins independently and takes each argmax. Where the demos hold a hand in
two ways, that mixes them: place_wine's side grasps come as x in [-8, 82] deg with y = +90, or
x in [159, 249] deg with y = -90 (fingers along +y or -y, whichever keeps the later wrist roll in
joint 7's range), and an argmax of x from one and of y from the other is an orientation no demo
holds (the hand turned to face the robot: 11 of 100 evaluation episodes ended on such an
unreachable pose). Here each later axis's logits get a term from the bins chosen before it (the
expert's in training, teacher forcing; the argmax in rollouts), so they score a joint
orientation, as an autoregressive policy does, for the cost of two small MLPs.

The bins are Euler angles of the hand turned by a constant offset C (:func:`frame_offset`), not
of the hand itself: scipy "xyz" locks where the frame's x axis is vertical, and the hand's own x
axis is vertical in every side grasp (place_wine), where the x and z angles are then split
arbitrarily (scipy puts the yaw in x) and swing with tiny turns, so that neither the bins nor the
keep-angle prior can hold the grasp's yaw. C's x axis is a hand direction that no demo holds
vertical. C multiplies on the right (in the hand's frame), so a turn of the world about z still
moves z's angle alone: a grasp's yaw and the augmentation's stay one bin axis.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn


def frame_offset(x_axis: list[float] | tuple[float, ...]) -> torch.Tensor:
    """The xyzw quaternion of the shortest rotation C taking the hand's x axis to ``x_axis`` (a
    direction in the hand's frame, any norm): the bins' frame is the hand's times C."""
    v = torch.as_tensor(x_axis, dtype=torch.float64)
    if v.shape != (3,) or not torch.isfinite(v).all() or v.norm() < 1e-9:
        raise ValueError(f"the rotation frame's x axis must be 3 finite numbers, not all 0; got {list(x_axis)}")
    v = v / v.norm()
    normal = torch.linalg.cross(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), v)  # sin(angle) * axis
    if normal.norm() < 1e-9:  # x itself (no turn), or -x (half a turn about z)
        return torch.tensor([0.0, 0.0, 0.0, 1.0] if v[0] > 0 else [0.0, 0.0, 1.0, 0.0])
    angle = torch.atan2(normal.norm(), v[0])
    return torch.cat([normal / normal.norm() * torch.sin(angle / 2), torch.cos(angle / 2).reshape(1)]).float()


def euler_bins(quaternion: torch.Tensor, bins: int) -> torch.Tensor:
    """(B, 4) xyzw quaternions -> (B, 3) long bin indices of their scipy "xyz" Euler angles."""
    quat = quaternion / quaternion.norm(dim=-1, keepdim=True)
    with warnings.catch_warnings():
        # Side grasps (pitch +-90 deg) are Euler's gimbal lock: scipy sets the third angle to 0,
        # one consistent choice for the same orientation, as RVT-2's bins make it too.
        warnings.simplefilter("ignore", UserWarning)
        angles = Rotation.from_quat(quat.detach().cpu().numpy().astype(np.float64)).as_euler("xyz")
    index = np.floor((angles + math.pi) / (2 * math.pi) * bins).astype(np.int64) % bins
    return torch.as_tensor(index, device=quaternion.device)


class RotationChain(nn.Module):
    """Adds to the y and z logits a term of the bins chosen for the axes before them.

    ``forward(hidden, logits, given)``: ``hidden`` (B, H) the action head's hidden features,
    ``logits`` (B, 3, n) each axis's own scores, ``given`` (B, 3) bins to condition on (the
    expert's, in training) or None (each axis's argmax after the terms before it). The terms
    start at zero: an untrained chain is RVT's independent bins."""

    def __init__(self, hidden: int, width: int, bins: int):
        super().__init__()
        self.embed = nn.ModuleList([nn.Embedding(bins, width) for _ in range(2)])  # of x's, of y's bin
        self.project = nn.ModuleList([nn.Linear(hidden, width) for _ in range(2)])
        self.out = nn.ModuleList([nn.Linear(width, bins) for _ in range(2)])  # onto y's, z's bins
        for layer in self.out:
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, hidden: torch.Tensor, logits: torch.Tensor, given: torch.Tensor | None = None) -> torch.Tensor:
        axes = [logits[:, 0]]
        chosen = [given[:, 0] if given is not None else logits[:, 0].argmax(-1)]
        condition = 0.0
        for i in range(2):  # y given x; z given x and y
            condition = condition + self.embed[i](chosen[i])
            term = self.out[i](nn.functional.gelu(self.project[i](hidden) + condition))
            axes.append(logits[:, i + 1] + term)
            chosen.append(given[:, i + 1] if given is not None else axes[-1].argmax(-1))
        return torch.stack(axes, dim=1)
