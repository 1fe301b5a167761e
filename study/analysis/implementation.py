"""The same protocol in another implementation: ``sb3_core`` (Stable-Baselines3) against this project's
variants closest to it, with exact permutation tests (a statistics module: :func:`study.analysis.analyze.analyze`
calls it; the report only formats its table)."""

from __future__ import annotations

import pandas as pd

from study.analysis import inference as inf
from study.analysis.stats import THRESHOLD, TableSeed
from study.analysis.tablespec import columns
from study.design import Implementation

METRICS = (
    ("final success (last five)", "per_run", "final_last5"),
    (f"episodes to {THRESHOLD:g}", "per_run", "episodes_to_threshold"),
    ("short-term risk, common window", "oscillation_window", "short_term_risk"),
)
"""``(label, table, column)`` of each compared quantity (``oscillation_window``: the common window's rows of
``oscillation_per_run``)."""


def implementation_table(
    per_run: pd.DataFrame,
    oscillation_per_run: pd.DataFrame,
    variants: list[str],
    reps: int,
    rng: TableSeed,
    implementation: Implementation | None,
) -> pd.DataFrame:
    """The other implementation (the design's ``implementation``, e.g. ``sb3_core``) against each of its baselines
    present: final success, episodes to 0.9 and
    short-term risk over the window, with two-sided exact permutation tests (columns of the output table
    ``implementations``; one row per baseline and metric; empty without ``sb3_core`` runs). Each test draws from
    ``rng.child(baseline, metric)``."""
    cols = list(columns("implementations"))
    if implementation is None or implementation.variant not in variants:
        return pd.DataFrame(columns=cols)
    other = implementation.variant
    tables = {"per_run": per_run, "oscillation_window": oscillation_per_run[oscillation_per_run["segment"] == "window"]}
    rows = []
    for b in implementation.baselines:
        if b not in variants:
            continue
        for metric, name, col in METRICS:
            table = tables[name]
            x = table.loc[table["variant"] == other, col].to_numpy(float)
            y = table.loc[table["variant"] == b, col].to_numpy(float)
            t = inf.compare(x, y, "two-sided", reps, rng.child(b, metric))
            rows.append(
                {
                    "variant": other,
                    "baseline": b,
                    "metric": metric,
                    "variant_mean": t.variant_mean,
                    "baseline_mean": t.baseline_mean,
                    "difference": t.difference,
                    "ci_low": t.ci_low,
                    "ci_high": t.ci_high,
                    "p_two_sided": t.p_two_sided,
                    "n_runs": t.n,
                    "n_runs_baseline": t.m,
                }
            )
    return pd.DataFrame(rows, columns=cols)
