"""Training the energy predictor (paper Sec. 3.2), one per task.

Huber loss on the work in J, RAdamScheduleFree (lr 3e-3, weight decay 1e-4), batch 1024,
early stopping on a validation split. Splits are by episode (a key action's neighbours in its
episode share its state, so a split by key action would leak). Schedule-free optimisers keep
two weight sequences: ``optimizer.train()`` before training steps and ``optimizer.eval()``
before evaluating or saving, or the wrong weights are measured and kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import schedulefree
import torch
from torch import nn

from eril import measures
from eril.early_stopping import EarlyStopping
from eril.errors import ErilError
from eril.predictor.model import EnergyPredictor

REQUIRED_COLUMNS = ["task", "episode", "k", "observation.state", "action", "action_work", "episode_success"]


class PredictorError(ErilError):
    """Training data or a checkpoint that the predictor cannot use."""


@dataclass
class PredictorConfig:
    # lr 3e-3 for 1,000 epochs reaches what 1e-3 reaches in 3,000 (measured on put_item_in_drawer,
    # 100 demos with 4 counterfactuals per key action, 1 thread: validation MAE 0.935 J in 114 CPU s
    # against 0.934 J in 383 s; 1e-3 for 1,000 epochs: 1.194 J). Both were still improving at
    # their last epoch, so max_epochs, not patience, ends a training.
    lr: float = 3e-3
    weight_decay: float = 1e-4
    batch_size: int = 1024
    max_epochs: int = 1000
    patience: int = 100  # epochs without a better validation MAE
    huber_delta: float = 1.0  # J
    hidden: int = 256
    layers: int = 3
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    filtered: bool = True  # drop HDBSCAN-atypical key actions from training
    # Train on the counterfactual executions too (datasets from `eril collect --counterfactuals K`):
    # the paper's predictor sees expert actions only, where the action is a function of the state.
    counterfactuals: bool = True
    seed: int = 0
    threads: int = 1  # torch CPU threads: one is fastest for an MLP this small
    # The energy measure the predictor learns (eril.measures; the paper's: work, column action_work).
    measure: str = measures.DEFAULT_MEASURE


@dataclass
class Split:
    train: np.ndarray  # episode ids
    val: np.ndarray
    test: np.ndarray


def split_episodes(episodes: np.ndarray, config: PredictorConfig, task: str) -> Split:
    """Seeded split of a task's episode ids into train / validation / test (disjoint)."""
    ids = np.unique(episodes)
    if len(ids) < 3:
        raise PredictorError(
            f"task {task!r} has {len(ids)} successful episodes; at least 3 are needed for a train/validation/test "
            "split (collect more demos)"
        )
    rng = np.random.default_rng([config.seed, len(ids)])
    ids = rng.permutation(ids)
    n_test = max(1, int(round(config.test_fraction * len(ids))))
    n_val = max(1, int(round(config.val_fraction * len(ids))))
    return Split(
        train=np.sort(ids[n_test + n_val :]), val=np.sort(ids[n_test : n_test + n_val]), test=np.sort(ids[:n_test])
    )


def task_rows(frame: pd.DataFrame, task: str, measure: str = measures.DEFAULT_MEASURE) -> pd.DataFrame:
    """Successful key actions of one task (expert and executable counterfactual ones), validated.

    Counterfactual rows (``eril collect --counterfactuals K``) share their expert row's state and
    episode, so the split by episode keeps them on the same side: the predictor learns how work
    changes with the action from them. ``measure``: the label (:mod:`eril.measures`) whose values
    must be finite; DatasetError if the dataset was collected before it existed."""
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise PredictorError(f"the dataset lacks the columns {missing} that the predictor needs")
    label = measures.require_column(frame, measure)
    rows = frame[(frame["task"] == task) & frame["episode_success"]]
    if rows.empty:
        raise PredictorError(f"task {task!r} has no successful key actions in the dataset")
    if "counterfactual" in rows.columns:
        # A counterfactual action that could not be executed has no work label (NaN): a policy
        # issuing it fails its episode, which the regression cannot use; expert labels must be finite.
        counterfactual = rows["counterfactual"].astype(bool).to_numpy()
        rows = rows[~counterfactual | np.isfinite(rows[label].to_numpy(dtype=np.float64))]
    if "atypical" in rows.columns:
        rows = rows.assign(atypical=rows["atypical"].fillna(False).astype(bool))
    work = rows[label].to_numpy(dtype=np.float64)
    if not np.all(np.isfinite(work)):
        bad = rows.loc[~np.isfinite(work), ["episode", "k"]].to_numpy().tolist()[:5]
        raise PredictorError(f"task {task!r} has non-finite {measure} labels (episode, k) = {bad}; re-collect them")
    return rows


def tensors(
    rows: pd.DataFrame, task_index: dict[str, int] | None = None, label: str = "action_work"
) -> tuple[torch.Tensor, ...]:
    """(state, action, k, work, task_id) tensors of a set of key actions; ``work`` is the ``label`` column [J]."""

    def stack(column: str, dim: int) -> torch.Tensor:
        values = rows[column].to_numpy()
        array = np.stack(values) if len(values) else np.zeros((0, dim))
        return torch.tensor(array, dtype=torch.float32).reshape(-1, dim)

    state, action = stack("observation.state", 21), stack("action", 9)
    k = torch.tensor(rows["k"].to_numpy(), dtype=torch.float32)
    work = torch.tensor(rows[label].to_numpy(), dtype=torch.float32)
    ids = [task_index[t] for t in rows["task"]] if task_index else [0] * len(rows)
    out = (state, action, k, work, torch.tensor(ids, dtype=torch.long))
    if "policy.features" in rows.columns:  # the internal-features ablation
        features = rows["policy.features"].to_numpy()
        # An empty set (no counterfactual rows in a test split) has no feature width to stack.
        array = np.stack(features) if len(features) else np.zeros((0, 0))
        out = out + (torch.tensor(array, dtype=torch.float32),)
    return out


def predict(model: EnergyPredictor, data: tuple[torch.Tensor, ...]) -> torch.Tensor:
    state, action, k, _work, task_id = data[:5]
    extra = data[5] if len(data) > 5 else None
    with torch.no_grad():
        return model(state, action, k, task_id if model.task_embedding is not None else None, extra)


def mae(model: EnergyPredictor, data: tuple[torch.Tensor, ...]) -> float:
    return float((predict(model, data) - data[3]).abs().mean()) if len(data[3]) else float("nan")


@dataclass
class TrainResult:
    model: EnergyPredictor
    history: dict[str, list[float]]  # per epoch: train loss, val MAE [J]
    best_epoch: int
    metrics: dict[str, dict[str, float]]  # per task


def train_predictor(rows: pd.DataFrame, config: PredictorConfig, tasks: list[str], shared: bool = False) -> TrainResult:
    """Train a predictor of ``config.measure`` on the successful key actions of ``tasks`` and test
    it on held-out episodes (metrics named ``*_J`` are in the measure's unit, J for every measure).

    One task: the paper's per-task predictor. Several tasks with ``shared``: one model with a
    learned task embedding.
    """
    if len(tasks) > 1 and not shared:
        raise ValueError("several tasks need shared=True (or train one predictor per task)")
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    label = measures.get(config.measure).column
    task_index = {t: i for i, t in enumerate(tasks)} if shared else None
    parts = {"train": [], "val": [], "test": [], "test_all": [], "test_counterfactual": []}
    for task in tasks:
        task_data = rows[rows["task"] == task]
        split = split_episodes(task_data["episode"].to_numpy(), config, task)
        if "counterfactual" in task_data.columns:
            is_cf = task_data["counterfactual"].astype(bool)
            counterfactual, task_data = task_data[is_cf], task_data[~is_cf]
        else:
            counterfactual = task_data.iloc[:0]
        parts["test_counterfactual"].append(counterfactual[counterfactual["episode"].isin(split.test)])
        use = task_data
        if config.filtered:
            if "atypical" not in task_data.columns:
                raise PredictorError(
                    "the dataset has no 'atypical' column: run `eril filter DATASET` first, or train --unfiltered"
                )
            use = task_data[~task_data["atypical"]]
        # Test on the typical key actions of held-out episodes (the same set for filtered and
        # unfiltered training, so the ablation compares like with like), and on all of them.
        typical = task_data[~task_data["atypical"]] if "atypical" in task_data.columns else task_data
        if config.counterfactuals:
            use = pd.concat([use, counterfactual])
        parts["train"].append(use[use["episode"].isin(split.train)])
        parts["val"].append(use[use["episode"].isin(split.val)])
        parts["test"].append(typical[typical["episode"].isin(split.test)])
        parts["test_all"].append(task_data[task_data["episode"].isin(split.test)])
    frames = {name: pd.concat(p) for name, p in parts.items()}
    train, val = tensors(frames["train"], task_index, label), tensors(frames["val"], task_index, label)

    extra_dim = train[5].shape[1] if len(train) > 5 else 0
    model = EnergyPredictor(
        hidden=config.hidden, layers=config.layers, num_tasks=len(tasks) if shared else 0, extra_dim=extra_dim
    )
    model.fit_normalization(*train[:4], extra=train[5] if extra_dim else None)
    optimizer = schedulefree.RAdamScheduleFree(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    loss_fn = nn.HuberLoss(delta=config.huber_delta)
    generator = torch.Generator().manual_seed(config.seed)
    n = train[0].shape[0]
    history: dict[str, list[float]] = {"train_loss": [], "val_mae": []}
    stopper = EarlyStopping(model, config.patience)
    for epoch in range(config.max_epochs):
        model.train()
        optimizer.train()
        order = torch.randperm(n, generator=generator)
        epoch_loss = 0.0
        for start in range(0, n, config.batch_size):
            idx = order[start : start + config.batch_size]
            task_id = train[4][idx] if shared else None
            extra = train[5][idx] if extra_dim else None
            loss = loss_fn(model(train[0][idx], train[1][idx], train[2][idx], task_id, extra), train[3][idx])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            epoch_loss += loss.item() * len(idx)
        model.eval()
        optimizer.eval()  # the averaged weights: what is evaluated and kept
        val_mae = mae(model, val)
        history["train_loss"].append(epoch_loss / n)
        history["val_mae"].append(val_mae)
        if stopper.step(val_mae, epoch):
            break
    stopper.restore()
    metrics = {}
    for task in tasks:
        pick = {name: tensors(f[f["task"] == task], task_index, label) for name, f in frames.items()}
        test_mae = mae(model, pick["test"])
        metrics[task] = {
            "mae_J": test_mae,
            "rel_pct": 100.0 * test_mae / float(pick["test"][3].mean()),
            "mae_all_J": mae(model, pick["test_all"]),
            "mae_counterfactual_J": mae(model, pick["test_counterfactual"]),  # NaN without counterfactuals
            "val_mae_J": mae(model, pick["val"]),
            "train_mae_J": mae(model, pick["train"]),
            "mean_work_J": float(pick["test"][3].mean()),
            "n_train": int(len(pick["train"][3])),
            "n_val": int(len(pick["val"][3])),
            "n_test": int(len(pick["test"][3])),
            "epochs": len(history["val_mae"]),
            "best_epoch": stopper.best_epoch,
        }
    return TrainResult(model, history, stopper.best_epoch, metrics)
