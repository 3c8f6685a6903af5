"""``eril finetune``: fine-tune a pretrained policy with the frozen energy predictor.

L_total = L_task + lambda * (E_hat - E_min) / (E_max - E_min), lambda = 10 in the paper. LAMB
(pytorch-optimizer's maintained implementation), lr 1e-4, linear warm-up then cosine
annealing (torch's schedulers), early stopping on the validation episodes' L_total. Only the
policy's parameters change. With lambda = 0 (or no predictor) this is plain imitation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import pandas as pd
import torch
from pytorch_optimizer import Lamb

from eril.early_stopping import EarlyStopping
from eril.finetune.energy import energy_loss
from eril.policy.base import KeyframePolicy
from eril.policy.data import index_batch, policy_batch
from eril.policy.train import split_train_val
from eril.predictor.model import EnergyPredictor


@dataclass
class FinetuneConfig:
    lam: float = 10.0
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 64
    max_epochs: int = 300
    warmup_fraction: float = 0.05  # of all optimiser steps
    patience: int = 40  # epochs without a better validation L_total
    val_fraction: float = 0.15
    seed: int = 0
    threads: int = 1
    # Imitation loss weight of rotation during fine-tuning: a 5 deg error costs as much as the
    # whole energy range would at lambda = 1 (see StateMLPPolicy). None keeps the policy's own.
    rotation_scale_deg: float | None = 5.0


def _losses(policy, predictor, batch, lam):
    output = policy(batch)
    task_loss, _ = policy.imitation_loss(output, batch)
    if predictor is None or lam == 0.0:
        return task_loss, task_loss, torch.zeros(())
    e_loss = energy_loss(predictor, output, batch)
    return task_loss + lam * e_loss, task_loss, e_loss


def finetune_policy(
    policy: KeyframePolicy, predictor: EnergyPredictor | None, rows: pd.DataFrame, config: FinetuneConfig
) -> tuple[KeyframePolicy, dict]:
    """Fine-tune a copy of ``policy`` on the successful key actions in ``rows``."""
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    policy = copy.deepcopy(policy)
    if config.rotation_scale_deg is not None and isinstance(getattr(policy, "config", None), dict):
        policy.config["rotation_scale_deg"] = config.rotation_scale_deg
    if predictor is not None:
        predictor = copy.deepcopy(predictor).freeze()
    rows = rows[rows["episode_success"]]
    train_ids, val_ids = split_train_val(rows["episode"].to_numpy(), config.val_fraction, config.seed)
    train = policy_batch(rows[rows["episode"].isin(train_ids)])
    val = policy_batch(rows[rows["episode"].isin(val_ids)])
    n = train["action"].shape[0]
    steps_per_epoch = math.ceil(n / config.batch_size)
    total_steps = steps_per_epoch * config.max_epochs
    warmup = max(1, int(config.warmup_fraction * total_steps))
    optimizer = Lamb(policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.SequentialLR(
        optimizer,
        [
            torch.optim.lr_scheduler.LinearLR(optimizer, start_factor=0.01, total_iters=warmup),
            torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(1, total_steps - warmup)),
        ],
        milestones=[warmup],
    )
    generator = torch.Generator().manual_seed(config.seed)

    def validate() -> tuple[float, float, float]:
        policy.eval()
        with torch.no_grad():
            total, task, energy = _losses(policy, predictor, val, config.lam)
        return float(total), float(task), float(energy)

    history: dict[str, list[float]] = {"val_total": [], "val_task": [], "val_energy": [], "train_total": []}
    stopper = EarlyStopping(policy, config.patience, min_delta=1e-7, initial=validate()[0])
    start_val = validate()
    for epoch in range(config.max_epochs):
        policy.train()
        order = torch.randperm(n, generator=generator)
        running = 0.0
        for start in range(0, n, config.batch_size):
            batch = index_batch(train, order[start : start + config.batch_size])
            total, _, _ = _losses(policy, predictor, batch, config.lam)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            scheduler.step()
            running += total.item() * batch["action"].shape[0]
        v_total, v_task, v_energy = validate()
        history["train_total"].append(running / n)
        history["val_total"].append(v_total)
        history["val_task"].append(v_task)
        history["val_energy"].append(v_energy)
        if stopper.step(v_total, epoch):
            break
    stopper.restore()
    end_val = validate()
    record = {
        "config": asdict(config),
        "history": history,
        "best_epoch": stopper.best_epoch,
        "val_before": dict(zip(("total", "task", "energy"), start_val, strict=True)),
        "val_after": dict(zip(("total", "task", "energy"), end_val, strict=True)),
    }
    return policy, record
