"""Configuration of :class:`~eril.policy.object_frame.modeling_object_frame.ObjectFramePolicy`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from eril.policy.base import PolicyConfig, PolicyConfigError


@dataclass
class ObjectFrameConfig(PolicyConfig):
    type: ClassVar[str] = "object_frame"

    hidden: int = 192
    layers: int = 3
    variation_embedding: int = 16  # size of the description's bag-of-words embedding
    # The language description of every variation: the policy reads the variation as the mean of
    # learned word embeddings, so that variations it never saw (50 colour orders of push_buttons
    # from 100 demos) are made of words it did; a one-hot per variation cannot generalise.
    descriptions: list[str] = field(default_factory=list)
    # Yaw symmetry of a body (rad) -> its frame is also offered canonicalised (the equivalent yaw
    # nearest the TCP's and the task root's): pi / 2 for a cube, 0 for a body of revolution.
    symmetries: dict[str, float] = field(default_factory=dict)
    # Also offer every symmetric body's frame turned to the equivalent yaw nearest its bearing
    # from the robot base (a round lid: the yaw that points at the base). A demo that grasps "along
    # the arm's reach" then holds a constant yaw in it, which neither the TCP's yaw nor the task
    # root's gives. Off: measured on close_jar (100 demos, training seeds 0-2, 34 episodes each)
    # 52.9 / 73.5 / 55.9 %, no better than without (61 % at seed 0 on another dataset): the demo
    # leaves the radial yaw in 55 % of scenes, to clear the other jar.
    radial_frames: bool = False
    # Also offer every symmetric body's frame turned to the equivalent yaw nearest the TCP's at
    # which the hand's footprint over the body (HAND_FOOTPRINT_HALF, the fingers across) clears
    # the other bodies' centres by clear_margin (or by the most, if none does): the demos turn a
    # round lid's grasp 30-47 deg off their preferred yaw where the hand would hit a jar, a
    # choice of the scene that the context-only frame scores cannot make and the residual did
    # not learn from 85 demos.
    clear_frames: bool = False
    clear_margin: float = 0.06  # m, footprint to another body's centre (a 4.5 cm jar + 1.5 cm)
    # Also offer, for the world, the task root and every body and point, a "held" frame that
    # places the held object rather than the TCP (see ObjectFramePolicy._held_offset). Off: at
    # seed 0 (34 paired scenes) place_wine 50 -> 79 %, light_bulb_in 71 -> 91 %, but stack_cups
    # 74 -> 32 %, turn_tap 100 -> 56 %; eril reproduce offers it as a baseline candidate instead.
    held_frames: bool = False
    # Held frames also turn the held object: a held frame's rotation is where the held body turns
    # to (its yaw taken modulo the body's symmetry, the equivalent nearest the prediction: the
    # wrist turns least), and the hand follows from how the body sits in it now; and held frames
    # are trained on where they put the object (their TCP shift uses the demo's rotation, not the
    # executed one, so a rotation error elsewhere does not count against a frame that places the
    # object right). The shape sorter's drop yaw (the shape aligned to its hole, the hand keeping
    # its grasp) is a constant in the sorter's frame this way and in no frame otherwise.
    held_rotation: bool = False
    residual_bound: float = 0.5  # the scene's correction stays within this (offset units: 5 cm; 6-D rotation)
    residual_penalty: float = 1.0  # L1 weight on the scene-dependent part of the offsets (units: 0.1 m)
    position_scale: float = 0.01  # m: a position error this large costs 1
    rotation_scale_deg: float = 5.0  # deg: a rotation error this large costs 1 (RVT-2's bins)
    offset_scale: float = 0.1  # m: the network's offsets are in units of this
    # Relaxed winner-take-all over frames: softmin temperature (loss units) and the share of the
    # (L1) loss every frame keeps, so that no frame is starved before it is any good.
    temperature: float = 1.0
    # Annealed: behaviour cloning starts at anneal_from (0: no annealing) and lowers the softmin's
    # temperature geometrically to ``temperature`` over anneal_epochs, so every frame learns its
    # best fit before the competition (an exact frame that starts 6 cm off, as the sorter's held
    # frame for the drop, is otherwise never learned: a frame fitting the demos' states within
    # 3 mm wins it at epoch 0 and keeps the gradient).
    anneal_from: float = 0.0
    anneal_epochs: int = 100
    # What the frames compete on, for the position and for the rotation: "base" (the context-only
    # prediction: a frame wins where the target is a fixed offset in it) or "mean" (of the base
    # and the base + scene residual: a rotation such as turn_tap's grasp yaw, centred in the
    # wrist's range, depends on where the arm is, which only the residual sees).
    position_select_on: str = "base"
    rotation_select_on: str = "mean"
    # A share of the position loss in the rotation frames' competition (a tie-break for frames
    # that also place the target). Measured at 0.1 on 50 paired episodes against 0:
    # place_shape_in_shape_sorter 28 -> 50 %, turn_tap 80 -> 96 %, light_bulb_in 75 -> 82 %, but
    # place_wine_at_rack_location 68 -> 22 %; 0 until that trade is understood.
    rotation_position_share: float = 0.0
    uniform_share: float = 0.2
    # After this many epochs, frames that place no training sample within the prune_above loss
    # (400 = 20 cm at 1 cm per unit) stop being computed (0: never prune).
    prune_after_epochs: int = 80
    prune_above: float = 400.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.anneal_from and (self.anneal_from < self.temperature or self.anneal_epochs < 1):
            raise PolicyConfigError(
                f"anneal_from ({self.anneal_from}) must be 0 (off) or at least temperature ({self.temperature}), "
                f"with anneal_epochs ({self.anneal_epochs}) at least 1"
            )
        if self.held_rotation and not self.held_frames:
            raise PolicyConfigError("held_rotation turns the held frames: it needs held_frames=True as well")
