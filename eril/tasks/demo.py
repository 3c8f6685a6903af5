"""Scripted demonstrations, generated as RLBench generates them.

For each waypoint of the task: evaluate its pose (the task's hook), execute it as a key
action with the simulation core (straight line only if the waypoint says ``linear``,
collisions ignored if it says ``ignore_collisions``), recording every physics step, then
apply its gripper instruction. A demo whose success check fails, or whose waypoint cannot be
reached, is retried from a fresh seed (RLBench retries up to 10 times).

Any failure inside an attempt (an invalid waypoint, a path toppra cannot time, unstable
physics, or an unexpected exception from the libraries underneath) ends that attempt only:
it is retried, and the last attempt's reason is kept in :attr:`DemoRecord.failure`, so one bad
seed can never end the collection of a shard.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from eril.errors import failure_reason
from eril.sim.executor import ActionResult, PandaSim, SimConfig
from eril.sim.key_action import KeyAction
from eril.tasks.base import Task
from eril.tasks.registry import make_task

MAX_ATTEMPTS = 10


class _CallbackFailed(Exception):
    """A caller's ``before_action`` hook raised: its exception is the cause, re-raised as it is."""


@dataclass
class KeyActionRecord:
    """One executed key action of a demo: what the learning code needs about it."""

    k: int  # key-action index in the episode (the step-count feature)
    waypoint: str
    action: np.ndarray  # (9,) the key action a_k
    robot_state: np.ndarray  # (21,) s_k at the start of the key action
    task_state: np.ndarray  # task low-dim state at the start
    gripper_opening: float | None  # the demo's finer gripper command, if any
    linear_only: bool
    result: ActionResult


@dataclass
class DemoRecord:
    task: str
    variation: int
    seed: int  # the seed asked for
    attempt_seed: int  # the seed of the attempt that produced this record
    attempts: int
    success: bool
    key_actions: list[KeyActionRecord] = field(default_factory=list)
    failure: str | None = None  # why the last attempt failed
    wall_time: float = 0.0  # s

    @property
    def work(self) -> float:
        """Trajectory work E in J (paper Eq. 2)."""
        return float(sum(r.result.work for r in self.key_actions))

    @property
    def n_steps(self) -> int:
        return int(sum(r.result.n_steps for r in self.key_actions))


def attempt_seed(seed: int, attempt: int) -> int:
    """Seed of retry ``attempt`` of demo ``seed``: independent streams, stable across runs."""
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


class DemoRunner:
    """Builds a task's scene once and runs seeded demos in it."""

    def __init__(self, task: str | Task, sim_config: SimConfig | None = None):
        self.task = make_task(task) if isinstance(task, str) else task
        self.scene = self.task.build_scene()
        self.sim = PandaSim(self.scene, config=sim_config)

    def reset(self, variation: int, seed: int) -> None:
        self.task.reset(self.sim, variation, np.random.default_rng(seed))

    def run(
        self,
        variation: int,
        seed: int,
        max_attempts: int = MAX_ATTEMPTS,
        on_attempt: Callable[[int], None] | None = None,
        before_action: Callable[[int], None] | None = None,
    ) -> DemoRecord:
        """One successful demo (or a failed record after ``max_attempts``).

        ``on_attempt(attempt)`` is called before every attempt, ``before_action(k)`` before
        every key action (e.g. to render the cameras at the keyframe).
        """
        start = time.perf_counter()
        record = DemoRecord(self.task.name, variation, seed, seed, 0, False)
        for attempt in range(max_attempts):
            s = attempt_seed(seed, attempt)
            if on_attempt is not None:
                on_attempt(attempt)
            record = DemoRecord(self.task.name, variation, seed, s, attempt + 1, False)
            try:
                self.reset(variation, s)
                self.execute_waypoints(record, before_action)
                record.success = self.task.check_success(self.sim)
                if not record.success:
                    record.failure = "the success condition does not hold after the last waypoint"
            except _CallbackFailed as exc:
                # Not the demo's failure: the caller's own hook (cameras, snapshots) broke, and
                # recording that as a failed attempt would hide it behind a 0 % success dataset.
                raise exc.__cause__ from None
            except MemoryError:
                raise
            except Exception as exc:
                # One attempt's failure, recorded and retried, never the end of the shard.
                record.failure = failure_reason(exc, f"{self.task.name}: a demo attempt")
                record.success = False
            if record.success:
                break
        record.wall_time = time.perf_counter() - start
        return record

    def execute_waypoints(self, record: DemoRecord, before_action: Callable[[int], None] | None = None) -> None:
        """Execute the current episode's waypoints (after :meth:`reset`), appending to ``record``."""
        sim, task = self.sim, self.task
        command = 1.0  # gripper opening fraction; demos start open
        for k, wp in enumerate(task.waypoints(sim)):
            # After mj_step, body poses lag the state by one step: refresh them, so that a pose
            # hook sees the same world however the state was reached (replays are exact).
            mujoco.mj_kinematics(sim.model, sim.data)
            pos, quat = wp.pose()
            if wp.gripper is not None:  # None keeps the previous command
                command = float(wp.gripper)
            opening = None if command in (0.0, 1.0) else command  # a finer command, e.g. 10 % open
            action = KeyAction.from_array(
                np.concatenate([pos, quat, [float(command > 0.5), float(wp.ignore_collisions)]])
            )
            if before_action is not None:
                try:
                    before_action(k)
                except Exception as exc:
                    raise _CallbackFailed() from exc
            robot_state = sim.observe().to_vector()
            task_state = task.low_dim_state(sim).copy()
            result = sim.execute(action, linear_only=wp.linear, gripper_opening=opening)
            record.key_actions.append(
                KeyActionRecord(k, wp.name, action.to_array(), robot_state, task_state, opening, wp.linear, result)
            )
