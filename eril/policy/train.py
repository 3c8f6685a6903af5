"""Behaviour cloning of the built-in policy (``eril train-policy``): the pretrained baseline.

Adam with weight decay on L_task, minibatches of 256, early stopping on validation episodes
(split by episode, never by key action).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import torch

from eril.early_stopping import EarlyStopping
from eril.errors import ErilError
from eril.policy.data import index_batch, policy_batch
from eril.policy.state_mlp import StateMLPPolicy


@dataclass
class BCConfig:
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_size: int = 256
    max_epochs: int = 1500
    patience: int = 200
    hidden: int = 256
    layers: int = 3
    val_fraction: float = 0.15
    seed: int = 0
    threads: int = 1


def split_train_val(episodes: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    ids = np.unique(episodes)
    if len(ids) < 2:
        raise ErilError(f"{len(ids)} successful episodes: behaviour cloning needs at least 2 (one for validation)")
    ids = np.random.default_rng([seed, len(ids), 1]).permutation(ids)
    n_val = max(1, int(round(val_fraction * len(ids))))
    return np.sort(ids[n_val:]), np.sort(ids[:n_val])


def evaluate_loss(policy, batch) -> tuple[float, dict]:
    policy.eval()
    with torch.no_grad():
        loss, parts = policy.imitation_loss(policy(batch), batch)
    return float(loss), parts


def anchor_triples(names: list[str]) -> list[list[int]]:
    """Index triples of the ``<obj>.x, <obj>.y, <obj>.z`` entries of a task state."""
    index = {n: i for i, n in enumerate(names)}
    triples = []
    for name in names:
        if name.endswith(".x"):
            stem = name[:-2]
            if f"{stem}.y" in index and f"{stem}.z" in index:
                triples.append([index[name], index[f"{stem}.y"], index[f"{stem}.z"]])
    return triples


def train_policy(
    rows: pd.DataFrame, num_variations: int, config: BCConfig, anchors: list[list[int]] | None = None
) -> tuple[StateMLPPolicy, dict]:
    """Behaviour-clone one task's successful demos; returns the policy and its training record.

    ``anchors``: index triples of object positions in the task state (see :func:`anchor_triples`).
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rows = rows[rows["episode_success"]]
    train_ids, val_ids = split_train_val(rows["episode"].to_numpy(), config.val_fraction, config.seed)
    train = policy_batch(rows[rows["episode"].isin(train_ids)])
    val = policy_batch(rows[rows["episode"].isin(val_ids)])
    policy = StateMLPPolicy(
        train["task_state"].shape[1], num_variations, hidden=config.hidden, layers=config.layers, anchors=anchors
    )
    policy.fit_normalization(train)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(config.seed)
    n = train["action"].shape[0]
    history: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
    stopper = EarlyStopping(policy, config.patience)
    for epoch in range(config.max_epochs):
        policy.train()
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for start in range(0, n, config.batch_size):
            batch = index_batch(train, order[start : start + config.batch_size])
            loss, _ = policy.imitation_loss(policy(batch), batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * batch["action"].shape[0]
        val_loss, _ = evaluate_loss(policy, val)
        history["train_loss"].append(total / n)
        history["val_loss"].append(val_loss)
        if stopper.step(val_loss, epoch):
            break
    stopper.restore()
    _, val_parts = evaluate_loss(policy, val)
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
