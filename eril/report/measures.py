"""How the energy measures (:mod:`eril.measures`) agree: Spearman rank correlation over key actions.

Would a policy that lowers the paper's work proxy also lower what the motors draw? Over the
successful demos' own key actions of each task (counterfactual rows left out), each measure is
rank-correlated with every other: rho = 1 means the measures order the key actions alike, so
lowering one lowers the other; rho near 0 means they measure different things. A measure that
is constant within a task (``work_contact`` of a task without contact) has no rank order there:
its rho is NaN, shown as "-".
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from eril import measures
from eril.report.tables import latex_table, markdown_table, paper_name


def _expert_rows(frame: pd.DataFrame) -> pd.DataFrame:
    rows = frame[frame["episode_success"].astype(bool)]
    if "counterfactual" in rows.columns:
        rows = rows[~rows["counterfactual"].astype(bool)]
    return rows


def available_measures(frame: pd.DataFrame) -> list[str]:
    """The registered measures that label every row of ``frame`` (older datasets: only ``work``)."""
    out = []
    for name in measures.names():
        col = measures.get(name).column
        if col in frame.columns and not frame[col].isna().any():
            out.append(name)
    return out


def spearman(frame: pd.DataFrame, names: list[str]) -> pd.DataFrame:
    """Spearman rank correlation between the ``names`` measures' columns of ``frame`` (names x names).

    Ranks with ties averaged, then Pearson on the ranks; NaN where a column is constant."""
    ranks = frame[[measures.get(n).column for n in names]].rank(method="average").to_numpy(dtype=np.float64)
    n = len(names)
    out = np.full((n, n), np.nan)
    centred = ranks - ranks.mean(axis=0) if len(ranks) else ranks
    norms = np.sqrt((centred**2).sum(axis=0)) if len(ranks) else np.zeros(n)
    for i in range(n):
        for j in range(n):
            if norms[i] > 0 and norms[j] > 0:
                out[i, j] = float((centred[:, i] * centred[:, j]).sum() / (norms[i] * norms[j]))
    return pd.DataFrame(out, index=names, columns=names)


def measure_agreement(frame: pd.DataFrame, reference: str = measures.DEFAULT_MEASURE) -> pd.DataFrame:
    """Per task (rows) and on average over tasks (last row, ``mean``): Spearman rho of every other
    measure (columns) with ``reference`` over the task's successful demo key actions; ``n`` the
    number of key actions."""
    names = available_measures(frame)
    if reference not in names:
        raise ValueError(f"the frame has no complete {measures.get(reference).column!r} column")
    others = [n for n in names if n != reference]
    rows = []
    for task, group in _expert_rows(frame).groupby("task", sort=True):
        rho = spearman(group, names)
        rows.append({"task": task, "n": len(group), **{m: rho.loc[reference, m] for m in others}})
    table = pd.DataFrame(rows, columns=["task", "n", *others])
    if len(table):
        mean = {"task": "mean", "n": int(table["n"].sum()), **{m: float(table[m].mean()) for m in others}}
        table = pd.concat([table, pd.DataFrame([mean])], ignore_index=True)
    return table


def mean_correlation_matrix(frame: pd.DataFrame) -> pd.DataFrame:
    """Every pair of measures: Spearman rho averaged over tasks (each task's own rank order)."""
    names = available_measures(frame)
    mats = [spearman(g, names).to_numpy() for _, g in _expert_rows(frame).groupby("task", sort=True)]
    if not mats:
        return pd.DataFrame(np.nan, index=names, columns=names)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a pair constant in every task stays NaN
        mean = np.nanmean(np.stack(mats), axis=0)
    return pd.DataFrame(mean, index=names, columns=names)


def _cell(value: object) -> object:
    return "-" if isinstance(value, float) and not np.isfinite(value) else value


def agreement_section(frame: pd.DataFrame, out: str | Path | None = None, title_suffix: str = "") -> str:
    """Markdown section (and ``measure_agreement.md`` / ``.tex`` in ``out``): the agreement of every
    measure with the paper's work per task, and the pairwise matrix averaged over tasks."""
    names = available_measures(frame)
    if len(names) < 2:
        return (
            "## Energy measures\n\nThe dataset labels only the paper's work on its key actions (collected before "
            "eril labelled other measures): re-collect it to show how the measures agree. Rollouts meter every "
            "measure whatever the dataset.\n"
        )
    table = measure_agreement(frame)
    others = [n for n in names if n != measures.DEFAULT_MEASURE]
    headers = ["Task", "key actions", *others]
    rows = [
        [
            paper_name(r["task"]) if r["task"] != "mean" else "Mean over tasks",
            int(r["n"]),
            *[_cell(r[m]) for m in others],
        ]
        for _, r in table.iterrows()
    ]
    matrix = mean_correlation_matrix(frame)
    m_rows = [[a, *[_cell(float(matrix.loc[a, b])) for b in names]] for a in names]
    caption = (
        "Spearman rank correlation of each energy measure with the paper's work proxy over the successful "
        "demonstrations' key actions of each task."
    )
    md = (
        f"## Energy measures: rank agreement with the paper's work{title_suffix}\n\n"
        + markdown_table(headers, rows, digits=2)
        + "\nSpearman rho over the successful demos' own key actions of each task (1: the measures order the "
        'key actions alike, so lowering one lowers the other; "-": the measure is constant in that task). '
        "copper_loss uses assumed motor constants (see eril/measures.py).\n\n"
        "Every pair, rho averaged over tasks:\n\n" + markdown_table(["", *names], m_rows, digits=2)
    )
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "measure_agreement.md").write_text(md)
        (out / "measure_agreement.tex").write_text(
            latex_table(headers, rows, caption, "tab:measure_agreement", digits=2)
        )
    return md


def paired_measure_changes(evals_a: list[dict], evals_b: list[dict]) -> pd.DataFrame:
    """Does lowering one measure lower the others? B against A on the episodes both solved.

    ``evals_a`` / ``evals_b``: eval_info.json of each training seed (paired by position, as the
    report pairs them), records carrying ``measures_J``. Per task, the relative change of each
    measure, 100 (sum B - sum A) / sum A [%] over the (seed, episode) pairs both solved; the last
    row averages the tasks with at least 2 pairs. Empty when the records carry no measures.
    """
    pairs: dict[str, list[tuple[dict, dict]]] = {}
    for a, b in zip(evals_a, evals_b, strict=False):
        by_key = {(r["task"], r["episode"]): r for r in a["per_episode"]}
        for r in b["per_episode"]:
            other = by_key.get((r["task"], r["episode"]))
            if other and other["success"] and r["success"] and other.get("measures_J") and r.get("measures_J"):
                pairs.setdefault(r["task"], []).append((other["measures_J"], r["measures_J"]))
    rows = []
    for task, items in sorted(pairs.items()):
        names = [n for n in items[0][0] if all(n in x and n in y for x, y in items)]
        row: dict = {"task": task, "pairs": len(items)}
        for n in names:
            total_a = sum(x[n] for x, _ in items)
            row[n] = 100.0 * (sum(y[n] for _, y in items) - total_a) / total_a if total_a > 0 else float("nan")
        rows.append(row)
    table = pd.DataFrame(rows)
    if len(table):
        enough = table[table["pairs"] >= 2]
        mean = {"task": "mean", "pairs": int(enough["pairs"].sum())}
        mean.update({c: float(enough[c].mean()) for c in table.columns if c not in ("task", "pairs")})
        table = pd.concat([table, pd.DataFrame([mean])], ignore_index=True)
    return table


def changes_section(table: pd.DataFrame, name_a: str, name_b: str) -> str:
    """Markdown of :func:`paired_measure_changes` (empty without measures in the records)."""
    if table.empty:
        return ""
    names = [c for c in table.columns if c not in ("task", "pairs")]
    rows = [
        [paper_name(r["task"]) if r["task"] != "mean" else "Mean (tasks with 2+ pairs)", int(r["pairs"]),
         *[_cell(float(r[n])) for n in names]]
        for _, r in table.iterrows()
    ]  # fmt: skip
    return (
        f"\n### Every measure, {name_b} against {name_a} [%]\n\n"
        + markdown_table(["Task", "pairs", *names], rows, digits=1)
        + "\nRelative change of each measure's total over the episodes both solved (same scenes): does "
        "lowering the paper's work lower what the other measures count? Point estimates, no intervals.\n"
    )
