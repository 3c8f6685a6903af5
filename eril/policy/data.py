"""Behaviour-cloning batches from a dataset: one sample per key action of a successful demo."""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch


def policy_batch(rows: pd.DataFrame) -> dict[str, torch.Tensor]:
    """Observation at the start of key action k and the expert action a*_k, as tensors."""
    return {
        "robot_state": torch.tensor(np.stack(rows["observation.state"].to_numpy()), dtype=torch.float32),
        "task_state": torch.tensor(np.stack(rows["observation.task_state"].to_numpy()), dtype=torch.float32),
        "variation": torch.tensor(rows["variation"].to_numpy(), dtype=torch.long),
        "k": torch.tensor(rows["k"].to_numpy(), dtype=torch.long),
        "action": torch.tensor(np.stack(rows["action"].to_numpy()), dtype=torch.float32),
    }


def index_batch(batch: dict[str, torch.Tensor], idx: torch.Tensor) -> dict[str, torch.Tensor]:
    return {name: value[idx] for name, value in batch.items()}
