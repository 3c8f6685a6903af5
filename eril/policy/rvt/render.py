"""Virtual orthographic views of a point cloud, in plain torch (RVT's renderer without CUDA).

Coordinates are RVT-2's: the scene bounds are mapped into the cube [-1, 1]^3 (cube units), and
three orthographic cameras look at it: *top* (down the z axis), *front* (along -x, from the
side facing the robot) and *right* (along +y). Each view maps a cube point to image coordinates
(u, v) in [-1, 1] (column, row; row -1 is the top of the image) and a depth in [0, 2] (0 at the
camera's face of the cube):

    top:   u =  x, v = -y, depth = 1 - z
    front: u =  y, v = -z, depth = 1 - x
    right: u = -x, v = -z, depth = 1 + y

Each world axis is seen by two views, which is how a 3-D point is decoded from three heatmaps
(:func:`voxel_scores`). Rendering is a z-buffer: per pixel the nearest points (ties averaged).
A view draws the points within its image and from its camera's face of the cube on: up to the
far face (depth 2), or, with ``far_side``, also beyond it, as a camera whose far plane is at
infinity (a zoomed top view then sees the cup 18 cm under a target in free space).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

VIEWS = ("top", "front", "right")
RENDER_CHANNELS = 10  # xyz, RGB, depth, then the view index, row and column (RVT's 10)


def view_coordinates(xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cube points (..., 3) -> u, v, depth, each (..., 3): one entry per view."""
    x, y, z = xyz.unbind(-1)
    u = torch.stack([x, y, -x], dim=-1)
    v = torch.stack([-y, -z, -z], dim=-1)
    depth = torch.stack([1 - z, 1 - x, 1 + y], dim=-1)
    return u, v, depth


def to_pixel(coordinate: torch.Tensor, size: int) -> torch.Tensor:
    """Image coordinate in [-1, 1] -> continuous pixel position (pixel i covers [i, i + 1))."""
    return (coordinate + 1.0) * (size / 2.0)


@torch.no_grad()
def render_views(cloud: torch.Tensor, size: int, far_side: bool = False) -> torch.Tensor:
    """(B, N, 6) cube-coordinate cloud (xyz, RGB in [0, 1]) -> (B, 3, 10, S, S) images.

    Channels: the pixel's point xyz (cube units), RGB, depth - 1 (empty pixels: xyz and RGB 0,
    depth -1), and three constant location channels (view index, row, column in [-1, 1]).
    Each view draws the points inside the cube; with ``far_side`` also those behind the cube's
    far face within the view's image (depth > 2; never those between the camera and the cube).
    """
    batch, n, _ = cloud.shape
    xyz, rgb = cloud[..., :3], cloud[..., 3:6]
    u, v, depth = view_coordinates(xyz)  # (B, N, 3) each: one entry per view
    inside = (u.abs() <= 1.0) & (v.abs() <= 1.0) & (depth >= 0.0)
    if not far_side:
        inside = inside & (depth <= 2.0)
    col = to_pixel(u, size).floor().clamp(0, size - 1).long()
    row = to_pixel(v, size).floor().clamp(0, size - 1).long()
    dev = cloud.device
    cell = (
        (torch.arange(batch, device=dev)[:, None, None] * 3 + torch.arange(3, device=dev)[None, None, :]) * size * size
    )
    flat = cell + row * size + col  # (B, N, 3): one pixel per point and view
    depth = torch.where(inside, depth, torch.full_like(depth, float("inf")))
    pixels = batch * 3 * size * size
    zbuffer = torch.full((pixels,), float("inf"), device=dev).scatter_reduce(
        0, flat.reshape(-1), depth.reshape(-1), "amin"
    )
    front = inside & (depth <= zbuffer[flat] + 1e-6)
    index = flat[front]
    features = torch.cat(
        [xyz[:, :, None, :].expand(batch, n, 3, 3), rgb[:, :, None, :].expand(batch, n, 3, 3), depth[..., None] - 1],
        dim=-1,
    )[front]
    sums = torch.zeros(pixels, 7, device=dev).index_add_(0, index, features)
    counts = torch.zeros(pixels, device=dev).index_add_(0, index, torch.ones(len(index), device=dev))
    image = sums / counts.clamp_min(1.0)[:, None]
    image[:, 6] = torch.where(counts > 0, image[:, 6], torch.full_like(counts, -1.0))
    image = image.reshape(batch, 3, size, size, 7).permute(0, 1, 4, 2, 3)
    lin = torch.linspace(-1.0, 1.0, size, device=dev)
    location = torch.stack(
        [
            torch.linspace(-1.0, 1.0, 3, device=dev)[:, None, None].expand(3, size, size),
            lin[None, :, None].expand(3, size, size),
            lin[None, None, :].expand(3, size, size),
        ],
        dim=1,
    )  # (3 views, 3, S, S)
    return torch.cat([image, location.expand(batch, 3, 3, size, size)], dim=2)


def view_log_probs(logits: torch.Tensor) -> torch.Tensor:
    """(B, 3, S, S) heatmap logits -> per-view log-softmax over pixels."""
    batch, views, size, _ = logits.shape
    return torch.log_softmax(logits.reshape(batch, views, -1), dim=-1).reshape(batch, views, size, size)


def zoom_maps(maps: torch.Tensor, centre: torch.Tensor, zoom: float) -> torch.Tensor:
    """(B, 3, S, S) per-view maps of the whole cube -> the same maps as the views zoomed by
    ``zoom`` around the cube point ``centre`` (B, 3) see them, bilinear at each pixel's centre
    (edge values beyond the cube).

    A zoomed view renders (xyz - centre) * zoom, and the views' coordinates are linear in xyz,
    so its image coordinate u2 is the whole view's u_centre + u2 / zoom.
    """
    batch, views, size, _ = maps.shape
    u_centre, v_centre, _ = view_coordinates(centre)  # (B, 3) each
    pixel_centres = (torch.arange(size, dtype=maps.dtype, device=maps.device) + 0.5) * (2.0 / size) - 1.0
    u = u_centre[..., None, None] + pixel_centres[None, None, None, :] / zoom  # (B, 3, 1, S): columns
    v = v_centre[..., None, None] + pixel_centres[None, None, :, None] / zoom  # (B, 3, S, 1): rows
    grid = torch.stack(torch.broadcast_tensors(u, v), dim=-1).reshape(batch * views, size, size, 2)
    sampled = F.grid_sample(
        maps.reshape(batch * views, 1, size, size), grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return sampled.reshape(batch, views, size, size)


def axis_maps(log_probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-view log-probabilities re-indexed by voxel: top[ix, iy], front[iy, iz], right[ix, iz].

    Voxel index i along an axis covers the cube coordinate [-1 + 2i / S, -1 + 2(i + 1) / S).
    """
    top, front, right = log_probs.unbind(1)  # each (B, S rows, S columns)
    # top: column = ix, row = flip(iy); front: column = iy, row = flip(iz); right: column = flip(ix), row = flip(iz)
    top_xy = top.flip(1).transpose(1, 2)  # [b, ix, iy]
    front_yz = front.flip(1).transpose(1, 2)  # [b, iy, iz]
    right_xz = right.flip(1).flip(2).transpose(1, 2)  # [b, ix, iz]
    return top_xy, front_yz, right_xz


def voxel_scores(log_probs: torch.Tensor) -> torch.Tensor:
    """(B, S, S, S) joint log-score of every voxel: the sum of its three views' log-probabilities."""
    top_xy, front_yz, right_xz = axis_maps(log_probs)
    return top_xy[:, :, :, None] + front_yz[:, None, :, :] + right_xz[:, :, None, :]


def decode_position(log_probs: torch.Tensor, window: int, temperature: float, chunk: int = 16) -> tuple:
    """Cube position (B, 3) from per-view heatmaps: the joint argmax voxel (not differentiable),
    refined by a softmax over the (2w + 1)^3 voxels around it (differentiable).

    Returns (soft position, hard position = the argmax voxel's centre).
    """
    batch, _, size, _ = log_probs.shape
    with torch.no_grad():
        best = torch.cat([voxel_scores(c).reshape(c.shape[0], -1).argmax(-1) for c in log_probs.split(chunk)])
    ix, iy, iz = best // (size * size), (best // size) % size, best % size
    hard = torch.stack([ix, iy, iz], dim=-1).float()
    dev = log_probs.device
    offsets = torch.arange(-window, window + 1, device=dev)
    ox, oy, oz = torch.meshgrid(offsets, offsets, offsets, indexing="ij")
    wx = (ix[:, None] + ox.reshape(1, -1)).clamp(0, size - 1)
    wy = (iy[:, None] + oy.reshape(1, -1)).clamp(0, size - 1)
    wz = (iz[:, None] + oz.reshape(1, -1)).clamp(0, size - 1)
    top_xy, front_yz, right_xz = axis_maps(log_probs)
    b = torch.arange(batch, device=dev)[:, None]
    score = top_xy[b, wx, wy] + front_yz[b, wy, wz] + right_xz[b, wx, wz]  # (B, (2w+1)^3)
    weights = torch.softmax(score / temperature, dim=-1)
    soft = (weights[..., None] * torch.stack([wx, wy, wz], dim=-1).float()).sum(dim=1)

    def cube(index: torch.Tensor) -> torch.Tensor:
        return (index + 0.5) * (2.0 / size) - 1.0

    return cube(soft), cube(hard)


def target_heatmaps(position: torch.Tensor, size: int, sigma_px: float) -> torch.Tensor:
    """(B, 3) cube positions -> (B, 3, S, S) Gaussian target distributions per view (sum 1),
    truncated at 3 sigma, as RVT's translation targets."""
    u, v, _ = view_coordinates(position.clamp(-1.0, 1.0))
    col, row = to_pixel(u, size), to_pixel(v, size)  # (B, 3) continuous pixel positions
    centres = torch.arange(size, dtype=position.dtype, device=position.device) + 0.5
    d2 = (centres[None, None, None, :] - col[..., None, None]) ** 2 + (
        centres[None, None, :, None] - row[..., None, None]
    ) ** 2
    heat = torch.exp(-d2 / (2 * sigma_px**2)) * (d2 <= (3 * sigma_px) ** 2)
    return heat / heat.sum(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
