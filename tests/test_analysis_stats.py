"""Aggregates and intervals against rliable's own functions, and curve summaries with known answers."""

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from study.analysis import stats as st


@pytest.fixture
def scores():
    return np.random.default_rng(0).random((5, 3))


def test_iqm_equals_rliable_per_column(scores):
    expect = [metrics.aggregate_iqm(scores[:, [j]]) for j in range(3)]
    np.testing.assert_allclose(st.iqm(scores), expect)


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_aggregates_equal_rliable(n):
    x = np.random.default_rng(n).random((n, 2)) * 1.2  # some above 1: the optimality gap clips them
    np.testing.assert_allclose(st.aggregates(x), st.rliable_aggregates(x))


def test_rliable_aggregates_are_rliable():
    x = np.random.default_rng(1).random((5, 1))
    np.testing.assert_allclose(
        st.rliable_aggregates(x),
        [metrics.aggregate_iqm(x), metrics.aggregate_mean(x), np.median(x), metrics.aggregate_optimality_gap(x)],
    )


def test_probability_of_improvement_equals_rliable():
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = rng.integers(0, 5, size=(5, 1)) / 4  # ties are common with success rates
        y = rng.integers(0, 5, size=(4, 1)) / 4
        assert st.prob_improvement(x, y)[0] == pytest.approx(metrics.probability_of_improvement(x, y))
    x = np.array([[0.5], [0.7]])
    assert st.prob_improvement(x, x)[0] == 0.5 == metrics.probability_of_improvement(x, x)


def test_score_distribution_equals_rliable(scores):
    taus = np.linspace(0, 1, 11)
    np.testing.assert_allclose(st.score_distribution(scores, taus), rly.score_distributions(scores, taus))


def test_intervals_equal_rliable_with_the_same_global_seed(scores):
    x = scores[:, :1]
    np.random.seed(123)  # noqa: NPY002 (rliable's bootstrap uses the global state)
    _, ref = rly.get_interval_estimates({"a": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=300)
    _, ours = st.interval_estimates({"a": x}, st.iqm, reps=300, random_state=123)
    np.testing.assert_allclose(ours["a"].ravel(), ref["a"].ravel())


def test_intervals_are_reproducible_and_leave_global_state_alone(scores):
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    a = st.interval_estimates({"k": scores}, st.iqm, 200, np.random.default_rng(5))
    b = st.interval_estimates({"k": scores}, st.iqm, 200, np.random.default_rng(5))
    np.testing.assert_array_equal(a[1]["k"], b[1]["k"])
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    lo, hi = a[1]["k"]
    assert np.all(lo <= a[0]["k"]) and np.all(a[0]["k"] <= hi)


def test_one_run_has_no_interval():
    p, c = st.interval_estimates({"a": np.array([[0.9]])}, st.iqm, 100, 0)
    assert p["a"][0] == 0.9 and np.isnan(c["a"]).all()


def test_final_performance_matches_rliable_point_estimates():
    rng = np.random.default_rng(3)
    curves = {"core": rng.random((5, 1, 10)), "other": rng.random((4, 1, 10))}
    df = st.final_performance(curves, reps=100, random_state=0)
    for v, c in curves.items():
        last5 = c[:, 0, -5:].mean(axis=1, keepdims=True)
        row = df[(df.variant == v) & (df.metric == "last5")].set_index("aggregate")["value"]
        assert row["iqm"] == pytest.approx(metrics.aggregate_iqm(last5))
        assert row["optimality_gap"] == pytest.approx(metrics.aggregate_optimality_gap(last5))
        last = c[:, 0, -1:]
        row = df[(df.variant == v) & (df.metric == "last")].set_index("aggregate")["value"]
        assert row["median"] == pytest.approx(metrics.aggregate_median(last.T))  # median over runs
    assert (df["ci_low"] <= df["value"] + 1e-12).all() and (df["value"] <= df["ci_high"] + 1e-12).all()


def test_iqm_curve_points_equal_rliable():
    c = np.random.default_rng(4).random((5, 1, 6))
    df = st.iqm_curves({"v": c}, {"v": np.arange(6) * 20}, reps=100, random_state=0)
    expect = [metrics.aggregate_iqm(c[..., i]) for i in range(6)]
    np.testing.assert_allclose(df["iqm"], expect)
    assert list(df["episode"]) == [0, 20, 40, 60, 80, 100]


def test_episodes_to_threshold_and_auc_known_answers():
    ep = np.array([0, 20, 40, 60])
    c = np.array([[0.0, 0.5, 0.9, 1.0], [0.0, 0.95, 0.8, 1.0], [0.0, 0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(st.episodes_to_threshold(ep, c), [40, 20, np.nan])
    np.testing.assert_allclose(st.normalized_auc(ep, np.ones((1, 4))), [1.0])
    np.testing.assert_allclose(st.normalized_auc(ep, np.array([[0.0, 0.0, 1.0, 1.0]])), [0.5])


def test_difference_of_means_interval_excludes_zero_for_a_clear_gap():
    x = np.array([[0.9], [0.92], [0.91], [0.93], [0.95]])
    y = x - 0.3
    d, ci = st.difference_of_means(x, y, 300, 0)
    assert d[0] == pytest.approx(0.3) and ci[0][0] > 0.25 and ci[1][0] < 0.35


def test_bootstrap_undercovers_with_five_runs():
    from study.analysis.analyze import bootstrap_coverage

    cov = bootstrap_coverage(5, np.random.default_rng(0), sims=1000, reps=500)
    assert 0.75 < cov < 0.93  # nominal 0.95: the percentile bootstrap of 5 runs is optimistic
    assert bootstrap_coverage(30, np.random.default_rng(0), sims=500, reps=500) > cov


# -- the notebooks' helpers and the per-episode series ---------------------------------------------------
def test_score_matrix_and_intervals():
    import pandas as pd

    evals = pd.DataFrame(
        [(v, s, e, 0.5 if v == "core" else 1.0) for v in ("core", "per") for s in (3, 10) for e in (0, 2, 4)],
        columns=["variant", "seed", "episode", "success_rate"],
    )
    scores, episodes = st.score_matrix(evals, "per")
    assert scores.shape == (2, 1, 3) and list(episodes) == [0, 2, 4]
    points, intervals = st.iqm_curve_intervals({"core": st.score_matrix(evals, "core")[0], "per": scores}, reps=20)
    np.testing.assert_allclose(points["core"], 0.5)
    np.testing.assert_allclose(intervals["per"], 1.0)
    final_points, final_intervals = st.final_iqm_and_mean({"per": scores}, reps=20)
    assert final_points["per"].shape == (2,) and final_intervals["per"].shape == (2, 2)
    with pytest.raises(ValueError, match="same evaluation episodes"):
        st.score_matrix(evals[~((evals.seed == 3) & (evals.episode == 4))], "core")


def test_training_series_mean_and_spread_of_seeds():
    import pandas as pd

    ep = np.arange(1, 21)
    train = pd.concat(
        [pd.DataFrame({"variant": "v", "seed": s, "episode": ep, "alpha": float(s)}) for s in (1, 3)], ignore_index=True
    )
    train.loc[(train.seed == 1) & (train.episode <= 5), "alpha"] = np.nan  # not logged before the first update
    s = st.training_series(train, ("alpha", "absent"), smooth=4)
    assert set(s["diagnostic"]) == {"alpha"}
    last = s[s.episode == 20].iloc[0]
    assert last["mean"] == 2.0 and last["low"] == 1.0 and last["high"] == 3.0 and last["n_runs"] == 2
    first = s[s.episode == 1].iloc[0]
    assert first["mean"] == 3.0 and first["n_runs"] == 1
