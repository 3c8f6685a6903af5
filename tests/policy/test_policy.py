import copy
import dataclasses
import itertools

import numpy as np
import pytest
import torch

from eril.cli import main
from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.errors import ErilError
from eril.policy import DEFAULT_POLICY, registered_policies
from eril.policy.base import PolicyConfigError
from eril.policy.checkpoint import PolicyCheckpointError, load_policy, save_policy
from eril.policy.data import attach_clouds, policy_batch
from eril.policy.factory import UnknownPolicyError, make_config, make_policy, policy_names
from eril.policy.object_frame.modeling_object_frame import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from eril.policy.train import BCConfig, policy_config_for, train_policy

TASK = "push_buttons"


@pytest.fixture(scope="module")
def rows(filtered_dataset):
    frame = load_key_actions(filtered_dataset)
    return frame[frame["task"] == TASK]


@pytest.fixture(scope="module")
def task_info(filtered_dataset):
    return read_info(filtered_dataset)["tasks"][TASK]


@pytest.fixture(scope="module")
def trained(rows, task_info):
    config = BCConfig(max_epochs=400, patience=400, batch_size=16)
    return train_policy(rows, policy_config_for(TASK, task_info, config), config)


def test_registry_finds_every_policy_folder_and_the_default_comes_first():
    assert registered_policies() == policy_names()
    assert registered_policies()[0] == DEFAULT_POLICY
    assert {"state_mlp", "object_frame"} <= set(registered_policies())
    with pytest.raises(UnknownPolicyError, match="registered policies"):
        make_config("nope")


@pytest.mark.parametrize("name", registered_policies())
def test_factory_round_trips_every_registered_policy(name, rows, task_info, cloud_dataset, tmp_path):
    config = BCConfig(policy=name, max_epochs=2, patience=2)
    policy_config = policy_config_for(TASK, task_info, config)
    if policy_config.point_cloud_points:  # a visual policy: the dataset with camera clouds
        config = BCConfig(policy=name, max_epochs=2, patience=2, policy_settings={"point_cloud_points": 1024})
        task_info = read_info(cloud_dataset)["tasks"][TASK]
        policy_config = policy_config_for(TASK, task_info, config)
        frame = load_key_actions(cloud_dataset)
        rows = attach_clouds(frame[frame["task"] == TASK], cloud_dataset, policy_config)
    assert policy_config.type == name and policy_config.task == TASK
    policy, _ = train_policy(rows, policy_config, config)
    save_policy(policy, tmp_path / name)
    loaded, meta = load_policy(tmp_path / name, task=TASK)
    assert meta["policy_type"] == name and meta["task"] == TASK
    assert meta["task_state_dim"] == len(task_info["task_state_names"])
    assert type(loaded) is type(policy) and dataclasses.asdict(loaded.config) == dataclasses.asdict(policy.config)
    batch = policy_batch(rows, policy_config)
    with torch.no_grad():
        assert torch.equal(policy(batch).position, loaded(batch).position)
    with pytest.raises(PolicyCheckpointError, match="not 'open_drawer'"):
        load_policy(tmp_path / name, task="open_drawer")


def test_behaviour_cloning_learns_object_relative_targets(trained):
    policy, record = trained
    history = record["history"]
    assert history["train_loss"][-1] < 0.1 * history["train_loss"][0]
    assert set(record["train_episodes"]).isdisjoint(record["val_episodes"])
    # push_buttons' targets are fixed offsets above a button: held-out scenes within 1 cm
    assert record["val_parts"]["position_error_m"] < 0.01
    # and the frame chosen for "above / press button i" is button i
    frames = policy.active_frame_names
    assert "world" not in frames  # pruned: no button target is a fixed world point
    assert frames[int(policy.frame_predictions(_batch_at_k(policy, record, 0))["score"].argmax(-1)[0])] == "button0"


def _batch_at_k(policy, record, k):
    b = {
        "robot_state": torch.zeros(1, 21),
        "task_state": torch.zeros(1, policy.config.task_state_dim),
        "variation": torch.tensor([0]),
        "k": torch.tensor([k]),
    }
    b["robot_state"][0, 20] = 1.0
    b["task_state"][0, 3] = 1.0
    return b


def test_outputs_are_valid_and_differentiable(trained, rows):
    policy, _ = trained
    batch = policy_batch(rows.iloc[:16], policy.config)
    out = policy(batch)
    assert torch.allclose(out.quaternion.norm(dim=-1), torch.ones(16), atol=1e-5)
    action = out.as_action()
    assert action.shape == (16, 9) and action.requires_grad
    action.sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.parameters())
    assert set(np.unique(out.hard_action()[:, 7:9])) <= {0.0, 1.0}


def test_prepared_batches_and_the_split_context_layer_compute_the_same_policy(trained, rows):
    """The cached frame inputs (prepare_batch) survive indexing and pruning, and the context's
    share of a first layer equals that layer on the concatenated one-hot inputs."""
    from torch.nn import functional as F

    from eril.policy.data import index_batch
    from eril.policy.object_frame.modeling_object_frame import FRAME_CACHE

    policy, _ = trained
    policy.eval()
    batch = policy_batch(rows.iloc[:40], policy.config)
    prepared = policy.prepare_batch(batch)
    assert set(FRAME_CACHE) <= set(prepared) and all(prepared[n].shape[0] == 40 for n in FRAME_CACHE)
    idx = torch.arange(40).flip(0)[:25]
    with torch.no_grad():
        plain, cached = policy(index_batch(batch, idx)), policy(index_batch(prepared, idx))
        assert torch.allclose(plain.as_action(), cached.as_action(), atol=1e-6)
        # Against the layers applied to the concatenated inputs, as an nn.Sequential would.
        active = policy.frame_active.nonzero().squeeze(-1)
        origins, rot = (t[:, active] for t in policy._frames(batch))
        b, n_active = origins.shape[:2]
        k = F.one_hot(batch["k"].long().clamp(0, policy.config.max_key_actions - 1), policy.config.max_key_actions)
        words = policy._variation_features(batch["variation"].long())
        context = torch.cat(
            [
                policy.frame_eye[active].expand(b, n_active, -1),
                k[:, None].float().expand(b, n_active, -1),
                words[:, None].expand(b, n_active, -1),
            ],
            dim=-1,
        )
        inputs = torch.cat([policy._scene(batch, origins, rot), context], dim=-1)
        frames = policy.frame_predictions(batch)
        assert torch.allclose(frames["features"], policy.trunk(inputs), atol=1e-5)
        assert torch.allclose(frames["score"], policy.score_net(context)[..., 0], atol=1e-5)
        # A pruned frame drops out of the cached batch as out of the computed one.
        pruned = copy.deepcopy(policy)
        pruned.frame_active[int(active[-1])] = False
        assert torch.allclose(pruned(batch).as_action(), pruned(prepared).as_action(), atol=1e-6)


def test_prediction_moves_with_the_scene(trained, rows):
    """Translating and yawing the whole scene moves the predicted target with it."""
    policy, _ = trained
    batch = policy_batch(rows.iloc[:8], policy.config)
    with torch.no_grad():
        before = policy(batch).position
        shifted = {k: v.clone() for k, v in batch.items()}
        offset = torch.tensor([0.03, -0.02, 0.0])
        shifted["robot_state"][:, 14:17] += offset
        names = policy.config.task_state_names
        for i, n in enumerate(names):
            for axis, c in enumerate("xyz"):
                if n.endswith(f".{c}"):
                    shifted["task_state"][:, i] += offset[axis]
        after = policy(shifted).position
    # the arm angles did not move, so the residual may differ slightly; the frames carry the shift
    assert torch.allclose(after - before, offset.expand_as(before), atol=0.01)


def test_quaternion_matrix_round_trip():
    q = torch.nn.functional.normalize(torch.randn(100, 4), dim=-1)
    back = matrix_to_quat_xyzw(quat_xyzw_to_matrix(q))
    assert torch.allclose((back * q).sum(-1).abs(), torch.ones(100), atol=1e-5)


def test_policy_holds_still_past_the_demonstration(trained, rows):
    policy, _ = trained
    row = rows.iloc[0]
    variation = int(row["variation"])
    length = int(policy.demo_length[variation])
    assert length == int(rows[rows["variation"] == variation]["k"].max()) + 1
    obs = {
        "robot_state": np.asarray(row["observation.state"]),
        "task_state": np.asarray(row["observation.task_state"]),
        "gripper_open": np.array([1.0]),
    }
    hold = policy.select_action(obs, variation, length)
    assert np.allclose(hold[:7], obs["robot_state"][14:21])
    act = policy.select_action(obs, variation, 0)
    assert np.linalg.norm(act[:3] - np.asarray(row["action"])[:3]) < 0.02


def test_non_finite_and_corrupt_checkpoints_are_refused(trained, tmp_path):
    policy, _ = trained
    save_policy(policy, tmp_path / "p")
    from safetensors.torch import load_file, save_file

    state = load_file(tmp_path / "p" / "model.safetensors")
    name = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
    state[name][0] = float("nan")
    save_file(state, tmp_path / "p" / "model.safetensors")
    with pytest.raises(PolicyCheckpointError, match="non-finite"):
        load_policy(tmp_path / "p")
    (tmp_path / "p" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(PolicyCheckpointError, match="truncated or corrupt"):
        load_policy(tmp_path / "p")
    (tmp_path / "p" / "config.json").write_text("{not json")
    with pytest.raises(PolicyCheckpointError, match="not valid JSON"):
        load_policy(tmp_path / "p")
    with pytest.raises(PolicyCheckpointError, match="not a policy checkpoint"):
        load_policy(tmp_path / "missing")


def test_make_policy_from_a_config(task_info):
    config = make_config("state_mlp", task=TASK, num_variations=50, task_state_names=task_info["task_state_names"])
    policy = make_policy(config)
    assert policy.cameras == () and policy.config.task == TASK


def test_train_policy_cli_lists_and_picks_policies(filtered_dataset, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train-policy", "--help"])
    help_text = capsys.readouterr().out
    assert all(name in help_text for name in registered_policies())
    out = tmp_path / "pol"
    args = ["train-policy", str(filtered_dataset), "--out", str(out), "--max-epochs", "5", "--policy", "state_mlp"]
    assert main([*args, "--policy-set", "hidden=32"]) == 0
    _, config = load_policy(out / TASK, task=TASK)
    assert config["policy_type"] == "state_mlp" and config["policy"]["hidden"] == 32
    assert config["bc_config"]["policy_settings"] == {"hidden": 32}
    assert "Push Buttons" in capsys.readouterr().out
    # An unknown setting is refused with the known ones listed; a pair without "=" too.
    assert main([*args, "--policy-set", "hiden=32", "--overwrite"]) != 0
    assert "has no settings ['hiden']" in capsys.readouterr().err
    assert main([*args, "--policy-set", "hidden"]) != 0
    assert "KEY=VALUE" in capsys.readouterr().err


def test_learning_rate_schedules():
    from eril.errors import ErilError
    from eril.policy.train import lr_factor

    constant = BCConfig(max_epochs=11)
    assert [lr_factor(constant, e) for e in (0, 5, 10)] == [1.0, 1.0, 1.0]
    cosine = BCConfig(max_epochs=11, lr_schedule="cosine", min_lr_fraction=0.01)
    assert lr_factor(cosine, 0) == pytest.approx(1.0)
    assert lr_factor(cosine, 5) == pytest.approx(0.505)
    assert lr_factor(cosine, 10) == pytest.approx(0.01)
    with pytest.raises(ErilError, match="lr_schedule"):
        BCConfig(lr_schedule="step")
    # Over the time budget: by elapsed seconds, whatever the epoch.
    budget = BCConfig(max_minutes=10.0, lr_schedule="budget_cosine", min_lr_fraction=0.01)
    assert lr_factor(budget, 7, elapsed_s=0.0) == pytest.approx(1.0)
    assert lr_factor(budget, 0, elapsed_s=300.0) == pytest.approx(0.505)
    assert lr_factor(budget, 3, elapsed_s=900.0) == pytest.approx(0.01)


@pytest.mark.parametrize("schedule", ["cosine", "budget_cosine"])
def test_each_epoch_steps_at_its_scheduled_rate(rows, task_info, monkeypatch, schedule):
    """The optimiser steps every epoch at config.lr * lr_factor(epoch, time spent before it):
    by epoch for cosine, by the time budget for budget_cosine (which refuses to run without one)."""
    from eril.policy import train as train_module

    clock = iter(range(0, 100_000, 30))  # every perf_counter call: 30 s later
    monkeypatch.setattr(train_module.time, "perf_counter", lambda: float(next(clock)))
    used = []

    class RecordingAdamW(torch.optim.AdamW):
        def step(self, closure=None):
            used.append(self.param_groups[0]["lr"])
            return super().step(closure)

    monkeypatch.setattr(train_module.torch.optim, "AdamW", RecordingAdamW)
    config = BCConfig(max_epochs=4, patience=10, max_minutes=30.0, lr_schedule=schedule, batch_size=10_000)
    policy_config = policy_config_for(TASK, task_info, config)
    _, record = train_module.train_policy(rows, policy_config, config)
    assert len(used) == 4  # one step an epoch (one batch)
    starts = [0.0, *record["history"]["elapsed_s"][:-1]]
    expected = [config.lr * train_module.lr_factor(config, e, t) for e, t in enumerate(starts)]
    assert used == pytest.approx(expected)
    assert all(a > b for a, b in itertools.pairwise(used))  # it decays, by either clock
    if schedule == "budget_cosine":
        by_epoch = dataclasses.replace(config, lr_schedule="cosine")  # what budget_cosine must not be
        assert used[1] != pytest.approx(config.lr * train_module.lr_factor(by_epoch, 1))
        with pytest.raises(ErilError, match="max_minutes"):
            train_module.train_policy(rows, policy_config, BCConfig(max_epochs=1, lr_schedule="budget_cosine"))


def test_position_and_rotation_come_from_their_own_frames(trained, rows):
    policy, _ = trained
    batch = policy_batch(rows.iloc[:16], policy.config)
    with torch.no_grad():
        out = policy(batch)
    frames, pick = out.extras["frames"], torch.arange(16)
    best, best_rotation = out.extras["best"], out.extras["best_rotation"]
    assert torch.equal(best, frames["score"].argmax(-1))
    assert torch.equal(best_rotation, frames["rotation_score"].argmax(-1))
    assert torch.equal(out.position, frames["position"][pick, best])
    assert torch.allclose(quat_xyzw_to_matrix(out.quaternion), frames["rotation"][pick, best_rotation], atol=1e-5)


def test_restarts_keep_the_lowest_validation_loss(rows, task_info, tmp_path):
    from eril.policy.run import train_task_policy

    config = BCConfig(max_epochs=3, patience=3)
    record = train_task_policy(rows, task_info, TASK, tmp_path / "p", config, restarts=2)
    assert len(record["restart_selection_losses"]) == 2
    assert record["val_parts"]["chosen"] == min(record["restart_selection_losses"])
    assert record["config"]["seed"] in (0, 1000)
    # resumed with the same restarts; a checkpoint from before restarts existed resumes at 1
    assert train_task_policy(rows, task_info, TASK, tmp_path / "p", config, restarts=2) == record
    single = train_task_policy(rows, task_info, TASK, tmp_path / "q", config)
    assert "restart_selection_losses" not in single


def test_snapshots_keep_the_best_policy_so_far_after_each_epoch_count(rows, task_info):
    config = BCConfig(policy="state_mlp", max_epochs=6, patience=6, snapshot_epochs=[1, 100])
    taken = []
    policy, record = train_policy(
        rows, policy_config_for(TASK, task_info, config), config, lambda m, p, r: taken.append((m, p, r))
    )
    assert [e for e, _, _ in taken] == [1, 100]
    early, late = taken[0][2], taken[1][2]
    assert early["epochs"] == 1 and late["epochs"] == 6  # the first after epoch 1; the never-reached one at the end
    batch = policy_batch(rows, policy.config)
    with torch.no_grad():  # the snapshot past the end of training is the final (best) policy
        assert torch.equal(taken[1][1](batch).position, policy(batch).position)


def test_restarts_chosen_by_closed_loop_success_on_validation_scenes(rows, task_info, filtered_dataset, tmp_path):
    from eril.evaluate.rollout import eval_seed
    from eril.policy.run import train_task_policy
    from eril.policy.selection import VALIDATION_SEED_OFFSET

    frame = load_key_actions(filtered_dataset)
    config = BCConfig(max_epochs=40, patience=40, batch_size=16)
    record = train_task_policy(frame, task_info, TASK, tmp_path / TASK, config, restarts=2, select_episodes=3)
    success = record["restart_validation_success"]
    losses, chosen = record["restart_selection_losses"], record["chosen_restart"]
    assert len(success) == 2 and success[chosen] == max(success)
    if success[0] == success[1]:  # a tie goes to the lower validation loss
        assert losses[chosen] == min(losses)
    # validation scenes are not the evaluation scenes of any repeat
    assert eval_seed(VALIDATION_SEED_OFFSET, TASK, 0) != eval_seed(0, TASK, 0)
    with pytest.raises(ErilError, match="--restarts 2"):
        train_task_policy(frame, task_info, TASK, tmp_path / "x", config, select_episodes=3)


def test_select_keeps_the_candidate_that_solves_more_validation_scenes(trained, rows, task_info, tmp_path):
    import json

    from eril.policy.selection import select_policies

    good, _ = trained
    config = BCConfig(max_epochs=1, patience=1)
    poor, _ = train_policy(rows, policy_config_for(TASK, task_info, config), config)
    save_policy(poor, tmp_path / "a" / TASK)
    save_policy(good, tmp_path / "b" / TASK)
    table = select_policies([tmp_path / "a", tmp_path / "b"], [TASK], 3, tmp_path / "sel")
    record = json.loads((tmp_path / "sel" / "selection.json").read_text())
    success = record["validation_success"][TASK]
    # The one that solves more validation scenes is kept, ties going to the earlier candidate (the
    # 1-epoch policy never beats the trained one; on 3 scenes both may solve none).
    chosen = max(range(2), key=lambda i: (success[i], -i))
    assert success[1] >= success[0] and record["chosen"][TASK] == chosen and "Push Buttons" in table
    assert (tmp_path / "sel" / TASK / "model.safetensors").read_bytes() == (
        tmp_path / "ab"[chosen] / TASK / "model.safetensors"
    ).read_bytes()
    # the validation scenes are not the evaluation scenes
    from eril.evaluate.rollout import evaluate

    scenes = {r["seed"] for r in evaluate(tmp_path / "b", [TASK], 3)["per_episode"]}
    validation = json.loads((tmp_path / "sel" / "validation" / "candidate_1" / "eval_info.json").read_text())
    assert not scenes & {r["seed"] for r in validation["per_episode"]}


def test_radial_frames_turn_a_round_body_to_its_bearing_from_the_robot_base():
    from eril.data.schema import STATE_DIM
    from eril.policy.object_frame.modeling_object_frame import ROBOT_BASE_XY, quat_wxyz_yaw

    names = [f"lid.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    config = make_config(
        "object_frame", task="t", num_variations=1, task_state_names=names, symmetries={"lid": 0.0}, radial_frames=True
    )
    policy = make_policy(config)
    assert "lid@radial-yaw(mod 0 deg)" in policy.frame_names
    assert "lid@radial-yaw(mod 0 deg)" not in make_policy(dataclasses.replace(config, radial_frames=False)).frame_names
    # Two lids, each turned by a yaw of its own, which a round body's frame must ignore.
    lid = torch.tensor([[0.3, 0.4, 0.8, np.cos(0.35), 0, 0, np.sin(0.35)], [-0.1, -0.2, 0.8, 0, 0, 0, 1.0]]).float()
    robot = torch.zeros(2, STATE_DIM)
    robot[:, 17:21] = torch.tensor([0.0, 0.0, 0.0, 1.0])  # TCP quaternion (xyzw)
    origins, rotations = policy._frames({"robot_state": robot, "task_state": lid})
    f = policy.frame_names.index("lid@radial-yaw(mod 0 deg)")
    assert torch.allclose(origins[:, f], lid[:, 0:3])
    yaw = torch.atan2(rotations[:, f, 1, 0], rotations[:, f, 0, 0])
    bearing = torch.atan2(lid[:, 1] - ROBOT_BASE_XY[1], lid[:, 0] - ROBOT_BASE_XY[0])
    assert torch.allclose(yaw, bearing, atol=1e-6)
    assert quat_wxyz_yaw(lid[:, 3:7]).abs().max() > 0.5  # the bodies' own yaws differ from it


def test_a_killed_training_resumes_from_its_last_epoch_to_the_same_weights(rows, task_info, tmp_path, monkeypatch):
    from eril.policy import train as train_module
    from eril.policy.object_frame.modeling_object_frame import ObjectFramePolicy

    # A decaying rate: the resumed epochs must step at the rates the uninterrupted run used.
    config = BCConfig(max_epochs=4, patience=4, batch_size=16, lr_schedule="cosine")
    policy_config = policy_config_for(TASK, task_info, config)
    reference, reference_record = train_policy(rows, policy_config, config)

    monkeypatch.setattr(train_module, "STATE_SAVE_EVERY_S", 0.0)  # save after every epoch
    original = ObjectFramePolicy.on_epoch_end

    def killed_at_epoch_2(self, epoch, train):
        if epoch == 2:
            raise KeyboardInterrupt("killed")
        return original(self, epoch, train)

    state = tmp_path / "not_yet" / "train_state.pt"  # its directory is made when the state is saved
    monkeypatch.setattr(ObjectFramePolicy, "on_epoch_end", killed_at_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train_policy(rows, policy_config, config, state_path=state)
    assert state.exists()
    monkeypatch.setattr(ObjectFramePolicy, "on_epoch_end", original)
    resumed, record = train_policy(rows, policy_config, config, state_path=state)
    assert record["history"]["val_loss"] == reference_record["history"]["val_loss"]
    assert record["best_epoch"] == reference_record["best_epoch"]
    for name, value in reference.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[name]), name
    # a state made with other settings is not resumed: training starts again
    other = dataclasses.replace(config, lr=5e-4)
    _, fresh = train_policy(rows, policy_config_for(TASK, task_info, other), other, state_path=state)
    assert len(fresh["history"]["val_loss"]) == 4


def test_a_corrupt_training_state_is_ignored_and_training_starts_again(rows, task_info, tmp_path, capsys):
    config = BCConfig(max_epochs=2, patience=2, batch_size=16)
    state = tmp_path / "train_state.pt"
    state.write_bytes(b"not a torch file")
    _, record = train_policy(rows, policy_config_for(TASK, task_info, config), config, state_path=state)
    assert len(record["history"]["val_loss"]) == 2
    assert "ignoring the unreadable training state" in capsys.readouterr().out


def test_held_frames_put_the_held_object_where_the_frame_says_however_it_sits_in_the_hand():
    from eril.data.schema import STATE_DIM

    pose = ("x", "y", "z", "qw", "qx", "qy", "qz")
    names = [f"{body}.{c}" for body in ("task_root", "bottle", "cup") for c in pose]
    config = make_config("object_frame", task="t", num_variations=1, task_state_names=names, held_frames=True)
    policy = make_policy(config).eval()
    assert {"world+held", "task_root+held", "bottle+held", "cup+held"} <= set(policy.frame_names)
    assert not any(n.startswith("tcp") and n.endswith("+held") for n in policy.frame_names)
    assert "world+held" not in make_policy(dataclasses.replace(config, held_frames=False)).frame_names
    # A network that predicts zero offsets everywhere and turns the hand as the TCP's full frame
    # (rotation score): every held frame's object target is its origin, reached with the TCP's
    # rotation kept.
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()
        tcp_full = policy.frame_names.index("tcp(full)")
        policy.score_net[0].weight[0, tcp_full] = 5.0
        policy.score_net[2].weight[1, 0] = 1.0
    yaw = 0.7
    robot = torch.zeros(2, STATE_DIM)
    robot[:, 14:17] = torch.tensor([[0.4, 0.1, 1.0], [0.3, -0.2, 0.9]])
    robot[:, 17:21] = torch.tensor([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])  # xyzw
    task = torch.zeros(2, len(names))
    task[:, 3] = task[:, 10] = task[:, 17] = 1.0  # identity quaternions (wxyz)
    task[:, 7:10] = robot[:, 14:17] + torch.tensor([[0.01, -0.02, -0.2], [0.0, 0.03, -0.21]])  # bottle: in the hand
    task[:, 14:17] = torch.tensor([[0.6, 0.3, 0.8], [0.0, 0.4, 0.8]])  # cup: far away
    frames = policy.frame_predictions(
        {"robot_state": robot, "task_state": task, "k": torch.zeros(2), "variation": torch.zeros(2)}
    )
    active = policy.active_frame_names
    tcp_rot = quat_xyzw_to_matrix(robot[:, 17:21])
    in_hand = torch.einsum("bji,bj->bi", tcp_rot, task[:, 7:10] - robot[:, 14:17])  # bottle in the TCP frame
    for name, origin in (("world+held", torch.zeros(2, 3)), ("cup+held", task[:, 14:17])):
        tcp_target = frames["position"][:, active.index(name)]
        # Executed with the TCP's rotation, the hand carries the bottle exactly to the frame's origin.
        assert torch.allclose(tcp_target + torch.einsum("bij,bj->bi", tcp_rot, in_hand), origin, atol=1e-5)
        assert torch.allclose(frames["base"]["position"][:, active.index(name)], tcp_target, atol=1e-6)
    assert torch.allclose(frames["position"][:, active.index("world")], torch.zeros(2, 3))  # not held: the TCP there
    # The held body's own held frame is its plain frame: "the bottle 5 cm up in its own frame" is
    # a TCP offset, not a place for the bottle.
    bottle = frames["position"][:, active.index("bottle")]
    assert torch.allclose(frames["position"][:, active.index("bottle+held")], bottle)
    assert torch.allclose(bottle, task[:, 7:10])


def test_clear_frames_turn_the_hand_off_a_body_its_footprint_would_hit_and_keep_the_tcp_yaw_otherwise():
    from eril.data.schema import STATE_DIM
    from eril.policy.object_frame.modeling_object_frame import quat_wxyz_yaw
    from eril.robot.panda import HAND_FOOTPRINT_HALF
    from eril.tasks.base import top_down_quat

    pose = ("x", "y", "z", "qw", "qx", "qy", "qz")
    names = [f"{body}.{c}" for body in ("task_root", "lid", "jar") for c in pose]
    config = make_config(
        "object_frame", task="t", num_variations=1, task_state_names=names, symmetries={"lid": 0.0, "jar": 0.0}
    )
    assert "lid@clear-yaw(mod 0 deg)" not in make_policy(config).frame_names
    policy = make_policy(dataclasses.replace(config, clear_frames=True)).eval()
    frame_names = policy.frame_names
    clear, tcp = frame_names.index("lid@clear-yaw(mod 0 deg)"), frame_names.index("lid@tcp-yaw(mod 0 deg)")
    robot = torch.zeros(2, STATE_DIM)
    robot[:, 14:17] = torch.tensor([0.4, 0.0, 1.2])  # the TCP high above, top down, fingers along world y
    robot[:, 17:21] = torch.tensor(top_down_quat(0.0), dtype=torch.float32)
    task = torch.zeros(2, len(names))
    task[:, 3] = task[:, 10] = task[:, 17] = 1.0  # identity quaternions (wxyz)
    task[:, 7:10] = torch.tensor([0.5, 0.0, 0.76])  # the lid
    # The jar 12 cm from the lid along the finger axis (inside the 10.5 cm half footprint plus
    # the margin), then 30 cm off to the side (clear at the TCP's yaw).
    task[:, 14:17] = torch.tensor([[0.5, 0.12, 0.76], [0.8, 0.0, 0.76]])
    with torch.no_grad():
        origins, rotations = policy._frames({"robot_state": robot, "task_state": task})
    yaw = torch.atan2(rotations[:, :, 1, 0], rotations[:, :, 0, 0])
    tcp_yaw = quat_wxyz_yaw(torch.cat([robot[:, 20:21], robot[:, 17:20]], dim=-1))
    assert torch.allclose(yaw[:, tcp], tcp_yaw, atol=1e-5)
    assert torch.allclose(origins[:, clear], task[:, 7:10])
    # Blocked: the hand turned (the finger axis off the jar's bearing) just far enough that its
    # footprint clears the jar's centre by the margin.
    turn = float((yaw[0, clear] - yaw[0, tcp] + np.pi / 2) % np.pi - np.pi / 2)
    assert 0.3 < abs(turn) < 1.2
    finger = np.pi / 2 + turn  # the finger axis' heading (along world y at the TCP's yaw)
    d = np.array([0.0, 0.12])
    along, across = abs(d @ [np.cos(finger), np.sin(finger)]), abs(d @ [-np.sin(finger), np.cos(finger)])
    local = np.array([across, along]) - HAND_FOOTPRINT_HALF
    assert np.linalg.norm(np.maximum(local, 0)) >= policy.config.clear_margin - 1e-3
    # Clear already: the TCP's yaw is kept.
    assert torch.allclose(yaw[1, clear], yaw[1, tcp], atol=1e-5)


def test_held_rotation_turns_the_held_body_to_the_frame_by_the_shorter_way_and_the_hand_keeps_its_grasp():
    from eril.data.schema import STATE_DIM
    from eril.policy.object_frame.modeling_object_frame import quat_wxyz_yaw, yaw_matrix

    pose = ("x", "y", "z", "qw", "qx", "qy", "qz")
    names = [f"{body}.{c}" for body in ("task_root", "cube", "cylinder", "moon") for c in pose]
    config = make_config(
        "object_frame",
        task="t",
        num_variations=1,
        task_state_names=names,
        symmetries={"cube": np.pi / 2, "cylinder": 0.0},
        held_frames=True,
    )
    with pytest.raises(PolicyConfigError, match="held_frames"):
        dataclasses.replace(config, held_frames=False, held_rotation=True)
    policy = make_policy(dataclasses.replace(config, held_rotation=True)).eval()
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()  # every frame predicts its own origin and attitude
    root = policy.frame_names.index("task_root+held")
    hand_yaw = 0.9
    robot = torch.zeros(3, STATE_DIM)
    robot[:, 14:17] = torch.tensor([0.4, 0.1, 1.0])
    robot[:, 17:21] = torch.tensor([0.0, 0.0, np.sin(hand_yaw / 2), np.cos(hand_yaw / 2)])  # xyzw
    task = torch.zeros(3, len(names))
    for b in range(4):
        task[:, 7 * b + 3] = 1.0  # identity quaternions (wxyz)
    task[:, 7:10] = task[:, 14:17] = task[:, 21:24] = torch.tensor([2.0, 2.0, 0.0])  # far from the hand
    body_yaw = 0.9 + 1.2  # each sample holds another body, turned 1.2 rad from the hand
    for b, name in enumerate(("cube", "cylinder", "moon")):
        i = names.index(f"{name}.x")
        task[b, i : i + 3] = robot[b, 14:17] + torch.tensor([0.0, 0.01, -0.1])
        task[b, i + 3 : i + 7] = torch.tensor([np.cos(body_yaw / 2), 0.0, 0.0, np.sin(body_yaw / 2)])  # wxyz
    with torch.no_grad():
        frames = policy.frame_predictions(
            {"robot_state": robot, "task_state": task, "k": torch.zeros(3), "variation": torch.zeros(3)}
        )
    tcp_target = frames["rotation"][:, policy.active_frame_names.index("task_root+held")]
    tcp_rot = quat_xyzw_to_matrix(robot[:, 17:21])
    body_rot = yaw_matrix(torch.full((3,), body_yaw))
    turned = tcp_target @ tcp_rot.transpose(-1, -2) @ body_rot  # the held body, carried by the hand
    turned_yaw = torch.atan2(turned[:, 1, 0], turned[:, 0, 0])
    target_yaw = quat_wxyz_yaw(frames["rotation"].new_tensor([1.0, 0.0, 0.0, 0.0]))  # the root's: 0
    wrist = tcp_target @ tcp_rot.transpose(-1, -2)
    wrist_turn = torch.atan2(wrist[:, 1, 0], wrist[:, 0, 0])
    # The cube: turned to the root's yaw modulo its quarter turn, by the shortest of the four ways.
    assert abs(float(torch.remainder(turned_yaw[0] - target_yaw + np.pi / 4, np.pi / 2) - np.pi / 4)) < 1e-4
    assert abs(float(wrist_turn[0])) <= np.pi / 4 + 1e-4
    # The cylinder (any yaw): the hand is not turned.
    assert torch.allclose(tcp_target[1], tcp_rot[1], atol=1e-5)
    # The moon (no symmetry declared): turned exactly to the root's yaw.
    assert abs(float(turned_yaw[2] - target_yaw)) < 1e-4
    plain_root = frames["rotation"][:, policy.active_frame_names.index("task_root")]
    assert root >= 0 and not torch.allclose(plain_root, tcp_target)
    # Training judges a held frame by where it puts the body: its TCP shift made with the demo's
    # rotation, whatever rotation frame is executed.
    action = torch.zeros(3, 9)
    action[:, 3:7] = torch.tensor([0.0, 0.0, np.sin(0.2), np.cos(0.2)])  # the demo's hand: yaw 0.4 (xyzw)
    taught = policy._teacher_held_shift(frames, action)
    offset = frames["held_shift"]["offset"]
    column = policy.active_frame_names.index("task_root+held")
    demo_rot = quat_xyzw_to_matrix(action[:, 3:7])
    origin = task[:, 0:3]
    carried = origin + torch.einsum("bij,bj->bi", demo_rot, offset)
    assert torch.allclose(taught["position"][:, column], carried, atol=1e-5)
    plain = policy.active_frame_names.index("task_root")
    assert torch.allclose(taught["position"][:, plain], frames["position"][:, plain])


def test_the_frame_competition_is_annealed_from_a_high_temperature_during_behaviour_cloning_only():
    pose = ("x", "y", "z", "qw", "qx", "qy", "qz")
    names = [f"{body}.{c}" for body in ("task_root", "cube") for c in pose]
    config = make_config("object_frame", task="t", num_variations=1, task_state_names=names)
    with pytest.raises(PolicyConfigError, match="anneal_from"):
        dataclasses.replace(config, anneal_from=0.5)
    policy = make_policy(dataclasses.replace(config, anneal_from=100.0, anneal_epochs=10))
    assert policy.temperature == 1.0  # a loaded policy (fine-tuning) competes at the final temperature
    temperatures = []
    for epoch in (0, 5, 10, 50):
        policy.on_epoch_start(epoch)
        temperatures.append(policy.temperature)
    assert temperatures == pytest.approx([100.0, 10.0, 1.0, 1.0])
    plain = make_policy(config)
    plain.on_epoch_start(0)
    assert plain.temperature == 1.0


def test_an_epoch_takes_every_expert_row_and_a_fresh_share_of_the_recovery_rows():
    from eril.policy.train import epoch_order

    expert, recovery = torch.arange(0, 10), torch.arange(10, 30)
    # Every row: exactly the plain permutation the training drew before the option existed.
    assert torch.equal(
        epoch_order(expert, recovery, 1.0, torch.Generator().manual_seed(3)),
        torch.randperm(30, generator=torch.Generator().manual_seed(3)),
    )
    generator = torch.Generator().manual_seed(3)
    first, second = (epoch_order(expert, recovery, 0.5, generator) for _ in range(2))
    for order in (first, second):
        assert len(order) == 20 and len(set(order.tolist())) == 20
        assert set(range(10)) <= set(order.tolist())  # every expert row, every epoch
    assert set(first.tolist()) != set(second.tolist())  # another half of the recovery rows
    with pytest.raises(ErilError, match=r"recovery_fraction must be in \(0, 1\]"):
        BCConfig(recovery=True, recovery_fraction=0.0)
    with pytest.raises(ErilError, match="needs recovery"):
        BCConfig(recovery_fraction=0.5)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU: --device cuda trains there")
def test_training_on_a_gpu_that_is_not_there_is_refused_saying_what_to_use(rows, task_info):
    config = BCConfig(max_epochs=1, patience=1, device="cuda")
    with pytest.raises(ErilError, match="no CUDA GPU.*--device cpu"):
        train_policy(rows, policy_config_for(TASK, task_info, config), config)
    with pytest.raises(ErilError, match="device must be 'cpu' or 'cuda"):
        BCConfig(device="tpu")
