"""Evaluation: roll out policies on held-out seeds; success rate and work [J] over successful episodes."""

from eril.evaluate.rollout import EpisodeResult, EvaluationError, eval_seed, evaluate, run_episode, summarize

__all__ = ["EpisodeResult", "EvaluationError", "eval_seed", "evaluate", "run_episode", "summarize"]
