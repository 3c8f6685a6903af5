"""Choosing a policy by closed-loop success on validation scenes (``eril select``).

Validation loss on demo states does not predict closed-loop success here (measured on the
object-frame policy: best of 2 seeds by validation loss 79.0 % against 81.8 % for seed 0), and
training seeds of the same configuration differ by up to 80 points on one task (full run,
seed 1: light_bulb_in 3 / 82 / 9 % over three training seeds). Rolling each candidate out on a
few scenes of its own measures what is wanted.

Validation scenes are evaluation scenes of a seed offset that no evaluation uses (``eril
evaluate`` repeats stay below 10,000 x 1,000): never the scenes a policy is later evaluated
on, and never a training demo's. A selection is model selection: report it as "best of N by
V validation rollouts", and compare it with its candidates on the evaluation scenes.
"""

from __future__ import annotations

import json
from pathlib import Path

from eril.data.schema import write_bytes_atomic
from eril.errors import ErilError
from eril.policy.base import KeyframePolicy
from eril.policy.checkpoint import install_checkpoint
from eril.report.tables import markdown_table, paper_name

VALIDATION_SEED_OFFSET = 10_000_000


def validation_success(policy: KeyframePolicy, task: str, episodes: int, seed: int = 0) -> float:
    """Fraction of ``episodes`` validation scenes of ``task`` that ``policy`` solves (in this process)."""
    from eril.evaluate.rollout import policy_env, run_episode

    env = policy_env(task, policy)
    policy.eval()
    wins = sum(run_episode(env, policy, task, ep, seed + VALIDATION_SEED_OFFSET).success for ep in range(episodes))
    return wins / episodes


def select_policies(
    candidates: list[str | Path],
    tasks: list[str],
    episodes: int,
    out: str | Path,
    seed: int = 0,
    workers: int = 1,
) -> str:
    """Per task, copy into ``out/<task>`` the candidate (``candidates[i]/<task>``) that solves most of
    ``episodes`` validation scenes (ties: the earlier candidate). The validation rollouts are
    kept (and resumed) under ``out/validation/candidate_<i>``; ``out/selection.json`` and
    ``out/selection.md`` say what was chosen. Returns the Markdown table."""
    from eril.evaluate.rollout import evaluate

    if len(candidates) < 2:
        raise ErilError(f"selection needs at least 2 candidate policy directories, got {len(candidates)}")
    if episodes < 1:
        raise ErilError(f"--episodes must be at least 1, got {episodes}")
    out = Path(out)
    success: dict[str, list[float]] = {t: [] for t in tasks}
    for i, directory in enumerate(candidates):
        info = evaluate(
            directory, tasks, episodes, seed=seed + VALIDATION_SEED_OFFSET, workers=workers,
            out=out / "validation" / f"candidate_{i}",
        )  # fmt: skip
        for task in tasks:
            success[task].append(float(info["per_task"][task]["pc_success"]))
    chosen = {t: max(range(len(candidates)), key=lambda i, t=t: (success[t][i], -i)) for t in tasks}
    for task, i in chosen.items():
        # Whole or not at all: an interrupted selection never leaves a half-copied policy.
        install_checkpoint(Path(candidates[i]) / task, out / task)
    record = {
        "candidates": [str(Path(c).resolve()) for c in candidates],
        "validation_episodes": episodes,
        "validation_seed": seed + VALIDATION_SEED_OFFSET,
        "validation_success": success,
        "chosen": chosen,
    }
    write_bytes_atomic(json.dumps(record, indent=2).encode(), out / "selection.json")
    headers = ["Task", *[f"candidate {i} [%]" for i in range(len(candidates))], "chosen"]
    rows = [[paper_name(t), *success[t], chosen[t]] for t in tasks]
    table = markdown_table(headers, rows, digits=1)
    (out / "selection.md").write_text(
        f"Best of {len(candidates)} candidates by success on {episodes} validation scenes per task "
        f"(seed offset {VALIDATION_SEED_OFFSET}: no evaluation's scenes).\n\n{table}\n"
    )
    return table
