"""Plots (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def training_curves(
    path: str | Path, history: dict[str, list[float]], title: str, best_epoch: int | None = None
) -> None:
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=110)
    for name, values in history.items():
        ax.plot(values, label=name, linewidth=1)
    if best_epoch is not None and best_epoch >= 0:
        ax.axvline(best_epoch, color="gray", linestyle=":", label=f"best epoch {best_epoch}")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
