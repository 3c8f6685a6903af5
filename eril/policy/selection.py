"""Choosing among restarts of behaviour cloning by closed-loop success on validation scenes.

Validation loss on demo states does not predict closed-loop success here (measured on the
object-frame policy: best of 2 seeds by validation loss 79.0 % against 81.8 % for seed 0).
Rolling each candidate out on a few scenes of its own measures what is wanted. The validation
scenes are evaluation scenes of a seed offset no evaluation uses (``eril evaluate`` repeats
stay below 10,000 x 1,000): never the scenes a policy is later evaluated on, and never a
training demo's.
"""

from __future__ import annotations

from eril.policy.base import KeyframePolicy

VALIDATION_SEED_OFFSET = 10_000_000


def validation_success(policy: KeyframePolicy, task: str, episodes: int, seed: int = 0) -> float:
    """Fraction of ``episodes`` validation scenes of ``task`` that ``policy`` solves."""
    from eril.evaluate.rollout import policy_env, run_episode

    env = policy_env(task, policy)
    policy.eval()
    wins = sum(run_episode(env, policy, task, ep, seed + VALIDATION_SEED_OFFSET).success for ep in range(episodes))
    return wins / episodes
