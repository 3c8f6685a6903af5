"""Evaluation throughput with 1 and 2 worker processes.

Run: python benchmarks/bench_evaluate.py [--tasks push_buttons] [--episodes 20] [--policy-dir DIR]
Without ``--policy-dir`` it first collects ``--demos`` demos per task and behaviour-clones a
state-MLP policy per task (not timed). Then it evaluates the same episodes twice, with 1 and
with 2 workers, and prints episodes per minute, key actions per second, the scaling ratio, and
whether both runs gave identical results. "cores busy" below 2 with 2 workers means the
machine's cores are shared with other processes (the ratio then understates the scaling).
Episode cost depends on the policy: failed episodes that run to 25 key actions are the slowest,
so it also prints the mean cost of a successful and of a failed episode (worker seconds) and,
from them, the evaluation time of ``eril reproduce``'s plan at a given success rate (``--plan``).

Measured (2-core machine shared with other jobs, load 2-4; state MLP trained on
/work/data/d50, 10 episodes x 12 tasks, 2 workers): 120 episodes in 86.6 s = 83 episodes/min;
a successful episode 0.17-0.7 s of one worker, a failed one 1.0-2.5 s.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from eril.evaluate import evaluate
from eril.tasks.registry import parse_task_list


def train_policies(tasks: list[str], demos: int, root: Path, dataset: str | None = None) -> Path:
    """Behaviour-clone the default policy per task under ``root/policies/<task>`` (from
    ``dataset``, or from ``demos`` freshly collected demos per task)."""
    from eril.data.collect import CollectConfig, collect
    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.policy.run import train_task_policy
    from eril.policy.train import BCConfig

    if dataset is None:
        dataset = str(root / "ds")
        collect(CollectConfig(tasks=tasks, demos=demos, out=dataset, workers=2, shard_size=5), command="bench")
    frame = load_key_actions(dataset, tasks)
    info = read_info(dataset)
    for task in tasks:
        train_task_policy(frame, info["tasks"][task], task, root / "policies" / task, BCConfig())
    return root / "policies"


def cpu_s() -> float:
    """CPU seconds of this process and its finished workers (cores busy = CPU s / wall s)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", default="push_buttons")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--policy-dir", default=None)
    parser.add_argument("--dataset", default=None, help="train from this dataset instead of collecting demos")
    parser.add_argument("--workers", default="1,2", help="worker counts to time")
    parser.add_argument("--backends", default="local", help="comma-separated: local (the pool), ray")
    parser.add_argument("--plan", type=float, default=0.9, help="success rate for the reproduce projection")
    args = parser.parse_args()
    tasks = parse_task_list(args.tasks)
    with tempfile.TemporaryDirectory() as tmp:
        policy_dir = (
            Path(args.policy_dir) if args.policy_dir else train_policies(tasks, args.demos, Path(tmp), args.dataset)
        )
        runs = {}
        for backend in args.backends.split(","):
            for workers in [int(w) for w in args.workers.split(",")]:
                start, cpu = time.perf_counter(), cpu_s()
                info = evaluate(policy_dir, tasks, episodes=args.episodes, workers=workers, backend=backend)
                runs[backend, workers] = (time.perf_counter() - start, info, cpu_s() - cpu)
    for (backend, workers), (wall, info, cpu) in runs.items():
        n = len(info["per_episode"])
        keys = sum(r["n_key_actions"] for r in info["per_episode"])
        agg = info["aggregated"]
        work = "-" if agg["avg_work_J"] is None else f"{agg['avg_work_J']:.1f} J"
        busy = f"{cpu / wall:4.2f} cores busy" if backend == "local" else "Ray workers not counted"
        print(
            f"{backend} {workers} worker(s): {wall:6.1f} s, {60 * n / wall:6.1f} episodes/min, "
            f"{keys / wall:5.1f} key actions/s; {busy}; success {agg['pc_success']:.1f} %, work {work}"
        )

    def strip(info: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in info["per_episode"]]

    first = next(iter(runs.values()))[1]
    same = all(strip(info) == strip(first) for _, info, _ in runs.values())
    for backend in args.backends.split(","):
        if (backend, 1) in runs and (backend, 2) in runs:
            ratio = runs[backend, 1][0] / runs[backend, 2][0]
            print(f"{backend}: scaling 1 -> 2 workers {ratio:.2f}x")
    print(f"identical results across backends and worker counts: {same}")
    project(first, args.plan)


def project(info: dict, success: float) -> None:
    """Episode cost by outcome, and the evaluation time of the full reproduce plan from it."""
    from eril.reproduce import ReproduceConfig, evaluation_plan

    records = info["per_episode"]
    ok = [r["wall_s"] for r in records if r["success"]]
    failed = [r["wall_s"] for r in records if not r["success"]]
    cost_ok = sum(ok) / len(ok) if ok else 0.35  # fallbacks: the figures measured on the 2-core machine
    cost_failed = sum(failed) / len(failed) if failed else 1.8
    print(f"worker s per episode: successful {cost_ok:.2f} ({len(ok)}), failed {cost_failed:.2f} ({len(failed)})")
    config = ReproduceConfig()
    episodes = sum(n * len(config.tasks) for *_, n in evaluation_plan(config))
    for p in sorted({success, 0.3}):
        per_min = 2 * 60 / (p * cost_ok + (1 - p) * cost_failed)  # 2 workers
        print(
            f"full reproduce plan: {episodes} episodes; at {100 * p:.0f} % success {per_min:.0f} episodes/min "
            f"with 2 workers -> {episodes / per_min:.0f} min"
        )


if __name__ == "__main__":
    main()
