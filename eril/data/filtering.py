"""``eril filter``: flag atypical successful key actions with HDBSCAN (paper, Sec. 3.2).

Per task, HDBSCAN clusters the successful episodes' key actions in the standardised 2-D space
(arm-motion magnitude [rad], action-level work [J]). Points that fall in no cluster (label -1)
are atypical: re-grasps, stuck states, accidental contact, high torque for little motion.
Nothing is deleted: a boolean ``atypical`` column is added to every data shard (False for key
actions of failed episodes, which no learner trains on), the parameters go to
``meta/filter.json`` and a scatter plot per task to ``plots/``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from sklearn.cluster import HDBSCAN

from eril.data import schema
from eril.data.dataset import load_key_actions
from eril.data.schema import DatasetError


@dataclass(frozen=True)
class FilterConfig:
    # A cluster needs at least this fraction of a task's key actions (and min_cluster_size_floor).
    # Large clusters: only points in sparse regions far from the motion-work trend become noise
    # (at 2 % a task's key actions split into many small clusters and ~20 % of them are noise).
    min_cluster_fraction: float = 0.10
    min_cluster_size_floor: int = 5
    min_samples: int = 5  # density estimate neighbourhood (HDBSCAN's min_samples)


def atypical_mask(arm_motion: np.ndarray, work: np.ndarray, config: FilterConfig) -> tuple[np.ndarray, dict]:
    """HDBSCAN noise points of one task, in the standardised (arm motion, work) plane."""
    points = np.column_stack([arm_motion, work]).astype(np.float64)
    n = len(points)
    if n < 2 * config.min_cluster_size_floor:
        raise DatasetError(
            f"{n} successful key actions are too few to cluster (need {2 * config.min_cluster_size_floor})"
        )
    std = points.std(axis=0)
    z = (points - points.mean(axis=0)) / np.where(std > 0, std, 1.0)
    params = {
        "min_cluster_size": max(config.min_cluster_size_floor, int(round(config.min_cluster_fraction * n))),
        "min_samples": min(config.min_samples, n - 1),
    }
    labels = HDBSCAN(**params, copy=True).fit_predict(z)
    return labels == -1, {**params, "n_clusters": int(labels.max() + 1)}


def _plot(path: Path, task: str, motion: np.ndarray, work: np.ndarray, atypical: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    ax.scatter(motion[~atypical], work[~atypical], s=8, c="tab:blue", label=f"kept ({(~atypical).sum()})")
    ax.scatter(motion[atypical], work[atypical], s=18, c="tab:red", marker="x", label=f"atypical ({atypical.sum()})")
    ax.set_xlabel("arm motion [rad]")
    ax.set_ylabel("action work E_act [J]")
    ax.set_title(f"{task}: HDBSCAN filtering")
    ax.legend(loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _validate(config: FilterConfig) -> None:
    """Refuse parameters that cannot cluster (e.g. a fraction of 5 flags every point atypical)."""
    fraction = config.min_cluster_fraction
    if not (isinstance(fraction, (int, float)) and np.isfinite(fraction) and 0 < fraction <= 1):
        raise DatasetError(f"--min-cluster-fraction must be in (0, 1], got {fraction!r}")
    for name, value in (
        ("--min-samples", config.min_samples),
        ("min_cluster_size_floor", config.min_cluster_size_floor),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise DatasetError(f"{name} must be an integer of at least 1, got {value!r}")


def filter_dataset(root: str | Path, config: FilterConfig | None = None, plots: bool = True) -> pd.DataFrame:
    """Flag atypical key actions in place; returns a per-task summary table."""
    config = config or FilterConfig()
    _validate(config)
    root = Path(root)
    frame = load_key_actions(root)
    frame["atypical"] = False
    summary, params = [], {}
    for task, rows in frame.groupby("task", sort=True):
        ok = rows[rows["episode_success"]]
        if ok.empty:
            raise DatasetError(f"task {task!r} in {root} has no successful episodes to filter")
        mask, p = atypical_mask(ok["arm_motion"].to_numpy(), ok["action_work"].to_numpy(), config)
        frame.loc[ok.index[mask], "atypical"] = True
        params[task] = p
        summary.append(
            {
                "task": task,
                "key_actions": len(ok),
                "atypical": int(mask.sum()),
                "removed_%": 100.0 * mask.mean(),
                "clusters": p["n_clusters"],
            }
        )
        if plots:
            _plot(
                root / "plots" / f"filter_{task}.png",
                task,
                ok["arm_motion"].to_numpy(),
                ok["action_work"].to_numpy(),
                mask,
            )
    _write_column(root, frame)
    meta = {
        "method": "sklearn.cluster.HDBSCAN",
        "space": ["arm_motion (standardised)", "action_work (standardised)"],
        "config": asdict(config),
        "per_task": params,
        "counts": {s["task"]: {"key_actions": s["key_actions"], "atypical": s["atypical"]} for s in summary},
    }
    (root / "meta" / "filter.json").write_text(json.dumps(meta, indent=2))
    return pd.DataFrame(summary)


def _write_column(root: Path, frame: pd.DataFrame) -> None:
    """Add/replace the ``atypical`` column in every complete data shard (atomic rewrite)."""
    flags = frame.set_index(["task", "episode", "k"])["atypical"]
    for path in sorted((root / "data").glob("*/shard-*.parquet")):
        if not (root / "episodes" / path.parent.name / path.name).exists():
            continue
        table = schema.read_table(path, schema.KEY_ACTION_SCHEMA, ["task", "episode", "k"])
        keys = pd.MultiIndex.from_arrays(
            [table["task"].to_numpy(zero_copy_only=False), table["episode"].to_numpy(), table["k"].to_numpy()]
        )
        column = pa.array(flags.reindex(keys).fillna(False).to_numpy(dtype=bool))
        if "atypical" in table.column_names:
            table = table.set_column(table.column_names.index("atypical"), "atypical", column)
        else:
            table = table.append_column("atypical", column)
        schema.write_shard_table(root, path, table)  # atomic, and keeps the shard's manifest in agreement
