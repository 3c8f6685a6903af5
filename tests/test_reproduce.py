"""The whole pipeline on one task, tiny: every stage runs and the report has the paper's tables."""

import json

from eril.finetune.finetune import FinetuneConfig
from eril.policy.train import BCConfig
from eril.predictor.train import PredictorConfig
from eril.report.tables import latex_table, markdown_table
from eril.reproduce import ReproduceConfig, reproduce, variants


def test_tables_render():
    md = markdown_table(["Task", "MAE [J]"], [["Close Jar", 1.2345], ["Average", 1.2345]], digits=3)
    assert "| Close Jar | 1.234 |" in md or "| Close Jar | 1.235 |" in md
    tex = latex_table(["Task", "Rel. [%]"], [["a_b", 5.0], ["Average", 5.0]], "cap", "tab:x")
    assert "\\midrule" in tex and "a\\_b" in tex and "Rel. [\\%]" in tex


def test_reproduce_end_to_end(tmp_path):
    config = ReproduceConfig(
        out=str(tmp_path / "run"),
        tasks=["push_buttons"],
        demos=8,
        eval_episodes=2,
        repeats=1,
        lambdas=[10.0],
        workers=1,
        predictor=PredictorConfig(max_epochs=60, patience=60),
        bc=BCConfig(max_epochs=60, patience=60),
        finetune=FinetuneConfig(max_epochs=5, patience=5),
    )
    report = reproduce(config, log=lambda *_: None)
    for name in ("table1_predictor", "table2_main", "table3_filtering", "lambda_sensitivity", "internal_features"):
        assert (report / f"{name}.md").exists() and (report / f"{name}.tex").exists()
    assert (report / "lambda_sensitivity.png").stat().st_size > 1000
    summary = json.loads((report / "summary.json").read_text())
    assert set(summary["average"]) >= {"success_base", "success_ours", "work_base", "work_ours", "reduction_pct"}
    for name in variants(config):
        info = json.loads((tmp_path / "run" / "eval" / name / "repeat_0" / "eval_info.json").read_text())
        assert len(info["per_episode"]) == 2
    # resuming does not redo finished work
    stamp = (tmp_path / "run" / "policies" / "baseline" / "push_buttons" / "model.safetensors").stat().st_mtime
    reproduce(config, log=lambda *_: None)
    assert (tmp_path / "run" / "policies" / "baseline" / "push_buttons" / "model.safetensors").stat().st_mtime == stamp
