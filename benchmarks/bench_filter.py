"""Filter validation: precision and recall on injected atypical executions, removal on clean data.

    python -m benchmarks.bench_filter --clean DIR [--demos 40] [--fraction 0.08] [--seed 0]

DIR is a clean dataset (collected here with ``--demos`` per task if it does not exist). A copy
gets ``--fraction`` of each task's successful episodes replaced by episodes with one atypical
key action (:mod:`eril.data.inject`: detours, collisions, overshoots), with ground truth. The
filter runs on both: printed per task are precision and recall of the injected rows, the share
of the clean dataset removed, and the same for the paper's filter over all key actions of a
task (the previous behaviour) for comparison.

With ``--predictors``, the filter's purpose is measured too: on the injected dataset, a
predictor trained on the filtered rows and one trained on all of them (same split, same seed)
are compared on the held-out episodes' clean expert rows (the injected rows left out by the
ground truth, whatever the filter flagged) and on their counterfactual rows (MAE [J]), averaged
over ``--predictor-seeds`` training seeds (each seed its own episode split; the two differ by a
few per cent of the MAE, which one seed's noise can reverse).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.cluster import HDBSCAN

from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.filtering import FilterConfig, filter_dataset, flag_atypical
from eril.data.inject import inject_dataset
from eril.tasks.registry import TASK_NAMES


def whole_task_filter(frame: pd.DataFrame) -> pd.Series:
    """The previous filter: HDBSCAN per task over all successful key actions (for comparison)."""
    flags = pd.Series(False, index=frame.index)
    ok = frame[frame["episode_success"] & ~frame["counterfactual"]]
    for _, rows in ok.groupby("task"):
        x = rows[["arm_motion", "action_work"]].to_numpy()
        z = (x - x.mean(0)) / np.where(x.std(0) > 0, x.std(0), 1.0)
        size = max(5, int(round(0.1 * len(x))))
        labels = HDBSCAN(min_cluster_size=size, min_samples=5, copy=True).fit_predict(z)
        flags.loc[rows.index[labels == -1]] = True
    return flags


def scores(frame: pd.DataFrame, flags: pd.Series, truth: set) -> pd.DataFrame:
    out = []
    ok = frame["episode_success"] & ~frame["counterfactual"]
    keys = zip(frame.task, frame.episode, frame.k, strict=True)
    is_true = pd.Series([key in truth for key in keys], index=frame.index)
    for task in sorted(frame["task"].unique()):
        m = ok & (frame["task"] == task)
        tp = int((flags & is_true & m).sum())
        fp = int((flags & ~is_true & m).sum())
        fn = int((~flags & is_true & m).sum())
        out.append(
            {
                "task": task,
                "injected": tp + fn,
                "precision": tp / (tp + fp) if tp + fp else float("nan"),
                "recall": tp / (tp + fn) if tp + fn else float("nan"),
                "removed_other_%": 100 * fp / max(1, int((m & ~is_true).sum())),
            }
        )
    return pd.DataFrame(out)


def _predictor_job(job: tuple[Path, str, int]) -> tuple[str, dict]:
    """MAE of the filtered and the unfiltered predictor of one task and seed on clean held-out rows.

    The seed draws the episode split too: both predictors of a seed share it, so each seed is a
    paired comparison, and the average runs over splits as well as training noise."""
    import torch

    from eril.predictor.train import PredictorConfig, mae, split_episodes, task_rows, tensors, train_predictor

    root, task, seed = job
    torch.set_num_threads(1)
    truth = {(x["task"], x["episode"], x["k"]) for x in json.loads((root / "meta" / "injected.json").read_text())}
    rows = task_rows(load_key_actions(root, [task]), task)
    split = split_episodes(rows["episode"].to_numpy(), PredictorConfig(seed=seed), task)
    test = rows[rows["episode"].isin(split.test)]
    injected = np.array([(task, e, k) in truth for e, k in zip(test["episode"], test["k"], strict=True)])
    counterfactual = test["counterfactual"].to_numpy(dtype=bool)
    out = {}
    for name, filtered in (("filtered", True), ("unfiltered", False)):
        model = train_predictor(rows, PredictorConfig(filtered=filtered, seed=seed), [task]).model
        for part, mask in (("clean", ~counterfactual & ~injected), ("counterfactual", counterfactual)):
            out[f"{name}_{part}_J"] = mae(model, tensors(test[mask]))  # NaN for an empty part
    return task, out


def compare_predictors(root: Path, tasks: list[str], workers: int, seeds: int = 1) -> pd.DataFrame:
    """Per task: filtered and unfiltered predictors' MAE on clean held-out rows, averaged over ``seeds``."""
    import multiprocessing as mp

    jobs = [(root, t, s) for t in tasks for s in range(seeds)]
    with mp.get_context("spawn").Pool(workers) as pool:
        runs = list(pool.imap_unordered(_predictor_job, jobs))
    results = {t: pd.DataFrame([r for task, r in runs if task == t]).mean().to_dict() for t in tasks}
    table = pd.DataFrame([{"task": t, **results[t]} for t in sorted(results)])
    table["filtered_at_least_as_good"] = table["filtered_clean_J"] <= table["unfiltered_clean_J"]
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clean", required=True, help="clean dataset (collected if missing)")
    parser.add_argument("--demos", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fraction", type=float, default=0.08)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-deviation", type=float, default=FilterConfig.max_deviation)
    parser.add_argument("--predictors", action="store_true", help="also compare filtered and unfiltered predictors")
    parser.add_argument("--predictor-seeds", type=int, default=3, help="training seeds averaged per predictor")
    args = parser.parse_args()
    clean = Path(args.clean)
    if not (clean / "meta" / "info.json").exists():
        collect(CollectConfig(tasks=list(TASK_NAMES), demos=args.demos, out=str(clean), workers=args.workers))
    injected = clean.with_name(clean.name + f"-injected-{args.seed}")
    if not (injected / "meta" / "injected.json").exists():
        shutil.rmtree(injected, ignore_errors=True)
        shutil.copytree(clean, injected)
        t0 = time.perf_counter()
        inject_dataset(injected, fraction=args.fraction, seed=args.seed)
        print(f"injection: {time.perf_counter() - t0:.0f} s")
    injections = json.loads((injected / "meta" / "injected.json").read_text())
    truth = {(x["task"], x["episode"], x["k"]): x["kind"] for x in injections}
    print(f"{len(truth)} injected atypical key actions: {pd.Series(list(truth.values())).value_counts().to_dict()}")
    config = FilterConfig(max_deviation=args.max_deviation)

    frame = load_key_actions(injected)
    flags, _ = flag_atypical(frame, config)
    table = scores(frame, flags, set(truth))
    old = scores(frame, whole_task_filter(frame), set(truth))
    base = load_key_actions(clean)
    clean_flags, _ = flag_atypical(base, config)
    old_clean = whole_task_filter(base)
    ok = base["episode_success"] & ~base["counterfactual"]
    table["clean_removed_%"] = [100 * clean_flags[ok & (base.task == t)].mean() for t in table.task]
    table["old_precision"], table["old_recall"] = old["precision"], old["recall"]
    table["old_clean_removed_%"] = [100 * old_clean[ok & (base.task == t)].mean() for t in table.task]
    print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))

    keys = list(zip(frame.task, frame.episode, frame.k, strict=True))
    flagged = {key for key, f in zip(keys, flags, strict=True) if f}
    base_keys = list(zip(base.task, base.episode, base.k, strict=True))
    natural = {key for key, f in zip(base_keys, clean_flags, strict=True) if f}  # flagged without injection
    tp = len(flagged & set(truth))
    extra = flagged - natural - set(truth)
    print(
        f"all tasks: precision {tp / max(1, len(flagged)):.3f} (against the injected rows only; "
        f"{len(flagged & natural - set(truth))} of the flags are rows the filter flags in the clean data too), "
        f"precision over the flags the injection added {tp / max(1, tp + len(extra)):.3f}, "
        f"recall {tp / max(1, len(truth)):.3f}"
    )
    print(
        f"clean data removed {100 * clean_flags[ok].mean():.2f} % (previous filter: {100 * old_clean[ok].mean():.2f} %)"
    )
    by_kind = pd.Series({kind: 0 for kind in set(truth.values())})
    for key, kind in truth.items():
        by_kind[kind] += key in flagged
    print("recall by kind:", {k: f"{v}/{list(truth.values()).count(k)}" for k, v in by_kind.items()})
    missed = sorted((key, kind) for key, kind in truth.items() if key not in flagged)
    if missed:
        print("missed:", missed)
    if args.predictors:
        filter_dataset(injected, config, plots=False)  # the flags that filtered training drops
        t0 = time.perf_counter()
        table = compare_predictors(injected, sorted(frame["task"].unique()), args.workers, args.predictor_seeds)
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(
            f"filtered predictor at least as good on clean held-out rows: {int(table.filtered_at_least_as_good.sum())} "
            f"of {len(table)} tasks, MAE averaged over {args.predictor_seeds} training seeds "
            f"({time.perf_counter() - t0:.0f} s)"
        )


if __name__ == "__main__":
    main()
