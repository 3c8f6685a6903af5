"""Where the time of a parallel evaluation goes: worker start-up, units, idle tails; and what the
machine itself allows 2 processes right now.

Run: python benchmarks/profile_parallel.py --policy-dir DIR [--tasks push_buttons,turn_tap] [--episodes 10]

1. Calibration: a fixed CPU-bound loop (MuJoCo steps of a task scene) timed in 1 process, then in
   2 processes at once; their throughput ratio is the 2-process ceiling of this machine under its
   current load (another job on a core makes it about 1.3x, whatever eril does).
2. The evaluation with 1 and 2 workers (eril.parallel.run_units, as ``eril evaluate`` runs it),
   each unit timed inside its worker: time to the first unit (spawn + imports), busy time per
   worker, the idle tail (one worker done, the other still running), and the ratio.

Found (issue 13, 2-core machine with another job on one core: ceiling 1.02-1.14x): a spawned pool
process spent 2.2 s importing (torch 0.95 s, scipy.stats 0.6 s for intervals it never computes,
toppra 0.7 s) before its first unit while the main process sat idle; with 2 workers on a loaded
machine that start-up was the whole loss (2 workers 0.73-0.76x of 1). Now scipy.stats is imported
where intervals are computed and the main process runs units itself from the start (eril.parallel):
0.85-0.86x under the same load, 4 tasks x 20 episodes (18.0 s -> 15.5-15.9 s); idle tail 0.4 s over
16 units. The 2-core ratio itself needs an idle machine (see the ceiling line).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from pathlib import Path

from eril.evaluate.rollout import UnitJob, checkpoint_digest, plan_units, run_unit
from eril.parallel import ParallelConfig, run_units
from eril.tasks.registry import parse_task_list


def spin(seconds: float) -> float:
    """MuJoCo steps of a task scene for about ``seconds``; returns steps per second."""
    import mujoco

    from eril.tasks.env import TaskEnv

    env = TaskEnv("push_buttons")
    m, d = env.sim.model, env.sim.data
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            mujoco.mj_step(m, d)
        n += 200
    return n / (time.perf_counter() - t0)


def timed_unit(job: UnitJob) -> tuple[float, float, int, int]:
    """run_unit, timed: (start, end) wall clock [s since the epoch], worker pid, episodes."""
    start = time.time()
    _task, a, b, _records = run_unit(job)
    return start, time.time(), os.getpid(), b - a


def profile(jobs: list[UnitJob], workers: int) -> dict:
    t0 = time.time()
    spans = list(run_units(timed_unit, jobs, ParallelConfig(workers=workers), _init))
    wall = time.time() - t0
    by_pid: dict[int, list[tuple[float, float]]] = {}
    for start, end, pid, _ in spans:
        by_pid.setdefault(pid, []).append((start - t0, end - t0))
    first = min(s for s, _ in (x for v in by_pid.values() for x in v))
    ends = sorted(max(e for _, e in v) for v in by_pid.values())
    busy = {pid: sum(e - s for s, e in v) for pid, v in by_pid.items()}
    return {
        "wall": wall,
        "first_unit_s": first,
        "busy": sorted(busy.values()),
        "tail_s": ends[-1] - ends[0] if len(ends) > 1 else 0.0,
        "units": len(spans),
    }


def _init() -> None:
    import torch

    torch.set_num_threads(1)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--policy-dir", required=True)
    parser.add_argument("--tasks", default="push_buttons")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--unit-size", type=int, default=5)
    args = parser.parse_args()
    one = spin(2.0)
    with mp.get_context("spawn").Pool(2) as pool:
        two = sum(pool.map(spin, [2.0, 2.0]))
    print(f"calibration: 1 process {one:.0f} steps/s, 2 processes {two:.0f} steps/s together: ceiling {two / one:.2f}x")
    tasks = parse_task_list(args.tasks)
    policy_dir = Path(args.policy_dir).resolve()
    jobs = [
        UnitJob(str(policy_dir), checkpoint_digest(policy_dir / t), t, a, b, 0)
        for t, a, b in plan_units(tasks, args.episodes, args.unit_size)
    ]
    runs = {w: profile(jobs, w) for w in (1, 2)}
    for w, r in runs.items():
        busy = ", ".join(f"{b:.1f}" for b in r["busy"])
        print(
            f"{w} worker(s): {r['wall']:.1f} s wall, first unit after {r['first_unit_s']:.2f} s, busy per worker "
            f"[{busy}] s, idle tail {r['tail_s']:.1f} s, {r['units']} units"
        )
    print(f"ratio 1 -> 2 workers: {runs[1]['wall'] / runs[2]['wall']:.2f}x")


if __name__ == "__main__":
    main()
