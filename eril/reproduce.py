"""``eril reproduce``: the whole paper from nothing, into one report directory.

collect -> filter -> predictors (filtered, unfiltered, with policy features) -> behaviour
cloning (the pretrained baseline) -> energy-regularised fine-tuning (lambda sweep, unfiltered
and internal-features ablations) -> evaluation (baseline and every fine-tuned variant, repeats
on fresh seeds) -> the paper's tables and plots.

Every stage writes into ``OUT`` and skips what is already there, so an interrupted run
continues where it stopped when the same command is given again.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_key_actions
from eril.data.filtering import filter_dataset
from eril.data.schema import read_info
from eril.finetune.finetune import FinetuneConfig
from eril.finetune.run import finetune_task
from eril.policy.checkpoint import load_policy
from eril.policy.data import policy_batch
from eril.policy.run import train_task_policy
from eril.policy.train import BCConfig
from eril.predictor.run import train_task_predictor
from eril.predictor.train import PredictorConfig, task_rows
from eril.tasks.registry import TASK_NAMES


@dataclass
class ReproduceConfig:
    out: str = "runs/reproduce"
    quick: bool = False
    tasks: list[str] = field(default_factory=lambda: list(TASK_NAMES))
    demos: int = 100  # per task, as the paper
    eval_episodes: int = 25  # per task, RLBench's protocol
    repeats: int = 3  # evaluation repeats of the main comparison (mean +- std)
    # 0 = fine-tuning without the energy term: the control that separates the energy term's
    # effect from that of fine-tuning itself.
    lambdas: list[float] = field(default_factory=lambda: [0.0, 5.0, 7.0, 10.0, 50.0, 200.0])
    main_lambda: float = 10.0
    workers: int = 2
    seed: int = 0
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)

    @staticmethod
    def quick_config(out: str = "runs/reproduce-quick", workers: int = 2, seed: int = 0) -> ReproduceConfig:
        """Small enough for 10 minutes on 2 cores: every stage runs, on less data."""
        return ReproduceConfig(
            out=out,
            quick=True,
            demos=20,
            eval_episodes=5,
            repeats=1,
            lambdas=[0.0, 5.0, 10.0],
            workers=workers,
            seed=seed,
            predictor=PredictorConfig(max_epochs=600, patience=150),
            bc=BCConfig(max_epochs=500, patience=100),
            finetune=FinetuneConfig(max_epochs=60, patience=20),
        )


def variants(config: ReproduceConfig) -> dict[str, dict]:
    """Policy variants to build and evaluate: name -> how."""
    out = {"baseline": {"kind": "baseline"}}
    for lam in config.lambdas:
        out[f"lambda_{lam:g}"] = {"kind": "finetune", "lam": lam, "predictor": "filtered"}
    out[f"lambda_{config.main_lambda:g}_unfiltered"] = {
        "kind": "finetune",
        "lam": config.main_lambda,
        "predictor": "unfiltered",
    }
    out[f"lambda_{config.main_lambda:g}_internal"] = {
        "kind": "finetune",
        "lam": config.main_lambda,
        "predictor": "internal",
    }
    return out


def train_task(job: tuple[ReproduceConfig, str]) -> str:
    """Every model of one task: predictors, the baseline policy, the fine-tuned variants."""
    import torch

    config, task = job
    torch.set_num_threads(1)
    root = Path(config.out)
    dataset = root / "dataset"
    info = read_info(dataset)
    frame = load_key_actions(dataset, [task])
    rows = task_rows(frame, task)
    predictors = root / "predictors"
    # 1. predictors on filtered and unfiltered data
    for variant, filtered in (("filtered", True), ("unfiltered", False)):
        pconf = replace(config.predictor, filtered=filtered, seed=config.seed)
        train_task_predictor(rows, [task], predictors / variant / task, pconf, f"{task} ({variant})")
    # 2. the pretrained baseline: behaviour cloning
    base = root / "policies" / "baseline" / task
    train_task_policy(frame, info["tasks"][task], task, base, replace(config.bc, seed=config.seed))
    # 3. the internal-features predictor: inputs extended with the baseline policy's hidden features
    policy, _ = load_policy(base)
    with torch.no_grad():
        features = policy(policy_batch(rows)).features.numpy()
    pconf = replace(config.predictor, filtered=True, seed=config.seed)
    with_features = rows.assign(**{"policy.features": list(features)})
    train_task_predictor(with_features, [task], predictors / "internal" / task, pconf, f"{task} (policy features)")
    # 4. fine-tuned variants
    for name, spec in variants(config).items():
        if spec["kind"] == "finetune":
            fconf = replace(config.finetune, lam=spec["lam"], seed=config.seed)
            target = root / "policies" / name / task
            finetune_task(frame, task, base, predictors / spec["predictor"] / task, target, fconf)
    return task


def reproduce(config: ReproduceConfig, log=print) -> Path:
    """Run (or resume) every stage; returns the report directory."""
    from eril.evaluate.rollout import evaluate
    from eril.report.paper import write_report

    root = Path(config.out)
    root.mkdir(parents=True, exist_ok=True)
    (root / "reproduce_config.json").write_text(json.dumps(asdict(config), indent=2))
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    log(f"[1/5] collecting {config.demos} demos x {len(config.tasks)} tasks -> {root / 'dataset'}")
    collect(
        CollectConfig(
            tasks=config.tasks, demos=config.demos, out=str(root / "dataset"), workers=config.workers, seed=config.seed
        ),
        command=f"eril reproduce --out {root}",
    )
    timings["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("[2/5] HDBSCAN filtering")
    if not (root / "dataset" / "meta" / "filter.json").exists():
        filter_dataset(root / "dataset")
    timings["filter_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log(f"[3/5] predictors, baseline policies, fine-tuning ({len(variants(config)) - 1} variants) per task")
    jobs = [(config, task) for task in config.tasks]
    if config.workers > 1:
        with mp.get_context("spawn").Pool(config.workers) as pool:
            for task in pool.imap_unordered(train_task, jobs):
                log(f"      trained {task}")
    else:
        for job in jobs:
            log(f"      trained {train_task(job)}")
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("[4/5] evaluating")
    for name in variants(config):
        repeats = config.repeats if name in ("baseline", f"lambda_{config.main_lambda:g}") else 1
        for r in range(repeats):
            log(f"      {name}, repeat {r + 1}/{repeats}")
            evaluate(
                root / "policies" / name,
                config.tasks,
                episodes=config.eval_episodes,
                seed=config.seed,
                workers=config.workers,
                out=root / "eval" / name / f"repeat_{r}",
                repeat=r,
            )
    timings["evaluate_s"] = time.perf_counter() - t0

    log("[5/5] report")
    report = write_report(config, root, variants(config), timings)
    log(f"report in {report}")
    return report
