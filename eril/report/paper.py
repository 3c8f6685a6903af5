"""The paper's tables and plots, from a ``reproduce`` run directory (paths from :mod:`eril.layout`).

One function per table; each returns its Markdown section and writes ``<name>.md`` and
``<name>.tex`` into the report directory.

- Table 1: predictor accuracy (MAE, Rel.) per task.
- Baseline selection: each behaviour-cloning seed's validation success, and the one chosen.
- Table 2: the main lambda against the not-fine-tuned baseline AND against the lambda = 0
  control (fine-tuning without the energy term): success with 95 % intervals; work as the
  unpaired mean over each policy's own successes and as the PAIRED difference over the
  episodes both solved (absolute J and %, bootstrap interval; "includes 0" where it does).
- Formulations: each fine-tuning formulation at the main lambda, paired against both.
- Table 3: filtered vs unfiltered predictor (MAE; fine-tuned work paired), all tasks and the
  paper's 4 hardest / 4 easiest by filtered MAE.
- Lambda sensitivity (table + success-vs-work plot), the internal-features ablation.
- Data efficiency: the baseline's success against demos per task, with intervals (plot).
- Headroom: the share of episode work that moving actions by 1-5 cm could save, from the
  dataset's counterfactual executions (:mod:`eril.data.headroom`).
- Energy measures: how the measures of :mod:`eril.measures` rank the dataset's key actions
  against the paper's work (Spearman, per task; :mod:`eril.report.measures`).

Every average names the tasks it covers. Headlines ("lowers work by X %") are printed only
where the paired interval excludes 0; the quick run is labelled a smoke test throughout.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eril import layout
from eril.evaluate import stats
from eril.evaluate.compare import CompareError, cell, compare_evaluations, to_json
from eril.evaluate.stats import Estimate
from eril.layout import RunLayout
from eril.report.tables import latex_table, markdown_table, paper_name

SMOKE = "smoke test, not evidence"


# ------------------------------------------------------------------ reading the run
@dataclass
class ReportContext:
    """What every table reads: the run's config and layout, with evaluations cached."""

    config: object  # ReproduceConfig
    run: RunLayout
    report: Path
    tasks: list[str]
    _evals: dict = field(default_factory=dict)
    _compares: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)  # what goes to summary.json

    @property
    def quick(self) -> bool:
        return bool(self.config.quick)

    @property
    def main(self) -> str:
        return layout.lambda_variant(self.config.main_lambda)

    @property
    def control(self) -> str:
        return layout.lambda_variant(0.0)

    def title(self, text: str) -> str:
        return f"{text} ({SMOKE})" if self.quick else text

    def evals(self, variant: str, where: RunLayout | None = None) -> list[dict]:
        """eval_info.json of every training seed of ``variant`` (seed order); [] if none."""
        where = where or self.run
        key = (str(where.root), variant)
        if key not in self._evals:
            infos = []
            for s in range(getattr(self.config, "train_seeds", 1)):
                path = where.eval_info(variant, s)
                if path.exists():
                    infos.append(json.loads(path.read_text()))
                else:
                    break  # seeds are paired by position: stop at the first missing one
            self._evals[key] = infos
        return self._evals[key]

    def compare(self, a: str, b: str, tasks: list[str] | None = None) -> dict | None:
        """B against A, paired (None when either was not evaluated)."""
        key = (a, b, tuple(tasks or self.tasks))
        if key not in self._compares:
            ea, eb = self.evals(a), self.evals(b)
            try:
                self._compares[key] = compare_evaluations(ea, eb, list(tasks or self.tasks)) if ea and eb else None
            except CompareError:
                self._compares[key] = None
        return self._compares[key]


def _metrics(ctx: ReportContext, kind: str, task: str) -> dict:
    return json.loads((ctx.run.predictor(kind, task) / "config.json").read_text())["metrics"][task]


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _write(ctx: ReportContext, name: str, title: str, headers, rows, caption: str, label: str, digits: int = 2) -> str:
    md = f"## {ctx.title(title)}\n\n" + markdown_table(headers, rows, digits)
    (ctx.report / f"{name}.md").write_text(md)
    (ctx.report / f"{name}.tex").write_text(latex_table(headers, rows, caption, label, digits))
    return md


def _tasks_text(tasks) -> str:
    return ", ".join(paper_name(t) for t in tasks)


def variant_figures(evals: list[dict], tasks: list[str]) -> dict:
    """Per task and averaged: success [%] and work [J] over own successes, with 95 % intervals.

    Pools the training seeds (hierarchical bootstrap); ``per_seed`` holds each seed's average
    success, so training noise can be read directly too."""
    per_task = {}
    for t in tasks:
        succ = [np.array([r["success"] for r in e["per_episode"] if r["task"] == t], dtype=float) for e in evals]
        work = [np.array([r["work_J"] for r in e["per_episode"] if r["task"] == t and r["success"]]) for e in evals]
        per_task[t] = {"success": stats.success_rate(succ), "work": stats.mean_interval(work), "_s": succ, "_w": work}
    worked = [t for t in tasks if per_task[t]["work"] is not None]
    avg_success = stats.success_average({t: per_task[t]["_s"] for t in tasks})
    avg_work = stats.task_average({t: per_task[t]["_w"] for t in worked}) if worked else None
    per_seed = [stats.success_average({t: [per_task[t]["_s"][s]] for t in tasks}) for s in range(len(evals))]
    for v in per_task.values():
        del v["_s"], v["_w"]
    return {"per_task": per_task, "success": avg_success, "work": avg_work, "per_seed_success": per_seed}


def _figures(ctx: ReportContext, variant: str, where: RunLayout | None = None) -> dict | None:
    evals = ctx.evals(variant, where)
    return variant_figures(evals, ctx.tasks) if evals else None


def _paired_pct(cmp: dict | None, task: str | None = None) -> str:
    if cmp is None:
        return "not evaluated"
    row = cmp["average"] if task is None else cmp["per_task"].get(task)
    pw = row["paired_work"] if row else None
    return cell(pw.diff_pct if pw else None, signed=True)


def headline(ctx: ReportContext, cmp: dict | None, name_a: str, name_b: str) -> str:
    """One sentence on the paired work change of B against A, claiming only what the interval
    supports; the quick run claims nothing."""
    if cmp is None:
        return f"{name_b} against {name_a}: not evaluated."
    avg = cmp["average"]
    pw = avg["paired_work"]
    sd = avg["success_diff"]
    if pw is None:
        return f"{name_b} against {name_a}: no episode both solved, so no work comparison."
    where = f"paired over {avg['n_both']} episodes both solved, {len(avg['work_tasks'])} tasks"
    text = (
        f"{name_b} against {name_a} ({where}): work {stats.describe_difference(pw.diff_pct, '%')} "
        f"({stats.describe_difference(pw.diff_J, 'J')}); success {stats.describe_difference(sd, 'points')}."
    )
    if ctx.quick:
        return text + f" Quick run: a {SMOKE}; no reduction is claimed."
    if pw.diff_pct.includes(0.0):
        return text + " The interval includes 0: no work difference is resolved."
    verb = "lowers" if pw.diff_pct.value < 0 else "raises"
    return text + f" {name_b} {verb} work by {abs(pw.diff_pct.value):.1f} % (interval excludes 0)."


# ------------------------------------------------------------------ the tables
def header(ctx: ReportContext) -> str:
    c = ctx.config
    kind = "quick" if ctx.quick else "full"
    lines = [f"# Reproduction report ({kind} run)\n"]
    if ctx.quick:
        lines.append(
            f"**Quick run: a {SMOKE}.** It checks that every stage runs; with {c.eval_episodes} episodes per "
            "task its intervals are too wide to support any reduction, and none is claimed.\n"
        )
    lines.append(
        f"{c.demos} demos per task; main comparisons: {c.train_seeds} training seed(s) x {c.eval_episodes} "
        f"evaluation episodes per task (seed s of every variant on the same scenes); lambda sweep and "
        f"ablations: training seed 0, {c.side_episodes} episodes per task; main lambda = {c.main_lambda:g}; "
        f"run seed {c.seed}; tasks: {_tasks_text(ctx.tasks)}. Work [J] is the trajectory-level joint-space work "
        "(Eq. 2). Intervals are 95 %: Wilson for one task's success (one seed), bootstrap otherwise "
        "(stratified by task for averages; hierarchical over training seeds and episodes when there are "
        "several seeds). Paired work differences are over the episodes both policies solved.\n"
    )
    return "\n".join(lines)


def table1_predictor(ctx: ReportContext) -> str:
    rows = [
        [paper_name(t), _metrics(ctx, "filtered", t)["mae_J"], _metrics(ctx, "filtered", t)["rel_pct"]]
        for t in ctx.tasks
    ]
    rows.append([f"Average ({len(ctx.tasks)} tasks)", _mean([r[1] for r in rows]), _mean([r[2] for r in rows])])
    return _write(
        ctx,
        "table1_predictor",
        "Table 1: energy-predictor accuracy (held-out episodes)",
        ["Task", "MAE [J]", "Rel. [%]"],
        rows,
        "Energy-predictor accuracy. Rel. = MAE / mean ground-truth action-level work.",
        "tab:predictor",
        3,
    )


def table2_main(ctx: ReportContext) -> str:
    base, ctrl, ours = (_figures(ctx, v) for v in (layout.BASELINE, ctx.control, ctx.main))
    if base is None or ours is None:
        return f"## {ctx.title('Table 2')}\n\nnot evaluated.\n"
    vs_base = ctx.compare(layout.BASELINE, ctx.main)
    vs_ctrl = ctx.compare(ctx.control, ctx.main)
    lam = f"{ctx.config.main_lambda:g}"

    def fig(f, t, key):
        return "-" if f is None else cell(f["per_task"][t][key])

    rows = []
    for t in ctx.tasks:
        rows.append(
            [
                paper_name(t),
                fig(base, t, "success"),
                fig(ctrl, t, "success"),
                fig(ours, t, "success"),
                fig(base, t, "work"),
                fig(ctrl, t, "work"),
                fig(ours, t, "work"),
                _paired_pct(vs_base, t),
                _paired_pct(vs_ctrl, t),
            ]
        )
    rows.append(
        [
            f"Average ({len(ctx.tasks)} tasks; work: tasks with 2+ successes)",
            cell(base["success"]),
            cell(ctrl["success"]) if ctrl else "-",
            cell(ours["success"]),
            cell(base["work"]),
            cell(ctrl["work"]) if ctrl else "-",
            cell(ours["work"]),
            _paired_pct(vs_base),
            _paired_pct(vs_ctrl),
        ]
    )
    md = _write(
        ctx,
        "table2_main",
        f"Table 2: energy-regularised (lambda = {lam}) against the baseline and the lambda = 0 control",
        [
            "Task",
            "Success base [%]",
            "Success lambda=0 [%]",
            f"Success lambda={lam} [%]",
            "Work base [J]",
            "Work lambda=0 [J]",
            f"Work lambda={lam} [J]",
            "Paired work vs base [%]",
            "Paired work vs lambda=0 [%]",
        ],
        rows,
        "Success and work (unpaired: each policy's own successful episodes) with 95 % intervals; paired "
        "work: relative difference over the episodes both policies solved.",
        "tab:main",
        1,
    )
    notes = [
        headline(ctx, vs_base, "the baseline", f"lambda = {lam}"),
        headline(ctx, vs_ctrl, "lambda = 0 (fine-tuning without the energy term)", f"lambda = {lam}"),
        headline(ctx, ctx.compare(layout.BASELINE, ctx.control), "the baseline", "lambda = 0"),
    ]
    for name, cmp in (("against the baseline", vs_base), ("against lambda = 0", vs_ctrl)):
        if cmp is not None and cmp["average"]["paired_work"] is not None:
            notes.append(
                f"Paired work {name} averages the {len(cmp['average']['work_tasks'])} tasks with 2+ episodes both "
                f"solved: {_tasks_text(cmp['average']['work_tasks'])}."
            )
    covered = [
        f"{name}: {_tasks_text(f['work'].tasks) if f and f['work'] else 'none'}"
        for name, f in (("baseline", base), ("lambda = 0", ctrl), (f"lambda = {lam}", ours))
    ]
    notes.append("Unpaired work averages cover the tasks with 2+ successes: " + "; ".join(covered) + ".")
    if ours["per_seed_success"] and len(ours["per_seed_success"]) > 1:
        notes.append(_per_seed_sentence({"baseline": base, "lambda = 0": ctrl, f"lambda = {lam}": ours}))
    ctx.summary["table2"] = {
        "baseline": _avg_json(base),
        "control": _avg_json(ctrl),
        "ours": _avg_json(ours),
        "paired_vs_baseline": to_json(vs_base["average"]) if vs_base else None,
        "paired_vs_control": to_json(vs_ctrl["average"]) if vs_ctrl else None,
    }
    return md + "\n" + "\n\n".join(notes) + "\n"


def _per_seed_sentence(figures: dict) -> str:
    parts = []
    for name, f in figures.items():
        if f is None:
            continue
        seeds = ", ".join(e.fmt() for e in f["per_seed_success"])
        parts.append(f"{name}: {seeds}")
    return "Average success per training seed (each over its own episodes): " + "; ".join(parts) + "."


def _avg_json(f: dict | None) -> dict | None:
    if f is None:
        return None
    return {
        "success": f["success"].to_dict(),
        "work": f["work"].to_dict() if f["work"] else None,
        "per_seed_success": [e.to_dict() for e in f["per_seed_success"]],
    }


def formulations_table(ctx: ReportContext) -> str:
    """Every fine-tuning formulation at the main lambda, paired against the baseline and lambda = 0."""
    rows, notes, summary = [], [], {}
    detail = {t: [paper_name(t)] for t in ctx.tasks}  # per task: each formulation's success and work
    for formulation in ctx.config.formulations:
        name = layout.formulation_variant(ctx.config.main_lambda, formulation)
        f = _figures(ctx, name)
        if f is None:
            rows.append([formulation, "not run", "-", "-", "-", "-"])
            for t in ctx.tasks:
                detail[t] += ["-", "-"]
            continue
        vs_base, vs_ctrl = ctx.compare(layout.BASELINE, name), ctx.compare(ctx.control, name)
        for t in ctx.tasks:
            detail[t] += [cell(f["per_task"][t]["success"]), _paired_pct(vs_base, t)]
        n_seeds = len(ctx.evals(name))
        rows.append(
            [formulation, str(n_seeds), cell(f["success"]), cell(f["work"]), _paired_pct(vs_base), _paired_pct(vs_ctrl)]
        )
        notes.append(headline(ctx, vs_base, "the baseline", f"{formulation}"))
        notes.append(headline(ctx, vs_ctrl, "lambda = 0", f"{formulation}"))
        summary[formulation] = {
            **(_avg_json(f) or {}),
            "paired_vs_baseline": to_json(vs_base["average"]) if vs_base else None,
            "paired_vs_control": to_json(vs_ctrl["average"]) if vs_ctrl else None,
        }
    ctx.summary["formulations"] = summary
    headers = ["Task"] + [h for f in ctx.config.formulations for h in (f"{f}: success [%]", f"{f}: work vs base [%]")]
    (ctx.report / "formulations_detail.md").write_text(markdown_table(headers, list(detail.values()), 1))
    md = _write(
        ctx,
        "formulations",
        f"Fine-tuning formulations at lambda = {ctx.config.main_lambda:g}",
        [
            "Formulation",
            "training seeds",
            f"Success [%] ({len(ctx.tasks)} tasks)",
            "Work [J] (own successes)",
            "Paired work vs base [%]",
            "Paired work vs lambda=0 [%]",
        ],
        rows,
        "Fine-tuning formulations: fixed (the paper's), per-waypoint normalisation, projected gradient, "
        "constrained (Lagrange lambda). Paired work over the episodes both solved.",
        "tab:formulations",
        1,
    )
    per_task = "Per task (success, and paired work against the baseline): `formulations_detail.md`."
    return md + "\n" + "\n\n".join(notes) + f"\n\n{per_task}\n"


def table3_filtering(ctx: ReportContext) -> str:
    tasks = ctx.tasks
    mae_f = {t: _metrics(ctx, "filtered", t)["mae_J"] for t in tasks}
    mae_u = {t: _metrics(ctx, "unfiltered", t)["mae_J"] for t in tasks}
    order = sorted(tasks, key=lambda t: mae_f[t])
    groups = {"All tasks": tasks}
    if len(tasks) >= 8:
        groups["Four difficult tasks"] = order[-4:]
        groups["Four simple tasks"] = order[:4]
    unfiltered = layout.unfiltered_variant(ctx.config.main_lambda)
    rows, notes = [], []
    for name, group in groups.items():
        cmp = ctx.compare(ctx.main, unfiltered, group)  # seed 0 of both: the ablation has one seed
        avg = cmp["average"] if cmp else None
        rows.append(
            [
                f"{name} ({_tasks_text(group)})",
                _mean([mae_f[t] for t in group]),
                _mean([mae_u[t] for t in group]),
                cell(avg["work_a"]) if avg else "-",
                cell(avg["work_b"]) if avg else "-",
                _paired_pct(cmp),
            ]
        )
        if avg and avg["paired_work"] is not None:
            notes.append(f"{name}: work averages cover {_tasks_text(avg['work_tasks'])}.")
    md = _write(
        ctx,
        "table3_filtering",
        "Table 3: atypical-data filtering (HDBSCAN)",
        [
            "Task group",
            "MAE filtered [J]",
            "MAE unfiltered [J]",
            "FT work filtered [J]",
            "FT work unfiltered [J]",
            "Paired work unfiltered vs filtered [%]",
        ],
        rows,
        "Ablation of atypical-data filtering; groups by largest / smallest filtered MAE; fine-tuned work "
        "with 95 % intervals, paired over episodes both solved (training seed 0).",
        "tab:hdbscan",
        2,
    )
    return md + "\n" + "\n".join(notes) + "\n"


def lambda_table(ctx: ReportContext) -> str:
    base = _figures(ctx, layout.BASELINE)
    rows, points = [], []
    if base is not None:
        rows.append(["baseline (not fine-tuned)", cell(base["success"]), cell(base["work"]), "-", "-"])
        points.append(("baseline", base))
    for lam in sorted(set(ctx.config.lambdas) | {ctx.config.main_lambda}):
        name = layout.lambda_variant(lam)
        f = _figures(ctx, name)
        if f is None:
            continue
        label = f"{lam:g}" if lam else "0 (fine-tuned, no energy term)"
        vs_ctrl = ctx.compare(ctx.control, name) if lam else None
        rows.append(
            [
                label,
                cell(f["success"]),
                cell(f["work"]),
                _paired_pct(ctx.compare(layout.BASELINE, name)),
                _paired_pct(vs_ctrl) if lam else "-",
            ]
        )
        points.append((f"lambda={lam:g}", f))
    md = _write(
        ctx,
        "lambda_sensitivity",
        "Sensitivity to the energy weight lambda",
        ["lambda", "Success [%]", "Work [J] (own successes)", "Paired work vs base [%]", "Paired work vs lambda=0 [%]"],
        rows,
        "Sensitivity to lambda (averages over tasks; paired over episodes both solved, on the seeds both have).",
        "tab:lambda",
        1,
    )
    _plot_lambda(ctx.report / "lambda_sensitivity.png", points, ctx.quick)
    note = (
        f"Success averages cover {len(ctx.tasks)} tasks; work averages the tasks where the policy succeeded at "
        "least twice (they differ between rows: compare rows with the paired columns)."
    )
    return md + "\n" + note + "\n\n![lambda sensitivity](lambda_sensitivity.png)\n"


def internal_table(ctx: ReportContext) -> str:
    name = layout.internal_variant(ctx.config.main_lambda)
    ours, internal = _figures(ctx, ctx.main), _figures(ctx, name)
    mae_f = _mean([_metrics(ctx, "filtered", t)["mae_J"] for t in ctx.tasks])
    have_internal = all((ctx.run.predictor("internal", t) / "config.json").exists() for t in ctx.tasks)
    mae_i = _mean([_metrics(ctx, "internal", t)["mae_J"] for t in ctx.tasks]) if have_internal else float("nan")
    cmp = ctx.compare(ctx.main, name)
    rows = [
        [
            "State + action (ours)",
            mae_f,
            cell(ours["success"]) if ours else "-",
            cell(ours["work"]) if ours else "-",
            "-",
        ],
        [
            "+ policy features",
            mae_i,
            cell(internal["success"]) if internal else "not run",
            cell(internal["work"]) if internal else "-",
            _paired_pct(cmp),
        ],
    ]
    return _write(
        ctx,
        "internal_features",
        "Predictor with the policy's internal features",
        ["Predictor inputs", "MAE [J]", "Success [%]", "Work [J] (own successes)", "Paired work vs ours [%]"],
        rows,
        "Energy predictor with internal policy features (training seed 0, paired over episodes both solved).",
        "tab:internal",
        2,
    )


def data_efficiency_section(ctx: ReportContext) -> str:
    """Success of the baseline (training seed 0) against demos per task, with intervals."""
    from eril.reproduce import data_efficiency_points, selects_baseline

    points = []
    for n in data_efficiency_points(ctx.config):
        where = ctx.run if n == ctx.config.demos else ctx.run.data_efficiency(n)
        # At every demo a selected baseline is the best of several seeds: the curve takes seed 0.
        name = layout.CANDIDATE if n == ctx.config.demos and selects_baseline(ctx.config) else layout.BASELINE
        evals = ctx.evals(name, where)[:1]  # seed 0
        if evals:
            points.append((n, variant_figures(evals, ctx.tasks)))
    if not points:
        return f"## {ctx.title('Data efficiency')}\n\nnot evaluated.\n"
    headers = ["Task", *[f"{n} demos" for n, _ in points]]
    rows = [[paper_name(t), *[cell(f["per_task"][t]["success"]) for _, f in points]] for t in ctx.tasks]
    rows.append([f"Average ({len(ctx.tasks)} tasks)", *[cell(f["success"]) for _, f in points]])
    md = _write(
        ctx,
        "data_efficiency",
        "Data efficiency: baseline success [%] against demos per task",
        headers,
        rows,
        "Success of the baseline policy (training seed 0) trained on the first N demos of each task, 95 % intervals.",
        "tab:data_efficiency",
        1,
    )
    _plot_data_efficiency(ctx.report / "data_efficiency.png", points, ctx.quick)
    ctx.summary["data_efficiency"] = {str(n): f["success"].to_dict() for n, f in points}
    episodes = ", ".join(f"{n} demos: {f['success'].n} episodes" for n, f in points)
    return md + f"\nEpisodes behind each average: {episodes}.\n\n![data efficiency](data_efficiency.png)\n"


def measures_section(ctx: ReportContext) -> str:
    """The energy measures' rank agreement over the run's dataset (cheap: one read, no training), and
    the change of every measure from the baseline to the main lambda where the evaluations carry them."""
    from eril.data.dataset import load_key_actions
    from eril.data.schema import DatasetError
    from eril.report.measures import agreement_section, changes_section, paired_measure_changes

    try:
        frame = load_key_actions(ctx.run.dataset, ctx.tasks)
    except DatasetError:
        return ""  # no dataset in this run directory (a report of copied evaluations)
    text = agreement_section(frame, ctx.report, f" ({SMOKE})" if ctx.quick else "")
    base, ours = ctx.evals(layout.BASELINE), ctx.evals(ctx.main)
    if base and ours:
        lam = f"lambda = {ctx.config.main_lambda:g}"
        text += changes_section(paired_measure_changes(base, ours), "the baseline", lam)
    return text


def selection_section(ctx: ReportContext) -> str:
    """Which behaviour-cloning seed became the baseline of each task, and its validation success."""
    records = {t: json.loads(ctx.run.selection(t).read_text()) for t in ctx.tasks if ctx.run.selection(t).exists()}
    if not records:
        return ""
    seeds = len(next(iter(records.values()))["validation_success"])
    # A record names its candidates (a seed, and settings other than the default); older ones
    # had seeds only.
    labels = next(iter(records.values())).get("candidates") or [f"seed {s}" for s in range(seeds)]
    rows = []
    for task, r in records.items():
        # None: not trained, since an earlier candidate solved every validation scene
        success = ["-" if v is None else 100 * v for v in r["validation_success"]]
        rows.append([paper_name(task), *success, labels[int(r["chosen_seed"])]])
    episodes = next(iter(records.values()))["episodes"]
    ctx.summary["selection"] = {t: r["chosen_seed"] for t, r in records.items()}
    md = _write(
        ctx,
        "selection",
        "Baseline selection: validation success [%] of each behaviour-cloning candidate",
        ["Task", *labels, "baseline"],
        rows,
        f"Each behaviour-cloning candidate rolled out on {episodes} validation scenes per task (scenes no "
        "evaluation uses); the best became the baseline that every variant is fine-tuned from.",
        "tab:selection",
        0,
    )
    return md + (
        f"\nThe baseline is the best of {seeds} candidates ({', '.join(labels)}) by {episodes} validation "
        "rollouts per task, validated in order until one solves every scene (a dash: not trained, since "
        "no later candidate could have been chosen) "
        "(model selection, as a user would deploy it); its repeats in Table 2 are the same policy on "
        "other scenes, and the fine-tuned variants' seeds are fine-tuning seeds. The data-efficiency "
        "curve uses seed 0 at every point.\n"
    )


def budget_section(ctx: ReportContext) -> str:
    """The constrained formulation's budget per task (eril.finetune.budget): each budget tried, its
    validation success next to the baseline's on the same scenes, and the one kept."""
    from eril.finetune.budget import PRETRAINED

    name = layout.formulation_variant(ctx.config.main_lambda, layout.CONSTRAINED)
    rows, episodes = [], None
    for task in ctx.tasks:
        for s in range(getattr(ctx.config, "train_seeds", 1)):
            path = ctx.run.budget_candidates(name, s, task) / "selection.json"
            if not path.exists():
                continue
            r = json.loads(path.read_text())
            episodes = r["key"]["episodes"]
            tried = ", ".join(f"{t['budget']:g}: {100 * t['validation_success']:.0f}" for t in r["tried"])
            chosen = "baseline kept" if r["chosen_budget"] == PRETRAINED else f"{r['chosen_budget']:g}"
            rows.append([paper_name(task), s, 100 * r["pretrained_validation_success"], tried, chosen])
            ctx.summary.setdefault("constrained_budget", {}).setdefault(task, {})[s] = r["chosen_budget"]
    if not rows:
        return ""
    md = _write(
        ctx,
        "constrained_budget",
        "Success-constrained budget of the constrained formulation",
        ["Task", "seed", "baseline val. success [%]", "budget: val. success [%]", "kept"],
        rows,
        f"Budgets tried loosest first, each fine-tuned policy rolled out on {episodes} validation scenes "
        "(no evaluation's); the first within the tolerance of the baseline's success was kept.",
        "tab:constrained_budget",
        0,
    )
    tolerance = 100 * getattr(ctx.config, "budget_tolerance", 0.05)
    return md + (
        f"\nEach budget bounds L_task at (1 + budget) x the pretrained policy's. Tried loosest first on "
        f"{episodes} validation scenes per task; the first whose success is at least the baseline's minus "
        f"{tolerance:g} points was kept, else the baseline itself (the energy term not applied). Table 2's "
        "constrained row is that policy.\n"
    )


def finetune_outcome_section(ctx: ReportContext) -> str:
    """How far fine-tuning moved each variant from the pretrained policy, from the checkpoints'
    records: a fine-tuning whose validation L_total never beat the pretrained policy's keeps the
    pretrained weights (best epoch -1), and is then the baseline under another name."""
    from eril.reproduce import variants

    rows, detail = [], []
    for variant in variants(ctx.config).values():
        if variant.name == layout.BASELINE:
            continue
        records = []
        for s in variant.seeds:
            for task in ctx.tasks:
                path = ctx.run.policy(variant.name, s, task) / "config.json"
                if path.exists():
                    record = json.loads(path.read_text()).get("finetune", {})
                    if "val_before" in record:
                        records.append((s, task, record))
        if not records:
            continue

        def change(record: dict, part: str) -> float:
            before, after = record["val_before"][part], record["val_after"][part]
            return 100.0 * (after - before) / before if before else float("nan")

        moved = [r for _, _, r in records if r.get("best_epoch", -1) >= 0]
        rows.append(
            [
                variant.name,
                f"{len(moved)} / {len(records)}",
                _mean([change(r, "task") for r in moved]) if moved else None,
                _mean([change(r, "energy") for r in moved]) if moved else None,
            ]
        )
        for s, task, r in records:
            detail.append(
                [variant.name, s, paper_name(task), r.get("best_epoch", -1), change(r, "task"), change(r, "energy")]
            )
    if not rows:
        return ""
    ctx.summary["finetune_moved"] = {r[0]: r[1] for r in rows}
    headers = ["Task", "best epoch", "val L_task change [%]", "val L_energy change [%]"]
    (ctx.report / "finetune_outcome_detail.md").write_text(
        markdown_table(["Variant", "seed", *headers], [[d[0], d[1], *d[2:]] for d in detail], 2)
    )
    md = _write(
        ctx,
        "finetune_outcome",
        "Fine-tuning outcome: how many (task, seed) fine-tunings left the pretrained policy",
        ["Variant", "moved", "val L_task change [%]", "val L_energy change [%]"],
        rows,
        "A fine-tuning keeps the pretrained policy unless some epoch lowers its validation L_total; "
        "changes are means over the fine-tunings that moved.",
        "tab:finetune_outcome",
    )
    return md + (
        "\nA fine-tuning that moved none of a variant's (task, seed) pairs is the baseline under another name: "
        "its paired differences are 0 by construction. Per task and seed: `finetune_outcome_detail.md`.\n"
    )


def headroom_section(ctx: ReportContext) -> str:
    """What small action changes could save at all, from the dataset's counterfactual executions
    (:mod:`eril.data.headroom`): the ceiling next to which the formulations' savings stand."""
    from eril.data.dataset import load_key_actions
    from eril.data.headroom import headroom_markdown, headroom_table
    from eril.data.schema import DatasetError

    title = f"## {ctx.title('Headroom: what moving actions by 1-5 cm could save')}\n\n"
    try:
        frame = load_key_actions(ctx.run.dataset, ctx.tasks)
        table = headroom_table(frame)
    except DatasetError:
        return title + "not measured: the dataset has no counterfactual executions (collect with counterfactuals).\n"
    (ctx.report / "headroom_detail.md").write_text(headroom_markdown(table))
    position = table[table["kind"] == "position"]
    sizes = sorted(position["size"].unique())
    rows = []
    for task in ctx.tasks:
        mine = position[position["task"] == task].set_index("size")
        if mine.empty:
            continue
        rows.append(
            [paper_name(task), float(mine["free_space"].iloc[0])]
            + [float(mine.loc[r, "sampled_free"]) if r in mine.index else None for r in sizes]
            + [float(mine.loc[r, "first_order_free"]) if r in mine.index else None for r in sizes]
        )
    mean = position.groupby("size")[["sampled_free", "first_order_free"]].mean()
    rows.append(
        [f"mean of {len(rows)}", float(np.mean([r[1] for r in rows]))]
        + [float(mean.loc[r, "sampled_free"]) for r in sizes]
        + [float(mean.loc[r, "first_order_free"]) for r in sizes]
    )
    ctx.summary["headroom_free_space_pct"] = {
        f"{r:g}cm": dict(sampled=float(mean.loc[r, "sampled_free"]), first_order=float(mean.loc[r, "first_order_free"]))
        for r in sizes
    }
    md = _write(
        ctx,
        "headroom",
        "Headroom: what moving actions by 1-5 cm could save",
        ["Task", "free-space share of work [%]"]
        + [f"best sampled, {r:g} cm [%]" for r in sizes]
        + [f"first order, {r:g} cm [%]" for r in sizes],
        rows,
        "Share of episode work that moving each free-space key action (the expert checks collisions) by "
        "r could save, from the counterfactual executions of the demos: the best executed perturbation "
        "(a saving that exists) and 2 mean |dW| (the steepest direction's saving if work were linear in "
        "the move). Rotations and contact key actions: headroom_detail.md.",
        "tab:headroom",
        1,
    )
    return md + (
        "\nA regulariser that keeps each action within r of the demonstration cannot save much more than "
        "these shares (a moved key action also changes where the next one starts, which is not counted).\n"
    )


def run_section(ctx: ReportContext, timings: dict) -> str:
    lines = ["This invocation:"] + [f"- {k}: {v:.1f} s" for k, v in timings.items() if k.endswith("_s")]
    if timings.get("evaluate_s") and timings.get("evaluate_episodes"):
        rate = 60 * timings["evaluate_episodes"] / timings["evaluate_s"]
        lines.append(
            f"- evaluation: {timings['evaluate_episodes']:.0f} episodes, {rate:.0f} episodes/min "
            "(episodes read back on a resume included)"
        )
    total = timings.get("all_invocations")
    if total:
        stages = {k: v for k, v in total.items() if k.endswith("_s")}
        lines += [
            "",
            f"All {total['invocations']} invocation(s) of this run, resumes included (`timings.json`; a killed "
            "invocation loses the task it was working on): "
            + ", ".join(f"{k} {v / 60:.1f} min" for k, v in stages.items())
            + f"; total {sum(stages.values()) / 3600:.2f} h",
        ]
    return (
        "## Run\n\n"
        + "\n".join(lines)
        + "\n\nConfigs and seeds: `reproduce_config.json` (copied here), dataset `dataset/meta/info.json`, "
        "every checkpoint's `config.json`, every evaluation's `eval_info.json` (per-episode records with "
        "scene seeds and initial-state digests); `eril compare eval/A eval/B` redoes any paired comparison.\n"
    )


def write_report(config, root: Path, timings: dict) -> Path:
    """Write every table, plot and ``README.md`` / ``summary.json`` into ``root/report``."""
    run = RunLayout(root)
    report = run.report
    report.mkdir(parents=True, exist_ok=True)
    ctx = ReportContext(config, run, report, list(config.tasks))
    sections = [
        header(ctx),
        table1_predictor(ctx),
        selection_section(ctx),
        table2_main(ctx),
        formulations_table(ctx),
        budget_section(ctx),
        finetune_outcome_section(ctx),
        table3_filtering(ctx),
        lambda_table(ctx),
        internal_table(ctx),
        data_efficiency_section(ctx),
        measures_section(ctx),
        headroom_section(ctx),
        run_section(ctx, timings),
    ]
    shutil.copy(run.config, report / "reproduce_config.json")
    (report / "README.md").write_text("\n".join(sections))
    (report / "summary.json").write_text(
        json.dumps({"quick": bool(config.quick), **ctx.summary, "timings": timings}, indent=2, default=_json_default)
    )
    return report


def _json_default(value):
    if isinstance(value, Estimate):
        return value.to_dict()
    raise TypeError(f"not JSON serialisable: {type(value)}")


# ------------------------------------------------------------------ plots
def _plot_lambda(path: Path, points: list[tuple[str, dict]], quick: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    for label, f in points:
        s, w = f["success"], f["work"]
        if w is None:
            continue
        # points with both intervals, not a curve: lambdas are not ordered in work
        ax.errorbar(
            w.value,
            s.value,
            xerr=[[w.value - w.lo], [w.hi - w.value]],
            yerr=[[s.value - s.lo], [s.hi - s.value]],
            fmt="o",
            color="tab:blue",
            capsize=3,
        )
        ax.annotate(label, (w.value, s.value), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.set_xlabel("Work [J] (own successful episodes, average over tasks)")
    ax.set_ylabel("Success [%]")
    ax.set_title("Energy weight: success vs work (95 % intervals)" + (f"\n{SMOKE}" if quick else ""))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_data_efficiency(path: Path, points: list[tuple[int, dict]], quick: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    demos = [n for n, _ in points]
    est = [f["success"] for _, f in points]
    values = [e.value for e in est]
    ax.errorbar(
        demos,
        values,
        yerr=[[e.value - e.lo for e in est], [e.hi - e.value for e in est]],
        fmt="o-",
        color="tab:green",
        capsize=3,
        label="average over tasks (95 % interval)",
    )
    ax.set_xscale("log")
    ax.set_xticks(demos, [str(n) for n in demos])
    ax.set_ylim(0, 100)
    ax.set_xlabel("demonstrations per task")
    ax.set_ylabel("Success [%]")
    ax.set_title("Baseline: success against demos" + (f"\n{SMOKE}" if quick else ""))
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
