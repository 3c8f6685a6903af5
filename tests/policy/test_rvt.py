"""The RVT-style visual policy: renderer geometry, differentiable decoding, energy gradients."""

import copy
import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.finetune.energy import energy_loss
from eril.finetune.finetune import FinetuneConfig, finetune_policy
from eril.geometry import euler_xyz_to_quat, matrix_to_euler_xyz
from eril.policy.data import CLOUD_COLUMN, attach_clouds, expert_rows, policy_batch, with_recovery
from eril.policy.factory import make_policy
from eril.policy.rvt.configuration_rvt import RVTConfig
from eril.policy.rvt.modeling_rvt import COLOUR_NAMES, instruction_tokens, instruction_words, token_bin
from eril.policy.rvt.render import decode_position, render_views, target_heatmaps, view_coordinates, zoom_maps
from eril.policy.train import BCConfig, policy_config_for, train_policy
from eril.predictor.train import PredictorConfig, task_rows, train_predictor
from eril.tasks.registry import TASK_NAMES, make_task

TASK = "push_buttons"
SETTINGS = {"point_cloud_points": 1024}


def test_renderer_puts_a_point_where_the_camera_formulas_say():
    size = 32
    # Two points above each other (same x, y): the top view shows the higher one only.
    high = [0.3, -0.5, 0.2, 1.0, 0.0, 0.0]
    low = [0.3, -0.5, -0.6, 0.0, 0.0, 1.0]
    views = render_views(torch.tensor([[high, low]]), size)[0]  # (3, 10, S, S)

    def pixel(u, v):  # RVT-2's formulas, e.g. top: u = S/2 (x + 1), v = S/2 (1 - y)
        return int(size / 2 * (v + 1)), int(size / 2 * (u + 1))

    x, y, z = high[:3]
    row, col = pixel(x, -y)  # top: u = x, v = -y
    assert views[0, 3:6, row, col].tolist() == [1.0, 0.0, 0.0]  # red: the higher point is nearer
    assert views[0, 6, row, col] == pytest.approx((1 - z) - 1)  # depth channel: depth - 1
    assert int((views[0, 6] > -1).sum()) == 1  # one occupied pixel in the top view
    row_hi, col_hi = pixel(y, -z)  # front: u = y, v = -z
    row_lo, col_lo = pixel(y, -low[2])
    assert views[1, 3:6, row_hi, col_hi].tolist() == [1.0, 0.0, 0.0]
    assert views[1, 3:6, row_lo, col_lo].tolist() == [0.0, 0.0, 1.0]
    row, col = pixel(-x, -z)  # right: u = -x, v = -z
    assert views[2, 0:3, row, col].tolist() == pytest.approx(high[:3])  # xyz channels hold the point
    # Points outside the cube are not drawn.
    assert (render_views(torch.tensor([[[1.5, 0.0, 0.0, 1.0, 1.0, 1.0]]]), size)[0, :, 6] == -1).all()


def test_far_side_views_see_behind_the_cube_and_never_in_front_of_it():
    size = 32
    below = [0.2, -0.4, -1.8, 0.0, 1.0, 0.0]  # under the cube: behind the top view's far face
    above = [0.2, -0.4, 1.5, 1.0, 0.0, 0.0]  # over it: between the top camera and the cube
    cloud = torch.tensor([[below, above]])
    assert (render_views(cloud, size)[0, :, 6] == -1).all()  # neither is inside the cube
    views = render_views(cloud, size, far_side=True)[0]
    row, col = int(size / 2 * (0.4 + 1)), int(size / 2 * (0.2 + 1))  # top: u = x, v = -y
    assert views[0, 3:6, row, col].tolist() == [0.0, 1.0, 0.0]  # the top view sees the point below
    assert views[0, 6, row, col] == pytest.approx((1 + 1.8) - 1)  # at its true depth
    assert int((views[0, 6] > -1).sum()) == 1  # and not the one above, which would hide it
    assert (views[1:, 6] == -1).all()  # outside the front and right views' images (v = -z)


def test_decoder_inverts_the_projection_and_is_differentiable():
    size = 32
    position = torch.tensor([[0.1, -0.3, 0.2], [-0.77, 0.5, -0.9], [0.95, 0.9, 0.0]])
    logits = torch.log(target_heatmaps(position, size, 1.5).clamp_min(1e-30)).requires_grad_(True)
    soft, hard = decode_position(torch.log_softmax(logits.flatten(2), -1).reshape(logits.shape), 2, 1.0)
    voxel = 2.0 / size
    assert torch.allclose(soft, position, atol=0.25 * voxel)
    assert (hard - position).abs().max() <= 0.5 * voxel + 1e-6  # the argmax voxel's centre
    soft.sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0
    # Each world axis is seen by two views: u, v of the views name x, y, z twice.
    u, v, _ = view_coordinates(position)
    assert torch.allclose(u[:, 0], position[:, 0]) and torch.allclose(v[:, 1], -position[:, 2])


def test_zoomed_maps_show_a_whole_view_point_where_the_zoomed_views_render_it():
    # Stage 1's heatmaps seen through stage 2's zoom around c: a peak at the cube point p lands
    # where the zoomed views render p, (p - c) * zoom, in every view (within half a stage-1
    # pixel, the coarse map's own resolution, enlarged by the zoom).
    size, zoom = 32, 4.0
    point = torch.tensor([[0.31, -0.52, 0.18], [-0.6, 0.2, -0.4]])
    centre = point + torch.tensor([[0.05, -0.08, 0.03], [-0.1, 0.0, 0.12]])
    log_probs = torch.log(target_heatmaps(point, size, 3.0).clamp_min(1e-30))
    zoomed = zoom_maps(log_probs, centre, zoom)
    _, hard = decode_position(torch.log_softmax(zoomed.flatten(2), -1).reshape(zoomed.shape), 0, 1.0)
    assert (hard - (point - centre) * zoom).abs().max() <= zoom / size + 1.0 / size
    # Exactly, on a map linear in the image coordinates (bilinear sampling reproduces it): the
    # zoomed pixel at u2 reads the whole view at u_centre + u2 / zoom.
    lin = (torch.arange(size) + 0.5) * (2.0 / size) - 1.0
    linear = (2.0 * lin[None, :] - 3.0 * lin[:, None]).expand(2, 3, size, size)  # 2u - 3v
    u_c, v_c, _ = view_coordinates(centre)
    expected = 2.0 * (u_c[..., None, None] + lin[None, None, None, :] / zoom) - 3.0 * (
        v_c[..., None, None] + lin[None, None, :, None] / zoom
    )
    assert torch.allclose(zoom_maps(linear, centre, zoom), expected, atol=1e-5)


def test_a_stage_2_that_knows_nothing_keeps_stage_1s_point():
    # A free-space target leaves stage 2's zoomed views empty of clues: with its own heatmap
    # logits at zero, the decoded point is stage 1's, within stage 1's resolution (the prior's
    # peak is a stage-1 pixel's centre, the coarse point sub-pixel). Without the prior it would
    # be the uniform heatmaps' first voxel, a corner of the zoomed cube, 12 cm away.
    torch.manual_seed(0)
    config = RVTConfig(task=TASK, num_variations=1, descriptions=["push the red button"], point_cloud_points=64)
    policy = make_policy(config).eval()
    with torch.no_grad():
        policy.stage2.heatmap.weight.zero_()
        policy.stage2.heatmap.bias.zero_()
    cloud = torch.rand(2, 64, 6)
    cloud[..., :3] = policy.from_cube(cloud[..., :3] * 1.6 - 0.8)
    batch = {
        "point_cloud": cloud,
        "robot_state": torch.zeros(2, 21),
        "k": torch.zeros(2, dtype=torch.long),
        "variation": torch.zeros(2, dtype=torch.long),
    }
    batch["robot_state"][:, 20] = 1.0  # the hand's quaternion, xyzw
    with torch.no_grad():
        out = policy(batch)
    coarse = policy.from_cube(out.extras["centre"])
    stage1_voxel_m = 2.0 / config.image_size * float(policy.scene_half)
    assert (out.position - coarse).abs().max() <= 0.5 * stage1_voxel_m + stage1_voxel_m / config.zoom


def test_euler_angles_to_quaternion_follow_scipy():
    angles = np.random.default_rng(0).uniform(-np.pi, np.pi, (50, 3))
    expected = Rotation.from_euler("xyz", angles).as_quat()
    expected *= np.sign(expected[:, 3:4])
    assert np.allclose(euler_xyz_to_quat(torch.tensor(angles)).numpy(), expected, atol=1e-9)


def test_matrix_to_euler_angles_follow_scipy_away_from_gimbal_lock():
    angles = np.random.default_rng(1).uniform(-np.pi, np.pi, (50, 3))
    angles[:, 1] *= 0.45  # pitch within +-81 deg
    matrices = torch.tensor(Rotation.from_euler("xyz", angles).as_matrix())
    assert np.allclose(matrix_to_euler_xyz(matrices).numpy(), angles, atol=1e-9)


def test_instructions_hash_to_stable_words():
    assert instruction_words("Push the red button", 256) == instruction_words("push the  RED button", 256)
    assert len(set(instruction_words("push the red button", 4096))) == 8  # words and clause-tagged words


def test_instruction_words_keep_the_order_of_clauses():
    first, second = "push the red, then the cyan button", "push the cyan, then the red button"
    assert sorted(instruction_words(first, 4096)) != sorted(instruction_words(second, 4096))


@pytest.mark.parametrize("task", TASK_NAMES)
def test_no_two_tokens_of_a_tasks_instructions_nor_colour_names_share_a_bin(task):
    task_obj = make_task(task)
    texts = {task_obj.describe(v) for v in range(task_obj.num_variations)}
    tokens = sorted({t for text in texts for t in instruction_tokens(text)} | set(COLOUR_NAMES))
    assert len({token_bin(t, RVTConfig.vocabulary) for t in tokens}) == len(tokens)


def test_colour_channels_match_pixels_to_each_clauses_prototype():
    descriptions = ["push the red, then the cyan button"]
    policy = make_policy(RVTConfig(task=TASK, num_variations=1, descriptions=descriptions, point_cloud_points=8))
    with torch.no_grad():
        for word, rgb in (("red", (1.0, 0.0, 0.0)), ("cyan", (0.0, 1.0, 1.0))):
            policy.word_colour.weight[token_bin(word, policy.config.vocabulary)] = torch.tensor(rgb)
            policy.word_weight.weight[token_bin(word, policy.config.vocabulary)] = 10.0  # the clause's colour word
        views = torch.zeros(1, 3, 10, 4, 4)
        views[:, :, 6] = -1.0  # empty
        views[0, 0, 3:7, 0, 0] = torch.tensor([1.0, 0.0, 0.0, 0.0])  # a red point in the top view
        views[0, 0, 3:7, 0, 1] = torch.tensor([0.0, 1.0, 1.0, 0.0])  # a cyan one
        match = policy._with_colour_match(views, policy._colour_prototypes(torch.tensor([0])))[0, 0, 10:]
    assert match.shape == (3, 4, 4)
    assert match[0, 0, 0] > 0.99 and match[0, 0, 1] < 0.01  # clause 0: red
    assert match[1, 0, 1] > 0.99 and match[1, 0, 0] < 0.01  # clause 1: cyan
    assert match[2].abs().max() == 0.0 and match[:, 1:].abs().max() == 0.0  # no third clause; empty pixels


@pytest.fixture(scope="module")
def trained(cloud_dataset):
    frame = load_key_actions(cloud_dataset)
    info = read_info(cloud_dataset)["tasks"][TASK]
    config = BCConfig(policy="rvt", policy_settings=SETTINGS, max_epochs=30, patience=30, batch_size=16)
    policy_config = policy_config_for(TASK, info, config)
    rows = attach_clouds(frame[frame["task"] == TASK], cloud_dataset, policy_config)
    policy, record = train_policy(rows, policy_config, config)
    return frame, rows, policy, record


def test_rvt_learns_from_the_camera_cloud(trained):
    _, _, policy, record = trained
    history = record["history"]
    assert history["train_loss"][-1] < 0.8 * history["train_loss"][0]
    assert policy.point_cloud_points == 1024 and "task_state" not in policy.config.inputs


def test_hard_and_soft_decoding_agree_within_one_voxel(trained):
    _, rows, policy, _ = trained
    policy.eval()
    batch = policy_batch(expert_rows(rows), policy.config)
    with torch.no_grad():
        out = policy(batch)
        hard_position, hard_quaternion = policy.decode_hard(out)
    voxel_m = 2.0 / policy.config.image_size * float(policy.scene_half) / policy.config.zoom
    assert (out.position - hard_position).abs().max() <= voxel_m + 1e-6
    angle = 2 * torch.acos((out.quaternion * hard_quaternion).sum(-1).abs().clamp(max=1.0))
    assert torch.rad2deg(angle).max() <= 5.0 * np.sqrt(3) + 1e-3  # within one 5 deg bin per axis


def _prior_only(policy):
    """A copy whose rotation logits are the keep-angle prior alone, every gate at 1."""
    policy = copy.deepcopy(policy)
    nbins, last = policy.config.rotation_bins, policy.action_head[-1]
    with torch.no_grad():
        last.weight[: 3 * nbins] = 0.0
        last.bias[: 3 * nbins] = 0.0
        last.weight[-3:] = 0.0
        last.bias[-3:] = 1.0
        for layer in policy.rotation_chain.out:
            layer.weight.zero_()
            layer.bias.zero_()
    return policy


def test_the_keep_angle_prior_decodes_to_the_hands_orientation(trained):
    # With every rotation logit but the gated prior zeroed, the decoded rotation is the hand's
    # own: the prior's angles, the bins and the augmentation's yaw share one convention.
    _, rows, policy, _ = trained
    policy = _prior_only(policy).train()  # training mode: the cloud and the hand turned at random
    batch = policy_batch(expert_rows(rows), policy.config)
    hand = Rotation.from_euler("xyz", np.random.default_rng(2).uniform(-1.2, 1.2, (len(rows), 3)))
    batch["robot_state"][:, 17:21] = torch.tensor(hand.as_quat(), dtype=torch.float32)
    with torch.no_grad():
        out = policy(batch)
    dot = (out.quaternion * torch.tensor(hand.as_quat(), dtype=torch.float32)).sum(-1).abs().clamp(max=1.0)
    assert torch.rad2deg(2 * torch.acos(dot)).max() < 5.0


def test_the_keep_angle_prior_leaves_x_and_z_alone_at_the_bins_gimbal_lock(trained):
    # A hand whose bins' frame (the hand times C) is at pitch 90 deg splits its x and z angles
    # arbitrarily: the prior must not pull either axis there, while it still pulls the pitch.
    _, rows, policy, _ = trained
    policy = _prior_only(policy).eval()
    batch = policy_batch(expert_rows(rows), policy.config)
    offset = Rotation.from_quat(policy.rotation_offset.numpy())
    locked = Rotation.from_euler("xyz", [[0.7, np.pi / 2, -0.4]] * len(rows)) * offset.inv()
    batch["robot_state"][:, 17:21] = torch.tensor(locked.as_quat(), dtype=torch.float32)
    with torch.no_grad():
        logits = policy(batch).extras["rotation_logits"]
    spread = logits.amax(-1) - logits.amin(-1)  # (B, 3): 0 where an axis has no prior
    assert spread[:, [0, 2]].max() < 1e-3 * policy.config.keep_angle_kappa
    assert spread[:, 1].min() > policy.config.keep_angle_kappa


def test_the_rotation_chain_conditions_on_the_experts_bins_in_training_only(trained):
    # Teacher forcing: in training the later axes' logits are scored given the expert's earlier
    # bins; in evaluation (rollouts, validation) the expert's action must not reach the decoding.
    _, rows, policy, _ = trained
    policy = copy.deepcopy(policy)
    batch = policy_batch(expert_rows(rows), policy.config)
    turned = {**batch, "action": batch["action"].clone()}
    other = Rotation.from_euler("xyz", [[2.0, 1.0, -2.5]]).as_quat()
    turned["action"][:, 3:7] = torch.tensor(other, dtype=torch.float32)
    with torch.no_grad():
        policy.eval()
        eval_logits = [policy(b).extras["rotation_logits"] for b in (batch, turned)]
        policy.train()
        train_logits = []
        for b in (batch, turned):
            torch.manual_seed(1)  # the same augmentation for both
            train_logits.append(policy(b).extras["rotation_logits"])
    assert torch.equal(eval_logits[0], eval_logits[1])
    assert torch.equal(train_logits[0][:, 0], train_logits[1][:, 0])  # x is scored before any bin is given
    assert not torch.allclose(train_logits[0][:, 1:], train_logits[1][:, 1:])


@pytest.mark.parametrize("detached", [False, True])
def test_the_heads_losses_reach_the_heatmaps_only_when_not_detached(trained, detached):
    """head_pool_detached: the rotation loss moves stage 2's heatmap layer only through the
    pooling, which the option cuts; the decoded position stays differentiable."""
    _, rows, policy, _ = trained
    policy = copy.deepcopy(policy).train()
    policy.config.head_pool_detached = detached
    batch = policy_batch(expert_rows(rows).iloc[:8], policy.config)
    output = policy(batch)
    n = policy.config.rotation_bins
    rotation = torch.nn.functional.cross_entropy(
        output.extras["rotation_logits"].reshape(-1, n), output.extras["rotation_bins"].reshape(-1)
    )
    weight = policy.stage2.heatmap.weight
    (from_rotation,) = torch.autograd.grad(rotation, weight, retain_graph=True, allow_unused=True)
    (from_position,) = torch.autograd.grad(output.position.sum(), weight)
    reaches = from_rotation is not None and from_rotation.abs().max().item() > 0.0
    assert reaches != detached
    assert from_position.abs().max().item() > 0.0


def test_energy_gradient_reaches_the_pixels_network(trained):
    frame, rows, policy, _ = trained
    predictor = train_predictor(
        task_rows(frame, TASK), PredictorConfig(max_epochs=200, patience=200, filtered=False), [TASK]
    ).model
    predictor.freeze()
    batch = policy_batch(expert_rows(rows), policy.config)
    policy.eval()
    policy.zero_grad()
    loss = energy_loss(predictor, policy(batch), batch)
    loss.backward()
    # The first convolution reads the rendered pixels: the energy gradient gets there, in both stages.
    for stage in (policy.stage1, policy.stage2):
        assert stage.enc0.net[0].weight.grad.abs().sum() > 0
    # One small step down the whole gradient lowers the predicted work of the decoded actions
    # (norm 1e-5 over all parameters: a step of 1e-4 can already move a stage-1 argmax voxel,
    # which re-centres stage 2, a jump the gradient does not see).
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    norm = torch.sqrt(sum((g * g).sum() for g in grads))
    with torch.no_grad():
        for p in policy.parameters():
            if p.grad is not None:
                p -= 1e-5 * p.grad / norm
        assert float(energy_loss(predictor, policy(batch), batch)) < float(loss)


def test_lambda_zero_is_plain_imitation_for_the_visual_policy(trained):
    frame, rows, policy, _ = trained
    predictor = train_predictor(
        task_rows(frame, TASK), PredictorConfig(max_epochs=20, patience=20, filtered=False), [TASK]
    ).model
    config = FinetuneConfig(lam=0.0, max_epochs=2, patience=2)
    with_predictor, _ = finetune_policy(policy, predictor, rows, config)
    without, _ = finetune_policy(policy, None, rows, config)
    for a, b in zip(with_predictor.state_dict().values(), without.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_clouds_round_trip_and_are_stored_at_every_expert_keyframe(cloud_dataset):
    from eril.data.dataset import load_clouds
    from eril.sim.point_cloud import decode_cloud, encode_cloud

    clouds = load_clouds(cloud_dataset)
    frame = load_key_actions(cloud_dataset)
    expert = expert_rows(frame)
    assert set(zip(clouds["episode"], clouds["k"], strict=True)) == set(
        zip(expert["episode"], expert["k"], strict=True)
    )
    cloud = decode_cloud(clouds["points"].iloc[0])
    assert cloud.shape == (1024, 6) and np.isfinite(cloud).all()
    assert (cloud[:, 3:] >= 0).all() and (cloud[:, 3:] <= 1).all()
    assert np.array_equal(decode_cloud(encode_cloud(cloud)), cloud)  # float16 / uint8 values survive exactly


def test_environment_fuses_the_same_kind_of_cloud():
    from eril.tasks.env import EnvUsageError, TaskEnv

    env = TaskEnv(TASK, point_cloud=512)
    obs, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    env.close()
    assert obs["point_cloud"].shape == (512, 6) and obs["point_cloud"].dtype == np.float32
    assert np.array_equal(obs["point_cloud"], again["point_cloud"])  # deterministic fusion
    assert obs["point_cloud"][:, 2].min() >= 0.6  # cropped to the scene bounds
    with pytest.raises(EnvUsageError, match="point_cloud"):
        TaskEnv(TASK, point_cloud=-1)


def test_a_dataset_without_clouds_is_refused_with_the_command_that_makes_one(filtered_dataset):
    from eril.errors import ErilError

    frame = load_key_actions(filtered_dataset)
    info = read_info(filtered_dataset)["tasks"][TASK]
    config = policy_config_for(TASK, info, BCConfig(policy="rvt"))
    with pytest.raises(ErilError, match="--point-cloud 4096"):
        attach_clouds(frame, filtered_dataset, config)


def test_a_cloud_of_another_size_is_refused(cloud_dataset):
    from eril.errors import ErilError

    frame = load_key_actions(cloud_dataset)
    info = read_info(cloud_dataset)["tasks"][TASK]
    config = policy_config_for(TASK, info, BCConfig(policy="rvt", policy_settings={"point_cloud_points": 2048}))
    with pytest.raises(ErilError, match="holds clouds of \\[1024\\] points"):
        attach_clouds(frame, cloud_dataset, config)


def test_one_multitask_model_is_saved_as_a_checkpoint_per_task(cloud_dataset, tmp_path):
    from eril.policy.checkpoint import load_policy
    from eril.policy.multitask import TASK_BUFFERS, train_multitask_policies

    tasks = ["push_buttons", "reach_and_drag"]
    frame = load_key_actions(cloud_dataset)
    info = read_info(cloud_dataset)
    config = BCConfig(policy="rvt", policy_settings=SETTINGS, max_epochs=2, patience=2, batch_size=16)
    train_multitask_policies(frame, info, tasks, tmp_path, config, dataset=cloud_dataset)
    push, push_meta = load_policy(tmp_path / "push_buttons", task="push_buttons")
    reach, _ = load_policy(tmp_path / "reach_and_drag", task="reach_and_drag")
    assert push_meta["multitask"] == tasks
    shared = [k for k in push.state_dict() if k not in TASK_BUFFERS]
    assert all(torch.equal(push.state_dict()[k], reach.state_dict()[k]) for k in shared)
    assert (
        reach.config.descriptions
        == policy_config_for("reach_and_drag", info["tasks"]["reach_and_drag"], config).descriptions
    )
    assert reach.instruction_bag.shape[0] == reach.config.num_variations
    # each copy knows its own task's demonstration length
    reach_rows = expert_rows(frame[frame["task"] == "reach_and_drag"])
    assert int(reach.demo_length.max()) == int(reach_rows["k"].max()) + 1
    before = (tmp_path / "push_buttons" / "model.safetensors").stat().st_mtime_ns
    train_multitask_policies(frame, info, tasks, tmp_path, config, dataset=cloud_dataset)  # resumes: nothing to do
    assert (tmp_path / "push_buttons" / "model.safetensors").stat().st_mtime_ns == before


def test_clouds_of_an_older_layout_are_refused(cloud_dataset, tmp_path):
    """A dataset whose clouds kept other points than rollouts fuse (collected before the table
    plane was capped) would train a policy on other inputs than it sees: refused."""
    import json
    import shutil

    from eril.errors import ErilError

    old = tmp_path / "old"
    shutil.copytree(cloud_dataset, old)
    info_path = old / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    assert info["collection"]["cloud_layout"] == 2
    del info["collection"]["cloud_layout"]
    info_path.write_text(json.dumps(info))
    frame = load_key_actions(old)
    config = policy_config_for(TASK, read_info(old)["tasks"][TASK], BCConfig(policy="rvt"))
    with pytest.raises(ErilError, match="clouds of layout 1.*collect again"):
        attach_clouds(frame, old, config)


def test_a_checkpoint_saved_before_the_bins_frame_offset_loads_in_rvts_frame(trained, tmp_path):
    # Checkpoints saved before `rotation_frame_x` existed were trained on bins of the hand's own
    # Euler angles: they must load so, and a training asked for with today's default must not
    # take them for its own.
    from eril.errors import ResumeError
    from eril.policy.checkpoint import load_policy, save_policy
    from eril.policy.train import added_policy_settings
    from eril.resume import check_or_retrain

    _, _, policy, _ = trained
    save_policy(policy, tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    expected = {"policy": json.loads(json.dumps(policy.config.to_dict()))}
    del meta["policy"]["rotation_frame_x"]
    del meta["policy"]["stage2_far_side"]
    (tmp_path / "config.json").write_text(json.dumps(meta))
    old, _ = load_policy(tmp_path)
    assert old.config.rotation_frame_x == [1.0, 0.0, 0.0]
    assert old.config.stage2_far_side is False
    assert torch.equal(old.rotation_offset, torch.tensor([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ResumeError, match="rotation_frame_x"):
        check_or_retrain(tmp_path, expected, added=added_policy_settings(policy.config))


def test_recovery_rows_bring_the_cloud_of_their_own_state_into_multitask_training(tmp_path):
    """Collected with --point-cloud, a recovery row holds the cloud fused in the state a perturbed
    execution reached (not its demo row's), and the visual policy imitates it through --recovery."""
    from eril.data.collect import CollectConfig, collect
    from eril.data.dataset import load_clouds, load_recovery
    from eril.policy.multitask import joint_rows, train_multitask_policies
    from eril.sim.point_cloud import decode_cloud

    out = tmp_path / "rec"
    collect(
        CollectConfig(tasks=[TASK], demos=3, out=str(out), seed=4, point_cloud=256, counterfactuals=1, recovery=True),
        command="test",
    )
    recovery = load_recovery(out, [TASK])
    assert len(recovery) > 0 and (recovery["n_points"] == 256).all()
    demo = load_clouds(out, [TASK]).set_index(["episode", "k"])["points"]
    for _, row in recovery.iterrows():
        mine, theirs = decode_cloud(row["points"]), decode_cloud(demo[(row["episode"], row["k"])])
        assert mine.shape == (256, 6) and not np.array_equal(mine, theirs)  # another state, another cloud

    frame = load_key_actions(out)
    info = read_info(out)
    config = BCConfig(policy="rvt", policy_settings={"point_cloud_points": 256}, max_epochs=1, patience=1,
                      batch_size=16, recovery=True, recovery_fraction=0.5)  # fmt: skip
    task_config = policy_config_for(TASK, info["tasks"][TASK], config)
    plain, _ = joint_rows(frame, {TASK: task_config}, out)
    both, _ = joint_rows(frame, {TASK: task_config}, out, recovery=True)
    assert len(both) == len(plain) + len(recovery)
    assert list(both[CLOUD_COLUMN].iloc[len(plain) :]) == list(recovery["points"])
    assert list(both["recovery"]) == [False] * len(plain) + [True] * len(recovery)  # what recovery_fraction draws
    record = train_multitask_policies(frame, info, [TASK], tmp_path / "policy", config, dataset=out)[TASK]
    assert len(record["history"]["val_loss"]) == 1
    # A cloud-less dataset's recovery rows cannot feed a visual policy: refused, saying how to collect.
    bare = tmp_path / "bare"
    collect(CollectConfig(tasks=[TASK], demos=2, out=str(bare), seed=4, counterfactuals=1, recovery=True), command="t")
    assert load_recovery(bare, [TASK])["points"].isna().all()
    from eril.errors import ErilError

    with pytest.raises(ErilError, match="do not all hold a point cloud.*--point-cloud N"):
        with_recovery(plain, bare, TASK)
