"""The report claims only what its paired intervals support; the quick run claims nothing."""

from types import SimpleNamespace

import numpy as np

from eril.evaluate.compare import compare_evaluations
from eril.report.paper import ReportContext, headline


def evaluation(works, successes):
    records = [
        {"task": "t", "episode": e, "seed": e, "variation": 0, "success": bool(s), "work_J": float(w)}
        for e, (w, s) in enumerate(zip(works, successes, strict=True))
    ]
    return {"per_episode": records}


def context(quick: bool) -> ReportContext:
    return ReportContext(SimpleNamespace(quick=quick, main_lambda=10.0), None, None, ["t"])


def test_headline_claims_a_reduction_only_when_the_interval_excludes_0():
    rng = np.random.default_rng(0)
    works = 60 + rng.gamma(2.0, 20.0, size=60)
    ok = np.ones(60, bool)
    a = evaluation(works, ok)
    cut = compare_evaluations([a], [evaluation(0.97 * works + rng.normal(0, 0.2, 60), ok)])
    noise = compare_evaluations([a], [evaluation(works + rng.normal(0, 5, 60), ok)])

    text = headline(context(False), cut, "the baseline", "lambda = 10")
    assert "lowers work by 3." in text and "interval excludes 0" in text and "60 episodes both solved" in text
    text = headline(context(False), noise, "the baseline", "lambda = 10")
    assert "interval includes 0" in text and "lowers work by" not in text and "raises work by" not in text
    text = headline(context(True), cut, "the baseline", "lambda = 10")
    assert "smoke test, not evidence" in text and "lowers work by" not in text
    none = compare_evaluations([a], [evaluation(works, np.zeros(60, bool))])
    assert "no episode both solved" in headline(context(False), none, "the baseline", "lambda = 10")
