"""Snapshots of the complete simulator state at a key action, to restore and execute from again.

What a later key action's outcome depends on, and so what a snapshot holds:

- physics: MuJoCo's integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``: time, qpos,
  qvel, act, constraint warm start, ctrl, applied forces, mocap, ``eq_active`` of the grasp welds,
  plugin and history state) - everything ``mj_step`` reads;
- the model fields that change during an episode: ``body_pos`` / ``body_quat`` (the task root
  and the task-placed static bodies at reset), ``geom_rgba`` (colour variations, buttons that
  turn green), ``eq_data`` (the relative pose a grasp weld was closed at);
- the executor: the objects held, the IK restarts' random generator, the episode seed and the
  plan counter (a plan's seed is derived from them);
- optionally an object's Python state (a task's attributes, e.g. the order in which buttons
  were pressed; its ``scene`` is shared, not copied).

Restoring then executing the same actions gives bit-identical work and final state (tested on
all 12 tasks in ``tests/sim/test_snapshot.py``). A snapshot is plain data (numpy arrays, dicts):
it pickles, so another process holding the same scene can restore it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from eril.sim.executor import PandaSim

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# Model arrays that tasks or the executor write during an episode (see the module docstring).
MODEL_FIELDS = ("body_pos", "body_quat", "geom_rgba", "eq_data")
# Attributes never copied from an object's Python state: the compiled scene is shared and static.
SHARED_ATTRIBUTES = frozenset({"scene"})


@dataclass
class Snapshot:
    """The state of a :class:`PandaSim` (and optionally a task) at one instant."""

    physics: np.ndarray  # mj_getState(STATE_SPEC)
    model_fields: dict[str, np.ndarray]
    held: list[str]
    rng_state: dict  # numpy bit-generator state of the executor's IK restarts
    seed: int  # the executor's episode seed
    plan_count: int  # plans made so far in the episode (seeds the next one)
    object_state: dict[str, Any] | None  # deep copy of the task's attributes, or None

    @property
    def time(self) -> float:
        """Simulation time [s] of the snapshot (the first entry of the physics state)."""
        return float(self.physics[0])


def take(sim: PandaSim, obj: Any | None = None) -> Snapshot:
    """Snapshot ``sim`` (and the attributes of ``obj``, e.g. the task, if given)."""
    m, d = sim.model, sim.data
    physics = np.empty(mujoco.mj_stateSize(m, STATE_SPEC))
    mujoco.mj_getState(m, d, physics, STATE_SPEC)
    state = None
    if obj is not None:
        state = {k: copy.deepcopy(v) for k, v in vars(obj).items() if k not in SHARED_ATTRIBUTES}
    return Snapshot(
        physics=physics,
        model_fields={name: getattr(m, name).copy() for name in MODEL_FIELDS},
        held=list(sim.held),
        rng_state=copy.deepcopy(sim.rng.bit_generator.state),
        seed=int(sim._seed),
        plan_count=int(sim._plan_count),
        object_state=state,
    )


def restore(sim: PandaSim, snap: Snapshot, obj: Any | None = None) -> None:
    """Put ``sim`` (and ``obj``'s attributes) back to ``snap``; the snapshot stays reusable.

    Raises ValueError if the snapshot was taken in a scene of another shape, or holds an
    object state and no object is given.
    """
    m, d = sim.model, sim.data
    size = mujoco.mj_stateSize(m, STATE_SPEC)
    if snap.physics.shape != (size,):
        raise ValueError(
            f"snapshot physics state has {snap.physics.shape[0]} values, this scene's has {size}: "
            "it was taken in another scene"
        )
    for name, value in snap.model_fields.items():
        field = getattr(m, name)
        if field.shape != value.shape:
            raise ValueError(f"snapshot model field {name} has shape {value.shape}, this scene's {field.shape}")
        field[...] = value
    mujoco.mj_setState(m, d, snap.physics, STATE_SPEC)
    # Derived quantities (poses, contacts) for observers; mj_step recomputes them from the state.
    mujoco.mj_forward(m, d)
    sim.held = list(snap.held)
    sim._update_held_mask()
    sim.rng.bit_generator.state = copy.deepcopy(snap.rng_state)
    sim._seed = snap.seed
    sim._plan_count = snap.plan_count
    if snap.object_state is not None:
        if obj is None:
            raise ValueError("the snapshot holds an object's (task's) state: pass the object to restore it into")
        for k, v in snap.object_state.items():
            setattr(obj, k, copy.deepcopy(v))
