"""Oscillation metrics of evaluation curves, after Chan et al. 2020, on a window common to every run.

Chan, Fishman, Canny, Korattikara, Guadarrama: "Measuring the Reliability of Reinforcement Learning
Algorithms", ICLR 2020. Their metrics, as used here on one success-rate curve ``x`` (evaluations in order):

- short-term risk across time: the CVaR of the drops ``-d_t`` (``d_t = x_{t+1} - x_t``), the mean of the worst
  ``TAIL`` fraction of them (at least one). A 5% tail of ten differences is a single point (the maximum drop,
  a noisy statistic); the worst 20% averages the two or three largest. Positive = the curve fell. A monotone
  rising curve has a negative short-term risk (its worst step is still a rise);
- long-term risk across time: the CVaR of the drawdown ``max_{s<=t} x_s - x_t``, the mean of its largest
  ``TAIL`` fraction;
- dispersion across time: the interquartile range of the first differences. It ignores the tails, so a run with
  one crash and otherwise flat evaluations has a dispersion near 0: a secondary figure, never in a verdict;
- dispersion and risk across runs: the IQR of the final scores across runs, and the CVaR of their lower tail.

Plain figures next to them: the drop rate (falls of at least ``DROP`` between consecutive evaluations, per
evaluation interval: a rate that does not grow with the window's length), the standard deviation, the minimum.

Segments of a curve (:data:`SEGMENTS`): ``window``, the evaluations at episodes ``window[0]..window[1]``
(inclusive), the same for every run (the primary segment: every run is measured on the same evaluations);
``window_all``, the same evaluations for every run whether or not it had converged by the window's start (the
sensitivity analysis of survivorship: a run not converged by then is counted with its window as it is);
``post``, from the run's own first evaluation at >= THRESHOLD to the end (a sensitivity analysis: its length
differs between runs and early learning jitter can fall inside it); ``whole``, every evaluation. A run that has
not reached THRESHOLD by the window's first episode has no window metrics (there is no converged policy to
oscillate), and one that never reaches it has no post metrics.

The dispersion test (:func:`dispersion_test`) asks whether the policy's success over the goal distribution is
constant over a segment: if it were, success on a set of ``n`` goals would vary about as a binomial ``p(1-p)/n``
does. A run is *flagged* as oscillating beyond that when the test rejects it (p < 0.05) **and** the variation
beyond it is large: the excess standard deviation ``sqrt(max(0, observed - binomial variance))`` is at least
``EXCESS_SD`` (5 points of success), so that a run dipping from 1.0 to 0.95 is not reported with one falling to
0.4. Every function takes a 1-D curve; segments too short for a metric give NaN.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from study.analysis.stats import THRESHOLD, RandomState, TableSeed, as_generator, interval_estimates, sub_state
from study.analysis.tablespec import columns

TAIL = 0.2
"""CVaR tail: the worst 20% of drops, drawdowns or runs (justified in the module docstring)."""
DROP = 0.10
"""A 'drop' for the drop rate and the event-aligned view: success falls by at least 10 points."""
EXCESS_SD = 0.05
"""A run oscillates 'beyond noise' only if its variation beyond binomial noise is at least 5 points (as an SD)."""
MIN_POINTS = 3
"""Fewest evaluations a segment needs for the across-time metrics (two differences)."""
N_SIM = 4000
"""Monte Carlo draws of the conditional dispersion test."""
ALPHA_LEVEL = 0.05
_EPS = 1e-9

SEGMENTS = ("window", "window_all", "post", "whole")
"""'window': the common evaluations of every run converged by the window's start; 'window_all': the same
evaluations of every run, converged or not; 'post': from the first evaluation at >= THRESHOLD to the end;
'whole': every evaluation."""
SENSITIVITY_SEGMENT = "window_all"
PRIMARY_SEGMENT = "window"


def post_convergence(x: np.ndarray, threshold: float = THRESHOLD) -> np.ndarray:
    """The curve from its first value >= ``threshold`` to the end (empty if it never gets there)."""
    x = np.asarray(x, float)
    hit = np.flatnonzero(x >= threshold - _EPS)
    return x[hit[0] :] if len(hit) else x[:0]


def first_reach(episodes: np.ndarray, x: np.ndarray, threshold: float = THRESHOLD) -> float:
    """Episode of the first evaluation at >= ``threshold`` (NaN if none)."""
    hit = np.flatnonzero(np.asarray(x, float) >= threshold - _EPS)
    return float(np.asarray(episodes)[hit[0]]) if len(hit) else math.nan


def in_window(episodes: np.ndarray, window: tuple[int, int]) -> np.ndarray:
    """Boolean mask ``(E,)`` of the evaluations at episodes ``window[0] <= e <= window[1]``."""
    ep = np.asarray(episodes)
    return (ep >= window[0]) & (ep <= window[1])


def window_segment(
    episodes: np.ndarray, x: np.ndarray, window: tuple[int, int], threshold: float = THRESHOLD
) -> np.ndarray:
    """The evaluations inside ``window`` when the run has reached ``threshold`` by the window's first episode;
    empty otherwise. ``episodes (E,)``, ``x (E,)`` -> ``(w,)``."""
    reached = first_reach(episodes, x, threshold)
    if not (math.isfinite(reached) and reached <= window[0]):
        return np.asarray(x, float)[:0]
    return np.asarray(x, float)[in_window(episodes, window)]


def _tail_mean(values: np.ndarray, tail: float) -> float:
    """Mean of the largest ``ceil(tail * n)`` values (at least one)."""
    k = max(1, math.ceil(tail * len(values) - _EPS))
    return float(np.sort(values)[-k:].mean())


def dispersion_iqr(x: np.ndarray) -> float:
    """IQR of the first differences (numpy's linear percentiles)."""
    x = np.asarray(x, float)
    if len(x) < MIN_POINTS:
        return math.nan
    q75, q25 = np.percentile(np.diff(x), [75, 25])
    return float(q75 - q25)


def short_term_risk(x: np.ndarray, tail: float = TAIL) -> float:
    """CVaR of the drops between consecutive evaluations: mean of the worst ``tail`` of ``-diff(x)``."""
    x = np.asarray(x, float)
    if len(x) < MIN_POINTS:
        return math.nan
    return _tail_mean(-np.diff(x), tail)


def drawdown(x: np.ndarray) -> np.ndarray:
    """Running peak minus value at every evaluation (>= 0)."""
    x = np.asarray(x, float)
    return np.maximum.accumulate(x) - x


def long_term_risk(x: np.ndarray, tail: float = TAIL) -> float:
    """CVaR of the drawdown, upper tail: mean of its largest ``tail`` fraction."""
    x = np.asarray(x, float)
    if len(x) < MIN_POINTS:
        return math.nan
    return _tail_mean(drawdown(x), tail)


def n_drops(x: np.ndarray, size: float = DROP) -> int:
    """Number of falls of at least ``size`` between consecutive evaluations."""
    x = np.asarray(x, float)
    return int(np.sum(np.diff(x) <= -size + _EPS)) if len(x) > 1 else 0


def drop_rate(x: np.ndarray, size: float = DROP) -> float:
    """Falls of at least ``size`` per evaluation interval: ``n_drops / (len(x) - 1)`` (NaN when too short)."""
    x = np.asarray(x, float)
    if len(x) < MIN_POINTS:
        return math.nan
    return n_drops(x, size) / (len(x) - 1)


def drop_indices(x: np.ndarray, size: float = DROP) -> np.ndarray:
    """Indices ``t`` (into ``x``) of the evaluations that are at least ``size`` below the previous one."""
    x = np.asarray(x, float)
    return np.flatnonzero(np.diff(x) <= -size + _EPS) + 1


@dataclass(frozen=True)
class DispersionTest:
    """Observed variance of a segment against the binomial variance of its evaluations."""

    mean: float
    """Pooled success rate p of the segment."""
    observed_var: float
    """Sample variance (ddof=1) of the segment's success rates."""
    noise_var: float
    """Binomial variance p(1-p)/n of one evaluation with ``n`` test goals."""
    variance_ratio: float
    """observed_var / noise_var: about 1 when the success over the goal distribution is constant."""
    excess_sd: float
    """sqrt(max(0, observed_var - noise_var)): the variation beyond binomial noise, as a standard deviation."""
    p_value: float
    """P(a segment with a constant rate would vary at least this much), Monte Carlo conditional test."""


def dispersion_test(x: np.ndarray, n: int, random_state: RandomState, n_sim: int = N_SIM) -> DispersionTest:
    """Is the policy's success over the goal distribution constant over a segment?

    H0: every evaluation of the segment has the same success probability, so each success rate on ``n`` goals
    varies as a binomial. The statistic is Pearson's chi-square of the m x 2 table (successes, failures) per
    evaluation, which is ``(m - 1) * s^2 / (p(1-p)/n)``, the observed variance over the binomial variance. Its
    p-value is the exact conditional test by Monte Carlo: given the total number of successes, under H0 the
    counts per evaluation are multivariate hypergeometric; ``n_sim`` draws of them give the null distribution
    (valid at p near 1, where the chi-square approximation is poor). p-value = (1 + #{simulated >= observed}) /
    (1 + n_sim). The evaluations reuse the same fixed goals, so this is not a test of repeat noise (a repeated
    evaluation of one policy gives the same number): it asks whether the policies of the segment are equally good.
    """
    x = np.asarray(x, float)
    m = len(x)
    if m < MIN_POINTS:
        return DispersionTest(*[math.nan] * 6)
    counts = np.rint(x * n).astype(np.int64)
    p = counts.sum() / (m * n)
    obs_var = float(np.var(counts, ddof=1)) / n**2  # from integer counts: exactly 0 for a flat segment
    noise_var = float(p * (1 - p) / n)
    excess = math.sqrt(max(0.0, obs_var - noise_var))
    if obs_var <= 0 or noise_var <= 0:
        ratio = 0.0 if obs_var <= 0 else math.inf
        return DispersionTest(float(p), obs_var, noise_var, ratio, excess, 1.0)
    rng = as_generator(random_state)
    sims = rng.multivariate_hypergeometric(np.full(m, n), int(counts.sum()), size=n_sim)
    stat = np.var(counts, ddof=1)
    sim_stat = np.var(sims, axis=1, ddof=1)
    p_value = (1 + np.sum(sim_stat >= stat - _EPS)) / (1 + n_sim)
    return DispersionTest(float(p), obs_var, noise_var, obs_var / noise_var, excess, float(p_value))


CURVE_METRICS = (
    "short_term_risk",
    "drop_rate",
    "long_term_risk",
    "std",
    "min",
    "max",
    "n_drops",
    "dispersion_iqr",
)
"""Per-segment metrics, the verdict metrics first."""
TEST_FIELDS = ("mean", "observed_var", "noise_var", "variance_ratio", "excess_sd", "p_value")


def curve_metrics(
    x: np.ndarray, n: int, random_state: RandomState, tail: float = TAIL, drop: float = DROP
) -> dict[str, float]:
    """Every across-time metric and the dispersion test of one segment ``x (m,)`` (NaN where too short)."""
    x = np.asarray(x, float)
    short = len(x) < MIN_POINTS
    out: dict[str, float] = {
        "n_points": len(x),
        "short_term_risk": short_term_risk(x, tail),
        "drop_rate": drop_rate(x, drop),
        "long_term_risk": long_term_risk(x, tail),
        "std": math.nan if short else float(np.std(x, ddof=1)),
        "min": float(x.min()) if len(x) else math.nan,
        "max": float(x.max()) if len(x) else math.nan,
        "n_drops": math.nan if short else n_drops(x, drop),
        "dispersion_iqr": dispersion_iqr(x),
    }
    test = dispersion_test(x, n, random_state)
    out.update(asdict(test))
    tested = math.isfinite(test.p_value)
    out["significant"] = bool(tested and test.p_value < ALPHA_LEVEL)
    out["flagged"] = bool(out["significant"] and test.excess_sd >= EXCESS_SD - _EPS)
    return out


PER_RUN_COLUMNS = columns("oscillation_per_run")


def segments(
    episodes: np.ndarray, x: np.ndarray, window: tuple[int, int], threshold: float = THRESHOLD
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The three segments of one curve: ``{segment: (episodes (m,), values (m,))}`` (empty arrays where none)."""
    ep, x = np.asarray(episodes), np.asarray(x, float)
    reached = first_reach(ep, x, threshold)
    post = np.isfinite(reached) & (ep >= (reached if math.isfinite(reached) else np.inf))
    every = in_window(ep, window)
    win = every & bool(math.isfinite(reached) and reached <= window[0])
    return {
        "window": (ep[win], x[win]),
        "window_all": (ep[every], x[every]),
        "post": (ep[post], x[post]),
        "whole": (ep, x),
    }


def per_run(
    evals: pd.DataFrame,
    window: tuple[int, int],
    random_state: RandomState,
    threshold: float = THRESHOLD,
    tail: float = TAIL,
) -> pd.DataFrame:
    """Oscillation metrics of every run and segment from the tidy evaluations table.

    Columns :data:`PER_RUN_COLUMNS`: start/end episode of the segment (NaN when empty), the run's first episode
    at >= ``threshold`` (``converged_at``), the metrics, the dispersion test, significant (p < 0.05) and flagged
    (significant and an excess SD of at least ``EXCESS_SD``).
    """
    if isinstance(random_state, int):
        random_state = TableSeed(random_state)
    rows = []
    for (variant, seed), g in evals.groupby(["variant", "seed"], sort=False):
        g = g.sort_values("episode")
        x, ep = g["success_rate"].to_numpy(float), g["episode"].to_numpy()
        n = int(g["eval_episodes"].iloc[0])
        reached = first_reach(ep, x, threshold)
        for segment, (sep, seg) in segments(ep, x, window, threshold).items():
            row = {
                "variant": variant,
                "seed": int(seed),
                "segment": segment,
                "start_episode": float(sep[0]) if len(sep) else math.nan,
                "end_episode": float(sep[-1]) if len(sep) else math.nan,
                "converged_at": reached,
            }
            row.update(curve_metrics(seg, n, as_generator(sub_state(random_state, variant, seed, segment)), tail))
            rows.append(row)
    return pd.DataFrame(rows, columns=list(PER_RUN_COLUMNS))


AGG_METRICS = (*CURVE_METRICS, "variance_ratio", "excess_sd")


def aggregate(per_run_df: pd.DataFrame, reps: int, random_state: RandomState) -> pd.DataFrame:
    """Mean over runs of every metric per variant and segment, with 95% stratified-bootstrap intervals.

    Runs whose segment is too short (NaN) are left out of that metric; ``n_runs`` says how many count.
    Columns: variant, segment, metric, value, ci_low, ci_high, n_runs.
    """
    rows = []
    for (variant, segment), g in per_run_df.groupby(["variant", "segment"], sort=False):
        vals = g[list(AGG_METRICS)].to_numpy(float)
        finite = np.isfinite(vals)
        # Metrics with the same set of usable runs share one bootstrap.
        for mask in sorted({tuple(col) for col in finite.T}):
            cols = [j for j in range(len(AGG_METRICS)) if tuple(finite[:, j]) == mask]
            use = np.asarray(mask, bool)
            if not use.any():
                for j in cols:
                    rows.append(_agg_row(variant, segment, AGG_METRICS[j], math.nan, math.nan, math.nan, 0))
                continue
            x = vals[use][:, cols]
            pts, cis = interval_estimates(
                {"x": x}, lambda a: np.mean(a, axis=0), reps, sub_state(random_state, variant, segment, *cols)
            )
            for i, j in enumerate(cols):
                rows.append(
                    _agg_row(variant, segment, AGG_METRICS[j], pts["x"][i], cis["x"][0, i], cis["x"][1, i], len(x))
                )
    cols = ["variant", "segment", "metric", "value", "ci_low", "ci_high", "n_runs"]
    if not rows:
        return pd.DataFrame(columns=cols)
    out = pd.DataFrame(rows, columns=cols)
    order = {m: i for i, m in enumerate(AGG_METRICS)}
    seg_order = {s: i for i, s in enumerate(SEGMENTS)}
    variants = list(dict.fromkeys(per_run_df["variant"]))
    return (
        out.assign(_v=out["variant"].map(variants.index), _s=out["segment"].map(seg_order), _m=out["metric"].map(order))
        .sort_values(["_v", "_s", "_m"])
        .drop(columns=["_v", "_s", "_m"])
        .reset_index(drop=True)
    )


def _agg_row(variant, segment, metric, value, lo, hi, n) -> dict:
    return {
        "variant": variant,
        "segment": segment,
        "metric": metric,
        "value": float(value),
        "ci_low": float(lo),
        "ci_high": float(hi),
        "n_runs": int(n),
    }


def across_runs(final: np.ndarray, tail: float = TAIL) -> dict[str, float]:
    """Dispersion (IQR) and risk (CVaR of the lower ``tail``: mean of the worst runs) across runs ``(runs,)``."""
    final = np.asarray(final, float)
    if len(final) == 0:
        return {"iqr": math.nan, "cvar_low": math.nan, "worst": math.nan}
    q75, q25 = np.percentile(final, [75, 25])
    return {"iqr": float(q75 - q25), "cvar_low": -_tail_mean(-final, tail), "worst": float(final.min())}
