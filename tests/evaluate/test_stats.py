"""95 % intervals: coverage of known rates and means in seeded simulations, and edge cases."""

import numpy as np
import pytest

from eril.evaluate import stats


def test_wilson_matches_known_values():
    e = stats.wilson(50, 100)
    assert e.value == 50.0 and e.lo == pytest.approx(40.38, abs=0.01) and e.hi == pytest.approx(59.62, abs=0.01)
    zero = stats.wilson(0, 100)  # a policy that never succeeds still gets an interval
    assert zero.value == 0.0 and zero.lo == 0.0 and zero.hi == pytest.approx(3.70, abs=0.01)
    full = stats.wilson(20, 20)
    assert full.hi == 100.0 and full.lo == pytest.approx(83.89, abs=0.01)
    with pytest.raises(stats.StatsError, match="at least one episode"):
        stats.wilson(0, 0)


@pytest.mark.parametrize("p,n", [(0.4, 100), (0.2, 34), (0.85, 34)])
def test_wilson_covers_a_known_binomial_rate_at_the_nominal_rate(p, n):
    rng = np.random.default_rng(0)
    hits = 0
    for k in rng.binomial(n, p, size=2000):  # 2000 simulated evaluations
        e = stats.wilson(int(k), n)
        hits += e.lo <= 100 * p <= e.hi
    assert 0.93 <= hits / 2000 <= 0.97


def test_wilson_exact_coverage_averaged_over_rates_is_nominal():
    from scipy.stats import binom

    n = 100
    covered = {k: stats.wilson(k, n) for k in range(n + 1)}
    coverage = [
        sum(binom.pmf(k, n, p) for k, e in covered.items() if e.lo <= 100 * p <= e.hi)
        for p in np.linspace(0.05, 0.95, 37)
    ]
    assert 0.94 <= np.mean(coverage) <= 0.96 and min(coverage) > 0.92  # Wilson dips a little below 95 % at some p


def test_bootstrap_of_a_paired_difference_covers_the_known_mean():
    rng = np.random.default_rng(1)
    true_diff, hits, hits_mean = -2.0, 0, 0
    for i in range(500):
        # skewed work, as planned motions make it: the pair shares the scene's work
        scene = 80 + rng.gamma(2.0, 15.0, size=60)
        pair = np.c_[scene, scene + true_diff + rng.normal(0, 3, size=60)]
        pw = stats.paired_work({"t": pair}, n_resamples=1000, seed=i)
        hits += pw.diff_J.lo <= true_diff <= pw.diff_J.hi
        m = stats.mean_interval(scene, n_resamples=1000, seed=i)
        hits_mean += m.lo <= 80 + 30.0 <= m.hi
    assert 0.92 <= hits / 500 <= 0.98
    assert 0.90 <= hits_mean / 500 <= 0.98  # the percentile bootstrap of a skewed mean runs a little short


def test_paired_relative_difference_and_an_exact_effect():
    a = np.array([100.0, 120.0, 80.0, 150.0])
    pw = stats.paired_work({"t": np.c_[a, 0.9 * a]})
    assert pw.diff_pct.value == pytest.approx(-10.0)
    assert pw.diff_pct.lo == pytest.approx(-10.0) and pw.diff_pct.hi == pytest.approx(-10.0)
    assert pw.diff_J.value == pytest.approx(-0.1 * a.mean()) and not pw.diff_J.includes(0.0)
    assert "includes 0" not in stats.describe_difference(pw.diff_J, "J")
    noisy = stats.paired_work({"t": np.c_[a, a + np.array([5.0, -5.0, 4.0, -4.0])]})
    assert noisy.diff_J.includes(0.0) and "interval includes 0" in stats.describe_difference(noisy.diff_J, "J")


def test_no_success_gives_no_work_figure_and_one_episode_no_interval():
    assert stats.mean_interval([]) is None
    assert stats.paired_work({"t": np.zeros((0, 2))}) is None
    one = stats.mean_interval([42.0])
    assert one.value == 42.0 and not np.isfinite(one.lo) and "no interval" in one.fmt()


def test_task_average_states_its_tasks_and_leaves_out_empty_ones():
    data = {"a": [True] * 30 + [False] * 70, "b": [True] * 90 + [False] * 10}
    avg = stats.task_average(data, scale=100.0)
    assert avg.value == pytest.approx(60.0) and avg.tasks == ("a", "b") and avg.n == 200
    assert avg.lo < 60.0 < avg.hi and avg.hi - avg.lo < 12
    work = stats.task_average({"a": [100.0, 110.0], "b": []})
    assert work.tasks == ("a",) and work.value == pytest.approx(105.0)


def test_stratified_average_covers_the_known_mean_of_rates():
    rates = np.array([0.1, 0.5, 0.8, 0.95, 0.3, 0.6])
    rng = np.random.default_rng(2)
    hits = 0
    for i in range(300):
        data = {f"t{j}": rng.random(40) < p for j, p in enumerate(rates)}
        e = stats.task_average(data, scale=100.0, n_resamples=1000, seed=i)
        hits += e.lo <= 100 * rates.mean() <= e.hi
    assert 0.91 <= hits / 300 <= 0.98


def test_several_training_seeds_widen_the_interval():
    # three seeds of very different quality: the seed level must show in the interval
    seeds = [np.arange(100) < 30, np.arange(100) < 50, np.arange(100) < 70]
    pooled = stats.wilson(150, 300)
    hier = stats.success_rate(seeds)
    assert hier.value == pytest.approx(50.0) and hier.seeds == 3
    assert hier.hi - hier.lo > 1.5 * (pooled.hi - pooled.lo)
    # identical seeds: no extra width beyond the pooled Wilson interval
    same = stats.success_rate([np.arange(100) < 50] * 3)
    assert same.lo == pytest.approx(pooled.lo, abs=1.0) and same.hi == pytest.approx(pooled.hi, abs=1.0)
    with pytest.raises(stats.StatsError, match="same number of training seeds"):
        stats.task_average({"a": [[1.0, 2.0], [2.0, 3.0]], "b": [[1.0, 2.0]]})


def test_intervals_are_reproducible():
    x = np.random.default_rng(3).normal(100, 10, 50)
    assert stats.mean_interval(x) == stats.mean_interval(x)


def test_average_success_of_a_policy_that_never_succeeds_has_an_interval():
    avg = stats.success_average({"a": [False] * 50, "b": [False] * 50})
    assert avg.value == 0.0 and avg.lo == 0.0 and avg.hi > 2.0  # the bootstrap alone would say [0, 0]
    some = stats.success_average({"a": [True] * 30 + [False] * 70, "b": [True] * 90 + [False] * 10})
    boot = stats.task_average({"a": [True] * 30 + [False] * 70, "b": [True] * 90 + [False] * 10}, scale=100.0)
    assert some.lo <= boot.lo and some.hi >= boot.hi and some.tasks == ("a", "b")
