"""Paired comparison of two eval_info.json: matching, refusals, paired vs unpaired work, the CLI."""

import json

import numpy as np
import pytest

from eril.evaluate.compare import CompareError, compare_evaluations, compare_paths, load_evaluations, markdown


def record(task, episode, seed, success, work, digest="", variation=None):
    return {
        "task": task,
        "episode": episode,
        "seed": seed,
        "variation": episode % 3 if variation is None else variation,
        "success": success,
        "work_J": work,
        "n_key_actions": 3,
        "n_steps": 100,
        "invalid_action": None,
        "wall_s": 0.1,
        "work_per_key_action": [work / 3] * 3,
        "initial_state_sha256": digest,
    }


def info(records):
    return {"per_episode": records, "per_task": {}, "aggregated": {}, "config": {}}


def scene_works(n, rng):
    return 60 + rng.gamma(2.0, 20.0, size=n)  # scene-to-scene spread much larger than the effect


def test_paired_difference_resolves_what_the_unpaired_means_hide():
    rng = np.random.default_rng(0)
    works = scene_works(80, rng)
    success_a = rng.random(80) < 0.7
    success_b = rng.random(80) < 0.7
    a = info([record("t", e, 1000 + e, bool(success_a[e]), works[e]) for e in range(80)])
    # B saves 3 % on every scene it solves, up to a little noise
    b = info([record("t", e, 1000 + e, bool(success_b[e]), 0.97 * works[e] + rng.normal(0, 0.3)) for e in range(80)])
    result = compare_evaluations([a], [b])
    row = result["per_task"]["t"]
    both = success_a & success_b
    assert row["n"] == 80 and row["n_both"] == int(both.sum())
    pw = row["paired_work"]
    assert pw.diff_pct.value == pytest.approx(-3.0, abs=0.3)
    assert pw.diff_pct.hi < 0 and pw.diff_J.hi < 0  # resolved: the interval excludes 0
    # the unpaired means cover different episodes: their intervals overlap widely
    assert row["work_a"].n == int(success_a.sum()) and row["work_b"].n == int(success_b.sum())
    assert row["work_a"].lo < row["work_b"].hi and row["work_b"].lo < row["work_a"].hi
    assert row["success_a"].value == pytest.approx(100 * success_a.mean())
    assert row["success_diff"].value == pytest.approx(100 * (success_b.mean() - success_a.mean()))
    text = markdown(result)
    assert "| Average |" in text and "paired over the" in text and "averaged over 1 tasks" in text


def test_no_effect_is_said_plainly_and_tasks_without_common_success_are_named():
    rng = np.random.default_rng(1)
    works = scene_works(40, rng)
    a = info(
        [record("t", e, e, True, works[e]) for e in range(40)]
        + [record("never", e, 50 + e, False, 9.0) for e in range(5)]
    )
    b = info(
        [record("t", e, e, True, works[e] + rng.normal(0, 2)) for e in range(40)]
        + [record("never", e, 50 + e, False, 9.0) for e in range(5)]
    )
    result = compare_evaluations([a], [b])
    assert result["average"]["tasks"] == ["never", "t"] and result["average"]["work_tasks"] == ["t"]
    assert result["per_task"]["never"]["paired_work"] is None and result["per_task"]["never"]["work_a"] is None
    assert result["average"]["paired_work"].diff_J.includes(0.0)
    text = markdown(result)
    assert "interval includes 0" in text and "left out, fewer than 2 episodes both solved: never" in text
    never = [line for line in text.splitlines() if line.startswith("| never |")][0]
    assert "0.0 [0.0, 43.4]" in never  # success 0 with its interval, no work figure


def test_a_task_with_a_single_pair_stays_out_of_the_average():
    rng = np.random.default_rng(3)
    works = scene_works(30, rng)
    a = info([record("t", e, e, True, works[e]) for e in range(30)] + [record("once", 0, 77, True, 100.0)])
    b = info(
        [record("t", e, e, True, works[e] + rng.normal(0, 1)) for e in range(30)] + [record("once", 0, 77, True, 130.0)]
    )
    result = compare_evaluations([a], [b])
    once = result["per_task"]["once"]["paired_work"]
    assert once.diff_pct.value == pytest.approx(30.0) and "no interval" in once.diff_pct.fmt()
    avg = result["average"]
    assert avg["work_tasks"] == ["t"] and avg["paired_work"].diff_J.tasks == ("t",)
    assert avg["work_a"].tasks == ("t",) and abs(avg["paired_work"].diff_pct.value) < 2  # the +30 % pair stays out


def test_episodes_are_matched_by_scene_not_by_position():
    a = info([record("t", e, 100 + e, True, 100.0 + e) for e in range(6)])
    # B's records in another order, plus two scenes A never saw: only the 6 shared count
    b = info([record("t", e, 100 + e, True, 90.0 + e) for e in reversed(range(6))] + [record("t", 9, 999, True, 1.0)])
    row = compare_evaluations([a], [b])["per_task"]["t"]
    assert row["n"] == 6 and row["paired_work"].diff_J.value == pytest.approx(-10.0)


def test_unmatched_seeds_and_changed_scenes_are_refused():
    a = info([record("t", e, e, True, 10.0) for e in range(4)])
    b = info([record("t", e, 1000 + e, True, 10.0) for e in range(4)])
    with pytest.raises(CompareError, match="share no scene seed.*same --seed"):
        compare_evaluations([a], [b])
    with pytest.raises(CompareError, match="share no task"):
        compare_evaluations([a], [info([record("u", 0, 0, True, 1.0)])])
    digest_a = info([record("t", 0, 5, True, 10.0, digest="aa")])
    digest_b = info([record("t", 0, 5, True, 10.0, digest="bb")])
    with pytest.raises(CompareError, match="different initial scenes"):
        compare_evaluations([digest_a], [digest_b])


def test_training_seeds_pair_seed_with_seed(tmp_path):
    for variant, factor in (("a", 1.0), ("b", 0.95)):
        for s in range(3):
            path = tmp_path / variant / f"seed_{s}" / "eval_info.json"
            path.parent.mkdir(parents=True)
            recs = [record("t", e, 1000 * s + e, True, 100.0 + 10 * s + e) for e in range(20)]
            for r in recs:
                r["work_J"] *= factor
            path.write_text(json.dumps(info(recs)))
    a, b = load_evaluations(tmp_path / "a"), load_evaluations(tmp_path / "b")
    assert len(a) == len(b) == 3
    result = compare_evaluations(a, b)
    assert result["seeds"] == 3 and result["per_task"]["t"]["n"] == 60
    assert result["average"]["paired_work"].diff_pct.value == pytest.approx(-5.0)
    assert result["average"]["paired_work"].diff_J.seeds == 3
    # a single-seed B pairs with seed 0 of A only
    assert compare_evaluations(a, b[:1])["per_task"]["t"]["n"] == 20


def test_cli_compare_writes_tables_and_refuses_with_one_line(tmp_path, capsys):
    from eril.cli import main

    for name, base in (("a", 100.0), ("b", 98.0)):
        (tmp_path / name).mkdir()
        recs = [record("t", e, e, True, base + e) for e in range(10)]
        (tmp_path / name / "eval_info.json").write_text(json.dumps(info(recs)))
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "Δ work [J], paired" in out and "-2.0 [-2.0, -2.0]" in out
    assert json.loads((tmp_path / "cmp" / "compare.json").read_text())["per_task"]["t"]["n_both"] == 10
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "eval_info.json").write_text(json.dumps(info([record("t", 0, 777, True, 1.0)])))
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "share no scene seed" in err[0]
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "eval_info.json").write_text("{not json")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "d")]) == 2
    assert "eval_info.json" in capsys.readouterr().err
    with pytest.raises(CompareError, match="no eval_info.json"):
        compare_paths(tmp_path / "a", tmp_path / "nothing")
