"""The same protocol in another implementation: ``sb3_core`` (Stable-Baselines3) against this project's
variants closest to it, with exact permutation tests (a statistics module: :func:`study.analysis.analyze.analyze`
calls it; the report only formats its table)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from study import design as design_mod
from study.analysis import inference as inf
from study.analysis.markdown import parse_tables
from study.analysis.stats import THRESHOLD, TableSeed
from study.analysis.tablespec import columns
from study.design import BASE_VARIANT

IMPLEMENTATION_VARIANT = "sb3_core"
"""The variant trained by another implementation; the report's section on it appears only when it has runs."""
IMPLEMENTATION_BASELINES = ("final_k1", BASE_VARIANT)
"""This project's variants it is compared with, in the report's order."""
DIFFERENCES_DOC = design_mod.REPO_ROOT / "docs" / "implementations.md"
"""The page that lists every known difference between the two implementations (written by hand from reading
both codes); the report quotes its table."""
DIFFERENCES_HEADING = "## Every known difference"
METRICS = (
    ("final success (last five)", "per_run", "final_last5"),
    (f"episodes to {THRESHOLD:g}", "per_run", "episodes_to_threshold"),
    ("short-term risk, common window", "oscillation_window", "short_term_risk"),
)
"""``(label, table, column)`` of each compared quantity (``oscillation_window``: the common window's rows of
``oscillation_per_run``)."""


def implementation_table(
    per_run: pd.DataFrame, oscillation_per_run: pd.DataFrame, variants: list[str], reps: int, rng: TableSeed
) -> pd.DataFrame:
    """``sb3_core`` against each of :data:`IMPLEMENTATION_BASELINES` present: final success, episodes to 0.9 and
    short-term risk over the window, with two-sided exact permutation tests (columns of the output table
    ``implementations``; one row per baseline and metric; empty without ``sb3_core`` runs). Each test draws from
    ``rng.child(baseline, metric)``."""
    cols = list(columns("implementations"))
    if IMPLEMENTATION_VARIANT not in variants:
        return pd.DataFrame(columns=cols)
    tables = {"per_run": per_run, "oscillation_window": oscillation_per_run[oscillation_per_run["segment"] == "window"]}
    rows = []
    for b in IMPLEMENTATION_BASELINES:
        if b not in variants:
            continue
        for metric, name, col in METRICS:
            table = tables[name]
            x = table.loc[table["variant"] == IMPLEMENTATION_VARIANT, col].to_numpy(float)
            y = table.loc[table["variant"] == b, col].to_numpy(float)
            t = inf.compare(x, y, "two-sided", reps, rng.child(b, metric))
            rows.append(
                {
                    "variant": IMPLEMENTATION_VARIANT,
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


def known_differences(doc: Path = DIFFERENCES_DOC) -> pd.DataFrame:
    """The table of the section :data:`DIFFERENCES_HEADING` of ``doc``: one row per difference, its columns the
    table's header (empty without the file or the section). A row whose cell count differs from the header's is
    an error naming the line, so that the report never quotes a mangled table."""
    if not doc.exists():
        return pd.DataFrame()
    text = doc.read_text()
    if DIFFERENCES_HEADING not in text:
        return pd.DataFrame()
    head, section = text.split(DIFFERENCES_HEADING, 1)
    section = section.split("\n## ", 1)[0]
    tables = parse_tables(section)
    if not tables:
        return pd.DataFrame()
    line, header, rows = tables[0]
    first = head.count("\n") + line
    for i, r in enumerate(rows):
        if len(r) != len(header):
            raise ValueError(
                f"{design_mod.rel_path(doc)} line {first + 2 + i}: {len(r)} cells, its table's header has "
                f"{len(header)}: escape a | inside a cell as \\|"
            )
    return pd.DataFrame(rows, columns=header)
