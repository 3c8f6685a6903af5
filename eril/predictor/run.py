"""``eril train-predictor``: per-task predictors, the accuracy table, the filtering ablation."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from eril.data.dataset import load_key_actions
from eril.predictor.checkpoint import save_predictor
from eril.predictor.train import PredictorConfig, task_rows, train_predictor
from eril.report.plots import training_curves
from eril.report.tables import latex_table, markdown_table, paper_name
from eril.resume import checkpoint_done


def train_task_predictor(rows, tasks: list[str], directory: Path, config: PredictorConfig, title: str) -> dict:
    """Train one predictor (``tasks`` = one task, or several for a shared one) into ``directory``,
    unless it is there already with these settings; returns its per-task test metrics."""
    if not checkpoint_done(directory, train=asdict(config)):
        result = train_predictor(rows, config, tasks, shared=len(tasks) > 1)
        save_predictor(result.model, directory, {"tasks": tasks, "train": asdict(config), "metrics": result.metrics})
        training_curves(directory / "curve.png", result.history, title, result.best_epoch)
    return json.loads((directory / "config.json").read_text())["metrics"]


def _train_variant(frame, tasks, out: Path, config: PredictorConfig, shared: bool) -> dict[str, dict]:
    variant = "filtered" if config.filtered else "unfiltered"
    if shared:
        rows = pd.concat([task_rows(frame, t) for t in tasks])
        return train_task_predictor(rows, tasks, out / variant / "shared", config, f"shared predictor ({variant})")
    metrics: dict[str, dict] = {}
    for task in tqdm(tasks, desc=f"predictors ({variant})", leave=False):
        metrics.update(
            train_task_predictor(task_rows(frame, task), [task], out / variant / task, config, f"{task} ({variant})")
        )
    return metrics


def accuracy_rows(metrics: dict[str, dict]) -> list[list]:
    rows = [[paper_name(t), m["mae_J"], m["rel_pct"]] for t, m in metrics.items()]
    rows.append(["Average", float(np.mean([r[1] for r in rows])), float(np.mean([r[2] for r in rows]))])
    return rows


def train_predictors(
    dataset: str | Path,
    out: str | Path,
    tasks: list[str] | None = None,
    config: PredictorConfig | None = None,
    ablation: bool = False,
    shared: bool = False,
) -> dict:
    """Train (or resume) the predictors; write checkpoints, curves, tables and metrics."""
    config = config or PredictorConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frame = load_key_actions(dataset, tasks)
    tasks = tasks or sorted(frame["task"].unique())
    (out / "train_config.json").write_text(
        json.dumps(
            {"dataset": str(dataset), "tasks": tasks, "ablation": ablation, "shared": shared, "config": asdict(config)},
            indent=2,
        )
    )
    results = {"main": _train_variant(frame, tasks, out, config, shared=False)}
    main_name = "filtered" if config.filtered else "unfiltered"
    headers = ["Task", "MAE [J]", "Rel. [%]"]
    rows = accuracy_rows(results["main"])
    (out / "table1.md").write_text(
        f"Energy-predictor accuracy ({main_name} training), held-out test episodes\n\n"
        + markdown_table(headers, rows, digits=3)
    )
    (out / "table1.tex").write_text(
        latex_table(
            headers,
            rows,
            "Energy-predictor accuracy. Rel. = MAE / mean ground-truth action-level work.",
            "tab:predictor",
            digits=3,
        )
    )
    if ablation:
        other = replace(config, filtered=not config.filtered)
        results["ablation"] = _train_variant(frame, tasks, out, other, shared=False)
        filt, unfilt = (
            (results["main"], results["ablation"]) if config.filtered else (results["ablation"], results["main"])
        )
        ab_rows = [
            [paper_name(t), filt[t]["mae_J"], unfilt[t]["mae_J"], filt[t]["rel_pct"], unfilt[t]["rel_pct"]]
            for t in tasks
        ]
        ab_rows.append(["Average", *[float(np.mean([r[i] for r in ab_rows])) for i in range(1, 5)]])
        ab_headers = ["Task", "MAE filtered [J]", "MAE unfiltered [J]", "Rel. filtered [%]", "Rel. unfiltered [%]"]
        (out / "ablation_filtering.md").write_text(markdown_table(ab_headers, ab_rows, digits=3))
        (out / "ablation_filtering.tex").write_text(
            latex_table(
                ab_headers,
                ab_rows,
                "Predictor trained on HDBSCAN-filtered vs unfiltered data.",
                "tab:hdbscan_mae",
                digits=3,
            )
        )
    if shared:
        results["shared"] = _train_variant(frame, tasks, out, config, shared=True)
        sh_rows = [[paper_name(t), results["main"][t]["mae_J"], results["shared"][t]["mae_J"]] for t in tasks]
        sh_rows.append(["Average", float(np.mean([r[1] for r in sh_rows])), float(np.mean([r[2] for r in sh_rows]))])
        (out / "shared_vs_per_task.md").write_text(
            markdown_table(["Task", "MAE per-task [J]", "MAE shared [J]"], sh_rows, digits=3)
        )
    (out / "metrics.json").write_text(json.dumps(results, indent=2))
    return results
