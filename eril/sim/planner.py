"""Joint-space motion planning with OMPL's RRT-Connect and MuJoCo collision checks.

As RLBench's EndEffectorPoseViaPlanning: several IK solutions of the target, sorted by joint
distance from the start, are planned to in turn; every found path is simplified, and the
shortest of up to ``tries`` paths is kept.

Deterministic: nothing here reads the clock. RRT-Connect stops after a fixed number of
iterations and the simplifier after a fixed number of termination checks (OMPL's time-bounded
``solve(seconds)`` / ``simplifySolution(seconds)`` made the motion depend on machine load), and
OMPL's global seed generator is re-seeded before every attempt. OMPL logs "Random number
generation already started" when re-seeded, but it does re-seed the generator that seeds every
RNG created afterwards (``ompl::RNG`` instances take their seed from it at construction); every
attempt builds its own space, planner and simplifier, so every RNG it uses is created after the
re-seed and the attempt is a pure function of (start, goal, validity checker, seed). Tested in
``tests/sim/test_determinism.py`` across processes and under CPU load.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from eril.robot import panda

ou.setLogLevel(ou.LogLevel.LOG_NONE)


@dataclass(frozen=True)
class PlannerConfig:
    """Budgets are counts, not seconds, so that a plan does not depend on the machine's load."""

    max_iterations: int = 2000  # RRT-Connect iterations per attempt (about 1 s unloaded, the old time limit)
    tries: int = 3  # paths collected before keeping the shortest
    simplify_checks: int = 400  # termination checks the simplifier may make (it also stops when nothing improves)
    resolution: float = 0.002  # fraction of the space's extent between motion checks


def path_length(path: np.ndarray) -> float:
    """Joint-space arc length in rad."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def count_condition(limit: int) -> ob.PlannerTerminationCondition:
    """A termination condition that fires after ``limit`` evaluations (no clock, no thread).

    OMPL's one-argument ``PlannerTerminationCondition(fn)`` evaluates ``fn`` in the planner's own
    thread every time the planner asks, so the count is a pure function of the planning run.
    """
    calls = [0]

    def done() -> bool:
        calls[0] += 1
        return calls[0] > limit

    return ob.PlannerTerminationCondition(done)


def seed_ompl(seed: int) -> None:
    """Re-seed OMPL's seed generator (OMPL rejects 0, hence the +1)."""
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)


def _plan_once(
    is_valid: Callable[[np.ndarray], bool], start: np.ndarray, goal: np.ndarray, config: PlannerConfig
) -> np.ndarray | None:
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for j in range(7):
        bounds.setLow(j, float(panda.Q_MIN[j]))
        bounds.setHigh(j, float(panda.Q_MAX[j]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    buf = np.zeros(7)

    def checker(state) -> bool:
        for j in range(7):
            buf[j] = state[j]
        return bool(is_valid(buf))

    setup.setStateValidityChecker(checker)
    setup.getSpaceInformation().setStateValidityCheckingResolution(config.resolution)
    s, g = space.allocState(), space.allocState()
    for j in range(7):
        s[j], g[j] = float(start[j]), float(goal[j])
    setup.setStartAndGoalStates(s, g)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    solved = setup.solve(count_condition(config.max_iterations))
    path = None
    if solved and str(setup.getLastPlannerStatus()) == "Exact solution":
        # OMPL's simplify loop (shortcuts, B-spline smoothing, vertex reduction) runs until it
        # stops improving or the count runs out; its random choices come from its own seeded RNG.
        setup.simplifySolution(count_condition(config.simplify_checks))
        geometric = setup.getSolutionPath()
        path = np.array([[geometric.getState(i)[j] for j in range(7)] for i in range(geometric.getStateCount())])
        del geometric
    del setup, space, bounds, s, g
    return path


def plan_to_any(
    is_valid: Callable[[np.ndarray], bool],
    start: np.ndarray,
    goals: Sequence[np.ndarray],
    config: PlannerConfig,
    seed: int,
) -> np.ndarray | None:
    """Shortest collision-free path (N, 7) from ``start`` to one of ``goals``, or None.

    Deterministic in (is_valid, start, goals, config, seed): attempt i is seeded with
    ``seed`` and i, whatever ran before it in the process.
    """
    order = sorted(goals, key=lambda g: float(np.linalg.norm(g - start)))
    found: list[np.ndarray] = []
    for i, goal in enumerate(order):
        if not is_valid(goal):
            continue
        seed_ompl(int(np.random.SeedSequence([int(seed) % 2**63, i]).generate_state(1)[0]))
        path = _plan_once(is_valid, start, goal, config)
        if path is not None:
            found.append(path)
            if len(found) >= config.tries:
                break
    if not found:
        return None
    return min(found, key=path_length)
