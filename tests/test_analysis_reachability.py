"""Claim 6's reachability summary and the Wilson intervals (statsmodels); the check itself is a stage
(tests/test_stages.py)."""

import pandas as pd
import pytest

from study.analysis import reachability as reach


def test_summary_and_wilson():
    goals = pd.DataFrame(
        {
            "config": ["stock"] * 4 + ["paper_slide"] * 4,
            "reached": [True, True, True, True, True, False, True, True],
            "steps_to_reach": [3, 4, 5, 6, 2, float("nan"), 3, 3],
        }
    )
    s = reach.summarize(goals).set_index("config")
    assert s.loc["stock", "fraction"] == 1.0 and s.loc["stock", "n_goals"] == 4
    assert s.loc["paper_slide", "n_reached"] == 3 and s.loc["paper_slide", "median_steps"] == 3
    lo, hi = reach.wilson(1000, 1000)
    assert lo == pytest.approx(0.99617, abs=1e-4) and hi == 1.0
    lo, hi = reach.wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    lo_a, hi_a = reach.wilson_arrays([0.5, 1.0], [100, 1000])
    assert lo_a[0] == pytest.approx(lo) and lo_a[1] == pytest.approx(0.99617, abs=1e-4)


def test_summary_of_no_goals():
    s = reach.summarize(pd.DataFrame(columns=["config", "reached", "steps_to_reach"]))
    assert (s["n_goals"] == 0).all()
