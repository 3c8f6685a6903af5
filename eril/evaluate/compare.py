"""Paired comparison of two evaluations (``eril compare EVAL_A EVAL_B``): B against A.

Episodes are matched by (task, scene seed, variation): evaluations made with the same
``--seed`` (and repeat) roll every policy out on the same scenes, so the comparison is paired
and the scene-to-scene spread (tens of joules between a straight line and a planned motion)
cancels. Per task and averaged over tasks (each average names the tasks it covers):

- success of A and of B over the matched episodes (Wilson / bootstrap 95 % intervals) and
  the paired difference B - A in percentage points (bootstrap over matched pairs);
- work [J]: the PAIRED mean difference B - A over the episodes BOTH solved, absolute [J] and
  relative [%], with bootstrap intervals ("interval includes 0" is said where it does), next
  to the UNPAIRED means of each over its own successes (what the paper's tables report).

Several training seeds: ``EVAL_A`` / ``EVAL_B`` may be directories of ``seed_<s>/eval_info.json``
(the ``eril reproduce`` layout); seed s of A is paired with seed s of B, over the seeds both
have, and intervals come from the hierarchical bootstrap of :mod:`eril.evaluate.stats`.
Two evaluations with no (task, seed, variation) in common are refused.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from eril.errors import ErilError
from eril.evaluate import stats
from eril.evaluate.stats import Estimate


class CompareError(ErilError):
    """Two evaluations that cannot be compared episode by episode."""


# ------------------------------------------------------------------ loading
def _read_info(path: Path) -> dict:
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CompareError(f"{path} is not a readable eval_info.json ({exc}); rerun `eril evaluate`") from None
    if not isinstance(info, dict) or not isinstance(info.get("per_episode"), list):
        raise CompareError(f"{path} is not an eval_info.json (no per_episode records); rerun `eril evaluate`")
    return info


def load_evaluations(path: str | Path) -> list[dict]:
    """eval_info.json of one evaluation, or of every training seed: ``path`` is the file, a
    directory holding it, or a directory of ``seed_<s>/eval_info.json`` (sorted by s)."""
    path = Path(path)
    if path.is_file():
        return [_read_info(path)]
    if (path / "eval_info.json").is_file():
        return [_read_info(path / "eval_info.json")]
    seeds = sorted(path.glob("seed_*/eval_info.json"), key=lambda p: int(p.parent.name.split("_")[1]))
    if seeds:
        return [_read_info(p) for p in seeds]
    raise CompareError(f"no eval_info.json at {path} (nor seed_<s>/eval_info.json under it); run `eril evaluate` first")


# ------------------------------------------------------------------ matching
def scene_key(r: dict) -> tuple[str, int, int]:
    """An evaluated episode's scene: (task, scene seed, variation)."""
    return (r["task"], int(r["seed"]), int(r["variation"]))


def match_episodes(a: dict, b: dict, tasks: list[str] | None = None) -> dict[str, list[tuple[dict, dict]]]:
    """task -> (record of A, record of B) for every episode both evaluated on the same scene.

    Refused (CompareError): no task in common, a common task without one shared episode, or a
    shared seed whose initial scene differs (the tasks changed between the evaluations)."""
    recs_a = {scene_key(r): r for r in a["per_episode"]}
    recs_b = {scene_key(r): r for r in b["per_episode"]}
    tasks_a = {k[0] for k in recs_a}
    tasks_b = {k[0] for k in recs_b}
    common_tasks = [t for t in (tasks or sorted(tasks_a | tasks_b)) if t in tasks_a and t in tasks_b]
    if not common_tasks:
        raise CompareError(
            f"the evaluations share no task (A: {sorted(tasks_a)}, B: {sorted(tasks_b)}); "
            "evaluate both on the same --tasks"
        )
    matched: dict[str, list[tuple[dict, dict]]] = {}
    for task in common_tasks:
        keys = sorted(k for k in recs_a if k[0] == task and k in recs_b)
        if not keys:
            seeds_a = sorted({r["seed"] for r in a["per_episode"] if r["task"] == task})[:3]
            seeds_b = sorted({r["seed"] for r in b["per_episode"] if r["task"] == task})[:3]
            raise CompareError(
                f"{task}: the two evaluations share no scene seed (A starts {seeds_a}, B {seeds_b}); a paired "
                "comparison needs both evaluated with the same --seed (and repeat)"
            )
        pairs = []
        for k in keys:
            ra, rb = recs_a[k], recs_b[k]
            ha, hb = ra.get("initial_state_sha256"), rb.get("initial_state_sha256")
            if ha and hb and ha != hb:
                raise CompareError(
                    f"{task}, scene seed {k[1]}: the same seed gave different initial scenes in the two "
                    "evaluations (the task or simulator changed between them); re-evaluate both with this eril"
                )
            pairs.append((ra, rb))
        matched[task] = pairs
    return matched


# ------------------------------------------------------------------ the comparison
def compare_evaluations(a: list[dict], b: list[dict], tasks: list[str] | None = None, **bootstrap) -> dict:
    """B against A, paired by episode (and by training seed: a[s] with b[s], for the seeds both
    have). Returns ``{"per_task": {task: row}, "average": row, "seeds": S}``; a row holds
    :class:`~eril.evaluate.stats.Estimate` values (None where there is nothing to estimate)."""
    n_seeds = min(len(a), len(b))
    if n_seeds == 0:
        raise CompareError("nothing to compare: an evaluation list is empty")
    matches = [match_episodes(a[s], b[s], tasks) for s in range(n_seeds)]
    common = [t for t in matches[0] if all(t in m for m in matches)]
    if not common:
        raise CompareError("no task is matched in every training seed")

    def seeds_of(task: str, fn) -> list[np.ndarray]:
        return [fn(m[task]) for m in matches]

    def success_pairs(pairs):
        return np.array([[ra["success"], rb["success"]] for ra, rb in pairs], dtype=float).reshape(-1, 2)

    def work_pairs(pairs):
        return np.array([[ra["work_J"], rb["work_J"]] for ra, rb in pairs if ra["success"] and rb["success"]]).reshape(
            -1, 2
        )

    def own_work(side: int):
        return lambda pairs: np.array([p[side]["work_J"] for p in pairs if p[side]["success"]], dtype=float)

    def success_of(side: int):
        return lambda pairs: np.array([p[side]["success"] for p in pairs], dtype=float)

    per_task = {}
    for task in common:
        succ = {task: seeds_of(task, success_pairs)}
        work = {task: seeds_of(task, work_pairs)}
        per_task[task] = {
            "n": sum(len(m[task]) for m in matches),
            "success_a": stats.success_rate(seeds_of(task, success_of(0))),
            "success_b": stats.success_rate(seeds_of(task, success_of(1))),
            "success_diff": stats.paired_success(succ, **bootstrap),
            "work_a": stats.mean_interval(seeds_of(task, own_work(0)), **bootstrap),
            "work_b": stats.mean_interval(seeds_of(task, own_work(1)), **bootstrap),
            "n_both": sum(len(w) for w in work[task]),
            "paired_work": stats.paired_work(work, **bootstrap),
        }
    # Work averages (paired and unpaired) cover the same tasks: those with at least 2 episodes
    # both solved (stats.MIN_EPISODES: one episode would enter every replicate unchanged).
    work_tasks = [t for t in common if per_task[t]["n_both"] >= stats.MIN_EPISODES]
    average = {
        "n": sum(r["n"] for r in per_task.values()),
        "success_a": stats.success_average({t: seeds_of(t, success_of(0)) for t in common}, **bootstrap),
        "success_b": stats.success_average({t: seeds_of(t, success_of(1)) for t in common}, **bootstrap),
        "success_diff": stats.paired_success({t: seeds_of(t, success_pairs) for t in common}, **bootstrap),
        "work_a": stats.task_average({t: seeds_of(t, own_work(0)) for t in work_tasks}, **bootstrap)
        if work_tasks
        else None,
        "work_b": stats.task_average({t: seeds_of(t, own_work(1)) for t in work_tasks}, **bootstrap)
        if work_tasks
        else None,
        "n_both": sum(per_task[t]["n_both"] for t in work_tasks),
        "paired_work": stats.paired_work({t: seeds_of(t, work_pairs) for t in work_tasks}, **bootstrap),
        "tasks": common,
        "work_tasks": work_tasks,
    }
    return {"per_task": per_task, "average": average, "seeds": n_seeds}


def to_json(result: dict) -> dict:
    """The comparison with every Estimate as a plain dict."""

    def conv(v):
        if isinstance(v, (Estimate, stats.PairedWork)):
            return v.to_dict()
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v

    return conv(result)


# ------------------------------------------------------------------ formatting
def cell(est: Estimate | None, digits: int = 1, signed: bool = False) -> str:
    """``12.3 [10.1, 14.5]`` (``-`` for None); differences say where their interval includes 0."""
    if est is None:
        return "-"
    text = est.fmt(digits, signed)
    return text + " (includes 0)" if signed and est.includes(0.0) else text


def markdown(result: dict, name_a: str = "A", name_b: str = "B", names=None) -> str:
    """Per-task table of B against A, with the average row and a sentence on what it covers.

    ``names``: task -> display name (default: the task's id)."""
    names = names or (lambda t: t)
    headers = [
        "Task",
        "episodes",
        f"Success {name_a} [%]",
        f"Success {name_b} [%]",
        "Δ success [pts], paired",
        "both solved",
        f"Work {name_a} [J] (own successes)",
        f"Work {name_b} [J] (own successes)",
        "Δ work [J], paired",
        "Δ work [%], paired",
    ]

    def row(label: str, r: dict) -> str:
        pw = r["paired_work"]
        cells = [
            label,
            str(r["n"]),
            cell(r["success_a"]),
            cell(r["success_b"]),
            cell(r["success_diff"], signed=True),
            str(r["n_both"]),
            cell(r["work_a"]),
            cell(r["work_b"]),
            cell(pw.diff_J if pw else None, signed=True),
            cell(pw.diff_pct if pw else None, signed=True),
        ]
        return "| " + " | ".join(cells) + " |"

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += [row(names(t), r) for t, r in result["per_task"].items()]
    avg = result["average"]
    lines.append(row("Average", avg))
    text = "\n".join(lines) + "\n\n" + summary_sentence(result, name_a, name_b, names) + "\n"
    return text


def summary_sentence(result: dict, name_a: str, name_b: str, names=None) -> str:
    """What the average row covers and what it says, in words."""
    names = names or (lambda t: t)
    avg = result["average"]
    seeds = result["seeds"]
    parts = [
        f"{name_b} against {name_a}, {avg['n']} matched episodes"
        + (f" over {seeds} training seeds (seed s against seed s)" if seeds > 1 else "")
        + f". Success averaged over {len(avg['tasks'])} tasks ({', '.join(names(t) for t in avg['tasks'])}): "
        + f"{stats.describe_difference(avg['success_diff'], 'points')}."
    ]
    pw = avg["paired_work"]
    if pw is None:
        parts.append("No episode was solved by both: no paired work comparison.")
    else:
        left_out = [t for t in avg["tasks"] if t not in avg["work_tasks"]]
        parts.append(
            f"Work, paired over the {avg['n_both']} episodes both solved, averaged over {len(avg['work_tasks'])} tasks"
            + (
                f" (left out, fewer than 2 episodes both solved: {', '.join(names(t) for t in left_out)})"
                if left_out
                else ""
            )
            + f": {stats.describe_difference(pw.diff_J, 'J')}, {stats.describe_difference(pw.diff_pct, '%')}."
        )
    parts.append("Intervals: 95 %.")
    return " ".join(parts)


def compare_paths(path_a: str | Path, path_b: str | Path, out: str | Path | None = None) -> tuple[dict, str]:
    """``eril compare``: load, compare, and (with ``out``) write ``compare.md`` and ``compare.json``."""
    a, b = load_evaluations(path_a), load_evaluations(path_b)
    result = compare_evaluations(a, b)
    text = f"# {Path(path_b).name} against {Path(path_a).name}\n\n" + markdown(result, "A", "B")
    text += f"\nA = {path_a}, B = {path_b}.\n"
    if out is not None:
        out = Path(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / "compare.md").write_text(text)
            (out / "compare.json").write_text(json.dumps(to_json(result), indent=1))
        except OSError as exc:
            raise CompareError(f"cannot write the comparison to {out}: {exc}") from None
    return result, text
