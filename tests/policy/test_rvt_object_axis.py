"""The object-axis cue: it reads an elongated object's yaw, ignores the table plane, and turns
with the scene under the yaw augmentation."""

import math

import numpy as np
import pytest
import torch

from eril.policy.base import PolicyConfigError
from eril.policy.rvt.configuration_rvt import AXIS_CUE_SLABS_M, RVTConfig
from eril.policy.rvt.modeling_rvt import RVTPolicy
from eril.policy.rvt.object_axis import axis_cue_size, object_axis_cue, principal_axis_deg

EDGES = AXIS_CUE_SLABS_M
BINS = 36


def handle(angle_deg: float, height_m: float, n: int = 200, length_m: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """Points along a line through the origin at ``angle_deg``, at one height; xy [m] (1, n, 2), heights (1, n)."""
    t = torch.linspace(-length_m / 2, length_m / 2, n)
    a = math.radians(angle_deg)
    xy = torch.stack([t * math.cos(a), t * math.sin(a)], dim=-1)[None]
    return xy, torch.full((1, n), height_m)


@pytest.mark.parametrize("angle", [-60.0, 0.0, 30.0, 85.0])
def test_a_handle_gives_its_axis_in_its_slab_and_nothing_elsewhere(angle):
    xy, h = handle(angle, 0.07)  # slab 2: 5-12 cm above the table
    cue = object_axis_cue(xy, h, EDGES, 0.06, BINS, 10.0)
    assert cue.shape == (1, axis_cue_size(4, BINS))
    assert principal_axis_deg(cue, 2, BINS).item() == pytest.approx(angle, abs=0.1)
    per_slab = cue.reshape(4, BINS + 3)
    assert per_slab[2, :BINS].argmax().item() == round(angle / 5.0) % BINS  # the code peaks at its bin
    assert torch.hypot(per_slab[2, BINS], per_slab[2, BINS + 1]).item() > 0.95  # a line: anisotropy ~1
    for empty in (0, 1, 3):
        assert per_slab[empty].abs().max().item() == 0.0


def test_the_table_plane_and_a_round_object_say_no_axis():
    xy, _ = handle(30.0, 0.0)
    table = object_axis_cue(xy, torch.zeros(1, 200), EDGES, 0.06, BINS, 10.0)  # below the first edge
    assert table.abs().max().item() == 0.0
    a = torch.linspace(0, 2 * math.pi, 401)[:-1]
    ring = torch.stack([0.04 * torch.cos(a), 0.04 * torch.sin(a)], dim=-1)[None]
    round_cue = object_axis_cue(ring, torch.full((1, 400), 0.07), EDGES, 0.06, BINS, 10.0).reshape(4, BINS + 3)
    assert torch.hypot(round_cue[2, BINS], round_cue[2, BINS + 1]).item() < 0.01


def test_the_policys_cue_turns_with_the_augmentations_yaw():
    """Cloud and centre turned by a yaw about z (the training's augmentation): the axis turns by it."""
    policy = RVTPolicy(RVTConfig(descriptions=["sweep"], num_variations=1, axis_cue_slabs_m=EDGES))
    xy, _ = handle(20.0, 0.0, n=300)
    table_z = (policy.config.table_top_z - policy.scene_centre[2]) / policy.scene_half
    centre = torch.tensor([[0.1, -0.2, 0.0]])
    xyz = torch.cat([xy / policy.scene_half, torch.full((1, 300, 1), 0.0)], dim=-1)
    xyz[..., 2] = table_z + 0.07 / policy.scene_half  # 7 cm above the table
    xyz[..., :2] += centre[:, None, :2]
    shift = torch.zeros(1, 3)
    before = principal_axis_deg(policy._axis_cue(xyz, centre, shift)[0][0], 2, BINS)
    yaw = torch.tensor([math.radians(35.0)])
    after = principal_axis_deg(
        policy._axis_cue(policy._rotate_z(xyz, yaw), policy._rotate_z(centre, yaw), shift)[0][0], 2, BINS
    )
    assert before.item() == pytest.approx(20.0, abs=0.1)
    assert after.item() == pytest.approx(55.0, abs=0.1)
    # A vertical shift moves the table with the cloud: the points stay in their slab.
    up = torch.tensor([[0.0, 0.0, 0.05]])
    lifted = policy._axis_cue(xyz + up[:, None, :], centre + up, up)[0][0]
    assert principal_axis_deg(lifted, 2, BINS).item() == pytest.approx(20.0, abs=0.1)


def test_slab_edges_must_increase():
    with pytest.raises(PolicyConfigError, match="axis_cue_slabs_m"):
        RVTConfig(axis_cue_slabs_m=[0.05, 0.02])
    assert RVTConfig().axis_cue_slabs_m == []  # off by default (see the config)


@pytest.fixture(scope="module")
def sweep_rows(tmp_path_factory):
    """The first key action (above the broom's handle) of 4 real sweep demos, with their clouds."""
    from eril.data.collect import CollectConfig, collect
    from eril.data.dataset import load_key_actions
    from eril.policy.data import attach_clouds, expert_rows

    out = tmp_path_factory.mktemp("ds") / "sweep"
    collect(
        CollectConfig(tasks=["sweep_to_dustpan_of_size"], demos=4, out=str(out), seed=3, point_cloud=4096),
        command="test",
    )
    rows = expert_rows(load_key_actions(out))
    config = RVTConfig(descriptions=["sweep"], num_variations=1, axis_cue_slabs_m=EDGES)
    return attach_clouds(rows[rows["k"] == 0], out, config), config


def test_the_cue_at_the_pre_grasp_says_the_brooms_grasp_yaw(sweep_rows):
    """On real clouds: the handle's axis (the slab 5-12 cm above the table) is the hand's yaw at
    the demo's pre-grasp, within 2 deg, over yaws that vary by the task's +-15 deg."""
    from scipy.spatial.transform import Rotation

    from eril.policy.data import policy_batch

    rows, config = sweep_rows
    policy = RVTPolicy(config)
    batch = policy_batch(rows, config)
    xyz = policy.to_cube(batch["point_cloud"][..., :3].float())
    centre = policy.to_cube(batch["action"][:, :3].float())
    axis = principal_axis_deg(policy._axis_cue(xyz, centre, torch.zeros(len(rows), 3))[0][0], 2, BINS).numpy()
    hand_x = Rotation.from_quat(batch["action"][:, 3:7].numpy()).as_matrix()[:, :, 0]
    yaw = np.degrees(np.arctan2(hand_x[:, 1], hand_x[:, 0]))
    difference = (yaw - axis + 90) % 180 - 90  # axes are mod 180 deg
    assert len(rows) == 4 and np.abs(difference).max() < 2.0


@pytest.mark.parametrize("way", [0, 1])
def test_the_axis_prior_turns_the_hand_onto_the_handle(sweep_rows, way):
    """On real clouds, with only the prior of the handle's slab open (every other logit 0): the z
    bins peak where the hand's x axis lies along the handle, given the demo's x and y angles (the
    chain's teacher forcing), i.e. at the demo's pre-grasp within a bin or 180 deg from it (way
    0: the broom is grasped along its handle), or 90 deg about z from it (way 1, across; a turn
    of the world about z moves the z angle alone)."""
    from eril.policy.data import policy_batch

    config = RVTConfig(
        descriptions=["sweep"],
        num_variations=1,
        axis_cue_slabs_m=EDGES,
        axis_cue_prior=True,
        augment_yaw_deg=0.0,
        augment_translation_m=0.0,
        stage2_noise_m=0.0,  # stage 2 at the expert's point, so the cue is the handle's
    )
    policy = RVTPolicy(config).train()
    with torch.no_grad():
        last = policy.action_head[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[-policy.axis_prior_gates :].view(4, 2)[2, way] = 20.0  # slab 5-12 cm, this way
    batch = policy_batch(sweep_rows[0], config)
    with torch.no_grad():
        extras = policy(batch).extras
    z = extras["rotation_logits"][:, 2].argmax(-1)
    target = extras["rotation_bins"][:, 2]
    bins = config.rotation_bins
    offsets = [0, bins // 2] if way == 0 else [bins // 4, -bins // 4]  # either end of the axis
    miss = torch.stack([(z - target - o + bins // 2) % bins - bins // 2 for o in offsets]).abs().amin(0)
    assert len(target) == 4 and miss.max().item() <= 1, (z, target)


def test_the_axis_prior_needs_the_cue():
    with pytest.raises(PolicyConfigError, match="axis_cue_prior"):
        RVTConfig(axis_cue_prior=True)
    policy = RVTPolicy(RVTConfig(descriptions=["a"], num_variations=1, axis_cue_slabs_m=EDGES, axis_cue_prior=True))
    assert policy.axis_prior_gates == 4 * 2
    assert policy.action_head[-1].bias[-8:].abs().max().item() == 0.0  # starts with no prior
