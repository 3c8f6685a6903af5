"""``eril finetune``: fine-tune each task's pretrained policy with its frozen predictor.

Resuming skips a task only if its checkpoint was fine-tuned from the same inputs: the same
settings, the same training rows, and the same pretrained policy and predictor *by content*
(sha256 of their weights and config), not by path, so a predictor retrained in place is noticed.
A checkpoint made from other inputs is refused unless ``overwrite``.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from eril import measures
from eril.data.dataset import load_key_actions
from eril.errors import ConfigError, ErilError
from eril.finetune.finetune import FinetuneConfig, finetune_policy
from eril.policy.checkpoint import load_policy, save_policy
from eril.policy.data import attach_clouds
from eril.predictor.checkpoint import load_predictor, read_config
from eril.report.plots import training_curves
from eril.report.tables import markdown_table, paper_name
from eril.resume import check_or_retrain, file_digest, frame_fingerprint


class CheckpointTaskError(ErilError):
    """A checkpoint trained for another task than the one it is used for."""


def checkpoint_digest(directory: Path) -> str:
    """sha256 over a checkpoint's weights and config.json: its identity, wherever it lives."""
    return file_digest(directory / "model.safetensors") + ":" + file_digest(directory / "config.json")


def predictor_measure(meta: dict) -> str:
    """The energy measure a predictor checkpoint predicts (config.json ``train.measure``; the
    paper's work for checkpoints made before measures existed)."""
    train = meta.get("train")
    return train.get("measure", measures.DEFAULT_MEASURE) if isinstance(train, dict) else measures.DEFAULT_MEASURE


def finetune_task(
    frame,
    task: str,
    pretrained: Path,
    predictor_dir: Path,
    directory: Path,
    config: FinetuneConfig,
    overwrite: bool = False,
    dataset: str | Path | None = None,
):
    """Fine-tune the policy at ``pretrained`` with the predictor at ``predictor_dir`` into
    ``directory``, unless it is there from these inputs and settings; returns the fine-tuning record."""
    rows = frame[frame["task"] == task]
    # Loading first: a missing, damaged or other-task checkpoint is refused before any digest.
    policy, policy_meta = load_policy(pretrained)
    if policy_meta.get("task") not in (None, task):
        raise CheckpointTaskError(
            f"{pretrained}: this policy was trained for {policy_meta.get('task')!r}, not {task!r}; "
            f"use the pretrained policy of {task!r}"
        )
    if policy.config.point_cloud_points:
        if dataset is None:
            raise ErilError("the policy reads point clouds: pass the dataset they are in")
        rows = attach_clouds(rows, dataset, policy.config)
    predictor, predictor_meta = load_predictor(predictor_dir, task=task)
    predicts = predictor_measure(predictor_meta)
    if predicts != config.measure:
        raise ConfigError(
            f"{predictor_dir} predicts the measure {predicts!r}, fine-tuning was asked to lower {config.measure!r}: "
            f"pass --measure {predicts}, or train a predictor with `eril train-predictor --measure {config.measure}`"
        )
    key = {
        "finetune_config": measures.resume_settings(asdict(config)),
        "data": frame_fingerprint(rows),
        "pretrained_digest": checkpoint_digest(Path(pretrained)),
        "predictor_digest": checkpoint_digest(Path(predictor_dir)),
    }
    if predictor.config.get("extra_dim"):
        # Fine-tunings made while the energy gradient also reached the features are retrained.
        key["policy_features"] = "detached"
    if not check_or_retrain(directory, key, overwrite=overwrite):
        tuned, record = finetune_policy(policy, predictor, rows, config)
        extra = {"task": task, "pretrained": str(pretrained), "predictor": str(predictor_dir)}
        save_policy(tuned, directory, {**extra, **key, "finetune": record})
        history = {k: v for k, v in record["history"].items() if k in ("val_task", "val_energy")}
        training_curves(directory / "curve.png", history, f"{task}: fine-tuning, lambda={config.lam:g}")
    return read_config(directory / "config.json")["finetune"]


def finetune_policies(
    dataset: str | Path,
    policy_dir: str | Path,
    predictor_dir: str | Path,
    out: str | Path,
    tasks: list[str] | None = None,
    config: FinetuneConfig | None = None,
    overwrite: bool = False,
) -> str:
    """``policy_dir/<task>`` + ``predictor_dir/<task>`` -> ``out/<task>`` (resumable); returns a table."""
    config = config or FinetuneConfig()
    out = Path(out)
    frame = load_key_actions(dataset, tasks)
    measures.require_column(frame, config.measure, dataset)
    tasks = tasks or sorted(frame["task"].unique())
    rows = []
    for task in tqdm(tasks, desc=f"fine-tuning (lambda={config.lam:g})", leave=False):
        record = finetune_task(
            frame, task, Path(policy_dir) / task, Path(predictor_dir) / task, out / task, config, overwrite, dataset
        )
        before, after = record["val_before"], record["val_after"]
        rows.append([paper_name(task), before["task"], after["task"], before["energy"], after["energy"]])
    table = markdown_table(["Task", "val L_task before", "after", "val L_energy before", "after"], rows, digits=4)
    (out / "finetune_validation.md").write_text(table)
    return table
