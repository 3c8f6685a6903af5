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


def test_unknown_task_lists_the_valid_ones(capsys):
    assert main(["demo", "--task", "open_door"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'open_door'" in err and "close_jar" in err and "turn_tap" in err


def test_task_demo_prints_work_and_writes_video(capsys, tmp_path):
    video = tmp_path / "demo.mp4"
    assert main(["demo", "--task", "push_buttons", "--variation", "2", "--seed", "1", "--video", str(video)]) == 0
    out = capsys.readouterr().out
    assert "press_button2" in out and "total work E =" in out and "success" in out
    assert video.stat().st_size > 10_000


def test_every_help_page_renders(capsys):
    """argparse formats help strings with %: a stray "95 % intervals" broke `eril --help`."""
    import argparse

    import pytest

    from eril.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for argv in [["--help"]] + [[name, "--help"] for name in commands]:
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 0, argv
    assert "reproduce" in capsys.readouterr().out
