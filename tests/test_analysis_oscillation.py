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
    assert t.p_value == 1.0 and t.noise_share == 1.0 and t.variance_ratio == 0.0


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
    assert t.noise_share == pytest.approx(0.0009 / (0.01 * 10 / 9))
    assert t.p_value < 0.01


def test_binomial_noise_only_is_not_flagged_in_most_draws():
    rng = np.random.default_rng(7)
    flags, shares = [], []
    for _ in range(200):
        x = rng.binomial(100, 0.9, size=15) / 100
        t = osc.dispersion_test(x, 100, rng, n_sim=400)
        flags.append(t.p_value < 0.05)
        shares.append(t.noise_share)
    assert np.mean(flags) <= 0.10  # nominal 5%
    assert np.median(shares) > 0.8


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
    assert t.p_value < 0.001 and t.noise_share < 0.1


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
    pr = osc.per_run(ev, 0)
    post = pr[pr.segment == "post"].set_index("seed")
    assert post.loc[1, "start_episode"] == 20 and post.loc[1, "n_points"] == 4
    assert post.loc[2, "n_drops"] == 1 and post.loc[2, "min"] == 0.85
    assert math.isnan(post.loc[3, "start_episode"]) and math.isnan(post.loc[3, "short_term_risk"])
    agg = osc.aggregate(pr, 100, 0)
    row = agg[(agg.segment == "post") & (agg.metric == "n_drops")].iloc[0]
    assert row["n_runs"] == 2 and row["value"] == pytest.approx(0.5)  # the run that never converged is left out
    whole = agg[(agg.segment == "whole") & (agg.metric == "min")].iloc[0]
    assert whole["n_runs"] == 3 and whole["value"] == 0
