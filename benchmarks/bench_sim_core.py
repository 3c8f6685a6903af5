"""Simulation-core speed: key-action execution vs bare mj_step, IK and planning times.

Run: python benchmarks/bench_sim_core.py [--repeats N]
Prints figures; asserts nothing. The ratio compares, in the same run and on the same scene
(the showcase: Panda, table, a box, a wall), physics steps per second of
  (a) the metered tracking loop (controller setpoints, mj_step, work meter, contact checks),
  (b) whole key actions (plus IK, collision checks, planning, toppra, gripper),
against bare mj_step.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim import scene
from eril.sim.executor import PandaSim
from eril.sim.ik import InverseKinematics
from eril.sim.showcase import build_showcase_sim, run_showcase


def bare_steps_per_second(sim: PandaSim, n: int) -> float:
    model, data = sim.model, mujoco.MjData(sim.model)
    data.qpos[:] = sim.data.qpos
    data.ctrl[:] = sim.data.ctrl
    mujoco.mj_forward(model, data)
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(model, data)
    return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    sim = build_showcase_sim(seed=0)
    bare = bare_steps_per_second(sim, 20000)
    steps, wall = 0, 0.0
    stats = None
    for r in range(args.repeats):
        sim = build_showcase_sim(seed=r)
        t0 = time.perf_counter()
        results = run_showcase(sim)
        wall += time.perf_counter() - t0
        steps += sum(res.n_steps for _, _, res in results)
        stats = sim.stats if stats is None else stats_sum(stats, sim.stats)
    loop_rate = stats.physics_steps / stats.physics_s
    whole_rate = steps / wall
    bare_after = bare_steps_per_second(sim, 20000)
    bare = 0.5 * (bare + bare_after)
    print(f"bare mj_step (same scene)          : {bare:10.0f} steps/s")
    print(f"metered tracking loop              : {loop_rate:10.0f} steps/s   ratio {loop_rate / bare:.2f}")
    print(f"whole key actions (IK, plan, ...)  : {whole_rate:10.0f} steps/s   ratio {whole_rate / bare:.2f}")
    n_actions = stats.actions
    print(
        f"per key action: {1000 * wall / n_actions:.1f} ms wall, of which straight-line IK + checks "
        f"{1000 * stats.path_s / n_actions:.1f} ms, planning {1000 * stats.plan_s / n_actions:.1f} ms, "
        f"toppra {1000 * stats.timing_s / n_actions:.1f} ms, physics {1000 * stats.physics_s / n_actions:.1f} ms"
    )

    ik = InverseKinematics(scene.ROBOT_BASE_POS)
    p0, r0 = ik.tcp_pose(panda.Q_START)
    rng = np.random.default_rng(0)
    times, iters = [], []
    for _ in range(200):
        target = p0 + rng.uniform([-0.1, -0.3, -0.6], [0.25, 0.3, -0.1])
        t0 = time.perf_counter()
        res = ik.solve(target, r0, panda.Q_START)
        times.append(time.perf_counter() - t0)
        iters.append(res.iterations)
    print(
        f"IK (6-D pose from the start pose): median {1000 * np.median(times):.2f} ms, {np.median(iters):.0f} iterations"
    )

    plan_times = []
    for seed in range(args.repeats):
        spec = scene.new_scene_spec()
        scene.add_box(spec, "wall", (0.35, 0.125, 1.1), (0.08, 0.02, 0.12), mass=None)
        wall_sim = PandaSim(scene.compile_scene(spec), seed=seed)
        quat = wall_sim.observe().tcp_quaternion
        wall_sim.execute(np.concatenate([[0.35, 0.3, 0.95], quat, [1, 0]]))
        plan_times.append(wall_sim.stats.plan_s)
    print(
        f"planning a blocked straight line (IK solutions + RRT-Connect + simplify): "
        f"median {1000 * np.median(plan_times):.0f} ms, max {1000 * np.max(plan_times):.0f} ms"
    )


def stats_sum(a, b):
    from dataclasses import fields

    return type(a)(**{f.name: getattr(a, f.name) + getattr(b, f.name) for f in fields(a)})


if __name__ == "__main__":
    main()
