"""Re-select a finished full run's baseline from more candidates, and measure it paired.

    python benchmarks/reselect_baseline.py REF_RUN OUT DATASET [--tasks a,b] [--workers N]

``REF_RUN`` is a finished ``eril reproduce`` directory. ``DATASET`` holds the same demos
re-collected with recovery rows (``eril collect --seed <run seed> --counterfactuals 2
--recovery``; checked here: the key actions must be identical). The run's own candidates that
today's list names (matched by label) are copied into ``OUT``; the others that today's
``ReproduceConfig`` names are trained with the run's settings. ``eril.reproduce.select_baseline``
then chooses among all of them on the run's 20 validation scenes. The reused candidates must reproduce their recorded
validation figures, which checks that the rollouts are deterministic. Tasks not re-selected keep
the run's baseline. The baseline is then evaluated on the run's scenes (repeat s = 0..2, 34
episodes each); where it is the run's checkpoint the run's episodes are reused (``reuse_from``),
so only a changed choice is rolled out. Printed: ``eril compare`` of the run's baseline against
this one (success per task and on average with 95 % intervals, paired differences). Costs one
behaviour cloning per new candidate and task, 20 validation rollouts per candidate, and the
rollouts of the changed choices.

Measured on 2026-12-18 (seed-2 run, 7 tasks, 2 processes): 94.0 % [91.8, 96.2] against the
run's 89.2 %, paired +4.7 points [+3.0, +6.5] (README, "The baseline with five candidates").
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np


def _check_same_demos(dataset: Path, reference: Path, task: str) -> None:
    from eril.data.dataset import load_key_actions
    from eril.policy.data import expert_rows

    a, b = (expert_rows(load_key_actions(d, [task])) for d in (dataset, reference))
    same = len(a) == len(b) and np.array_equal(np.stack(a["action"].to_numpy()), np.stack(b["action"].to_numpy()))
    if not same:
        raise SystemExit(f"{dataset} does not hold {reference}'s demos of {task}: collect it with the run's seed")


def reselect(ref: Path, out: Path, dataset: Path, tasks: list[str] | None, workers: int = 1) -> str:
    """Train the new candidates, select, evaluate; returns ``eril compare``'s table (run -> here)."""
    import torch

    from eril import layout
    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.evaluate.compare import compare_paths
    from eril.evaluate.rollout import evaluate
    from eril.layout import RunLayout
    from eril.policy.checkpoint import install_checkpoint
    from eril.policy.run import train_task_policy
    from eril.reproduce import (
        ReproduceConfig,
        baseline_candidates,
        candidate_bc_config,
        candidate_label,
        select_baseline,
    )

    torch.set_num_threads(1)
    ref_config = json.loads((ref / "reproduce_config.json").read_text())
    config = ReproduceConfig(out=str(out), seed=ref_config["seed"])
    run, ref_run = RunLayout(out), RunLayout(ref)
    out.mkdir(parents=True, exist_ok=True)
    if not run.dataset.exists():
        run.dataset.symlink_to(dataset.resolve())
    info = read_info(dataset)
    for task in ref_config["tasks"]:
        if tasks and task not in tasks:  # keeps the run's baseline
            for s in range(ref_config["train_seeds"]):
                install_checkpoint(ref_run.policy(layout.BASELINE, s, task), run.policy(layout.BASELINE, s, task))
            continue
        _check_same_demos(dataset, ref_run.dataset, task)
        old = json.loads(ref_run.selection(task).read_text())
        # The run's candidates by name (a record without names had seeds only).
        old_labels = old.get("candidates") or [f"seed {c}" for c in range(len(old["validation_success"]))]
        reused = {}  # today's candidate index -> the run's
        frame = load_key_actions(dataset, [task])
        for c in range(len(baseline_candidates(config))):
            directory = run.policy(layout.CANDIDATE, c, task)
            label = candidate_label(config, c)
            if label in old_labels:
                reused[c] = old_labels.index(label)
                if not directory.exists():
                    shutil.copytree(ref_run.policy(layout.CANDIDATE, reused[c], task), directory)
                continue
            bc = candidate_bc_config(config, c)
            train_task_policy(frame, info["tasks"][task], task, directory, bc, dataset=dataset)
        chosen = select_baseline(config, run, task)
        record = json.loads(run.selection(task).read_text())
        # None: not validated, since an earlier candidate solved every scene (select_baseline)
        checked = {c: r for c, r in reused.items() if record["validation_success"][c] is not None}
        if any(record["validation_success"][c] != old["validation_success"][r] for c, r in checked.items()):
            raise SystemExit(f"{task}: the reused candidates did not reproduce their validation figures")
        print(f"{task}: validation {record['validation_success']} -> {record['candidates'][chosen]}", flush=True)
    for s in range(ref_config["train_seeds"]):
        evaluate(
            run.policies(layout.BASELINE, s),
            ref_config["tasks"],
            episodes=ref_config["eval_episodes"],
            seed=config.seed,
            workers=workers,
            out=run.evaluation(layout.BASELINE, s),
            repeat=s,
            reuse_from=[ref_run.evaluation(layout.BASELINE, s)],
        )
    _, text = compare_paths(ref_run.evaluations(layout.BASELINE), run.evaluations(layout.BASELINE), out / "compare")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref", type=Path, help="a finished eril reproduce directory")
    parser.add_argument("out", type=Path, help="directory for the new candidates, selection and episodes")
    parser.add_argument("dataset", type=Path, help="the run's demos re-collected with --recovery")
    parser.add_argument("--tasks", default=None, help="comma-separated tasks to re-select (default: all)")
    parser.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    args = parser.parse_args()
    print(reselect(args.ref, args.out, args.dataset, args.tasks.split(",") if args.tasks else None, args.workers))


if __name__ == "__main__":
    main()
