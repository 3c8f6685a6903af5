"""Evaluation throughput with 1 and 2 worker processes.

Run: python benchmarks/bench_evaluate.py [--tasks push_buttons] [--episodes 20] [--policy-dir DIR]
Without ``--policy-dir`` it first collects ``--demos`` demos per task and behaviour-clones a
state-MLP policy per task (not timed). Then it evaluates the same episodes twice, with 1 and
with 2 workers, and prints episodes per minute, key actions per second, the scaling ratio, and
whether both runs gave identical results. "cores busy" below 2 with 2 workers means the
machine's cores are shared with other processes (the ratio then understates the scaling).
Episode cost depends on the policy: failed episodes that run to 25 key actions are the slowest.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from eril.evaluate import evaluate
from eril.tasks.registry import make_task, parse_task_list


def train_policies(tasks: list[str], demos: int, root: Path) -> Path:
    """Collect demos and behaviour-clone one policy per task under ``root/policies/<task>``."""
    from eril.data.collect import CollectConfig, collect
    from eril.data.dataset import load_key_actions
    from eril.policy.checkpoint import save_policy
    from eril.policy.train import BCConfig, train_policy

    collect(CollectConfig(tasks=tasks, demos=demos, out=str(root / "ds"), workers=2, shard_size=5), command="bench")
    rows = load_key_actions(root / "ds")
    for task in tasks:
        t = make_task(task)
        names = t.low_dim_names()
        anchors = [
            [i, i + 1, i + 2] for i in range(len(names) - 2) if [n[-2:] for n in names[i : i + 3]] == [".x", ".y", ".z"]
        ]
        policy, _ = train_policy(
            rows[rows["task"] == task], t.num_variations, BCConfig(max_epochs=300), anchors=anchors
        )
        save_policy(policy, root / "policies" / task)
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
    args = parser.parse_args()
    tasks = parse_task_list(args.tasks)
    with tempfile.TemporaryDirectory() as tmp:
        policy_dir = Path(args.policy_dir) if args.policy_dir else train_policies(tasks, args.demos, Path(tmp))
        runs = {}
        for workers in (1, 2):
            start, cpu = time.perf_counter(), cpu_s()
            info = evaluate(policy_dir, tasks, episodes=args.episodes, workers=workers)
            runs[workers] = (time.perf_counter() - start, info, cpu_s() - cpu)
    for workers, (wall, info, cpu) in runs.items():
        n = len(info["per_episode"])
        keys = sum(r["n_key_actions"] for r in info["per_episode"])
        agg = info["aggregated"]
        work = "-" if agg["avg_work_J"] is None else f"{agg['avg_work_J']:.1f} J"
        print(
            f"{workers} worker(s): {wall:6.1f} s, {60 * n / wall:6.1f} episodes/min, {keys / wall:5.1f} key actions/s; "
            f"{cpu / wall:4.2f} cores busy; success {agg['pc_success']:.1f} %, work {work}"
        )

    def strip(info: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in info["per_episode"]]

    same = strip(runs[1][1]) == strip(runs[2][1])
    print(f"scaling 1 -> 2 workers: {runs[1][0] / runs[2][0]:.2f}x; identical results across worker counts: {same}")


if __name__ == "__main__":
    main()
