"""Multi-task behaviour cloning: one model for several tasks, as RVT and RVT-2 are trained.

A policy class that sets ``multitask = True`` on its configuration (the visual RVT-style
policy) is trained once on the demos of every task asked for. The instruction tells the tasks
apart: each (task, variation) becomes one entry of a joint variation list whose descriptions
are the tasks' own, so the model reads "which task, which variant" from the same hashed bag of
words as a single-task model. The trained weights are then saved once per task, into
``out/<task>``, as an ordinary checkpoint of that task (its own descriptions and demo lengths):
fine-tuning, evaluation and the task checks of checkpoints work on it unchanged.

Budget: ``max_minutes`` is the budget of the one training (the RVT policy's default: 84 min,
7 a task), in one process with ``threads`` torch threads.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pandas as pd
import torch

from eril.errors import ErilError
from eril.policy.checkpoint import save_policy
from eril.policy.data import CLOUD_COLUMN, attach_clouds, expert_rows, with_recovery
from eril.policy.factory import make_policy
from eril.policy.train import (
    BCConfig,
    added_policy_settings,
    policy_config_for,
    resume_settings,
    train_policy,
    with_policy_defaults,
)
from eril.report.plots import training_curves
from eril.resume import check_or_retrain, frame_fingerprint

# Task-specific buffers: recomputed for each task's copy (the instruction bag from its
# descriptions, the demo length from its demos), never copied from the joint model.
TASK_BUFFERS = ("instruction_bag", "clause_words", "demo_length")


def joint_rows(
    frame: pd.DataFrame, task_configs: dict, dataset, recovery: bool = False
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Every task's expert rows (and its recovery rows, with ``recovery``) with a joint variation
    index; returns (rows, first joint index per task)."""
    parts, offsets, offset = [], {}, 0
    for task, config in task_configs.items():
        rows = expert_rows(frame[frame["task"] == task])
        if config.point_cloud_points:
            rows = attach_clouds(rows, dataset, config)
        if recovery:
            rows = with_recovery(rows, dataset, task)
        parts.append(rows.assign(task_variation=rows["variation"] + offset))
        offsets[task] = offset
        offset += config.num_variations
    return pd.concat(parts), offsets


def train_multitask_policies(
    frame: pd.DataFrame,
    info: dict,
    tasks: list[str],
    out: str | Path,
    config: BCConfig,
    overwrite: bool = False,
    dataset: str | Path | None = None,
) -> dict[str, dict]:
    """Train one model on ``tasks`` into ``out/<task>`` (one checkpoint per task, same weights),
    unless every task's checkpoint is there from the same demos and settings; returns the
    training record per task."""
    out = Path(out)
    config = with_policy_defaults(config)
    task_configs = {task: policy_config_for(task, info["tasks"][task], config) for task in tasks}
    if any(c.point_cloud_points for c in task_configs.values()) and dataset is None:
        raise ErilError(f"the {config.policy} policy reads point clouds: pass the dataset they are in")
    if config.recovery and any(c.cameras for c in task_configs.values()):
        raise ErilError(f"recovery rows hold no camera images: the {config.policy} policy cannot imitate them")
    rows, offsets = joint_rows(frame, task_configs, dataset, config.recovery)
    columns = ["task", "episode", "k", "variation", "observation.state", "action"]
    columns += [CLOUD_COLUMN] if CLOUD_COLUMN in rows.columns else []
    shared = {
        "bc_config": resume_settings(config),
        "data_fingerprint": frame_fingerprint(rows[columns]),
        "multitask": list(tasks),
    }
    expected = {task: {**shared, "policy": json.loads(json.dumps(task_configs[task].to_dict()))} for task in tasks}
    if not overwrite and all(
        check_or_retrain(out / t, expected[t], added=added_policy_settings(task_configs[t])) for t in tasks
    ):
        return {t: json.loads((out / t / "config.json").read_text())["train"] for t in tasks}

    first = task_configs[tasks[0]]
    joint_config = replace(
        first,
        task="+".join(tasks),
        num_variations=sum(c.num_variations for c in task_configs.values()),
        descriptions=[d for c in task_configs.values() for d in c.descriptions],
    )
    joint = rows.assign(variation=rows["task_variation"])

    def save_all(policy, record: dict, epochs: int | None = None) -> None:
        from eril.policy.run import snapshot_dir

        for task in tasks:
            directory = out / task if epochs is None else snapshot_dir(out / task, epochs)
            save_policy(task_copy(policy, task_configs[task], rows[rows["task"] == task]), directory,
                        {**expected[task], "train": record})  # fmt: skip

    # A killed training continues from its last saved epoch (the budget counts every run's time).
    out.mkdir(parents=True, exist_ok=True)
    state = out / "train_state.pt"
    policy, record = train_policy(
        joint,
        joint_config,
        config,
        lambda e, p, r: save_all(p, {"snapshot": r}, e),
        state_path=state,
        state_key={"data_fingerprint": shared["data_fingerprint"], "tasks": list(tasks)},
    )
    record = {**record, "tasks": list(tasks), "variation_offsets": offsets}
    save_all(policy, record)
    state.unlink(missing_ok=True)
    training_curves(
        out / "curve.png", record["history"], f"{len(tasks)} tasks: behaviour cloning", record["best_epoch"]
    )
    return {t: record for t in tasks}


def task_copy(policy, task_config, task_rows: pd.DataFrame):
    """The joint model as a checkpoint of one task: shared weights, that task's buffers."""
    copy = make_policy(task_config)
    state = {k: v for k, v in policy.state_dict().items() if k not in TASK_BUFFERS}
    missing, unexpected = copy.load_state_dict(state, strict=False)
    if unexpected or set(missing) - set(TASK_BUFFERS):
        raise ErilError(f"the joint model does not fit the {task_config.task} configuration: {missing} {unexpected}")
    copy.fit_demo_length(torch.tensor(task_rows["variation"].to_numpy()), torch.tensor(task_rows["k"].to_numpy()))
    copy.eval()
    return copy
