"""``eril train-policy``: behaviour-clone one registered policy per task from a dataset."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.errors import ErilError
from eril.policy.checkpoint import save_policy
from eril.policy.data import CLOUD_COLUMN, attach_clouds, expert_rows, with_recovery
from eril.policy.factory import config_class
from eril.policy.multitask import train_multitask_policies
from eril.policy.selection import validation_success
from eril.policy.train import (
    BCConfig,
    added_policy_settings,
    policy_config_for,
    resume_settings,
    train_policy,
    with_policy_defaults,
)
from eril.report.plots import training_curves
from eril.report.tables import markdown_table, paper_name
from eril.resume import check_or_retrain, frame_fingerprint

RESTART_STRIDE = 1000  # restart r of training seed s trains with seed s + 1000 r


def selection_loss(record: dict) -> float:
    """What restarts are chosen by: the validation L_task of the executed action where the policy
    reports it (``val_parts["chosen"]``: a policy with several candidate predictions also trains
    those it does not execute), else the validation loss."""
    return float(record["val_parts"].get("chosen", record["val_loss"]))


def snapshot_dir(directory: Path, epochs: int) -> Path:
    """Where the snapshot after ``epochs`` of the policy trained into ``out/<task>`` goes:
    ``out/snapshots/epoch_<n>/<task>`` (a policy directory ``eril evaluate --policy`` takes)."""
    directory = Path(directory)
    return directory.parent / "snapshots" / f"epoch_{epochs}" / directory.name


def train_task_policy(
    frame,
    task_info: dict,
    task: str,
    directory: Path,
    config: BCConfig,
    overwrite: bool = False,
    restarts: int = 1,
    dataset: str | Path | None = None,
    select_episodes: int = 0,
) -> dict:
    """Behaviour-clone ``task`` into ``directory`` unless it is there from the same demos and
    settings (another dataset or settings there: :class:`eril.errors.ResumeError`, or retrain with
    ``overwrite``); returns the training record. ``task_info``: the dataset's ``meta/info.json``
    entry of the task.

    ``restarts`` > 1: train that many times (seeds ``seed + 1000 r``) and keep the policy whose
    executed action has the lowest validation loss (:func:`selection_loss`). Measured on the
    object-frame policy (100 demos, 100 paired episodes per task, 12 tasks): best of 2 seeds by
    this loss 79.0 % against 81.8 % for seed 0 alone (-2.8 points [-4.7, -1.0]): it picked the
    better seed on the shape sorter (+17) and turn_tap (+16) and a much worse one on stack_cups
    (-53) and push_buttons (-13). Validation on demo states does not predict closed-loop success
    here, so the default is 1; the option stays for policies where it does.

    ``select_episodes`` > 0 (with restarts > 1): choose instead by success on that many validation
    scenes (:mod:`eril.policy.selection`), ties by the validation loss."""
    if restarts < 1:
        raise ErilError(f"restarts must be at least 1, got {restarts}")
    if select_episodes < 0 or (select_episodes and restarts < 2):
        raise ErilError(f"select_episodes chooses among restarts: give --restarts 2 or more (got {restarts})")
    config = with_policy_defaults(config)
    rows = expert_rows(frame[frame["task"] == task])
    columns = ["episode", "k", "variation", "observation.state", "observation.task_state", "action"]
    policy_config = policy_config_for(task, task_info, config)
    if config.recovery and policy_config.cameras:
        raise ErilError(f"recovery rows hold no camera images: the {config.policy} policy cannot imitate them")
    if policy_config.point_cloud_points:  # a visual policy: its clouds are part of its inputs' identity
        if dataset is None:
            raise ErilError(f"the {config.policy} policy reads point clouds: pass the dataset they are in")
        rows = attach_clouds(rows, dataset, policy_config)
        columns.append(CLOUD_COLUMN)
    if config.recovery:  # after the demo rows' clouds: each recovery row brings the cloud of its own state
        rows = with_recovery(rows, dataset, task)
    # The resolved policy configuration (defaults included, as the checkpoint stores it) is part of
    # the key: a checkpoint made when a policy default was different is not silently kept.
    expected = {
        "bc_config": resume_settings(config),
        "data_fingerprint": frame_fingerprint(rows[columns]),
        "policy": json.loads(json.dumps(policy_config.to_dict())),
    }
    if restarts > 1:  # only then a key: checkpoints from before restarts existed still resume
        expected["restarts"] = restarts
    if select_episodes:
        expected["select_episodes"] = select_episodes
    if not check_or_retrain(directory, expected, overwrite, added=added_policy_settings(policy_config)):

        def save_snapshot(epochs: int, policy, record: dict) -> None:
            where = snapshot_dir(directory, epochs)
            save_policy(policy, where, {**expected, "train": {"snapshot": record}})

        if config.snapshot_epochs and restarts > 1:
            raise ErilError("snapshots and restarts do not combine: snapshots are of one training")
        snapshot = save_snapshot if config.snapshot_epochs else None
        # A killed training continues from its last saved epoch (one state file per restart).
        states = [directory.with_name(f"{directory.name}.train_state_{r}.pt") for r in range(restarts)]
        runs = [train_policy(rows, policy_config, replace(config, seed=config.seed + RESTART_STRIDE * r), snapshot,
                             state_path=states[r], state_key={"data_fingerprint": expected["data_fingerprint"]})
                for r in range(restarts)]  # fmt: skip
        success = (
            [validation_success(p, task, select_episodes, config.seed) for p, _ in runs] if select_episodes else []
        )
        best = min(range(restarts), key=lambda r: (-success[r] if success else 0.0, selection_loss(runs[r][1])))
        policy, record = runs[best]
        if restarts > 1:
            record = {**record, "restart_selection_losses": [selection_loss(run[1]) for run in runs]}
        if success:
            record = {**record, "restart_validation_success": success, "chosen_restart": best}
        save_policy(policy, directory, {**expected, "train": record})
        for state in states:
            state.unlink(missing_ok=True)
        training_curves(directory / "curve.png", record["history"], f"{task}: behaviour cloning", record["best_epoch"])
    return json.loads((directory / "config.json").read_text())["train"]


def train_policies(
    dataset: str | Path,
    out: str | Path,
    tasks: list[str] | None = None,
    config: BCConfig | None = None,
    overwrite: bool = False,
    restarts: int = 1,
    select_episodes: int = 0,
):
    """Train (or resume) a policy per task into ``out/<task>``; writes a validation table."""
    config = config or BCConfig()
    out = Path(out)
    info = read_info(dataset)
    frame = load_key_actions(dataset, tasks)
    tasks = tasks or sorted(frame["task"].unique())
    rows = []
    if config_class(config.policy).multitask:
        if restarts > 1:
            raise ErilError(f"the {config.policy} policy trains one model for all tasks: restarts are not available")
        records = train_multitask_policies(frame, info, tasks, out, config, overwrite, dataset=dataset)
    else:
        records = {}
        for task in tqdm(tasks, desc="behaviour cloning", leave=False):
            records[task] = train_task_policy(
                frame, info["tasks"][task], task, out / task, config, overwrite, restarts, dataset, select_episodes
            )
    for task, record in records.items():
        rows.append(
            [
                paper_name(task),
                record["val_loss"],
                100 * record["val_parts"]["position_error_m"],
                record["val_parts"].get("rotation_error_deg", float("nan")),
                record["best_epoch"],
            ]
        )
    headers = ["Task", "val L_task", "val position error [cm]", "val rotation error [deg]", "best epoch"]
    if config_class(config.policy).multitask:  # one model: its validation is over all tasks at once
        headers[0] = "Task (one multi-task model: validation over all tasks)"
    table = markdown_table(headers, rows, digits=3)
    (out / "bc_validation.md").write_text(table)
    return table
