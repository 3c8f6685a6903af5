"""Re-select a finished full run's baseline from more candidates, and measure it paired.

    python benchmarks/reselect_baseline.py REF_RUN OUT DATASET [--tasks a,b]

``REF_RUN`` is a finished ``eril reproduce`` directory. ``DATASET`` holds the same demos
re-collected with recovery rows (``eril collect --seed <run seed> --counterfactuals 2
--recovery``; checked here: the key actions must be identical). The run's own candidates are
copied into ``OUT``. The candidates that today's ``ReproduceConfig.candidate_settings`` adds are
trained with the run's settings. ``eril.reproduce.select_baseline`` then chooses among all of
them on the run's 20 validation scenes. The reused candidates must reproduce their recorded
validation figures, which checks that the rollouts are deterministic. Where the choice differs
from the run's, the chosen baseline is rolled out on the run's scenes (repeat s = 0..2, 34
episodes each); otherwise the run's episodes stand. Printed: per task and on average, success
with 95 % intervals, and the paired difference to the run's baseline. Costs one behaviour
cloning per new candidate and task, 20 validation rollouts per candidate, and the evaluations.

Measured on 2026-12-18 (seed-2 run, 7 tasks, 2 processes): 94.0 % [91.8, 96.2] against the
run's 89.2 %, paired +4.7 points [+3.0, +6.5] (README, "The baseline with five candidates").
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np


def _episodes(directory: Path) -> dict[tuple[int, int], tuple[bool, str]]:
    out = {}
    for f in directory.glob("unit-*.json"):
        for e in json.loads(f.read_text())["episodes"]:
            out[(e["seed"], e["episode"])] = (bool(e["success"]), e["initial_state_sha256"])
    return out


def _check_same_demos(dataset: Path, reference: Path, task: str) -> None:
    from eril.data.dataset import load_key_actions
    from eril.policy.data import expert_rows

    a, b = (expert_rows(load_key_actions(d, [task])) for d in (dataset, reference))
    same = len(a) == len(b) and np.array_equal(np.stack(a["action"].to_numpy()), np.stack(b["action"].to_numpy()))
    if not same:
        raise SystemExit(f"{dataset} does not hold {reference}'s demos of {task}: collect it with the run's seed")


def reselect(ref: Path, out: Path, dataset: Path, tasks: list[str] | None) -> dict[str, str]:
    """Train the new candidates, select, evaluate where the choice changed. Returns task -> the
    chosen candidate's label."""
    import torch

    from eril import layout
    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.evaluate.rollout import evaluate
    from eril.layout import RunLayout
    from eril.policy.run import train_task_policy
    from eril.reproduce import ReproduceConfig, baseline_candidates, candidate_bc_config, select_baseline

    torch.set_num_threads(1)
    ref_config = json.loads((ref / "reproduce_config.json").read_text())
    tasks = tasks or ref_config["tasks"]
    config = ReproduceConfig(out=str(out), seed=ref_config["seed"])
    run, ref_run = RunLayout(out), RunLayout(ref)
    out.mkdir(parents=True, exist_ok=True)
    if not run.dataset.exists():
        run.dataset.symlink_to(dataset.resolve())
    info = read_info(dataset)
    chosen_labels = {}
    for task in tasks:
        _check_same_demos(dataset, ref_run.dataset, task)
        old = json.loads(ref_run.selection(task).read_text())
        n_ref = len(old["validation_success"])
        frame = load_key_actions(dataset, [task])
        for c in range(len(baseline_candidates(config))):
            directory = run.policy(layout.CANDIDATE, c, task)
            if c < n_ref:
                if not directory.exists():
                    shutil.copytree(ref_run.policy(layout.CANDIDATE, c, task), directory)
                continue
            bc = candidate_bc_config(config, c)
            train_task_policy(frame, info["tasks"][task], task, directory, bc, dataset=dataset)
        chosen = select_baseline(config, run, task)
        record = json.loads(run.selection(task).read_text())
        if record["validation_success"][:n_ref] != old["validation_success"]:
            raise SystemExit(f"{task}: the reused candidates did not reproduce their validation figures")
        chosen_labels[task] = record["candidates"][chosen]
        print(f"{task}: validation {record['validation_success']} -> {chosen_labels[task]}", flush=True)
        for s in range(ref_config["train_seeds"]):
            target = run.evaluation(layout.BASELINE, s) / "episodes" / task
            if target.exists():
                continue
            if chosen == old["chosen_seed"]:
                shutil.copytree(ref_run.evaluation(layout.BASELINE, s) / "episodes" / task, target)
                continue
            scratch = out / "scratch" / f"seed_{s}" / task
            evaluate(
                run.policies(layout.BASELINE, s),
                [task],
                episodes=ref_config["eval_episodes"],
                seed=config.seed,
                out=scratch,
                repeat=s,
            )
            shutil.copytree(scratch / "episodes" / task, target)
    return chosen_labels


def _cell(estimate, signed: bool = False) -> str:
    f = "+.1f" if signed else ".1f"
    return f"{estimate.value:{f}} [{estimate.lo:{f}}, {estimate.hi:{f}}]"


def summarise(ref: Path, out: Path) -> str:
    """Markdown: per task and averaged, the re-selected baseline against the run's, paired."""
    from eril import layout
    from eril.evaluate.stats import paired_success, success_average, success_rate
    from eril.layout import RunLayout

    ref_config = json.loads((ref / "reproduce_config.json").read_text())
    run, ref_run = RunLayout(out), RunLayout(ref)
    new, old, pairs = {}, {}, {}
    lines = ["| task | re-selected [%] | run [%] | paired [points] |", "|---|---:|---:|---:|"]
    for task in ref_config["tasks"]:
        new[task], old[task], pairs[task] = [], [], []
        for s in range(ref_config["train_seeds"]):
            a = _episodes(ref_run.evaluation(layout.BASELINE, s) / "episodes" / task)
            b = _episodes(run.evaluation(layout.BASELINE, s) / "episodes" / task) or a  # not re-selected
            keys = sorted(set(a) & set(b))
            if any(a[k][1] != b[k][1] for k in keys):
                raise SystemExit(f"{task}: the two evaluations met different scenes")
            old[task].append(np.array([a[k][0] for k in keys]))
            new[task].append(np.array([b[k][0] for k in keys]))
            pairs[task].append(np.array([[a[k][0], b[k][0]] for k in keys], dtype=float))
        e, r, d = success_rate(new[task]), success_rate(old[task]), paired_success({task: pairs[task]})
        lines.append(f"| {task} | {_cell(e)} | {r.value:.1f} | {_cell(d, signed=True)} |")
    e, r, d = success_average(new), success_average(old), paired_success(pairs)
    lines.append(f"| **mean of {len(new)}** | **{_cell(e)}** | {_cell(r)} | {_cell(d, signed=True)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref", type=Path, help="a finished eril reproduce directory")
    parser.add_argument("out", type=Path, help="directory for the new candidates, selection and episodes")
    parser.add_argument("dataset", type=Path, help="the run's demos re-collected with --recovery")
    parser.add_argument("--tasks", default=None, help="comma-separated tasks to re-select (default: all)")
    args = parser.parse_args()
    reselect(args.ref, args.out, args.dataset, args.tasks.split(",") if args.tasks else None)
    print(summarise(args.ref, args.out))


if __name__ == "__main__":
    main()
