"""Oscillation metrics on synthetic curves with known answers, and the binomial dispersion test."""

import math

import numpy as np
import pandas as pd
import pytest

from study.analysis import oscillation as osc


def test_flat_curve_has_no_oscillation():
    x = np.full(20, 0.9)
    assert osc.dispersion_iqr(x) == 0
    assert osc.short_term_risk(x) == 0
    assert osc.long_term_risk(x) == 0
    assert osc.n_drops(x) == 0
    t = osc.dispersion_test(x, 100, 0)
    assert t.p_value == 1.0 and t.excess_sd == 0.0 and t.variance_ratio == 0.0


def test_single_drop_of_known_size():
    x = np.array([1.0] * 10 + [0.7] * 11)  # 20 differences, one of -0.3
    # worst 20% of 20 drops = 4 values: 0.3, 0, 0, 0
    assert osc.short_term_risk(x) == pytest.approx(0.3 / 4)
    assert osc.short_term_risk(x, tail=0.05) == pytest.approx(0.3)
    # drawdown: 0 for 10 points, 0.3 for 11; worst 20% of 21 = 5 values, all 0.3
    assert osc.long_term_risk(x) == pytest.approx(0.3)
    assert osc.n_drops(x) == 1
    assert list(osc.drop_indices(x)) == [10]
    assert osc.dispersion_iqr(x) == 0  # 19 of 20 differences are 0


def test_drop_of_exactly_ten_points_counts():
    x = np.array([0.9, 0.8, 0.8, 0.71])
    assert osc.n_drops(x) == 1  # 0.9 -> 0.8 counts despite float rounding; 0.8 -> 0.71 does not


def test_monotone_curve():
    x = np.linspace(0, 1, 11)
    assert osc.short_term_risk(x) == pytest.approx(-0.1)  # the worst step is still a rise
    assert osc.long_term_risk(x) == 0
    assert osc.dispersion_iqr(x) == pytest.approx(0)
    assert osc.n_drops(x) == 0
    np.testing.assert_allclose(osc.drawdown(x), 0)


def test_drawdown_known_values():
    np.testing.assert_allclose(osc.drawdown([0.5, 1.0, 0.8, 0.9, 1.0, 0.6]), [0, 0, 0.2, 0.1, 0, 0.4])


def test_dispersion_iqr_known_value():
    x = np.cumsum([0, 1, 2, 3, 4])  # differences 1, 2, 3, 4: IQR (linear) = 3.25 - 1.75
    assert osc.dispersion_iqr(x) == pytest.approx(1.5)


def test_short_segments_give_nan():
    assert math.isnan(osc.short_term_risk([0.9, 0.8]))
    assert math.isnan(osc.dispersion_test(np.array([0.9, 0.8]), 100, 0).p_value)


def test_variance_ratio_known_value():
    x = np.array([0.8, 1.0] * 5)
    t = osc.dispersion_test(x, 100, 0, n_sim=500)
    assert t.mean == pytest.approx(0.9)
    assert t.noise_var == pytest.approx(0.0009)
    assert t.observed_var == pytest.approx(0.01 * 10 / 9)
    assert t.variance_ratio == pytest.approx(0.01 * 10 / 9 / 0.0009)
    assert t.excess_sd == pytest.approx(math.sqrt(0.01 * 10 / 9 - 0.0009))
    assert t.p_value < 0.01


def test_binomial_noise_only_is_not_flagged_in_most_draws():
    rng = np.random.default_rng(7)
    flags, excess = [], []
    for _ in range(200):
        x = rng.binomial(100, 0.9, size=15) / 100
        t = osc.dispersion_test(x, 100, rng, n_sim=400)
        flags.append(t.p_value < 0.05)
        excess.append(t.excess_sd)
    assert np.mean(flags) <= 0.10  # nominal 5%
    assert np.median(excess) < osc.EXCESS_SD


def test_binomial_noise_near_one_keeps_its_size():
    rng = np.random.default_rng(8)
    flags = [
        osc.dispersion_test(rng.binomial(100, 0.98, size=15) / 100, 100, rng, n_sim=400).p_value < 0.05
        for _ in range(200)
    ]
    assert np.mean(flags) <= 0.10


def test_large_swings_are_flagged():
    x = np.array([0.95, 0.6] * 8)
    t = osc.dispersion_test(x, 100, 0, n_sim=1000)
    assert t.p_value < 0.001 and t.excess_sd > 0.15


def test_post_convergence_segment():
    x = np.array([0.0, 0.5, 0.9, 0.8, 1.0])
    np.testing.assert_array_equal(osc.post_convergence(x), [0.9, 0.8, 1.0])
    assert len(osc.post_convergence(np.array([0.1, 0.2]))) == 0


def test_across_runs_known_values():
    r = osc.across_runs(np.array([0.6, 0.9, 0.95, 1.0, 0.92]))
    assert r["worst"] == 0.6 and r["cvar_low"] == pytest.approx(0.6)  # worst 20% of 5 runs = 1 run
    assert r["iqr"] == pytest.approx(0.95 - 0.9)


def _evals(curves: dict, n=100):
    rows = []
    for (v, s), x in curves.items():
        for i, p in enumerate(x):
            rows.append({"variant": v, "seed": s, "episode": 20 * i, "success_rate": p, "eval_episodes": n})
    return pd.DataFrame(rows)


def test_per_run_and_aggregate():
    ev = _evals(
        {("a", 1): [0, 0.95, 0.95, 0.95, 0.95], ("a", 2): [0, 0.5, 0.95, 0.85, 0.95], ("a", 3): [0, 0.1, 0.2, 0.3, 0.4]}
    )
    pr = osc.per_run(ev, (20, 80), 0)
    post = pr[pr.segment == "post"].set_index("seed")
    assert post.loc[1, "start_episode"] == 20 and post.loc[1, "n_points"] == 4
    assert post.loc[2, "n_drops"] == 1 and post.loc[2, "min"] == 0.85
    assert math.isnan(post.loc[3, "start_episode"]) and math.isnan(post.loc[3, "short_term_risk"])
    window = pr[pr.segment == "window"].set_index("seed")
    assert window.loc[1, "n_points"] == 4  # converged at 20, the window's first episode
    assert window.loc[2, "n_points"] == 0  # reached 0.9 only at 40, after the window began
    agg = osc.aggregate(pr, 100, 0)
    row = agg[(agg.segment == "post") & (agg.metric == "n_drops")].iloc[0]
    assert row["n_runs"] == 2 and row["value"] == pytest.approx(0.5)  # the run that never converged is left out
    whole = agg[(agg.segment == "whole") & (agg.metric == "min")].iloc[0]
    assert whole["n_runs"] == 3 and whole["value"] == 0


def test_common_window_is_the_same_evaluations_for_runs_that_converge_at_different_times():
    """Runs converging at episodes 100, 280 and 320: the first two are measured on the same 11 evaluations of
    300-500, the third (not converged by 300) not at all; their own first->=0.9 windows differ in length."""
    episodes = np.arange(0, 501, 20)
    curves = {}
    for seed, at in ((1, 100), (2, 280), (3, 320)):
        x = np.where(episodes >= at, 0.95, 0.2)
        x[episodes == 400] = 0.6  # one crash in the window
        curves[("v", seed)] = x
    rows = [
        {"variant": v, "seed": s, "episode": int(e), "success_rate": float(p), "eval_episodes": 100}
        for (v, s), x in curves.items()
        for e, p in zip(episodes, x, strict=True)
    ]
    pr = osc.per_run(pd.DataFrame(rows), (300, 500), 0).set_index(["seed", "segment"])
    for seed in (1, 2):
        w = pr.loc[(seed, "window")]
        assert w["n_points"] == 11 and w["start_episode"] == 300 and w["end_episode"] == 500
        assert w["n_drops"] == 1 and w["drop_rate"] == pytest.approx(1 / 10)
    assert pr.loc[(3, "window"), "n_points"] == 0 and math.isnan(pr.loc[(3, "window"), "short_term_risk"])
    assert pr.loc[(1, "post"), "n_points"] == 21 and pr.loc[(2, "post"), "n_points"] == 12
    assert pr.loc[(1, "post"), "drop_rate"] == pytest.approx(1 / 20)  # a rate: the same crash, a longer window
    assert pr.loc[(1, "window"), "short_term_risk"] == pr.loc[(2, "window"), "short_term_risk"]


def test_drop_rate_is_per_interval():
    assert osc.drop_rate(np.array([1.0, 0.8, 1.0, 0.8, 1.0])) == pytest.approx(2 / 4)
    assert math.isnan(osc.drop_rate(np.array([1.0, 0.8])))


def test_beyond_noise_needs_a_size_as_well_as_a_p_value():
    """Dips from 1.00 to 0.93-0.95 are significant against a binomial at p near 1, but small; falls to 0.42 are both."""
    rng = np.random.default_rng(0)
    small = np.array([1.0, 1.0, 0.95, 1.0, 1.0, 0.93, 1.0, 1.0, 0.94, 1.0, 1.0])
    large = np.array([1.0, 0.9, 0.42, 1.0, 0.95, 0.6, 1.0, 0.98, 0.7, 1.0, 0.93])
    s = osc.curve_metrics(small, 100, rng)
    big = osc.curve_metrics(large, 100, rng)
    assert s["significant"] and not s["flagged"] and s["excess_sd"] < osc.EXCESS_SD
    assert big["significant"] and big["flagged"]
