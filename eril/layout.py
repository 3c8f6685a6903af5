"""The run directory of ``eril reproduce``: every path and variant name, in one place.

``reproduce.py`` writes into it and ``report/paper.py`` reads from it; neither builds a path
or a variant name as a string of its own.

```
OUT/
  reproduce_config.json
  dataset/                                   the work-labelled demos (eril collect)
  predictors/<kind>/<task>/                  kind: filtered | unfiltered | internal
  policies/<variant>/seed_<s>/<task>/        one checkpoint per variant, training seed, task
  selection/<task>.json                      which behaviour-cloning seed became the baseline
  selection/budgets/<variant>/seed_<s>/<task>/
                                             the constrained formulation's budget candidates and
                                             selection.json (eril.finetune.budget)
  eval/<variant>/seed_<s>/eval_info.json     evaluation of that training seed (eril evaluate)
  data_efficiency/demos_<n>/seed_<s>/...     policies/ and eval/ of the baseline on n demos
  report/
```

Variant names: ``baseline`` (behaviour cloning, not fine-tuned: where the run selects, the
best of the ``baseline_candidate`` seeds by validation rollouts, the same policy under every
seed); ``baseline_candidate`` (behaviour cloning, one per training seed, before selection); ``lambda_<lam:g>`` (the
paper's fixed-lambda fine-tuning; ``lambda_0`` is fine-tuning without the energy term);
``lambda_<lam:g>_<formulation>`` for the other fine-tuning formulations;
``lambda_<lam:g>_unfiltered`` / ``lambda_<lam:g>_internal`` for fine-tuning against the
predictor trained without HDBSCAN filtering / with the policy's internal features.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

BASELINE = "baseline"
CANDIDATE = "baseline_candidate"  # behaviour-cloning seeds the baseline is selected from
FIXED = "fixed"  # the paper's formulation: fixed lambda, normalised by the whole label range
CONSTRAINED = "constrained"  # its budget may be chosen per task (eril.finetune.budget)
FORMULATIONS = ("fixed", "per_waypoint", "projected", CONSTRAINED)
PREDICTOR_KINDS = ("filtered", "unfiltered", "internal")


def lambda_variant(lam: float) -> str:
    """``lambda_10``, ``lambda_0``, ``lambda_0.5``: the paper's fixed-lambda fine-tuning."""
    return f"lambda_{lam:g}"


def formulation_variant(lam: float, formulation: str = FIXED) -> str:
    """The variant fine-tuned with ``formulation`` at ``lam`` (``fixed`` is the plain name)."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r}; known: {list(FORMULATIONS)}")
    return lambda_variant(lam) if formulation == FIXED else f"{lambda_variant(lam)}_{formulation}"


def unfiltered_variant(lam: float) -> str:
    """Fine-tuned at ``lam`` against the predictor trained on unfiltered data (Table 3)."""
    return f"{lambda_variant(lam)}_unfiltered"


def internal_variant(lam: float) -> str:
    """Fine-tuned at ``lam`` against the predictor that also sees the policy's features."""
    return f"{lambda_variant(lam)}_internal"


def seed_dir(seed: int) -> str:
    """``seed_<s>``: the directory of training seed ``s``."""
    return f"seed_{seed}"


def demos_dir(demos: int) -> str:
    return f"demos_{demos}"


@dataclass(frozen=True)
class RunLayout:
    """Paths of one ``eril reproduce`` run directory."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def config(self) -> Path:
        return self.root / "reproduce_config.json"

    @property
    def dataset(self) -> Path:
        return self.root / "dataset"

    @property
    def report(self) -> Path:
        return self.root / "report"

    def predictor(self, kind: str, task: str | None = None) -> Path:
        """``predictors/<kind>[/<task>]``; kind: filtered, unfiltered, internal."""
        if kind not in PREDICTOR_KINDS:
            raise ValueError(f"unknown predictor kind {kind!r}; known: {list(PREDICTOR_KINDS)}")
        path = self.root / "predictors" / kind
        return path / task if task else path

    def policies(self, variant: str, seed: int) -> Path:
        """``policies/<variant>/seed_<s>``: holds ``<task>/`` checkpoints (an ``eril evaluate --policy``)."""
        return self.root / "policies" / variant / seed_dir(seed)

    def policy(self, variant: str, seed: int, task: str) -> Path:
        return self.policies(variant, seed) / task

    def selection(self, task: str) -> Path:
        """``selection/<task>.json``: the candidates' validation success and the one chosen."""
        return self.root / "selection" / f"{task}.json"

    def budget_candidates(self, variant: str, seed: int, task: str) -> Path:
        """``selection/budgets/<variant>/seed_<s>/<task>``: ``budget_<b>/`` checkpoints and ``selection.json``."""
        return self.root / "selection" / "budgets" / variant / seed_dir(seed) / task

    def evaluation(self, variant: str, seed: int) -> Path:
        """``eval/<variant>/seed_<s>``: the ``eril evaluate --out`` of that training seed."""
        return self.root / "eval" / variant / seed_dir(seed)

    def evaluations(self, variant: str) -> Path:
        """``eval/<variant>``: a directory of ``seed_<s>/eval_info.json`` (what ``eril compare`` takes)."""
        return self.root / "eval" / variant

    def eval_info(self, variant: str, seed: int) -> Path:
        return self.evaluation(variant, seed) / "eval_info.json"

    def data_efficiency(self, demos: int) -> RunLayout:
        """The baseline trained on the first ``demos`` demos per task, as a layout of its own."""
        return RunLayout(self.root / "data_efficiency" / demos_dir(demos))
