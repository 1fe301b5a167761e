"""Oscillation metrics of evaluation curves, after Chan et al. 2020, and the binomial noise floor.

Chan, Fishman, Canny, Korattikara, Guadarrama: "Measuring the Reliability of Reinforcement Learning
Algorithms", ICLR 2020. Their metrics, as used here on one success-rate curve ``x`` (evaluations in order):

- dispersion across time: the interquartile range of the first differences ``d_t = x_{t+1} - x_t``
  (differencing removes the learning trend);
- short-term risk across time: the CVaR of the drops ``-d_t``, the mean of the worst ``TAIL`` fraction of
  them (at least one). With ~25 differences a 5% tail is a single point (the maximum drop, a noisy
  statistic); the worst 20% averages the 3-5 largest drops of a post-convergence segment of 13-25
  differences, still a tail, and is what this module uses. Positive = the curve fell. A monotone rising
  curve has a negative short-term risk (its worst step is still a rise);
- long-term risk across time: the CVaR of the drawdown ``max_{s<=t} x_s - x_t``, the mean of its largest
  ``TAIL`` fraction;
- dispersion and risk across runs: the IQR of the final scores across runs, and the CVaR of their lower
  tail (the mean of the worst ``TAIL`` fraction of runs; with five runs, the worst run).

Plain figures next to them: the standard deviation, the minimum and the number of drops of at least
``DROP`` between consecutive evaluations.

The noise floor: a success rate measured on ``n`` test episodes with a constant true rate ``p`` varies with
the binomial variance ``p(1-p)/n``. :func:`dispersion_test` compares the observed variance of a segment with
it (see there). Every function takes a 1-D curve; segments too short for a metric give NaN.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from study.analysis.stats import THRESHOLD, RandomState, interval_estimates

TAIL = 0.2
"""CVaR tail: the worst 20% of drops, drawdowns or runs (justified in the module docstring)."""
DROP = 0.10
"""A 'drop' for the plain count and the event-aligned view: success falls by at least 10 points."""
MIN_POINTS = 3
"""Fewest evaluations a segment needs for the across-time metrics (two differences)."""
N_SIM = 4000
"""Monte Carlo draws of the conditional dispersion test."""
ALPHA_LEVEL = 0.05
_EPS = 1e-9

SEGMENTS = ("post", "whole")
"""'post': from the first evaluation at >= THRESHOLD to the end; 'whole': every evaluation."""


def post_convergence(x: np.ndarray, threshold: float = THRESHOLD) -> np.ndarray:
    """The curve from its first value >= ``threshold`` to the end (empty if it never gets there)."""
    x = np.asarray(x, float)
    hit = np.flatnonzero(x >= threshold - _EPS)
    return x[hit[0] :] if len(hit) else x[:0]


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
    """Binomial variance p(1-p)/n of one evaluation with ``n`` test episodes."""
    variance_ratio: float
    """observed_var / noise_var: about 1 when evaluation noise explains everything."""
    noise_share: float
    """min(1, noise_var / observed_var): share of the observed variance that evaluation noise explains."""
    p_value: float
    """P(a binomial-only segment would vary at least this much), Monte Carlo conditional test."""


def dispersion_test(x: np.ndarray, n: int, random_state: RandomState, n_sim: int = N_SIM) -> DispersionTest:
    """Are the evaluations of a segment more variable than ``n`` binomial test episodes make them?

    H0: every evaluation of the segment has the same true success rate. The statistic is Pearson's
    chi-square of the m x 2 table (successes, failures) per evaluation, which is ``(m - 1) * s^2 / (p(1-p)/n)``,
    the observed variance over the binomial variance. Its p-value is the exact conditional test by Monte
    Carlo: given the total number of successes, under H0 the counts per evaluation are multivariate
    hypergeometric; ``n_sim`` draws of them give the null distribution (valid at p near 1, where the
    chi-square approximation is poor). p-value = (1 + #{simulated >= observed}) / (1 + n_sim).
    """
    x = np.asarray(x, float)
    m = len(x)
    if m < MIN_POINTS:
        return DispersionTest(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    counts = np.rint(x * n).astype(np.int64)
    p = counts.sum() / (m * n)
    obs_var = float(np.var(counts, ddof=1)) / n**2  # from integer counts: exactly 0 for a flat segment
    noise_var = p * (1 - p) / n
    if obs_var <= 0 or noise_var <= 0:
        return DispersionTest(float(p), obs_var, float(noise_var), 0.0 if obs_var <= 0 else math.inf, 1.0, 1.0)
    rng = random_state if isinstance(random_state, np.random.Generator) else np.random.default_rng(random_state)
    sims = rng.multivariate_hypergeometric(np.full(m, n), int(counts.sum()), size=n_sim)
    stat = np.var(counts, ddof=1)
    sim_stat = np.var(sims, axis=1, ddof=1)
    p_value = (1 + np.sum(sim_stat >= stat - _EPS)) / (1 + n_sim)
    return DispersionTest(
        mean=float(p),
        observed_var=obs_var,
        noise_var=float(noise_var),
        variance_ratio=obs_var / noise_var,
        noise_share=min(1.0, noise_var / obs_var),
        p_value=float(p_value),
    )


CURVE_METRICS = ("dispersion_iqr", "short_term_risk", "long_term_risk", "std", "min", "max", "n_drops")
TEST_FIELDS = ("mean", "observed_var", "noise_var", "variance_ratio", "noise_share", "p_value")


def curve_metrics(
    x: np.ndarray, n: int, random_state: RandomState, tail: float = TAIL, drop: float = DROP
) -> dict[str, float]:
    """Every across-time metric and the dispersion test of one segment (NaN where too short)."""
    x = np.asarray(x, float)
    short = len(x) < MIN_POINTS
    out = {
        "n_points": len(x),
        "dispersion_iqr": dispersion_iqr(x),
        "short_term_risk": short_term_risk(x, tail),
        "long_term_risk": long_term_risk(x, tail),
        "std": math.nan if short else float(np.std(x, ddof=1)),
        "min": float(x.min()) if len(x) else math.nan,
        "max": float(x.max()) if len(x) else math.nan,
        "n_drops": math.nan if short else n_drops(x, drop),
    }
    test = dispersion_test(x, n, random_state)
    out.update(asdict(test))
    out["flagged"] = bool(test.p_value < ALPHA_LEVEL) if not math.isnan(test.p_value) else False
    return out


def per_run(
    evals: pd.DataFrame, random_state: RandomState, threshold: float = THRESHOLD, tail: float = TAIL
) -> pd.DataFrame:
    """Oscillation metrics of every run and segment from the tidy evaluations table.

    Columns: variant, seed, segment, start_episode (first episode of the segment, NaN when empty),
    n_points, ``CURVE_METRICS``, ``TEST_FIELDS``, flagged (p_value < 0.05).
    """
    rng = random_state if isinstance(random_state, np.random.Generator) else np.random.default_rng(random_state)
    rows = []
    for (variant, seed), g in evals.groupby(["variant", "seed"], sort=False):
        g = g.sort_values("episode")
        x, ep = g["success_rate"].to_numpy(float), g["episode"].to_numpy()
        n = int(g["eval_episodes"].iloc[0])
        post = post_convergence(x, threshold)
        for segment, seg in (("post", post), ("whole", x)):
            start = float(ep[len(x) - len(seg)]) if len(seg) else math.nan
            row = {"variant": variant, "seed": int(seed), "segment": segment, "start_episode": start}
            row.update(curve_metrics(seg, n, rng, tail))
            rows.append(row)
    return pd.DataFrame(rows)


AGG_METRICS = (*CURVE_METRICS, "variance_ratio", "noise_share")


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
        for mask in {tuple(col) for col in finite.T}:
            cols = [j for j in range(len(AGG_METRICS)) if tuple(finite[:, j]) == mask]
            use = np.asarray(mask)
            if not use.any():
                for j in cols:
                    rows.append(_agg_row(variant, segment, AGG_METRICS[j], math.nan, math.nan, math.nan, 0))
                continue
            x = vals[use][:, cols]
            pts, cis = interval_estimates({"x": x}, lambda a: np.mean(a, axis=0), reps, random_state)
            for i, j in enumerate(cols):
                rows.append(
                    _agg_row(variant, segment, AGG_METRICS[j], pts["x"][i], cis["x"][0, i], cis["x"][1, i], len(x))
                )
    out = pd.DataFrame(rows)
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
    """Dispersion (IQR) and risk (CVaR of the lower ``tail``: mean of the worst runs) across runs."""
    final = np.asarray(final, float)
    if len(final) == 0:
        return {"iqr": math.nan, "cvar_low": math.nan, "worst": math.nan}
    q75, q25 = np.percentile(final, [75, 25])
    return {"iqr": float(q75 - q25), "cvar_low": -_tail_mean(-final, tail), "worst": float(final.min())}
