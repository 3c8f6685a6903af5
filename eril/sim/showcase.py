"""A pick-and-place in the bare scene: the simulation core end to end, no task code.

Used by ``eril demo`` (without ``--task``) and by the benchmarks: pick a box, carry it over a
wall (collision-checked, so the planner is used), place it and retreat.
"""

from __future__ import annotations

import numpy as np

from eril.sim import scene
from eril.sim.executor import ActionResult, PandaSim, SimConfig

BOX_START = (0.35, 0.15, scene.TABLE_TOP_Z + 0.025)
BOX_HALF = (0.02, 0.02, 0.025)
WALL_POS = (0.33, 0.0, scene.TABLE_TOP_Z + 0.15)
WALL_HALF = (0.12, 0.015, 0.15)
# (label, target xyz [m], gripper open, ignore collisions); orientation: gripper down.
PICK_AND_PLACE = (
    ("above box", (0.35, 0.15, 0.95), 1, 0),
    ("grasp box", (0.35, 0.15, 0.777), 0, 1),
    ("lift", (0.35, 0.15, 0.95), 0, 1),
    ("over the wall", (0.33, -0.2, 0.9), 0, 0),
    ("place", (0.33, -0.2, 0.778), 1, 1),
    ("retreat", (0.33, -0.2, 1.0), 1, 0),
)


def build_showcase_sim(seed: int = 0, config: SimConfig | None = None) -> PandaSim:
    spec = scene.new_scene_spec()
    scene.add_box(spec, "box", BOX_START, BOX_HALF, rgba=(0.85, 0.2, 0.2, 1), mass=0.5)
    scene.add_box(spec, "wall", WALL_POS, WALL_HALF, rgba=(0.3, 0.5, 0.8, 1), mass=None)
    sim = PandaSim(scene.compile_scene(spec, graspable=["box"]), config=config, seed=seed)
    sim.settle(50)
    return sim


def run_showcase(sim: PandaSim) -> list[tuple[str, np.ndarray, ActionResult]]:
    """Execute the pick-and-place; returns (label, 9-D action, result) per key action."""
    down = sim.observe().tcp_quaternion
    out = []
    for label, xyz, gripper_open, ignore in PICK_AND_PLACE:
        action = np.concatenate([xyz, down, [gripper_open, ignore]])
        out.append((label, action, sim.execute(action)))
    return out
