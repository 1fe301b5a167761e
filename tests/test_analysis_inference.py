"""The statistics of a comparison on constructed data with known answers: exact permutation tests, minimum
detectable effects, every verdict category, the cluster bootstrap of events, the 2x2 factorial."""

import itertools
import math

import numpy as np
import pytest
from scipy import optimize
from scipy import stats as sps

from study.analysis import inference as inf

LOW = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
HIGH = LOW + 5.0  # fully separated from LOW


# -- permutation test ------------------------------------------------------------------------------------
def test_fully_separated_five_vs_five_is_one_in_252():
    assert inf.n_splits(5, 5) == 252
    assert inf.permutation_p(HIGH, LOW, "greater") == pytest.approx(1 / 252)
    assert inf.permutation_p(HIGH, LOW, "two-sided") == pytest.approx(2 / 252)
    assert inf.permutation_p(HIGH, LOW, "less") == pytest.approx(1.0)
    assert inf.smallest_p(5, 5, "greater") == pytest.approx(1 / 252)
    assert inf.smallest_p(5, 5, "two-sided") == pytest.approx(2 / 252)


def test_permutation_p_equals_brute_force_enumeration():
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.3, 1, 5), rng.normal(0, 1, 4)
    pooled = np.concatenate([x, y])
    observed = x.mean() - y.mean()
    stats_ = []
    for idx in itertools.combinations(range(9), 5):
        mask = np.zeros(9, bool)
        mask[list(idx)] = True
        stats_.append(pooled[mask].mean() - pooled[~mask].mean())
    stats_ = np.array(stats_)
    assert len(stats_) == inf.n_splits(5, 4) == 126
    assert inf.permutation_p(x, y, "greater") == pytest.approx(np.mean(stats_ >= observed - 1e-12))
    assert inf.permutation_p(x, y, "less") == pytest.approx(np.mean(stats_ <= observed + 1e-12))


def test_two_sided_p_counts_splits_by_absolute_difference_not_by_doubling():
    rng = np.random.default_rng(5)
    x, y = rng.normal(0.8, 1, 2), rng.normal(0, 1, 5)
    pooled = np.concatenate([x, y])
    observed = abs(x.mean() - y.mean())
    stats_ = []
    for idx in itertools.combinations(range(7), 2):
        mask = np.zeros(7, bool)
        mask[list(idx)] = True
        stats_.append(abs(pooled[mask].mean() - pooled[~mask].mean()))
    assert len(stats_) == inf.n_splits(2, 5) == 21
    assert inf.permutation_p(x, y, "two-sided") == pytest.approx(np.mean(np.array(stats_) >= observed - 1e-12))


def _samples(rng: np.random.Generator, n: int, m: int, kind: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous values, values on a coarse grid (many ties), or two groups of one identical value."""
    if kind == 0:
        return rng.normal(size=n), rng.normal(size=m)
    if kind == 1:
        return rng.integers(0, 4, n) / 10, rng.integers(0, 4, m) / 10
    return np.full(n, 0.3), np.full(m, 0.3)


def _rational_p(x: np.ndarray, y: np.ndarray, alternative: str) -> float:
    """The exact permutation p-value in rational arithmetic (each value read as the decimal it prints as): every
    split, ties counted exactly."""
    from fractions import Fraction

    xs, ys = [Fraction(repr(float(v))) for v in x], [Fraction(repr(float(v))) for v in y]
    pooled, n = xs + ys, len(xs)

    def stat(first: tuple[int, ...]) -> Fraction:
        a = [pooled[i] for i in first]
        b = [pooled[i] for i in range(len(pooled)) if i not in first]
        d = sum(a) / len(a) - sum(b) / len(b)
        return abs(d) if alternative == "two-sided" else d

    observed = stat(tuple(range(n)))
    null = [stat(c) for c in itertools.combinations(range(len(pooled)), n)]
    hits = [s <= observed for s in null] if alternative == "less" else [s >= observed for s in null]
    return sum(hits) / len(null)


def test_the_exact_test_gives_scipys_p_value_bit_for_bit_ties_included():
    """The enumerated splits count ties exactly: on data on a decimal grid (many ties, and two groups of one
    identical value) the p-value equals the rational-arithmetic count, which scipy.stats.permutation_test's
    floating-point sums can miss (they differ by about 1e-16 between splits); on continuous data, where no two
    splits tie, it equals scipy's bit for bit."""
    rng = np.random.default_rng(11)
    cases = [(int(rng.integers(2, 8)), int(rng.integers(2, 8)), kind) for kind in range(3) for _ in range(40)]
    cases += [(10, 10, 1)]  # the 2x2's size: 184,756 splits
    differs_from_scipy = 0
    for n, m, kind in cases:
        x, y = _samples(rng, n, m, kind)
        for alternative in ("greater", "less", "two-sided") if n + m < 20 else ("less",):
            ours = inf.permutation_p(x, y, alternative)
            if kind > 0:
                if n + m < 20:
                    assert ours == pytest.approx(_rational_p(x, y, alternative), abs=1e-15), (x, y, alternative)
                if kind == 2:
                    assert ours == 1.0  # identical groups: every split ties with the observed one
                differs_from_scipy += ours != _scipy_exact(x, y, alternative)
                continue
            theirs = _scipy_exact(x, y, alternative)
            assert ours == theirs, (x, y, alternative)
    assert differs_from_scipy > 0  # the cases include ties that scipy's floating-point sums drop


def test_a_tie_in_exact_arithmetic_is_a_tie():
    """per vs core in the v3 screen: 1,995 of the 2,002 splits of 5 vs 9 short-term risks (multiples of 0.005)
    tie or exceed the observed |difference| in exact arithmetic; floating-point sums of the same risks drop some of
    the ties."""
    per = np.array([0.445, 0.21, 0.195, 0.545, 0.2])
    core = np.array([0.42, 0.135, 0.56, 0.085, 0.195, 0.615, 0.185, 0.615, 0.075])
    assert inf.permutation_p(per, core, "two-sided") == _rational_p(per, core, "two-sided") == 1995 / 2002
    assert _scipy_exact(per, core, "two-sided") < 1995 / 2002  # floating-point sums miss ties
    assert inf.on_grid(np.array([0.005, 0.1, 0.3])).tolist() == [5, 100, 300]
    assert inf.on_grid(np.array([0.5, 1 / 3])) is None


def _scipy_exact(x: np.ndarray, y: np.ndarray, alternative: str) -> float:
    """scipy.stats.permutation_test over every split, by the statistic the study's test uses."""
    return float(
        sps.permutation_test(
            (x, y),
            inf._abs_mean_difference if alternative == "two-sided" else inf._mean_difference,
            permutation_type="independent",
            alternative="greater" if alternative == "two-sided" else alternative,
            vectorized=True,
            n_resamples=np.inf,
        ).pvalue
    )


def test_every_split_is_enumerated_once():
    splits = inf._split_indices(4, 3)
    assert splits.shape == (math.comb(7, 4), 7)
    assert (np.sort(splits, axis=1) == np.arange(7)).all()  # each row a permutation of the runs
    assert len({frozenset(row[:4]) for row in splits.tolist()}) == math.comb(7, 4)


@pytest.mark.parametrize(
    ("n", "m", "two_sided"),
    [(5, 5, 2 / 252), (2, 5, 1 / 21), (2, 4, 1 / 15), (4, 5, 1 / 126), (3, 3, 2 / 20)],
)
def test_smallest_attainable_p_is_reached_by_fully_separated_runs(n, m, two_sided):
    assert inf.smallest_p(n, m, "two-sided") == pytest.approx(two_sided)
    assert inf.smallest_p(n, m, "greater") == pytest.approx(1 / math.comb(n + m, n))
    x, y = np.arange(n) + 100.0, np.arange(m, dtype=float)  # x far above every y: the most extreme split
    assert inf.permutation_p(x, y, "two-sided") == pytest.approx(two_sided)
    assert inf.permutation_p(x, y, "greater") == pytest.approx(1 / math.comb(n + m, n))


def test_doubling_the_one_sided_p_would_overstate_the_smallest_two_sided_p():
    x, y = np.array([10.0, 11.0]), np.arange(5, dtype=float)
    one = inf.permutation_p(x, y, "greater")
    assert one == pytest.approx(1 / 21)
    assert inf.permutation_p(x, y, "two-sided") == pytest.approx(1 / 21) and 2 * one == pytest.approx(2 / 21)


def test_permutation_p_drops_nan_and_needs_two_runs_a_side():
    assert inf.permutation_p(np.append(HIGH, np.nan), LOW, "greater") == pytest.approx(1 / 252)
    assert math.isnan(inf.permutation_p(np.array([1.0]), LOW, "greater"))


# -- power ------------------------------------------------------------------------------------------------
def _mde_by_noncentral_t(n: int, m: int, alpha: float, power: float) -> float:
    """The one-sided t-test's detectable effect (in SDs) from scipy's noncentral t, independently of statsmodels."""
    df = n + m - 2
    crit = sps.t.ppf(1 - alpha, df)
    scale = math.sqrt(n * m / (n + m))
    return optimize.brentq(lambda d: sps.nct.sf(crit, df, d * scale) - power, 0.01, 20)


@pytest.mark.parametrize(("n", "m"), [(5, 5), (5, 3), (10, 10)])
def test_minimum_detectable_effect_of_a_known_spread(n, m):
    d = _mde_by_noncentral_t(n, m, 0.05, 0.8)
    assert inf.minimum_detectable_effect(1.0, n, m, "greater") == pytest.approx(d, rel=1e-3)
    assert inf.minimum_detectable_effect(0.07, n, m, "less") == pytest.approx(0.07 * d, rel=1e-3)  # scales with sd


def test_minimum_detectable_effect_has_its_power_in_simulation():
    rng = np.random.default_rng(0)
    mde = inf.minimum_detectable_effect(1.0, 5, 5, "greater")
    x = rng.normal(mde, 1, (20_000, 5))
    y = rng.normal(0, 1, (20_000, 5))
    power = np.mean(sps.ttest_ind(x, y, axis=1, alternative="greater").pvalue < 0.05)
    assert power == pytest.approx(0.8, abs=0.015)


def test_runs_needed_for_a_known_effect_size():
    assert inf.runs_for_effect(0.5, 1.0, "two-sided") == 64  # Cohen's classic: d = 0.5, two-sided, 80% power
    assert inf.runs_for_effect(0.03, 0.0, "greater") == 2  # no spread
    assert math.isnan(inf.runs_for_effect(0.03, math.nan, "greater"))


def test_pooled_sd():
    assert inf.pooled_sd(LOW, HIGH) == pytest.approx(np.std(LOW, ddof=1))
    assert inf.pooled_sd(np.zeros(5), np.array([0.0, 2.0])) == pytest.approx(math.sqrt(2 / 5))


# -- the verdict categories ------------------------------------------------------------------------------
def _verdict(x, y, predicted, untested=""):
    return inf.verdict(inf.compare(np.asarray(x, float), np.asarray(y, float), predicted, 500, 0), untested)[0]


def test_supported_in_the_predicted_direction():
    assert _verdict(HIGH, LOW, "higher") == inf.SUPPORTED
    assert _verdict(LOW, HIGH, "lower") == inf.SUPPORTED
    assert _verdict(LOW, HIGH, "two-sided") == inf.SUPPORTED


def test_reversed_when_significant_the_other_way():
    assert _verdict(LOW, HIGH, "higher") == inf.REVERSED
    assert _verdict(HIGH, LOW, "lower") == inf.REVERSED


def test_equivalent_when_both_one_sided_tests_reject_the_margin():
    y = np.array([0.20, 0.22, 0.18, 0.21, 0.19])
    x = y[::-1] + 0.001
    t = inf.compare(x, y, "higher", 500, 0, margin=0.05)
    assert t.p_equivalence == pytest.approx(1 / 252)  # shifted by the margin, every x run is beyond every y run
    assert inf.verdict(t)[0] == inf.EQUIVALENT
    assert inf.verdict(t, post_hoc=True)[0] == "equivalent (post hoc)"
    assert inf.verdict(inf.compare(x, y, "higher", 500, 0, margin=0.01))[0] == inf.INCONCLUSIVE  # margin too tight


def test_the_mde_is_never_a_verdict():
    y = np.array([0.20, 0.22, 0.18, 0.21, 0.19])
    x = y[::-1] + 0.001
    t = inf.compare(x, y, "higher", 500, 0)  # no margin declared: the interval within the MDE decides nothing
    assert -t.mde <= t.ci_low and t.ci_high <= t.mde
    assert inf.verdict(t)[0] == inf.INCONCLUSIVE


def test_tost_p_of_known_splits():
    x, y = np.array([0.0, 0.1]), np.array([0.0, 0.1, 0.05])
    # shifted by +-1 every x run lies beyond every y run: each one-sided test gives its smallest p, 1 / C(5, 2)
    assert inf.tost_p(x, y, 1.0) == pytest.approx(1 / 10)
    assert inf.tost_p(x, y, 0.001) > 0.2  # a margin inside the noise is not rejected
    assert math.isnan(inf.tost_p(x, y, 0.0))


def test_both_arms_at_the_floor_carry_no_information():
    t = inf.compare(np.zeros(5), np.zeros(5), "higher", 500, 0, margin=0.05)
    assert t.at_floor and t.mde == 0 and t.p_equivalence < 0.05
    assert inf.verdict(t)[0] == inf.NO_INFORMATION  # not 'equivalent': a floor is no evidence about the factor


def test_inconclusive_when_not_significant_and_not_equivalent():
    x, y = np.array([0.0, 0.0, 0.0, 0.0, 10.0]), np.zeros(5)
    t = inf.compare(x, y, "higher", 2000, 0, margin=0.05)
    assert t.p_predicted == pytest.approx(126 / 252)  # the runs with 10 in x: half the splits
    assert inf.verdict(t)[0] == inf.INCONCLUSIVE


def test_too_few_runs_when_the_smallest_attainable_p_is_above_the_level():
    x, y = np.array([10.0, 11.0]), np.arange(4, dtype=float)  # 2 vs 4: at best 1/15 = 0.067
    v, why = inf.verdict(inf.compare(x, y, "higher", 500, 0))
    assert v == inf.UNTESTED and "too few runs" in why and "0.0667" in why


# -- families ---------------------------------------------------------------------------------------------
def test_holm_family_of_known_p_values():
    fo = inf.judge_family([0.01, 0.04, 0.03], [0.004] * 3, "holm", 0.05)
    # Holm: 0.01 <= 0.05/3 rejects; then 0.03 > 0.05/2 stops
    assert fo.reject.tolist() == [True, False, False]
    assert fo.adjusted.tolist() == pytest.approx([0.03, 0.06, 0.06])
    assert fo.testable and fo.reachable.all()


def test_benjamini_hochberg_family_of_known_p_values():
    p = [0.00794] * 3 + [0.0476] + [0.2] * 8  # twelve tests, as the screen against core
    fo = inf.judge_family(p, [0.00794] * 12, "fdr_bh", 0.05)
    assert fo.reject.tolist() == [True] * 3 + [False] * 9  # 0.0476 > 4/12 * 0.05
    assert inf.judge_family(p, [0.00794] * 12, "holm", 0.05).reject.sum() == 0  # 0.00794 > 0.05/12


def test_a_family_that_no_data_could_reject_is_untested_at_this_family_size():
    fo = inf.judge_family([0.00794] * 12, [0.00794] * 12, "holm", 0.05)
    assert not fo.testable
    t = inf.compare(HIGH, LOW, "higher", 500, 0)
    v, why = inf.verdict(t, family=fo, index=0)
    assert v == inf.UNTESTED and inf.FAMILY_SIZE in why
    alone = inf.judge_family([t.p_two_sided], [t.p_min], "holm", 0.05)
    assert inf.verdict(t, family=alone)[0] == inf.SUPPORTED


def test_a_test_that_cannot_survive_its_family_is_untested_even_if_others_can():
    # two 2 vs 5 tests (smallest p 1/21) with one 5 vs 5 test: even at their best, Holm stops at 1/21 > 0.05/2
    fo = inf.judge_family([0.00794, 1 / 21, 0.5], [2 / 252, 1 / 21, 1 / 21], "holm", 0.05)
    assert fo.testable and fo.reachable.tolist() == [True, False, False]
    alone = inf.judge_family([1 / 21, 1 / 21], [1 / 21, 1 / 21], "holm", 0.05)
    assert not alone.testable  # the two alone: no data can reject either


def test_adding_a_family_changes_no_other_familys_verdicts():
    a = inf.judge_family([0.01, 0.2], [0.004, 0.004], "holm")
    both = [inf.judge_family(p, [0.004] * len(p), "holm") for p in ([0.01, 0.2], [0.001, 0.002, 0.003])]
    assert both[0].reject.tolist() == a.reject.tolist() and both[0].adjusted.tolist() == a.adjusted.tolist()


def test_unknown_correction_is_refused():
    with pytest.raises(ValueError, match="correction"):
        inf.judge_family([0.1], [0.01], "bonferroni-ish")


def test_untested_when_a_second_factor_moves_or_runs_are_missing():
    assert _verdict(LOW, HIGH, "lower", untested="also moves the temperature's level") == inf.UNTESTED
    assert _verdict(np.array([1.0]), HIGH, "lower") == inf.UNTESTED


def test_unknown_prediction_is_refused():
    with pytest.raises(ValueError, match="predicted"):
        inf.compare(LOW, HIGH, "bigger", 10, 0)


# -- cluster bootstrap ------------------------------------------------------------------------------------
def _events(rng, runs=5, per_run=20, run_sd=1.0, event_sd=0.1):
    """Events whose values share their run's offset (one per run and kind): correlated within a run."""
    values, is_a, clusters = [], [], []
    for r in range(runs):
        for kind in (True, False):
            offset = rng.normal(0, run_sd)
            values += list(offset + rng.normal(0, event_sd, per_run))
            is_a += [kind] * per_run
            clusters += [r] * per_run
    return np.array(values), np.array(is_a), np.array(clusters)


def test_cluster_bootstrap_point_is_the_pooled_difference():
    v, a, c = _events(np.random.default_rng(1))
    res = inf.cluster_bootstrap_difference(v, a, c, 500, 0)
    assert res.difference == pytest.approx(v[a].mean() - v[~a].mean())
    assert res.ci_low <= res.difference <= res.ci_high and res.defined == 1.0


def test_cluster_bootstrap_equals_a_bootstrap_of_run_differences_with_equal_counts():
    v, a, c = _events(np.random.default_rng(2))
    per_run = np.array([v[(c == r) & a].mean() - v[(c == r) & ~a].mean() for r in range(5)])
    weights = inf.cluster_weights(5, 1000, np.random.default_rng(7))
    expect = np.percentile(weights @ per_run / 5, [2.5, 97.5])
    res = inf.cluster_bootstrap_difference(v, a, c, 1000, np.random.default_rng(7))
    np.testing.assert_allclose([res.ci_low, res.ci_high], expect)


def test_cluster_bootstrap_covers_where_a_bootstrap_of_pooled_events_does_not():
    """With run-level correlation the true difference (0) is inside the run-resampling interval far more often
    than inside an interval that resamples events as if they were independent."""
    rng = np.random.default_rng(3)
    cluster_hits, pooled_hits = [], []
    for _ in range(150):
        v, a, c = _events(rng)
        res = inf.cluster_bootstrap_difference(v, a, c, 400, rng)
        cluster_hits.append(res.ci_low <= 0 <= res.ci_high)
        xa, xb = v[a], v[~a]
        boot = [rng.choice(xa, len(xa)).mean() - rng.choice(xb, len(xb)).mean() for _ in range(400)]
        lo, hi = np.percentile(boot, [2.5, 97.5])
        pooled_hits.append(lo <= 0 <= hi)
    assert np.mean(cluster_hits) > 0.75
    assert np.mean(pooled_hits) < 0.3
    assert np.mean(cluster_hits) > np.mean(pooled_hits) + 0.4


def test_cluster_bootstrap_without_one_kind_of_event_has_no_difference():
    res = inf.cluster_bootstrap_difference(np.ones(4), np.zeros(4, bool), np.arange(4), 100, 0)
    assert math.isnan(res.difference) and res.defined == 0.0


def test_cluster_bootstrap_means_of_several_quantities():
    sums = np.array([[2.0, 0.0], [4.0, 3.0]])
    counts = np.array([[2.0, 0.0], [2.0, 1.0]])
    w = inf.cluster_weights(2, 2000, 0).astype(float)
    point, lo, hi = inf.cluster_bootstrap_means(sums, counts, w)
    np.testing.assert_allclose(point, [1.5, 3.0])  # pooled: (2 + 4) / 4 and 3 / 1
    assert lo[0] == pytest.approx(1.0) and hi[0] == pytest.approx(2.0)  # run means 1 and 2
    assert lo[1] == hi[1] == pytest.approx(3.0)  # resamples without the second run leave it out


# -- the 2x2 factorial ------------------------------------------------------------------------------------
def test_factorial_simple_effects_of_known_cell_means():
    cells = {(1, 1): np.array([1.0, 1.0]), (1, 2): np.array([3.0, 3.0]), (2, 1): np.zeros(2), (2, 2): np.zeros(2)}
    point, _ = inf.factorial_effects(cells, 200, 0)
    assert point[3] == pytest.approx(2.0) and point[4] == pytest.approx(0.0)  # B's effect at each level of A
    assert point[1] == pytest.approx(1.0)  # the main effect averages the two


def test_factorial_effects_of_known_cell_means():
    cells = {(1, 1): np.zeros(4), (1, 2): np.ones(4), (2, 1): np.full(4, 2.0), (2, 2): np.full(4, 5.0)}
    point, ci = inf.factorial_effects(cells, 200, 0)
    # main A, main B, interaction (5 - 1) - (2 - 0), B at A's first level (1 - 0), B at A's second (5 - 2)
    np.testing.assert_allclose(point, [3.0, 2.0, 2.0, 1.0, 3.0])
    np.testing.assert_allclose(ci, [point, point])  # no spread: zero-width intervals


def test_factorial_intervals_contain_the_truth_with_noise():
    rng = np.random.default_rng(4)
    means = {(1, 1): 0.2, (1, 2): 0.2, (2, 1): 0.1, (2, 2): 0.1}  # only A matters: -0.1
    cells = {k: rng.normal(m, 0.01, 5) for k, m in means.items()}
    point, ci = inf.factorial_effects(cells, 2000, 0)
    assert ci[0, 0] < -0.1 < ci[1, 0] and ci[0, 1] < 0 < ci[1, 1] and ci[0, 2] < 0 < ci[1, 2]
    assert point[0] == pytest.approx(-0.1, abs=0.02)


def test_factorial_with_an_empty_cell_is_nan():
    cells = {(1, 1): np.zeros(3), (1, 2): np.array([]), (2, 1): np.zeros(3), (2, 2): np.zeros(3)}
    point, ci = inf.factorial_effects(cells, 100, 0)
    assert np.isnan(point).all() and np.isnan(ci).all()


def test_bootstrap_difference_matches_rliables_stratified_bootstrap():
    from study.analysis import stats as st

    rng = np.random.default_rng(5)
    x, y = rng.normal(0.3, 0.1, 5), rng.normal(0.2, 0.05, 5)
    ours = inf.bootstrap_difference(x, y, 40_000, 0)
    _, ref = st.difference_of_means(x[:, None], y[:, None], 40_000, 0)
    np.testing.assert_allclose(ours, ref[:, 0], atol=0.004)  # the same resampling scheme, other random draws
    assert all(math.isnan(v) for v in inf.bootstrap_difference(x[:1], y, 100, 0))
