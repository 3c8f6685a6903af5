"""Evaluation rollouts on push_buttons with a real behaviour-cloned policy checkpoint."""

import json
from pathlib import Path

import numpy as np
import pytest

from eril.data.collect import episode_seed
from eril.errors import ErilError
from eril.evaluate import EpisodeResult, EvaluationError, eval_seed, evaluate, run_episode, summarize
from eril.evaluate.rollout import REPEAT_STRIDE, eval_variation, markdown_table, unit_path
from eril.policy.checkpoint import PolicyCheckpointError
from eril.tasks import TASK_NAMES
from eril.tasks.env import TaskEnv

TASK = "push_buttons"


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """12 real push_buttons demos."""
    from eril.data.collect import CollectConfig, collect

    root = tmp_path_factory.mktemp("eval")
    collect(CollectConfig(tasks=[TASK], demos=12, out=str(root / "ds"), shard_size=6), command="test")
    return root


def train(demos, name: str, **bc) -> "Path":
    """demos/<name>/push_buttons/: the default policy behaviour-cloned on the 12 demos."""
    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.policy.run import train_task_policy
    from eril.policy.train import BCConfig

    frame = load_key_actions(demos / "ds")
    info = read_info(demos / "ds")
    train_task_policy(frame, info["tasks"][TASK], TASK, demos / name / TASK, BCConfig(**bc))
    return demos / name


@pytest.fixture(scope="module")
def policy_dir(demos):
    """policy_dir/push_buttons/: a policy behaviour-cloned on 12 real demos."""
    return train(demos, "policies", max_epochs=300)


@pytest.fixture(scope="module")
def evaluated(policy_dir, tmp_path_factory):
    """One resumable evaluation of 6 episodes in units of 2, and where it was written."""
    out = tmp_path_factory.mktemp("eval_out")
    info = evaluate(policy_dir, [TASK], episodes=6, seed=0, out=out, unit_size=2)
    return info, out


def without_wall_time(info: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in info["per_episode"]]


def result(task: str, success: bool, work: float, invalid: str | None = None) -> EpisodeResult:
    return EpisodeResult(task, 0, 0, 0, success, work, 3, 100, invalid, 0.1, [work / 3] * 3)


class ScriptedPolicy:
    """Replays the task's demo waypoints: a perfect policy, to check what an episode records."""

    def __init__(self, env: TaskEnv):
        self.env, self.actions = env, []

    def reset(self) -> None:
        self.actions = []

    def select_action(self, observation, variation, k):
        if k == 0:
            self.actions = [np.concatenate([*wp.pose(), [0.0, 1.0]]) for wp in self.env.task.waypoints(self.env.sim)]
        return self.actions[k]


# ------------------------------------------------------------------ seeds
def test_eval_seeds_differ_from_training_seeds():
    for task in TASK_NAMES:
        train = {episode_seed(s, task, e) for s in range(3) for e in range(200)}
        evals = {eval_seed(s, task, e) for s in range(3) for e in range(200)}
        assert len(evals) == 600 and not train & evals
    repeated = {eval_seed(REPEAT_STRIDE, TASK, e) for e in range(200)}
    assert not repeated & {eval_seed(0, TASK, e) for e in range(200)}


def test_eval_seeds_come_from_the_task_name_not_its_place_in_the_registry(monkeypatch):
    import eril.tasks.registry as registry

    before = {t: eval_seed(0, t, 7) for t in TASK_NAMES}
    # a 13th task inserted at the front must reseed no other task
    monkeypatch.setattr(registry, "TASK_NAMES", ["a_new_task", *TASK_NAMES])
    assert {t: eval_seed(0, t, 7) for t in TASK_NAMES} == before
    assert eval_seed(0, "a_new_task", 7) not in before.values()
    # pinned: changing the derivation would silently change every published evaluation
    assert eval_seed(0, "push_buttons", 0) == 3408963683


def test_variations_are_drawn_at_random_and_in_range():
    variations = [eval_variation(TASK, eval_seed(0, TASK, e)) for e in range(200)]
    assert min(variations) >= 0 and max(variations) < 50
    assert len(set(variations)) > 30
    assert variations != [e % 50 for e in range(200)]  # not the training demos' round robin


# ------------------------------------------------------------------ summaries
def test_work_is_averaged_over_successful_episodes_only():
    results = [
        result("a", True, 100.0),
        result("a", True, 120.0),
        result("a", False, 5000.0),  # a long failed episode must not count
        result("a", False, 900.0, invalid="InvalidActionError: out of reach"),
        result("b", True, 50.0),
        result("c", False, 300.0),
    ]
    summary = summarize(results)
    a = summary["per_task"]["a"]
    assert a["pc_success"] == 50.0 and a["n_episodes"] == 4 and a["n_success"] == 2
    assert a["avg_work_J"] == pytest.approx(110.0) and a["std_work_J"] == pytest.approx(10.0)
    assert a["invalid_actions"] == 1 and a["avg_key_actions"] == 3.0
    assert summary["per_task"]["c"]["avg_work_J"] is None
    agg = summary["aggregated"]
    assert agg["pc_success"] == pytest.approx((50.0 + 100.0 + 0.0) / 3)
    assert agg["avg_work_J"] == pytest.approx((110.0 + 50.0) / 2)  # task c has no success: skipped
    assert agg["tasks_without_success"] == ["c"]
    assert agg["n_episodes"] == 6 and agg["n_success"] == 3


def test_summaries_carry_intervals_and_the_tasks_they_cover():
    results = [result("a", True, 100.0), result("a", False, 10.0), result("c", False, 300.0)]
    summary = summarize(results)
    a, c = summary["per_task"]["a"], summary["per_task"]["c"]
    assert a["pc_success_ci"] == pytest.approx([9.45, 90.55], abs=0.01)  # Wilson, 1 of 2
    assert a["avg_work_J"] == 100.0 and a["avg_work_J_ci"] is None  # one success: no interval
    assert c["pc_success"] == 0.0 and c["pc_success_ci"][0] == 0.0 and c["pc_success_ci"][1] > 50
    assert c["avg_work_J"] is None and c["avg_work_J_ci"] is None
    agg = summary["aggregated"]
    assert agg["pc_success_tasks"] == ["a", "c"] and agg["avg_work_J_tasks"] == ["a"]
    assert agg["pc_success_ci"][0] <= agg["pc_success"] <= agg["pc_success_ci"][1]
    table = markdown_table(summary)
    assert "| c | 1 | 0.0 [0.0, 79.3] | - |" in table and "left out: c" in table


class NaNPolicy:
    """Proposes NaN targets: every episode ends at its first key action, never a success."""

    def reset(self) -> None:
        pass

    def select_action(self, observation, variation, k):
        return np.full(9, np.nan)


# ------------------------------------------------------------------ rollouts
def test_a_policy_that_never_succeeds_gets_0_with_an_interval_and_no_work():
    env = TaskEnv(TASK)
    try:
        results = [run_episode(env, NaNPolicy(), TASK, episode=e, seed=0) for e in range(4)]
    finally:
        env.close()
    assert all(not r.success and r.invalid_action for r in results)
    s = summarize(results)["per_task"][TASK]
    assert s["pc_success"] == 0.0 and s["pc_success_ci"] == pytest.approx([0.0, 48.99], abs=0.01)
    assert s["avg_work_J"] is None and s["avg_work_J_ci"] is None and s["invalid_actions"] == 4


def test_two_policies_meet_identical_initial_states(demos, evaluated):
    info_a, _ = evaluated
    other = train(demos, "policies_b", max_epochs=40, seed=1)  # another, worse policy
    info_b = evaluate(other, [TASK], episodes=6, seed=0, unit_size=3)
    a, b = info_a["per_episode"], info_b["per_episode"]
    assert info_a["config"]["checkpoint_sha256"] != info_b["config"]["checkpoint_sha256"]
    for ra, rb in zip(a, b, strict=True):
        assert (ra["episode"], ra["seed"], ra["variation"]) == (rb["episode"], rb["seed"], rb["variation"])
        assert len(ra["initial_state_sha256"]) == 64 and ra["initial_state_sha256"] == rb["initial_state_sha256"]
    assert len({r["initial_state_sha256"] for r in a}) == 6  # and every episode is another scene
    assert [r["work_per_key_action"] for r in a] != [r["work_per_key_action"] for r in b]  # different policies


def test_an_episode_records_success_and_work():
    env = TaskEnv(TASK)
    try:
        r = run_episode(env, ScriptedPolicy(env), TASK, episode=3, seed=0)
    finally:
        env.close()
    assert r.success and r.invalid_action is None
    assert r.seed == eval_seed(0, TASK, 3) and r.variation == eval_variation(TASK, r.seed)
    assert r.n_key_actions == len(r.work_per_key_action) == 2 * (r.variation % 3 + 1)  # above + press, per button
    assert all(w > 0 for w in r.work_per_key_action)
    assert r.work_J == pytest.approx(sum(r.work_per_key_action)) and r.n_steps > 0


def test_evaluate_writes_eval_info_and_table(evaluated):
    info, out = evaluated
    assert json.loads((out / "eval_info.json").read_text()) == info
    records = info["per_episode"]
    assert [r["episode"] for r in records] == list(range(6))
    for r in records:
        assert r["work_J"] == pytest.approx(sum(r["work_per_key_action"]))
        assert r["n_key_actions"] <= 25 and (r["success"] or r["invalid_action"] or r["n_key_actions"] == 25)
    task = info["per_task"][TASK]
    successes = [r["work_J"] for r in records if r["success"]]
    assert task["n_success"] == len(successes) and task["pc_success"] == pytest.approx(100 * len(successes) / 6)
    assert task["pc_success_ci"][0] <= task["pc_success"] <= task["pc_success_ci"][1]
    assert task["avg_work_J"] == (pytest.approx(np.mean(successes)) if successes else None)
    assert info["config"]["episodes"] == 6 and info["config"]["eril_version"]
    assert TASK in (out / "table.md").read_text()


def test_evaluate_is_reproducible_with_two_workers(policy_dir, evaluated):
    info, _ = evaluated
    again = evaluate(policy_dir, [TASK], episodes=6, seed=0, workers=2, unit_size=3)
    assert without_wall_time(again) == without_wall_time(info)
    assert again["per_task"] == info["per_task"]


def test_resume_skips_finished_units(policy_dir, evaluated, tmp_path):
    info, out = evaluated
    copy = tmp_path / "out"
    for unit in (0, 2, 4):
        src = unit_path(out, TASK, unit, unit + 2)
        dst = unit_path(copy, TASK, unit, unit + 2)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(src.read_text())
    unit_path(copy, TASK, 2, 4).unlink()  # as if interrupted while running episodes 2-3
    kept = unit_path(copy, TASK, 4, 6)
    data = json.loads(kept.read_text())
    data["episodes"][0]["work_J"] = 12345.0  # a finished unit is read back, not rerun
    kept.write_text(json.dumps(data))

    resumed = evaluate(policy_dir, [TASK], episodes=6, seed=0, out=copy, unit_size=2)
    assert unit_path(copy, TASK, 2, 4).exists()
    assert resumed["per_episode"][4]["work_J"] == 12345.0
    resumed["per_episode"][4]["work_J"] = info["per_episode"][4]["work_J"]
    assert without_wall_time(resumed) == without_wall_time(info)

    with pytest.raises(EvaluationError, match="another evaluation"):  # other seeds, same --out
        evaluate(policy_dir, [TASK], episodes=6, seed=1, out=copy, unit_size=2)


def test_units_of_the_same_weights_and_scenes_are_reused_not_rolled_out(policy_dir, evaluated, tmp_path):
    """A copy of a checkpoint (a fine-tuning that kept the pretrained weights) gets the earlier
    evaluation's episodes; other scenes are rolled out (the settings hold the weights' digest too)."""
    import shutil

    info, out = evaluated
    same = tmp_path / "same"
    shutil.copytree(policy_dir, same)
    unit = unit_path(out, TASK, 0, 2)
    marked = json.loads(unit.read_text())
    marked["episodes"][0]["work_J"] = 54321.0  # proves the episode was copied, not rolled out
    unit.write_text(json.dumps(marked))
    try:
        again = evaluate(same, [TASK], episodes=6, seed=0, out=tmp_path / "b", unit_size=2, reuse_from=[out])
    finally:
        marked["episodes"][0]["work_J"] = info["per_episode"][0]["work_J"]
        unit.write_text(json.dumps(marked))
    assert again["config"]["reused_episodes"] == 6 and again["per_episode"][0]["work_J"] == 54321.0
    assert json.loads(unit_path(tmp_path / "b", TASK, 0, 2).read_text())["reused_from"] == str(unit)
    resumed = evaluate(same, [TASK], episodes=6, seed=0, out=tmp_path / "b", unit_size=2)
    assert resumed["config"]["reused_episodes"] == 6  # read back from its own units, still counted
    other_scenes = evaluate(same, [TASK], episodes=2, seed=0, repeat=1, unit_size=2, reuse_from=[out])
    assert other_scenes["config"]["reused_episodes"] == 0


def test_a_unit_holding_other_episodes_than_its_name_is_refused(policy_dir, evaluated, tmp_path, capsys):
    _, out = evaluated
    copy = tmp_path / "out"
    for unit in (0, 2, 4):
        dst = unit_path(copy, TASK, unit, unit + 2)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(unit_path(out, TASK, unit, unit + 2).read_text())
    bad = unit_path(copy, TASK, 2, 4)
    data = json.loads(bad.read_text())
    data["episodes"] = [dict(data["episodes"][0], episode=2 + i) for i in range(17)]  # 17 records for 2 episodes
    bad.write_text(json.dumps(data))
    with pytest.raises(EvaluationError, match=f"{bad}.*holds 17 episode records.*2..3") as err:
        evaluate(policy_dir, [TASK], episodes=6, seed=0, out=copy, unit_size=2)
    assert "delete" in str(err.value)
    bad.write_text('{"settings": {"seed": 0}, "episo')  # truncated by a crash
    with pytest.raises(EvaluationError, match="not a readable evaluation unit"):
        evaluate(policy_dir, [TASK], episodes=6, seed=0, out=copy, unit_size=2)
    # from the command line: one line naming the file, no traceback
    from eril.cli import main

    cli_out = tmp_path / "cli"
    corrupt = unit_path(cli_out, TASK, 0, 5)  # the CLI evaluates in units of 5
    corrupt.parent.mkdir(parents=True)
    corrupt.write_text("{not json")
    args = ["evaluate", "--policy", str(policy_dir), "--tasks", TASK, "--episodes", "5", "--out", str(cli_out)]
    assert main(args) == 2
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert len(err_lines) == 1 and str(corrupt) in err_lines[0] and "not a readable evaluation unit" in err_lines[0]


def test_repeats_use_fresh_episodes(policy_dir, evaluated):
    info, _ = evaluated
    repeat = evaluate(policy_dir, [TASK], episodes=2, seed=0, repeat=1)
    assert [r["seed"] for r in repeat["per_episode"]] == [eval_seed(REPEAT_STRIDE, TASK, e) for e in range(2)]
    assert not {r["seed"] for r in repeat["per_episode"]} & {r["seed"] for r in info["per_episode"]}


# ------------------------------------------------------------------ errors
def test_bad_tasks_and_checkpoints_give_clear_errors(policy_dir, tmp_path):
    with pytest.raises(ErilError, match="valid tasks"):
        evaluate(policy_dir, ["push_button"], episodes=1)
    with pytest.raises(EvaluationError, match="no policy checkpoint for \\['close_jar'\\]"):
        evaluate(policy_dir, [TASK, "close_jar"], episodes=1)
    broken = tmp_path / TASK
    broken.mkdir()
    (broken / "model.safetensors").write_bytes((policy_dir / TASK / "model.safetensors").read_bytes())
    (broken / "config.json").write_text(json.dumps({"format_version": "eril-policy/0"}))
    with pytest.raises(PolicyCheckpointError, match="policy format"):
        evaluate(tmp_path, [TASK], episodes=1)
    with pytest.raises(EvaluationError, match="at least 1"):
        evaluate(policy_dir, [TASK], episodes=0)


def test_checkpoints_for_another_task_or_another_state_layout_are_refused(policy_dir, tmp_path, monkeypatch):
    import shutil

    swapped = tmp_path / "swapped"
    shutil.copytree(policy_dir / TASK, swapped / "turn_tap")
    with pytest.raises(EvaluationError, match="trained for 'push_buttons', not 'turn_tap'"):
        evaluate(swapped, ["turn_tap"], episodes=1)
    # a checkpoint trained on a dataset collected before the task's state changed (as
    # /work/data/d50 was): the environment now observes other entries than the policy learnt
    from eril.tasks.registry import task_class

    cls = task_class(TASK)
    now = cls().low_dim_names()
    monkeypatch.setattr(cls, "low_dim_names", lambda self: [n for n in now if not n.startswith("task_root.")])
    with pytest.raises(EvaluationError, match=r"trained on a \d+-entry task state.*re-collect the dataset"):
        evaluate(policy_dir, [TASK], episodes=1)


def test_cli_evaluates_and_records_videos(policy_dir, tmp_path, capsys):
    from eril.cli import main

    out = tmp_path / "cli"
    assert (
        main(
            [
                "evaluate",
                "--policy",
                str(policy_dir),
                "--tasks",
                "push_buttons",
                "--episodes",
                "2",
                "--videos",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "average success" in capsys.readouterr().out
    videos = sorted((out / "videos" / "push_buttons").glob("*.mp4"))
    assert [v.name for v in videos] == ["episode_0000.mp4"] and videos[0].stat().st_size > 5000


def test_refined_rollouts_are_paired_and_keyed_on_the_refinement(demos, policy_dir, tmp_path):
    """--refine-predictor: the same scenes as the policy alone, and a resume with another trust
    region or another predictor is refused rather than mixed."""
    from eril.cli import main
    from eril.finetune.refine import RefineConfig

    predictors = tmp_path / "pred"
    args = ["train-predictor", str(demos / "ds"), "--out", str(predictors), "--max-epochs", "3", "--unfiltered"]
    assert main(args) == 0
    plain = evaluate(policy_dir, [TASK], episodes=2, seed=0)
    refine = RefineConfig(str(predictors / "unfiltered"), radius_m=0.01)
    out = tmp_path / "refined"
    info = evaluate(policy_dir, [TASK], episodes=2, seed=0, out=out, unit_size=2, refine=refine)
    assert [r["initial_state_sha256"] for r in info["per_episode"]] == [
        r["initial_state_sha256"] for r in plain["per_episode"]
    ]
    unit = json.loads(unit_path(out, TASK, 0, 2).read_text())
    assert unit["settings"]["refine"]["radius_m"] == 0.01 and unit["settings"]["refine"]["predictor_sha256"]
    with pytest.raises(ErilError, match="another evaluation"):
        other = RefineConfig(refine.predictor_dir)  # the default 2 cm trust region
        evaluate(policy_dir, [TASK], episodes=2, seed=0, out=out, unit_size=2, refine=other)
