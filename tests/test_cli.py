import json

from eril.cli import main


def test_demo_prints_work_per_key_action(capsys, tmp_path):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "grasped box" in out and "released box" in out and "planned" in out
    record = json.loads((tmp_path / "demo.json").read_text())
    works = [k["work_J"] for k in record["key_actions"]]
    assert len(works) == 6 and all(w > 0 for w in works if w is not None)
    assert abs(sum(works) - record["trajectory_work_J"]) < 1e-9
