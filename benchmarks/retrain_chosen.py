"""Retrain a finished full run's chosen baseline with other behaviour-cloning settings, paired.

    python benchmarks/retrain_chosen.py REF_RUN OUT --set lr_schedule=cosine --set max_epochs=200
        [--tasks a,b] [--workers 2]

``REF_RUN`` is a finished ``eril reproduce`` directory. For every task, the candidate that the
run chose (``selection/<task>.json``) is trained again on the run's dataset with the run's
settings for that candidate, the same training seed, and the ``--set`` overrides of
``BCConfig`` (VALUE as JSON). The policies are evaluated on the run's baseline scenes (repeat
s = 0..2, ``eval_episodes`` each) and printed is ``eril compare`` of the run's baseline against
them: success per task and on average with 95 % intervals, paired differences, and the
training CPU seconds per task next to the run's. What it measures: whether a cheaper schedule
trains the *same* candidate as well; not a re-selection among all candidates under it.

Measured on 2026-12-18 (seed-3 run, 12 tasks, 2 processes; README "Faster schedules, measured"):
``lr_schedule=cosine max_epochs=200`` 67.2 % against 93.1 %; ``batch_size=128`` 87.7 %.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from dataclasses import replace
from pathlib import Path


def _config(ref: Path, out: Path, overrides: dict):
    from eril.reproduce import ReproduceConfig

    saved = json.loads((ref / "reproduce_config.json").read_text())
    config = ReproduceConfig(out=str(out), seed=saved["seed"], select_candidates=saved["select_candidates"])
    config = replace(config, candidate_settings=saved["candidate_settings"], bc=replace(config.bc, **overrides))
    return config, saved


def _train(job: tuple[Path, Path, dict, str]) -> tuple[str, float]:
    import torch

    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.policy.run import train_task_policy
    from eril.reproduce import candidate_bc_config

    ref, out, overrides, task = job
    torch.set_num_threads(1)
    config, _ = _config(ref, out, overrides)
    chosen = json.loads((ref / "selection" / f"{task}.json").read_text())["chosen_seed"]
    dataset = ref / "dataset"
    t0 = time.process_time()
    train_task_policy(
        load_key_actions(dataset, [task]),
        read_info(dataset)["tasks"][task],
        task,
        out / "policies" / task,
        candidate_bc_config(config, chosen),
        dataset=dataset,
    )
    return task, time.process_time() - t0


def retrain(ref: Path, out: Path, overrides: dict, tasks: list[str] | None, workers: int) -> str:
    from eril import layout
    from eril.evaluate.compare import compare_paths
    from eril.evaluate.rollout import evaluate
    from eril.layout import RunLayout

    config, saved = _config(ref, out, overrides)  # fails here on an unknown BCConfig field
    tasks = tasks or saved["tasks"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "bc_overrides.json").write_text(json.dumps(overrides, indent=1))
    jobs = [(ref, out, overrides, t) for t in tasks]
    with mp.get_context("spawn").Pool(workers) as pool:
        cpu = dict(pool.imap_unordered(_train, jobs))
    run = RunLayout(ref)
    for s in range(saved["train_seeds"]):
        evaluate(
            out / "policies", tasks, episodes=saved["eval_episodes"], seed=config.seed, workers=workers,
            out=out / "eval" / f"seed_{s}", repeat=s,
        )  # fmt: skip
    _, text = compare_paths(run.evaluations(layout.BASELINE), out / "eval", out / "compare")
    lines = ["", "| task | CPU s here | CPU s in the run (its record, elapsed) |", "|---|---:|---:|"]
    for task in tasks:
        chosen = json.loads((ref / "selection" / f"{task}.json").read_text())["chosen_seed"]
        record = json.loads((run.policy(layout.CANDIDATE, chosen, task) / "config.json").read_text())
        lines.append(f"| {task} | {cpu[task]:.0f} | {record['train']['history']['elapsed_s'][-1]:.0f} |")
    return text + "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref", type=Path, help="a finished eril reproduce directory")
    parser.add_argument("out", type=Path, help="directory for the retrained policies and their episodes")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="BCConfig override")
    parser.add_argument("--tasks", default=None, help="comma-separated tasks (default: the run's)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        try:
            overrides[name] = json.loads(value)
        except json.JSONDecodeError:
            overrides[name] = value  # a bare string: --set lr_schedule=cosine
    tasks = args.tasks.split(",") if args.tasks else None
    print(retrain(args.ref, args.out, overrides, tasks, args.workers))


if __name__ == "__main__":
    main()
