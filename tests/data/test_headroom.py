"""Headroom: the share of episode work that small action changes save, from counterfactual rows."""

import numpy as np
import pandas as pd
import pytest

from eril.data.headroom import headroom_markdown, headroom_table, key_action_changes
from eril.data.schema import DatasetError


def _row(episode: int, k: int, work: float, perturbation, ignore_collisions: float = 0.0) -> dict:
    action = [0.3, 0.0, 0.9, 0.0, 1.0, 0.0, 0.0, 1.0, ignore_collisions]
    return {
        "task": "t",
        "episode": episode,
        "k": k,
        "action": action,
        "action_work": work,
        "counterfactual": True,
        "episode_success": True,
        "perturbation": list(perturbation),
    }


def _move(cm: float) -> list[float]:
    return [cm / 100, 0, 0, 0, 0, 0, 0, 0]


def test_sampled_and_first_order_savings_by_hand():
    ref = [0.0] * 8
    rows = pd.DataFrame(
        [
            # episode 0: a free-space key action (10 J) and a contact one (30 J)
            _row(0, 0, 10.0, ref),
            _row(0, 0, 8.0, _move(2)),  # saves 2 J
            _row(0, 0, 13.0, _move(2)),  # costs 3 J
            _row(0, 1, 30.0, ref, ignore_collisions=1.0),
            _row(0, 1, 26.0, _move(2), ignore_collisions=1.0),  # saves 4 J, in contact
            _row(0, 1, 31.0, [0, 0, 0.02, 0, 0, 0, 1.0, 0]),  # flips a flag: not counted
            # episode 1: one free-space key action whose perturbations only cost, one invalid
            _row(1, 0, 20.0, ref),
            _row(1, 0, 21.0, _move(2)),
            _row(1, 0, float("nan"), _move(2)),
            # an expert (non-counterfactual) row and a failed demo's rows are ignored
            {**_row(1, 0, 1.0, ref), "counterfactual": False},
            {**_row(2, 0, 1.0, ref), "episode_success": False},
            {**_row(2, 0, 0.0, _move(2)), "episode_success": False},
        ]
    )
    changes, refs = key_action_changes(rows)
    assert len(refs) == 3 and list(refs["free_space"]) == [True, False, True]
    assert sorted(changes["dW"].dropna()) == [-4.0, -2.0, 1.0, 3.0]
    table = headroom_table(rows)
    (line,) = table.to_dict("records")
    assert (line["kind"], line["size"], line["episodes"]) == ("position", 2.0, 2)
    # Free-space share of work: episode 0 10 / 40, episode 1 20 / 20.
    assert line["free_space"] == pytest.approx(100 * (0.25 + 1.0) / 2)
    # Sampled, free-space: episode 0 saves 2 of 40 J, episode 1 nothing.
    assert line["sampled_free"] == pytest.approx(100 * (2 / 40 + 0) / 2)
    # All key actions: episode 0 saves 2 + 4 of 40 J.
    assert line["sampled_all"] == pytest.approx(100 * (6 / 40 + 0) / 2)
    # First order: 2 mean |dW| per key action; episode 0 free: 2 * 2.5, episode 1: 2 * 1.
    assert line["first_order_free"] == pytest.approx(100 * (5 / 40 + 2 / 20) / 2)
    assert line["lower"] == pytest.approx(50.0)  # 2 of the 4 executed perturbations lowered work
    assert line["invalid"] == pytest.approx(20.0)  # 1 of 5
    assert "position 2 cm" in headroom_markdown(table)


def test_a_dataset_without_counterfactuals_is_refused(small_dataset):
    from eril.data.dataset import load_key_actions

    root, _ = small_dataset
    with pytest.raises(DatasetError, match="--counterfactuals"):
        headroom_table(load_key_actions(root))


def test_headroom_of_a_real_counterfactual_dataset(counterfactual_dataset):
    from eril.data.dataset import load_key_actions

    table = headroom_table(load_key_actions(counterfactual_dataset))
    assert set(table["kind"]) == {"position", "rotation"}
    assert set(table.loc[table["kind"] == "position", "size"]) <= {1.0, 2.0, 5.0}
    assert (table["episodes"] == 8).all()
    for column in ("sampled_free", "first_order_free", "sampled_all", "first_order_all"):
        assert np.isfinite(table[column]).all() and (table[column] >= 0).all()
    # Every key action's saving is part of "all": free-space savings cannot exceed them.
    assert (table["sampled_free"] <= table["sampled_all"] + 1e-9).all()
    # Real executions change work: some perturbation of some key action costs or saves work.
    assert (table["first_order_all"] > 0).any()


def test_headroom_cli_prints_and_writes_the_tables(counterfactual_dataset, tmp_path, capsys):
    from eril.cli import main

    out = tmp_path / "headroom.md"
    assert main(["headroom", str(counterfactual_dataset), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| turn_tap | position " in printed and "Mean over 1 tasks" in printed
    assert out.read_text() in printed
