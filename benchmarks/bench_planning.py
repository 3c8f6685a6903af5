"""Planning cost: deterministic (iteration-bounded) planner against the old time-bounded one.

    python -m benchmarks.bench_planning [--episodes 6] [--repeats 3] [--load 0]

For the planned key actions of place_wine_at_rack_location, turn_tap and stack_blocks demos,
the state before the action is restored and the action executed ``--repeats`` times with each
planner. Printed: milliseconds of planning (IK solutions + RRT-Connect + simplification) per
planned action, and how much the work of the same action from the same state varies across
repeats (the old planner stops on the clock: under load, or in another process, it can stop
elsewhere). ``--load N`` runs N busy-loop processes meanwhile. The old planner lives only here.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Callable, Sequence

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

import eril.sim.motion as motion
from eril.data.counterfactuals import SnapshotRecorder
from eril.robot import panda
from eril.sim import planner, snapshot
from eril.tasks.demo import DemoRunner

OLD_TIME_LIMIT, OLD_SIMPLIFY_TIME = 1.0, 0.2  # s: the old PlannerConfig


def old_plan_once(is_valid, start, goal, config) -> np.ndarray | None:
    """The previous planner: RRT-Connect for up to 1 s, simplification for up to 0.2 s (wall clock)."""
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
    solved = setup.solve(OLD_TIME_LIMIT)
    path = None
    if solved and str(setup.getLastPlannerStatus()) == "Exact solution":
        setup.simplifySolution(OLD_SIMPLIFY_TIME)
        geometric = setup.getSolutionPath()
        path = np.array([[geometric.getState(i)[j] for j in range(7)] for i in range(geometric.getStateCount())])
    return path


def old_plan_to_any(
    is_valid: Callable[[np.ndarray], bool], start: np.ndarray, goals: Sequence[np.ndarray], config, seed: int
) -> np.ndarray | None:
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)  # once per call, as before
    order = sorted(goals, key=lambda g: float(np.linalg.norm(g - start)))
    found = []
    for goal in order:
        if not is_valid(goal):
            continue
        path = old_plan_once(is_valid, start, goal, config)
        if path is not None:
            found.append(path)
            if len(found) >= config.tries:
                break
    return min(found, key=planner.path_length) if found else None


def planned_actions(task: str, episodes: int) -> tuple[DemoRunner, list]:
    runner = DemoRunner(task)
    items = []
    for e in range(episodes):
        recorder = SnapshotRecorder(runner)
        record = runner.run(
            e % runner.task.num_variations,
            1000 + e,
            on_attempt=recorder.on_attempt,
            before_action=recorder.before_action,
        )
        for ka in record.key_actions:
            if ka.result.motion == "planned":
                items.append((recorder.snapshots[ka.k], ka))
    return runner, items


def measure(runner: DemoRunner, items: list, repeats: int, plan_fn) -> tuple[float, list[float]]:
    """(ms of planning per planned action, per-action spread of work across repeats [J])."""
    motion.plan_to_any = plan_fn
    sim = runner.sim
    plan_s, spreads = 0.0, []
    for snap, ka in items:
        works = []
        for _ in range(repeats):
            snapshot.restore(sim, snap, runner.task)
            before = sim.stats.plan_s
            r = sim.execute(ka.action, linear_only=ka.linear_only, gripper_opening=ka.gripper_opening)
            plan_s += sim.stats.plan_s - before
            works.append(r.work)
        spreads.append(max(works) - min(works))
    motion.plan_to_any = planner.plan_to_any
    return 1000 * plan_s / max(1, len(items) * repeats), spreads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--load", type=int, default=0, help="busy-loop processes running meanwhile")
    parser.add_argument("--tasks", default="place_wine_at_rack_location,turn_tap,stack_blocks")
    args = parser.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        print(f"{'task':30s} {'planned':>7s} {'old ms':>8s} {'new ms':>8s} {'old spread J':>12s} {'new spread J':>12s}")
        for task in args.tasks.split(","):
            runner, items = planned_actions(task, args.episodes)
            if not items:
                print(f"{task:30s} no planned key actions in {args.episodes} demos")
                continue
            old_ms, old_spread = measure(runner, items, args.repeats, old_plan_to_any)
            new_ms, new_spread = measure(runner, items, args.repeats, planner.plan_to_any)
            print(
                f"{task:30s} {len(items):7d} {old_ms:8.1f} {new_ms:8.1f} "
                f"{max(old_spread):12.3f} {max(new_spread):12.3g}"
            )
    finally:
        for p in hogs:
            p.kill()
            p.wait()


if __name__ == "__main__":
    main()
