"""Evaluation: roll out policies on held-out seeds; success rate and work [J] over successful
episodes (``rollout``), 95 % intervals (``stats``), paired comparisons (``compare``).

Names are imported lazily: ``eril.evaluate.stats`` and ``eril.evaluate.compare`` work on
eval_info.json files and need neither torch nor MuJoCo.
"""

from __future__ import annotations

__all__ = ["EpisodeResult", "EvaluationError", "eval_seed", "evaluate", "run_episode", "summarize"]


def __getattr__(name: str):
    if name in __all__:
        from eril.evaluate import rollout

        return getattr(rollout, name)
    raise AttributeError(f"module 'eril.evaluate' has no attribute {name!r}")
