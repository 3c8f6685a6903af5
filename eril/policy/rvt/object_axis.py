"""The principal axis of the objects around a key action's point: a yaw cue for the rotation head.

Why: a broom's grasp yaw follows the broom (sweep: +-15 deg), and the demos then keep that hand
to the dustpan, so 7 deg at the grasp put the head 19 mm off at the sweep's start through the
30 cm handle; the full model read the grasp yaw 7.6 deg off (median) from pooled features.
The second moments of the cloud's xy near the point say an elongated object's axis directly,
and they turn with the scene: under the training's yaw augmentation the cue turns with the
cloud and the target together.

What: for each height slab above the table (the table plane itself excluded, a hand above a
handle in another slab than the handle), the cloud's points weighted by a Gaussian in xy
around stage 2's point, their 2x2 covariance, its axis angle theta (mod 180 deg) and its
anisotropy r in [0, 1] (0: round or empty, 1: a line). theta is given as a population code,
r exp(kappa (cos(2 theta - 2 c_j) - 1)) over bins c_j (mod 180 deg), so that the head's linear
layers can read a yaw to a few degrees rather than map (cos 2 theta, sin 2 theta) to 72 bins
through one hidden layer; with it r cos 2 theta, r sin 2 theta and how many points the slab
holds. No parameters.
"""

from __future__ import annotations

import math

import torch


def axis_cue_size(slabs: int, bins: int) -> int:
    """Features per sample: per slab, the code's bins, r cos 2 theta, r sin 2 theta, log(1 + mass)."""
    return slabs * (bins + 3)


def slab_axes(
    xy: torch.Tensor, height_m: torch.Tensor, slab_edges_m: list[float], sigma: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, N, 2) xy around the point (any unit; ``sigma`` in the same), (B, N) heights above the
    table [m] -> per slab (B, S): twice the axis angle 2 theta [rad], the anisotropy r in [0, 1]
    and the slab's mass [points].

    ``slab_edges_m`` are increasing heights [m]: slab i holds the points with
    edges[i] <= height < edges[i + 1].
    """
    edges = torch.tensor(slab_edges_m, dtype=xy.dtype, device=xy.device)
    near = torch.exp(-(xy**2).sum(-1) / (2 * sigma**2))  # (B, N)
    in_slab = (height_m[..., None] >= edges[:-1]) & (height_m[..., None] < edges[1:])  # (B, N, S)
    w = near[..., None] * in_slab.to(xy.dtype)
    mass = w.sum(1)  # (B, S), in points
    safe = mass.clamp(min=1e-6)
    mean = torch.einsum("bns,bnd->bsd", w, xy) / safe[..., None]  # (B, S, 2)
    d = xy[:, :, None, :] - mean[:, None, :, :]  # (B, N, S, 2)
    cxx = (w * d[..., 0] ** 2).sum(1) / safe
    cyy = (w * d[..., 1] ** 2).sum(1) / safe
    cxy = (w * d[..., 0] * d[..., 1]).sum(1) / safe
    a, b = cxx - cyy, 2 * cxy
    # r is the eigenvalues' (l1 - l2) / (l1 + l2); a slab with a point or two says nothing.
    r = torch.sqrt(a**2 + b**2 + 1e-12) / (cxx + cyy + 1e-9) * (mass / (mass + 2.0))
    return torch.atan2(b, a), r, mass


def object_axis_cue(
    xy: torch.Tensor,
    height_m: torch.Tensor,
    slab_edges_m: list[float],
    sigma: float,
    bins: int,
    kappa: float,
) -> torch.Tensor:
    """(B, N, 2) xy around the point, (B, N) heights above the table [m] -> (B, slabs x (bins +
    3)) features (see the module docstring and :func:`slab_axes`)."""
    return axis_features(*slab_axes(xy, height_m, slab_edges_m, sigma), bins, kappa)


def axis_features(
    two_theta: torch.Tensor, r: torch.Tensor, mass: torch.Tensor, bins: int, kappa: float
) -> torch.Tensor:
    """:func:`slab_axes`' (B, S) outputs -> (B, S x (bins + 3)) features: the population code, r cos
    2 theta, r sin 2 theta and log(1 + mass) per slab."""
    centres = torch.arange(bins, dtype=r.dtype, device=r.device) * (2 * math.pi / bins)  # 2 c_j
    code = r[..., None] * torch.exp(kappa * (torch.cos(two_theta[..., None] - centres) - 1.0))
    parts = [code, (r * torch.cos(two_theta))[..., None], (r * torch.sin(two_theta))[..., None]]
    parts.append(torch.log1p(mass)[..., None])
    return torch.cat(parts, dim=-1).reshape(r.shape[0], -1)


def principal_axis_deg(features: torch.Tensor, slab: int, bins: int) -> torch.Tensor:
    """The axis angle [deg, in (-90, 90]] that a slab's features say (for tests and diagnosis)."""
    per_slab = features.reshape(features.shape[0], -1, bins + 3)[:, slab]
    return torch.rad2deg(0.5 * torch.atan2(per_slab[:, bins + 1], per_slab[:, bins]))
