"""``ObjectFramePolicy``: predict each key action as a pose in the frame of an attended object.

RLBench's waypoints are poses defined relative to objects ("10 cm above the block, fingers
across its faces"). The policy offers candidate frames built from the observation: the world;
the TCP, upright (yaw only) and in its full orientation ("5 cm further along the approach");
the task root (where static fixtures stand); every object of the task state, upright, and in
its full orientation unless it is symmetric (a lying bottle); every point entity (a button, a
handle) oriented like the task root. A body with a yaw symmetry (a cube: pi / 2; a body of
revolution: any) is offered canonicalised instead: the equivalent yaw nearest the TCP's and
nearest the task root's (the scripted demos grasp a cube by the faces the wrist turns least
for; ``near_yaw``).

Each frame's prediction (the target's offset and rotation in the frame, gripper and collision
logits) is a base read from the context alone (which frame, k, a bag of words of the
variation's description) plus a bounded residual from the scene as seen from the frame (TCP
pose, every object's position and orientation, joint values, the robot base, arm angles).
Where the TCP goes and how it is turned are chosen separately: each frame has a position score
and a rotation score, read from the context only, and the executed action takes its position
(and flags) from the frame with the best position score and its rotation from the frame with
the best rotation score (the bulb's screw base goes 7 cm above the lamp's socket, a task-root
point, while the wrist keeps the yaw of the grasp, a TCP rotation: no single frame holds both).
Training is relaxed winner-take-all, separately for position and rotation: both paths of every
frame are trained on the world-frame imitation loss weighted by a softmin over the frames'
losses (plus a small L1 share for every frame), and the scores learn those softmins. Positions
compete on the base's loss (a frame wins where the target is a fixed offset in it; a TCP
frame's residual that memorises where the button was must not win), rotations on the mean of
the base's and the full prediction's (a grasp yaw centred in the wrist's range depends on where
the arm is, which only the residual sees). Measured against one frame for both (chosen on the
mean), 100 demos, 100 paired episodes per task, one training seed: push_buttons 63 -> 96 %,
stack_blocks 64 -> 90 %, light_bulb_in 62 -> 75 %, stack_cups 71 -> 84 %, close_jar 50 -> 61 %,
but place_shape_in_shape_sorter 65 -> 28 %, place_wine_at_rack_location 84 -> 68 %, turn_tap
100 -> 80 % (a second training seed: 46, 92 and 94 % on 50 of those scenes); the 12-task mean
79.9 -> 81.8 %, +1.9 points [-0.7, +4.5]. After a warm-up the frames that place no sample
within 20 cm and turn none within 5 deg are pruned. Everything is translation- and
yaw-equivariant by construction, which is what generalises over object poses from 100 demos;
the executed action stays differentiable in the network's parameters for the energy
regulariser.

L_task = ||dp||^2 / s^2 + (1 - <q, q*>^2) / sin^2(r / 2) + BCE(gripper) + BCE(collision), with
s = 1 cm and r = 5 deg: a 1 cm and a 5 deg error cost the same.
"""

from __future__ import annotations

import math
import re

import torch
import torch.nn.functional as F
from torch import nn

from eril.geometry import quat_xyzw_to_matrix
from eril.policy.base import KeyframePolicy, PolicyOutput, rotation_weight
from eril.policy.object_frame.configuration_object_frame import ObjectFrameConfig
from eril.robot.panda import HAND_FOOTPRINT_HALF
from eril.sim.scene import ROBOT_BASE_POS

POSE = ("x", "y", "z", "qw", "qx", "qy", "qz")
TWO_PI = 2 * math.pi
ROBOT_BASE_XY = (float(ROBOT_BASE_POS[0]), float(ROBOT_BASE_POS[1]))  # m, world frame


# The parameter-free inputs of every frame that prepare_batch adds to a batch: origins (N, F, 3)
# [m], rotations (N, F, 3, 3), the scene seen from each frame (N, F, scene_dim).
FRAME_CACHE = ("frame_origins", "frame_rotations", "frame_scene")


def parse_entities(names: list[str]) -> tuple[dict[str, list[int]], dict[str, list[int]], list[int]]:
    """Task-state names -> pose bodies (7 indices: xyz, wxyz), points (3: xyz), scalar indices."""
    index = {n: i for i, n in enumerate(names)}
    poses, points, used = {}, {}, set()
    for name in names:
        if not name.endswith(".x"):
            continue
        stem = name[:-2]
        if all(f"{stem}.{c}" in index for c in POSE):
            poses[stem] = [index[f"{stem}.{c}"] for c in POSE]
        elif all(f"{stem}.{c}" in index for c in POSE[:3]):
            points[stem] = [index[f"{stem}.{c}"] for c in POSE[:3]]
        else:
            continue
        used.update(poses.get(stem, points.get(stem, [])))
    scalars = [i for i in range(len(names)) if i not in used]
    return poses, points, scalars


def description_words(description: str) -> list[str]:
    """Lower-case words of a variation's description (its tokens for the bag of words)."""
    return re.findall(r"[a-z0-9]+", description.lower()) or ["<empty>"]


def quat_wxyz_yaw(q: torch.Tensor) -> torch.Tensor:
    """Yaw (rad) of a rotation's x axis in the xy plane; (..., 4) wxyz."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def matrix_to_quat_xyzw(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> unit quaternions xyzw (w >= 0), differentiable."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    # Four candidate magnitudes (4 w^2, 4 x^2, 4 y^2, 4 z^2); divide by the largest (Shepperd).
    cands = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = cands.argmax(dim=-1, keepdim=True)
    s = torch.sqrt(cands.gather(-1, best).clamp_min(1e-10)).squeeze(-1) * 2  # 4 * |largest component|
    options = torch.stack(
        [
            torch.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),  # wxyz when w is largest
            torch.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
            torch.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
            torch.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
        ],
        dim=-2,
    )
    wxyz = options.gather(-2, best.unsqueeze(-1).expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    wxyz = wxyz * torch.where(wxyz[..., :1] < 0, -1.0, 1.0)
    return torch.cat([wxyz[..., 1:], wxyz[..., :1]], dim=-1)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Zhou et al.'s continuous 6-D rotation (two columns, Gram-Schmidt) -> (..., 3, 3)."""
    a, b = d6[..., 0:3], d6[..., 3:6]
    x = F.normalize(a, dim=-1)
    y = F.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    return torch.stack([x, y, torch.cross(x, y, dim=-1)], dim=-1)


def yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(*yaw.shape, 3, 3)


def near_yaw(yaw: torch.Tensor, reference: torch.Tensor, symmetry: float) -> torch.Tensor:
    """The yaw equivalent to ``yaw`` under ``symmetry`` (rad; 0: any) nearest ``reference``."""
    if symmetry == 0.0:
        return reference
    return yaw + symmetry * torch.round((reference - yaw) / symmetry)


class ObjectFramePolicy(KeyframePolicy):
    config_class = ObjectFrameConfig

    def __init__(self, config: ObjectFrameConfig):
        super().__init__(config)
        poses, points, scalars = parse_entities(config.task_state_names)
        self.pose_names, self.point_names = list(poses), list(points)
        self.register_buffer("pose_index", torch.tensor([poses[n] for n in poses], dtype=torch.long).reshape(-1, 7))
        self.register_buffer("point_index", torch.tensor([points[n] for n in points], dtype=torch.long).reshape(-1, 3))
        self.register_buffer("scalar_index", torch.tensor(scalars, dtype=torch.long))
        self.root = self.pose_names.index("task_root") if "task_root" in self.pose_names else -1
        # Candidate frames: (kind, entity index, reference, symmetry, full). Yaw-only frames
        # (upright) suit objects standing on the table; "full" frames turn with the object's or
        # the TCP's whole orientation ("5 cm further along the gripper's approach", "the neck of a
        # lying bottle").
        frames: list[tuple[str, int, str, float, bool, bool]] = [
            ("world", -1, "", 0.0, False, False),
            ("tcp", -1, "", 0.0, False, False),
            ("tcp", -1, "", 0.0, True, False),
        ]
        for i, name in enumerate(self.pose_names):
            frames.append(("pose", i, "", 0.0, False, False))
            symmetry = config.symmetries.get(name)
            if symmetry is not None and (symmetry == 0.0 or symmetry < TWO_PI - 1e-6):
                frames.append(("pose", i, "tcp", float(symmetry), False, False))
                if self.root >= 0 and i != self.root:
                    frames.append(("pose", i, "root", float(symmetry), False, False))
                if config.radial_frames:
                    frames.append(("pose", i, "radial", float(symmetry), False, False))
                if config.clear_frames and i != self.root:
                    frames.append(("pose", i, "clear", float(symmetry), False, False))
            elif i != self.root:
                frames.append(("pose", i, "", 0.0, True, False))
        for i in range(len(self.point_names)):
            frames.append(("point", i, "", 0.0, False, False))
        # Held variants: the frame's prediction is where the held object goes, and the TCP target
        # follows from how the object sits in the hand now (see _held_offset).
        self.held_bodies = [i for i in range(len(self.pose_names)) if i != self.root]
        if config.held_frames and self.held_bodies:
            frames += [
                (k, i, "", 0.0, False, True)
                for k, i, ref, _, full, _ in list(frames)
                if k != "tcp" and not (ref or full)
            ]
        self.frames = frames
        self.frame_names = [self._frame_name(f) for f in frames]
        n_frames = len(frames)
        per_pose, per_point = 9, 3  # xyz in the frame + two columns of the relative rotation; xyz
        in_dim = (
            3 + 6 + 3 + 7  # TCP position and rotation, the robot base in the frame; arm angles
            + per_pose * len(self.pose_names) + per_point * len(self.point_names) + len(scalars)
            + n_frames + config.max_key_actions + config.variation_embedding
        )  # fmt: skip
        # The variation as a bag of words of its description (see the config).
        descriptions = config.descriptions or [f"variation {v}" for v in range(config.num_variations)]
        words = [description_words(d) for d in descriptions]
        vocabulary = sorted({w for ws in words for w in ws})
        longest = max(len(ws) for ws in words)
        ids = torch.full((len(words), longest), len(vocabulary), dtype=torch.long)  # padding id
        for v, ws in enumerate(words):
            ids[v, : len(ws)] = torch.tensor([vocabulary.index(w) for w in ws])
        self.register_buffer("description_ids", ids)
        self.word_embedding = nn.Embedding(len(vocabulary) + 1, config.variation_embedding, padding_idx=len(vocabulary))
        blocks: list[nn.Module] = []
        for i in range(config.layers):
            blocks += [nn.Linear(in_dim if i == 0 else config.hidden, config.hidden), nn.SiLU()]
        self.trunk = nn.Sequential(*blocks)
        self.head = nn.Linear(config.hidden, 3 + 6 + 2)
        # The part of every frame's prediction that the context alone gives: exact constant
        # offsets ("5 mm above the button") must not wobble with where the other objects are.
        self.base_net = nn.Sequential(
            nn.Linear(n_frames + config.max_key_actions + config.variation_embedding, config.hidden),
            nn.SiLU(),
            nn.Linear(config.hidden, 3 + 6 + 2),
        )
        # Which frame to act in is read from the context only (frame, k, variation): a choice that
        # holds for every scene of a key action, so it cannot be fitted to training scenes.
        context_dim = n_frames + config.max_key_actions + config.variation_embedding
        # Two scores per frame: where to put the TCP and how to turn it are chosen separately (the
        # screw base goes 7 cm above the lamp's socket, a task-root point, with the wrist's yaw kept
        # from the grasp, a TCP rotation: no single frame holds both).
        self.score_net = nn.Sequential(
            nn.Linear(context_dim, config.hidden // 2), nn.SiLU(), nn.Linear(config.hidden // 2, 2)
        )
        self.register_buffer("scalar_mean", torch.zeros(len(scalars)))
        self.register_buffer("scalar_std", torch.ones(len(scalars)))
        # The softmin's temperature now (behaviour cloning anneals it, see on_epoch_start).
        self.temperature = config.temperature
        self.register_buffer("frame_eye", torch.eye(n_frames))
        # Frames still computed: after a warm-up, frames that never place a training target
        # within 20 cm (nor turn one within 5 deg) are dropped. The bound is loose on purpose (a
        # late frame must survive), so it drops little: 0-2 of 7-49 frames in the 48 candidates
        # of the seed-2 and seed-3 full runs; training time grows with the frames kept.
        self.register_buffer("frame_active", torch.ones(n_frames, dtype=torch.bool))
        self.register_buffer("frame_held", torch.tensor([f[5] for f in frames], dtype=torch.bool), persistent=False)
        # The body whose frame a held frame is (-1: the world, a point): while that body is the one
        # held, "where it goes in its own frame" is a TCP offset in disguise, which the demos,
        # whose grasps all sit alike, cannot tell from the target's true frame.
        body = [f[1] if f[0] == "pose" and f[5] else -1 for f in frames]
        self.register_buffer("frame_body", torch.tensor(body, dtype=torch.long), persistent=False)
        self.register_buffer("held_body_ids", torch.tensor(self.held_bodies, dtype=torch.long), persistent=False)
        # Yaw symmetry of every pose body (rad; 0: any yaw; 2 pi: none), for held rotations.
        symmetry = [config.symmetries.get(n, TWO_PI) for n in self.pose_names]
        self.register_buffer("body_symmetry", torch.tensor(symmetry, dtype=torch.float32), persistent=False)

    def _frame_name(self, frame: tuple[str, int, str, float, bool, bool]) -> str:
        kind, i, reference, symmetry, full, held = frame
        if held:
            return self._frame_name((kind, i, reference, symmetry, full, False)) + "+held"
        if kind in ("world", "tcp"):
            name = kind
        else:
            name = self.pose_names[i] if kind == "pose" else self.point_names[i]
        if reference:
            return f"{name}@{reference}-yaw(mod {math.degrees(symmetry):.0f} deg)"
        return f"{name}(full)" if full else name

    @torch.no_grad()
    def fit_normalization(self, batch: dict[str, torch.Tensor]) -> None:
        if len(self.scalar_index):
            values = batch["task_state"][:, self.scalar_index]
            std = values.std(dim=0)
            self.scalar_mean.copy_(values.mean(dim=0))
            self.scalar_std.copy_(torch.where(std < 1e-4, torch.ones_like(std), std))

    @torch.no_grad()
    def prepare_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``batch`` with every frame's origin, rotation and scene view (:data:`FRAME_CACHE`):
        they depend on the observation only (call after :meth:`fit_normalization`), so
        behaviour cloning computes them once rather than every epoch (a fifth of its time on
        stack_blocks' 49 frames). Rows keep their cache when indexed (``index_batch``)."""
        origins, rotations = self._frames(batch)
        scene = self._scene(batch, origins, rotations)
        return {**batch, **dict(zip(FRAME_CACHE, (origins, rotations, scene), strict=True))}

    # ------------------------------------------------------------------ frames
    def _frames(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Origins (B, F, 3) [m] and rotations (B, F, 3, 3) (frame -> world) of the candidate frames."""
        robot, task = batch["robot_state"], batch["task_state"]
        b = robot.shape[0]
        tcp_pos = robot[:, 14:17]
        tcp_quat = robot[:, 17:21]  # xyzw
        tcp_rot = quat_xyzw_to_matrix(tcp_quat)
        tcp_yaw = quat_wxyz_yaw(torch.cat([tcp_quat[:, 3:4], tcp_quat[:, :3]], dim=-1))
        pose = task[:, self.pose_index] if len(self.pose_index) else task.new_zeros(b, 0, 7)
        body_pos, body_yaw = pose[..., 0:3], quat_wxyz_yaw(pose[..., 3:7])
        body_quat_xyzw = torch.cat([pose[..., 4:7], pose[..., 3:4]], dim=-1)
        root_yaw = body_yaw[:, self.root] if self.root >= 0 else torch.zeros_like(tcp_yaw)
        point_pos = task[:, self.point_index] if len(self.point_index) else task.new_zeros(b, 0, 3)
        origins, rotations = [], []
        for kind, i, reference, symmetry, full, _ in self.frames:
            if kind == "world":
                origins.append(torch.zeros_like(tcp_pos))
                rotations.append(yaw_matrix(torch.zeros_like(tcp_yaw)))
            elif kind == "tcp":
                origins.append(tcp_pos)
                rotations.append(tcp_rot if full else yaw_matrix(tcp_yaw))
            elif kind == "pose":
                origins.append(body_pos[:, i])
                if full:
                    rotations.append(quat_xyzw_to_matrix(body_quat_xyzw[:, i]))
                elif reference == "radial":
                    # The body's bearing from the robot base [rad] (yaw that points from the base at it).
                    bearing = torch.atan2(body_pos[:, i, 1] - ROBOT_BASE_XY[1], body_pos[:, i, 0] - ROBOT_BASE_XY[0])
                    rotations.append(yaw_matrix(near_yaw(body_yaw[:, i], bearing, symmetry)))
                elif reference == "clear":
                    start = near_yaw(body_yaw[:, i], tcp_yaw, symmetry)
                    rotations.append(
                        yaw_matrix(self._clear_yaw(i, start, symmetry, body_pos, tcp_pos, tcp_rot, tcp_yaw))
                    )
                elif reference:
                    ref = tcp_yaw if reference == "tcp" else root_yaw
                    rotations.append(yaw_matrix(near_yaw(body_yaw[:, i], ref, symmetry)))
                else:
                    rotations.append(yaw_matrix(body_yaw[:, i]))
            else:
                origins.append(point_pos[:, i])
                rotations.append(yaw_matrix(root_yaw))
        return torch.stack(origins, dim=1), torch.stack(rotations, dim=1)

    def _clear_yaw(
        self,
        i: int,
        start: torch.Tensor,
        symmetry: float,
        body_pos: torch.Tensor,
        tcp_pos: torch.Tensor,
        tcp_rot: torch.Tensor,
        tcp_yaw: torch.Tensor,
    ) -> torch.Tensor:
        """(B,) yaw [rad] equivalent to ``start`` under ``symmetry`` (0: any; the hand is symmetric
        under pi) nearest it at which a top-down hand over body i clears the other bodies.

        The hand keeps its current attitude relative to the frame: turning the frame by an offset
        turns the hand's finger axis (the TCP's y axis, seen from above) by the same offset. The
        obstacles are the other bodies' centres, save the task root and a body in the hand.
        """
        if symmetry == 0.0:
            offsets = torch.linspace(-math.pi / 2, math.pi / 2, 37, device=start.device)
        else:
            n = max(1, math.ceil(math.pi / 2 / symmetry - 1e-6))
            offsets = symmetry * torch.arange(-n, n + 1, device=start.device, dtype=start.dtype)
        others = [j for j in range(body_pos.shape[1]) if j not in (i, self.root)]
        if not others:
            return start
        finger = torch.atan2(tcp_rot[:, 1, 1], tcp_rot[:, 0, 1])  # the finger axis' heading now
        angle = finger[:, None] + (start - tcp_yaw)[:, None] + offsets  # (B, C), finger axis per candidate
        along = torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)  # (B, C, 2)
        across = torch.stack([-along[..., 1], along[..., 0]], dim=-1)
        d = body_pos[:, others, None, 0:2] - body_pos[:, i, None, None, 0:2]  # (B, N, 1, 2)
        local = torch.stack([(d * across[:, None]).sum(-1), (d * along[:, None]).sum(-1)], dim=-1).abs()
        local = local - local.new_tensor(HAND_FOOTPRINT_HALF)
        outside = local.clamp_min(0).norm(dim=-1) + local.max(dim=-1).values.clamp_max(0)  # (B, N, C)
        # A body within 6 cm of the TCP is the one held (it moves with the hand): not an obstacle.
        held = (body_pos[:, others] - tcp_pos[:, None]).norm(dim=-1) < 0.06
        outside = outside.masked_fill(held[..., None], math.inf)
        clearance = outside.min(dim=1).values  # (B, C)
        score = clearance.clamp_max(self.config.clear_margin) - 1e-3 * offsets.abs()
        return start + offsets[score.argmax(dim=-1)]

    @property
    def active_frame_names(self) -> list[str]:
        return [n for n, a in zip(self.frame_names, self.frame_active.tolist(), strict=True) if a]

    @torch.no_grad()
    def prune_frames(self, batch: dict[str, torch.Tensor]) -> list[str]:
        """Drop the frames that place no sample of ``batch`` (the training split) within the
        ``prune_above`` loss (20 cm at the default): such a frame is hopeless, not merely late
        (a softmin criterion would also drop exact frames that have not been learned yet).
        Returns the names dropped."""
        was_training = self.training
        self.eval()
        frames = self.frame_predictions(batch)
        loss = self._per_frame_loss(frames, batch["action"])
        # A frame is kept if it places some sample's position within the bound, or turns some
        # sample's TCP to within 5 deg (a rotation frame need not place anything).
        useful = ((loss["position"] + loss["flags"]).min(dim=0).values <= self.config.prune_above) | (
            loss["rotation"].min(dim=0).values <= 1.0
        )
        if not useful.any():
            useful[loss["position"].mean(0).argmin()] = True
        active = self.frame_active.nonzero().squeeze(-1)
        dropped = [self.frame_names[int(i)] for i in active[~useful]]
        self.frame_active[active[~useful]] = False
        self.train(was_training)
        return dropped

    def on_epoch_start(self, epoch: int) -> None:
        config = self.config
        if config.anneal_from and epoch < config.anneal_epochs:
            self.temperature = config.anneal_from * (config.temperature / config.anneal_from) ** (
                epoch / config.anneal_epochs
            )
        else:
            self.temperature = config.temperature

    def on_epoch_end(self, epoch: int, train: dict[str, torch.Tensor]) -> None:
        if epoch + 1 == self.config.prune_after_epochs:
            self.prune_frames(train)

    def _scene(self, batch: dict[str, torch.Tensor], origins: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """The scene as seen from every frame (B, F, scene_dim): parameter-free, so behaviour
        cloning computes it once per dataset (:meth:`prepare_batch`)."""
        robot, task = batch["robot_state"], batch["task_state"]
        b, n_frames = rotations.shape[:2]
        rot_t = rotations.transpose(-1, -2)  # world -> frame

        def in_frame(points: torch.Tensor) -> torch.Tensor:  # (B, N, 3) world -> (B, F, N, 3) frame
            rel = points[:, None, :, :] - origins[:, :, None, :]
            return torch.einsum("bfij,bfnj->bfni", rot_t, rel)

        tcp_pos = robot[:, 14:17][:, None]
        tcp_rot = quat_xyzw_to_matrix(robot[:, 17:21])
        tcp_in = in_frame(tcp_pos).reshape(b, n_frames, 3) / self.config.offset_scale
        tcp_rot_in = torch.einsum("bfij,bjk->bfik", rot_t, tcp_rot)[..., :, 0:2].reshape(b, n_frames, 6)
        # Where the robot's base (the world origin) is, seen from the frame: reach and the
        # wrist's range depend on it (a screw turn starts at a yaw set by the arm's joint 7).
        base_in = in_frame(torch.zeros_like(tcp_pos)).reshape(b, n_frames, 3) / self.config.offset_scale
        parts = [tcp_in, tcp_rot_in, base_in, robot[:, None, 0:7].expand(b, n_frames, 7)]
        if len(self.pose_index):
            pose = task[:, self.pose_index]
            pos_in = in_frame(pose[..., 0:3]) / self.config.offset_scale
            body_rot = quat_xyzw_to_matrix(torch.cat([pose[..., 4:7], pose[..., 3:4]], dim=-1))
            rel_rot = torch.einsum("bfij,bnjk->bfnik", rot_t, body_rot)[..., 0:2]
            parts += [pos_in.flatten(2), rel_rot.flatten(2)]
        if len(self.point_index):
            parts.append(in_frame(task[:, self.point_index]).flatten(2) / self.config.offset_scale)
        if len(self.scalar_index):
            scalars = (task[:, self.scalar_index] - self.scalar_mean) / self.scalar_std
            parts.append(scalars[:, None].expand(b, n_frames, -1))
        return torch.cat(parts, dim=-1)

    def _context_layer(self, layer: nn.Linear, batch: dict[str, torch.Tensor], active: torch.Tensor) -> torch.Tensor:
        """``layer`` applied to the context (which frame, which key action, which variation: the
        last n_frames + max_k + words inputs of ``layer``), bias included: (B, F_active, out).

        The same as ``layer(cat(..., one_hot(frame), one_hot(k), words))`` without building the
        (B, F, context) tensor: a frame's one-hot picks a column of the weight, shared by the
        batch, and k and the words give one row per sample, shared by the frames. The context is
        most of the base and score networks' inputs and a third of the trunk's, and the matrix
        product over every (sample, frame) pair is what behaviour cloning spends its time on.
        """
        n_frames, max_k = len(self.frames), self.config.max_key_actions
        weight = layer.weight[:, layer.in_features - (n_frames + max_k + self.config.variation_embedding) :]
        per_frame = self.frame_eye[active] @ weight[:, :n_frames].T  # (F_active, out)
        k = batch["k"].long().clamp(0, max_k - 1)
        per_sample = (
            weight[:, n_frames : n_frames + max_k].T[k]
            + self._variation_features(batch["variation"].long()) @ weight[:, n_frames + max_k :].T
        )  # (B, out)
        return per_frame[None] + (per_sample + layer.bias)[:, None]

    def _variation_features(self, variation: torch.Tensor) -> torch.Tensor:
        ids = self.description_ids[variation]
        mask = (ids != self.word_embedding.padding_idx).to(self.word_embedding.weight.dtype)
        return (self.word_embedding(ids) * mask[..., None]).sum(1) / mask.sum(1, keepdim=True).clamp_min(1)

    def _held_offset(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """d (B, 3) [m]: the TCP's offset from the held object, in the TCP's frame; and which body
        (index into the pose bodies) that is (B,).

        The held object is the body nearest the TCP (the task root aside). A held frame predicts
        the object's target p; the TCP goes to p + R d, R its executed rotation, which puts the
        object at p however the grasp left it in the hand (a bottle grasped 3 mm off its neck is
        still laid 3 mm off in the slot by a TCP target fixed in the rack's frame; the scripted
        demo corrects for it, and so does this).
        """
        robot, task = batch["robot_state"], batch["task_state"]
        tcp_pos, tcp_rot = robot[:, 14:17], quat_xyzw_to_matrix(robot[:, 17:21])
        bodies = task[:, self.pose_index[self.held_body_ids]][..., 0:3]  # (B, N, 3)
        nearest = (bodies - tcp_pos[:, None]).norm(dim=-1).argmin(dim=-1)
        held = bodies[torch.arange(len(nearest)), nearest]
        return torch.einsum("bji,bj->bi", tcp_rot, tcp_pos - held), self.held_body_ids[nearest]

    def _held_rotation(
        self, rotation: torch.Tensor, batch: dict[str, torch.Tensor], body: torch.Tensor
    ) -> torch.Tensor:
        """TCP rotations (B, F, 3, 3) that turn the held body (index ``body``, (B,)) to ``rotation``.

        ``rotation`` is the body's target attitude (upright frames: a yaw). The hand keeps how it
        holds the body: its rotation relative to the body's upright frame now, with the body's yaw
        taken as the equivalent under its symmetry nearest the target's (so the wrist turns
        least, as the demos turn it; a body of revolution: the hand is not turned at all).
        """
        robot, task = batch["robot_state"], batch["task_state"]
        tcp_rot = quat_xyzw_to_matrix(robot[:, 17:21])
        pose = task[:, self.pose_index][torch.arange(len(body)), body]  # (B, 7) xyz wxyz
        body_yaw = quat_wxyz_yaw(pose[:, 3:7])[:, None]  # (B, 1)
        target_yaw = torch.atan2(rotation[..., 1, 0], rotation[..., 0, 0])  # (B, F), the x axis' heading
        symmetry = self.body_symmetry[body][:, None]
        step = torch.where(symmetry == 0, torch.ones_like(symmetry), symmetry)
        equivalent = body_yaw + step * torch.round((target_yaw - body_yaw) / step)
        equivalent = torch.where(symmetry == 0, target_yaw, equivalent)
        hand_in_body = yaw_matrix(-equivalent) @ tcp_rot[:, None]  # (B, F, 3, 3)
        return rotation @ hand_in_body

    # ------------------------------------------------------------------ model
    def frame_predictions(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Every active frame's prediction: position (B, F, 3) [m, world], rotation (B, F, 3, 3),
        gripper / collision logits and score (B, F), hidden features (B, F, H)."""
        active = self.frame_active.nonzero().squeeze(-1)
        if FRAME_CACHE[0] in batch:
            origins, rot, scene = (batch[name][:, active] for name in FRAME_CACHE)
        else:
            origins, rot = self._frames(batch)
            origins, rot = origins[:, active], rot[:, active]
            scene = self._scene(batch, origins, rot)
        first = self.trunk[0]
        hidden = scene @ first.weight[:, : scene.shape[-1]].T + self._context_layer(first, batch, active)
        features = self.trunk[1:](hidden)
        raw = self.head(features)
        # The scene's correction is bounded (offset and rotation, not the flag logits): off the
        # demonstrations' states an unbounded MLP extrapolates by tens of centimetres.
        bound = self.config.residual_bound
        residual = torch.cat([bound * torch.tanh(raw[..., 0:9] / bound), raw[..., 9:]], dim=-1)
        base = self.base_net[1:](self._context_layer(self.base_net[0], batch, active))

        def place(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            position = origins + torch.einsum("bfij,bfj->bfi", rot, out[..., 0:3] * self.config.offset_scale)
            rotation = rot @ rotation_6d_to_matrix(out[..., 3:9] + out.new_tensor([1, 0, 0, 0, 1, 0]))
            return position, rotation

        out = base + residual
        scores = self.score_net[1:](self._context_layer(self.score_net[0], batch, active))
        position, rotation = place(out)
        base_position, base_rotation = place(base)
        held = self.frame_held[active]
        held_shift = None
        if held.any():
            offset, body = self._held_offset(batch)
            # A held frame of the held body itself is its plain frame again (no shift, no turn).
            shifted = held[None, :] & (self.frame_body[active][None, :] != body[:, None])
            if self.config.held_rotation:
                turn = shifted[..., None, None]
                rotation = torch.where(turn, self._held_rotation(rotation, batch, body), rotation)
                base_rotation = torch.where(turn, self._held_rotation(base_rotation, batch, body), base_rotation)
            # The TCP target of a held frame uses the rotation that is executed (the best rotation
            # frame's; detached: the position loss must not turn the hand).
            pick = torch.arange(rotation.shape[0])
            executed = rotation[pick, scores[..., 1].argmax(dim=-1)].detach()
            shift = torch.einsum("bij,bj->bi", executed, offset)[:, None] * shifted[..., None]
            position, base_position = position + shift, base_position + shift
            held_shift = {"mask": shifted, "offset": offset, "executed": executed}
        return {
            "held_shift": held_shift,
            "position": position,
            "rotation": rotation,
            "gripper_logit": out[..., 9],
            "collision_logit": out[..., 10],
            "score": scores[..., 0],  # position frame
            "rotation_score": scores[..., 1],
            "features": features,
            "residual": residual,
            # The context-only prediction (frame, k, variation; no scene): see imitation_loss.
            "base": {
                "position": base_position,
                "rotation": base_rotation,
                "gripper_logit": base[..., 9],
                "collision_logit": base[..., 10],
            },
        }

    def forward(self, batch: dict[str, torch.Tensor]) -> PolicyOutput:
        frames = self.frame_predictions(batch)
        best = frames["score"].argmax(dim=-1)  # the position frame (also gives the flags)
        best_rotation = frames["rotation_score"].argmax(dim=-1)
        pick = torch.arange(best.shape[0])
        return PolicyOutput(
            position=frames["position"][pick, best],
            quaternion=matrix_to_quat_xyzw(frames["rotation"][pick, best_rotation]),
            gripper_logit=frames["gripper_logit"][pick, best],
            collision_logit=frames["collision_logit"][pick, best],
            features=frames["features"][pick, best],
            extras={"frames": frames, "best": best, "best_rotation": best_rotation},
        )

    def _per_frame_loss(self, frames: dict[str, torch.Tensor], target: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, F) imitation loss of every frame's prediction: "position", "rotation", "flags"."""
        config = self.config
        position = ((frames["position"] - target[:, None, 0:3]) ** 2).sum(-1) / config.position_scale**2
        # 1 - <q, q*>^2 = (3 - tr(R^T R*)) / 4: the sign-invariant quaternion term, on matrices.
        target_rot = quat_xyzw_to_matrix(target[:, 3:7])[:, None]
        trace = (frames["rotation"] * target_rot).sum(dim=(-1, -2))
        rotation = rotation_weight(config.rotation_scale_deg) * (3 - trace) / 4
        gripper = F.binary_cross_entropy_with_logits(
            frames["gripper_logit"], target[:, None, 7].expand_as(frames["gripper_logit"]), reduction="none"
        )
        collision = F.binary_cross_entropy_with_logits(
            frames["collision_logit"], target[:, None, 8].expand_as(frames["collision_logit"]), reduction="none"
        )
        return {"position": position, "rotation": rotation, "flags": gripper + collision}

    @staticmethod
    def _teacher_held_shift(frames: dict, target: torch.Tensor) -> dict:
        """Held frames' positions with their TCP shift made by the demo's rotation rather than the
        executed one: a held frame is judged by where it puts the object (the demo's TCP target
        is where the object goes, shifted by the demo's rotation), not by the rotation frame's
        error, which would otherwise make a frame that places the object exactly lose to one
        that fits the TCP target by its residual."""
        held = frames["held_shift"]
        target_rot = quat_xyzw_to_matrix(target[:, 3:7])
        correction = torch.einsum("bij,bj->bi", target_rot - held["executed"], held["offset"])
        correction = correction[:, None] * held["mask"][..., None]
        base = {**frames["base"], "position": frames["base"]["position"] + correction}
        return {**frames, "position": frames["position"] + correction, "base": base}

    def imitation_loss(self, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        config = self.config
        target = batch["action"]
        frames = output.extras["frames"]
        if config.held_rotation and frames["held_shift"] is not None:
            frames = self._teacher_held_shift(frames, target)
        per_frame = self._per_frame_loss(frames, target)
        # Two paths per frame: the context alone (base) and base + scene residual. Training both
        # makes the base place constant offsets exactly; choosing frames by the base (or the mean
        # of both) prefers frames where the target is explained without fitting the training
        # scenes (a residual can memorise "where the jar was" from the TCP frame; it cannot
        # generalise it).
        per_frame_base = self._per_frame_loss(frames["base"], target)
        # Position (with the flags) and rotation each choose their frame.
        where = {n: per_frame[n] + per_frame_base[n] for n in ("position", "rotation", "flags")}

        def select(name: str, on: str) -> torch.Tensor:
            return (per_frame_base[name] if on == "base" else 0.5 * where[name]).detach()

        position_loss = select("position", config.position_select_on) + select("flags", config.position_select_on)
        w_position = torch.softmax(-position_loss / self.temperature, dim=-1)
        # A rotation frame that also places the target is preferred (the shape's own frame turns the
        # hand to the shape's faces and holds its centre; another shape's canonical yaw may turn
        # the hand nearly as well by chance): a small share of the position loss breaks such ties.
        rotation_loss = select("rotation", config.rotation_select_on) + config.rotation_position_share * position_loss
        w_rotation = torch.softmax(-rotation_loss / self.temperature, dim=-1)
        total = sum(per_frame.values())
        total_base = sum(per_frame_base.values())
        # The uniform share on sqrt(L) (an L1 error in units of 1 cm / 5 deg): every frame keeps
        # learning at a constant rate however far off it is, so a frame that is exact but late to
        # learn (the lamp's socket in the task root) is not starved by an early, rough winner;
        # and frames that cannot place a target do not swamp the shared trunk as L itself would.
        heads = (
            (w_position * (where["position"] + where["flags"])).sum(-1).mean()
            + (w_rotation * where["rotation"]).sum(-1).mean()
            + config.uniform_share * ((total + 1e-6).sqrt().mean() + (total_base + 1e-6).sqrt().mean())
        )
        score = (
            -(w_position * F.log_softmax(frames["score"], dim=-1)).sum(-1).mean()
            - (w_rotation * F.log_softmax(frames["rotation_score"], dim=-1)).sum(-1).mean()
        )
        # An L1 price on the scene-dependent residual of the chosen frames: the scene may move a
        # target only where that explains the demos consistently (sparse), not to fit noise.
        res = frames["residual"].abs()
        residual = (w_position[..., None] * res[..., 0:3]).sum(1).mean() + (w_rotation[..., None] * res[..., 3:9]).sum(
            1
        ).mean()
        loss = heads + score + config.residual_penalty * residual
        with torch.no_grad():
            best, best_rotation = output.extras["best"][:, None], output.extras["best_rotation"][:, None]
            placed = (per_frame["position"] + per_frame["flags"]).gather(1, best)
            chosen = (placed + per_frame["rotation"].gather(1, best_rotation)).squeeze(1)
            target_quat = F.normalize(target[:, 3:7], dim=-1)
            cos = (output.quaternion * target_quat).sum(-1).abs().clamp(max=1.0)
        parts = {
            "heads": heads.item(),
            "score": score.item(),
            "residual": residual.item(),
            "chosen": chosen.mean().item(),
            "position_error_m": (output.position - target[:, 0:3]).norm(dim=-1).mean().item(),
            "rotation_error_deg": math.degrees(2 * torch.arccos(cos).mean().item()),
            "gripper_error": ((output.gripper_logit > 0).float() != target[:, 7]).float().mean().item(),
            "collision_error": ((output.collision_logit > 0).float() != target[:, 8]).float().mean().item(),
        }
        return loss, parts
