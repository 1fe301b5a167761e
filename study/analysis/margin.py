"""The margin account of the oscillation: how close a converged policy parks the gripper to the goal, against the
5 cm success threshold, and whether that margin predicts how much the success rate falls.

If a converged policy parks its gripper close to the threshold, small changes of the policy push some goals just
over it, and the success rate falls without a gross failure. Three views, from ``evals.csv``'s
``mean_final_distance`` (the mean over the 100 test episodes of the final gripper-goal distance):

- per run, the median of that distance over its *converged evaluations* (success >= :data:`CONVERGED_SUCCESS`,
  where nearly every goal is reached, so the mean measures the parking distance and not the failures' distance);
- its rank correlation with the short-term risk of the common window, over the variants' medians and within
  variants (Spearman; the within-variant test permutes the risks among the runs of each variant only, so that
  what differs between variants cannot make it);
- core's mean final distance at the evaluations around each drop of its common window.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats as sps

from study.analysis.oscillation import PRIMARY_SEGMENT, SENSITIVITY_SEGMENT
from study.analysis.stats import RandomState, as_generator, sub_state
from study.analysis.tablespec import columns

CONVERGED_SUCCESS = 0.99
"""An evaluation counts as converged for the margin account when at least 99 of its 100 goals succeed."""
SUCCESS_DISTANCE_CM = 5.0
"""The env's success threshold (distance_threshold = 0.05 m), in cm."""
PERMUTATIONS = 20_000
"""Random permutations of the within-variant and over-variant correlation tests."""
LAGS = (-2, -1, 0, 1, 2)
"""Evaluations around a drop in the trajectory table (0: the evaluation that dropped)."""

DISTANCE_COLUMNS = columns("margin_account")


def final_distance_table(evaluations: pd.DataFrame, osc_per_run: pd.DataFrame) -> pd.DataFrame:
    """One row per run: its converged evaluations' final distance (median and mean, cm) and its short-term risk
    over the common window (NaN when not converged by its start) and over every run's window.

    ``evaluations``: the report's evaluations table (variant, seed, success_rate, mean_final_distance in m).
    Columns :data:`DISTANCE_COLUMNS`; a run without a converged evaluation has NaN distances."""
    risk = {
        seg: osc_per_run[osc_per_run["segment"] == seg].set_index(["variant", "seed"])["short_term_risk"]
        for seg in (PRIMARY_SEGMENT, SENSITIVITY_SEGMENT)
    }
    rows = []
    for (variant, seed), g in evaluations.groupby(["variant", "seed"], sort=False):
        conv = g[g["success_rate"] >= CONVERGED_SUCCESS - 1e-9]
        d = 100 * pd.to_numeric(conv["mean_final_distance"], errors="coerce").to_numpy(float)
        d = d[np.isfinite(d)]
        key = (variant, int(seed))
        rows.append(
            {
                "variant": variant,
                "seed": int(seed),
                "n_converged_evals": len(d),
                "median_final_distance_cm": float(np.median(d)) if len(d) else math.nan,
                "mean_final_distance_cm": float(d.mean()) if len(d) else math.nan,
                "short_term_risk": float(risk[PRIMARY_SEGMENT].get(key, math.nan)),
                "short_term_risk_all_runs": float(risk[SENSITIVITY_SEGMENT].get(key, math.nan)),
            }
        )
    return pd.DataFrame(rows, columns=list(DISTANCE_COLUMNS))


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(sps.spearmanr(x, y).statistic)


def _unit_ranks(a: np.ndarray) -> np.ndarray:
    """Average ranks, centred and scaled to unit length: the Spearman correlation of two samples is the dot
    product of their unit ranks."""
    r = sps.rankdata(a)
    r = r - r.mean()
    norm = math.sqrt(float(r @ r))
    return r / norm if norm > 0 else r * math.nan


def _groups(groups: np.ndarray) -> list[np.ndarray]:
    return [np.flatnonzero(groups == g) for g in dict.fromkeys(groups.tolist())]


def within_variant_test(
    x: np.ndarray, y: np.ndarray, groups: np.ndarray, random_state: RandomState, n: int = PERMUTATIONS
) -> tuple[float, float, int]:
    """Mean over groups of the Spearman correlation of ``x (k,)`` with ``y (k,)`` inside each group, and its
    two-sided permutation p-value: ``y`` permuted among the runs of each group only, p = (1 + #{|null| >=
    |observed|}) / (1 + n). Groups with fewer than three runs or a constant side are left out. Returns (rho, p,
    groups that count); NaN when none counts."""
    rng = as_generator(random_state)
    obs, null = [], []
    for ix in _groups(np.asarray(groups)):
        if len(ix) < 3 or np.ptp(x[ix]) == 0 or np.ptp(y[ix]) == 0:
            continue
        rx, ry = _unit_ranks(x[ix]), _unit_ranks(y[ix])
        obs.append(float(rx @ ry))
        null.append(rng.permuted(np.tile(ry, (n, 1)), axis=1) @ rx)
    if not obs:
        return math.nan, math.nan, 0
    rho = float(np.mean(obs))
    dist = np.mean(null, axis=0)
    p = (1 + np.sum(np.abs(dist) >= abs(rho) - 1e-12)) / (1 + n)
    return rho, float(p), len(obs)


def _spearman_test(x: np.ndarray, y: np.ndarray, random_state: RandomState, n: int = PERMUTATIONS) -> float:
    """Two-sided permutation p-value of a Spearman correlation: ``y`` permuted over all pairs, p = (1 + #{|null| >=
    |observed|}) / (1 + n)."""
    rho = _spearman(x, y)
    if not math.isfinite(rho):
        return math.nan
    rx, ry = _unit_ranks(x), _unit_ranks(y)
    dist = as_generator(random_state).permuted(np.tile(ry, (n, 1)), axis=1) @ rx
    return float((1 + np.sum(np.abs(dist) >= abs(rho) - 1e-12)) / (1 + n))


CORRELATION_COLUMNS = columns("margin_correlations")


def correlations(table: pd.DataFrame, random_state: RandomState) -> pd.DataFrame:
    """Spearman correlation of the converged final distance with the short-term risk: over the variants' medians
    (runs with both values), over the runs pooled, and within variants; for the common window's risk and for the
    risk over every run's window. Columns :data:`CORRELATION_COLUMNS` (``n``: variants or runs)."""
    rows = []
    for risk_col, label in (("short_term_risk", PRIMARY_SEGMENT), ("short_term_risk_all_runs", SENSITIVITY_SEGMENT)):
        dist = pd.to_numeric(table["median_final_distance_cm"], errors="coerce")  # an empty frame: object columns
        risk = pd.to_numeric(table[risk_col], errors="coerce")
        d = table[np.isfinite(dist) & np.isfinite(risk)].astype({"median_final_distance_cm": float, risk_col: float})
        med = d.groupby("variant", sort=False)[["median_final_distance_cm", risk_col]].median()
        x, y = med["median_final_distance_cm"].to_numpy(float), med[risk_col].to_numpy(float)
        rows.append(
            {
                "scope": "variant medians",
                "risk": label,
                "n": len(med),
                "rho": _spearman(x, y),
                "p_value": _spearman_test(x, y, sub_state(random_state, label, "medians")),
                "method": f"Spearman over variants; permutation p ({PERMUTATIONS:,} pairings)",
            }
        )
        x, y = d["median_final_distance_cm"].to_numpy(float), d[risk_col].to_numpy(float)
        rows.append(
            {
                "scope": "runs pooled",
                "risk": label,
                "n": len(d),
                "rho": _spearman(x, y),
                "p_value": _spearman_test(x, y, sub_state(random_state, label, "pooled")),
                "method": f"Spearman over runs; permutation p ({PERMUTATIONS:,} pairings)",
            }
        )
        rho, p, k = within_variant_test(x, y, d["variant"].to_numpy(), sub_state(random_state, label, "within"))
        rows.append(
            {
                "scope": "within variants",
                "risk": label,
                "n": len(d),
                "rho": rho,
                "p_value": p,
                "method": (
                    f"mean of the Spearman correlations inside {k} variants; permutation p "
                    f"({PERMUTATIONS:,} permutations of the risks within each variant)"
                ),
            }
        )
    return pd.DataFrame(rows, columns=list(CORRELATION_COLUMNS))


TRAJECTORY_COLUMNS = columns("margin_drops")


def drop_trajectory(evaluations: pd.DataFrame, variant: str) -> pd.DataFrame:
    """Mean final distance (cm) and success rate of ``variant`` at the evaluations ``LAGS`` around each drop of its
    common window (``is_drop`` and ``in_window`` of the evaluations table), averaged over drops, with the mean
    over its window evaluations that are not drops (``reference_distance_cm``). Columns :data:`TRAJECTORY_COLUMNS`."""
    ev = evaluations[evaluations["variant"] == variant]
    at: dict[int, list[tuple[float, float]]] = {lag: [] for lag in LAGS}
    ref = []
    for _, g in ev.groupby("seed", sort=False):
        g = g.sort_values("episode").reset_index(drop=True)
        dist = 100 * g["mean_final_distance"].to_numpy(float)
        succ = g["success_rate"].to_numpy(float)
        win, drop = g["in_window"].to_numpy(bool), g["is_drop"].to_numpy(bool)
        ref += dist[win & ~drop].tolist()
        for i in np.flatnonzero(win & drop):
            for lag in LAGS:
                if 0 <= i + lag < len(g):
                    at[lag].append((dist[i + lag], succ[i + lag]))
    reference = float(np.mean(ref)) if ref else math.nan
    rows = [
        {
            "variant": variant,
            "lag": lag,
            "n_drops": len(v),
            "mean_distance_cm": float(np.mean([a for a, _ in v])) if v else math.nan,
            "mean_success_rate": float(np.mean([b for _, b in v])) if v else math.nan,
            "reference_distance_cm": reference,
        }
        for lag, v in at.items()
    ]
    return pd.DataFrame(rows, columns=list(TRAJECTORY_COLUMNS))
