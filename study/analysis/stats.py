"""Interval statistics over runs (rliable), as pure functions with an explicit random state.

Array shape, as in rliable: ``(runs, tasks)`` for scalar scores and ``(runs, tasks, evaluations)`` for
curves. The study has one task (FetchReach), so ``tasks`` is 1 except where several metrics are stacked as
columns: rliable's stratified bootstrap resamples runs independently in every column, so each column's
interval is exactly the interval that a bootstrap of that column alone would give.

rliable's bootstrap draws its indices from numpy's *global* random state (``np.random.choice``), not from
the ``random_state`` it is given; :func:`interval_estimates` therefore seeds the global state from the
caller's generator for the duration of the call and restores it afterwards.

Inside the bootstrap the aggregates are vectorized re-implementations (tested equal to rliable's own
functions on the same arrays): rliable's functions are called once per resample, and at 50,000 resamples
a 0.2 ms aggregate costs 10 s per call.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from rliable import library as rly
from rliable import metrics

CI_SIZE = 0.95
AGGREGATES = ("iqm", "mean", "median", "optimality_gap")
"""rliable's four aggregates of final performance over runs; the optimality gap is against a success rate
of 1.0; the median is over runs (see :func:`rliable_aggregates`)."""
FINAL_MEASURES = ("last", "last5")
"""Final performance: success at the last evaluation, and the mean of the last five evaluations."""
LAST_K = 5
THRESHOLD = 0.9
"""A run has 'converged' when its success rate first reaches this value."""


@dataclass(frozen=True)
class TableSeed:
    """The random state of one table of the report, or of one row of it: the root seed and a path of names.

    Its stream is ``numpy.random.SeedSequence`` over the root seed and the SHA-256 of the names, so a row's draws
    depend on its own names only: adding a variant, a run of another variant or another table moves no other
    row. Functions that loop over variants or runs take a child per key (:func:`sub_state`)."""

    root: int
    names: tuple[str, ...] = ()

    def child(self, *names: object) -> TableSeed:
        return TableSeed(self.root, (*self.names, *(str(n) for n in names)))

    def sequence(self) -> np.random.SeedSequence:
        digest = hashlib.sha256("\x1f".join(self.names).encode()).digest()
        words = np.frombuffer(digest, dtype="<u4").tolist()
        return np.random.SeedSequence([int(self.root), *words])

    def generator(self) -> np.random.Generator:
        return np.random.default_rng(self.sequence())

    def seed_int(self) -> int:
        """A seed for numpy's legacy global state (which rliable draws from): ``[0, 2**32)``."""
        return int(self.sequence().generate_state(1)[0])


RandomState = np.random.Generator | int | TableSeed


def table_seed(root: int, name: str) -> TableSeed:
    """The random state of the report's table ``name`` under the root seed ``root``."""
    return TableSeed(int(root), (name,))


def sub_state(random_state: RandomState, *names: object) -> RandomState:
    """The random state of one key (variant, run, comparison) of a table: a child of a :class:`TableSeed`;
    a generator or an integer is passed on as it is (draws then follow each other in order)."""
    return random_state.child(*names) if isinstance(random_state, TableSeed) else random_state


def as_generator(random_state: RandomState) -> np.random.Generator:
    """A numpy generator from any random state (a generator is returned as it is)."""
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, TableSeed):
        return random_state.generator()
    return np.random.default_rng(random_state)


def _seed_from(random_state: RandomState) -> int:
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(0, 2**31 - 1))
    if isinstance(random_state, TableSeed):
        return random_state.seed_int()
    return int(random_state)


@contextlib.contextmanager
def seeded(random_state: RandomState) -> Iterator[None]:
    """Seed numpy's global random state from ``random_state`` inside the block, then restore it."""
    saved = np.random.get_state()  # noqa: NPY002 (rliable draws from the global state)
    np.random.seed(_seed_from(random_state))  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(saved)  # noqa: NPY002


# -- vectorized aggregates (column-wise over the runs axis) ------------------------------------------------
def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean over runs of every column: ``(runs, k) -> (k,)``.

    Equals ``rliable.metrics.aggregate_iqm(scores[:, [j]])`` (scipy's 25% trimmed mean) for every column j.
    """
    x = np.sort(np.asarray(scores, float), axis=0)
    n = x.shape[0]
    cut = int(0.25 * n)
    return x[cut : n - cut].mean(axis=0)


def aggregates(scores: np.ndarray) -> np.ndarray:
    """IQM, mean, median and optimality gap (target 1.0) of every column: ``(runs, k) -> (4 * k,)``.

    Output order: the four aggregates of column 0, then of column 1, and so on.
    """
    x = np.sort(np.asarray(scores, float), axis=0)  # one sort serves the IQM and the median
    n = x.shape[0]
    cut = int(0.25 * n)
    median = x[n // 2] if n % 2 else 0.5 * (x[n // 2 - 1] + x[n // 2])
    out = np.stack([x[cut : n - cut].mean(axis=0), x.mean(axis=0), median, 1.0 - np.minimum(x, 1.0).mean(axis=0)])
    return out.T.reshape(-1)


def rliable_aggregates(scores: np.ndarray) -> np.ndarray:
    """The same numbers as :func:`aggregates` from rliable's own functions (the reference, and for tests).

    rliable's ``aggregate_median`` is the median over *tasks* of the per-task mean over runs; with the
    study's single task that is the mean. The median over runs is rliable's median with the runs laid out
    as tasks, ``aggregate_median(col.T)``, and that is what the report calls the median.
    """
    out = []
    for j in range(scores.shape[1]):
        col = scores[:, [j]]
        out += [
            metrics.aggregate_iqm(col),
            metrics.aggregate_mean(col),
            metrics.aggregate_median(col.T),
            metrics.aggregate_optimality_gap(col, 1.0),
        ]
    return np.asarray(out, float)


def prob_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 0.5 P(X = Y) over run pairs, averaged over tasks: ``(n, m), (k, m) -> (1,)``.

    Equals ``rliable.metrics.probability_of_improvement`` (Mann-Whitney U / (n k)).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    # sign(x - y) is 1, 0, -1 for greater, tied, smaller: (sign + 1) / 2 counts a tie as half
    return np.array([0.5 * (np.sign(x[:, None, :] - y[None, :, :]).mean() + 1.0)])


# -- interval estimates ------------------------------------------------------------------------------------
def interval_estimates(
    score_dict: Mapping[str, np.ndarray | list[np.ndarray]],
    func: Callable[..., np.ndarray],
    reps: int,
    random_state: RandomState,
    ci_size: float = CI_SIZE,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``rliable.library.get_interval_estimates`` (percentile stratified bootstrap) with a seeded state.

    Returns ``(points, intervals)``: ``points[key]`` is ``func(scores)``, ``intervals[key]`` is ``(2, ...)``
    (lower row, upper row). With fewer than two runs the interval is NaN: a bootstrap of one run is a
    point, not an interval.
    """
    points, intervals = {}, {}
    for key, scores in score_dict.items():
        arrays = scores if isinstance(scores, list) else [scores]
        if min(a.shape[0] for a in arrays) < 2:
            points[key] = np.atleast_1d(func(*arrays))
            intervals[key] = np.full((2, *points[key].shape), np.nan)
            continue
        with seeded(sub_state(random_state, key)):
            p, c = rly.get_interval_estimates(
                {key: scores}, func, reps=reps, confidence_interval_size=ci_size, random_state=None
            )
        points[key], intervals[key] = np.atleast_1d(p[key]), np.asarray(c[key])
    return points, intervals


# -- per-run summaries of a curve --------------------------------------------------------------------------
def final_scores(curves: np.ndarray, last_k: int = LAST_K) -> np.ndarray:
    """Final performance of every run: ``(runs, 1, E) -> (runs, 2)``, columns ``FINAL_MEASURES``."""
    c = np.asarray(curves, float)[:, 0, :]
    return np.stack([c[:, -1], c[:, -last_k:].mean(axis=1)], axis=1)


def episodes_to_threshold(episodes: np.ndarray, curves: np.ndarray, threshold: float = THRESHOLD) -> np.ndarray:
    """Episode of the first evaluation with success >= ``threshold`` per run: ``(runs, E) -> (runs,)``.

    NaN for a run that never reaches it.
    """
    c = np.asarray(curves, float).reshape(len(curves), -1)
    hit = c >= threshold
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), np.asarray(episodes, float)[first], np.nan)


def normalized_auc(episodes: np.ndarray, curves: np.ndarray) -> np.ndarray:
    """Trapezoid area under the success curve over episodes, divided by the episode span: ``(runs,)``.

    1.0 means success 1 at every evaluation, 0.0 success 0 throughout.
    """
    c = np.asarray(curves, float).reshape(len(curves), -1)
    ep = np.asarray(episodes, float)
    return np.trapezoid(c, ep, axis=1) / (ep[-1] - ep[0])


# -- the study's tables ------------------------------------------------------------------------------------
def _rows(variant: str, metric: str, names: tuple[str, ...], point, ci, n: int) -> list[dict]:
    return [
        {
            "variant": variant,
            "metric": metric,
            "aggregate": name,
            "value": float(point[i]),
            "ci_low": float(ci[0][i]),
            "ci_high": float(ci[1][i]),
            "n_runs": n,
        }
        for i, name in enumerate(names)
    ]


def final_performance(curves: Mapping[str, np.ndarray], reps: int, random_state: RandomState) -> pd.DataFrame:
    """IQM, mean, median and optimality gap of both final measures per variant, with 95% intervals.

    ``curves[variant]`` is ``(runs, 1, E)``. Columns: variant, metric (last | last5), aggregate, value,
    ci_low, ci_high, n_runs.
    """
    scores = {v: final_scores(c) for v, c in curves.items()}
    points, cis = interval_estimates(scores, aggregates, reps, random_state)
    rows = []
    for v, s in scores.items():
        k = len(AGGREGATES)
        for j, measure in enumerate(FINAL_MEASURES):
            sl = slice(j * k, (j + 1) * k)
            rows += _rows(v, measure, AGGREGATES, points[v][sl], cis[v][:, sl], len(s))
    return pd.DataFrame(rows)


def iqm_curves(
    curves: Mapping[str, np.ndarray], episodes: Mapping[str, np.ndarray], reps: int, random_state: RandomState
) -> pd.DataFrame:
    """IQM success at every evaluation with a 95% interval (pointwise), and the mean.

    Columns: variant, episode, iqm, ci_low, ci_high, mean, n_runs.
    """
    flat = {v: c[:, 0, :] for v, c in curves.items()}
    points, cis = interval_estimates(flat, iqm, reps, random_state)
    rows = []
    for v, c in flat.items():
        for i, ep in enumerate(episodes[v]):
            rows.append(
                {
                    "variant": v,
                    "episode": int(ep),
                    "iqm": float(points[v][i]),
                    "ci_low": float(cis[v][0, i]),
                    "ci_high": float(cis[v][1, i]),
                    "mean": float(c[:, i].mean()),
                    "n_runs": len(c),
                }
            )
    return pd.DataFrame(rows)


def mean_intervals(
    values: Mapping[str, np.ndarray], names: tuple[str, ...], reps: int, random_state: RandomState, metric: str
) -> pd.DataFrame:
    """Mean over runs of every column of ``values[variant]`` ``(runs, k)`` with 95% intervals, long format.

    Columns: variant, metric, aggregate (the column name), value, ci_low, ci_high, n_runs.
    """
    points, cis = interval_estimates(values, lambda x: np.mean(x, axis=0), reps, random_state)
    rows = []
    for v, x in values.items():
        rows += _rows(v, metric, names, points[v], cis[v], len(x))
    return pd.DataFrame(rows)


def iqm_intervals(
    values: Mapping[str, np.ndarray], names: tuple[str, ...], reps: int, random_state: RandomState, metric: str
) -> pd.DataFrame:
    """Like :func:`mean_intervals` with the IQM over runs."""
    points, cis = interval_estimates(values, iqm, reps, random_state)
    rows = []
    for v, x in values.items():
        rows += _rows(v, metric, names, points[v], cis[v], len(x))
    return pd.DataFrame(rows)


def difference_of_means(
    x: np.ndarray, y: np.ndarray, reps: int, random_state: RandomState
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``x`` minus mean of ``y`` per column, runs of each resampled independently (rliable's
    ``StratifiedIndependentBootstrap``): ``(n, k), (m, k) -> point (k,), interval (2, k)``."""
    p, c = interval_estimates({"d": [x, y]}, lambda a, b: a.mean(0) - b.mean(0), reps, random_state)
    return p["d"], c["d"]


def difference_of_means_nan(
    x: np.ndarray, y: np.ndarray, reps: int, random_state: RandomState
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`difference_of_means` per column, leaving out NaN rows column by column.

    Columns with the same rows present share one bootstrap (a stratified bootstrap resamples every column
    independently, so each column's interval is the one it would get alone). ``(n, k), (m, k) ->``
    point (k,), interval (2, k), rows used of x (k,), rows used of y (k,). NaN where a side has no rows.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    k = x.shape[1]
    point, ci = np.full(k, np.nan), np.full((2, k), np.nan)
    fx, fy = np.isfinite(x), np.isfinite(y)
    groups: dict[tuple, list[int]] = {}
    for j in range(k):
        groups.setdefault((tuple(fx[:, j]), tuple(fy[:, j])), []).append(j)
    for (mx, my), cols in groups.items():
        mx, my = np.asarray(mx, bool), np.asarray(my, bool)
        if not mx.any() or not my.any():
            continue
        d, c = difference_of_means(x[mx][:, cols], y[my][:, cols], reps, random_state)
        point[cols], ci[:, cols] = d, c
    return point, ci, fx.sum(0), fy.sum(0)


def probability_of_improvement(
    scores: Mapping[str, np.ndarray], baseline: str, reps: int, random_state: RandomState
) -> pd.DataFrame:
    """P(variant > baseline) on ``(runs, 1)`` scores for every other variant, with 95% intervals.

    Columns: variant, baseline, probability, ci_low, ci_high, n_runs, n_runs_baseline.
    """
    pairs = {v: [s, scores[baseline]] for v, s in scores.items() if v != baseline}
    points, cis = interval_estimates(pairs, prob_improvement, reps, random_state)
    return pd.DataFrame(
        [
            {
                "variant": v,
                "baseline": baseline,
                "probability": float(points[v][0]),
                "ci_low": float(cis[v][0][0]),
                "ci_high": float(cis[v][1][0]),
                "n_runs": len(pairs[v][0]),
                "n_runs_baseline": len(pairs[v][1]),
            }
            for v in pairs
        ],
        columns=["variant", "baseline", "probability", "ci_low", "ci_high", "n_runs", "n_runs_baseline"],
    )


def score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """Fraction of all (run, task) scores above each tau: ``(runs, tasks), (T,) -> (T,)``.

    Equals rliable's default profile (``library.score_distributions``), vectorized over tau.
    """
    return (np.asarray(scores, float).reshape(-1)[:, None] > np.asarray(taus)[None, :]).mean(axis=0)


def performance_profiles(
    scores: Mapping[str, np.ndarray], taus: np.ndarray, reps: int, random_state: RandomState
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """rliable score distributions: fraction of runs with score > tau, with 95% intervals per tau.

    ``scores[variant]`` is ``(runs, 1)``. Returns ``(profiles {v: (T,)}, intervals {v: (2, T)})``.
    """
    profiles, cis = {}, {}
    for v, s in scores.items():
        if len(s) < 2:
            profiles[v] = score_distribution(s, taus)
            cis[v] = np.full((2, len(taus)), np.nan)
            continue
        with seeded(sub_state(random_state, v)):
            p, c = rly.create_performance_profile({v: s}, taus, custom_profile_func=score_distribution, reps=reps)
        profiles[v], cis[v] = np.asarray(p[v]), np.asarray(c[v])
    return profiles, cis


# -- per-episode series over seeds -------------------------------------------------------------------------
SERIES_COLUMNS = ("variant", "diagnostic", "episode", "mean", "low", "high", "n_runs")


def training_series(train: pd.DataFrame, columns: tuple[str, ...], smooth: int = 10) -> pd.DataFrame:
    """Per variant and train.csv diagnostic: each run's rolling mean over ``smooth`` episodes, then the mean over
    runs and the lowest and highest run at every episode (the spread of the seeds).

    Columns :data:`SERIES_COLUMNS`; episodes where no run logs the diagnostic are left out."""
    rows = []
    for variant, g in train.groupby("variant", sort=False):
        for col in columns:
            if col not in g:
                continue
            wide = g.pivot(index="episode", columns="seed", values=col).apply(pd.to_numeric, errors="coerce")
            roll = wide.rolling(smooth, min_periods=1).mean()
            ok = roll.notna().any(axis=1)
            roll = roll[ok]
            if roll.empty:
                continue
            rows.append(
                pd.DataFrame(
                    {
                        "variant": variant,
                        "diagnostic": col,
                        "episode": roll.index.to_numpy(),
                        "mean": roll.mean(axis=1).to_numpy(float),
                        "low": roll.min(axis=1).to_numpy(float),
                        "high": roll.max(axis=1).to_numpy(float),
                        "n_runs": roll.notna().sum(axis=1).to_numpy(int),
                    }
                )
            )
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=list(SERIES_COLUMNS))


def score_matrix(evals: pd.DataFrame, variant: str, column: str = "success_rate") -> tuple[np.ndarray, np.ndarray]:
    """``(scores, episodes)``: scores shaped ``(runs, 1, evaluations)`` (rliable's layout, one task), runs by seed.

    Every run must have the same evaluation episodes."""
    wide = evals[evals["variant"] == variant].pivot(index="seed", columns="episode", values=column)
    if wide.isna().any().any():
        raise ValueError(f"{variant}: runs do not share the same evaluation episodes")
    return wide.to_numpy(float)[:, None, :], wide.columns.to_numpy()


def iqm_curve_intervals(
    scores: Mapping[str, np.ndarray], reps: int, random_state: RandomState = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM over runs at every evaluation with 95% stratified-bootstrap intervals: ``scores[name]`` is
    ``(runs, 1, evaluations)``; returns points ``(evaluations,)`` and intervals ``(2, evaluations)`` per name."""
    return interval_estimates({k: v[:, 0, :] for k, v in scores.items()}, iqm, reps, random_state)


def final_iqm_and_mean(
    scores: Mapping[str, np.ndarray], reps: int, random_state: RandomState = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM and mean of the last evaluation's success over runs with 95% intervals: points ``(2,)`` = (IQM, mean)
    and intervals ``(2, 2)`` per name (``scores[name]`` is ``(runs, 1, evaluations)``)."""
    return interval_estimates(
        {k: v[:, 0, -1:] for k, v in scores.items()}, lambda s: aggregates(s)[:2], reps, random_state
    )
