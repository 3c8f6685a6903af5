"""``eril finetune``: fine-tune a pretrained policy with the frozen energy predictor.

The paper's formulation ("fixed"): L_total = L_task + lambda * (E_hat - E_min) / (E_max - E_min),
lambda = 10, E_min / E_max the whole training label range. Normalised by a range of ~60 J, a
fixed lambda moves the optimum of imitation + energy by about a millimetre (measured), so three
other formulations go through the same loop:

- ``per_waypoint``: the same, normalised per key-action index k by that key action's own range
  of measured work (expert and counterfactual executions: how much work a change of this very
  action can save), so that every key action's term has the same leverage.
- ``projected``: the energy gradient's component against the imitation gradient is removed
  before the step (a PCGrad / PEGrad-style projection): the energy term may move the policy only
  in directions that do not undo imitation, so lambda can be large.
- ``constrained``: minimise normalised predicted work subject to L_task <= (1 + budget) *
  L_task of the pretrained policy, as a Lagrangian with a multiplier mu on the imitation loss
  updated by dual ascent (lambda is the initial 1 / mu): the success-constrained lambda the
  paper names as future work.

LAMB (pytorch-optimizer), lr 1e-4, linear warm-up then cosine annealing (torch's schedulers),
early stopping on the validation episodes' L_total. Only the policy's parameters change. With
lambda = 0 (or no predictor) every formulation is plain imitation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import pandas as pd
import torch
from pytorch_optimizer import Lamb

from eril import measures
from eril.early_stopping import EarlyStopping
from eril.errors import ConfigError
from eril.finetune.energy import predicted_work
from eril.policy.base import KeyframePolicy
from eril.policy.data import expert_rows, index_batch, policy_batch
from eril.policy.train import split_train_val
from eril.predictor.model import EnergyPredictor

FORMULATIONS = ("fixed", "per_waypoint", "projected", "constrained")


@dataclass
class FinetuneConfig:
    lam: float = 10.0
    formulation: str = "fixed"  # one of FORMULATIONS
    budget: float = 0.5  # constrained: allowed relative increase of L_task over the pretrained policy's
    dual_lr: float = 0.05  # constrained: step of the multiplier's dual ascent (per optimiser step)
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 64
    max_epochs: int = 300
    warmup_fraction: float = 0.05  # of all optimiser steps
    patience: int = 40  # epochs without a better validation L_total
    val_fraction: float = 0.15
    seed: int = 0
    threads: int = 1
    # Imitation loss weight of rotation during fine-tuning: a 5 deg error costs as much as 1 cm
    # (see StateMLPPolicy). None keeps the policy's own.
    rotation_scale_deg: float | None = 5.0
    # Which key actions the energy term acts on: "all" (the paper), or "free_space": only those
    # whose expert action checks collisions (RLBench marks grasps, presses, drags and other
    # contact moves ignore_collisions). Measured: a 1-3 mm shift of a grasp or a drag, which the
    # term buys for ~1 % of predicted work, took reach_and_drag from 98 % to 0 % success.
    energy_on: str = "all"
    # The energy measure being lowered (eril.measures): the frozen predictor must predict it, and
    # per_waypoint takes its ranges from its column. The paper's: work.
    measure: str = measures.DEFAULT_MEASURE

    def __post_init__(self) -> None:
        """Refuse settings that would fine-tune nonsense (``--lam nan``, ``--lam -100``, ``--max-epochs 0``)."""
        if not (isinstance(self.lam, (int, float)) and math.isfinite(self.lam) and self.lam >= 0):
            raise ConfigError(f"--lam must be a finite number >= 0 (the paper: 10), got {self.lam!r}")
        if self.formulation not in FORMULATIONS:
            raise ConfigError(f"unknown fine-tuning formulation {self.formulation!r}; choose from {list(FORMULATIONS)}")
        measures.get(self.measure)  # an unknown name fails here, with the measures listed
        if self.energy_on not in ("all", "free_space"):
            raise ConfigError(f"--energy-on must be 'all' or 'free_space', got {self.energy_on!r}")
        for name in ("budget", "dual_lr"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"fine-tuning {name} must be a finite number >= 0, got {getattr(self, name)!r}")
        for name in ("max_epochs", "patience", "batch_size", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                flag = "--max-epochs" if name == "max_epochs" else name
                raise ConfigError(f"fine-tuning {flag} must be an integer of at least 1, got {value!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"fine-tuning lr must be a finite number > 0, got {self.lr!r}")
        for name in ("warmup_fraction", "val_fraction"):
            if not 0 <= getattr(self, name) < 1:
                raise ConfigError(f"fine-tuning {name} must be in [0, 1), got {getattr(self, name)!r}")


def work_range_per_k(rows: pd.DataFrame, max_k: int, label: str = "action_work") -> tuple[torch.Tensor, torch.Tensor]:
    """E_min[k], E_max[k] [J]: the measured range of the ``label`` column for each key-action index
    (all executions)."""
    work = rows[label].to_numpy(dtype=np.float64)
    k = rows["k"].to_numpy()
    finite = np.isfinite(work)
    lo, hi = np.full(max_k, np.nan), np.full(max_k, np.nan)
    for i in range(max_k):
        sel = finite & (k == i)
        if sel.any():
            lo[i], hi[i] = work[sel].min(), work[sel].max()
    # Indices never executed in the data fall back to the whole range.
    lo = np.where(np.isnan(lo), np.nanmin(work[finite]), lo)
    hi = np.where(np.isnan(hi), np.nanmax(work[finite]), hi)
    return torch.tensor(lo, dtype=torch.float32), torch.tensor(hi, dtype=torch.float32)


class _Objective:
    """The energy part of a formulation: the normalised predicted work of a batch."""

    def __init__(self, predictor: EnergyPredictor, config: FinetuneConfig, rows: pd.DataFrame, max_k: int):
        self.predictor, self.config = predictor, config
        if config.formulation == "per_waypoint":
            self.lo, self.hi = work_range_per_k(rows, max_k, measures.require_column(rows, config.measure))

    def __call__(self, output, batch) -> torch.Tensor:
        if self.config.formulation == "per_waypoint":
            k = batch["k"].long().clamp(0, len(self.lo) - 1)
            lo, hi = self.lo[k], self.hi[k]
            per_sample = (predicted_work(self.predictor, output, batch) - lo) / (hi - lo).clamp_min(1e-3)
        else:
            per_sample = self.predictor.normalized_energy(predicted_work(self.predictor, output, batch))
        if self.config.energy_on == "free_space":
            # Averaged over the batch, so that lambda keeps its meaning; contact moves weigh 0.
            per_sample = per_sample * (batch["action"][:, 8] < 0.5).to(per_sample.dtype)
        return per_sample.mean()


def finetune_policy(
    policy: KeyframePolicy, predictor: EnergyPredictor | None, rows: pd.DataFrame, config: FinetuneConfig
) -> tuple[KeyframePolicy, dict]:
    """Fine-tune a copy of ``policy`` on the successful expert key actions in ``rows``.

    ``rows`` may hold counterfactual executions: they are never imitated, but the
    ``per_waypoint`` formulation takes its per-key-action work ranges from them.
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    policy = copy.deepcopy(policy)
    if config.rotation_scale_deg is not None and hasattr(policy.config, "rotation_scale_deg"):
        policy.config = replace(policy.config, rotation_scale_deg=config.rotation_scale_deg)
    use_energy = predictor is not None and config.lam > 0.0
    objective = None
    if use_energy:
        predictor = copy.deepcopy(predictor).freeze()
        all_rows = rows[rows["episode_success"].astype(bool)]
        objective = _Objective(predictor, config, all_rows, policy.config.max_key_actions)
    rows = expert_rows(rows)
    train_ids, val_ids = split_train_val(rows["episode"].to_numpy(), config.val_fraction, config.seed)
    train = policy_batch(rows[rows["episode"].isin(train_ids)], policy.config)
    val = policy_batch(rows[rows["episode"].isin(val_ids)], policy.config)
    train, val = policy.prepare_batch(train), policy.prepare_batch(val)
    n = train["action"].shape[0]
    steps_per_epoch = math.ceil(n / config.batch_size)
    total_steps = steps_per_epoch * config.max_epochs
    warmup = max(1, int(config.warmup_fraction * total_steps))
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = Lamb(params, lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.SequentialLR(
        optimizer,
        [
            torch.optim.lr_scheduler.LinearLR(optimizer, start_factor=0.01, total_iters=warmup),
            torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(1, total_steps - warmup)),
        ],
        milestones=[warmup],
    )
    generator = torch.Generator().manual_seed(config.seed)

    def losses(batch) -> tuple[torch.Tensor, torch.Tensor]:
        output = policy(batch)
        task_loss, _ = policy.imitation_loss(output, batch)
        e_loss = objective(output, batch) if use_energy else torch.zeros(())
        return task_loss, e_loss

    # The constrained form's budget: the pretrained policy's training imitation loss.
    policy.eval()
    with torch.no_grad():
        budget = (1.0 + config.budget) * float(losses(train)[0])
    mu = 1.0 / config.lam if use_energy else 1.0  # Lagrange multiplier on L_task (constrained)

    def total(task_loss: torch.Tensor, e_loss: torch.Tensor) -> torch.Tensor:
        if not use_energy:
            return task_loss
        if config.formulation == "constrained":
            return e_loss + mu * (task_loss - budget)
        return task_loss + config.lam * e_loss

    def validate() -> tuple[float, float, float]:
        policy.eval()
        with torch.no_grad():
            task_loss, e_loss = losses(val)
        if config.formulation == "constrained" and use_energy:
            # Model selection for the constrained form: predicted work among the epochs that keep
            # the imitation budget on validation (a violation counts as its excess, heavily).
            value = float(e_loss) + 1e3 * max(0.0, float(task_loss) - budget)
        else:
            value = float(total(task_loss, e_loss))
        return value, float(task_loss), float(e_loss)

    history: dict[str, list[float]] = {"val_total": [], "val_task": [], "val_energy": [], "train_total": [], "mu": []}
    start_val = validate()
    stopper = EarlyStopping(policy, config.patience, min_delta=1e-7, initial=start_val[0])
    projections = 0
    for epoch in range(config.max_epochs):
        policy.train()
        order = torch.randperm(n, generator=generator)
        running = 0.0
        for start in range(0, n, config.batch_size):
            batch = index_batch(train, order[start : start + config.batch_size])
            task_loss, e_loss = losses(batch)
            optimizer.zero_grad(set_to_none=True)
            if use_energy and config.formulation == "projected":
                g_task = torch.autograd.grad(task_loss, params, retain_graph=True, allow_unused=True)
                g_energy = torch.autograd.grad(e_loss, params, allow_unused=True)
                g_task = [torch.zeros_like(p) if g is None else g for p, g in zip(params, g_task, strict=True)]
                g_energy = [torch.zeros_like(p) if g is None else g for p, g in zip(params, g_energy, strict=True)]
                dot = sum((a * b).sum() for a, b in zip(g_task, g_energy, strict=True))
                if dot < 0:  # conflict: drop the energy gradient's component along -g_task
                    norm2 = sum((a * a).sum() for a in g_task).clamp_min(1e-12)
                    g_energy = [e - dot / norm2 * t for t, e in zip(g_task, g_energy, strict=True)]
                    projections += 1
                for p, t, e in zip(params, g_task, g_energy, strict=True):
                    p.grad = t + config.lam * e
                value = task_loss + config.lam * e_loss
            else:
                value = total(task_loss, e_loss)
                value.backward()
            optimizer.step()
            scheduler.step()
            if use_energy and config.formulation == "constrained":
                mu = max(0.0, mu + config.dual_lr * (float(task_loss.detach()) - budget))
            running += float(value.detach()) * batch["action"].shape[0]
        v_total, v_task, v_energy = validate()
        history["train_total"].append(running / n)
        history["val_total"].append(v_total)
        history["val_task"].append(v_task)
        history["val_energy"].append(v_energy)
        history["mu"].append(mu)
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
        "task_budget": budget,
        "projected_steps": projections,
    }
    return policy, record
