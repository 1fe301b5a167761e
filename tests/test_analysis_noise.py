"""The fixed test goals against fresh goals: the gap, its binomial standard error and the summary."""

import math

import pandas as pd
import pytest

from study.analysis import noise


def _tables():
    evals = pd.DataFrame(
        [
            {"variant": "core", "seed": 3, "episode": 0, "success_rate": 0.0, "eval_episodes": 100},
            {"variant": "core", "seed": 3, "episode": 20, "success_rate": 0.9, "eval_episodes": 100},
            {"variant": "core", "seed": 10, "episode": 20, "success_rate": 0.5, "eval_episodes": 100},
            {"variant": "fa", "seed": 3, "episode": 20, "success_rate": 1.0, "eval_episodes": 100},
        ]
    )
    fresh = pd.DataFrame(
        {
            "variant": ["core", "core", "fa"],
            "seed": [3, 10, 3],
            "fresh_episodes": 1000,
            "fresh_successes": [880, 900, 1000],
            "fresh_success_rate": [0.88, 0.9, 1.0],
        }
    )
    return fresh, evals


def test_gap_against_the_last_evaluation_and_its_standard_error():
    g = noise.fresh_goal_gaps(*_tables()).set_index(["variant", "seed"])
    r = g.loc[("core", 3)]
    assert r["fixed_success_rate"] == 0.9 and r["gap"] == pytest.approx(0.02)
    assert r["binomial_se"] == pytest.approx(math.sqrt(0.88 * 0.12 / 100))
    assert r["gap_se"] == pytest.approx(math.sqrt(0.88 * 0.12 * (1 / 100 + 1 / 1000)))
    assert r["p_value"] > 0.5  # two points are well inside the error of 100 goals
    assert g.loc[("core", 10), "p_value"] < 1e-6  # 0.5 on the fixed goals against 0.9: not a typical sample
    assert g.loc[("fa", 3), "gap"] == 0 and g.loc[("fa", 3), "binomial_se"] == 0


def test_summary_per_variant_and_over_all_runs():
    s = noise.fresh_goal_summary(noise.fresh_goal_gaps(*_tables())).set_index("variant")
    assert list(s.index) == ["core", "fa", "all"]
    assert s.loc["all", "n_runs"] == 3 and s.loc["core", "n_beyond"] == 1
    assert s.loc["core", "rms_gap"] == pytest.approx(math.sqrt((0.02**2 + 0.4**2) / 2))
    assert s.loc["core", "max_abs_gap"] == pytest.approx(0.4)


def test_no_fresh_goals_yet():
    fresh, evals = _tables()
    assert noise.fresh_goal_gaps(fresh.iloc[:0], evals).empty
    assert noise.fresh_goal_summary(noise.fresh_goal_gaps(fresh.iloc[:0], evals)).empty
