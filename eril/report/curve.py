"""Success against training time: evaluations of a training's snapshots on the same scenes.

``eril train-policy --snapshot-epochs 4,8`` keeps the best-so-far policy after those epochs
(``OUT/snapshots/epoch_<n>``) and the training record holds every epoch's elapsed time; each
snapshot is evaluated with ``eril evaluate``. This module puts them on one axis of training
minutes, restricted to the scenes that every evaluation holds (a final model evaluated on 100
scenes per task next to snapshots evaluated on the first 20 is read on those 20), so that every
point is measured on identical scenes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from eril.errors import ErilError
from eril.evaluate.compare import load_evaluations, scene_key
from eril.evaluate.stats import Estimate, success_average


@dataclass(frozen=True)
class CurvePoint:
    curve: str  # the training's name
    epochs: int  # epochs trained when the policy was kept
    minutes: float  # training time at the end of those epochs [min]
    success: Estimate  # mean over tasks [%], 95 % interval
    per_task: dict[str, float]  # success [%]


def training_minutes(policy_dir: str | Path) -> list[float]:
    """Elapsed training time [min] at the end of each epoch, from a ``train-policy`` output
    (the record of its first task: a multi-task model has one record for all)."""
    configs = sorted(Path(policy_dir).glob("*/config.json"))
    if not configs:
        raise ErilError(f"{policy_dir}: no <task>/config.json; pass a `eril train-policy` output directory")
    record = json.loads(configs[0].read_text()).get("train", {})
    elapsed = record.get("history", {}).get("elapsed_s")
    if not elapsed:
        raise ErilError(f"{configs[0]}: the training record holds no elapsed times (trained before they were kept)")
    return [s / 60.0 for s in elapsed]


def parse_points(items: list[str]) -> list[tuple[str, str]]:
    """``EPOCHS=EVAL_DIR`` items (EPOCHS an integer or ``final``) -> (epochs, directory)."""
    points = []
    for item in items:
        epochs, sep, path = item.partition("=")
        if not sep or not path or not (epochs == "final" or epochs.isdigit()):
            raise ErilError(f"a curve point is EPOCHS=EVAL_DIR (EPOCHS an integer or 'final'), got {item!r}")
        points.append((epochs, path))
    return points


def success_curve(curves: dict[str, tuple[str | Path, list[tuple[str, str]]]]) -> list[CurvePoint]:
    """``curves``: name -> (train-policy output, [(epochs or 'final', evaluation directory)]).
    Every point is measured on the scenes (task, seed, variation) that all evaluations hold."""
    loaded = {}
    for name, (policy_dir, points) in curves.items():
        minutes = training_minutes(policy_dir)
        for epochs, path in points:
            infos = load_evaluations(path)
            if len(infos) != 1:
                raise ErilError(f"{path}: {len(infos)} training seeds' evaluations; a curve point is one evaluation")
            info = infos[0]
            n = len(minutes) if epochs == "final" else int(epochs)
            if not 1 <= n <= len(minutes):
                raise ErilError(f"{name}: {n} epochs, but the training record has {len(minutes)}")
            loaded[(name, n)] = (minutes[n - 1], {scene_key(r): r for r in info["per_episode"]})
    common = set.intersection(*(set(recs) for _, recs in loaded.values()))
    if not common:
        raise ErilError("the evaluations share no scene: evaluate the snapshots with the same --seed")
    tasks = sorted({k[0] for k in common})
    out = []
    for (name, n), (minutes, recs) in sorted(loaded.items()):
        data = {t: [bool(recs[k]["success"]) for k in sorted(common) if k[0] == t] for t in tasks}
        est = success_average(data)
        out.append(CurvePoint(name, n, minutes, est, {t: 100.0 * sum(v) / len(v) for t, v in data.items()}))
    return out


def markdown(points: list[CurvePoint]) -> str:
    tasks = list(points[0].per_task)
    n = len(tasks)
    lines = [
        f"Success against training time, on the same {points[0].success.n // n} scenes per task ({n} tasks)",
        "",
        "| training | epochs | minutes | success [%] (95 % interval) | " + " | ".join(tasks) + " |",
        "|---|---:|---:|---|" + "---:|" * len(tasks),
    ]
    for p in points:
        s = p.success
        cells = " | ".join(f"{p.per_task[t]:.0f}" for t in tasks)
        lines.append(f"| {p.curve} | {p.epochs} | {p.minutes:.1f} | {s.value:.1f} [{s.lo:.1f}, {s.hi:.1f}] | {cells} |")
    return "\n".join(lines) + "\n"


def plot(path: str | Path, points: list[CurvePoint]) -> None:
    from eril.report.plots import plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=110)
    for name in dict.fromkeys(p.curve for p in points):
        mine = [p for p in points if p.curve == name]
        x = [p.minutes for p in mine]
        y = [p.success.value for p in mine]
        err = [[p.success.value - p.success.lo for p in mine], [p.success.hi - p.success.value for p in mine]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, linewidth=1, label=name)
    ax.set_xlabel("training time [min]")
    ax.set_ylabel("success, mean over tasks [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def write_curve(curves: dict, out: str | Path) -> str:
    """The table (``curve.md``), the points (``curve.json``) and the plot (``curve.png``) in ``out``."""
    points = success_curve(curves)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(points)
    (out / "curve.md").write_text(text)
    rows = [
        {
            "curve": p.curve,
            "epochs": p.epochs,
            "minutes": p.minutes,
            "success": p.success.to_dict(),
            "per_task": p.per_task,
        }
        for p in points
    ]
    inputs = {name: [str(policy_dir), points] for name, (policy_dir, points) in curves.items()}
    (out / "curve.json").write_text(json.dumps({"inputs": inputs, "points": rows}, indent=1))
    plot(out / "curve.png", points)
    return text
