"""95 % intervals for success rates, mean work and paired differences.

Choices, and why:

- **Success rate of one task, one training seed: Wilson score interval.** It keeps its
  nominal coverage for small n and for rates near 0 or 100 % (a policy that never succeeds
  gets ``0 [0, 3.7] %`` at n = 100, not a zero-width interval), where the normal
  approximation and the percentile bootstrap collapse.
- **Mean work [J] and paired work differences: percentile bootstrap over episodes**
  (:data:`N_RESAMPLES` resamples, a fixed generator seed, so a report is reproducible to the
  digit). Work distributions are skewed (a planned motion can add tens of joules), so no
  normal model is assumed. Work is resampled over the successful (or, paired, the
  both-successful) episodes: the interval is conditional on that set, which is what the
  paper's "Work [J] over successful episodes" describes.
- **Paired relative difference [%]**: ``100 (mean B / mean A - 1)`` over the same paired
  episodes, its interval from the same resamples as the absolute difference.
- **Averages over tasks** are the unweighted mean of the per-task figures (the paper's
  "Average" row) and their intervals come from a bootstrap *stratified by task*: each task's
  episodes are resampled within the task, so every replicate covers the same tasks. Every
  average carries the tuple of tasks it covers (``Estimate.tasks``): work averages cover only
  the tasks with at least one (paired) successful episode.
- **Several training seeds: hierarchical bootstrap.** A variant trained with seeds 0..S-1
  and evaluated on the same evaluation episodes gives S samples per task. Each replicate
  draws S training seeds with replacement (one draw shared by all tasks, since a training
  seed is a seed of the whole variant), then resamples each drawn seed's episodes; the
  statistic pools the drawn episodes. Training noise thereby widens the interval. Paired
  comparisons pair seed s of A with seed s of B (B is fine-tuned from A's seed s). For a
  success rate the hierarchical bootstrap can collapse at 0 or 100 %, so the reported
  interval is the envelope of it and the Wilson interval of the pooled counts. With 2 or 3
  training seeds the seed level of the bootstrap is coarse (it can only draw among 3 seeds);
  the report therefore also prints the per-seed figures.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from eril.errors import ErilError

CONFIDENCE = 0.95
N_RESAMPLES = 4000
BOOTSTRAP_SEED = 20260  # fixed: the same data give the same interval, to the digit


class StatsError(ErilError):
    """Statistics asked of data that cannot give them (mismatched training seeds, no episodes)."""


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95 % interval ``[lo, hi]`` (units of ``value``).

    ``n``: the episodes it rests on (pooled over training seeds); ``tasks``: the tasks an
    average covers (empty for one task); ``seeds``: training seeds pooled.
    """

    value: float
    lo: float
    hi: float
    n: int
    method: str
    tasks: tuple[str, ...] = ()
    seeds: int = 1

    def __post_init__(self) -> None:
        # plain floats: numpy scalars would leak into JSON and into equality checks
        for name in ("value", "lo", "hi"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "tasks", tuple(self.tasks))

    def includes(self, x: float = 0.0) -> bool:
        """Whether ``x`` lies in the interval (True when there is no interval: nothing excludes it)."""
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)):
            return True
        return bool(self.lo <= x <= self.hi)

    def fmt(self, digits: int = 1, signed: bool = False) -> str:
        """``12.3 [10.1, 14.5]``; ``signed`` prints +/- (for differences)."""
        f = f"{{:+.{digits}f}}" if signed else f"{{:.{digits}f}}"
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)):
            return f"{f.format(self.value)} [n = {self.n}: no interval]"
        return f"{f.format(self.value)} [{f.format(self.lo)}, {f.format(self.hi)}]"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["tasks"] = list(self.tasks)
        return d


def _z(confidence: float) -> float:
    # Imported here: scipy.stats costs 0.6 s to import, and every evaluation worker process imports
    # this module (through eril.evaluate.rollout) without ever computing an interval.
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2))


def wilson(successes: int, n: int, confidence: float = CONFIDENCE) -> Estimate:
    """Success rate [%] with its Wilson score interval [%]."""
    if n <= 0:
        raise StatsError("a success rate needs at least one episode")
    if not 0 <= successes <= n:
        raise StatsError(f"{successes} successes in {n} episodes")
    z = _z(confidence)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # Clamp: the exact bounds are 0 at p = 0 and 1 at p = 1, rounding can leave 1e-17.
    lo, hi = (0.0 if successes == 0 else max(0.0, centre - half)), (1.0 if successes == n else min(1.0, centre + half))
    return Estimate(100 * p, 100 * lo, 100 * hi, n, "wilson")


# ------------------------------------------------------------------ the bootstrap core
def _as_seed_list(samples) -> list[np.ndarray]:
    """Per training seed, an (n, m) float array.

    An ndarray or a sequence of scalars is ONE seed (1-D: one column); a list or tuple of
    sequences is one entry per training seed (pass paired (n, 2) data as ndarrays)."""
    if isinstance(samples, np.ndarray) or len(samples) == 0 or np.isscalar(samples[0]):
        samples = [samples]
    out = []
    for s in samples:
        a = np.asarray(s, dtype=float)
        if a.ndim <= 1:
            a = a.reshape(len(a), 1)
        out.append(a)
    return out


def _check_seeds(data: Mapping[str, list[np.ndarray]]) -> int:
    counts = {len(v) for v in data.values()}
    if len(counts) != 1:
        raise StatsError(f"every task needs the same number of training seeds, got {sorted(counts)}")
    return counts.pop()


def resampled_sums(
    data: Mapping[str, list[np.ndarray]], n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> tuple[np.ndarray, np.ndarray]:
    """Hierarchical, task-stratified bootstrap: column sums and counts of every replicate.

    ``data``: task -> per training seed an (n, m) array of per-episode values (m columns
    resampled together, e.g. the two works of a pair). Returns ``sums`` (B, T, m) and
    ``counts`` (B, T): per replicate and task the sum over the drawn episodes of all drawn
    seeds. Seeds are drawn once per replicate for all tasks (only when there are several).
    """
    rng = np.random.default_rng(seed)
    n_seeds = _check_seeds(data)
    tasks = list(data)
    m = max((a.shape[1] for seeds in data.values() for a in seeds), default=1)
    picks = (
        np.zeros((n_resamples, 1), dtype=int) if n_seeds == 1 else rng.integers(n_seeds, size=(n_resamples, n_seeds))
    )
    sums = np.zeros((n_resamples, len(tasks), m))
    counts = np.zeros((n_resamples, len(tasks)))
    for slot in range(picks.shape[1]):
        for t, task in enumerate(tasks):
            for s, values in enumerate(data[task]):
                chosen = picks[:, slot] == s
                n = len(values)
                if n == 0 or not chosen.any():
                    continue
                idx = rng.integers(n, size=(int(chosen.sum()), n))
                sums[chosen, t] += values[idx].sum(axis=1)
                counts[chosen, t] += n
    return sums, counts


def _percentile(replicates: np.ndarray, confidence: float, n: int = 2) -> tuple[float, float]:
    """Percentile interval of the finite replicates; none (NaN) from fewer than 2 episodes,
    where resampling one value only returns it."""
    if n < 2:
        return float("nan"), float("nan")
    finite = replicates[np.isfinite(replicates)]
    if len(finite) == 0:
        return float("nan"), float("nan")
    a = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(finite, [a, 100 - a])
    return float(lo), float(hi)


def _pooled(data: Mapping[str, list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Point estimate: per task the column means of all seeds' episodes pooled; and counts."""
    means, counts = [], []
    for seeds in data.values():
        values = np.concatenate(seeds) if seeds else np.zeros((0, 1))
        counts.append(len(values))
        means.append(values.mean(axis=0) if len(values) else np.full(values.shape[1], np.nan))
    return np.array(means), np.array(counts)


def _normalise(data: Mapping[str, Sequence]) -> dict[str, list[np.ndarray]]:
    return {task: _as_seed_list(v) for task, v in data.items()}


# ------------------------------------------------------------------ public statistics
def success_rate(per_seed: Sequence, confidence: float = CONFIDENCE, **bootstrap) -> Estimate:
    """Success rate [%] of one task; ``per_seed``: booleans of one seed, or a list per seed.

    One seed: Wilson. Several: the envelope of the hierarchical bootstrap and the Wilson
    interval of the pooled counts (see the module docstring)."""
    data = _normalise({"task": per_seed})
    seeds = data["task"]
    n = sum(len(s) for s in seeds)
    k = int(sum(s.sum() for s in seeds))
    pooled = wilson(k, n, confidence)
    if len(seeds) == 1:
        return pooled
    sums, counts = resampled_sums(data, **bootstrap)
    lo, hi = _percentile(100 * sums[:, 0, 0] / counts[:, 0], confidence)
    return Estimate(
        pooled.value, min(lo, pooled.lo), max(hi, pooled.hi), n, "hierarchical bootstrap + wilson", (), len(seeds)
    )


def mean_interval(per_seed: Sequence, confidence: float = CONFIDENCE, **bootstrap) -> Estimate | None:
    """Mean [units of the values] over episodes (e.g. work of the successful ones) with its
    bootstrap interval; None when there is no episode at all."""
    data = _normalise({"task": per_seed})
    n = sum(len(s) for s in data["task"])
    if n == 0:
        return None
    means, _ = _pooled(data)
    sums, counts = resampled_sums(data, **bootstrap)
    with np.errstate(invalid="ignore", divide="ignore"):
        lo, hi = _percentile(sums[:, 0, 0] / counts[:, 0], confidence, n)
    return Estimate(float(means[0, 0]), lo, hi, n, "bootstrap", (), len(data["task"]))


MIN_EPISODES = 2  # a task enters a work average only with at least this many episodes


def _enough(data: Mapping[str, list[np.ndarray]], min_n: int) -> dict[str, list[np.ndarray]]:
    """The tasks with at least ``min_n`` episodes (pooled over seeds).

    Why 2 for work: a task with one successful episode contributes a constant to every
    bootstrap replicate, so an average over it would get an interval that is too narrow (one
    +11 % episode moved a quick run's average by 1 % with an interval of +-0.1 %)."""
    return {t: v for t, v in data.items() if sum(len(s) for s in v) >= max(1, min_n)}


def task_average(
    data: Mapping[str, Sequence],
    confidence: float = CONFIDENCE,
    scale: float = 1.0,
    min_n: int = MIN_EPISODES,
    **bootstrap,
) -> Estimate | None:
    """Unweighted mean over tasks of per-task means (x ``scale``, 100 for booleans -> %), with a
    task-stratified (and, with several seeds, hierarchical) bootstrap interval. Tasks with
    fewer than ``min_n`` episodes are left out; ``Estimate.tasks`` says which tasks the average
    covers."""
    data = _enough(_normalise(data), min_n)
    if not data:
        return None
    means, counts = _pooled(data)
    sums, rcounts = resampled_sums(data, **bootstrap)
    with np.errstate(invalid="ignore", divide="ignore"):
        replicates = (sums[:, :, 0] / rcounts).mean(axis=1) * scale
    lo, hi = _percentile(replicates, confidence)
    n_seeds = len(next(iter(data.values())))
    return Estimate(
        float(means[:, 0].mean() * scale), lo, hi, int(counts.sum()), "stratified bootstrap", tuple(data), n_seeds
    )


def success_average(data: Mapping[str, Sequence], confidence: float = CONFIDENCE, **bootstrap) -> Estimate | None:
    """Unweighted mean over tasks of success rates [%] (``data``: task -> booleans, or a list per
    training seed), with the envelope of the stratified (hierarchical) bootstrap and a Wilson
    interval at the average's effective sample size ``T^2 / sum_t 1/n_t`` (the n at which one
    binomial rate has the variance of a mean of T rates). The percentile bootstrap alone
    collapses to [0, 0] when no task ever succeeds; Wilson does not."""
    boot = task_average(data, confidence, scale=100.0, min_n=1, **bootstrap)
    if boot is None:
        return None
    n_t = [sum(len(s) for s in _as_seed_list(data[t])) for t in boot.tasks]
    n_eff = len(n_t) ** 2 / sum(1.0 / n for n in n_t)
    p = boot.value / 100
    w = wilson(int(round(p * n_eff)), max(1, int(round(n_eff))), confidence)
    # Wilson on the rounded count is centred on that count: shift it onto the exact mean.
    shift = boot.value - w.value
    lo, hi = max(0.0, w.lo + shift), min(100.0, w.hi + shift)
    return Estimate(
        boot.value, min(boot.lo, lo), max(boot.hi, hi), boot.n, "stratified bootstrap + wilson", boot.tasks, boot.seeds
    )


@dataclass(frozen=True)
class PairedWork:
    """B - A over paired episodes: absolute [J] and relative [%] (100 (mean B / mean A - 1))."""

    diff_J: Estimate
    diff_pct: Estimate
    mean_a: float  # [J] over the paired episodes
    mean_b: float

    def to_dict(self) -> dict:
        return {
            "diff_J": self.diff_J.to_dict(),
            "diff_pct": self.diff_pct.to_dict(),
            "mean_a": self.mean_a,
            "mean_b": self.mean_b,
        }


def paired_work(
    data: Mapping[str, Sequence], confidence: float = CONFIDENCE, min_n: int = MIN_EPISODES, **bootstrap
) -> PairedWork | None:
    """Paired work difference B - A, per task or averaged over the tasks given.

    ``data``: task -> per training seed an (n, 2) array ``[work_A, work_B]`` of the episodes
    both succeeded. One task: the mean of the differences. Several: the unweighted mean over
    tasks of the per-task mean differences; relative: the task-averaged work of B over that of
    A. An average leaves out tasks with fewer than ``min_n`` pairs; one task keeps even a single
    pair, without an interval (``diff_J.tasks`` lists the tasks covered)."""
    data = _normalise(data)
    data = _enough(data, min_n if len(data) > 1 else 1)
    if not data:
        return None
    means, counts = _pooled(data)
    sums, rcounts = resampled_sums(data, **bootstrap)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_task = sums / rcounts[:, :, None]  # (B, T, 2)
        avg = per_task.mean(axis=1)  # (B, 2)
        diff = avg[:, 1] - avg[:, 0]
        rel = 100 * (avg[:, 1] / avg[:, 0] - 1)
    mean_a, mean_b = float(means[:, 0].mean()), float(means[:, 1].mean())
    n, tasks = int(counts.sum()), tuple(data)
    n_seeds = len(next(iter(data.values())))
    return PairedWork(
        Estimate(mean_b - mean_a, *_percentile(diff, confidence, n), n, "paired bootstrap", tasks, n_seeds),
        Estimate(100 * (mean_b / mean_a - 1), *_percentile(rel, confidence, n), n, "paired bootstrap", tasks, n_seeds),
        mean_a,
        mean_b,
    )


def paired_success(data: Mapping[str, Sequence], confidence: float = CONFIDENCE, **bootstrap) -> Estimate | None:
    """Success difference B - A [percentage points] over matched episodes (McNemar-style: the
    pairs are resampled, so concordant pairs carry no variance); per task, or the unweighted
    mean over the tasks given. ``data``: task -> per seed an (n, 2) array of 0/1 outcomes."""
    data = {t: v for t, v in _normalise(data).items() if sum(len(s) for s in v)}
    if not data:
        return None
    means, counts = _pooled(data)
    sums, rcounts = resampled_sums(data, **bootstrap)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_task = sums / rcounts[:, :, None]
        diff = 100 * (per_task[:, :, 1] - per_task[:, :, 0]).mean(axis=1)
    n_seeds = len(next(iter(data.values())))
    value = 100 * float((means[:, 1] - means[:, 0]).mean())
    return Estimate(value, *_percentile(diff, confidence), int(counts.sum()), "paired bootstrap", tuple(data), n_seeds)


def describe_difference(est: Estimate, unit: str, digits: int = 1) -> str:
    """``-2.1 J [-3.0, -1.2]`` or ``+0.4 % [-0.8, +1.7] (interval includes 0)``."""
    if not (np.isfinite(est.lo) and np.isfinite(est.hi)):
        return f"{est.value:+.{digits}f} {unit} (n = {est.n}: no interval)"
    text = f"{est.value:+.{digits}f} {unit} [{est.lo:+.{digits}f}, {est.hi:+.{digits}f}]"
    return text + (" (interval includes 0)" if est.includes(0.0) else "")
