"""``eril train-policy``: behaviour-clone one built-in policy per task from a dataset."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.policy.checkpoint import save_policy
from eril.policy.train import BCConfig, anchor_triples, train_policy
from eril.report.plots import training_curves
from eril.report.tables import markdown_table, paper_name


def train_policies(
    dataset: str | Path, out: str | Path, tasks: list[str] | None = None, config: BCConfig | None = None
):
    """Train (or resume) a policy per task into ``out/<task>``; writes a validation table."""
    config = config or BCConfig()
    out = Path(out)
    info = read_info(dataset)
    frame = load_key_actions(dataset, tasks)
    tasks = tasks or sorted(frame["task"].unique())
    rows = []
    for task in tqdm(tasks, desc="behaviour cloning", leave=False):
        directory = out / task
        meta_path = directory / "config.json"
        done = meta_path.exists() and json.loads(meta_path.read_text()).get("train", {}).get("config") == asdict(config)
        if not done:
            task_info = info["tasks"][task]
            policy, record = train_policy(
                frame[frame["task"] == task],
                task_info["num_variations"],
                config,
                anchors=anchor_triples(task_info.get("task_state_names", [])),
            )
            save_policy(policy, directory, {"task": task, "dataset": str(dataset), "train": record})
            training_curves(
                directory / "curve.png", record["history"], f"{task}: behaviour cloning", record["best_epoch"]
            )
        record = json.loads(meta_path.read_text())["train"]
        rows.append(
            [paper_name(task), record["val_loss"], 100 * record["val_parts"]["position_error_m"], record["best_epoch"]]
        )
    table = markdown_table(["Task", "val L_task", "val position error [cm]", "best epoch"], rows, digits=3)
    (out / "bc_validation.md").write_text(table)
    return table
