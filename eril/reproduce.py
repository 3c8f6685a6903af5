"""``eril reproduce``: the whole paper from nothing, into one report directory.

collect -> filter -> predictors (filtered, unfiltered, with policy features) -> behaviour
cloning (the pretrained baseline, several training seeds) -> energy-regularised fine-tuning
(the main comparisons per training seed; the lambda sweep and ablations on seed 0) ->
data efficiency (the baseline on the first 10 / 25 / 50 / 100 demos) -> evaluation -> the
paper's tables with 95 % intervals, paired comparisons, plots.

Every stage writes into ``OUT`` (paths from :mod:`eril.layout`) and skips what is already
there, so an interrupted run continues where it stopped when the same command is given again.

Evaluation protocol, and why these settings
-------------------------------------------
Paired: every variant is evaluated on the same scenes. Training seed ``s`` of every variant is
evaluated with ``repeat = s`` (scene seeds ``seed + 1000 s``), so seed s of the baseline, of
lambda = 0 and of each fine-tuned variant meet the same scenes, and different training seeds
meet different scenes (more distinct scenes per task for the same number of rollouts). The
lambda sweep and the ablations (one training seed, fewer episodes) use the first episodes of
seed 0's scenes, so they are paired with seed 0 of the main variants.

The baseline is selected, as a user would deploy one: behaviour-cloning seed 0 of the default
settings (``select_candidates`` = 1 seed) and of each of ``candidate_settings`` (the
object-frame policy's held frames; its clear frames with recovery rows; both, with held frames
that turn the held body and an annealed frame competition), 4 candidates per task, each rolled
out on ``select_episodes`` = 20 validation scenes (seeds no evaluation uses), the best kept
(``selection/<task>.json``). They are trained and validated in order until one solves every
validation scene (:func:`select_baseline`: the same choice, at 0.81x the behaviour cloning of
the seed-3 run); each trains to the end (choosing at epoch 100 measured -2.5 points, README
"Choosing early, and seed 1"; a cosine schedule over 200 epochs, -25.8 points, README "Faster
schedules, measured"). Training seeds of one configuration differ by up to 80 points on a
task (full run, seed 1: light_bulb_in 3 / 82 / 9 %); measured on 100 scenes per task, best of 3
by 20 rollouts 88.0 % [86.0, 89.7] against seed 0's 81.8 %, paired +6.2 points [+4.4, +7.9], at
720 rollouts' cost (about 4 min). Every variant's seed s is fine-tuned from the selected
baseline with fine-tuning seed s, so the fine-tuned variants' intervals hold fine-tuning noise
and the comparison is against the policy one would actually regularise (the paper fine-tunes one
pretrained RVT-2).

The constrained formulation's budget is selected the same way (:mod:`eril.finetune.budget`):
budgets 0.5, 0.2, 0.05 tried loosest first, each fine-tuned policy rolled out on the same 20
validation scenes, the first within 5 points of the baseline's validation success kept, else
the baseline itself. Measured at seed 0 (11 tasks): 0.5 kept on put_item_in_drawer, 0.2 on
open_drawer, 0.05 on close_jar, light_bulb_in and stack_cups; no budget kept success on the
other 6 (push_buttons, reach_and_drag, place_wine: 0-10 % even at 0.05), whose constrained
policy is therefore the baseline. The rollouts cost 20 episodes per budget tried.

The main comparisons (baseline, lambda = 0, the main lambda with each fine-tuning
formulation) have ``train_seeds`` = 3 seeds x ``eval_episodes`` = 34 episodes = 102 episodes
per task and variant. The 95 % half-width of the 12-task average success from evaluation
noise alone is 1.96 sqrt(sum_t p_t (1 - p_t) / n) / 12: at n = 102 it is 1.6 points when
every task succeeds 90 % of the time (the baseline issue's target) and 2.8 points at 50 %;
training-seed noise adds to it (the hierarchical bootstrap of :mod:`eril.evaluate.stats`
includes it).

Measured throughput (2 workers on this 2-core machine, shared with other jobs, load 2-4; a
behaviour-cloned state-MLP baseline trained on /work/data/d50, 10 episodes x 12 tasks): 120
episodes in 86.6 s = 83 episodes/min. Per worker a successful episode took 0.17-0.7 s (0.35 s
typical), a failed one 1.0-2.5 s (it runs to 25 key actions or to an invalid action), so the
rate depends on the policy: 30 % success gives ~85 episodes/min, 90 % success (the new
baseline's target) ~240/min. The quick run's evaluation stage with the object-frame baseline
(20 demos, 46 % success) measured 143 episodes/min (360 episodes in 151 s, machine loaded).

Full run, as set here: main variants (baseline, lambda = 0, lambda = 10) 3 seeds x 34 x 12 =
3,672 episodes, the 3 other formulations 34 x 12 = 1,224, the sweep (5, 50, 200) and 2 ablations
x 20 x 12 = 1,200, data efficiency (10, 25, 50 demos; 100 is candidate seed 0) 4 x 20 x 12 =
960, selection 4 candidates x 20 x 12 = 960 (during training). Fine-tuned policies that kept the
pretrained weights reuse the baseline's episodes. The two candidates added on 2026-12-17/18 (clear
frames with recovery rows; "all") cost 87 CPU-minutes of behaviour cloning on 7 of the 12 tasks
of the seed-2 data (stack_blocks 14 + 24 min); seed 1, left out on 2026-12-18, cost 28. Behaviour
cloning of the 4 candidates, from the seed-2 runs' per-epoch records: seed 0 27.5, held frames
32.4, clear frames with recovery rows about 43, "all" about 69 CPU-minutes over the 12 tasks
(172 in all, against 83 for the seed-2 run's 3): about 45 min more on 2 workers than that run's
training stage (111 min), not yet measured in a whole run.

Measured on 2026-12-17, full run at seed 0 (2 cores, object-frame baseline):
- Collection, 100 demos x 12 tasks with 2 counterfactuals per key action: 43.5 min, with a
  one-process experiment beside it for about half of that (4 counterfactuals, earlier: about
  50 min).
- Training, per task on one worker, uncontended (put_item_in_drawer, 12 RLBench keyframes; file
  times): predictors 1.1 min each, behaviour cloning 3 min per candidate (stack_blocks 7.7 min),
  selection 0.75 min, the internal-features predictor 1.2 min, a fine-tuning 1-1.6 min (it runs
  until 20 epochs bring no better validation L_total: 100-160 epochs here; constrained on
  stack_blocks 4.7 min), 13 fine-tunings 16 min: 26 min for the task, about 2.2 min per
  keyframe, i.e. about 87 min for the 79 keyframes of the 12 tasks on 2 workers. Fine-tuning
  is 60 % of training.
- The finished run (6 invocations, the restarts' lost work included): collection 43.5 min,
  training 121 min, evaluation 48 min (5,616 episodes, 117 episodes/min, partly beside another
  job): 3.55 h. Fine-tuning is now capped at 60 epochs (about half its cost, see ``finetune``
  below); with it the estimate is collection 40 + training 65 + evaluation 45 min, still over 2 h.
- So the protocol above needed about 3 h (collection 40 + training 90 + evaluation 30-40 min):
  over the 2-hour budget. Cutting to it needs fine-tuning at about half its cost (fewer epochs
  or fewer fine-tuned variants) as well as the cuts already made (2 counterfactuals, 2
  selection candidates, the predictor's 3x shorter schedule, formulations on one seed).
  ``--set`` overrides any of these settings for one run (``--set 'lambdas=[0.0, 10.0]' --set
  'data_efficiency=[100]'`` drops the sweep and the data-efficiency curve).

Measured on 2026-12-18, full run at seed 3 with the 4 candidates and the faster object-frame
training (1.1-1.65x per step): collection 34.5 min (beside another job), training about
2 h of work (108 min recorded, about 31 min of a killed invocation's behaviour cloning not
counted), evaluation 32.6 min (7,056 episodes, 216 per minute, a 93 % baseline fails few
episodes): about 3 h. Still over the 2-hour budget. Its CPU time: behaviour cloning of the
candidates 162 CPU-minutes (131 with selection in order), the data-efficiency points 21,
predictors, fine-tunings and validation rollouts about 50; collection about 2 x 24 and
evaluation 2 x 33. About 320 CPU-minutes, i.e. at least 2.6 h on 2 cores: the 2-hour budget
needs about 75 CPU-minutes less, more than the sweep, the ablations and the data-efficiency
curve cost together (about 60 with their evaluations), so it means a cheaper baseline. The two cheaper schedules
measured for that (README "Faster schedules, measured") lost 5-26 points.

Quick run: 6 of the 12 tasks (``QUICK_TASKS``), 20 demos each with 1 counterfactual per key
action, 1 training seed, 4 episodes per task per main variant, 2 for the ablations, the
data-efficiency points 10 and 20 demos at 2 episodes, the constrained budget chosen from 0.5
and 0.1 on 4 validation scenes. Measured on 2 idle cores (2026-12-17): 6 min 38 s wall
(collection 89 s, training 202 s, evaluation 95 s), 0.68 GB peak memory. All 12 tasks at 12
demos took 13 min (collection 179 s, training 404 s, evaluation 190 s) and left half of them at
0 % success. Its figures are a smoke test, and the report says so.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from eril import layout
from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.filtering import filter_dataset
from eril.data.schema import read_info, write_bytes_atomic
from eril.errors import ErilError, ResumeError
from eril.finetune.finetune import FinetuneConfig
from eril.finetune.run import finetune_task
from eril.layout import RunLayout
from eril.parallel import die_with_parent
from eril.policy.checkpoint import install_checkpoint, load_policy
from eril.policy.data import attach_clouds, policy_batch
from eril.policy.factory import config_class, make_config
from eril.policy.multitask import train_multitask_policies
from eril.policy.run import train_task_policy
from eril.policy.train import BCConfig
from eril.predictor.run import train_task_predictor
from eril.predictor.train import PredictorConfig, task_rows
from eril.resume import file_digest, frame_fingerprint
from eril.tasks.registry import TASK_NAMES, task_class

# The quick run's tasks: 6 of the 12, 31 of their 79 RLBench keyframes (training and collection
# cost grow with keyframes), the long-horizon put_item_in_drawer among them. All 12 tasks at 12
# demos took 13 min on 2 idle cores (collection 3 min, training 6.7, evaluation 3.2) and left
# half of them at 0 % success: a smoke test that exercises nothing. ``--tasks all`` runs the
# quick schedule on every task.
QUICK_TASKS = (
    "open_drawer",
    "push_buttons",
    "put_item_in_drawer",
    "reach_and_drag",
    "sweep_to_dustpan_of_size",
    "turn_tap",
)


def _has_field(cls, name: str) -> bool:
    return any(f.name == name for f in fields(cls))


@dataclass
class ReproduceConfig:
    out: str = "runs/reproduce"
    quick: bool = False
    tasks: list[str] = field(default_factory=lambda: list(TASK_NAMES))
    demos: int = 100  # per task, as the paper
    # Main comparisons: episodes per task and training seed (x train_seeds = 102 per task).
    eval_episodes: int = 34
    train_seeds: int = 3  # baseline, lambda = 0, main lambda and every formulation: seeds 0..S-1
    side_episodes: int = 20  # lambda sweep and ablations (training seed 0 only)
    # 0 = fine-tuning without the energy term: the control that separates the energy term's
    # effect from that of fine-tuning itself.
    lambdas: list[float] = field(default_factory=lambda: [0.0, 5.0, 10.0, 50.0, 200.0])
    main_lambda: float = 10.0
    formulations: list[str] = field(default_factory=lambda: list(layout.FORMULATIONS))
    # Training seeds of the formulations other than the paper's fixed one (seeds 0..N-1, paired
    # with the same seeds of the baseline and lambda = 0): 1 keeps the full run in its budget.
    formulation_seeds: int = 1
    policy: str | None = None  # registered policy name; None = BCConfig's default
    counterfactuals: int = 2  # perturbed executions per demo key action (if collection has them)
    data_efficiency: list[int] = field(default_factory=lambda: [10, 25, 50, 100])  # demos per task
    data_efficiency_episodes: int = 20
    # The baseline is the best of the train_seeds behaviour-cloning seeds per task, by success on
    # this many validation scenes per candidate (eril.policy.selection; scenes no evaluation
    # uses); every variant's seed s is then fine-tuned from it with fine-tuning seed s. 0 (or a
    # single training seed, or a multi-task policy): no selection, seed s of every variant is
    # fine-tuned from behaviour-cloning seed s.
    select_episodes: int = 20
    # How many behaviour-cloning seeds of the default settings are candidates (seeds 0..N-1; at
    # most train_seeds). 1: with the candidate_settings below, seed 1 was never chosen (the seed-2
    # run's 12 tasks re-selected from all five, 2026-12-18: its validation success was below the
    # chosen one's on every task, so leaving it out changes no choice there) and costs about 28
    # CPU minutes of behaviour cloning (stack_blocks 4 min).
    select_candidates: int = 1
    # Further candidates: behaviour-cloning seed 0 of the policy with these settings (skipped for a
    # policy that lacks them). Held frames (eril.policy.object_frame) place a carried object by
    # where it sits in the hand; measured at seed 0 (34 paired scenes), they take
    # place_wine_at_rack_location 50 -> 79 %, place_shape_in_shape_sorter 18 -> 50 % and
    # light_bulb_in 71 -> 91 %, but stack_cups 74 -> 32 % and close_jar 68 -> 50 %: a choice per
    # task, which the validation rollouts make. Clear frames with recovery rows (a symmetric
    # body's grasp yaw turned off the other bodies; behaviour cloning also imitates the expert's
    # next key action from the states the counterfactual executions reached, which the collection
    # then stores at no extra simulation): close_jar 69.6 -> 89.2 %, paired +19.6 points
    # [+8.8, +30.4], stack_cups 63.7 -> 94.1 %, +30.4 [+19.6, +40.2], on 102 scenes each
    # (seed 0 of the seed-0 run's demos); clear frames alone: close_jar 47 %, stack_cups 38 %.
    # All of it: clear frames, held frames that also turn the held body, the frame competition
    # annealed, recovery rows (eril.policy.object_frame: held_rotation, anneal_from):
    # place_shape_in_shape_sorter 45.1 -> 83.3 %, paired +38.2 points [+26.5, +49.0] against held
    # frames with recovery rows (102 scenes, the same demos; without clear frames 74.5 %); but
    # close_jar 82.4 % against clear frames with recovery rows' 89.2, -6.9 [-16.7, +2.9].
    candidate_settings: list[dict] = field(
        default_factory=lambda: [
            {"held_frames": True},
            {"clear_frames": True, "recovery": True},
            {"clear_frames": True, "held_frames": True, "held_rotation": True, "anneal_from": 1e4, "recovery": True},
        ]
    )
    # The constrained formulation's budget per task, success-constrained (eril.finetune.budget):
    # loosest first, the first whose fine-tuned policy solves at least the baseline's validation
    # success minus budget_tolerance of select_episodes validation scenes; none: the baseline is
    # kept. Empty (or select_episodes = 0): finetune.budget on every task.
    budgets: list[float] = field(default_factory=lambda: [0.5, 0.2, 0.05])
    budget_tolerance: float = 0.05
    workers: int = 2
    seed: int = 0
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    # Patience 20 (the command's default is 40) and at most 60 epochs (300): measured over the 88
    # fine-tunings of the seed-0 full run (internal-features ones aside), which ran 90 epochs on
    # average (median best epoch 41), 60 epochs keep 84 % of their validation L_total improvement
    # (80: 89 %, 40: 79 %) at 53 % of their cost. Fine-tuning was 60 % of the training stage.
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(patience=20, max_epochs=60))

    def __post_init__(self) -> None:
        names = (
            "demos",
            "eval_episodes",
            "train_seeds",
            "side_episodes",
            "workers",
            "formulation_seeds",
            "select_candidates",
        )
        for name in names:
            if getattr(self, name) < 1:
                raise ErilError(f"reproduce: {name} must be at least 1, got {getattr(self, name)}")
        if self.select_episodes < 0:
            raise ErilError(f"reproduce: select_episodes must be 0 (no selection) or more, got {self.select_episodes}")
        if self.budgets:
            from eril.finetune.budget import check_budgets

            check_budgets(self.budgets, self.budget_tolerance, max(self.select_episodes, 1))
        if not all(isinstance(st, dict) for st in self.candidate_settings):
            raise ErilError(
                "reproduce: candidate_settings must be a list of policy settings (objects), "
                f"got {self.candidate_settings!r}"
            )
        unknown = [f for f in self.formulations if f not in layout.FORMULATIONS]
        if unknown:
            raise ErilError(f"reproduce: unknown formulations {unknown}; known: {list(layout.FORMULATIONS)}")

    @staticmethod
    def quick_config(
        out: str = "runs/reproduce-quick", workers: int = 2, seed: int = 0, policy: str | None = None
    ) -> ReproduceConfig:
        """Small enough for 10 minutes on 2 cores: every stage runs, on less data (a smoke test)."""
        return ReproduceConfig(
            out=out,
            quick=True,
            tasks=list(QUICK_TASKS),
            demos=20,
            eval_episodes=4,
            train_seeds=1,
            side_episodes=2,
            lambdas=[0.0, 10.0],
            policy=policy,
            counterfactuals=1,
            data_efficiency=[10, 20],
            data_efficiency_episodes=2,
            # No baseline selection at one training seed; the constrained budget's validation
            # rollouts: 4 scenes per budget, two budgets.
            select_episodes=4,
            budgets=[0.5, 0.1],
            workers=workers,
            seed=seed,
            predictor=PredictorConfig(max_epochs=400, patience=100),
            # A policy trained on a time budget (the visual one) gets 3 minutes here.
            bc=BCConfig(max_epochs=300, patience=60, max_minutes=_quick_minutes(policy)),
            finetune=FinetuneConfig(max_epochs=40, patience=15),
        )

    def with_overrides(self, assignments: list[str]) -> ReproduceConfig:
        """A copy with ``NAME=VALUE`` settings (VALUE is JSON: ``eval_episodes=50``, ``lambdas=[0, 10]``,
        ``formulations=["fixed"]``); numbers, strings and lists of them, at the top level or in the
        stages' settings as ``predictor.NAME``, ``bc.NAME``, ``finetune.NAME`` (``finetune.max_epochs=300``)."""
        sections = ("predictor", "bc", "finetune")
        changes: dict = {}
        nested: dict[str, dict] = {name: {} for name in sections}
        top = {f.name for f in fields(self) if f.name not in sections}
        for assignment in assignments:
            name, sep, text = assignment.partition("=")
            name = name.strip()
            section, dot, inner = name.partition(".")
            owner = getattr(self, section) if dot and section in sections else self
            settable = {f.name for f in fields(owner)} if owner is not self else top
            key = inner if owner is not self else name
            if not sep or key not in settable:
                choices = sorted(top) + [f"{sec}.NAME" for sec in sections]
                raise ErilError(f"--set {assignment!r}: expected NAME=VALUE with NAME one of {choices}")
            value = _checked_value(name, text, getattr(owner, key))
            (changes if owner is self else nested[section])[key] = value
        for section, values in nested.items():
            if values:
                changes[section] = replace(getattr(self, section), **values)
        return replace(self, **changes) if changes else self

    def bc_config(self, train_seed: int) -> BCConfig:
        """BCConfig of training seed ``train_seed`` (0..train_seeds-1), with the chosen policy."""
        bc = replace(self.bc, seed=self.seed + train_seed)
        if self.policy is not None:
            if not _has_field(BCConfig, "policy"):
                raise ErilError("this eril's behaviour cloning has one built-in policy: leave out --policy")
            bc = replace(bc, policy=self.policy)
        return bc


def _checked_value(name: str, text: str, current):
    """``text`` read as JSON (a bare string stays a string) and checked against ``current``'s type."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text  # a bare string: --set out=runs/x
    if (
        isinstance(current, bool) != isinstance(value, bool)
        or (isinstance(current, (int, float)) and not isinstance(value, (int, float)))
        or (isinstance(current, list) and not isinstance(value, list))
    ):
        raise ErilError(f"--set {name}: {value!r} is not a {type(current).__name__} like {current!r}")
    if isinstance(current, int) and not isinstance(current, bool) and isinstance(value, float):
        if not value.is_integer():
            raise ErilError(f"--set {name}: {value!r} must be an integer")
        value = int(value)
    return value


def _quick_minutes(policy: str | None) -> float | None:
    from eril.policy.factory import DEFAULT_POLICY

    return 3.0 if config_class(policy or DEFAULT_POLICY).bc_defaults.get("max_minutes") else None


@dataclass(frozen=True)
class Variant:
    """One fine-tuned policy family: ``name`` (eril.layout), how it is fine-tuned, which seeds."""

    name: str
    lam: float
    predictor: str  # predictor kind: filtered | unfiltered | internal
    formulation: str
    seeds: tuple[int, ...]  # training seeds (indices 0..S-1)
    episodes: int  # evaluation episodes per task and seed
    role: str  # main | sweep | ablation


def variants(config: ReproduceConfig) -> dict[str, Variant]:
    """Every policy variant to build and evaluate, baseline included: name -> Variant."""
    main_seeds = tuple(range(config.train_seeds))
    out = {layout.BASELINE: Variant(layout.BASELINE, 0.0, "", "", main_seeds, config.eval_episodes, "main")}

    def add(v: Variant) -> None:
        out.setdefault(v.name, v)

    add(Variant(layout.lambda_variant(0.0), 0.0, "filtered", layout.FIXED, main_seeds, config.eval_episodes, "main"))
    for formulation in config.formulations:
        name = layout.formulation_variant(config.main_lambda, formulation)
        seeds = main_seeds if formulation == layout.FIXED else main_seeds[: config.formulation_seeds]
        add(Variant(name, config.main_lambda, "filtered", formulation, seeds, config.eval_episodes, "main"))
    for lam in config.lambdas:
        add(Variant(layout.lambda_variant(lam), lam, "filtered", layout.FIXED, (0,), config.side_episodes, "sweep"))
    lam = config.main_lambda
    add(
        Variant(layout.unfiltered_variant(lam), lam, "unfiltered", layout.FIXED, (0,), config.side_episodes, "ablation")
    )
    add(Variant(layout.internal_variant(lam), lam, "internal", layout.FIXED, (0,), config.side_episodes, "ablation"))
    return out


def formulations_available() -> bool:
    """Whether FinetuneConfig has the ``formulation`` field (other formulations than the paper's)."""
    return _has_field(FinetuneConfig, "formulation")


def finetune_config(config: ReproduceConfig, variant: Variant, train_seed: int) -> FinetuneConfig | None:
    """The FinetuneConfig of one variant and training seed; None for a formulation this eril lacks."""
    fconf = replace(config.finetune, lam=variant.lam, seed=config.seed + train_seed)
    if formulations_available():
        return replace(fconf, formulation=variant.formulation)
    return fconf if variant.formulation == layout.FIXED else None


def selects_baseline(config: ReproduceConfig) -> bool:
    """Whether the baseline is selected from several behaviour-cloning candidates (``select_episodes``)."""
    multitask = config_class(config.bc_config(0).policy).multitask
    return (
        config.select_episodes > 0 and config.train_seeds > 1 and len(baseline_candidates(config)) > 1 and not multitask
    )


def candidate_seeds(config: ReproduceConfig) -> int:
    """How many behaviour-cloning seeds of the default settings are candidates for the baseline."""
    return min(config.select_candidates, config.train_seeds)


# Settings of a baseline candidate that are behaviour cloning's (BCConfig), not the policy's.
BC_CANDIDATE_SETTINGS = {"recovery"}


def baseline_candidates(config: ReproduceConfig) -> list[tuple[int, dict]]:
    """(training seed, settings) of each baseline candidate, candidate i in
    ``baseline_candidate/seed_<i>``: the default settings' seeds, then ``candidate_settings``
    at seed 0 where the policy (or behaviour cloning: BC_CANDIDATE_SETTINGS) has those settings."""
    known = set(config_class(config.bc_config(0).policy).__dataclass_fields__) | BC_CANDIDATE_SETTINGS
    # Recovery rows come with the counterfactual executions: without those, no such candidate.
    extra = [
        (0, dict(st))
        for st in config.candidate_settings
        if st and set(st) <= known and (config.counterfactuals or not st.get("recovery"))
    ]
    return [(s, {}) for s in range(candidate_seeds(config))] + extra


def candidate_bc_config(config: ReproduceConfig, candidate: int) -> BCConfig:
    """BCConfig of baseline candidate ``candidate`` (see :func:`baseline_candidates`)."""
    seed, settings = baseline_candidates(config)[candidate]
    bc = config.bc_config(seed)
    if not settings:
        return bc
    policy = {k: v for k, v in settings.items() if k not in BC_CANDIDATE_SETTINGS}
    training = {k: v for k, v in settings.items() if k in BC_CANDIDATE_SETTINGS}
    return replace(bc, **training, policy_settings={**bc.policy_settings, **policy})


def needs_recovery(config: ReproduceConfig) -> bool:
    """Whether a baseline candidate imitates recovery rows (the collection then stores them)."""
    return selects_baseline(config) and any(
        bc.recovery for bc in (candidate_bc_config(config, i) for i in range(len(baseline_candidates(config))))
    )


def candidate_label(config: ReproduceConfig, candidate: int) -> str:
    """ "seed 1" or "seed 0, held_frames" (a candidate's name in the report)."""
    seed, settings = baseline_candidates(config)[candidate]
    return ", ".join([f"seed {seed}", *(k if v is True else f"{k}={v}" for k, v in settings.items())])


def validate_in_order(n: int, validate: Callable[[int], float]) -> list[float]:
    """Validation success of candidates 0, 1, ... up to the first that solves every scene (1.0)."""
    success: list[float] = []
    for s in range(n):
        success.append(validate(s))
        if success[-1] >= 1.0:
            break
    return success


def best_candidate(success: list[float]) -> int:
    """The candidate with the highest validation success; ties go to the earlier one."""
    return max(range(len(success)), key=lambda s: (success[s], -s))


def select_baseline(
    config: ReproduceConfig, run: RunLayout, task: str, train_candidate: Callable[[int], None] | None = None
) -> int:
    """Copy the candidate that solves most validation scenes to ``baseline`` under every seed.

    Candidates (:func:`baseline_candidates`) are validated in order, each trained first by
    ``train_candidate(i)`` where given, and the search stops at the first that solves every
    validation scene: ties go to the earlier candidate, so no later one could be chosen, and the
    choice is the one that validating all of them would make (the seed-3 run's 12 tasks: 4 stop
    after seed 0 and reach_and_drag after held frames, 31 of 162 CPU minutes of behaviour
    cloning left out). Validation scenes: :data:`eril.policy.selection.VALIDATION_SEED_OFFSET`
    (never an evaluation's or a demo's). Deterministic (rollouts are), so a rerun after a kill
    chooses the same one; ``selection/<task>.json`` records it (None for the candidates never
    trained) and is reused per candidate whose weights it names. Returns the chosen candidate.
    """
    from eril.evaluate.rollout import checkpoint_digest
    from eril.policy.selection import validation_success

    n = len(baseline_candidates(config))
    record_path = run.selection(task)
    old = json.loads(record_path.read_text()) if record_path.exists() else {}
    same_scenes = old.get("episodes") == config.select_episodes
    known = old.get("candidate_sha256") or []
    digests: list[str] = []

    def validate(s: int) -> float:
        if train_candidate is not None:
            train_candidate(s)
        digests.append(checkpoint_digest(run.policy(layout.CANDIDATE, s, task)))
        if same_scenes and s < len(known) and known[s] == digests[s] and old["validation_success"][s] is not None:
            return float(old["validation_success"][s])
        policy, _ = load_policy(run.policy(layout.CANDIDATE, s, task))
        return validation_success(policy, task, config.select_episodes, seed=config.seed)

    success = validate_in_order(n, validate)
    chosen = best_candidate(success)
    untrained = [None] * (n - len(success))
    record = {
        "task": task,
        "episodes": config.select_episodes,
        "validation_success": success + untrained,
        "chosen_seed": chosen,  # the chosen candidate's index (a seed when every candidate is one)
        "candidates": [candidate_label(config, c) for c in range(n)],
        "candidate_sha256": digests + untrained,
        "rule": "candidates in order, stopping at the first that solves every validation scene",
    }
    if record != old:
        write_bytes_atomic(json.dumps(record, indent=2).encode(), record_path)
    for s in range(config.train_seeds):
        install_checkpoint(run.policy(layout.CANDIDATE, chosen, task), run.policy(layout.BASELINE, s, task))
    return chosen


def selects_budget(config: ReproduceConfig) -> bool:
    """Whether the constrained formulation's budget is chosen per task by validation rollouts."""
    return bool(config.budgets) and config.select_episodes > 0


def select_constrained_budget(
    config: ReproduceConfig, run: RunLayout, frame, task: str, variant: Variant, seed: int, fconf: FinetuneConfig
) -> dict:
    """The constrained variant of ``task`` and training seed ``seed``, its budget chosen by validation
    success against the baseline's on the same scenes (its selection record's, where there is one)."""
    from eril.finetune.budget import select_budget

    baseline_success = None
    if selects_baseline(config) and run.selection(task).exists():
        record = json.loads(run.selection(task).read_text())
        if record.get("episodes") == config.select_episodes:
            baseline_success = float(record["validation_success"][int(record["chosen_seed"])])
    return select_budget(
        frame,
        task,
        run.policy(layout.BASELINE, seed, task),
        run.predictor(variant.predictor, task),
        run.policy(variant.name, seed, task),
        run.budget_candidates(variant.name, seed, task),
        fconf,
        config.budgets,
        config.select_episodes,
        tolerance=config.budget_tolerance,
        pretrained_success=baseline_success,
        seed=config.seed,
        dataset=run.dataset,
    )


def data_efficiency_points(config: ReproduceConfig) -> list[int]:
    """Demos per task of the data-efficiency plot that this run's dataset can serve."""
    return sorted({n for n in config.data_efficiency if 0 < n <= config.demos})


def train_task(job: tuple[ReproduceConfig, str]) -> str:
    """Every model of one task: predictors, the baseline policies, the fine-tuned variants."""
    try:
        return _train_task(*job)
    except ResumeError as e:
        # A checkpoint of this run made by other settings or another eril (a resume key changed):
        # reproduce has no --overwrite; moving that one checkpoint away retrains just it.
        raise ResumeError(
            f"{e.reason}. Move that checkpoint's directory out of the run (or delete it) and run the same "
            "command again: only it is retrained, the run keeps everything else",
            e.reason,
        ) from None


def _train_task(config: ReproduceConfig, task: str) -> str:
    import torch

    torch.set_num_threads(1)
    run = RunLayout(config.out)
    info = read_info(run.dataset)
    frame = load_key_actions(run.dataset, [task])
    rows = task_rows(frame, task)
    # 1. predictors on filtered and unfiltered data
    for kind, filtered in (("filtered", True), ("unfiltered", False)):
        pconf = replace(config.predictor, filtered=filtered, seed=config.seed)
        train_task_predictor(rows, [task], run.predictor(kind, task), pconf, f"{task} ({kind})")
    # 2. the pretrained baselines: behaviour cloning, one per training seed (a multi-task policy's
    # are trained before the per-task jobs, by train_multitask_baselines)
    # (selected: the seeds are candidates, and the best by validation rollouts is the baseline)
    multitask = config_class(config.bc_config(0).policy).multitask
    selected = selects_baseline(config)
    trained_as = layout.CANDIDATE if selected else layout.BASELINE

    def train_seed(s: int) -> None:
        bc = candidate_bc_config(config, s) if selected else config.bc_config(s)
        train_task_policy(frame, info["tasks"][task], task, run.policy(trained_as, s, task), bc, dataset=run.dataset)

    if selected:
        select_baseline(config, run, task, train_seed)  # trains the candidates it validates
    elif not multitask:
        for s in range(config.train_seeds):
            train_seed(s)
    # 3. the internal-features predictor: inputs extended with baseline seed 0's hidden features
    internal = _train_internal_predictor(config, run, rows, task)
    # 4. fine-tuned variants
    for variant in variants(config).values():
        if variant.name == layout.BASELINE or (variant.predictor == "internal" and not internal):
            continue
        for s in variant.seeds:
            fconf = finetune_config(config, variant, s)
            if fconf is None:
                continue
            if fconf.formulation == layout.CONSTRAINED and selects_budget(config):
                select_constrained_budget(config, run, frame, task, variant, s, fconf)
                continue
            finetune_task(
                frame,
                task,
                run.policy(layout.BASELINE, s, task),
                run.predictor(variant.predictor, task),
                run.policy(variant.name, s, task),
                fconf,
                dataset=run.dataset,
            )
    # 5. data efficiency: the baseline (seed 0) on the first n demos of the task
    for n in data_efficiency_points(config):
        if n < config.demos and not multitask:
            subset = frame[frame["episode"] < n]
            directory = run.data_efficiency(n).policy(layout.BASELINE, 0, task)
            train_task_policy(subset, info["tasks"][task], task, directory, config.bc_config(0), dataset=run.dataset)
    return task


def train_multitask_baselines(config: ReproduceConfig, run: RunLayout, log=print) -> None:
    """The baselines of a multi-task policy: one model on all tasks per training seed, and per
    data-efficiency point, each using all the run's workers as torch threads."""
    frame = load_key_actions(run.dataset, config.tasks)
    info = read_info(run.dataset)
    for s in range(config.train_seeds):
        log(f"      multi-task behaviour cloning, training seed {s}")
        bc = replace(config.bc_config(s), threads=config.workers)
        train_multitask_policies(frame, info, config.tasks, run.policies(layout.BASELINE, s), bc, dataset=run.dataset)
    for n in data_efficiency_points(config):
        if n < config.demos:
            log(f"      multi-task behaviour cloning on {n} demos per task")
            bc = replace(config.bc_config(0), threads=config.workers)
            where = run.data_efficiency(n).policies(layout.BASELINE, 0)
            subset = frame[frame["episode"] < n]
            train_multitask_policies(subset, info, config.tasks, where, bc, dataset=run.dataset)


def _train_internal_predictor(config: ReproduceConfig, run: RunLayout, rows, task: str) -> bool:
    """Train the predictor that also sees the policy's features; False if the policy has none."""
    import torch

    baseline = run.policy(layout.BASELINE, 0, task)
    policy, _ = load_policy(baseline)
    with torch.no_grad():
        batch = policy_batch(attach_clouds(rows, run.dataset, policy.config), policy.config)
        features = getattr(policy(batch), "features", None)
    if features is None:
        return False
    pconf = replace(config.predictor, filtered=True, seed=config.seed)
    with_features = rows.assign(**{"policy.features": list(features.numpy())})
    # The rows are identified by the dataset's rows and the policy's weights, not by the features'
    # values: an equivalent rewrite of the policy's forward pass changes their last bits, and a
    # resumed run must not refuse (or retrain) the predictor and its fine-tunings for that.
    data_key = f"{frame_fingerprint(rows)}+policy:{file_digest(baseline / 'model.safetensors')}"
    train_task_predictor(
        with_features, [task], run.predictor("internal", task), pconf, f"{task} (policy features)", data_key=data_key
    )
    return True


def evaluation_plan(config: ReproduceConfig) -> list[tuple[str, RunLayout, int, int]]:
    """(variant, layout it lives in, training seed, episodes per task) of every evaluation."""
    run = RunLayout(config.out)
    plan = []
    for variant in variants(config).values():
        for s in variant.seeds:
            plan.append((variant.name, run, s, variant.episodes))
    for n in data_efficiency_points(config):
        if n < config.demos:
            plan.append((layout.BASELINE, run.data_efficiency(n), 0, config.data_efficiency_episodes))
        elif selects_baseline(config):
            # The curve's point at every demo is behaviour-cloning seed 0 too, not the best of several.
            plan.append((layout.CANDIDATE, run, 0, config.data_efficiency_episodes))
    return plan


class StageClock:
    """Wall time per stage summed over every invocation of a run (a resumed run included), in
    ``OUT/timings.json``. ``add`` records a finished stage's seconds; ``lap`` records the time
    since the last record of a running stage (after each trained task, each evaluation), so a
    killed invocation loses at most the task it was working on."""

    def __init__(self, path: Path):
        self.path = path
        self._data = json.loads(path.read_text()) if path.exists() else {"totals": {}, "invocations": 0}
        self._data["invocations"] = int(self._data.get("invocations", 0)) + 1
        self._last = time.perf_counter()
        self._write()

    def add(self, stage: str, seconds: float) -> None:
        totals = self._data["totals"]
        totals[stage] = totals.get(stage, 0.0) + seconds
        self._last = time.perf_counter()
        self._write()

    def lap(self, stage: str) -> None:
        self.add(stage, time.perf_counter() - self._last)

    def totals(self) -> dict:
        return {**self._data["totals"], "invocations": self._data["invocations"]}

    def _write(self) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(self._data, indent=2))
        tmp.replace(self.path)


def reproduce(config: ReproduceConfig, log=print) -> Path:
    """Run (or resume) every stage; returns the report directory."""
    from eril.evaluate.rollout import evaluate
    from eril.report.paper import write_report

    run = RunLayout(config.out)
    run.root.mkdir(parents=True, exist_ok=True)
    run.config.write_text(json.dumps(asdict(config), indent=2))
    timings: dict[str, float] = {}
    clock = StageClock(run.root / "timings.json")

    t0 = time.perf_counter()
    log(f"[1/5] collecting {config.demos} demos x {len(config.tasks)} tasks -> {run.dataset}")
    collect_config = CollectConfig(
        tasks=config.tasks, demos=config.demos, out=str(run.dataset), workers=config.workers, seed=config.seed
    )
    if _has_field(CollectConfig, "counterfactuals"):
        collect_config = replace(collect_config, counterfactuals=config.counterfactuals)
    if needs_recovery(config):  # (no recovery candidate without counterfactual executions)
        collect_config = replace(collect_config, recovery=True)
    points = make_config(config.bc_config(0).policy, **config.bc.policy_settings).point_cloud_points
    if points:  # a visual policy: its camera clouds are collected with the demos
        collect_config = replace(collect_config, point_cloud=points)
    collect(collect_config, command=f"eril reproduce --out {run.root}")
    timings["collect_s"] = time.perf_counter() - t0
    clock.add("collect_s", timings["collect_s"])

    t0 = time.perf_counter()
    log("[2/5] HDBSCAN filtering")
    if not (run.dataset / "meta" / "filter.json").exists():
        filter_dataset(run.dataset)
    timings["filter_s"] = time.perf_counter() - t0
    clock.add("filter_s", timings["filter_s"])

    t0 = time.perf_counter()
    n_models = sum(len(v.seeds) for v in variants(config).values())
    log(f"[3/5] predictors, baselines and fine-tuning ({n_models} policies per task)")
    if not formulations_available() and any(f != layout.FIXED for f in config.formulations):
        log("      (this eril's fine-tuning has the paper's fixed formulation only: the others are skipped)")
    if config_class(config.bc_config(0).policy).multitask:
        train_multitask_baselines(config, run, log)
    # Longest tasks first (more key actions per demo: more rows to train on, longer selection
    # rollouts), so that two workers do not end with one of them alone on stack_blocks.
    jobs = [(config, task) for task in sorted(config.tasks, key=lambda t: -task_class(t).rlbench_keyframes)]
    if config.workers > 1:
        # Workers die with this process: a killed reproduce leaves no training running on.
        with mp.get_context("spawn").Pool(config.workers, initializer=die_with_parent) as pool:
            for task in pool.imap_unordered(train_task, jobs):
                log(f"      trained {task}")
                clock.lap("train_s")
    else:
        for job in jobs:
            log(f"      trained {train_task(job)}")
            clock.lap("train_s")
    timings["train_s"] = time.perf_counter() - t0
    clock.lap("train_s")

    t0 = time.perf_counter()
    plan = [p for p in evaluation_plan(config) if (p[1].policies(p[0], p[2]) / config.tasks[0]).exists()]
    log(f"[4/5] evaluating ({len(plan)} evaluations, paired on the same scenes)")
    episodes = reused = 0
    for i, (name, where, s, n) in enumerate(plan):
        log(f"      {i + 1}/{len(plan)} {where.policies(name, s).relative_to(run.root)}: {n} episodes per task")
        # A fine-tuning that kept the pretrained policy has the baseline's weights: its episodes on
        # the same scenes (same repeat) are copied from the evaluations before it, not rolled out.
        earlier = [w.evaluation(v, s2) for v, w, s2, _ in plan[:i] if s2 == s]
        info = evaluate(
            where.policies(name, s),
            config.tasks,
            episodes=n,
            seed=config.seed,
            workers=config.workers,
            out=where.evaluation(name, s),
            repeat=s,  # training seed s meets the scenes of repeat s, in every variant
            reuse_from=earlier,
        )
        episodes += n * len(config.tasks)
        reused += info["config"].get("reused_episodes", 0)
        clock.lap("evaluate_s")
    timings["evaluate_reused_episodes"] = float(reused)
    timings["evaluate_s"] = time.perf_counter() - t0
    timings["evaluate_episodes"] = float(episodes)
    clock.lap("evaluate_s")

    log("[5/5] report")
    report = write_report(config, run.root, {**timings, "all_invocations": clock.totals()})
    log(f"report in {report}")
    return report
