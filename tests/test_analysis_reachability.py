"""The reachability check (claim 6) on a few goals, its summary and its cache."""

import pandas as pd
import pytest

from study.analysis import reachability as reach


@pytest.fixture(scope="module")
def goals():
    return reach.reachability(n_goals=4, steps=50)


def test_controller_reaches_sampled_goals_in_both_envs(goals):
    assert list(goals.columns) == list(reach.COLUMNS)
    assert (goals.groupby("config").size() == 4).all()
    assert goals["reached"].all()  # every FetchReach-v4 goal is within reach of the proportional controller
    assert (goals["min_distance"] < 0.05).all()
    stock = goals[goals.config == "stock"]
    slide = goals[goals.config == "paper_slide"]
    assert (stock["goal_x"].to_numpy() != slide["goal_x"].to_numpy()).all()  # the slide moved the robot


def test_summary_and_wilson(goals):
    s = reach.summarize(goals).set_index("config")
    assert s.loc["stock", "fraction"] == 1.0 and s.loc["stock", "n_goals"] == 4
    lo, hi = reach.wilson(1000, 1000)
    assert lo == pytest.approx(0.99617, abs=1e-4) and hi == 1.0
    lo, hi = reach.wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    lo_a, hi_a = reach.wilson_arrays([0.5, 1.0], [100, 1000])
    assert lo_a[0] == pytest.approx(lo) and lo_a[1] == pytest.approx(0.99617, abs=1e-4)


def test_cache_is_reused(tmp_path, goals):
    path = tmp_path / "reachability_goals.csv"
    goals.assign(goal_x=-1.0).to_csv(path, index=False)  # a marker the computation would never produce
    got = reach.cached(path, n_goals=4)
    assert (got["goal_x"] == -1.0).all()
    pd.DataFrame({"config": ["stock"]}).to_csv(path, index=False)  # wrong shape: recomputed
    got = reach.cached(path, n_goals=2, steps=30)
    assert len(got) == 4 and got["reached"].all()
