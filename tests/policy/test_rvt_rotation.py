"""The rotation bins as a chain: later axes scored given the earlier ones' bins."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from eril.policy.rvt.configuration_rvt import RVTConfig
from eril.policy.rvt.rotation import RotationChain, euler_bins, frame_offset

BINS = 72


def test_euler_bins_are_scipys_xyz_angles_binned():
    angles = np.radians([[12.0, -41.0, 168.0], [-179.0, 0.1, 2.6]])
    quat = torch.tensor(Rotation.from_euler("xyz", angles).as_quat(), dtype=torch.float32)
    expected = np.floor((angles + np.pi) / (2 * np.pi) * BINS).astype(int) % BINS
    assert euler_bins(quat, BINS).tolist() == expected.tolist()


def test_the_frame_offset_takes_the_hands_x_axis_to_the_given_direction():
    for direction in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [1, 1, 1], [0.2, -3.0, 0.5]):
        offset = Rotation.from_quat(frame_offset(direction).numpy())
        expected = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        assert np.allclose(offset.apply([1.0, 0.0, 0.0]), expected, atol=1e-6)


def test_the_default_frame_keeps_top_and_side_grasps_away_from_gimbal_lock():
    # Top-down grasps hold the hand's z axis down; side grasps (place_wine) its x axis up or
    # down, RVT's frame's lock (pitch +-90 deg). In the bins' frame (hand times C) every one of
    # them, at any yaw, keeps its pitch at least 30 deg from the lock.
    offset = Rotation.from_quat(frame_offset(RVTConfig().rotation_frame_x).numpy())
    down = Rotation.from_euler("x", np.pi)
    side = Rotation.from_euler("y", [[np.pi / 2], [-np.pi / 2]])  # the hand's x axis to -z, +z
    for yaw in np.radians([-135, -45, 0, 30, 90, 180]):
        for grasp in (down, side[0], side[1], side[0] * Rotation.from_euler("x", np.pi / 2)):
            hand = Rotation.from_euler("z", yaw) * grasp
            assert abs(np.degrees((hand * offset).as_euler("xyz")[1])) < 60.0


def test_an_untrained_chain_is_independent_bins():
    chain = RotationChain(hidden=8, width=4, bins=BINS)
    logits = torch.randn(5, 3, BINS)
    assert torch.equal(chain(torch.randn(5, 8), logits), logits)


def _fit(chain: RotationChain, modes: torch.Tensor, weights: list[float], train_chain: bool) -> torch.Tensor:
    """Learn the distribution of three bins from uninformative features: base logits (a free
    parameter per axis) and, if ``train_chain``, the chain's terms. Returns the base logits."""
    torch.manual_seed(0)
    steps = 300
    base = torch.zeros(1, 3, BINS, requires_grad=True)
    hidden = torch.ones(64, 8)
    optimiser = torch.optim.Adam([base, *(chain.parameters() if train_chain else [])], lr=0.05)
    draws = torch.multinomial(torch.tensor(weights), 64 * steps, replacement=True).reshape(steps, 64)
    for step in range(steps):
        given = modes[draws[step]]
        logits = chain(hidden, base.expand(64, -1, -1), given)
        loss = torch.nn.functional.cross_entropy(logits.reshape(-1, BINS), given.reshape(-1))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return base.detach()


def test_the_chain_decodes_a_joint_mode_that_independent_argmaxes_mix():
    # Three ways to hold a hand: x = bin 10 (40 %), or x = bin 50 / 60 with z = bin 60 (30 % each).
    # The marginals' argmaxes, x = 10 and z = 60, are a pair no demo holds; the chain gives z = 20.
    modes = torch.tensor([[10, 36, 20], [50, 36, 60], [60, 36, 60]])
    chain = RotationChain(hidden=8, width=16, bins=BINS)
    independent = _fit(chain, modes, [0.4, 0.3, 0.3], train_chain=False)[0].argmax(-1).tolist()
    assert independent == [10, 36, 60]  # the mixed pair: what RVT's decoding would execute
    base = _fit(chain, modes, [0.4, 0.3, 0.3], train_chain=True)
    with torch.no_grad():
        decoded = chain(torch.ones(1, 8), base).argmax(-1)[0].tolist()
    assert decoded == [10, 36, 20]
