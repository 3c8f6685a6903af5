"""Atypical executions injected into a dataset, with ground truth, to validate the filter.

An injected episode is the same seeded demo with one key action k executed atypically: the
arm first goes to a via point, then to the demo's own target, and the row of k holds the
metered sum of both motions (its action a_k is unchanged; the state after k is the demo's, so
later rows stay typical). Kinds of via point:

- ``detour``: 12-20 cm sideways and 10 cm up from the middle of the move (a roundabout path);
- ``collision``: the target's x, y at 1 cm below the table top, collisions ignored (the hand
  is driven into the table or the object under it: high torque for little motion);
- ``overshoot``: 6-10 cm past the target in a random direction (a perturbed waypoint).

:func:`inject_dataset` replaces a fraction of a collected dataset's successful episodes with
injected ones (rewriting their shards) and writes the ground truth to ``meta/injected.json``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from eril.data import schema
from eril.data.dataset import REQUIRED_KEY_ACTION_COLUMNS, load_episodes
from eril.errors import ErilError
from eril.robot import panda
from eril.sim.executor import ActionResult, StepTrace
from eril.sim.key_action import KeyAction
from eril.sim.scene import TABLE_TOP_Z, WORKSPACE_MAX, WORKSPACE_MIN
from eril.tasks.demo import DemoRecord, DemoRunner

KINDS = ("detour", "collision", "overshoot")


@dataclass(frozen=True)
class Injection:
    """Ground truth: key action ``k`` of ``episode`` of ``task`` was executed as ``kind``."""

    task: str
    episode: int
    k: int
    kind: str


def via_point(kind: str, start: np.ndarray, target: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """The via point (m, world) of an injected execution and whether it ignores collisions."""
    if kind == "detour":
        side = rng.normal(size=2)
        side = side / np.linalg.norm(side) * rng.uniform(0.12, 0.20)
        via = (start + target) / 2 + np.array([side[0], side[1], 0.10])
        ignore = False
    elif kind == "collision":
        via = np.array([target[0], target[1], TABLE_TOP_Z - 0.01])
        ignore = True
    elif kind == "overshoot":
        d = rng.normal(size=3)
        via = target + d / np.linalg.norm(d) * rng.uniform(0.06, 0.10)
        ignore = False
    else:
        raise ValueError(f"unknown injection kind {kind!r}; the kinds are {KINDS}")
    return np.clip(via, WORKSPACE_MIN, WORKSPACE_MAX), ignore


def _merge(first: ActionResult, second: ActionResult) -> ActionResult:
    """One key action's result from two consecutive executions (work, steps, motion summed)."""
    a, b = first.trace, second.trace
    trace = StepTrace(
        np.concatenate([a.q, b.q[1:]]),
        np.concatenate([a.tau, b.tau]),
        np.concatenate([a.qd, b.qd]),
        np.concatenate([a.fingers, b.fingers]),
        None if a.contact is None or b.contact is None else np.concatenate([a.contact, b.contact]),
        a.dt,
    )
    return dataclasses.replace(
        second,
        work=first.work + second.work,
        n_steps=first.n_steps + second.n_steps,
        joint_path_length=first.joint_path_length + second.joint_path_length,
        collided=first.collided or second.collided,
        trace=trace,
    )


def run_injected(
    runner: DemoRunner, variation: int, seed: int, k: int, kind: str, rng: np.random.Generator
) -> DemoRecord:
    """The demo of (variation, attempt seed ``seed``) with key action ``k`` executed as ``kind``.

    Raises :class:`ErilError` if an execution fails; the returned record may be unsuccessful.
    """
    sim = runner.sim
    execute = sim.execute
    current = [-1]

    def injected_execute(action, *, linear_only=False, gripper_opening=None, should_stop=None):
        if current[0] != k:
            return execute(action, linear_only=linear_only, gripper_opening=gripper_opening, should_stop=should_stop)
        target = action if isinstance(action, KeyAction) else KeyAction.from_array(action)
        start = sim.observe().tcp_position
        via, ignore = via_point(kind, start, target.position, rng)
        # Keep the gripper where it is on the way to the via point: only the arm's path changes.
        fraction = float(sim.data.ctrl[14]) / panda.FINGER_MAX
        via_action = np.concatenate([via, target.quaternion, [float(fraction > 0.5), float(ignore)]])
        first = execute(via_action, gripper_opening=fraction)
        second = execute(action, linear_only=linear_only, gripper_opening=gripper_opening, should_stop=should_stop)
        return _merge(first, second)

    record = DemoRecord(runner.task.name, variation, seed, seed, 1, False)
    sim.execute = injected_execute  # an instance attribute: only this runner's executor, only here
    try:
        runner.reset(variation, seed)
        runner.execute_waypoints(record, before_action=lambda i: current.__setitem__(0, i))
        record.success = runner.task.check_success(sim)
    finally:
        del sim.execute
    return record


def inject_dataset(
    root: str | Path, fraction: float = 0.08, seed: int = 0, kinds: Sequence[str] = KINDS, tries: int = 6
) -> list[Injection]:
    """Replace ``fraction`` of every task's successful episodes in ``root`` by injected ones.

    Each chosen episode gets one atypical key action (k and kind drawn from ``seed``; an
    injection whose demo fails is redrawn up to ``tries`` times, then the episode is left
    clean). Shards are rewritten in place; the list of injections is returned and written to
    ``root/meta/injected.json``.
    """
    from eril.data.collect import _episode_rows

    if not 0 < fraction < 1:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    root = Path(root)
    episodes = load_episodes(root)
    rng = np.random.default_rng(seed)
    injected: list[Injection] = []
    for task, eps in episodes.groupby("task", sort=True):
        ok = eps[eps["success"]]
        n = max(1, int(round(fraction * len(ok))))
        chosen = ok.iloc[np.sort(rng.choice(len(ok), size=n, replace=False))]
        runner = DemoRunner(task)
        replaced: dict[int, tuple[dict, dict]] = {}
        for i, ep in enumerate(chosen.itertuples()):
            kind = kinds[(len(injected) + i) % len(kinds)]
            for _ in range(tries):
                k = int(rng.integers(int(ep.n_key_actions)))
                try:
                    record = run_injected(runner, int(ep.variation), int(ep.attempt_seed), k, kind, rng)
                except ErilError:
                    continue
                if record.success and len(record.key_actions) == int(ep.n_key_actions):
                    record.seed, record.attempts = int(ep.seed), int(ep.attempts)
                    rows, episode_row, _ = _episode_rows(record, int(ep.episode), int(ep.seed))
                    replaced[int(ep.episode)] = (rows, episode_row)
                    injected.append(Injection(task, int(ep.episode), k, kind))
                    break
        for path in sorted((root / "data" / task).glob("shard-*.parquet")):
            _rewrite(root, path, root / "episodes" / task / path.name, replaced)
    meta = root / "meta" / "injected.json"
    meta.write_text(json.dumps([dataclasses.asdict(x) for x in injected], indent=2))
    return injected


def _rewrite(root: Path, data_path: Path, episodes_path: Path, replaced: dict[int, tuple[dict, dict]]) -> None:
    # A dataset collected before a column existed (tcp_detour, an energy measure) keeps it empty
    # (NaN) on its old rows; the replaced episodes' rows have every column.
    data = schema.read_table(data_path, schema.KEY_ACTION_SCHEMA, [*REQUIRED_KEY_ACTION_COLUMNS, "counterfactual"])
    data = data.to_pandas()
    eps = schema.read_table(episodes_path, schema.EPISODE_SCHEMA).to_pandas()
    hit = [e for e in replaced if (data["episode"] == e).any()]
    if not hit:
        return
    for e in hit:
        rows, episode_row = replaced[e]
        keep = data[(data["episode"] != e) | data["counterfactual"]]
        new = pd.DataFrame(rows)
        data = pd.concat([keep, new], ignore_index=True)
        for name, value in episode_row.items():
            if name != "wall_time":
                eps.loc[eps["episode"] == e, name] = value
    data = data.sort_values(["episode", "counterfactual", "k"], kind="stable")
    data = data.reindex(columns=schema.KEY_ACTION_SCHEMA.names)
    # Through the schema's writer, which keeps each shard's manifest (sha256) in agreement.
    schema.write_shard_table(
        root, data_path, pa.Table.from_pandas(data, schema=schema.KEY_ACTION_SCHEMA, preserve_index=False)
    )
    schema.write_shard_table(
        root, episodes_path, pa.Table.from_pandas(eps, schema=schema.EPISODE_SCHEMA, preserve_index=False)
    )


def ground_truth(root: str | Path) -> set[tuple[str, int, int]]:
    """(task, episode, k) of the injected atypical key actions of a dataset."""
    path = Path(root) / "meta" / "injected.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: {root} has no injected executions (see inject_dataset)")
    return {(x["task"], int(x["episode"]), int(x["k"])) for x in json.loads(path.read_text())}
