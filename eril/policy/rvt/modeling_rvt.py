"""``RVTPolicy``: a compact RVT-style visual keyframe policy that trains on a CPU.

What it sees: the fused cloud of RLBench's four cameras (:mod:`eril.sim.point_cloud`; at most a
quarter of its points on the table plane, so the objects get one point per 5 mm voxel), the
TCP position, the hand's orientation and the key-action index (RVT-2's proprioception), and the
instruction of the variation as a hashed bag of words, each word also tagged with its clause's
ordinal (no pretrained language model can be downloaded here; words shared between
instructions share embeddings). No object state.

Colour words are grounded in pixels, which a pretrained vision-language model would do and the
heatmap loss alone did not learn (light_bulb_in alone, 18 epochs: the right one of two holders
at k = 0 in 47 % of validation episodes, chance): every word has an RGB prototype and a weight,
the colour names start at their sRGB (:data:`COLOUR_NAMES`) and outweigh the other words, and
each view gets one channel per clause, how close each pixel's colour is to that clause's
weighted prototype (87 % on the same episodes). The context (instruction, proprioception, k)
also scales and shifts both encoder blocks' channels (FiLM).

How (RVT-2, scaled to 2 cores):

1. the cloud is mapped into the cube [-1, 1]^3 of the scene bounds and, in training, moved
   together with the target by a random SE(3) perturbation (yaw about z and a translation);
2. stage 1 renders it into three virtual orthographic views (top, front, right;
   :mod:`eril.policy.rvt.render`) with RVT's 10 channels and the colour channels, at 32 px (3 cm a pixel);
3. each view goes through a shared convolutional encoder down to (S/4)^2 tokens; the tokens
   are mixed by a transformer layer within each view, then one across all views (RVT's
   within-view then cross-view attention), with the instruction, proprioception and learned
   position embeddings added; a convolutional decoder with a skip connection upsamples them
   back to one translation heatmap per view (RVT-2's learned upsampling, convolutional here);
4. stage 2 (RVT-2's coarse-to-fine) re-renders the cloud zoomed 4x around stage 1's point (8 mm
   a pixel; in training around the target moved by up to 5 cm, RVT-2's teacher forcing; each
   view also draws what lies behind its zoomed cube, as a camera with its far plane at
   infinity: the cup under a target in free space) and predicts the heatmaps again, as
   corrections to stage 1's log-probabilities seen through the zoom (with a learned weight: a
   target in free space had nothing in the zoomed cube to place it by, and stage 2 alone then
   made stage 1's point worse), and from its features the rotation (3 x 72 Euler bins, scipy
   "xyz", 5 deg), gripper and collision logits: each view's features pooled under its own
   heatmap (the features where the action is), its max-pooled tokens, and optionally
   (``axis_cue_slabs_m``, off by default) the principal axis of the cloud around the point per
   slab of height above the table (:mod:`eril.policy.rvt.object_axis`). The rotation logits
   also get a von Mises bump at the hand's current Euler angles, scaled by a learned gate per
   axis: the demos keep the hand's yaw on the way down and up, which a gate says in one number
   (validation rotation error 16.8 -> 8.7 deg; in stack_blocks every key action that keeps the
   yaw is within 10 deg). The bins are Euler angles of the hand times a constant turn whose x
   axis no demo holds vertical, so that side grasps are not at gimbal lock, and they are
   decoded as a chain (y given x, z given both; :mod:`eril.policy.rvt.rotation`), so that two
   ways the demos hold a hand do not mix.

The sizes (32 px, width 64, one layer each way per stage; 0.65 M parameters, 0.26 M of them the
4096-bin bag's embedding) are what 2 cores train: measured 37 samples/s on one thread of a
loaded machine (a 128-wide model with two layers each way: 16 samples/s; 64 px, 3x3
convolution pairs: 6 samples/s).

Losses are RVT's: cross-entropy of each view's heatmap against a Gaussian target (sigma 1.5
px; its entropy is a floor of the loss), cross-entropy of each rotation axis's bins, and binary
cross-entropy of the two flags.

Decoding is differentiable, for the energy regulariser: the 3-D point is the joint argmax of
the three heatmaps over the voxel grid refined by a softmax over the voxels around it, the
rotation a circular expectation over the bins around each axis's argmax bin, and the flags
probabilities. Rollouts execute the same decoding (the argmax picks the voxel, the window
gives sub-voxel precision); :meth:`RVTPolicy.decode_hard` gives RVT's pure argmax for the
comparison test.
"""

from __future__ import annotations

import hashlib
import math
import re

import torch
import torch.nn.functional as F
from torch import nn

from eril.geometry import axis_quat, euler_xyz_to_quat, matrix_to_euler_xyz, quat_multiply, quat_xyzw_to_matrix
from eril.policy.base import KeyframePolicy, PolicyOutput
from eril.policy.rvt.configuration_rvt import RVTConfig
from eril.policy.rvt.object_axis import axis_cue_size, axis_features, slab_axes
from eril.policy.rvt.render import (
    decode_position,
    render_views,
    target_heatmaps,
    view_log_probs,
    zoom_maps,
)
from eril.policy.rvt.rotation import RotationChain, euler_bins, frame_offset

# The axis prior's ways to hold an elongated object [rad]: the hand's x axis along it (the
# stick in reach_and_drag, the broom's handle in sweep: both within 0.5 deg of the demos'
# yaw), and across it. With two-peaked bumps (period 180 deg) across is along negated plus a
# constant, so one gate would do: the measured model's two gates came out exactly opposite.
# Kept so that its checkpoint (README, 2026-12-23 night) loads.
AXIS_PRIOR_WAYS = (0.0, math.pi / 2)

# What a pretrained vision-language model would bring for colours, which we cannot download: the
# sRGB of common colour names (the web colours, and the colour wheel's tertiary hues for azure,
# violet and rose). Only the initial prototypes of these words; training moves them.
COLOUR_NAMES: dict[str, tuple[float, float, float]] = {
    "red": (1.0, 0.0, 0.0), "maroon": (0.5, 0.0, 0.0), "lime": (0.0, 1.0, 0.0), "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0), "navy": (0.0, 0.0, 0.5), "yellow": (1.0, 1.0, 0.0), "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0), "silver": (0.75, 0.75, 0.75), "gray": (0.5, 0.5, 0.5), "grey": (0.5, 0.5, 0.5),
    "orange": (1.0, 0.65, 0.0), "olive": (0.5, 0.5, 0.0), "purple": (0.5, 0.0, 0.5), "teal": (0.0, 0.5, 0.5),
    "azure": (0.0, 0.5, 1.0), "violet": (0.5, 0.0, 1.0), "rose": (1.0, 0.0, 0.5), "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}  # fmt: skip


def instruction_clauses(text: str) -> list[list[str]]:
    """The words of an instruction, clause by clause (split at commas and "then")."""
    clauses = re.split(r"\s*(?:,\s*then\b|,|\bthen\b)\s*", text.lower())
    return [words for words in (re.findall(r"[a-z0-9]+", c) for c in clauses) if words]


def instruction_tokens(text: str) -> list[str]:
    """The words of an instruction, each twice: alone, and tagged with the ordinal of its clause.
    A plain bag loses the order, and push_buttons' "push the red, then the cyan button" needs
    it: the first press is the first colour."""
    return [t for c, words in enumerate(instruction_clauses(text)) for w in words for t in (w, f"{c}:{w}")]


def token_bin(token: str, vocabulary: int) -> int:
    """The hashed id of one token (sha256: stable across processes and machines)."""
    return int.from_bytes(hashlib.sha256(token.encode()).digest()[:4], "little") % vocabulary


def instruction_words(text: str, vocabulary: int) -> list[int]:
    """Hashed ids of an instruction's tokens."""
    return [token_bin(t, vocabulary) for t in instruction_tokens(text)]


class _Block(nn.Module):
    """3x3 convolution, group norm, GELU."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.GroupNorm(4, c_out), nn.GELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _Stage(nn.Module):
    """One RVT stage: three rendered views -> one heatmap per view.

    A shared convolutional encoder takes each view from S to (S/4)^2 tokens; transformer layers
    mix the tokens within each view, then across the three views; a decoder with skip
    connections upsamples them back to S.
    """

    def __init__(self, config: RVTConfig):
        super().__init__()
        c, w, s = config.channels, config.width, config.image_size
        self.size, self.channels = s, c
        self.tokens_per_view = (s // 4) ** 2
        self.in_channels = 10 + config.colour_clauses
        self.enc0 = _Block(self.in_channels, c)
        self.enc1 = _Block(c, 2 * c)
        # FiLM of both encoder blocks by the context (instruction, proprioception, k): "the red
        # block" is a product of a pixel's colour and a word, which an added context cannot
        # express before attention. Starts as the identity.
        self.film = nn.Linear(w, 2 * (c + 2 * c))
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self.to_tokens = nn.Conv2d(2 * c, w, 2, stride=2)
        self.position_embedding = nn.Parameter(torch.zeros(3 * self.tokens_per_view, w))
        nn.init.normal_(self.position_embedding, std=0.02)

        def layer() -> nn.TransformerEncoderLayer:
            return nn.TransformerEncoderLayer(w, config.heads, 4 * w, dropout=0.0, batch_first=True, norm_first=True)

        self.within = nn.ModuleList(layer() for _ in range(config.within_view_layers))
        self.across = nn.ModuleList(layer() for _ in range(config.cross_view_layers))
        self.up = nn.ConvTranspose2d(w, 2 * c, 2, stride=2)
        self.dec1 = _Block(4 * c, c)
        self.dec0 = _Block(2 * c, c)
        self.heatmap = nn.Conv2d(c, 1, 1)

    def forward(self, views: torch.Tensor, context: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(B, 3, 10 + colour_clauses, S, S) views, (B, W) context -> heatmap logits (B, 3, S, S), decoder
        features (3B, C, S, S), tokens (B, 3, T, W)."""
        b, s, t = views.shape[0], self.size, self.tokens_per_view
        c = self.channels
        film = self.film(context).repeat_interleave(3, dim=0)[:, :, None, None]  # per view
        scale0, shift0, scale1, shift1 = film.split([c, c, 2 * c, 2 * c], dim=1)
        x0 = self.enc0(views.reshape(b * 3, self.in_channels, s, s)) * (1 + scale0) + shift0
        x1 = self.enc1(F.max_pool2d(x0, 2)) * (1 + scale1) + shift1
        tokens = self.to_tokens(x1).flatten(2).transpose(1, 2).reshape(b, 3 * t, -1)
        tokens = (tokens + self.position_embedding + context[:, None, :]).reshape(b * 3, t, -1)
        for layer in self.within:
            tokens = layer(tokens)
        tokens = tokens.reshape(b, 3 * t, -1)
        for layer in self.across:
            tokens = layer(tokens)
        side = s // 4
        grid = tokens.reshape(b * 3, t, -1).transpose(1, 2).reshape(b * 3, -1, side, side)
        y1 = self.dec1(torch.cat([self.up(grid), x1], dim=1))
        y0 = self.dec0(torch.cat([F.interpolate(y1, scale_factor=2.0), x0], dim=1))
        return self.heatmap(y0).reshape(b, 3, s, s), y0, tokens.reshape(b, 3, t, -1)


class RVTPolicy(KeyframePolicy):
    config_class = RVTConfig

    def __init__(self, config: RVTConfig):
        super().__init__(config)
        c, w = config.channels, config.width
        low, high = torch.tensor(config.scene_low), torch.tensor(config.scene_high)
        self.register_buffer("scene_centre", (low + high) / 2)
        self.register_buffer("scene_half", ((high - low) / 2).max().reshape(1))  # m per cube unit
        # The bins' frame: the hand times C (eril.policy.rvt.rotation), away from gimbal lock.
        self.register_buffer("rotation_offset", frame_offset(config.rotation_frame_x), persistent=False)
        words = torch.zeros(max(config.num_variations, 1), config.vocabulary)
        for v, text in enumerate(config.descriptions[: config.num_variations]):
            for word in instruction_words(text, config.vocabulary):
                words[v, word] = 1.0
        self.register_buffer("instruction_bag", words)
        # The words of each clause (padded with the id `vocabulary`), for the colour prototypes.
        texts = config.descriptions[: config.num_variations]
        clauses = [instruction_clauses(t)[: config.colour_clauses] for t in texts]
        longest = max([len(w) for cs in clauses for w in cs], default=1)
        ids = torch.full((max(config.num_variations, 1), config.colour_clauses, longest), config.vocabulary)
        for v, cs in enumerate(clauses):
            for i, clause in enumerate(cs):
                ids[v, i, : len(clause)] = torch.tensor([token_bin(w, config.vocabulary) for w in clause])
        self.register_buffer("clause_words", ids)
        self.word_colour = nn.Embedding(config.vocabulary + 1, 3)
        self.word_weight = nn.Embedding(config.vocabulary + 1, 1)
        nn.init.constant_(self.word_colour.weight, 0.5)
        nn.init.zeros_(self.word_weight.weight)
        with torch.no_grad():  # colour names start at their colour and outweigh the other words
            for name, rgb in COLOUR_NAMES.items():
                self.word_colour.weight[token_bin(name, config.vocabulary)] = torch.tensor(rgb)
                self.word_weight.weight[token_bin(name, config.vocabulary)] = 5.0
        self.instruction = nn.Linear(config.vocabulary, w)
        hand = 6 if config.hand_rotation else 0  # two columns of the hand's rotation matrix
        self.proprio1 = nn.Linear(3 + hand + config.max_key_actions, w)
        self.proprio2 = nn.Linear(3 + hand + config.max_key_actions, w)
        self.stage1 = _Stage(config)
        self.stage2 = _Stage(config)
        if config.stage1_prior:  # how much stage 2 trusts stage 1 (learned, from a product of the two)
            self.stage1_prior_weight = nn.Parameter(torch.ones(1))
        pooled = 3 * (c + w) + hand  # per view: heatmap-pooled decoder features + max-pooled tokens
        if config.axis_cue_slabs_m:
            pooled += axis_cue_size(len(config.axis_cue_slabs_m) - 1, config.axis_cue_bins)
        gates = 3 if config.hand_rotation else 0  # per Euler axis: how much to keep the hand's angle
        # per slab and way (the hand's x along the object's axis or across it): how much to turn
        # the hand about z onto it
        gates += self.axis_prior_gates
        self.action_head = nn.Sequential(
            nn.Linear(pooled, 2 * w), nn.GELU(), nn.Linear(2 * w, 3 * config.rotation_bins + 2 + gates)
        )
        if gates:  # start with no prior: the gates are learned from zero
            last = self.action_head[-1]
            nn.init.zeros_(last.weight[-gates:])
            nn.init.zeros_(last.bias[-gates:])
        if config.rotation_chain:  # y's bins given x's, z's given both (see the rotation module)
            self.rotation_chain = RotationChain(2 * w, w, config.rotation_bins)

    @property
    def axis_prior_gates(self) -> int:
        config = self.config
        return len(AXIS_PRIOR_WAYS) * (len(config.axis_cue_slabs_m) - 1) if config.axis_cue_prior else 0

    # ------------------------------------------------------------------ geometry
    def to_cube(self, xyz: torch.Tensor) -> torch.Tensor:
        return (xyz - self.scene_centre) / self.scene_half

    def from_cube(self, cube: torch.Tensor) -> torch.Tensor:
        return cube * self.scene_half + self.scene_centre

    def _augmentation(self, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Random yaw [rad] and translation [cube units] per sample (identity outside training).

        Drawn on the CPU generator, then moved: the same seed augments alike on every device."""
        config, dev = self.config, self.scene_centre.device
        if not self.training or (config.augment_yaw_deg <= 0 and config.augment_translation_m <= 0):
            return torch.zeros(batch_size, device=dev), torch.zeros(batch_size, 3, device=dev)
        yaw = (torch.rand(batch_size) * 2 - 1) * math.radians(config.augment_yaw_deg)
        shift = (torch.rand(batch_size, 3) * 2 - 1) * (config.augment_translation_m / float(self.scene_half))
        return yaw.to(dev), shift.to(dev)

    @staticmethod
    def _rotate_z(xyz: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        while cos.dim() < xyz.dim() - 1:
            cos, sin = cos[:, None], sin[:, None]
        x, y, z = xyz.unbind(-1)
        return torch.stack([cos * x - sin * y, sin * x + cos * y, z], dim=-1)

    # ------------------------------------------------------------------ network
    def forward(self, batch: dict[str, torch.Tensor]) -> PolicyOutput:
        config = self.config
        cloud = batch["point_cloud"].float()
        b, s, zoom = cloud.shape[0], config.image_size, config.zoom
        yaw, shift = self._augmentation(b)
        xyz = self._rotate_z(self.to_cube(cloud[..., :3]), yaw) + shift[:, None, :]
        rgb = cloud[..., 3:6]
        tcp = self._rotate_z(self.to_cube(batch["robot_state"][:, 14:17].float()), yaw) + shift
        k = F.one_hot(batch["k"].long().clamp(0, config.max_key_actions - 1), config.max_key_actions).float()
        hand: list[torch.Tensor] = []  # the hand's orientation, turned by the same yaw as the cloud
        if config.hand_rotation:
            hand_quat = quat_multiply(axis_quat(yaw, 2), batch["robot_state"][:, 17:21].float())
            hand_matrix = quat_xyzw_to_matrix(hand_quat)
            hand.append(hand_matrix[..., :2].reshape(b, 6))
        variation = batch["variation"].long().clamp(0, self.instruction_bag.shape[0] - 1)
        instruction = self.instruction(self.instruction_bag[variation])

        prototypes = self._colour_prototypes(variation)

        # Stage 1: the whole scene.
        context1 = instruction + self.proprio1(torch.cat([tcp, *hand, k], dim=-1))
        views1 = self._with_colour_match(render_views(torch.cat([xyz, rgb], dim=-1), s), prototypes)
        logits1, _, _ = self.stage1(views1, context1)
        log_probs1 = view_log_probs(logits1)
        coarse, _ = decode_position(log_probs1, config.decode_window, config.decode_temperature)
        # Stage 2: zoomed around stage 1's point; in training around the target + noise (RVT-2).
        if self.training and "action" in batch:
            centre = self._augmented_target(batch["action"], yaw, shift)
            noise = (torch.rand(b, 3) * 2 - 1).to(xyz.device) * (config.stage2_noise_m / float(self.scene_half))
            centre = (centre + noise).detach()
        else:
            centre = coarse
        xyz2 = (xyz - centre[:, None, :]) * zoom
        context2 = instruction + self.proprio2(torch.cat([(tcp - centre) * zoom, *hand, k], dim=-1))
        views2 = render_views(torch.cat([xyz2, rgb], dim=-1), s, far_side=config.stage2_far_side)
        views2 = self._with_colour_match(views2, prototypes)
        logits2, y0, tokens = self.stage2(views2, context2)
        if config.stage1_prior:  # stage 1's belief as the prior (detached: stage 1 learns from its own loss)
            logits2 = logits2 + self.stage1_prior_weight * zoom_maps(log_probs1.detach(), centre, zoom)
        log_probs2 = view_log_probs(logits2)
        fine, _ = decode_position(log_probs2, config.decode_window, config.decode_temperature)

        # Rotation and flags from stage 2: features under each view's heatmap, and max-pooled tokens.
        probs = log_probs2.exp().reshape(b * 3, 1, s * s)
        if config.head_pool_detached:  # the head's losses do not move the heatmaps (RVT-2 pools at a point)
            probs = probs.detach()
        at_action = (probs * y0.flatten(2)).sum(-1).reshape(b, -1)
        cue, axes = self._axis_cue(xyz, centre, shift)
        features = torch.cat([at_action, tokens.amax(dim=2).reshape(b, -1), *hand, *cue], dim=-1)
        hidden = self.action_head[1](self.action_head[0](features))
        head = self.action_head[2](hidden)
        nbins = config.rotation_bins
        rotation_logits = head[:, : 3 * nbins].reshape(b, 3, nbins)
        if config.hand_rotation:
            # log of a von Mises bump at the hand's angles (0 there), times a learned gate per axis
            hand_angles = matrix_to_euler_xyz(quat_xyzw_to_matrix(self._to_bin_frame(hand_quat)))  # (B, 3)
            bump = torch.cos(self._bin_centres() - hand_angles[..., None]) - 1.0  # (B, 3, bins)
            # Near gimbal lock (pitch +-90 deg; with the frame's offset no demo goes there) the x
            # and z angles are split arbitrarily and swing with tiny turns: fade their bumps out
            # there (cos^2 pitch).
            fade = torch.cos(hand_angles[:, 1]) ** 2
            gates = head[:, 3 * nbins + 2 : 3 * nbins + 5] * torch.stack([fade, torch.ones_like(fade), fade], dim=-1)
            rotation_logits = rotation_logits + gates[..., None] * config.keep_angle_kappa * bump
        # The expert's bins in the augmented frame: the loss's targets, and in training what the
        # chain conditions on (teacher forcing).
        target_bins = None
        if "action" in batch:
            target = quat_multiply(axis_quat(yaw, 2), batch["action"][:, 3:7].float())
            target_bins = euler_bins(self._to_bin_frame(target), nbins)
        if config.rotation_chain:
            rotation_logits = self.rotation_chain(hidden, rotation_logits, target_bins if self.training else None)
        if config.axis_cue_prior:  # on z, given x and y (the expert's in training, as the chain's)
            if self.training and target_bins is not None:
                xy_angles = self._bin_centres()[target_bins[:, :2]]
            else:
                xy_angles = self._circular_angles(rotation_logits)[:, :2]
            bump, weight = self._axis_prior(xy_angles.detach(), *axes)  # (B, P, bins), (B, P)
            gates = head[:, 3 * nbins + 5 :] * weight
            z = rotation_logits[:, 2] + config.keep_angle_kappa * (gates[..., None] * bump).sum(1)
            rotation_logits = torch.stack([rotation_logits[:, 0], rotation_logits[:, 1], z], dim=1)

        # Back from the augmented cube to the world: undo the shift, then the yaw.
        position = self.from_cube(self._rotate_z(centre + fine / zoom - shift, -yaw))
        quaternion = self._from_bin_frame(self._circular_angles(rotation_logits), yaw)
        return PolicyOutput(
            position=position,
            quaternion=quaternion,
            gripper_logit=head[:, 3 * nbins],
            collision_logit=head[:, 3 * nbins + 1],
            features=features,
            extras={
                "log_probs1": log_probs1,
                "log_probs2": log_probs2,
                "centre": centre,
                "rotation_logits": rotation_logits,
                "rotation_bins": target_bins,
                "yaw": yaw,
                "shift": shift,
            },
        )

    def _axis_cue(
        self, xyz: torch.Tensor, centre: torch.Tensor, shift: torch.Tensor
    ) -> tuple[list[torch.Tensor], tuple[torch.Tensor, ...]]:
        """The object-axis cue around stage 2's point (none if off), from the augmented cube's
        cloud, and each slab's axis (2 theta [rad], anisotropy r; (B, S) each) for the prior."""
        config = self.config
        if not config.axis_cue_slabs_m:
            return [], ()
        half = self.scene_half
        table = (config.table_top_z - self.scene_centre[2]) / half + shift[:, 2]  # cube units
        height = (xyz[..., 2] - table[:, None]) * half  # m
        xy = (xyz[..., :2] - centre.detach()[:, None, :2]) * half  # m
        two_theta, r, mass = slab_axes(xy, height, config.axis_cue_slabs_m, config.axis_cue_sigma_m)
        cue = axis_features(two_theta, r, mass, config.axis_cue_bins, config.axis_cue_kappa)
        return [cue], ((two_theta, r) if config.axis_cue_prior else ())

    @torch.no_grad()
    def _axis_prior(
        self, xy_angles: torch.Tensor, two_theta: torch.Tensor, r: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Von Mises bumps on the z angle's bins where the hand's x axis lies along each slab's
        object axis (or across it: :data:`AXIS_PRIOR_WAYS`), at either end of it.

        ``xy_angles`` (B, 2) [rad]: the x and y Euler angles of the bins' frame already chosen
        (the rotation is decoded as a chain: z last). With them the z angle c that puts the
        hand's x axis at yaw psi is psi - yaw(Ry(b) Rx(a) C^-1 e_x): a turn of the world about z
        moves c alone. An axis has two ends and the cloud does not say which one the demos
        take (sweep's broom: the brush's end; the nearer one to the hand in 2 of 4 demos), so
        each bump has two peaks, 180 deg apart, (cos 2(phi - c) - 1) / 4 (as wide as the
        keep-angle prior's), and the head's own z logits choose between them. Returns the
        log-bumps (B, P, bins) (P = slabs x ways) and their weights (B, P): the slab's
        anisotropy r times how horizontal the hand's x axis is (its yaw means nothing when
        vertical)."""
        b, slabs = r.shape
        ways = torch.tensor(AXIS_PRIOR_WAYS, device=r.device)
        psi = two_theta[..., None] / 2 + ways  # (B, S, W)
        # The hand's x axis in the bins' frame (C^-1 e_x), then turned by the chosen x and y angles.
        offset = self.rotation_offset
        inverse = torch.cat([-offset[:3], offset[3:]])
        hand_x_in_bins = quat_xyzw_to_matrix(inverse)[:, 0]
        tilt = quat_multiply(axis_quat(xy_angles[:, 1], 1), axis_quat(xy_angles[:, 0], 0))  # Ry(b) Rx(a)
        v = quat_xyzw_to_matrix(tilt) @ hand_x_in_bins  # (B, 3)
        c = psi - torch.atan2(v[:, 1], v[:, 0])[:, None, None]
        bump = (torch.cos(2 * (self._bin_centres() - c.reshape(b, -1, 1))) - 1.0) / 4  # (B, P, bins)
        weight = r[..., None] * v[:, :2].norm(dim=-1)[:, None, None]
        return bump, weight.expand(b, slabs, len(ways)).reshape(b, -1)

    def _colour_prototypes(self, variation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per sample and clause: the weighted RGB prototype of its words (B, C, 3), and whether
        the clause exists (B, C)."""
        ids = self.clause_words[variation]  # (B, C, L)
        pad = ids == self.config.vocabulary
        weights = self.word_weight(ids)[..., 0].masked_fill(pad, float("-inf"))
        present = ~pad.all(dim=-1)
        weights = torch.softmax(weights.masked_fill(~present[..., None], 0.0), dim=-1)
        return (weights[..., None] * self.word_colour(ids)).sum(dim=-2), present

    def _with_colour_match(self, views: torch.Tensor, prototypes: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        """Views (B, 3, 10, S, S) with one more channel per clause: exp(-|rgb - prototype|^2 /
        2 sigma^2) on the pixels that hold a point, 0 elsewhere and for absent clauses."""
        if not self.config.colour_clauses:
            return views
        colour, present = prototypes
        rgb = views[:, :, 3:6]  # (B, 3, 3, S, S)
        occupied = (views[:, :, 6:7] > -1.0).float()
        distance = ((rgb[:, :, None] - colour[:, None, :, :, None, None]) ** 2).sum(dim=3)  # (B, 3, C, S, S)
        match = torch.exp(-distance / (2 * self.config.colour_sigma**2)) * occupied
        match = match * present[:, None, :, None, None].float()
        return torch.cat([views, match], dim=2)

    def _augmented_target(self, action: torch.Tensor, yaw: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """The expert's target position in the (augmented) stage-1 cube."""
        return self._rotate_z(self.to_cube(action[:, :3].float()), yaw) + shift

    def _to_bin_frame(self, quaternion: torch.Tensor) -> torch.Tensor:
        """A hand's xyzw quaternion (B, 4), in the augmented frame, as the bins' frame's: q C."""
        return quat_multiply(quaternion, self.rotation_offset.expand_as(quaternion))

    def _from_bin_frame(self, angles: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
        """The bins' Euler angles (B, 3) [rad] -> the hand's xyzw quaternion in the world: undo C,
        then the augmentation's yaw."""
        offset = self.rotation_offset.expand(angles.shape[0], 4)
        inverse = torch.cat([-offset[:, :3], offset[:, 3:]], dim=-1)
        return quat_multiply(axis_quat(-yaw, 2), quat_multiply(euler_xyz_to_quat(angles), inverse))

    def _bin_centres(self) -> torch.Tensor:
        n = self.config.rotation_bins
        return (torch.arange(n, device=self.scene_centre.device) + 0.5) * (2 * math.pi / n) - math.pi

    def _circular_angles(self, rotation_logits: torch.Tensor) -> torch.Tensor:
        """(B, 3, bins) -> (B, 3) angles [rad]: circular expectation over the bins within
        ``rotation_window`` of each axis's argmax bin (bins 0 and 71 are neighbours)."""
        n, w = self.config.rotation_bins, self.config.rotation_window
        best = rotation_logits.argmax(-1)  # (B, 3)
        index = (best[..., None] + torch.arange(-w, w + 1, device=best.device)) % n  # (B, 3, 2w + 1)
        weights = torch.softmax(rotation_logits.gather(-1, index), dim=-1)
        phi = self._bin_centres()[index]
        return torch.atan2((weights * torch.sin(phi)).sum(-1), (weights * torch.cos(phi)).sum(-1))

    def decode_hard(self, output: PolicyOutput) -> tuple[torch.Tensor, torch.Tensor]:
        """RVT's non-differentiable decoding of an output: stage 2's argmax voxel centre [m] and
        the argmax bins' Euler angles as a quaternion."""
        extras = output.extras
        _, voxel = decode_position(extras["log_probs2"], 0, 1.0)
        cube = extras["centre"] + voxel / self.config.zoom
        position = self.from_cube(self._rotate_z(cube - extras["shift"], -extras["yaw"]))
        angles = self._bin_centres()[extras["rotation_logits"].argmax(-1)]
        return position, self._from_bin_frame(angles, extras["yaw"])

    # ------------------------------------------------------------------ loss
    def imitation_loss(self, output: PolicyOutput, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        config = self.config
        extras = output.extras
        target = batch["action"].float()
        yaw, shift = extras["yaw"], extras["shift"]
        cube_target = self._augmented_target(target, yaw, shift)
        translation = 0.0
        for cube, log_probs in (
            (cube_target, extras["log_probs1"]),
            ((cube_target - extras["centre"]) * config.zoom, extras["log_probs2"]),
        ):
            heat = target_heatmaps(cube, config.image_size, config.heatmap_sigma_px)
            translation = translation - (heat * log_probs).sum(dim=(-2, -1)).mean()
        n = config.rotation_bins
        rotation = F.cross_entropy(extras["rotation_logits"].reshape(-1, n), extras["rotation_bins"].reshape(-1)) * 3
        gripper = F.binary_cross_entropy_with_logits(output.gripper_logit, target[:, 7])
        collision = F.binary_cross_entropy_with_logits(output.collision_logit, target[:, 8])
        loss = translation + rotation + gripper + collision
        with torch.no_grad():
            error = (output.position - target[:, :3]).norm(dim=-1).mean()
            target_q = target[:, 3:7] / target[:, 3:7].norm(dim=-1, keepdim=True)
            dot = (output.quaternion * target_q).sum(-1).abs().clamp(max=1.0)
            rotation_error = torch.rad2deg(2 * torch.acos(dot)).mean()
        parts = {
            "translation": translation.item(),
            "rotation": rotation.item(),
            "gripper": gripper.item(),
            "collision": collision.item(),
            "position_error_m": error.item(),
            "rotation_error_deg": rotation_error.item(),
        }
        return loss, parts
