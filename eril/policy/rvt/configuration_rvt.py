"""Configuration of :class:`~eril.policy.rvt.modeling_rvt.RVTPolicy`.

The default sizes are what trains on 2 CPU cores (see the modeling module's docstring for the
measurements behind them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from eril.policy.base import PolicyConfig, PolicyConfigError
from eril.sim.scene import TABLE_TOP_Z, WORKSPACE_MAX, WORKSPACE_MIN

# Height slabs above the table [m] for the object-axis cue, as it was measured (see
# ``RVTConfig.axis_cue_slabs_m``): the table plane out, a handle, what stands on the table, a hand above.
AXIS_CUE_SLABS_M = [0.003, 0.02, 0.05, 0.12, 0.3]


@dataclass
class RVTConfig(PolicyConfig):
    type: ClassVar[str] = "rvt"
    # A step costs ~100x a state policy's: small batches, and a time budget for the one training
    # of all tasks (84 min: 12 tasks x 7 min), with the learning rate decayed over that budget
    # (measured, 75-min trainings side by side: validation position error 2.8 against 3.4 cm,
    # rotation 16.8 against 18.7 deg, success 37.3 against 34.0 %, +3.3 points [-0.7, +7.3]).
    bc_defaults: ClassVar[dict] = {
        "batch_size": 16,
        "max_epochs": 200,
        "patience": 50,
        "max_minutes": 84.0,
        "lr_schedule": "budget_cosine",
    }
    multitask: ClassVar[bool] = True  # one model for all tasks, as RVT and RVT-2
    saved_before: ClassVar[dict] = {
        "rotation_frame_x": [1.0, 0.0, 0.0],  # RVT's frame until 2026-12-22
        "stage2_far_side": False,  # until 2026-12-23
    }

    # Pixels and the robot's own state only: no object state (that is what makes it visual).
    inputs: list[str] = field(default_factory=lambda: ["robot_state", "variation", "k"])
    point_cloud_points: int = 4096
    descriptions: list[str] = field(default_factory=list)  # one instruction per variation
    scene_low: list[float] = field(default_factory=lambda: [float(v) for v in WORKSPACE_MIN])  # m
    scene_high: list[float] = field(default_factory=lambda: [float(v) for v in WORKSPACE_MAX])  # m
    image_size: int = 32  # px of each virtual view (top, front, right), in both stages
    channels: int = 16  # of the first convolution; doubled at the downsampling
    width: int = 64  # transformer width over the 3 x (image_size / 4)^2 tokens of a stage
    # RVT-2's coarse-to-fine: stage 2 re-renders the cloud zoomed by this factor around stage 1's
    # point (in training around the target, moved by up to stage2_noise_m: teacher forcing).
    zoom: float = 4.0
    stage2_noise_m: float = 0.05
    # Stage 2's heatmaps are logits added to stage 1's log-probabilities seen through the zoom
    # (times a learned weight, from 1): stage 2 corrects stage 1's belief rather than replacing
    # it. A target in free space (above a cup, a tool's grasp 30 cm from its tip) has nothing
    # in the zoomed views to place it by; alone, stage 2 then guessed, and made
    # stage 1's point worse (validation, 12 tasks: median 0.7-2.3 cm -> 1.7-4.1 cm there).
    stage1_prior: bool = True
    # Stage 2's views also draw what lies behind their zoomed cube (a camera's far plane at
    # infinity): 18 cm above the base cup (stack_cups), over the socket or a lid, the target's
    # +-12 cm cube holds nothing, but its top view then sees the cup or socket below.
    stage2_far_side: bool = True
    within_view_layers: int = 1
    cross_view_layers: int = 1
    heads: int = 4
    # Hashed bag of the instruction's words, each also tagged with its clause's ordinal (the order
    # of push_buttons' colours); 4096 bins: no two words of one task's instructions share a bin.
    vocabulary: int = 4096
    # Colour words grounded in pixels: every word learns an RGB prototype and a weight; each of
    # the instruction's first ``colour_clauses`` clauses gets the weighted prototype of its words,
    # and each view gets one channel per clause, how close each pixel's colour is to it (Gaussian,
    # ``colour_sigma`` in RGB units). A pretrained vision-language model would know "maroon"; we
    # can download none, and a colour learned through the heatmap alone was not learned (the
    # right one of light_bulb_in's two holders at chance, 47 %, after 18 single-task epochs).
    colour_clauses: int = 3
    colour_sigma: float = 0.15
    rotation_bins: int = 72  # per Euler angle: 5 deg, as RVT
    # y's bins scored given x's, z's given both (autoregressive), not RVT's independent argmaxes:
    # place_wine's two side grasps (y = +90 or -90 deg) mixed into an unreachable hand.
    rotation_chain: bool = True
    # The bins are Euler angles of the hand times a constant turn C whose x axis is this
    # direction of the hand's frame (eril.policy.rvt.rotation.frame_offset): "xyz" locks where
    # that axis is vertical. [1, 0, 0] is RVT's frame, locked in every side grasp (place_wine: 60 %
    # of its key actions). Over the 12 tasks' demos (targets and hands), [1, 1, -1] stays at
    # least 48 deg from the lock (99 % within a pitch of 42 deg); [1, 1, 1] 37 deg.
    rotation_frame_x: list[float] = field(default_factory=lambda: [1.0, 1.0, -1.0])
    # The hand's own orientation as proprioception (RVT-2 reads the gripper pose too). The demos
    # choose a block's or a shape's grasp yaw among its symmetric ones as the one nearest the
    # hand's, and keep the hand's yaw on the way down and up: without it those targets are
    # ambiguous. With it, the head also gates a von Mises prior (concentration
    # ``keep_angle_kappa``) at the hand's current Euler angles into the rotation logits, so
    # "keep the angle" is one number to learn rather than a map from angles to 72 bins.
    hand_rotation: bool = True
    keep_angle_kappa: float = 50.0
    # The principal axis of the cloud around stage 2's point, per slab of height above the table
    # (edges in m; :mod:`eril.policy.rvt.object_axis`), into the rotation and flag head: a yaw cue
    # for elongated objects (sweep's broom is grasped along its handle, 7.6 deg off without it).
    # Points weighted by a Gaussian of ``axis_cue_sigma_m`` in xy; the axis as a population code
    # over ``axis_cue_bins`` bins of 180 deg, of concentration ``axis_cue_kappa``. Off (empty) by
    # default: trained on all 12 tasks with AXIS_CUE_SLABS_M, sweep's grasp was read 5.2 deg off
    # instead of 7.6 but success did not move (-1.9 points [-4.5, +0.7], paired; README,
    # 2026-12-23 evening).
    axis_cue_slabs_m: list[float] = field(default_factory=list)
    # With the cue: also add to the z angle's logits von Mises bumps where the hand's x axis lies
    # along each slab's axis (or across it), given the x and y angles chosen before z, gated per
    # slab and way by the head (as the keep-angle prior; concentration ``keep_angle_kappa``). As a
    # feature alone the cue moved sweep's grasp from 7.6 to 5.2 deg where it holds 0.5 deg.
    # Off: trained on all 12 tasks it read the first grasp's yaw well (reach_and_drag 9.9 -> 4.0
    # deg offline) but made training unstable (loss spikes of 2-5x) and lost success (-8.8
    # points [-13.2, -4.3] on 4 tasks, paired; README, 2026-12-23 night).
    axis_cue_prior: bool = False
    axis_cue_sigma_m: float = 0.06
    axis_cue_bins: int = 36
    axis_cue_kappa: float = 10.0
    table_top_z: float = TABLE_TOP_Z  # m
    # The head pools stage 2's features under its heatmaps; detached, the rotation and flag
    # losses cannot reshape the heatmaps to suit the head (RVT-2 pools at one point, which
    # carries no gradient). The decoded position stays differentiable either way.
    head_pool_detached: bool = False
    heatmap_sigma_px: float = 1.5
    # Decoding: softmax over a (2w + 1)^3 window of voxels around the heatmaps' joint argmax, and a
    # circular expectation over +-w rotation bins around the argmax bin (differentiable in both).
    decode_window: int = 2
    decode_temperature: float = 1.0
    rotation_window: int = 2
    # SE(3) augmentation of cloud and target together (RVT-2: +-12.5 cm, yaw +-45 deg).
    augment_translation_m: float = 0.125
    augment_yaw_deg: float = 45.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if "task_state" in self.inputs:
            raise PolicyConfigError("the rvt policy is visual: it does not read task_state")
        if self.image_size % 4 or self.image_size < 8:
            raise PolicyConfigError(f"image_size must be a multiple of 4 and at least 8, got {self.image_size}")
        if self.zoom < 1.0:
            raise PolicyConfigError(f"zoom must be at least 1, got {self.zoom}")
        if self.point_cloud_points < 1:
            raise PolicyConfigError("the rvt policy reads a point cloud: point_cloud_points must be at least 1")
        if self.colour_clauses < 0 or self.colour_sigma <= 0:
            raise PolicyConfigError("colour_clauses must be at least 0 and colour_sigma positive")
        if self.width % self.heads:
            raise PolicyConfigError(f"width {self.width} must be divisible by heads {self.heads}")
        if len(self.rotation_frame_x) != 3 or not any(self.rotation_frame_x):
            raise PolicyConfigError(f"rotation_frame_x: 3 numbers not all 0, got {self.rotation_frame_x}")
        edges = self.axis_cue_slabs_m
        if edges and (len(edges) < 2 or any(b <= a for a, b in zip(edges[:-1], edges[1:], strict=True))):
            raise PolicyConfigError(f"axis_cue_slabs_m: at least 2 increasing heights (m) or none, got {edges}")
        if self.axis_cue_prior and not (edges and self.hand_rotation):
            raise PolicyConfigError("axis_cue_prior turns the hand: it needs axis_cue_slabs_m and hand_rotation")
        if edges and (self.axis_cue_sigma_m <= 0 or self.axis_cue_bins < 1):
            raise PolicyConfigError("axis_cue_sigma_m must be positive and axis_cue_bins at least 1")
        if len(self.scene_low) != 3 or len(self.scene_high) != 3:
            raise PolicyConfigError("scene_low and scene_high are 3 numbers each (m)")
