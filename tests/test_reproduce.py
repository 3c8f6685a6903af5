"""The whole pipeline on one task, tiny: every stage runs, evaluations are paired, the report has
the paper's tables with intervals, and a resume redoes nothing."""

import dataclasses
import json
from dataclasses import replace

import numpy as np
import pytest

from eril import layout
from eril.data.dataset import load_recovery
from eril.errors import ErilError, ResumeError
from eril.finetune.finetune import FinetuneConfig
from eril.layout import RunLayout
from eril.policy.object_frame.modeling_object_frame import ObjectFramePolicy
from eril.policy.train import BCConfig
from eril.predictor.train import PredictorConfig
from eril.report.paper import write_report
from eril.report.tables import latex_table, markdown_table
from eril.reproduce import (
    ReproduceConfig,
    baseline_candidates,
    best_candidate,
    candidate_bc_config,
    candidate_label,
    candidate_seeds,
    evaluation_plan,
    formulations_available,
    needs_recovery,
    reproduce,
    selects_baseline,
    validate_in_order,
    variants,
)


def test_tables_render():
    md = markdown_table(["Task", "MAE [J]"], [["Close Jar", 1.2345], ["Average", 1.2345]], digits=3)
    assert "| Close Jar | 1.234 |" in md or "| Close Jar | 1.235 |" in md
    tex = latex_table(["Task", "Rel. [%]"], [["a_b", 5.0], ["Average", 5.0]], "cap", "tab:x")
    assert "\\midrule" in tex and "a\\_b" in tex and "Rel. [\\%]" in tex


def test_variants_and_seeds_follow_the_layout():
    config = ReproduceConfig(lambdas=[0.0, 5.0, 10.0], main_lambda=10.0, train_seeds=3)
    vs = variants(config)
    assert vs["baseline"].seeds == vs["lambda_0"].seeds == vs["lambda_10"].seeds == (0, 1, 2)
    # the other formulations: the first formulation_seeds seeds (1 by default, to fit the budget)
    assert vs["lambda_10_projected"].seeds == (0,) and vs["lambda_10_projected"].formulation == "projected"
    both = variants(ReproduceConfig(train_seeds=3, formulation_seeds=2))
    assert both["lambda_10_constrained"].seeds == (0, 1) and both["lambda_10"].seeds == (0, 1, 2)
    # the baseline is selected from select_candidates behaviour-cloning seeds and seed 0 with each
    # of candidate_settings (held frames), copied to every seed
    assert candidate_seeds(config) == 1 and selects_baseline(config)
    clear = {"clear_frames": True, "recovery": True}
    turned = {"clear_frames": True, "held_frames": True, "held_rotation": True, "anneal_from": 1e4, "recovery": True}
    assert baseline_candidates(config) == [(0, {}), (0, {"held_frames": True}), (0, clear), (0, turned)]
    assert needs_recovery(config)
    held = candidate_bc_config(config, 1)
    assert held.seed == config.seed and held.policy_settings == {"held_frames": True}
    assert candidate_label(config, 1) == "seed 0, held_frames" and candidate_label(config, 0) == "seed 0"
    assert not selects_baseline(ReproduceConfig(train_seeds=3, candidate_settings=[]))
    two_seeds = ReproduceConfig(train_seeds=3, select_candidates=2)
    assert baseline_candidates(two_seeds)[:3] == [(0, {}), (1, {}), (0, {"held_frames": True})]
    assert candidate_label(two_seeds, 1) == "seed 1"
    assert candidate_seeds(ReproduceConfig(train_seeds=2, select_candidates=5)) == 2
    # settings that the policy lacks make no candidate (the state MLP has no frames)
    state_mlp = ReproduceConfig(train_seeds=3, policy="state_mlp", select_candidates=2)
    assert baseline_candidates(state_mlp) == [(0, {}), (1, {})]
    assert not needs_recovery(state_mlp)
    # a behaviour-cloning setting in a candidate goes to BCConfig, and makes the collection store
    # recovery rows; without counterfactual executions there are none, and no such candidate
    both_kinds = ReproduceConfig(train_seeds=3, candidate_settings=[{"held_frames": True, "recovery": True}])
    recovered = candidate_bc_config(both_kinds, 1)
    assert recovered.recovery and recovered.policy_settings == {"held_frames": True}
    assert not candidate_bc_config(both_kinds, 0).recovery
    assert needs_recovery(both_kinds) and not needs_recovery(replace(config, candidate_settings=[]))
    assert candidate_label(both_kinds, 1) == "seed 0, held_frames, recovery"
    assert len(baseline_candidates(replace(both_kinds, counterfactuals=0))) == 1
    assert vs["lambda_5"].seeds == (0,) and vs["lambda_10_unfiltered"].seeds == (0,)
    assert layout.formulation_variant(10.0, "fixed") == "lambda_10" and layout.lambda_variant(0.5) == "lambda_0.5"
    run = RunLayout("r")
    assert str(run.eval_info("lambda_10", 2)) == "r/eval/lambda_10/seed_2/eval_info.json"
    assert str(run.policy("baseline", 1, "close_jar")) == "r/policies/baseline/seed_1/close_jar"
    quick = ReproduceConfig.quick_config()
    assert quick.train_seeds == 1 and quick.quick
    with pytest.raises(ErilError, match="unknown formulations"):
        ReproduceConfig(formulations=["fixed", "magic"])
    with pytest.raises(ErilError, match="candidate_settings must be a list of policy settings"):
        ReproduceConfig(candidate_settings=["held_frames"])
    with pytest.raises(ErilError, match="train_seeds must be at least 1"):
        ReproduceConfig(train_seeds=0)


def test_validating_in_order_until_a_candidate_solves_every_scene_makes_the_exhaustive_choice():
    asked = []

    def validate(s):
        asked.append(s)
        return [0.5, 1.0, 1.0, 0.2][s]

    assert validate_in_order(4, validate) == [0.5, 1.0] and asked == [0, 1]
    assert validate_in_order(3, [0.9, 0.95, 0.9].__getitem__) == [0.9, 0.95, 0.9]  # none at 1.0: all
    # the choice from the validated prefix is the one that validating every candidate makes
    rng = np.random.default_rng(0)
    stopped_early = 0
    for _ in range(2000):
        n = int(rng.integers(1, 6))
        success = list(rng.choice([0.0, 0.35, 0.9, 0.95, 1.0], size=n))
        prefix = validate_in_order(n, success.__getitem__)
        stopped_early += len(prefix) < n
        assert best_candidate(prefix) == best_candidate(success)
    assert stopped_early > 500


def test_reproduce_end_to_end(tmp_path, monkeypatch):
    config = ReproduceConfig(
        out=str(tmp_path / "run"),
        tasks=["push_buttons"],
        demos=8,
        eval_episodes=2,
        train_seeds=2,
        side_episodes=2,
        lambdas=[10.0],
        formulations=["fixed", "projected", "constrained"] if formulations_available() else ["fixed"],
        budgets=[0.5, 0.1],
        counterfactuals=1,  # as the quick and full runs collect them
        data_efficiency=[4, 8],
        data_efficiency_episodes=2,
        select_episodes=2,
        workers=1,
        predictor=PredictorConfig(max_epochs=60, patience=60),
        bc=BCConfig(max_epochs=60, patience=60),
        finetune=FinetuneConfig(max_epochs=5, patience=5),
    )
    report = reproduce(config, log=lambda *_: None)
    for name in (
        "table1_predictor",
        "table2_main",
        "formulations",
        "table3_filtering",
        "lambda_sensitivity",
        "internal_features",
        "data_efficiency",
        "headroom",
        "finetune_outcome",
    ):
        assert (report / f"{name}.md").exists() and (report / f"{name}.tex").exists(), name
    assert "| push_buttons | position " in (report / "headroom_detail.md").read_text()
    assert "| Push Buttons | " in (report / "formulations_detail.md").read_text()
    assert (report / "lambda_sensitivity.png").stat().st_size > 1000
    assert (report / "data_efficiency.png").stat().st_size > 1000
    readme = (report / "README.md").read_text()
    assert "95 %" in readme and "Paired work vs lambda=0 [%]" in readme and "smoke test" not in readme
    summary = json.loads((report / "summary.json").read_text())
    assert set(summary["table2"]) >= {"baseline", "control", "ours", "paired_vs_baseline", "paired_vs_control"}
    assert set(summary["data_efficiency"]) == {"4", "8"}
    assert set(summary["formulations"]) == set(config.formulations)
    assert summary["headroom_free_space_pct"]  # measured from the run's counterfactual rows
    # every fine-tuned (task, seed) is counted, moved from the pretrained policy or not
    assert summary["finetune_moved"]["lambda_10"].endswith("/ 2")

    run = RunLayout(config.out)
    for name, variant in variants(config).items():
        for s in variant.seeds:
            info = json.loads(run.eval_info(name, s).read_text())
            assert len(info["per_episode"]) == 2 and info["config"]["repeat"] == s
    # paired: seed s of every variant meets the same scenes; other seeds meet other scenes
    scenes = {
        (name, s): [r["initial_state_sha256"] for r in json.loads(run.eval_info(name, s).read_text())["per_episode"]]
        for name, v in variants(config).items()
        for s in v.seeds
    }
    assert scenes[("baseline", 1)] == scenes[("lambda_10", 1)] == scenes[("lambda_0", 1)]
    assert scenes[("baseline", 0)] == scenes[("lambda_10_unfiltered", 0)]
    assert not set(scenes[("baseline", 0)]) & set(scenes[("baseline", 1)])
    # + the baseline on 4 demos and behaviour-cloning seed 0 on all 8 (the data-efficiency curve)
    assert len(evaluation_plan(config)) == sum(len(v.seeds) for v in variants(config).values()) + 2
    # the baseline: the best behaviour-cloning seed by validation rollouts, the same policy under every seed
    selection = json.loads(run.selection("push_buttons").read_text())
    assert len(selection["validation_success"]) == 4 and selection["episodes"] == 2
    assert selection["candidates"] == [
        "seed 0",
        "seed 0, held_frames",
        "seed 0, clear_frames, recovery",
        "seed 0, clear_frames, held_frames, held_rotation, anneal_from=10000.0, recovery",
    ]
    # validated in order up to the first that solves every scene; the others are never trained
    success = selection["validation_success"]
    trained = next((i + 1 for i, v in enumerate(success) if v == 1.0), 4)
    assert all(v is not None for v in success[:trained]) and success[trained:] == [None] * (4 - trained)
    for c in range(4):
        assert (run.policy("baseline_candidate", c, "push_buttons") / "model.safetensors").exists() == (c < trained)
    if trained > 1:
        held = json.loads((run.policy("baseline_candidate", 1, "push_buttons") / "config.json").read_text())
        assert held["policy"]["held_frames"] is True
    if trained > 2:
        # the third imitates the recovery rows that the collection stored beside the counterfactuals
        clear = json.loads((run.policy("baseline_candidate", 2, "push_buttons") / "config.json").read_text())
        assert clear["policy"]["clear_frames"] is True and clear["bc_config"]["recovery"] is True
    assert len(load_recovery(run.dataset, ["push_buttons"])) > 0
    if trained > 3:
        turned = json.loads((run.policy("baseline_candidate", 3, "push_buttons") / "config.json").read_text())
        assert turned["policy"]["held_rotation"] is True and turned["policy"]["anneal_from"] == 1e4
    chosen = run.policy("baseline_candidate", selection["chosen_seed"], "push_buttons") / "model.safetensors"
    for s in (0, 1):
        assert (run.policy("baseline", s, "push_buttons") / "model.safetensors").read_bytes() == chosen.read_bytes()
    assert "Baseline selection" in readme and summary["selection"] == {"push_buttons": selection["chosen_seed"]}
    if "constrained" in config.formulations:
        # the constrained budget: chosen by validation success against the baseline's selection figure
        budget = json.loads(
            (run.budget_candidates("lambda_10_constrained", 0, "push_buttons") / "selection.json").read_text()
        )
        assert budget["pretrained_validation_success"] == selection["validation_success"][selection["chosen_seed"]]
        kept = budget["chosen_budget"]
        source = (
            run.policy("baseline", 0, "push_buttons")
            if kept == 0
            else (run.budget_candidates("lambda_10_constrained", 0, "push_buttons") / f"budget_{kept:g}")
        )
        constrained = run.policy("lambda_10_constrained", 0, "push_buttons") / "model.safetensors"
        assert constrained.read_bytes() == (source / "model.safetensors").read_bytes()
        assert summary["constrained_budget"]["push_buttons"] == {"0": kept}
        assert (report / "constrained_budget.md").exists()

    # resuming does not redo finished work
    stamp = run.policy("baseline", 0, "push_buttons") / "model.safetensors"
    mtime = stamp.stat().st_mtime
    unit = next(run.evaluation("lambda_10", 1).glob("episodes/push_buttons/*.json"))
    unit_mtime = unit.stat().st_mtime
    reproduce(config, log=lambda *_: None)
    assert stamp.stat().st_mtime == mtime and unit.stat().st_mtime == unit_mtime
    # wall time per stage, summed over both invocations
    timings = json.loads((run.root / "timings.json").read_text())
    assert timings["invocations"] == 2 and {"collect_s", "train_s", "evaluate_s"} <= set(timings["totals"])
    assert "All 2 invocation(s)" in (report / "README.md").read_text()

    # a new eril whose policy computes the same features to other last bits keeps the predictor
    # trained on them (and the fine-tunings from it)
    internal = run.predictor("internal", "push_buttons") / "config.json"
    internal_mtime = internal.stat().st_mtime
    forward = ObjectFramePolicy.forward

    def forward_other_bits(self, batch):
        out = forward(self, batch)
        return dataclasses.replace(out, features=out.features * (1 + 1e-6))

    monkeypatch.setattr(ObjectFramePolicy, "forward", forward_other_bits)
    reproduce(config, log=lambda *_: None)
    assert internal.stat().st_mtime == internal_mtime and stamp.stat().st_mtime == mtime
    monkeypatch.undo()

    # a checkpoint made by other settings (an older eril's resume key) is refused with what to do
    tuned = run.policy("lambda_10", 0, "push_buttons") / "config.json"
    meta = json.loads(tuned.read_text())
    meta["finetune_config"]["lr"] = 0.5
    tuned.write_text(json.dumps(meta))
    with pytest.raises(ResumeError, match="Move that checkpoint's directory out of the run"):
        reproduce(config, log=lambda *_: None)

    # the quick run's report is labelled a smoke test and claims no reduction
    quick = write_report(replace(config, quick=True), run.root, {})
    text = (quick / "README.md").read_text()
    assert "smoke test, not evidence" in text and "none is claimed" in text
    assert "lowers work by" not in text and "raises work by" not in text


def test_reproduce_runs_the_paper_with_the_visual_policy(tmp_path):
    """`eril reproduce --policy rvt`: clouds are collected, one multi-task model per training seed
    (and per data-efficiency point) is trained, fine-tuned per task and evaluated from pixels."""
    config = ReproduceConfig(
        out=str(tmp_path / "run"),
        tasks=["push_buttons", "reach_and_drag"],
        demos=6,
        eval_episodes=1,
        train_seeds=1,
        side_episodes=1,
        lambdas=[10.0],
        formulations=["fixed"],
        policy="rvt",
        counterfactuals=1,
        data_efficiency=[3, 6],
        data_efficiency_episodes=1,
        workers=1,
        predictor=PredictorConfig(max_epochs=20, patience=20),
        bc=BCConfig(max_epochs=2, patience=2, policy_settings={"point_cloud_points": 512}),
        finetune=FinetuneConfig(max_epochs=1, patience=1),
    )
    report = reproduce(config, log=lambda *_: None)
    assert (report / "table2_main.md").exists() and (report / "data_efficiency.md").exists()
    run = RunLayout(config.out)
    meta = json.loads((run.policy("baseline", 0, "reach_and_drag") / "config.json").read_text())
    assert meta["policy_type"] == "rvt" and meta["multitask"] == config.tasks
    assert json.loads((run.policy("lambda_10", 0, "push_buttons") / "config.json").read_text())["policy_type"] == "rvt"
    info = json.loads(run.eval_info("lambda_10", 0).read_text())
    assert {r["task"] for r in info["per_episode"]} == set(config.tasks)


def test_settings_are_overridden_from_the_command_line_with_checked_types():
    config = ReproduceConfig().with_overrides(["lambdas=[0.0, 10.0]", "eval_episodes=50", "data_efficiency=[100]"])
    assert config.lambdas == [0.0, 10.0] and config.eval_episodes == 50 and config.data_efficiency == [100]
    assert set(variants(config)) >= {"baseline", "lambda_0", "lambda_10"} and "lambda_5" not in variants(config)
    # a stage's setting (a resumed run keeps the fine-tuning schedule it was started with)
    nested = ReproduceConfig().with_overrides(["finetune.max_epochs=300", "predictor.lr=0.001"])
    assert nested.finetune.max_epochs == 300 and nested.finetune.patience == ReproduceConfig().finetune.patience
    assert nested.predictor.lr == 0.001
    for bad, message in [
        ("nope=1", "NAME one of"),
        ("eval_episodes", "NAME one of"),
        ("lambdas=3", "not a list"),
        ("eval_episodes=1.5", "must be an integer"),
        ('eval_episodes="many"', "not a int"),
        ("train_seeds=0", "at least 1"),
        ("finetune.nope=1", "NAME one of"),
        ("finetune.max_epochs=0", "at least 1"),
        ("bc.lr=[1]", "not a float"),
    ]:
        with pytest.raises(ErilError, match=message):
            ReproduceConfig().with_overrides([bad])
