"""Scripted-demo success and cost per task (issue acceptance: >= 95 % over 50 seeds).

Run: python benchmarks/bench_tasks.py [--tasks all|a,b] [--seeds 50]
Seed s uses variation (s * 7919) % num_variations, spreading seeds over the variations.
Prints a Markdown table: success after RLBench's retries, first-attempt success, mean key
actions per demo (and RLBench's), mean work [J], mean physics steps, wall seconds per demo.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from eril.tasks.demo import DemoRunner
from eril.tasks.registry import parse_task_list


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seeds", type=int, default=50)
    args = parser.parse_args()
    rows = []
    for name in parse_task_list(args.tasks):
        runner = DemoRunner(name)
        records = []
        t0 = time.perf_counter()
        for seed in tqdm(range(args.seeds), desc=name, leave=False):
            variation = (seed * 7919) % runner.task.num_variations
            records.append(runner.run(variation, seed))
        wall = (time.perf_counter() - t0) / args.seeds
        ok = [r for r in records if r.success]
        rows.append(
            (
                name,
                100.0 * len(ok) / len(records),
                100.0 * sum(r.success and r.attempts == 1 for r in records) / len(records),
                np.mean([len(r.key_actions) for r in ok]) if ok else float("nan"),
                runner.task.rlbench_keyframes,
                np.mean([r.work for r in ok]) if ok else float("nan"),
                np.mean([r.n_steps for r in ok]) if ok else float("nan"),
                wall,
            )
        )
        fails = [r.failure for r in records if not r.success]
        if fails:
            print(f"{name}: {len(fails)} failed demos, e.g. {fails[0]}")
    print()
    print("| task | success % | 1st-attempt % | keyframes | RLBench kf | work [J] | physics steps | s / demo |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.0f} | {r[2]:.0f} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.1f} | {r[6]:.0f} | {r[7]:.2f} |")


if __name__ == "__main__":
    main()
