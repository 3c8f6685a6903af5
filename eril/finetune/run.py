"""``eril finetune``: fine-tune each task's pretrained policy with its frozen predictor."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from eril.data.dataset import load_key_actions
from eril.finetune.finetune import FinetuneConfig, finetune_policy
from eril.policy.checkpoint import load_policy, save_policy
from eril.predictor.checkpoint import load_predictor
from eril.report.plots import training_curves
from eril.report.tables import markdown_table, paper_name
from eril.resume import checkpoint_done


def finetune_task(frame, task: str, pretrained: Path, predictor_dir: Path, directory: Path, config: FinetuneConfig):
    """Fine-tune the policy at ``pretrained`` with the predictor at ``predictor_dir`` into
    ``directory``, unless it is there with these settings; returns the fine-tuning record."""
    if not checkpoint_done(directory, finetune_config=asdict(config), predictor=str(predictor_dir)):
        policy, _ = load_policy(pretrained)
        predictor, _ = load_predictor(predictor_dir)
        tuned, record = finetune_policy(policy, predictor, frame[frame["task"] == task], config)
        extra = {"task": task, "pretrained": str(pretrained), "predictor": str(predictor_dir)}
        save_policy(tuned, directory, {**extra, "finetune_config": asdict(config), "finetune": record})
        history = {k: v for k, v in record["history"].items() if k in ("val_task", "val_energy")}
        training_curves(directory / "curve.png", history, f"{task}: fine-tuning, lambda={config.lam:g}")
    return json.loads((directory / "config.json").read_text())["finetune"]


def finetune_policies(
    dataset: str | Path,
    policy_dir: str | Path,
    predictor_dir: str | Path,
    out: str | Path,
    tasks: list[str] | None = None,
    config: FinetuneConfig | None = None,
) -> str:
    """``policy_dir/<task>`` + ``predictor_dir/<task>`` -> ``out/<task>`` (resumable); returns a table."""
    config = config or FinetuneConfig()
    out = Path(out)
    frame = load_key_actions(dataset, tasks)
    tasks = tasks or sorted(frame["task"].unique())
    rows = []
    for task in tqdm(tasks, desc=f"fine-tuning (lambda={config.lam:g})", leave=False):
        record = finetune_task(frame, task, Path(policy_dir) / task, Path(predictor_dir) / task, out / task, config)
        before, after = record["val_before"], record["val_after"]
        rows.append([paper_name(task), before["task"], after["task"], before["energy"], after["energy"]])
    table = markdown_table(["Task", "val L_task before", "after", "val L_energy before", "after"], rows, digits=4)
    (out / "finetune_validation.md").write_text(table)
    return table
