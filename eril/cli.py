"""``eril <command>``: the command-line interface."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from eril.errors import ConfigError, ErilError


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.task is None:
        return _showcase(args)
    from eril.tasks.demo import DemoRunner
    from eril.tasks.media import record_demo_video

    runner = DemoRunner(args.task)
    variation = args.variation if args.variation is not None else args.seed % runner.task.num_variations
    if not 0 <= variation < runner.task.num_variations:
        raise ErilError(f"{args.task} has variations 0..{runner.task.num_variations - 1}, got {variation}")
    print(f"{args.task}, variation {variation}: {runner.task.describe(variation)} (seed {args.seed})")
    if args.video:
        record = record_demo_video(runner, variation, args.seed, args.video, camera=args.camera)
    else:
        record = runner.run(variation, args.seed)
    print(f"{'k':>2}  {'waypoint':<22} {'motion':<10} {'work [J]':>9} {'steps':>6} {'|dq| [rad]':>10} {'collided':>8}")
    for ka in record.key_actions:
        r = ka.result
        print(
            f"{ka.k:>2}  {ka.waypoint:<22} {r.motion:<10} {r.work:>9.2f} {r.n_steps:>6} "
            f"{r.joint_path_length:>10.3f} {str(r.collided):>8}"
        )
    status = "success" if record.success else f"FAILED ({record.failure})"
    print(
        f"{status} after {record.attempts} attempt(s); total work E = {record.work:.2f} J over "
        f"{len(record.key_actions)} key actions, {record.n_steps} physics steps, {record.wall_time:.2f} s wall"
    )
    if args.video:
        print(f"wrote {args.video}")
    return 0 if record.success else 1


def _cmd_tasks(args: argparse.Namespace) -> int:
    from eril.tasks import TASK_NAMES, task_class

    print(f"{'task':<30} {'variations':>10} {'RLBench keyframes':>18}  first variation")
    for name in TASK_NAMES:
        cls = task_class(name)
        print(f"{name:<30} {cls.num_variations:>10} {cls.rlbench_keyframes:>18.1f}  {cls().describe(0)}")
    return 0


def _cmd_sheet(args: argparse.Namespace) -> int:
    from eril.tasks.media import contact_sheet
    from eril.tasks.registry import parse_task_list

    records = contact_sheet(parse_task_list(args.tasks), args.out, seed=args.seed, camera=args.camera)
    for r in records:
        if r is not None:
            print(f"{r.task:<30} v{r.variation:<3} {'ok' if r.success else 'FAILED'}  {r.work:8.1f} J")
    print(f"wrote {args.out}")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from eril.data.collect import CollectConfig, collect
    from eril.tasks.registry import parse_task_list

    config = CollectConfig(
        tasks=parse_task_list(args.tasks),
        demos=args.demos,
        out=args.out,
        workers=args.workers,
        seed=args.seed,
        cameras=[c for c in args.cameras.split(",") if c] if args.cameras else [],
        point_cloud=args.point_cloud,
        shard_size=args.shard_size,
        counterfactuals=args.counterfactuals,
        recovery=args.recovery,
        recovery_steps=args.recovery_steps,
        measure_params=_measure_params(args.measure_params),
        backend=args.backend,
        address=args.address,
    )
    summary = collect(config, command=" ".join(["eril", *sys.argv[1:]]))
    print(
        f"{summary['episodes']} episodes in {args.out} ({summary['new_episodes']} new, "
        f"{100 * summary['success']:.1f} % successful); {summary['wall_s']:.1f} s, "
        f"{summary['new_episodes'] / max(summary['wall_s'], 1e-9):.2f} episodes/s, "
        f"{summary['physics_steps'] / max(summary['wall_s'], 1e-9):.0f} physics steps/s"
    )
    if summary.get("filter_invalidated"):
        print(f"new shards lack HDBSCAN flags: {args.out}/meta/filter.json was removed; run `eril filter {args.out}`")
    return 0


def _measure_params(path: str | None) -> dict:
    """``--measure-params FILE``: the JSON object {measure: {constant: values}}, or {}."""
    from eril.errors import read_json_object

    return read_json_object(Path(path), ConfigError, "--measure-params") if path else {}


def _cmd_measures(args: argparse.Namespace) -> int:
    from eril import measures

    if args.dataset is None:
        for m in measures.MEASURES.values():
            print(f"{m.name:<16} [{m.unit}] {m.column:<24} {m.description}")
        return 0
    from eril.data.dataset import load_key_actions
    from eril.report.measures import agreement_section

    print(agreement_section(load_key_actions(args.dataset), args.out))
    if args.out:
        print(f"wrote {Path(args.out) / 'measure_agreement.md'} and .tex")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from eril.data.export import ExportConfig, export_dataset
    from eril.tasks.registry import parse_task_list

    tasks = parse_task_list(args.tasks) if args.tasks else None
    infos = export_dataset(ExportConfig(dataset=args.dataset, out=args.out, format=args.format, tasks=tasks))
    for task, info in infos.items():
        print(f"{Path(args.out) / task}: {info['total_episodes']} episodes, {info['total_frames']} frames")
    print(f"LeRobot v3.0 datasets in {args.out}/<task>")
    return 0


def _cmd_filter(args: argparse.Namespace) -> int:
    from eril.data.filtering import FilterConfig, filter_dataset

    config = FilterConfig(
        min_cluster_fraction=args.min_cluster_fraction, min_samples=args.min_samples, measure=args.measure
    )
    table = filter_dataset(args.dataset, config)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    print(f"atypical flags written to {args.dataset}/data; plots in {args.dataset}/plots")
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    from eril.data.inspect import summarize

    print(summarize(args.dataset, args.measure).to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    return 0


def _cmd_headroom(args: argparse.Namespace) -> int:
    from eril.data.dataset import load_key_actions
    from eril.data.headroom import headroom_markdown, headroom_table
    from eril.tasks.registry import parse_task_list

    rows = load_key_actions(args.dataset, parse_task_list(args.tasks) if args.tasks else None)
    text = headroom_markdown(headroom_table(rows))
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        print(f"written to {args.out}")
    return 0


def _cmd_train_predictor(args: argparse.Namespace) -> int:
    from eril.predictor.run import train_predictors
    from eril.predictor.train import PredictorConfig
    from eril.tasks.registry import parse_task_list

    config = PredictorConfig(
        filtered=not args.unfiltered,
        counterfactuals=not args.expert_only,
        seed=args.seed,
        max_epochs=args.max_epochs,
        measure=args.measure,
    )
    tasks = parse_task_list(args.tasks) if args.tasks else None
    train_predictors(
        args.dataset, args.out, tasks, config, ablation=args.ablation, shared=args.shared, overwrite=args.overwrite
    )
    print((Path(args.out) / "table1.md").read_text())
    for name in ("ablation_filtering.md", "shared_vs_per_task.md"):
        if (Path(args.out) / name).exists():
            print(name)
            print((Path(args.out) / name).read_text())
    print(f"checkpoints, curves and tables in {args.out}")
    return 0


def _epoch_list(text: str) -> list[int]:
    try:
        return [int(e) for e in text.split(",") if e.strip()]
    except ValueError:
        raise ErilError(f"--snapshot-epochs takes comma-separated epoch counts, e.g. 10,20; got {text!r}") from None


def _cmd_train_policy(args: argparse.Namespace) -> int:
    from eril.policy.run import train_policies
    from eril.policy.train import BCConfig
    from eril.tasks.registry import parse_task_list

    tasks = parse_task_list(args.tasks) if args.tasks else None
    config = BCConfig(
        policy=args.policy,
        seed=args.seed,
        max_epochs=args.max_epochs,
        patience=args.patience,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_schedule=args.lr_schedule,
        max_minutes=args.max_minutes,
        device=args.device,
        threads=args.threads,
        snapshot_epochs=_epoch_list(args.snapshot_epochs),
        recovery=args.recovery,
        recovery_fraction=args.recovery_fraction,
        policy_settings=_policy_settings(args.policy_set),
    )
    print(
        train_policies(
            args.dataset, args.out, tasks, config, args.overwrite, args.restarts, select_episodes=args.select_episodes
        )
    )
    print(f"{args.policy} policies in {args.out}/<task>")
    return 0


def _policy_settings(pairs: list[str]) -> dict:
    """``KEY=VALUE`` pairs (VALUE as JSON, else a string) -> the policy config's overrides."""
    import json

    settings = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise ErilError(f"--policy-set takes KEY=VALUE (e.g. --policy-set image_size=48), got {pair!r}")
        try:
            settings[key] = json.loads(text)
        except json.JSONDecodeError:
            settings[key] = text
    return settings


def _cmd_probe_predictor(args: argparse.Namespace) -> int:
    from eril.predictor.probe import ProbeConfig, probe_predictors
    from eril.tasks.registry import parse_task_list

    tasks = parse_task_list(args.tasks) if args.tasks else None
    config = ProbeConfig(states=args.states, random_directions=args.random_directions, tie_J=args.tie)
    table, _ = probe_predictors(args.predictor_dir, args.dataset, tasks, config)
    print(table)
    print(f"wrote {Path(args.predictor_dir) / 'probe.md'} and probe.json")
    return 0


def _cmd_finetune(args: argparse.Namespace) -> int:
    from eril.finetune.finetune import FinetuneConfig
    from eril.finetune.run import finetune_policies
    from eril.tasks.registry import parse_task_list

    tasks = parse_task_list(args.tasks) if args.tasks else None
    config = FinetuneConfig(
        lam=args.lam,
        formulation=args.formulation,
        budget=args.budget,
        energy_on=args.energy_on,
        max_epochs=args.max_epochs,
        seed=args.seed,
        measure=args.measure,
    )
    predictor_dir = Path(args.predictor) / ("unfiltered" if args.unfiltered_predictor else "filtered")
    print(finetune_policies(args.dataset, args.policy, predictor_dir, args.out, tasks, config, args.overwrite))
    print(f"fine-tuned policies in {args.out}/<task>")
    return 0


def _cmd_select(args: argparse.Namespace) -> int:
    from eril.policy.selection import select_policies
    from eril.tasks.registry import parse_task_list

    candidates = [c for c in args.candidates.split(",") if c]
    table = select_policies(candidates, parse_task_list(args.tasks), args.episodes, args.out, args.seed, args.workers)
    print(table)
    print(f"selected policies in {args.out}/<task>; selection.md says which")
    return 0


def _cmd_diagnose(args: argparse.Namespace) -> int:
    from eril.evaluate.diagnose import diagnose
    from eril.tasks.registry import parse_task_list

    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}")
    print(diagnose(args.policy, parse_task_list(args.tasks), args.episodes, seed=args.seed, out=args.out))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from eril.evaluate.rollout import evaluate
    from eril.finetune.refine import RefineConfig
    from eril.tasks.registry import parse_task_list

    tasks = parse_task_list(args.tasks)
    info = evaluate(
        args.policy,
        tasks,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        out=args.out,
        videos=args.videos,
        refine=RefineConfig(args.refine_predictor, radius_m=args.refine_radius) if args.refine_predictor else None,
        backend=args.backend,
        address=args.address,
    )
    print((Path(args.out) / "table.md").read_text())
    agg = info["aggregated"]
    print(
        f"average success {agg['pc_success']:.1f} %, work {agg['avg_work_J']} J (successful episodes); "
        f"per-episode records in {Path(args.out) / 'eval_info.json'}"
    )
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from eril.evaluate.compare import compare_paths

    _, text = compare_paths(args.eval_a, args.eval_b, args.out)
    print(text)
    if args.out:
        print(f"wrote {Path(args.out) / 'compare.md'} and compare.json")
    return 0


def _cmd_curve(args: argparse.Namespace) -> int:
    from eril.report.curve import parse_points, write_curve

    curves = {}
    for name, policy_dir, *points in args.curve:
        if not points:
            raise ErilError(f"--curve {name} {policy_dir}: name at least one EPOCHS=EVAL_DIR point")
        curves[name] = (policy_dir, parse_points(points))
    print(write_curve(curves, args.out))
    print(f"wrote curve.md, curve.json and curve.png in {args.out}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from eril.reproduce import ReproduceConfig, reproduce
    from eril.tasks.registry import parse_task_list

    if args.quick:
        config = ReproduceConfig.quick_config(
            out=args.out or "runs/reproduce-quick", workers=args.workers, seed=args.seed, policy=args.policy
        )
    else:
        config = ReproduceConfig(
            out=args.out or "runs/reproduce", workers=args.workers, seed=args.seed, policy=args.policy
        )
    if args.tasks:
        config.tasks = parse_task_list(args.tasks)
    config = config.with_overrides(args.set or [])
    report = reproduce(config)
    print((report / "README.md").read_text())
    return 0


def _showcase(args: argparse.Namespace) -> int:
    from eril.sim.showcase import build_showcase_sim, run_showcase

    start = time.perf_counter()
    sim = build_showcase_sim(seed=args.seed)
    rows = run_showcase(sim)
    elapsed = time.perf_counter() - start
    print(
        f"{'k':>2}  {'key action':<14} {'motion':<10} {'work [J]':>9} {'steps':>6} {'|dq| [rad]':>10} "
        f"{'err [mm]':>8} {'collided':>8}  gripper"
    )
    total = 0.0
    for k, (label, _action, r) in enumerate(rows):
        total += r.work
        grip = (
            ("grasped " + ",".join(r.grasped))
            if r.grasped
            else ("released " + ",".join(r.released) if r.released else "")
        )
        print(
            f"{k:>2}  {label:<14} {r.motion:<10} {r.work:>9.2f} {r.n_steps:>6} {r.joint_path_length:>10.3f} "
            f"{1000 * r.position_error:>8.2f} {str(r.collided):>8}  {grip}"
        )
    steps = sum(r.n_steps for _, _, r in rows)
    print(
        f"total work E = {total:.2f} J over {steps} physics steps ({steps * sim.model.opt.timestep:.2f} s simulated, "
        f"{elapsed:.2f} s wall)"
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        record = {
            "config": {"seed": args.seed, "sim": repr(sim.config)},
            "key_actions": [
                {
                    "label": label,
                    "action": action.tolist(),
                    "work_J": r.work,
                    "n_steps": r.n_steps,
                    "joint_path_length_rad": r.joint_path_length,
                    "motion": r.motion,
                    "collided": r.collided,
                    "position_error_m": r.position_error,
                    "grasped": r.grasped,
                    "released": r.released,
                }
                for label, action, r in rows
            ],
            "trajectory_work_J": total,
        }
        (out / "demo.json").write_text(json.dumps(record, indent=2))
        print(f"wrote {out / 'demo.json'}")
    return 0


def _add_measure(parser: argparse.ArgumentParser, what: str) -> None:
    from eril import measures

    parser.add_argument(
        "--measure",
        default=measures.DEFAULT_MEASURE,
        metavar="NAME",
        help=f"energy measure {what}: {', '.join(measures.names())} (default {measures.DEFAULT_MEASURE}, the "
        "paper's; see `eril measures`)",
    )


def _add_backend(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend",
        default="local",
        metavar="NAME",
        help="where work units run: local (a process pool of --workers, the default) or ray (a local Ray instance "
        "of --workers CPUs, or the cluster at --address; pip install -e '.[ray]'); the same results either way",
    )
    parser.add_argument(
        "--address", default=None, help="ray: address of an existing cluster (e.g. auto, ray://host:10001)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eril", description="Energy-regularised imitation learning (MuJoCo Panda).")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="run a scripted demo, print the work per key action (no --task: pick-and-place in the bare scene)",
    )
    demo.add_argument("--task", type=str, default=None, help="task name (see `eril tasks`)")
    demo.add_argument("--variation", type=int, default=None, help="variation index (default: seed mod variations)")
    demo.add_argument("--seed", type=int, default=0, help="episode seed (placement, planner, IK restarts)")
    demo.add_argument("--video", type=str, default=None, help="write a video of the demo (.mp4 or .gif)")
    demo.add_argument("--camera", type=str, default="front", help="camera of the video")
    demo.add_argument("--out", type=str, default=None, help="(bare-scene demo) directory for demo.json")
    demo.set_defaults(func=_cmd_demo)
    tasks = sub.add_parser("tasks", help="list the tasks with their variation counts")
    tasks.set_defaults(func=_cmd_tasks)
    sheet = sub.add_parser("sheet", help="PNG contact sheet: every task at reset and after its demo")
    sheet.add_argument("--tasks", type=str, default="all", help="'all' or comma-separated names")
    sheet.add_argument("--out", type=str, default="task_sheet.png")
    sheet.add_argument("--seed", type=int, default=0)
    sheet.add_argument("--camera", type=str, default="front")
    sheet.set_defaults(func=_cmd_sheet)
    col = sub.add_parser("collect", help="scripted demos -> a work-labelled dataset (resumable, parallel)")
    col.add_argument("--tasks", default="all", help="'all' or comma-separated task names")
    col.add_argument("--demos", type=int, default=100, help="episodes per task (the paper: 100)")
    col.add_argument("--out", required=True, help="dataset directory")
    col.add_argument("--workers", type=int, default=1, help="worker processes")
    col.add_argument("--seed", type=int, default=0, help="collection seed (episode seeds derive from it)")
    col.add_argument("--cameras", default="", help="comma-separated cameras to store at each keyframe")
    col.add_argument(
        "--point-cloud",
        type=int,
        default=0,
        metavar="N",
        help="store the fused cloud of N points of the four RLBench cameras at each keyframe (visual policies)",
    )
    col.add_argument("--shard-size", type=int, default=10, help="episodes per shard file")
    col.add_argument(
        "--counterfactuals",
        type=int,
        default=0,
        metavar="K",
        help="also execute K perturbed actions (and the expert action) from each key action's restored state, "
        "labelled with their work as rows with counterfactual = True",
    )
    col.add_argument(
        "--recovery",
        action="store_true",
        help="with --counterfactuals: also store the expert's next key action from every state a perturbed "
        "action reached (recovery rows, for behaviour cloning: eril train-policy --recovery); with "
        "--point-cloud N each also holds the cloud of the state it reached, for the visual policy",
    )
    col.add_argument(
        "--recovery-steps",
        type=int,
        default=1,
        metavar="H",
        help="with --recovery: execute the expert from each state a perturbed action reached and label its "
        "next H key actions (default 1: the next only)",
    )
    col.add_argument(
        "--measure-params",
        default=None,
        metavar="FILE",
        help='JSON constants of the energy measures, e.g. {"copper_loss": {"resistance_ohm": [7 values]}} '
        "(default: the documented assumptions in eril/measures.py; recorded in meta/info.json)",
    )
    _add_backend(col)
    col.set_defaults(func=_cmd_collect)
    filt = sub.add_parser("filter", help="flag atypical key actions with HDBSCAN (adds an 'atypical' column)")
    filt.add_argument("dataset")
    filt.add_argument("--min-cluster-fraction", type=float, default=0.10)
    filt.add_argument("--min-samples", type=int, default=5)
    _add_measure(filt, "clustered with the arm motion")
    filt.set_defaults(func=_cmd_filter)
    insp = sub.add_parser("inspect", help="summary table of a dataset")
    insp.add_argument("dataset")
    _add_measure(insp, "of the per-key-action columns")
    insp.set_defaults(func=_cmd_inspect)
    head = sub.add_parser(
        "headroom",
        help="how much episode work moving actions by 1-5 cm / 5-15 deg could save (needs --counterfactuals data)",
    )
    head.add_argument("dataset")
    head.add_argument("--tasks", default=None)
    head.add_argument("--out", default=None, help="also write the tables to this Markdown file")
    head.set_defaults(func=_cmd_headroom)
    exp = sub.add_parser("export", help="write a dataset in another format: LeRobot v3.0, one dataset per task")
    exp.add_argument("dataset")
    exp.add_argument("--format", default="lerobot", help="output format (lerobot: LeRobotDataset v3.0)")
    exp.add_argument("--out", required=True, help="directory; each task goes to <out>/<task>")
    exp.add_argument("--tasks", default=None, help="'all' or comma-separated names (default: all in the dataset)")
    exp.set_defaults(func=_cmd_export)
    meas = sub.add_parser(
        "measures", help="the energy measures; with a dataset: how they agree (Spearman rank correlation per task)"
    )
    meas.add_argument("dataset", nargs="?", default=None)
    meas.add_argument("--out", default=None, help="directory for measure_agreement.md and .tex")
    meas.set_defaults(func=_cmd_measures)
    tp = sub.add_parser("train-predictor", help="train the energy predictors (one per task) and write Table 1")
    tp.add_argument("dataset")
    tp.add_argument("--out", required=True)
    tp.add_argument("--tasks", default=None, help="'all' or comma-separated names (default: all in the dataset)")
    tp.add_argument("--unfiltered", action="store_true", help="train on all successful samples (no HDBSCAN)")
    tp.add_argument("--ablation", action="store_true", help="also train the other variant: filtered vs unfiltered")
    tp.add_argument("--expert-only", action="store_true", help="leave out counterfactual rows (the paper's predictor)")
    tp.add_argument("--shared", action="store_true", help="also train one shared model with a task embedding")
    _add_measure(tp, "the predictor learns")
    tp.add_argument("--max-epochs", type=int, default=3000)
    tp.add_argument("--seed", type=int, default=0)
    tp.add_argument(
        "--overwrite", action="store_true", help="retrain checkpoints in --out made from another dataset or settings"
    )
    tp.set_defaults(func=_cmd_train_predictor)
    probe = sub.add_parser(
        "probe-predictor",
        help="does a predictor know how work depends on the action? MAE by perturbation, ranking, gradient steps",
    )
    probe.add_argument("predictor_dir", help="one predictor per task (train-predictor output <dir>/<variant>)")
    probe.add_argument("dataset", help="a dataset collected with --counterfactuals K (its held-out episodes)")
    probe.add_argument("--tasks", default=None)
    probe.add_argument("--states", type=int, default=40, help="held-out states executed along gradient/random steps")
    probe.add_argument("--random-directions", type=int, default=2)
    probe.add_argument("--tie", type=float, default=0.5, help="J: pairs closer than this are not ranked")
    probe.set_defaults(func=_cmd_probe_predictor)
    from eril.policy import DEFAULT_POLICY, registered_policies

    tpol = sub.add_parser("train-policy", help="behaviour-clone a registered keyframe policy, one per task")
    tpol.add_argument("dataset")
    tpol.add_argument("--out", required=True)
    tpol.add_argument("--tasks", default=None)
    tpol.add_argument(
        "--policy",
        default=DEFAULT_POLICY,
        choices=registered_policies(),
        help=f"registered policy (eril/policy/<name>/): {', '.join(registered_policies())}; default {DEFAULT_POLICY}",
    )
    tpol.add_argument("--max-epochs", type=int, default=400)
    tpol.add_argument("--patience", type=int, default=100, help="epochs without a better validation loss")
    tpol.add_argument("--batch-size", type=int, default=64)
    tpol.add_argument("--lr", type=float, default=1e-3)
    tpol.add_argument(
        "--lr-schedule",
        default="constant",
        choices=["constant", "cosine", "budget_cosine"],
        help="constant; cosine: decay over --max-epochs; budget_cosine: decay over the --max-minutes budget",
    )
    tpol.add_argument(
        "--max-minutes", type=float, default=None, help="stop each task's training after this many minutes"
    )
    tpol.add_argument("--device", default="cpu", help="cpu, or cuda where a GPU exists")
    tpol.add_argument("--threads", type=int, default=1, help="torch threads per training")
    tpol.add_argument(
        "--snapshot-epochs",
        default="",
        help="comma-separated epoch counts: also save the best policy so far after each, under "
        "OUT/snapshots/epoch_<n>/<task> (success against training time)",
    )
    tpol.add_argument(
        "--recovery",
        action="store_true",
        help="also imitate the dataset's recovery rows (collected with --counterfactuals K --recovery; "
        "for the rvt policy, with --point-cloud N too)",
    )
    tpol.add_argument(
        "--recovery-fraction",
        type=float,
        default=1.0,
        metavar="F",
        help="with --recovery: each epoch takes every expert row and a fresh random share F of the recovery "
        "rows (under --max-minutes, more passes over the demos)",
    )
    tpol.add_argument(
        "--overwrite", action="store_true", help="retrain checkpoints in --out made from another dataset or settings"
    )
    tpol.add_argument("--seed", type=int, default=0)
    tpol.add_argument(
        "--policy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting of the policy's config (VALUE as JSON; repeatable), e.g. "
        "--policy-set 'axis_cue_slabs_m=[0.003, 0.02, 0.05, 0.12, 0.3]' --policy-set axis_cue_prior=true",
    )
    tpol.add_argument(
        "--restarts",
        type=int,
        default=1,
        help="train N times (seeds seed + 1000 r), keep the lowest executed-action validation loss",
    )
    tpol.add_argument(
        "--select-episodes",
        type=int,
        default=0,
        metavar="N",
        help="with --restarts: keep the restart that solves most of N validation scenes (closed loop)",
    )
    tpol.set_defaults(func=_cmd_train_policy)
    ft = sub.add_parser("finetune", help="energy-regularised fine-tuning: L_task + lambda * normalised predicted work")
    ft.add_argument("dataset")
    ft.add_argument("--policy", required=True, help="pretrained policies (train-policy output)")
    ft.add_argument("--predictor", required=True, help="train-predictor output directory")
    ft.add_argument("--out", required=True)
    ft.add_argument("--lam", type=float, default=10.0, help="energy weight lambda (the paper: 10)")
    ft.add_argument("--tasks", default=None)
    ft.add_argument("--unfiltered-predictor", action="store_true", help="use the predictor trained without HDBSCAN")
    _add_measure(ft, "to lower (the predictor must predict it)")
    ft.add_argument("--max-epochs", type=int, default=300)
    ft.add_argument("--seed", type=int, default=0)
    ft.add_argument(
        "--overwrite",
        action="store_true",
        help="retrain checkpoints in --out made from other policies, predictors, data or settings",
    )
    ft.add_argument(
        "--formulation",
        default="fixed",
        choices=["fixed", "per_waypoint", "projected", "constrained"],
        help="fixed: the paper's L_task + lambda * normalised work; per_waypoint: normalised per key action; "
        "projected: energy gradient without its component against imitation; constrained: minimise work "
        "with L_task within --budget of the pretrained policy's (see eril/finetune/finetune.py)",
    )
    ft.add_argument("--budget", type=float, default=0.5, help="constrained: allowed relative increase of L_task")
    ft.add_argument(
        "--energy-on",
        default="all",
        choices=["all", "free_space"],
        help="key actions the energy term acts on: all (the paper), or free_space (not grasps/presses/drags)",
    )
    ft.set_defaults(func=_cmd_finetune)
    ev = sub.add_parser("evaluate", help="roll out policies (one per task) on fresh seeds: success and work")
    ev.add_argument("--policy", required=True, help="directory with one policy checkpoint per task")
    ev.add_argument("--tasks", default="all")
    ev.add_argument("--episodes", type=int, default=25, help="episodes per task (RLBench: 25)")
    ev.add_argument("--workers", type=int, default=1)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--out", required=True)
    ev.add_argument("--videos", type=int, default=0, help="record the first N episodes per task as MP4 (out/videos)")
    _add_backend(ev)
    ev.add_argument(
        "--refine-predictor",
        default=None,
        help="energy predictors (one per task): refine free-space actions down predicted work at rollout time",
    )
    ev.add_argument("--refine-radius", type=float, default=0.02, help="refinement trust region [m]")
    ev.set_defaults(func=_cmd_evaluate)
    sel = sub.add_parser(
        "select", help="per task, keep the candidate policy that solves most validation scenes (closed loop)"
    )
    sel.add_argument("--candidates", required=True, help="comma-separated policy directories (e.g. training seeds)")
    sel.add_argument("--tasks", default="all")
    sel.add_argument("--episodes", type=int, default=20, help="validation scenes per task and candidate")
    sel.add_argument("--seed", type=int, default=0)
    sel.add_argument("--workers", type=int, default=2)
    sel.add_argument("--out", required=True)
    sel.set_defaults(func=_cmd_select)
    diag = sub.add_parser(
        "diagnose", help="where policies depart from the scripted expert: error per key action, cause per failure"
    )
    diag.add_argument("--policy", required=True, help="directory with one policy checkpoint per task")
    diag.add_argument("--tasks", default="all")
    diag.add_argument("--episodes", type=int, default=20, help="evaluation episodes per task")
    diag.add_argument("--seed", type=int, default=0, help="evaluation seed (the same scenes as `eril evaluate`)")
    diag.add_argument("--out", default=None, help="directory for diagnosis.md and diagnosis.json")
    diag.set_defaults(func=_cmd_diagnose)
    rep = sub.add_parser("reproduce", help="the whole paper from nothing: data, models, evaluation, tables")
    rep.add_argument("--quick", action="store_true", help="small version: under 10 minutes on 2 cores")
    rep.add_argument("--out", default=None, help="run directory (default runs/reproduce[-quick])")
    rep.add_argument("--workers", type=int, default=2)
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--tasks", default=None, help="subset of tasks (default: all 12)")
    rep.add_argument("--policy", default=None, help="registered policy to behaviour-clone (default: the default)")
    rep.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="override a setting of eril/reproduce.py's ReproduceConfig, VALUE as JSON (repeatable), "
        "e.g. --set eval_episodes=50 --set 'lambdas=[0, 10]' --set finetune.max_epochs=300",
    )
    rep.set_defaults(func=_cmd_reproduce)
    cmp = sub.add_parser(
        "compare",
        help="paired comparison of two evaluations (same scenes): success and work differences with 95 %% intervals",
    )
    cmp.add_argument("eval_a", help="eval_info.json of A, its directory, or a directory of seed_<s>/eval_info.json")
    cmp.add_argument("eval_b", help="the same for B (reported as B - A)")
    cmp.add_argument("--out", default=None, help="directory for compare.md and compare.json")
    cmp.set_defaults(func=_cmd_compare)
    curve = sub.add_parser(
        "curve",
        help="success against training time: evaluations of a training's snapshots, on the scenes all of them hold",
    )
    curve.add_argument(
        "--curve",
        action="append",
        nargs="+",
        required=True,
        metavar="ITEM",
        help="NAME POLICY_DIR EPOCHS=EVAL_DIR [...] (EPOCHS: the snapshot's epochs, or 'final' for the "
        "trained policy); repeat for several trainings",
    )
    curve.add_argument("--out", required=True, help="directory for curve.md, curve.json and curve.png")
    curve.set_defaults(func=_cmd_curve)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ErilError as exc:
        # One line that names the file and says what to do; no traceback for a user's input.
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A path that cannot be written or read (a file where a directory is wanted, no
        # permission, a full disk): the message names the path.
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}".replace("error: : ", "error: "), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
