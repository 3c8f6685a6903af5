"""The measure-agreement table: Spearman against scipy's, on a synthetic frame and a real dataset."""

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

from eril import measures
from eril.data.dataset import load_key_actions
from eril.report.measures import agreement_section, mean_correlation_matrix, measure_agreement, spearman


def synthetic_frame(n: int = 40) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    work = rng.uniform(1, 50, size=n)
    frame = pd.DataFrame(
        {
            "task": ["a"] * (n // 2) + ["b"] * (n - n // 2),
            "episode_success": True,
            "counterfactual": False,
            "action_work": work,
            "action_positive_work": 0.3 * work,  # the same order: rho = 1
            "action_friction_loss": -work + rng.normal(0, 5, size=n),  # reversed, with noise
            "action_copper_loss": rng.uniform(0, 1, size=n),
            "action_work_free_space": np.round(work / 10),  # ties
            "action_work_contact": 0.0,  # constant: no rank order
        }
    )
    return frame


def test_spearman_matches_scipy_with_ties_and_constants():
    frame = synthetic_frame()
    names = measures.names()
    ours = spearman(frame, names)
    for a in names:
        for b in names:
            x, y = frame[measures.get(a).column], frame[measures.get(b).column]
            if x.nunique() == 1 or y.nunique() == 1:
                assert np.isnan(ours.loc[a, b])
            else:
                assert ours.loc[a, b] == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)


def test_agreement_per_task_and_on_average():
    frame = synthetic_frame()
    frame.loc[0, "counterfactual"] = True  # counterfactual and failed rows are left out
    frame.loc[1, "episode_success"] = False
    table = measure_agreement(frame)
    assert list(table["task"]) == ["a", "b", "mean"] and list(table["n"]) == [18, 20, 38]
    assert np.allclose(table["positive_work"], 1.0) and (table["friction_loss"] < -0.5).all()
    assert table["work_contact"].isna().all()
    kept = frame.iloc[2:20]
    expected = spearmanr(kept["action_work"], kept["action_copper_loss"]).statistic
    assert table.loc[0, "copper_loss"] == pytest.approx(expected, abs=1e-12)
    assert table.loc[2, "copper_loss"] == pytest.approx(table.loc[:1, "copper_loss"].mean())
    matrix = mean_correlation_matrix(frame)
    assert matrix.loc["work", "positive_work"] == pytest.approx(1.0) and np.isnan(matrix.loc["work", "work_contact"])


def test_section_on_a_real_dataset_writes_its_tables(small_dataset, tmp_path):
    frame = load_key_actions(small_dataset[0])
    text = agreement_section(frame, tmp_path)
    assert "rank agreement" in text and "Push Buttons" in text and "Mean over tasks" in text
    assert (tmp_path / "measure_agreement.md").read_text() == text
    assert "tab:measure_agreement" in (tmp_path / "measure_agreement.tex").read_text()
    table = measure_agreement(frame)
    values = table[[n for n in measures.names() if n != "work"]].to_numpy(dtype=float)
    assert np.nanmax(np.abs(values)) <= 1.0 + 1e-12
    assert table.loc[0, "work_free_space"] > 0.5  # most of push_buttons' work is free-space motion
