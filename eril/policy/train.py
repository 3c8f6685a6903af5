"""Behaviour cloning of a registered policy (``eril train-policy``): the pretrained baseline.

AdamW with weight decay on the policy's L_task, minibatches, a constant learning rate (or, with
``lr_schedule="cosine"``, a decay over ``max_epochs``: measured on the object-frame policy it
helped push_buttons and stack_blocks by ~20 points and took light_bulb_in from 60 to 2 %, a late
frame losing its competition once the rate fell; with ``lr_schedule="budget_cosine"``, the same
decay over the ``max_minutes`` budget, the visual policy's default), early stopping on
validation episodes (split by episode, never by key action), the best epoch's weights kept.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from eril.early_stopping import EarlyStopping
from eril.errors import ErilError
from eril.policy.base import KeyframePolicy, PolicyConfig
from eril.policy.data import expert_rows, index_batch, policy_batch
from eril.policy.factory import DEFAULT_POLICY, make_config, make_policy


@dataclass
class BCConfig:
    policy: str = DEFAULT_POLICY  # a registered policy (eril.policy.factory.policy_names())
    policy_settings: dict = field(default_factory=dict)  # overrides of the policy config's sizes
    lr: float = 1e-3
    # "cosine": lr decays to min_lr_fraction * lr at max_epochs; "constant": lr throughout;
    # "budget_cosine": the same decay over the max_minutes budget, by elapsed training time (for a
    # budgeted training that ends long before max_epochs, as the visual policy's does).
    lr_schedule: str = "constant"
    min_lr_fraction: float = 0.01
    weight_decay: float = 1e-4
    # 64 / 400 / 100: a task has 200-1,700 expert key actions, so small batches give enough steps
    # (the object-frame policy's val error was still falling at 150 epochs of batch 256).
    batch_size: int = 64
    max_epochs: int = 400
    patience: int = 100
    val_fraction: float = 0.15
    seed: int = 0
    threads: int = 1
    # Wall-clock budget [min]: training stops after the first epoch that ends past it (None: no
    # budget). Not in the resume key's spirit of "same inputs, same model": a budgeted run depends
    # on the machine's speed, which is why the record keeps every epoch's elapsed time.
    max_minutes: float | None = None
    device: str = "cpu"  # where the policy trains ("cuda" where a GPU exists); checkpoints are CPU tensors
    # Keep the best-so-far policy after these epochs as well (the curve of success against
    # training time: the record has each epoch's elapsed time); saved by train-policy under
    # <out>/snapshots/epoch_<n>/<task>. Epochs, not minutes: the same snapshot under any load.
    snapshot_epochs: list[int] = field(default_factory=list)
    # Also imitate the dataset's recovery rows (eril collect --counterfactuals K --recovery): the
    # expert's next key action from states that a perturbed key action reached.
    recovery: bool = False
    # The share of the recovery rows that each epoch draws afresh (every expert row is in every
    # epoch): under a time budget the rows per epoch set the number of passes over the demos, and
    # all recovery rows (1.3x the expert rows at K = 2) left the visual policy 18 passes, not 41.
    recovery_fraction: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.recovery_fraction <= 1.0:
            raise ErilError(f"recovery_fraction must be in (0, 1], got {self.recovery_fraction}")
        if self.recovery_fraction < 1.0 and not self.recovery:
            raise ErilError("recovery_fraction draws from the recovery rows: it needs recovery (--recovery)")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ErilError(f"max_minutes must be a positive number of minutes, got {self.max_minutes}")
        if any(isinstance(e, bool) or not isinstance(e, int) or e < 1 for e in self.snapshot_epochs):
            raise ErilError(f"snapshot_epochs must be epoch counts of at least 1, got {self.snapshot_epochs}")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ErilError(f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")
        if self.max_epochs < 1:
            raise ErilError(f"max_epochs must be at least 1 (an untrained policy is no baseline): {self.max_epochs}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ErilError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.lr <= 0 or not np.isfinite(self.lr):
            raise ErilError(f"lr must be a positive number, got {self.lr}")
        if self.lr_schedule not in ("cosine", "constant", "budget_cosine"):
            raise ErilError(f"lr_schedule must be 'cosine', 'constant' or 'budget_cosine', got {self.lr_schedule!r}")
        if not 0.0 <= self.min_lr_fraction <= 1.0:
            raise ErilError(f"min_lr_fraction must be in [0, 1], got {self.min_lr_fraction}")
        if self.batch_size < 1 or self.patience < 1:
            raise ErilError(f"batch_size and patience must be at least 1, got {self.batch_size}, {self.patience}")


def with_policy_defaults(config: BCConfig) -> BCConfig:
    """``config`` with the policy's own ``bc_defaults`` wherever ``config`` holds BCConfig's default."""
    from eril.policy.factory import config_class

    defaults = BCConfig(policy=config.policy)
    changes = {
        name: value
        for name, value in config_class(config.policy).bc_defaults.items()
        if getattr(config, name) == getattr(defaults, name)
    }
    return replace(config, **changes) if changes else config


def resume_settings(config: BCConfig) -> dict:
    """The settings a finished checkpoint must have been trained with to be kept on resume: every
    field but the device (the same model wherever it trains); a time budget only when one is set
    (checkpoints from before the option resume)."""
    settings = asdict(config)
    del settings["device"]
    for optional in ("max_minutes", "snapshot_epochs", "recovery"):
        if not settings[optional]:
            del settings[optional]
    if settings["recovery_fraction"] == 1.0:
        del settings["recovery_fraction"]
    return settings


def added_policy_settings(policy_config: PolicyConfig) -> dict[str, dict]:
    """``check_or_retrain``'s ``added`` for a key with ``"policy"``: every setting's default, so a
    checkpoint saved before a setting existed counts as made with its default (or the value in
    the config class's ``saved_before``)."""
    cls = type(policy_config)
    return {"policy": json.loads(json.dumps({**cls().to_dict(), **cls.saved_before}))}


def lr_factor(config: BCConfig, epoch: int, elapsed_s: float = 0.0) -> float:
    """The learning rate of ``epoch``, which starts ``elapsed_s`` seconds into the training, as a
    fraction of ``config.lr``."""
    if config.lr_schedule == "constant":
        return 1.0
    if config.lr_schedule == "budget_cosine":
        progress = min(elapsed_s / (60.0 * config.max_minutes), 1.0)
    else:
        progress = min(epoch / max(config.max_epochs - 1, 1), 1.0)
    low = config.min_lr_fraction
    return low + (1.0 - low) * 0.5 * (1.0 + np.cos(np.pi * progress))


def split_train_val(episodes: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    ids = np.unique(episodes)
    if len(ids) < 2:
        raise ErilError(f"{len(ids)} successful episodes: behaviour cloning needs at least 2 (one for validation)")
    ids = np.random.default_rng([seed, len(ids), 1]).permutation(ids)
    n_val = max(1, int(round(val_fraction * len(ids))))
    return np.sort(ids[n_val:]), np.sort(ids[:n_val])


def evaluate_loss(policy: KeyframePolicy, batch: dict[str, torch.Tensor]) -> tuple[float, dict]:
    policy.eval()
    with torch.no_grad():
        loss, parts = policy.imitation_loss(policy(batch), batch)
    return float(loss), parts


def policy_config_for(task: str, task_info: dict, config: BCConfig) -> PolicyConfig:
    """The configuration of ``config.policy`` for one task of a dataset (``meta/info.json``'s entry)."""
    from eril.tasks.registry import task_class

    settings = dict(config.policy_settings)
    fields = make_config(config.policy, task=task).__dataclass_fields__
    if "symmetries" in fields and "symmetries" not in settings:
        settings["symmetries"] = dict(getattr(task_class(task), "yaw_symmetries", {}))
    if "descriptions" in fields and "descriptions" not in settings:
        task_obj = task_class(task)()
        settings["descriptions"] = [task_obj.describe(v) for v in range(int(task_info["num_variations"]))]
    return make_config(
        config.policy,
        task=task,
        num_variations=int(task_info["num_variations"]),
        task_state_names=list(task_info.get("task_state_names", [])),
        **settings,
    )


def _snapshot(epochs: int, policy: KeyframePolicy, stopper: EarlyStopping, history: dict, on_snapshot) -> None:
    if on_snapshot is None:
        return
    copy_ = copy.deepcopy(policy).cpu()
    copy_.load_state_dict({k: v.cpu() for k, v in stopper.best_state.items()})
    copy_.eval()
    trained = len(history["val_loss"])
    record = {"epochs": trained, "elapsed_s": history["elapsed_s"][-1], "best_epoch": stopper.best_epoch}
    on_snapshot(epochs, copy_, record)


STATE_SAVE_EVERY_S = 60.0  # wall seconds between saves of the training state (a kill loses at most this)


def _save_state(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def _load_state(path: Path | None, key: dict) -> dict | None:
    """The saved training state at ``path`` if it was made with the same ``key``; else None (and
    a state of other inputs or settings is deleted: training starts again)."""
    if path is None or not path.exists():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 (a truncated or foreign file: start again)
        print(f"ignoring the unreadable training state {path} ({type(error).__name__}); training from the start")
        path.unlink()
        return None
    if state.get("key") != key:
        print(f"ignoring the training state {path}: it was made from other data or settings")
        path.unlink()
        return None
    return state


def _is_recovery(rows: pd.DataFrame) -> np.ndarray:
    return rows["recovery"].to_numpy(bool) if "recovery" in rows.columns else np.zeros(len(rows), bool)


def epoch_order(
    expert_index: torch.Tensor, recovery_index: torch.Tensor, recovery_fraction: float, generator: torch.Generator
) -> torch.Tensor:
    """One epoch's sample order: every expert row and a fresh random ``recovery_fraction`` of the
    recovery rows, shuffled together (with every row, the same order as a plain permutation)."""
    if recovery_fraction < 1.0 and len(recovery_index):
        keep = round(recovery_fraction * len(recovery_index))
        recovery_index = recovery_index[torch.randperm(len(recovery_index), generator=generator)[:keep]]
    index = torch.cat([expert_index, recovery_index]).sort().values
    return index[torch.randperm(len(index), generator=generator)]


def train_policy(
    rows: pd.DataFrame,
    policy_config: PolicyConfig,
    config: BCConfig,
    on_snapshot: Callable[[int, KeyframePolicy, dict], None] | None = None,
    state_path: str | Path | None = None,
    state_key: dict | None = None,
) -> tuple[KeyframePolicy, dict]:
    """Behaviour-clone one task's successful expert demos; returns the policy and its training record.

    ``on_snapshot(epochs, policy, record)``: called with a CPU copy of the best-so-far policy
    after each of ``config.snapshot_epochs`` (and for the ones training never reaches, with the
    final policy).

    ``state_path``: where the training state (weights, optimiser, schedule, early stopping,
    history, every random generator) is saved after an epoch, at most every
    :data:`STATE_SAVE_EVERY_S` seconds; a killed training given the same path, rows, configs and
    ``state_key`` continues from the last saved epoch and ends with the weights an uninterrupted
    run would have (the wall-clock budget ``max_minutes`` counts the time of every run). The
    caller deletes the file once the policy is saved."""
    if config.lr_schedule == "budget_cosine" and config.max_minutes is None:
        raise ErilError("lr_schedule 'budget_cosine' decays over the time budget: set max_minutes (--max-minutes)")
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rows = expert_rows(rows)
    train_ids, val_ids = split_train_val(rows["episode"].to_numpy(), config.val_fraction, config.seed)
    train_rows = rows[rows["episode"].isin(train_ids)]
    train = policy_batch(train_rows, policy_config)
    is_recovery = _is_recovery(train_rows)
    recovery_index, expert_index = (torch.from_numpy(np.flatnonzero(m)) for m in (is_recovery, ~is_recovery))
    val = policy_batch(rows[rows["episode"].isin(val_ids)], policy_config)
    if "task_state" in train and train["task_state"].shape[1] != policy_config.task_state_dim:
        raise ErilError(
            f"the dataset's task state has {train['task_state'].shape[1]} entries, the policy config names "
            f"{policy_config.task_state_dim}: the dataset was collected by another version of the task"
        )
    device = torch.device(config.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ErilError(f"--device {config.device}: this machine has no CUDA GPU that torch can use; use --device cpu")
    train = {name: value.to(device) for name, value in train.items()}
    val = {name: value.to(device) for name, value in val.items()}
    policy = make_policy(policy_config).to(device)
    policy.fit_normalization(train)
    policy.fit_demo_length(torch.cat([train["variation"], val["variation"]]), torch.cat([train["k"], val["k"]]))
    train, val = policy.prepare_batch(train), policy.prepare_batch(val)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(config.seed)
    n = train["action"].shape[0]
    history: dict[str, list[float]] = {"train_loss": [], "val_loss": [], "elapsed_s": []}
    stopper = EarlyStopping(policy, config.patience)
    pending = sorted(config.snapshot_epochs)
    state_path = Path(state_path) if state_path is not None else None
    key = {"bc_config": resume_settings(config), "policy": repr(policy_config), "samples": n, **(state_key or {})}
    first_epoch, elapsed_before = 0, 0.0
    saved = _load_state(state_path, key)
    if saved is not None:
        policy.load_state_dict(saved["policy"])
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        torch.set_rng_state(saved["torch_rng"])
        stopper.best, stopper.best_epoch, stopper.best_state = saved["stopper"]
        history, pending = saved["history"], saved["pending"]
        first_epoch = len(history["val_loss"])
        elapsed_before = history["elapsed_s"][-1] if history["elapsed_s"] else 0.0
        print(f"{policy_config.task}: resuming behaviour cloning after epoch {first_epoch} ({state_path})")
    last_save = time.perf_counter()
    start_time = time.perf_counter() - elapsed_before
    done = saved is not None and saved.get("finished", False)
    bar = tqdm(
        range(first_epoch, config.max_epochs if not done else first_epoch),
        desc=f"{policy_config.task}: epochs",
        leave=False,
        disable=None,
    )
    for epoch in bar:
        # Each epoch's rate, set at its start from the epoch and the time spent before it (the
        # history holds both, so a resumed training sets the same rates).
        elapsed = history["elapsed_s"][-1] if history["elapsed_s"] else 0.0
        for group in optimizer.param_groups:
            group["lr"] = config.lr * lr_factor(config, epoch, elapsed)
        policy.on_epoch_start(epoch)
        policy.train()
        order = epoch_order(expert_index, recovery_index, config.recovery_fraction, generator).to(device)
        total = 0.0
        for start in range(0, len(order), config.batch_size):
            batch = index_batch(train, order[start : start + config.batch_size])
            loss, _ = policy.imitation_loss(policy(batch), batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * batch["action"].shape[0]
        policy.on_epoch_end(epoch, train)
        val_loss, _ = evaluate_loss(policy, val)
        history["train_loss"].append(total / len(order))
        history["val_loss"].append(val_loss)
        history["elapsed_s"].append(time.perf_counter() - start_time)
        bar.set_postfix(val_loss=f"{val_loss:.4g}", refresh=False)
        stop = stopper.step(val_loss, epoch)
        while pending and epoch + 1 >= pending[0]:
            _snapshot(pending.pop(0), policy, stopper, history, on_snapshot)
        over_budget = config.max_minutes is not None and history["elapsed_s"][-1] > 60.0 * config.max_minutes
        finished = stop or over_budget or epoch + 1 == config.max_epochs
        if state_path is not None and (finished or time.perf_counter() - last_save >= STATE_SAVE_EVERY_S):
            _save_state(
                state_path,
                {
                    "key": key,
                    "policy": policy.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "generator": generator.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "stopper": (stopper.best, stopper.best_epoch, stopper.best_state),
                    "history": history,
                    "pending": pending,
                    "finished": finished,
                },
            )
            last_save = time.perf_counter()
        if finished:
            break
    stopper.restore()
    for epochs in pending:  # past the end of training: the final policy
        _snapshot(epochs, policy, stopper, history, on_snapshot)
    _, val_parts = evaluate_loss(policy, val)
    policy.cpu()
    record = {
        "config": asdict(config),
        "history": history,
        "best_epoch": stopper.best_epoch,
        "val_loss": stopper.best,
        "val_parts": val_parts,
        "train_episodes": train_ids.tolist(),
        "val_episodes": val_ids.tolist(),
    }
    return policy, record
