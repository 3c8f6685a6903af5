"""Joint-space motion planning with OMPL's RRT-Connect and MuJoCo collision checks.

As RLBench's EndEffectorPoseViaPlanning: several IK solutions of the target, sorted by joint
distance from the start, are planned to in turn; every found path is simplified, and the
shortest of up to ``tries`` paths is kept. Seeded through OMPL's RNG for repeatable plans.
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
    time_limit: float = 1.0  # s per RRT-Connect attempt
    tries: int = 3  # paths collected before keeping the shortest
    simplify_time: float = 0.2  # s
    resolution: float = 0.002  # fraction of the space's extent between motion checks


def path_length(path: np.ndarray) -> float:
    """Joint-space arc length in rad."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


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
    solved = setup.solve(config.time_limit)
    path = None
    if solved and str(setup.getLastPlannerStatus()) == "Exact solution":
        setup.simplifySolution(config.simplify_time)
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
    """Shortest collision-free path (N, 7) from ``start`` to one of ``goals``, or None."""
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    order = sorted(goals, key=lambda g: float(np.linalg.norm(g - start)))
    found: list[np.ndarray] = []
    for goal in order:
        if not is_valid(goal):
            continue
        path = _plan_once(is_valid, start, goal, config)
        if path is not None:
            found.append(path)
            if len(found) >= config.tries:
                break
    if not found:
        return None
    return min(found, key=path_length)
