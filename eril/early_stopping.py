"""Early stopping for the training loops (predictor, behaviour cloning, fine-tuning)."""

from __future__ import annotations

import copy

from torch import nn


class EarlyStopping:
    """Keeps the weights with the best validation value; says when patience has run out."""

    def __init__(self, module: nn.Module, patience: int, min_delta: float = 1e-6, initial: float = float("inf")):
        self.module = module
        self.patience = patience
        self.min_delta = min_delta
        self.best = initial
        self.best_epoch = -1
        self.best_state = copy.deepcopy(module.state_dict())

    def step(self, value: float, epoch: int) -> bool:
        """Record epoch ``epoch``'s validation ``value`` (lower is better); True means stop."""
        if value < self.best - self.min_delta:
            self.best, self.best_epoch = value, epoch
            self.best_state = copy.deepcopy(self.module.state_dict())
            return False
        return epoch - self.best_epoch >= self.patience

    def restore(self) -> None:
        """Load the best weights back into the module (in eval mode)."""
        self.module.load_state_dict(self.best_state)
        self.module.eval()
