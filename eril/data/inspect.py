"""``eril inspect``: what a dataset holds, per task."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from eril import measures
from eril.data.dataset import load_episodes, load_key_actions
from eril.data.schema import read_info


def summarize(root: str | Path, measure: str = measures.DEFAULT_MEASURE) -> pd.DataFrame:
    """Per task: episodes, success, key actions, trajectory and action work (successful episodes).

    Key actions and E_act are the demos' own (counterfactual rows, if collected, are counted apart).
    ``measure``: the energy measure of the per-key-action columns (``<measure>_mean_J``; the
    paper's work: ``E_act_mean_J``). Loading verifies every shard against its manifest, so a
    damaged dataset is an error here.
    """
    measures.get(measure)
    read_info(root)
    episodes = load_episodes(root)
    actions = load_key_actions(root)
    label = measures.require_column(actions, measure, root)
    prefix = "E_act" if measure == measures.DEFAULT_MEASURE else measure
    rows = []
    demo = ~actions["counterfactual"].astype(bool)  # counterfactual rows are not the demos' key actions
    for task, eps in episodes.groupby("task", sort=True):
        ok = eps[eps["success"]]
        acts = actions[(actions["task"] == task) & actions["episode_success"] & demo]
        row = {
            "task": task,
            "episodes": len(eps),
            "success_%": 100.0 * eps["success"].mean(),
            "key_actions": int(len(acts)),
            "key_actions/ep": float(ok["n_key_actions"].mean()) if len(ok) else float("nan"),
            "work_mean_J": float(ok["trajectory_work"].mean()) if len(ok) else float("nan"),
            "work_std_J": float(ok["trajectory_work"].std(ddof=0)) if len(ok) else float("nan"),
            f"{prefix}_mean_J": float(acts[label].mean()) if len(acts) else float("nan"),
            f"{prefix}_std_J": float(acts[label].std(ddof=0)) if len(acts) else float("nan"),
        }
        if "atypical" in acts.columns:
            row["atypical"] = int(acts["atypical"].sum())
        counterfactual = int(((actions["task"] == task) & ~demo).sum())
        if counterfactual:
            row["counterfactual_rows"] = counterfactual
        rows.append(row)
    return pd.DataFrame(rows)
