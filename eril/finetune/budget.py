"""The success-constrained budget: choose the constrained formulation's imitation budget per task
by closed-loop success on validation scenes.

The constrained formulation (``eril.finetune.finetune``) lowers predicted work while L_task stays
within ``(1 + budget)`` of the pretrained policy's. How much extra imitation loss a task
tolerates differs by task: measured at seed 0 (100 demos, 34 paired scenes), budget 0.5 saved
16.6 % of work on put_item_in_drawer at 100 % success and took stack_blocks from 90 % to 5.9 %.
The paper names a success-constrained lambda as future work; this is one, as a user would pick
it: budgets are tried loosest first, each fine-tuned policy is rolled out on validation scenes
(:data:`eril.policy.selection.VALIDATION_SEED_OFFSET`, never an evaluation's), and the first
whose validation success is at least the pretrained policy's minus ``tolerance`` is kept. If no
budget keeps success, the pretrained policy itself is kept (budget 0: the energy term is not
applied), so the constrained variant never trades success for work beyond the tolerance on
the validation scenes.

Only the budgets needed are fine-tuned (a task that passes at the loosest costs one fine-tuning
and one set of rollouts). Deterministic: rollouts and fine-tuning are, so a rerun after a kill
chooses the same budget; the record says what was measured.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

from eril.data.schema import write_bytes_atomic
from eril.errors import ConfigError
from eril.finetune.finetune import FinetuneConfig
from eril.finetune.run import checkpoint_digest, finetune_task
from eril.policy.checkpoint import install_checkpoint, load_policy
from eril.policy.selection import validation_success

PRETRAINED = 0.0  # the "budget" recorded when no budget kept success: the pretrained policy


def check_budgets(budgets: list[float], tolerance: float, episodes: int) -> list[float]:
    """The budgets loosest first; a clear error for an empty list, a negative budget or tolerance."""
    if not budgets:
        raise ConfigError("budget selection needs at least one budget (for example [0.5, 0.2, 0.05])")
    if any(not (b > 0) for b in budgets) or not (0 <= tolerance < 1):
        raise ConfigError(f"budgets must be > 0 and the tolerance in [0, 1): got {budgets}, {tolerance}")
    if episodes < 1:
        raise ConfigError(f"budget selection needs at least 1 validation episode, got {episodes}")
    return sorted(set(budgets), reverse=True)


def select_budget(
    frame,
    task: str,
    pretrained: Path,
    predictor_dir: Path,
    directory: Path,
    candidates: Path,
    config: FinetuneConfig,
    budgets: list[float],
    episodes: int,
    tolerance: float = 0.05,
    pretrained_success: float | None = None,
    seed: int = 0,
    dataset: str | Path | None = None,
) -> dict:
    """Fine-tune ``pretrained`` with the constrained formulation at each budget (loosest first, into
    ``candidates/budget_<b>``) until one solves at least ``pretrained_success - tolerance`` of
    ``episodes`` validation scenes; copy it (or, if none does, the pretrained policy) to
    ``directory``. ``pretrained_success``: the pretrained policy's success on the same scenes
    (rolled out here if None). Writes and returns the record ``candidates/selection.json``."""
    budgets = check_budgets(budgets, tolerance, episodes)
    if config.formulation != "constrained":
        raise ConfigError(f"budget selection is for the constrained formulation, got {config.formulation!r}")
    record_path = candidates / "selection.json"
    key = {
        "task": task,
        "budgets": budgets,
        "episodes": episodes,
        "tolerance": tolerance,
        "seed": seed,
        "finetune_config": {k: v for k, v in asdict(config).items() if k != "budget"},
        "pretrained_sha256": checkpoint_digest(pretrained),
        "predictor_sha256": checkpoint_digest(predictor_dir),
    }
    record = json.loads(record_path.read_text()) if record_path.exists() else None
    if not (record and record.get("key") == key):
        if pretrained_success is None:
            policy, _ = load_policy(pretrained)
            pretrained_success = validation_success(policy, task, episodes, seed=seed)
        tried, chosen = [], PRETRAINED
        for budget in budgets:
            where = candidates / f"budget_{budget:g}"
            fconf = replace(config, budget=budget)
            finetune_task(frame, task, pretrained, predictor_dir, where, fconf, dataset=dataset)
            policy, _ = load_policy(where)
            success = validation_success(policy, task, episodes, seed=seed)
            tried.append({"budget": budget, "validation_success": success, "checkpoint": where.name})
            # (a hair of slack: 14 / 20 against 15 / 20 - 0.05 must not fail on rounding)
            if success >= pretrained_success - tolerance - 1e-9:
                chosen = budget
                break
        record = {
            "key": key,
            "pretrained_validation_success": pretrained_success,
            "tried": tried,
            "chosen_budget": chosen,
        }
        write_bytes_atomic(json.dumps(record, indent=2).encode(), record_path)
    chosen = record["chosen_budget"]
    install_checkpoint(pretrained if chosen == PRETRAINED else candidates / f"budget_{chosen:g}", directory)
    return record
