"""``eril filter``: flag atypical executions of key actions with HDBSCAN (paper, Sec. 3.2).

The paper clusters a task's key actions in the (arm-motion magnitude [rad], action-level work
[J]) plane and removes the points in no cluster. Over all key actions of a multi-stage task
that flags the rare *kinds* of key action (a task's one long transfer among short approaches:
20-26 % of the samples), not atypical executions. Here the clustering runs per waypoint (the
same step of the same scripted demo, e.g. ``grasp_handle``) over the successful demos' own
rows (counterfactual rows are never clustered nor flagged), in the (arm motion, work, excess
motion, TCP detour) space:

- excess motion is the arm motion beyond the direct joint-space distance to the next key
  action's state (:func:`excess_motion`): it exposes a joint-space detour (an IK wrist flip)
  even on a long move, where work and motion both grow and a detour hides among longer moves;
- the TCP detour is the TCP's path length beyond the straight segment from its start to its
  end (column ``tcp_detour``, :func:`straight_line_detour`), used for moves executed as a
  straight line, which track their line to a few millimetres: it sees a detour or an overshoot
  of the long first move from home and of a demo's last key action, whose end state no later
  row holds. Datasets collected before the column existed are clustered without it.

1. each group's points are scaled robustly: (x - median) / spread, the spread the MAD (x 1.4826)
   floored at ``spread_floor_rel`` of the median and at 0.02 rad / 0.5 J / 0.05 rad / 1 cm
   (``spread_floor_*``), so that metering noise in a very repeatable step is not an anomaly;
2. HDBSCAN (``allow_single_cluster``: one typical mode is the common case) finds the modes,
   clusters of at least ``min_cluster_fraction`` of the group (and ``min_cluster_size_floor``);
3. a point is atypical if HDBSCAN leaves it in no cluster *and* it lies more than
   ``max_deviation`` robust spreads from its (``min_samples`` - 1)-th nearest neighbour in the
   group: HDBSCAN alone also rejects the continuous tails of a step's distribution (a contact
   that costs a little more, a longer reach), which are ordinary executions; an atypical one
   lies apart.

A group with fewer than ``2 * min_cluster_size_floor`` points is too small for HDBSCAN: all of
its points are candidates for step 3.

Validation (``benchmarks/bench_filter.py``): 12 x 100 clean demos (collection seed 0, 2
counterfactuals per key action), 8 % of each task's demos given one injected detour, collision
or overshoot (:mod:`eril.data.inject`; 94 injections). Recall 0.97 (collisions 30/30, detours
28/30, overshoots 33/34; without the TCP detour 0.89), 0.83 % of the clean key actions removed
(the paper's whole-task filter: 12.75 %), precision 0.93 over the flags that the injection
added. Precision against the injected rows alone is 0.58: 59 of the flags are rows that the
filter also flags in the clean data, and those are themselves atypical (IK wrist flips that
quadruple a short move, planned paths at many times the usual work; on an earlier dataset
their median arm motion was 2.4x their waypoint's). The key action's duration as a further
coordinate was tried (recall +0.05, precision -0.05 at the time): not adopted.

Nothing is deleted: a boolean ``atypical`` column is added to every data shard (False for key
actions of failed episodes, which no learner trains on, and for counterfactual rows), the
parameters go to ``meta/filter.json`` and a scatter plot per task to ``plots/``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from sklearn.cluster import HDBSCAN

from eril import measures
from eril.data import schema
from eril.data.dataset import load_key_actions
from eril.data.schema import DatasetError
from eril.errors import ConfigError


@dataclass(frozen=True)
class FilterConfig:
    # A cluster needs at least this fraction of a waypoint group's key actions (and
    # min_cluster_size_floor): small enough that a variation's own mode is a cluster.
    min_cluster_fraction: float = 0.10
    min_cluster_size_floor: int = 5
    min_samples: int = 5  # density estimate neighbourhood (HDBSCAN's min_samples)
    max_deviation: float = 4.0  # robust spreads to the (min_samples - 1)-th neighbour beyond which noise is atypical
    spread_floor_rel: float = 0.05  # spread at least this fraction of the group's median
    spread_floor_motion: float = 0.02  # rad
    spread_floor_work: float = 0.5  # J
    spread_floor_excess: float = 0.05  # rad
    use_excess_motion: bool = True  # the joint-space detour measure as a third coordinate (see excess_motion)
    # The TCP's detour (column tcp_detour, eril.robot.panda.tcp_detour) as a fourth coordinate, where
    # the dataset has it: it sees a detour or overshoot of a long first move and of a demo's last key
    # action, which excess_motion misses (see the module docstring).
    use_tcp_detour: bool = True
    spread_floor_detour: float = 0.01  # m
    # The energy measure clustered with the arm motion (eril.measures; the paper's: work). Its
    # spread floor is spread_floor_work (every measure is in J).
    measure: str = measures.DEFAULT_MEASURE


def _robust_scale(
    points: np.ndarray, config: FilterConfig, abs_floor: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median, floored MAD spread and the floor itself, per column."""
    med = np.median(points, axis=0)
    mad = 1.4826 * np.median(np.abs(points - med), axis=0)
    floor = np.maximum(config.spread_floor_rel * np.abs(med), abs_floor)
    return med, np.maximum(mad, floor), floor


def _isolation(z: np.ndarray, k: int) -> np.ndarray:
    """Distance of every point to its k-th nearest other point of the group (z units).

    The tails of a waypoint's distribution (a contact that costs a little more, a longer reach)
    are continuous: each point there has neighbours close by. An atypical execution lies apart,
    and so does a handful of them (fewer than k) that resemble each other.
    """
    d = np.linalg.norm(z[:, None, :] - z[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, k - 1]


def atypical_mask(
    arm_motion: np.ndarray,
    work: np.ndarray,
    config: FilterConfig,
    excess: np.ndarray | None = None,
    detour: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Atypical executions among one waypoint's key actions (see the module docstring).

    ``excess``: optional joint-space detour measure per key action [rad] (see
    :func:`excess_motion`); ``detour``: optional TCP detour [m] (column ``tcp_detour``). NaN
    where unknown (taken as the group's median).
    """
    columns = [arm_motion, work]
    abs_floor = [config.spread_floor_motion, config.spread_floor_work]
    for extra, extra_floor in ((excess, config.spread_floor_excess), (detour, config.spread_floor_detour)):
        if extra is not None and np.isfinite(extra).any():
            extra = np.asarray(extra, dtype=np.float64)
            columns.append(np.where(np.isfinite(extra), extra, np.nanmedian(extra)))
            abs_floor.append(extra_floor)
    points = np.column_stack(columns).astype(np.float64)
    n = len(points)
    if n == 0:
        raise DatasetError("no key actions to filter")
    if not np.isfinite(points).all():
        raise DatasetError("arm_motion / action_work hold non-finite values: the dataset is damaged")
    center, spread, floor = _robust_scale(points, config, np.asarray(abs_floor))
    z = (points - center) / spread
    params: dict = {"n": n}
    if n < 2 * config.min_cluster_size_floor:
        labels = np.full(n, -1)  # too few for density estimates: every point is a candidate
        params["method"] = "isolation only (group too small for HDBSCAN)"
    else:
        params.update(
            method="hdbscan",
            min_cluster_size=max(config.min_cluster_size_floor, int(round(config.min_cluster_fraction * n))),
            min_samples=min(config.min_samples, n - 1),
        )
        labels = HDBSCAN(
            min_cluster_size=params["min_cluster_size"],
            min_samples=params["min_samples"],
            allow_single_cluster=True,
            copy=True,
        ).fit_predict(z)
    deviation = _isolation(z, max(1, min(config.min_samples - 1, n - 1))) if n > 1 else np.zeros(n)
    mask = (labels == -1) & (deviation > config.max_deviation)
    params.update(n_clusters=int(labels.max() + 1), n_noise=int((labels == -1).sum()), n_atypical=int(mask.sum()))
    return mask, params


def excess_motion(rows: pd.DataFrame) -> pd.Series:
    """Arm motion beyond the direct joint-space distance of each key action [rad].

    ``arm_motion`` minus ||q_(k+1) - q_k||, with q_k from ``observation.state`` of key action k
    and q_(k+1) from the next key action of the same demo: about 0 for a straight move, large
    for a detour or an overshoot, whatever the length of the move (on which work and motion
    both grow, so that a detour hides among longer moves in the (motion, work) plane alone).
    NaN for a demo's last key action (its end state is not in the dataset).
    """
    q = np.stack(rows["observation.state"].to_numpy())[:, :7] if len(rows) else np.zeros((0, 7))
    frame = pd.DataFrame(q, index=rows.index)
    frame["task"], frame["episode"], frame["k"] = rows["task"], rows["episode"], rows["k"]
    frame = frame.sort_values(["task", "episode", "k"])
    nxt = frame.groupby(["task", "episode"])[list(range(7))].shift(-1)
    same_next = frame.groupby(["task", "episode"])["k"].shift(-1) == frame["k"] + 1
    direct = np.linalg.norm(nxt.to_numpy() - frame[list(range(7))].to_numpy(), axis=1)
    direct = np.where(same_next.to_numpy(), direct, np.nan)
    return pd.Series(rows.loc[frame.index, "arm_motion"].to_numpy() - direct, index=frame.index).reindex(rows.index)


def straight_line_detour(rows: pd.DataFrame) -> np.ndarray:
    """The TCP detour [m] of the key actions executed as a straight Cartesian line, NaN for the rest.

    A straight-line move tracks its line to a few millimetres however long it is (7,858 clean
    ones of 12 tasks: median 1.1 mm, 3 cm at most), so a centimetre of detour is a departure from
    it. A planned move's path around an obstacle is long by nature and differs from plan to plan
    (132 clean ones: median 9 cm, up to 1.5 m): there the detour says nothing, and its arm motion
    and work remain.
    """
    detour = rows["tcp_detour"].to_numpy(dtype=np.float64)
    return np.where(rows["motion"].to_numpy() == "linear", detour, np.nan)


def flag_atypical(frame: pd.DataFrame, config: FilterConfig | None = None) -> tuple[pd.Series, dict]:
    """The ``atypical`` flag of every row of a key-action frame, and the parameters per task and waypoint.

    Only successful demos' own rows are clustered (grouped by task and waypoint); all other
    rows (failed demos, counterfactual executions) are False. The energy coordinate is
    ``config.measure``'s column.
    """
    config = config or FilterConfig()
    label = measures.require_column(frame, config.measure)
    flags = pd.Series(False, index=frame.index)
    expert = frame["episode_success"].astype(bool)
    if "counterfactual" in frame.columns:
        expert &= ~frame["counterfactual"].astype(bool)
    params: dict = {}
    use_excess = config.use_excess_motion and "observation.state" in frame.columns
    excess = excess_motion(frame[expert]) if use_excess else None
    use_detour = config.use_tcp_detour and "tcp_detour" in frame.columns
    for (task, waypoint), rows in frame[expert].groupby(["task", "waypoint"], sort=True):
        mask, p = atypical_mask(
            rows["arm_motion"].to_numpy(),
            rows[label].to_numpy(),
            config,
            None if excess is None else excess[rows.index].to_numpy(),
            straight_line_detour(rows) if use_detour else None,
        )
        flags.loc[rows.index[mask]] = True
        params.setdefault(task, {})[waypoint] = p
    return flags, params


def _plot(
    path: Path, task: str, motion: np.ndarray, work: np.ndarray, atypical: np.ndarray, measure: str = "work"
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=110)
    ax.scatter(motion[~atypical], work[~atypical], s=8, c="tab:blue", label=f"kept ({(~atypical).sum()})")
    ax.scatter(motion[atypical], work[atypical], s=18, c="tab:red", marker="x", label=f"atypical ({atypical.sum()})")
    ax.set_xlabel("arm motion [rad]")
    ax.set_ylabel("action work E_act [J]" if measure == "work" else f"{measure} [{measures.get(measure).unit}]")
    ax.set_title(f"{task}: HDBSCAN filtering")
    ax.legend(loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _validate(config: FilterConfig) -> None:
    """Refuse parameters that cannot cluster (e.g. a fraction of 5 flags every point atypical)."""
    fraction = config.min_cluster_fraction
    if not (isinstance(fraction, (int, float)) and np.isfinite(fraction) and 0 < fraction <= 1):
        raise DatasetError(f"--min-cluster-fraction must be in (0, 1], got {fraction!r}")
    for name, value in (
        ("--min-samples", config.min_samples),
        ("min_cluster_size_floor", config.min_cluster_size_floor),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise DatasetError(f"{name} must be an integer of at least 1, got {value!r}")


def filter_dataset(root: str | Path, config: FilterConfig | None = None, plots: bool = True) -> pd.DataFrame:
    """Flag atypical key actions in place; returns a per-task summary table."""
    config = config or FilterConfig()
    if not 0.0 < config.min_cluster_fraction <= 1.0:
        raise ConfigError(f"--min-cluster-fraction must be in (0, 1], got {config.min_cluster_fraction}")
    if config.min_samples < 1:
        raise ConfigError(f"--min-samples must be at least 1, got {config.min_samples}")
    if not config.max_deviation > 0:
        raise ConfigError(f"max_deviation must be positive, got {config.max_deviation}")
    measures.get(config.measure)  # an unknown name fails here, with the measures listed
    root = Path(root)
    frame = load_key_actions(root)
    label = measures.require_column(frame, config.measure, root)
    if "counterfactual" not in frame.columns:
        frame["counterfactual"] = False
    for task, rows in frame.groupby("task", sort=True):
        if not (rows["episode_success"].astype(bool) & ~rows["counterfactual"].astype(bool)).any():
            raise DatasetError(f"task {task!r} in {root} has no successful episodes to filter")
    frame["atypical"], per_waypoint = flag_atypical(frame, config)
    summary = []
    for task, rows in frame.groupby("task", sort=True):
        ok = rows[rows["episode_success"].astype(bool) & ~rows["counterfactual"].astype(bool)]
        mask = ok["atypical"].to_numpy()
        summary.append(
            {
                "task": task,
                "key_actions": len(ok),
                "atypical": int(mask.sum()),
                "removed_%": 100.0 * mask.mean(),
                "waypoints": len(per_waypoint[task]),
                "clusters": sum(p["n_clusters"] for p in per_waypoint[task].values()),
            }
        )
        if plots:
            _plot(
                root / "plots" / f"filter_{task}.png",
                task,
                ok["arm_motion"].to_numpy(),
                ok[label].to_numpy(),
                mask,
                config.measure,
            )
    _write_column(root, frame)
    meta = {
        "method": "sklearn.cluster.HDBSCAN per (task, waypoint), noise beyond max_deviation robust spreads",
        "space": ["arm_motion", label, "excess_motion (rad, see excess_motion)"]
        + (["tcp_detour (m)"] if config.use_tcp_detour and "tcp_detour" in frame.columns else []),
        "measure": config.measure,
        "config": asdict(config),
        "per_task": per_waypoint,
        "counts": {s["task"]: {"key_actions": s["key_actions"], "atypical": s["atypical"]} for s in summary},
    }
    (root / "meta" / "filter.json").write_text(json.dumps(meta, indent=2))
    return pd.DataFrame(summary)


def _write_column(root: Path, frame: pd.DataFrame) -> None:
    """Add/replace the ``atypical`` column in every complete data shard (atomic rewrite)."""
    # Only demo rows can be atypical, and they are unique per (task, episode, k).
    demo = ~frame["counterfactual"].astype(bool)
    flags = frame[demo].set_index(["task", "episode", "k"])["atypical"]
    for path in sorted((root / "data").glob("*/shard-*.parquet")):
        if not (root / "episodes" / path.parent.name / path.name).exists():
            continue
        table = schema.read_table(path, schema.KEY_ACTION_SCHEMA, ["task", "episode", "k"])
        keys = pd.MultiIndex.from_arrays(
            [table["task"].to_numpy(zero_copy_only=False), table["episode"].to_numpy(), table["k"].to_numpy()]
        )
        values = np.array(flags.reindex(keys).fillna(False).to_numpy(dtype=bool))
        if "counterfactual" in table.column_names:
            values &= ~np.asarray(table["counterfactual"].to_numpy(zero_copy_only=False), dtype=bool)
        column = pa.array(values)
        if "atypical" in table.column_names:
            table = table.set_column(table.column_names.index("atypical"), "atypical", column)
        else:
            table = table.append_column("atypical", column)
        schema.write_shard_table(root, path, table)  # atomic, and keeps the shard's manifest in agreement
