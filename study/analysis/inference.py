"""Tests that say what a handful of seeds can say: exact permutation tests, minimum detectable effects, the
verdict rule of a comparison, the cluster bootstrap of event-aligned means and the effects of a 2x2 factorial.

Array shapes: a comparison is two 1-D arrays of per-run values, ``x (n,)`` for the variant and ``y (m,)`` for
the baseline (NaN entries are dropped). Every random draw takes an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

import functools
import itertools
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.power import TTestIndPower

from study.analysis.judge import (
    EQUIVALENT,
    FAMILY_SIZE,
    INCONCLUSIVE,
    NO_INFORMATION,
    REVERSED,
    SUPPORTED,
    TOO_FEW_RUNS,
    UNTESTED,
)
from study.analysis.stats import CI_SIZE, RandomState, as_generator, interval_estimates

ALPHA = 0.05
"""Significance level of every test of a comparison."""
POWER = 0.8
"""Power at which the minimum detectable effect is computed."""
EXACT_LIMIT = 200_000
"""Permutation tests enumerate every split when there are at most this many; beyond, random splits."""
PREDICTIONS = ("higher", "lower", "two-sided")


def _finite(a: np.ndarray | Sequence[float]) -> np.ndarray:
    a = np.asarray(a, float).reshape(-1)
    return a[np.isfinite(a)]


def _rng(random_state: RandomState) -> np.random.Generator:
    return as_generator(random_state)


# -- permutation test --------------------------------------------------------------------------------------
def _mean_difference(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def n_splits(n: int, m: int) -> int:
    """Number of distinct ways to split ``n + m`` runs into groups of ``n`` and ``m``: C(n + m, n)."""
    return math.comb(n + m, n)


def _abs_mean_difference(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.abs(np.mean(x, axis=axis) - np.mean(y, axis=axis))


def permutation_p(x: np.ndarray, y: np.ndarray, alternative: str, random_state: RandomState = 0) -> float:
    """p-value of the permutation test of ``mean(x) - mean(y)`` (scipy.stats.permutation_test).

    ``alternative``: 'greater' (x above y), 'less' or 'two-sided'. The two-sided p-value is the share of splits
    whose ``|mean(x) - mean(y)|`` is at least the observed one (not twice the smaller one-sided p-value, which
    can exceed what the splits allow when the two groups differ in size). Exact (every split of the pooled runs,
    the observed one included) when there are at most :data:`EXACT_LIMIT` splits; 5 vs 5 has 252, so the
    smallest attainable one-sided p-value is 1/252 and the two-sided one 2/252 (a split and its mirror have the
    same ``|difference|``). NaN with fewer than two runs on a side.
    """
    x, y = _finite(x), _finite(y)
    if min(len(x), len(y)) < 2:
        return math.nan
    if n_splits(len(x), len(y)) <= EXACT_LIMIT:
        return _exact_p(tuple(x.tolist()), tuple(y.tolist()), alternative)
    return _scipy_p(x, y, alternative, _rng(random_state))


GRID_DIGITS = 9
"""Finest decimal grid (10^-9) on which :func:`on_grid` looks for the data's resolution."""


def on_grid(values: np.ndarray) -> np.ndarray | None:
    """``values (k,)`` as integers on the coarsest decimal grid ``10^-d`` (d <= :data:`GRID_DIGITS`) that holds
    every one of them to within 1e-6 of a grid step, or None when none does.

    The per-run statistics of this study are averages over fixed counts (a short-term risk is a multiple of
    0.005), so their sums over a split, computed in integers, tie exactly where they are equal, which floating-point
    sums in different orders do not promise (they differ by about 1e-16)."""
    for d in range(GRID_DIGITS + 1):
        scaled = values * 10.0**d
        ints = np.rint(scaled)
        if np.all(np.abs(scaled - ints) <= 1e-6) and np.all(np.abs(ints) < 2**40):
            return ints.astype(np.int64)
    return None


@functools.lru_cache(maxsize=1024)
def _exact_p(x: tuple[float, ...], y: tuple[float, ...], alternative: str) -> float:
    """The exact test of :func:`permutation_p`, remembered by its data: it draws nothing, and the report asks
    for the same contrast from several tables.

    It enumerates every split of the pooled runs (what ``scipy.stats.permutation_test`` does with
    ``n_resamples=np.inf``), with the splits built once per ``(n, m)`` as index arrays instead of one Python object
    per split: an exact 10 vs 10 test has 184,756 splits, which scipy's generator takes seconds to walk.

    Ties are counted exactly. With the pooled total ``S`` fixed, ``mean(x) - mean(y)`` is an increasing function
    of a split's first-group sum ``T``: ``(T (n + m) - S n) / (n m)``. When the data lie on a decimal grid
    (:func:`on_grid`), every split's ``T (n + m) - S n`` is computed in integers and compared with the observed
    one exactly; otherwise in floating point with scipy's relative tolerance of 100 machine epsilons.
    """
    xs, ys = np.asarray(x, float), np.asarray(y, float)
    n, m = len(xs), len(ys)
    pooled = np.concatenate([xs, ys])
    splits = _split_indices(n, m)[:, :n]  # (C(n + m, n), n): the first group's indices of every split
    ints = on_grid(pooled)
    if ints is not None:
        total = int(ints.sum())
        null = ints[splits].sum(axis=1) * (n + m) - total * n  # (C(n + m, n),) int64: n m times the difference
        observed = int(ints[:n].sum()) * (n + m) - total * n
        if alternative == "two-sided":
            null, observed = np.abs(null), abs(observed)
        gamma = 0
    else:
        two = alternative == "two-sided"
        statistic = _abs_mean_difference if two else _mean_difference
        batch = pooled[_split_indices(n, m)]  # (C(n + m, n), n + m): x's runs first, then y's
        null = statistic(batch[:, :n], batch[:, n:], axis=-1)
        observed = statistic(xs, ys)
        gamma = abs(np.finfo(float).eps * 100 * observed)
    if alternative == "less":
        count = np.count_nonzero(null <= observed + gamma)
    elif alternative in ("greater", "two-sided"):
        count = np.count_nonzero(null >= observed - gamma)
    else:
        raise ValueError(f"alternative must be one of 'greater', 'less', 'two-sided', not {alternative!r}")
    return float(count / len(null))


@functools.lru_cache(maxsize=8)
def _split_indices(n: int, m: int) -> np.ndarray:
    """Every split of ``n + m`` pooled runs into groups of ``n`` and ``m``, each row ordered as scipy's exact
    permutation test orders it: an int array ``(C(n + m, n), n + m)``, the first group's indices then the
    second's.

    The rows come in ``itertools.combinations`` order; within a row, each group's indices are in the iteration
    order of the Python set scipy builds for it (the second group's is not always ascending). The order decides
    the floating-point rounding of each split's mean, and with it ties such as two groups of identical values,
    whose difference scipy sees as exactly 0 only in some orders: built the same way, every split's statistic
    has scipy's bits.
    """
    pooled = set(range(n + m))
    rows = []
    for first in itertools.combinations(pooled, n):
        chosen = set(first)
        (second,) = itertools.combinations(pooled - chosen, m)
        rows.append([*chosen, *set(second)])
    return np.asarray(rows, dtype=np.intp).reshape(-1, n + m)


def _scipy_p(x: np.ndarray, y: np.ndarray, alternative: str, rng: np.random.Generator | None) -> float:
    """scipy's permutation test: every split when ``rng`` is None, else 100,000 random splits drawn by it."""
    two = alternative == "two-sided"
    res = sps.permutation_test(
        (x, y),
        _abs_mean_difference if two else _mean_difference,
        permutation_type="independent",
        alternative="greater" if two else alternative,
        vectorized=True,
        n_resamples=np.inf if rng is None else 100_000,
        rng=rng,
    )
    return float(res.pvalue)


def smallest_p(n: int, m: int, alternative: str) -> float:
    """The smallest p-value an exact permutation test of ``n`` vs ``m`` runs can give: ``1 / C(n + m, n)``
    one-sided; two-sided (by ``|difference|``) twice that when ``n == m`` (a split and its mirror tie) and the
    same otherwise. 5 vs 5: 1/252 and 2/252; 2 vs 5: 1/21 either way; 2 vs 4: 1/15."""
    if min(n, m) < 1:
        return math.nan
    p = 1 / n_splits(n, m)
    return min(1.0, 2 * p) if alternative == "two-sided" and n == m else p


def tost_p(x: np.ndarray, y: np.ndarray, margin: float, random_state: RandomState = 0) -> float:
    """Equivalence within ``+-margin``: two one-sided exact permutation tests (TOST) of ``mean(x) - mean(y)``.

    H0-: the difference is at most ``-margin`` (tested on ``x + margin`` against ``y``, 'greater'); H0+: it is
    at least ``+margin`` (``x - margin`` against ``y``, 'less'). The p-value is the larger of the two: both
    nulls are rejected at level a when it is below a. Shifting one sample by the margin assumes the margin is a
    shift of location. NaN with fewer than two runs a side or a margin that is not positive.
    """
    x, y = _finite(x), _finite(y)
    if min(len(x), len(y)) < 2 or not (math.isfinite(margin) and margin > 0):
        return math.nan
    p_low = permutation_p(x + margin, y, "greater", random_state)
    p_high = permutation_p(x - margin, y, "less", random_state)
    return float(max(p_low, p_high))


def holm(p: Sequence[float]) -> np.ndarray:
    """Holm-adjusted p-values ``(k,)`` (statsmodels; NaN stays NaN and takes no place in the family)."""
    p = np.asarray(p, float)
    out = np.full(len(p), np.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = multipletests(p[ok], alpha=ALPHA, method="holm")[1]
    return out


# -- families of tests -----------------------------------------------------------------------------------
CORRECTIONS = {"holm": "Holm", "fdr_bh": "Benjamini-Hochberg"}
"""The corrections a family can be judged by (statsmodels ``multipletests`` method names) and their names."""


@dataclass(frozen=True)
class FamilyOutcome:
    """A family of tests judged together by one correction (arrays in the order of the family's tests)."""

    method: str
    level: float
    reject: np.ndarray
    """``(k,)`` bool: the test survives the correction."""
    adjusted: np.ndarray
    """``(k,)`` corrected p-values (statsmodels)."""
    reachable: np.ndarray
    """``(k,)`` bool: the test would survive if every test of the family gave its smallest attainable p-value;
    a test that is not reachable cannot survive whatever its data."""

    @property
    def size(self) -> int:
        return len(self.reject)

    @property
    def testable(self) -> bool:
        """Some test of the family can survive with the run counts it has."""
        return bool(self.reachable.any())

    @property
    def name(self) -> str:
        return f"{CORRECTIONS[self.method]} over {self.size} test{'s' if self.size != 1 else ''} at {self.level:g}"


def judge_family(p: Sequence[float], p_min: Sequence[float], method: str, level: float = ALPHA) -> FamilyOutcome:
    """Correct the p-values ``p (k,)`` of one family by ``method`` ('holm' or 'fdr_bh', statsmodels
    ``multipletests``) at ``level``, and say which tests could survive at all: the correction applied to the
    smallest attainable p-values ``p_min (k,)`` (both corrections are monotone, so no data reject more). A NaN
    p-value (a test that could not run) counts as 1: it keeps its place in the family and never survives."""
    if method not in CORRECTIONS:
        raise ValueError(f"unknown correction {method!r}; use one of {sorted(CORRECTIONS)}")
    p_arr = np.nan_to_num(np.asarray(p, float), nan=1.0)
    pm = np.nan_to_num(np.asarray(p_min, float), nan=1.0)
    if len(p_arr) != len(pm):
        raise ValueError(f"{len(p_arr)} p-values but {len(pm)} smallest attainable p-values")
    if len(p_arr) == 0:
        empty = np.zeros(0, bool)
        return FamilyOutcome(method, level, empty, np.zeros(0), empty)
    reject, adjusted, _, _ = multipletests(p_arr, alpha=level, method=method)
    best, _, _, _ = multipletests(pm, alpha=level, method=method)
    return FamilyOutcome(method, level, np.asarray(reject, bool), np.asarray(adjusted, float), np.asarray(best, bool))


# -- power ------------------------------------------------------------------------------------------------
def pooled_sd(x: np.ndarray, y: np.ndarray) -> float:
    """Pooled standard deviation of two samples (ddof 1 each): the spread the power analysis assumes."""
    x, y = _finite(x), _finite(y)
    n, m = len(x), len(y)
    if n + m < 3 or min(n, m) < 1:
        return math.nan
    ss = (n - 1) * (np.var(x, ddof=1) if n > 1 else 0.0) + (m - 1) * (np.var(y, ddof=1) if m > 1 else 0.0)
    return float(math.sqrt(ss / (n + m - 2)))


def _power_alternative(alternative: str) -> str:
    return "two-sided" if alternative == "two-sided" else "larger"


def minimum_detectable_effect(
    sd: float, n: int, m: int, alternative: str, alpha: float = ALPHA, power: float = POWER
) -> float:
    """The smallest true difference of means that a two-sample t-test of ``n`` vs ``m`` runs with spread ``sd``
    detects with probability ``power`` at level ``alpha`` (statsmodels ``TTestIndPower``), in the units of ``sd``.

    ``alternative``: 'greater', 'less' (one-sided: the same size either way) or 'two-sided'. The permutation
    test has about the t-test's power at these sizes; NaN when a side has fewer than two runs.
    """
    if min(n, m) < 2 or not math.isfinite(sd):
        return math.nan
    with warnings.catch_warnings():  # statsmodels warns and returns NaN where its root finder fails
        warnings.simplefilter("ignore")
        d = TTestIndPower().solve_power(
            effect_size=None,
            nobs1=n,
            alpha=alpha,
            power=power,
            ratio=m / n,
            alternative=_power_alternative(alternative),
        )
    return float(d) * sd


def runs_for_effect(effect: float, sd: float, alternative: str, alpha: float = ALPHA, power: float = POWER) -> float:
    """Runs per arm (equal arms) that detect a true difference ``effect`` with spread ``sd`` (statsmodels).

    NaN when ``sd`` is not finite; 2 when ``sd`` is 0 (no spread: two runs a side already show any difference).
    """
    if not (math.isfinite(sd) and math.isfinite(effect)) or effect <= 0:
        return math.nan
    if sd == 0:
        return 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        n = TTestIndPower().solve_power(
            effect_size=effect / sd,
            nobs1=None,
            alpha=alpha,
            power=power,
            ratio=1.0,
            alternative=_power_alternative(alternative),
        )
    if not math.isfinite(float(n)):
        return math.nan
    return float(math.ceil(max(2.0, float(n))))


# -- the bootstrap interval of a difference of means ------------------------------------------------------
def bootstrap_difference(
    x: np.ndarray, y: np.ndarray, reps: int, random_state: RandomState, ci_size: float = CI_SIZE
) -> tuple[float, float]:
    """Percentile interval of ``mean(x) - mean(y)``, the runs of each side resampled with replacement
    independently: the scheme of rliable's ``StratifiedIndependentBootstrap`` (tested equal in distribution),
    vectorized over the resamples. ``x (n,)``, ``y (m,)`` -> (low, high); NaN with fewer than two runs a side."""
    x, y = _finite(x), _finite(y)
    if min(len(x), len(y)) < 2:
        return math.nan, math.nan
    rng = _rng(random_state)
    bx = x[rng.integers(0, len(x), (reps, len(x)))].mean(axis=1)
    by = y[rng.integers(0, len(y), (reps, len(y)))].mean(axis=1)
    tail = 100 * (1 - ci_size) / 2
    lo, hi = np.percentile(bx - by, [tail, 100 - tail])
    return float(lo), float(hi)


# -- one comparison ---------------------------------------------------------------------------------------
FLOOR = 0.0
"""The floor of every oscillation metric (short-term risk, drop rate, long-term risk, standard deviation): a run
whose success never falls between evaluations scores at most 0."""


@dataclass(frozen=True)
class ComparisonTest:
    """Everything the verdict of one comparison rests on (variant minus baseline)."""

    predicted: str
    """'higher', 'lower' or 'two-sided': the variant's value against the baseline's if the hypothesis holds."""
    n: int
    """Runs of the variant with a value."""
    m: int
    """Runs of the baseline with a value."""
    variant_mean: float
    baseline_mean: float
    difference: float
    """mean(variant) - mean(baseline)."""
    ci_low: float
    """95% percentile bootstrap interval of the difference (runs of each side resampled independently)."""
    ci_high: float
    p_predicted: float
    """One-sided exact permutation p-value in the predicted direction (two-sided when none is predicted)."""
    p_two_sided: float
    """Two-sided exact permutation p-value, by ``|difference|``: the p-value every verdict uses."""
    p_min: float
    """Smallest two-sided p-value attainable with these run counts (:func:`smallest_p`)."""
    sd: float
    """Pooled standard deviation of the runs."""
    mde: float
    """Minimum detectable effect at 80% power, level 0.05, two-sided: a description of power, never a verdict."""
    margin: float = math.nan
    """Equivalence margin of the metric (NaN: none declared)."""
    p_equivalence: float = math.nan
    """TOST p-value of equivalence within ``+-margin`` (:func:`tost_p`)."""
    at_floor: bool = False
    """Every run of both sides is at the metric's floor (:data:`FLOOR`): the comparison carries no information."""


def _alternative(predicted: str) -> str:
    if predicted not in PREDICTIONS:
        raise ValueError(f"predicted must be one of {PREDICTIONS}, got {predicted!r}")
    return {"higher": "greater", "lower": "less", "two-sided": "two-sided"}[predicted]


def compare(
    x: np.ndarray,
    y: np.ndarray,
    predicted: str,
    reps: int,
    random_state: RandomState,
    margin: float = math.nan,
) -> ComparisonTest:
    """Difference of means with its bootstrap interval, the permutation tests, the equivalence test against
    ``margin`` and the minimum detectable effect.

    ``x (n,)``: the variant's per-run values, ``y (m,)``: the baseline's; ``predicted``: 'higher', 'lower'
    (the variant's value against the baseline's) or 'two-sided'.
    """
    alt = _alternative(predicted)
    x, y = _finite(x), _finite(y)
    n, m = len(x), len(y)
    vm = float(x.mean()) if n else math.nan
    bm = float(y.mean()) if m else math.nan
    lo, hi = bootstrap_difference(x, y, reps, random_state)
    sd = pooled_sd(x, y)
    floor = bool(n and m and np.all(x <= FLOOR + 1e-12) and np.all(y <= FLOOR + 1e-12))
    p_two = permutation_p(x, y, "two-sided", random_state)
    return ComparisonTest(
        predicted=predicted,
        n=n,
        m=m,
        variant_mean=vm,
        baseline_mean=bm,
        difference=vm - bm,
        ci_low=lo,
        ci_high=hi,
        p_predicted=p_two if alt == "two-sided" else permutation_p(x, y, alt, random_state),
        p_two_sided=p_two,
        p_min=smallest_p(n, m, "two-sided"),
        sd=sd,
        mde=minimum_detectable_effect(sd, n, m, "two-sided"),
        margin=float(margin),
        p_equivalence=tost_p(x, y, margin, random_state),
        at_floor=floor,
    )


VERDICT_RULE = (
    f"Each test is the exact permutation test of the difference of means, two-sided by |difference| (the share "
    f"of all splits of the runs whose |difference| is at least the observed one). *untested*: the comparison "
    "moves a second factor, its manipulation check fails, a side has fewer than two runs, the smallest p-value "
    f"its run counts allow is above {ALPHA:g} (*too few runs*), or it cannot survive its family's correction "
    "even if every test of the family gave its smallest attainable p-value (*untested at this family size*); "
    "*supported* / *reversed*: the test survives its family's correction, the difference in the predicted "
    "direction (or any direction when none is predicted) / against it; *equivalent*: it does not survive, and "
    f"two one-sided exact permutation tests (TOST) reject a difference beyond the margin fixed in the design file "
    f"(p < {ALPHA:g}; *post hoc* when the margin was fixed after the runs were trained); *no information*: every "
    "run of both sides is at the metric's floor (no fall at all), where neither a difference nor an equivalence "
    "can be read; *inconclusive*: otherwise. The minimum detectable effect (80% power) describes the test's power "
    "and decides nothing."
)
"""The verdict rule in words (the report states it; :func:`verdict` applies it)."""
VERDICTS = (SUPPORTED, REVERSED, EQUIVALENT, NO_INFORMATION, INCONCLUSIVE, UNTESTED)


def verdict(
    t: ComparisonTest,
    untested_reason: str = "",
    family: FamilyOutcome | None = None,
    index: int = 0,
    post_hoc: bool = False,
) -> tuple[str, str]:
    """The verdict of :data:`VERDICT_RULE` for the test ``t`` (the ``index``-th test of ``family``; no family:
    judged alone at :data:`ALPHA`) and its reason in words. ``post_hoc``: the equivalence margin was fixed after
    the runs were trained (an equivalence verdict says so)."""
    if untested_reason:
        return UNTESTED, untested_reason
    if min(t.n, t.m) < 2 or not math.isfinite(t.p_two_sided):
        return UNTESTED, f"fewer than two runs on a side ({t.n} vs {t.m})"
    if t.p_min > ALPHA:
        return UNTESTED, f"{TOO_FEW_RUNS} ({t.n} vs {t.m}: smallest attainable p = {t.p_min:.3g})"
    if family is None:
        family = judge_family([t.p_two_sided], [t.p_min], "holm")
        index = 0
    where = family.name
    if not family.testable:
        return UNTESTED, (
            f"{FAMILY_SIZE}: no test of the family can survive {where} with its run counts "
            f"(smallest attainable p = {t.p_min:.3g})"
        )
    if not family.reachable[index]:
        return UNTESTED, f"{FAMILY_SIZE}: smallest attainable p = {t.p_min:.3g} cannot survive {where}"
    p = f"p = {t.p_two_sided:.3g} two-sided"
    if family.reject[index]:
        agrees = t.predicted == "two-sided" or (t.difference > 0) == (t.predicted == "higher")
        adj = f"survives {where} (adjusted p = {family.adjusted[index]:.3g})"
        if agrees:
            return SUPPORTED, f"{p}, {adj}" + ("" if t.predicted == "two-sided" else ", in the predicted direction")
        return REVERSED, f"{p}, {adj}, opposite to the prediction ({t.predicted})"
    if t.at_floor:
        return NO_INFORMATION, "every run of both sides is at the floor (no fall at all): no equivalence verdict"
    if math.isfinite(t.p_equivalence) and t.p_equivalence < ALPHA:
        label = EQUIVALENT + (" (post hoc)" if post_hoc else "")
        return label, (
            f"{p} does not survive {where}; TOST within +-{t.margin:g}: p = {t.p_equivalence:.3g}"
            + ("; the margin was fixed after these runs were trained" if post_hoc else "")
        )
    sig = f"{p} < {family.level:g} but does not survive {where}" if t.p_two_sided < ALPHA else f"{p}, not significant"
    eq = (
        f"not shown equivalent within +-{t.margin:g} (TOST p = {t.p_equivalence:.3g})"
        if math.isfinite(t.p_equivalence)
        else "no equivalence margin"
    )
    return INCONCLUSIVE, f"{sig} (adjusted p = {family.adjusted[index]:.3g}); {eq}"


# -- cluster bootstrap ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClusterDifference:
    """Difference of the mean of ``a`` events minus the mean of ``b`` events, with a run-level interval."""

    difference: float
    ci_low: float
    ci_high: float
    defined: float
    """Share of the bootstrap resamples in which both kinds of event occur (the interval uses those)."""


def cluster_weights(n_clusters: int, reps: int, random_state: RandomState) -> np.ndarray:
    """How often each cluster is drawn in each of ``reps`` resamples of ``n_clusters`` with replacement:
    ``(reps, n_clusters)`` integer counts, each row summing to ``n_clusters``."""
    rng = _rng(random_state)
    return rng.multinomial(n_clusters, np.full(n_clusters, 1.0 / n_clusters), size=reps)


def cluster_bootstrap_difference(
    values: np.ndarray,
    is_a: np.ndarray,
    clusters: np.ndarray,
    reps: int,
    random_state: RandomState,
    ci_size: float = CI_SIZE,
) -> ClusterDifference:
    """Mean of ``values[is_a]`` minus mean of ``values[~is_a]``, with a percentile interval from resampling
    whole clusters (runs) with replacement: the events of one run are not independent, so the run is the unit.

    ``values (k,)``, ``is_a (k,)`` bool and ``clusters (k,)`` (a run id per event). NaN values are left out.
    The point estimate pools the events (it equals the plain difference of means).
    """
    v = np.asarray(values, float)
    a = np.asarray(is_a, bool)
    ok = np.isfinite(v)
    v, a, c = v[ok], a[ok], np.asarray(clusters)[ok]
    if not a.any() or a.all():
        return ClusterDifference(math.nan, math.nan, math.nan, 0.0)
    ids, inv = np.unique(c, return_inverse=True)
    k = len(ids)
    sa = np.bincount(inv, weights=np.where(a, v, 0.0), minlength=k)
    na = np.bincount(inv, weights=a.astype(float), minlength=k)
    sb = np.bincount(inv, weights=np.where(~a, v, 0.0), minlength=k)
    nb = np.bincount(inv, weights=(~a).astype(float), minlength=k)
    point = sa.sum() / na.sum() - sb.sum() / nb.sum()
    if k < 2:
        return ClusterDifference(float(point), math.nan, math.nan, 1.0)
    w = cluster_weights(k, reps, random_state).astype(float)
    den_a, den_b = w @ na, w @ nb
    good = (den_a > 0) & (den_b > 0)
    diffs = (w[good] @ sa) / den_a[good] - (w[good] @ sb) / den_b[good]
    tail = 100 * (1 - ci_size) / 2
    lo, hi = np.percentile(diffs, [tail, 100 - tail]) if len(diffs) else (math.nan, math.nan)
    return ClusterDifference(float(point), float(lo), float(hi), float(good.mean()))


def cluster_bootstrap_means(
    sums: np.ndarray, counts: np.ndarray, weights: np.ndarray, ci_size: float = CI_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pooled means and run-resampling intervals of several quantities at once.

    ``sums (runs, q)`` and ``counts (runs, q)``: each run's sum and number of events per quantity;
    ``weights (reps, runs)`` from :func:`cluster_weights`. Returns point ``(q,)``, low ``(q,)``, high ``(q,)``;
    resamples in which a quantity has no event are left out of its interval.
    """
    s, n = np.asarray(sums, float), np.asarray(counts, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        point = s.sum(0) / n.sum(0)
        boot = (weights @ s) / (weights @ n)
    tail = 100 * (1 - ci_size) / 2
    lo, hi = np.full(s.shape[1], np.nan), np.full(s.shape[1], np.nan)
    for j in range(s.shape[1]):
        b = boot[:, j][np.isfinite(boot[:, j])]
        if len(b) and len(s) > 1:
            lo[j], hi[j] = np.percentile(b, [tail, 100 - tail])
    return point, lo, hi


# -- the 2x2 factorial ------------------------------------------------------------------------------------
FACTORIAL_EFFECTS = ("main_a", "main_b", "interaction", "b_at_a1", "b_at_a2")


def factorial_contrasts(c11: np.ndarray, c12: np.ndarray, c21: np.ndarray, c22: np.ndarray) -> np.ndarray:
    """Main effects, interaction and simple effects of a 2x2 design from the per-run values of its cells: ``(5, k)``.

    ``cij`` is ``(runs, k)`` at level i of factor A and level j of factor B (1 = the first level). Main effect
    of A = mean over B of (A level 2 - A level 1); of B likewise; interaction = (c22 - c12) - (c21 - c11): how
    much A's effect changes between B's levels; then B's effect at A's first level (c12 - c11) and at its second
    (c22 - c21).
    """
    m11, m12, m21, m22 = (np.mean(c, axis=0) for c in (c11, c12, c21, c22))
    return np.stack(
        [
            ((m21 - m11) + (m22 - m12)) / 2,
            ((m12 - m11) + (m22 - m21)) / 2,
            (m22 - m12) - (m21 - m11),
            m12 - m11,
            m22 - m21,
        ]
    )


def factorial_effects(
    cells: Mapping[tuple[int, int], np.ndarray], reps: int, random_state: RandomState
) -> tuple[np.ndarray, np.ndarray]:
    """Point estimates ``(5,)`` and 95% intervals ``(2, 5)`` of :func:`factorial_contrasts`, the runs of each
    cell resampled independently (rliable's stratified bootstrap).

    ``cells[(i, j)]`` is the ``(runs,)`` values at level i of A and j of B, i, j in {1, 2}.
    """
    arrays = [_finite(cells[k])[:, None] for k in ((1, 1), (1, 2), (2, 1), (2, 2))]
    if min(len(a) for a in arrays) == 0:
        return np.full(len(FACTORIAL_EFFECTS), np.nan), np.full((2, len(FACTORIAL_EFFECTS)), np.nan)
    p, c = interval_estimates({"f": arrays}, lambda *a: factorial_contrasts(*a).reshape(-1), reps, random_state)
    return np.asarray(p["f"], float), np.asarray(c["f"], float)
