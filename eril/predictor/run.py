"""``eril train-predictor``: per-task predictors, the accuracy table, the filtering ablation."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from eril import measures
from eril.data.dataset import load_key_actions
from eril.errors import ConfigError
from eril.predictor.checkpoint import read_config, save_predictor
from eril.predictor.train import PredictorConfig, task_rows, train_predictor
from eril.report.plots import training_curves
from eril.report.tables import latex_table, markdown_table, paper_name
from eril.resume import check_or_retrain, dataset_fingerprint, frame_fingerprint

_POSITIVE_INTS = ("batch_size", "max_epochs", "patience", "hidden", "layers", "threads")


def validate_predictor_config(config: PredictorConfig) -> None:
    """Refuse settings that would train nothing or nonsense (e.g. ``--max-epochs 0``): ConfigError."""
    values = {f.name: getattr(config, f.name) for f in fields(config)}
    for name in _POSITIVE_INTS:
        value = values.get(name)
        if name in values and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            flag = "--max-epochs" if name == "max_epochs" else name
            raise ConfigError(f"predictor {flag} must be an integer of at least 1, got {value!r}")
    for name in ("lr", "huber_delta"):
        if name in values and not (math.isfinite(values[name]) and values[name] > 0):
            raise ConfigError(f"predictor {name} must be a finite number > 0, got {values[name]!r}")
    if "measure" in values:
        measures.get(values["measure"])  # an unknown name fails here, with the measures listed
    if "weight_decay" in values and not (math.isfinite(values["weight_decay"]) and values["weight_decay"] >= 0):
        raise ConfigError(f"predictor weight_decay must be finite and >= 0, got {values['weight_decay']!r}")
    val, test = values.get("val_fraction", 0.15), values.get("test_fraction", 0.15)
    if not (0 < val < 1 and 0 < test < 1 and val + test < 1):
        raise ConfigError(
            f"predictor val_fraction and test_fraction must be in (0, 1) with a sum < 1, got {val}, {test}"
        )


def predictor_key(rows, tasks: list[str], config: PredictorConfig, data: str | None = None) -> dict:
    """The resume key of a predictor: its settings, its tasks and the identity of its training rows
    (``data``, if given, stands for that identity)."""
    data = data if data is not None else frame_fingerprint(rows)
    return {"train": measures.resume_settings(asdict(config)), "tasks": list(tasks), "data": data}


def train_task_predictor(
    rows,
    tasks: list[str],
    directory: Path,
    config: PredictorConfig,
    title: str,
    overwrite: bool = False,
    data_key: str | None = None,
) -> dict:
    """Train one predictor (``tasks`` = one task, or several for a shared one) into ``directory``,
    unless it is there already from these rows and settings; returns its per-task test metrics.

    A complete checkpoint there from other rows (another dataset, a re-filtered one) or other
    settings is refused (:class:`eril.errors.ResumeError`) unless ``overwrite``. ``data_key``:
    what identifies the rows instead of their fingerprint, for rows with computed columns (a
    policy's features) whose last bits depend on the code version that computed them.
    """
    validate_predictor_config(config)
    key = predictor_key(rows, tasks, config, data_key)
    if not check_or_retrain(directory, key, overwrite=overwrite):
        result = train_predictor(rows, config, tasks, shared=len(tasks) > 1)
        extra = {k: v for k, v in key.items() if k != "tasks"}
        save_predictor(result.model, directory, {**extra, "metrics": result.metrics}, tasks=tasks)
        training_curves(directory / "curve.png", result.history, title, result.best_epoch)
    return read_config(directory / "config.json")["metrics"]


def _train_variant(
    frame, tasks, out: Path, config: PredictorConfig, shared: bool, overwrite: bool = False
) -> dict[str, dict]:
    variant = "filtered" if config.filtered else "unfiltered"
    if shared:
        rows = pd.concat([task_rows(frame, t, config.measure) for t in tasks])
        return train_task_predictor(
            rows, tasks, out / variant / "shared", config, f"shared predictor ({variant})", overwrite
        )
    metrics: dict[str, dict] = {}
    for task in tqdm(tasks, desc=f"predictors ({variant})", leave=False):
        metrics.update(
            train_task_predictor(
                task_rows(frame, task, config.measure),
                [task],
                out / variant / task,
                config,
                f"{task} ({variant})",
                overwrite,
            )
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
    overwrite: bool = False,
) -> dict:
    """Train (or resume) the predictors; write checkpoints, curves, tables and metrics.

    Resuming skips a checkpoint only if it was trained from the same rows with the same
    settings; one from another dataset or other settings is refused unless ``overwrite``.
    """
    config = config or PredictorConfig()
    validate_predictor_config(config)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a directory")
    frame = load_key_actions(dataset, tasks)
    measures.require_column(frame, config.measure, dataset)  # before anything is trained or written
    tasks = tasks or sorted(frame["task"].unique())
    out.mkdir(parents=True, exist_ok=True)
    results = {"main": _train_variant(frame, tasks, out, config, shared=False, overwrite=overwrite)}
    # Written once the checkpoints in --out are known to come from this dataset (a refused
    # resume leaves the record of the dataset they do come from).
    (out / "train_config.json").write_text(
        json.dumps(
            {
                "dataset": str(dataset),
                "dataset_fingerprint": dataset_fingerprint(dataset, tasks),
                "tasks": tasks,
                "ablation": ablation,
                "shared": shared,
                "config": asdict(config),
            },
            indent=2,
        )
    )
    main_name = "filtered" if config.filtered else "unfiltered"
    headers = ["Task", "MAE [J]", "Rel. [%]"]
    rows = accuracy_rows(results["main"])
    of = "" if config.measure == measures.DEFAULT_MEASURE else f" of {config.measure}"
    (out / "table1.md").write_text(
        f"Energy-predictor accuracy{of} ({main_name} training), held-out test episodes\n\n"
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
        results["ablation"] = _train_variant(frame, tasks, out, other, shared=False, overwrite=overwrite)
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
        results["shared"] = _train_variant(frame, tasks, out, config, shared=True, overwrite=overwrite)
        sh_rows = [[paper_name(t), results["main"][t]["mae_J"], results["shared"][t]["mae_J"]] for t in tasks]
        sh_rows.append(["Average", float(np.mean([r[1] for r in sh_rows])), float(np.mean([r[2] for r in sh_rows]))])
        (out / "shared_vs_per_task.md").write_text(
            markdown_table(["Task", "MAE per-task [J]", "MAE shared [J]"], sh_rows, digits=3)
        )
    (out / "metrics.json").write_text(json.dumps(results, indent=2))
    return results
