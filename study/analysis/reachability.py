"""Claim 6's reachability check, summarized: the share of sampled goals a scripted controller reaches on stock
FetchReach-v4 and with the paper's initial slide position, each also with v3's reset rebuilt on the v4 class, with
Wilson 95% intervals, and where the robot base stood after the resets (the check of the rebuilt state).

The per-goal table is computed by the reachability stage (:func:`study.stages.run_reachability`, which needs
the simulator) into ``<results>/reachability.csv``; this module only reads it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from statsmodels.stats.proportion import proportion_confint

from study.analysis.tablespec import columns
from study.stages import CONFIGS


def wilson(k: float, n: int) -> tuple[float, float]:
    """Wilson 95% score interval of a binomial proportion k / n (statsmodels); NaN when n is 0."""
    if n == 0:
        return math.nan, math.nan
    lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
    return float(lo), float(hi)


def wilson_arrays(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wilson 95% intervals of proportions ``p (k,)`` measured on ``n (k,)`` trials each (statsmodels)."""
    p, n = np.asarray(p, float), np.asarray(n, float)
    lo, hi = proportion_confint(p * n, n, alpha=0.05, method="wilson")
    return np.clip(np.asarray(lo, float), 0, 1), np.clip(np.asarray(hi, float), 0, 1)


SUMMARY_COLUMNS = columns("reachability")


def _mean(g: pd.DataFrame, col: str) -> float:
    return float(pd.to_numeric(g[col], errors="coerce").mean()) if col in g and len(g) else math.nan


def summarize(goals: pd.DataFrame) -> pd.DataFrame:
    """Per config: n_goals, n_reached, fraction, ci_low, ci_high (Wilson), median steps to reach, the robot base's
    slide joints after the resets (mean over goals, and ``base_spread``: their largest distance from that mean,
    m) and the mean horizontal distance from the base to the goal (m). The base columns are NaN for a table
    written before they were recorded."""
    rows = []
    for name in CONFIGS:
        g = goals[goals["config"] == name]
        k, n = int(g["reached"].astype(bool).sum()), len(g)
        lo, hi = wilson(k, n)
        base = [_mean(g, f"base_{c}") for c in "xyz"]
        spread = goal_to_base = math.nan
        if n and {"base_x", "base_y", "base_z", "goal_x", "goal_y"} <= set(g.columns):
            b = g[["base_x", "base_y", "base_z"]].to_numpy(float)
            spread = float(np.max(np.linalg.norm(b - b.mean(axis=0), axis=1)))
            goal_to_base = float(
                np.hypot(g["goal_x"].to_numpy(float) - b[:, 0], g["goal_y"].to_numpy(float) - b[:, 1]).mean()
            )
        rows.append(
            {
                "config": name,
                "n_goals": n,
                "n_reached": k,
                "fraction": k / n if n else math.nan,
                "ci_low": lo,
                "ci_high": hi,
                "median_steps": float(g["steps_to_reach"].median()) if k else math.nan,
                "base_x": base[0],
                "base_y": base[1],
                "base_z": base[2],
                "base_spread": spread,
                "goal_to_base": goal_to_base,
            }
        )
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
