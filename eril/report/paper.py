"""The paper's tables and plots, from a ``reproduce`` run directory.

Table 1: predictor accuracy (MAE, Rel.) per task. Table 2: baseline vs energy-regularised
policy (success %, Work [J] over successful episodes, reduction %). Table 3: filtered vs
unfiltered predictor (MAE and fine-tuned work; all tasks, the 4 hardest and 4 easiest by
filtered MAE). Lambda sensitivity (table + success-vs-work plot) and the internal-features
predictor ablation.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from eril.report.tables import latex_table, markdown_table, paper_name


def _metrics(root: Path, variant: str, task: str) -> dict:
    return json.loads((root / "predictors" / variant / task / "config.json").read_text())["metrics"][task]


def _eval(root: Path, variant: str) -> list[dict]:
    """eval_info.json of every repeat of a variant."""
    return [json.loads(p.read_text()) for p in sorted((root / "eval" / variant).glob("repeat_*/eval_info.json"))]


def _per_task(evals: list[dict], task: str, key: str) -> list[float]:
    return [e["per_task"][task][key] for e in evals if e["per_task"][task][key] is not None]


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _pm(values: list[float], digits: int) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} +- {np.std(values):.{digits}f}"


def _write(report: Path, name: str, title: str, headers, rows, caption: str, label: str, digits: int = 2) -> str:
    md = f"## {title}\n\n" + markdown_table(headers, rows, digits)
    (report / f"{name}.md").write_text(md)
    (report / f"{name}.tex").write_text(latex_table(headers, rows, caption, label, digits))
    return md


def variant_summary(root: Path, variant: str, tasks: list[str]) -> dict:
    """Per task and on average: success % and work J (successful episodes), mean over repeats."""
    evals = _eval(root, variant)
    per_task = {}
    for task in tasks:
        per_task[task] = {
            "success": _per_task(evals, task, "pc_success"),
            "work": _per_task(evals, task, "avg_work_J"),
        }
    return {"repeats": len(evals), "per_task": per_task}


def write_report(config, root: Path, variants: dict, timings: dict) -> Path:
    root = Path(root)
    report = root / "report"
    report.mkdir(parents=True, exist_ok=True)
    tasks = list(config.tasks)
    sections = [f"# Reproduction report ({'quick' if config.quick else 'full'} run)\n"]
    sections.append(
        f"{config.demos} demos per task, {config.eval_episodes} evaluation episodes per task, "
        f"{config.repeats} repeat(s) of the main comparison, lambda = {config.main_lambda:g}, seed {config.seed}. "
        "Work [J] is the trajectory-level joint-space work (Eq. 2) averaged over successful episodes only.\n"
    )

    # Table 1: predictor accuracy
    rows = [
        [paper_name(t), _metrics(root, "filtered", t)["mae_J"], _metrics(root, "filtered", t)["rel_pct"]] for t in tasks
    ]
    rows.append(["Average", _mean([r[1] for r in rows]), _mean([r[2] for r in rows])])
    sections.append(
        _write(
            report,
            "table1_predictor",
            "Table 1: energy-predictor accuracy (held-out episodes)",
            ["Task", "MAE [J]", "Rel. [%]"],
            rows,
            "Energy-predictor accuracy. Rel. = MAE / mean ground-truth action-level work.",
            "tab:predictor",
            3,
        )
    )

    # Table 2: baseline vs fine-tuned
    main = f"lambda_{config.main_lambda:g}"
    base, ours = variant_summary(root, "baseline", tasks), variant_summary(root, main, tasks)
    rows, reductions = [], []
    for t in tasks:
        b, o = base["per_task"][t], ours["per_task"][t]
        red = (1 - _mean(o["work"]) / _mean(b["work"])) * 100 if b["work"] and o["work"] else float("nan")
        reductions.append(red)
        rows.append(
            [
                paper_name(t),
                _pm(b["success"], 1),
                _pm(o["success"], 1),
                _pm(b["work"], 1),
                _pm(o["work"], 1),
                f"{red:.1f}",
            ]
        )
    both = [t for t in tasks if base["per_task"][t]["work"] and ours["per_task"][t]["work"]]
    avg_b_work = _mean([_mean(base["per_task"][t]["work"]) for t in both])
    avg_o_work = _mean([_mean(ours["per_task"][t]["work"]) for t in both])
    avg_b_succ = _mean([_mean(base["per_task"][t]["success"]) for t in tasks])
    avg_o_succ = _mean([_mean(ours["per_task"][t]["success"]) for t in tasks])
    avg_red = (1 - avg_o_work / avg_b_work) * 100 if both else float("nan")
    rows.append(
        [
            "Average",
            f"{avg_b_succ:.1f}",
            f"{avg_o_succ:.1f}",
            f"{avg_b_work:.1f}",
            f"{avg_o_work:.1f}",
            f"{avg_red:.1f}",
        ]
    )
    sections.append(
        _write(
            report,
            "table2_main",
            f"Table 2: baseline vs energy-regularised (lambda = {config.main_lambda:g})",
            ["Task", "Success base [%]", "Success ours [%]", "Work base [J]", "Work ours [J]", "Red. [%]"],
            rows,
            "Baseline vs energy-regularised policy. Work averaged over successful episodes only.",
            "tab:main",
            1,
        )
    )
    if len(both) < len(tasks):
        sections.append(
            f"Average work over the {len(both)} tasks where both policies succeeded at least once: "
            f"{', '.join(paper_name(t) for t in both)}.\n"
        )

    # Table 3: filtering ablation, with the paper's difficult / simple groups
    unf = variant_summary(root, f"{main}_unfiltered", tasks)
    mae_f = {t: _metrics(root, "filtered", t)["mae_J"] for t in tasks}
    mae_u = {t: _metrics(root, "unfiltered", t)["mae_J"] for t in tasks}
    order = sorted(tasks, key=lambda t: mae_f[t])
    groups = {"Average over all tasks": tasks}
    if len(tasks) >= 8:
        groups["Four difficult tasks"] = order[-4:]
        groups["Four simple tasks"] = order[:4]
    rows = []
    for name, group in groups.items():
        # Work compares like with like: only tasks where both fine-tuned variants succeeded.
        common = [t for t in group if ours["per_task"][t]["work"] and unf["per_task"][t]["work"]]
        fw = [_mean(ours["per_task"][t]["work"]) for t in common]
        uw = [_mean(unf["per_task"][t]["work"]) for t in common]
        rows.append(
            [
                f"{name} ({len(common)} with work)",
                _mean([mae_f[t] for t in group]),
                _mean([mae_u[t] for t in group]),
                _mean(fw),
                _mean(uw),
            ]
        )
    sections.append(
        _write(
            report,
            "table3_filtering",
            "Table 3: atypical-data filtering (HDBSCAN)",
            ["Task group", "MAE filtered [J]", "MAE unfiltered [J]", "FT work filtered [J]", "FT work unfiltered [J]"],
            rows,
            "Ablation of atypical-data filtering; groups by largest / smallest filtered MAE.",
            "tab:hdbscan",
            2,
        )
    )

    # Lambda sensitivity
    lam_rows, points = [], [("baseline", avg_b_succ, avg_b_work)]
    lam_rows.append(["baseline (not fine-tuned)", avg_b_succ, avg_b_work, 0.0])
    for lam in config.lambdas:
        s = variant_summary(root, f"lambda_{lam:g}", tasks)
        succ = _mean([_mean(s["per_task"][t]["success"]) for t in tasks])
        work = _mean([_mean(s["per_task"][t]["work"]) for t in both if s["per_task"][t]["work"]])
        label = f"{lam:g}" if lam else "0 (fine-tuned, no energy term)"
        lam_rows.append([label, succ, work, (1 - work / avg_b_work) * 100])
        points.append((f"lambda={lam:g}", succ, work))
    sections.append(
        _write(
            report,
            "lambda_sensitivity",
            "Sensitivity to the energy weight lambda",
            ["lambda", "Success [%]", "Work [J]", "Red. [%]"],
            lam_rows,
            "Sensitivity to lambda (average over tasks).",
            "tab:lambda",
            1,
        )
    )
    _plot_lambda(report / "lambda_sensitivity.png", points)
    sections.append("![lambda sensitivity](lambda_sensitivity.png)\n")

    # Internal features
    internal = variant_summary(root, f"{main}_internal", tasks)
    mae_i = _mean([_metrics(root, "internal", t)["mae_J"] for t in tasks])
    rows = [
        ["State + action (ours)", _mean(list(mae_f.values())), avg_o_succ, avg_o_work],
        [
            "+ policy features",
            mae_i,
            _mean([_mean(internal["per_task"][t]["success"]) for t in tasks]),
            _mean([_mean(internal["per_task"][t]["work"]) for t in both if internal["per_task"][t]["work"]]),
        ],
    ]
    sections.append(
        _write(
            report,
            "internal_features",
            "Predictor with the policy's internal features",
            ["Predictor inputs", "MAE [J]", "Success [%]", "Work [J]"],
            rows,
            "Energy predictor with internal policy features.",
            "tab:internal",
            2,
        )
    )

    sections.append("## Run\n\n" + "\n".join(f"- {k}: {v:.1f} s" for k, v in timings.items()) + "\n")
    sections.append(
        "Configs and seeds: `reproduce_config.json` (copied here), dataset `dataset/meta/info.json`, "
        "every checkpoint's `config.json`, every evaluation's `eval_info.json`.\n"
    )
    shutil.copy(root / "reproduce_config.json", report / "reproduce_config.json")
    (report / "README.md").write_text("\n".join(sections))
    (report / "summary.json").write_text(
        json.dumps(
            {
                "baseline": base,
                "ours": ours,
                "unfiltered": unf,
                "internal": internal,
                "average": {
                    "success_base": avg_b_succ,
                    "success_ours": avg_o_succ,
                    "work_base": avg_b_work,
                    "work_ours": avg_o_work,
                    "reduction_pct": avg_red,
                },
                "timings": timings,
            },
            indent=2,
        )
    )
    return report


def _plot_lambda(path: Path, points: list[tuple[str, float, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    works = [p[2] for p in points]
    succ = [p[1] for p in points]
    ax.scatter(works, succ, color="tab:blue")  # points, not a curve: lambdas are not ordered in work
    for label, s, w in points:
        ax.annotate(label, (w, s), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.set_xlabel("Work [J] (successful episodes, average over tasks)")
    ax.set_ylabel("Success [%]")
    ax.set_title("Energy weight: success vs work")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
