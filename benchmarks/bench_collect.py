"""Collection throughput with 1 and 2 worker processes (issue target: 12 tasks x 100 demos
in under 20 minutes with 2 workers).

Run: python benchmarks/bench_collect.py [--tasks all] [--demos 10]
Collects the same episodes into temporary directories with 1 and with 2 workers (for each of
``--backends local,ray``), and prints wall time, episodes/min, physics steps/s, the scaling
ratio, whether the work labels are identical, and the projected time for the paper's 100 demos
per task.

With ``--counterfactuals 0,4,8``: one worker, the same episodes collected with K perturbed
actions (and the expert action) re-executed from each key action's snapshot; prints
episodes/min and seconds per counterfactual execution, (wall(K) - wall(0)) / executions.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.tasks.registry import parse_task_list


def counterfactual_cost(tasks: list[str], demos: int, ks: list[int]) -> None:
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            out = Path(tmp) / f"k{k}"
            config = CollectConfig(tasks=tasks, demos=demos, out=str(out), workers=1, shard_size=5, counterfactuals=k)
            r = collect(config, command="bench")
            rows = load_key_actions(out)
            n_cf = int(rows["counterfactual"].sum())
            walls[k] = r["wall_s"]
            invalid = int((rows["counterfactual"] & (rows["motion"] == "invalid")).sum())
            per_cf = (r["wall_s"] - walls[ks[0]]) / n_cf if n_cf and k != ks[0] else float("nan")
            print(
                f"K = {k}: {r['wall_s']:7.1f} s, {60 * r['episodes'] / r['wall_s']:6.1f} episodes/min, "
                f"{n_cf} counterfactual rows ({invalid} invalid), {per_cf:.3f} s per counterfactual execution"
            )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--counterfactuals", default="", help="comma-separated K values, e.g. 0,4,8")
    parser.add_argument("--backends", default="local", help="comma-separated: local (the pool), ray")
    args = parser.parse_args()
    tasks = parse_task_list(args.tasks)
    if args.counterfactuals:
        counterfactual_cost(tasks, args.demos, [int(k) for k in args.counterfactuals.split(",")])
        return
    results, labels = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for backend in args.backends.split(","):
            for workers in (1, 2):
                out = Path(tmp) / f"{backend}{workers}"
                config = CollectConfig(
                    tasks=tasks, demos=args.demos, out=str(out), workers=workers, shard_size=5, backend=backend
                )
                results[backend, workers] = collect(config, command="bench")
                labels[backend, workers] = load_key_actions(out)["action_work"].to_numpy().tobytes()
    same = len(set(labels.values())) == 1
    for (backend, workers), r in results.items():
        print(
            f"{backend} {workers} worker(s): {r['wall_s']:7.1f} s, {60 * r['episodes'] / r['wall_s']:6.1f} "
            f"episodes/min, {r['physics_steps'] / r['wall_s']:8.0f} physics steps/s, success {100 * r['success']:.1f} %"
        )
    for backend in args.backends.split(","):
        ratio = results[backend, 1]["wall_s"] / results[backend, 2]["wall_s"]
        print(f"{backend}: scaling 1 -> 2 workers {ratio:.2f}x")
    print(f"work labels bit-identical across backends and worker counts: {same}")
    two = results[args.backends.split(",")[0], 2]
    per_episode = two["wall_s"] / two["episodes"]
    print(f"projected {len(tasks)} tasks x 100 demos with 2 workers: {per_episode * 100 * len(tasks) / 60:.1f} min")


if __name__ == "__main__":
    main()
