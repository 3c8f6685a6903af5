import json

import pytest

from eril.cli import main
from eril.errors import ErilError
from eril.report.curve import parse_points, success_curve


def _policy(tmp_path, elapsed_s):
    d = tmp_path / "policy" / "close_jar"
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"train": {"history": {"elapsed_s": elapsed_s}}}))
    return tmp_path / "policy"


def _evaluation(path, successes: dict[str, list[bool]]):
    path.mkdir(parents=True)
    per_episode = [
        {"task": task, "episode": i, "seed": 100 + i, "variation": 0, "success": s}
        for task, values in successes.items()
        for i, s in enumerate(values)
    ]
    (path / "eval_info.json").write_text(json.dumps({"per_episode": per_episode}))
    return str(path)


def test_every_point_is_read_on_the_scenes_all_evaluations_hold(tmp_path, capsys):
    policy = _policy(tmp_path, [60.0, 120.0, 180.0, 240.0])
    early = _evaluation(tmp_path / "e2", {"a": [True, False], "b": [False, False]})
    # The final model was evaluated on more scenes: only the first two per task are compared.
    final = _evaluation(tmp_path / "final", {"a": [True, True, False, False], "b": [True, False, True, True]})
    points = success_curve({"run": (policy, [("2", early), ("final", final)])})
    assert [(p.epochs, p.minutes) for p in points] == [(2, 2.0), (4, 4.0)]
    assert points[0].per_task == {"a": 50.0, "b": 0.0} and points[0].success.value == 25.0
    assert points[1].per_task == {"a": 100.0, "b": 50.0} and points[1].success.value == 75.0
    assert points[1].success.lo < 75.0 < points[1].success.hi

    out = tmp_path / "curve"
    assert main(["curve", "--out", str(out), "--curve", "run", str(policy), f"2={early}", f"final={final}"]) == 0
    assert "| run | 4 | 4.0 | 75.0 [" in (out / "curve.md").read_text()
    assert (out / "curve.png").stat().st_size > 0 and len(json.loads((out / "curve.json").read_text())["points"]) == 2


def test_a_curve_point_names_epochs_within_the_training(tmp_path):
    policy = _policy(tmp_path, [60.0, 120.0])
    ev = _evaluation(tmp_path / "e", {"a": [True]})
    with pytest.raises(ErilError, match="EPOCHS=EVAL_DIR"):
        parse_points(["5:" + ev])
    with pytest.raises(ErilError, match="3 epochs, but the training record has 2"):
        success_curve({"run": (policy, [("3", ev)])})
    other = _evaluation(tmp_path / "other", {"b": [True]})
    with pytest.raises(ErilError, match="share no scene"):
        success_curve({"run": (policy, [("1", ev), ("2", other)])})
