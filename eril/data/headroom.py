"""How much work could a policy save at all by moving its actions a little? (``eril headroom``)

An energy term can only lower work where a small change of an action lowers it: a policy
that must stay within about a centimetre of the demonstration (to keep succeeding) cannot save
more than such changes buy. A dataset collected with ``--counterfactuals K`` measures it
directly: from the restored state of every demo key action, the reference row (the expert
action executed as a policy's action is) and K perturbed actions, each executed and metered
(:mod:`eril.data.counterfactuals`). This module turns those rows into the *headroom*: the share
of an episode's work that changes of a given size could save.

For every (episode, key action) and perturbation size (position-only moves of r cm,
rotation-only turns of a deg; rows that also flip a flag are left out, a flip changes what the
action does), with dW = W(perturbed) - W(reference) [J]:

- ``sampled``: the saving of the best perturbed action that was actually executed,
  max(0, -min dW), summed over the episode's key actions: a saving that exists, found by
  1-2 random directions per size, so a lower bound of what that size can buy;
- ``first_order``: 2 mean |dW|, summed likewise: for a work that changes linearly over the
  move, the steepest direction saves |grad W| r and a uniformly random direction changes work
  by |grad W| r |cos theta|, whose mean over the sphere is |grad W| r / 2. An estimate of the
  best a perfect predictor's gradient could buy at that size, not a bound (work is not linear
  over 5 cm: a move can switch a straight line to a planned path).

Both are divided by the episode's work (the sum of its reference rows, executed alike), per
episode, and averaged over the episodes. Key actions are split into free-space ones (the
expert checks collisions) and contact ones (grasps, presses, drags: ``ignore_collisions``);
only free-space moves can change without changing what the action does to the objects, and
those are where ``FinetuneConfig.energy_on = "free_space"`` applies the term. What is not
counted: a moved key action also moves the state the next key action starts from (its work
changes too), and whether the episode still succeeds (counted separately: ``invalid`` is the
share of perturbed actions that cannot be executed at all).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from eril.data.schema import DatasetError


def _perturbation_kinds(rows: pd.DataFrame) -> pd.DataFrame:
    """Columns ``kind`` (reference / position / rotation / other) and ``size`` (cm or deg) per row."""
    delta = np.stack(rows["perturbation"].to_numpy()).astype(np.float64)
    moved = np.linalg.norm(delta[:, 0:3], axis=1)
    turned = np.degrees(np.linalg.norm(delta[:, 3:6], axis=1))
    flipped = np.abs(delta[:, 6:8]).sum(axis=1) > 0
    kind = np.full(len(rows), "other", dtype=object)
    kind[(moved == 0) & (turned == 0) & ~flipped] = "reference"
    kind[(moved > 0) & (turned == 0) & ~flipped] = "position"
    kind[(moved == 0) & (turned > 0) & ~flipped] = "rotation"
    size = np.where(kind == "position", np.round(moved * 100), np.where(kind == "rotation", np.round(turned), 0.0))
    return pd.DataFrame({"kind": kind, "size": size}, index=rows.index)


def key_action_changes(rows: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(changes, references) of the counterfactual rows in ``rows`` (one or more tasks).

    ``changes``: one row per perturbed execution (task, episode, k, kind, size, free_space,
    dW [J], invalid, ref_J); ``references``: one row per key action (task, episode, k, ref_J,
    action, free_space). Only successful demos count; a key action without a finite reference
    is dropped.
    """
    if "counterfactual" not in rows or not rows["counterfactual"].any():
        raise DatasetError(
            "headroom needs counterfactual rows: collect the dataset with `eril collect --counterfactuals K`"
        )
    cf = rows[rows["counterfactual"].astype(bool) & rows["episode_success"].astype(bool)]
    cf = cf.join(_perturbation_kinds(cf))
    keys = ["task", "episode", "k"]
    ref = cf[cf["kind"] == "reference"][[*keys, "action_work", "action"]].rename(columns={"action_work": "ref_J"})
    ref = ref[np.isfinite(ref["ref_J"])].drop_duplicates(keys)
    ref["free_space"] = [float(a[8]) < 0.5 for a in ref["action"]]
    moved = cf[cf["kind"].isin(("position", "rotation"))].merge(ref.drop(columns="action"), on=keys)
    work = moved["action_work"].to_numpy(dtype=np.float64)
    return pd.DataFrame(
        {
            "task": moved["task"].to_numpy(),
            "episode": moved["episode"].to_numpy(),
            "k": moved["k"].to_numpy(),
            "kind": moved["kind"].to_numpy(),
            "size": moved["size"].to_numpy(),
            "free_space": moved["free_space"].to_numpy(),
            "dW": work - moved["ref_J"].to_numpy(),
            "invalid": ~np.isfinite(work),
            "ref_J": moved["ref_J"].to_numpy(),
        }
    ), ref


def headroom_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per task and perturbation size: the share of episode work [%] small changes could save.

    Columns: task, kind, size, free_space (share of the episode's work in free-space key
    actions, %), sampled_free / first_order_free (savings from free-space key actions only, %
    of episode work), sampled_all / first_order_all (every key action), lower (share of
    executed perturbations that lowered work, %), invalid (share not executable, %),
    episodes. Definitions: the module docstring.
    """
    changes, ref = key_action_changes(rows)
    episode_work = ref.groupby(["task", "episode"])["ref_J"].sum()
    free_work = ref[ref["free_space"]].groupby(["task", "episode"])["ref_J"].sum()
    free_share = (free_work.reindex(episode_work.index, fill_value=0.0) / episode_work).groupby("task").mean()
    out = []
    for (task, kind, size), group in changes.groupby(["task", "kind", "size"]):
        valid = group[~group["invalid"]]
        per_ka = valid.groupby(["episode", "k"]).agg(
            best=("dW", lambda d: max(0.0, -float(d.min()))),
            first_order=("dW", lambda d: 2.0 * float(d.abs().mean())),
            free_space=("free_space", "first"),
        )
        record = {"task": task, "kind": kind, "size": size, "free_space": 100 * float(free_share[task])}
        for label, mask in (("free", per_ka["free_space"]), ("all", np.ones(len(per_ka), dtype=bool))):
            per_episode = per_ka[mask].groupby("episode")[["best", "first_order"]].sum()
            # Episodes where no key action of this kind had such a perturbation save 0.
            per_episode = per_episode.reindex(episode_work[task].index, fill_value=0.0)
            share = per_episode.div(episode_work[task], axis=0)
            record[f"sampled_{label}"] = 100 * float(share["best"].mean())
            record[f"first_order_{label}"] = 100 * float(share["first_order"].mean())
        record["lower"] = 100 * float((valid["dW"] < 0).mean()) if len(valid) else float("nan")
        record["invalid"] = 100 * float(group["invalid"].mean())
        record["episodes"] = int(episode_work[task].size)
        out.append(record)
    return pd.DataFrame(out)


def headroom_markdown(table: pd.DataFrame) -> str:
    """The headroom table as Markdown: per task, one line per perturbation kind and size."""
    lines = [
        "| task | change | free-space share of work [%] | sampled, free-space [%] | first-order, free-space [%] "
        "| sampled, all [%] | first-order, all [%] | lower work [%] | invalid [%] | episodes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in table.sort_values(["task", "kind", "size"]).iterrows():
        unit = "cm" if r["kind"] == "position" else "deg"
        lines.append(
            f"| {r['task']} | {r['kind']} {r['size']:g} {unit} | {r['free_space']:.0f} | {r['sampled_free']:.1f} "
            f"| {r['first_order_free']:.1f} | {r['sampled_all']:.1f} | {r['first_order_all']:.1f} "
            f"| {r['lower']:.0f} | {r['invalid']:.0f} | {r['episodes']} |"
        )
    mean = table.groupby(["kind", "size"])[["sampled_free", "first_order_free", "sampled_all", "first_order_all"]]
    lines += ["", f"Mean over {table['task'].nunique()} tasks (% of episode work):", ""]
    lines += ["| change | sampled, free-space | first-order, free-space | sampled, all | first-order, all |"]
    lines += ["|---|---:|---:|---:|---:|"]
    for (kind, size), r in mean.mean().iterrows():
        unit = "cm" if kind == "position" else "deg"
        lines.append(
            f"| {kind} {size:g} {unit} | {r['sampled_free']:.1f} | {r['first_order_free']:.1f} "
            f"| {r['sampled_all']:.1f} | {r['first_order_all']:.1f} |"
        )
    return "\n".join(lines) + "\n"
