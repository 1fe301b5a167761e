"""The paper's hypotheses tested by the design's comparisons, with manipulation checks, the 2x2 HER factorial and
the buffer dose-response.

A comparison (``study.design.Comparison``) names a variant, its baseline, the factor it moves, the predicted
direction of the variant's post-convergence oscillation, the train.csv diagnostics that must move (``moved``)
and those that must not (``held``), and ``also_moves`` when it moves a second factor. Each comparison is tested
on the per-run oscillation metrics of :mod:`study.analysis.oscillation` by :func:`study.analysis.inference.compare`
and judged by :func:`study.analysis.inference.verdict` within its family (``Comparison.family_name``), corrected
by the design's rules (``study.design.Rules``: Holm for each family of hypothesis comparisons, Benjamini-Hochberg
for the screen against core); the primary metric (:data:`PRIMARY_METRIC` on the primary segment) decides, the
others are the same test as a robustness check, and the same test over every run's window (``window_all``) is
the sensitivity analysis of survivorship.

Manipulation check (:data:`MANIPULATION_RULE`): the late-training mean (last :data:`LATE_EPISODES` episodes) of
each diagnostic per run, the variant's mean against the baseline's per-seed range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from study import schema
from study.analysis import inference as inf
from study.analysis import judge, metrics
from study.analysis.judge import (
    HIGHER,
    LOWER,
    NO_DIFFERENCE,
    NO_RUNS_YET,
    NOT_AFTER_CORRECTION,
    NOT_IN_STUDY,
    NOT_MEASURED,
)
from study.analysis.oscillation import PRIMARY_SEGMENT, SENSITIVITY_SEGMENT
from study.analysis.stats import RandomState, interval_estimates, sub_state
from study.analysis.tablespec import columns
from study.design import Rules

PRIMARY_METRIC = metrics.PRIMARY
"""The oscillation metric on which every verdict rests: the CVaR of the worst 20% of drops between evaluations."""
METRICS = metrics.TESTED
"""Metrics tested for every comparison (the primary first: :mod:`study.analysis.metrics`); the dispersion IQR is not
among them (it misses rare crashes)."""
EQUIVALENCE_MARGIN = 0.05
"""The default equivalence margin of the short-term risk (the design file's ``[rules.margins]`` decides): 5 points
of success, about 1.7 binomial standard errors of a 100-goal success rate at 0.9."""
TESTED_SEGMENTS = (PRIMARY_SEGMENT, SENSITIVITY_SEGMENT, "post")
"""The segments every comparison is tested on: the primary window (runs converged by its start), the same window
over every run (sensitivity to survivorship) and each run's own window from its first >= 0.9."""
LATE_EPISODES = 100
"""Manipulation checks and late diagnostics average the last 100 training episodes of each run."""
WEAK_DIAGNOSTICS = schema.weak_diagnostics()
"""Diagnostics whose check is a weak stand-in for the quantity the hypothesis names (shown with the reason): the
``weak`` notes of :mod:`study.schema`."""
MANIPULATION_RULE = (
    f"per run, the mean of each diagnostic over its last {LATE_EPISODES} training episodes. A *moved* diagnostic "
    "passes when the variant's mean lies outside the range of the baseline's per-seed means and the 95% interval "
    "of the difference excludes 0; a *held* diagnostic passes when the variant's mean lies within that range, or "
    "within the tolerance the design file states in the diagnostic's own unit (entropy: nats). A relative "
    "tolerance is not used: the zero of a differential entropy is arbitrary, and a learned temperature is not "
    "constant across seeds. The comparison passes when every listed diagnostic passes; otherwise its verdict is "
    "*untested*."
)
"""The status of a comparison or factorial row whose variants are in the design but one has no usable run."""
DIAGNOSTIC_NAMES = schema.diagnostic_names()
"""A train.csv diagnostic's name in the text: the ``phrase`` of its column in :mod:`study.schema`."""


def _hypotheses(c: Any) -> str:
    return str(c.hypothesis)


# -- late diagnostics and manipulation checks --------------------------------------------------------------
def late_means(
    train: pd.DataFrame, columns: Sequence[str], last: int = LATE_EPISODES, keep_missing: bool = False
) -> pd.DataFrame:
    """Per run, the mean of each of ``columns`` over its last ``last`` training episodes.

    Columns: variant, seed, then those of ``columns`` that some run logs (NaN where a run never logs the
    diagnostic; a column with no value in any of the runs is left out, or with ``keep_missing`` kept as NaN)."""
    cols = [
        c
        for c in columns
        if keep_missing
        or (c in train.columns and (train.empty or pd.to_numeric(train[c], errors="coerce").notna().any()))
    ]
    rows = []
    for (variant, seed), g in train.groupby(["variant", "seed"], sort=False):
        tail = g[g["episode"] > g["episode"].max() - last]
        row: dict[str, Any] = {"variant": variant, "seed": int(seed)}
        row.update({c: float(pd.to_numeric(tail[c], errors="coerce").mean()) if c in tail else math.nan for c in cols})
        rows.append(row)
    return pd.DataFrame(rows, columns=["variant", "seed", *cols])


MANIPULATION_COLUMNS = columns("manipulation_checks")


def manipulation_checks(
    late: pd.DataFrame,
    comparisons: Sequence[Any],
    reps: int,
    random_state: RandomState,
    tolerance: dict[str, float] | None = None,
) -> pd.DataFrame:
    """One row per comparison and listed diagnostic (columns :data:`MANIPULATION_COLUMNS`), for the comparisons
    whose two variants have runs in ``late`` (the table of :func:`late_means`), by :data:`MANIPULATION_RULE`.

    ``tolerance``: per diagnostic, the difference of means a held diagnostic may show, in its own unit."""
    tolerance = tolerance or {}
    weak = schema.weak_diagnostics()
    rows = []
    present = set(late["variant"])
    for c in comparisons:
        if not {c.variant, c.baseline} <= present:
            continue
        for role, diags in (("moved", tuple(c.moved)), ("held", tuple(c.held))):
            for d in diags:
                x = late.loc[late["variant"] == c.variant, d].to_numpy(float) if d in late else np.array([np.nan])
                y = late.loc[late["variant"] == c.baseline, d].to_numpy(float) if d in late else np.array([np.nan])
                lo, hi = inf.bootstrap_difference(
                    x, y, reps, sub_state(random_state, c.hypothesis, c.variant, c.baseline, d)
                )
                xm = float(np.nanmean(x)) if np.isfinite(x).any() else math.nan
                ym = float(np.nanmean(y)) if np.isfinite(y).any() else math.nan
                yf = y[np.isfinite(y)]
                bmin, bmax = (float(yf.min()), float(yf.max())) if len(yf) else (math.nan, math.nan)
                tol = float(tolerance.get(d, math.nan))
                inside = math.isfinite(xm) and math.isfinite(bmin) and bmin <= xm <= bmax
                if not (math.isfinite(xm) and math.isfinite(ym)):
                    ok = False
                elif role == "moved":
                    excludes = math.isfinite(lo) and (lo > 0 or hi < 0)
                    ok = bool(excludes and not inside) if len(yf) > 1 else xm != ym
                else:
                    ok = bool(inside or (math.isfinite(tol) and abs(xm - ym) <= tol))
                rows.append(
                    {
                        "hypothesis": _hypotheses(c),
                        "variant": c.variant,
                        "baseline": c.baseline,
                        "diagnostic": d,
                        "role": role,
                        "variant_mean": xm,
                        "baseline_mean": ym,
                        "difference": xm - ym,
                        "ci_low": lo,
                        "ci_high": hi,
                        "baseline_min": bmin,
                        "baseline_max": bmax,
                        "tolerance": tol if role == "held" else math.nan,
                        "passes": ok,
                        "note": weak.get(d, ""),
                    }
                )
    return pd.DataFrame(rows, columns=list(MANIPULATION_COLUMNS))


# -- the comparisons -------------------------------------------------------------------------------------
COMPARISON_COLUMNS = columns("comparisons")


def _osc_values(osc: pd.DataFrame, variant: str, segment: str, metric: str) -> np.ndarray:
    d = osc[(osc["variant"] == variant) & (osc["segment"] == segment)]
    return d[metric].to_numpy(float)


def evaluate_comparisons(
    osc: pd.DataFrame,
    comparisons: Sequence[Any],
    design_variants: Sequence[str],
    manipulation: pd.DataFrame,
    reps: int,
    random_state: RandomState,
    rules: Rules | None = None,
    post_hoc: bool = True,
) -> pd.DataFrame:
    """Every declared comparison x segment of :data:`TESTED_SEGMENTS` x metric of :data:`METRICS`: the tests,
    the family correction and the verdict.

    The one-factor comparisons of a family (``Comparison.family_name``) with both variants in the design are
    corrected together per segment and metric by ``rules.hypothesis_correction`` at ``rules.level``; a comparison
    that moves a second factor is in no family (it gets no verdict). ``post_hoc``: the equivalence margins were
    fixed after these runs were trained. ``status``: 'tested' when both variants have runs;
    :data:`NOT_IN_STUDY` when one is not in the design; 'no usable runs yet' when it is but has no run. Columns
    :data:`COMPARISON_COLUMNS`; ``primary`` marks the row whose verdict is the comparison's.
    """
    rules = rules or Rules(margins={PRIMARY_METRIC: EQUIVALENCE_MARGIN})
    rows: list[dict[str, Any]] = []
    tests: list[inf.ComparisonTest | None] = []
    present = set(osc["variant"])
    for c in comparisons:
        base = {
            "hypothesis": _hypotheses(c),
            "family": c.family_name if not c.also_moves else "",
            "question": c.question,
            "variant": c.variant,
            "baseline": c.baseline,
            "factor": c.factor,
            "predicted": c.predicted,
            "also_moves": c.also_moves,
        }
        missing = [v for v in (c.variant, c.baseline) if v not in design_variants]
        empty = [v for v in (c.variant, c.baseline) if v in design_variants and v not in present]
        if missing:
            rows.append(
                base
                | {
                    "family": "",
                    "status": NOT_IN_STUDY,
                    "segment": PRIMARY_SEGMENT,
                    "metric": PRIMARY_METRIC,
                    "primary": True,
                    "manipulation": "n/a",
                    "verdict": inf.UNTESTED,
                    "reason": f"{NOT_IN_STUDY}: {', '.join(missing)}",
                }
            )
            tests.append(None)
            continue
        m = manipulation[(manipulation["variant"] == c.variant) & (manipulation["baseline"] == c.baseline)]
        m = m[m["hypothesis"] == _hypotheses(c)]
        failed = m.loc[~m["passes"].astype(bool), "diagnostic"].tolist()
        manip = "pass" if len(m) and not failed else ("fail: " + ", ".join(failed) if failed else "none declared")
        untested = ""
        if c.also_moves:
            untested = f"also moves {c.also_moves}"
        elif empty:
            untested = f"{NO_RUNS_YET}: {', '.join(empty)}"
        elif failed:
            untested = f"manipulation check fails ({', '.join(failed)})"
        for segment in TESTED_SEGMENTS:
            for metric in METRICS:
                x = _osc_values(osc, c.variant, segment, metric)
                y = _osc_values(osc, c.baseline, segment, metric)
                margin = rules.margins.get(metric, math.nan)
                state = sub_state(random_state, c.hypothesis, c.variant, c.baseline, segment, metric)
                t = inf.compare(x, y, c.predicted, reps, state, margin)
                rows.append(
                    base
                    | {
                        "status": NO_RUNS_YET if empty else "tested",
                        "segment": segment,
                        "metric": metric,
                        "primary": segment == PRIMARY_SEGMENT and metric == PRIMARY_METRIC,
                        "n_runs": t.n,
                        "n_runs_baseline": t.m,
                        "variant_mean": t.variant_mean,
                        "baseline_mean": t.baseline_mean,
                        "difference": t.difference,
                        "ci_low": t.ci_low,
                        "ci_high": t.ci_high,
                        "p_predicted": t.p_predicted,
                        "p_two_sided": t.p_two_sided,
                        "p_min": t.p_min,
                        "margin": t.margin,
                        "p_equivalence": t.p_equivalence,
                        "at_floor": t.at_floor,
                        "sd": t.sd,
                        "mde": t.mde,
                        "runs_for_margin": inf.runs_for_effect(margin, t.sd, "two-sided")
                        if math.isfinite(margin)
                        else math.nan,
                        "manipulation": manip,
                        "_untested": untested,
                    }
                )
                tests.append(t)
    out = pd.DataFrame(rows)
    if "_untested" not in out:
        out["_untested"] = ""
    out["correction"] = ""
    out["family_size"] = np.nan
    out["p_adjusted"] = np.nan
    out["survives"] = False
    in_family = (out["family"].fillna("") != "").to_numpy()
    for _, g in out[in_family].groupby(["family", "segment", "metric"], sort=False):
        idx = g.index.to_numpy()
        fo = inf.judge_family(
            g["p_two_sided"].to_numpy(float), g["p_min"].to_numpy(float), rules.hypothesis_correction, rules.level
        )
        out.loc[idx, "correction"] = fo.name
        out.loc[idx, "family_size"] = fo.size
        out.loc[idx, "p_adjusted"] = fo.adjusted
        out.loc[idx, "survives"] = fo.reject
        for k, i in enumerate(idx):
            t = tests[i]
            assert t is not None
            v, why = inf.verdict(t, str(out.at[i, "_untested"]), fo, k, post_hoc)
            out.at[i, "verdict"], out.at[i, "reason"] = v, why
    for i in np.flatnonzero(~in_family):
        t = tests[i]
        if t is not None:
            v, why = inf.verdict(t, str(out.at[i, "_untested"]) or "in no family")
            out.at[i, "verdict"], out.at[i, "reason"] = v, why
    out["survives"] = out["survives"].astype(bool) & (out["verdict"].isin([inf.SUPPORTED, inf.REVERSED]))
    out["rule"] = judge.comparison_rules(out)
    return out.drop(columns=["_untested"]).reindex(columns=list(COMPARISON_COLUMNS))


SCREEN_COLUMNS = columns("screen")
SCREEN_SEGMENTS = (PRIMARY_SEGMENT, SENSITIVITY_SEGMENT)


def screen(
    osc: pd.DataFrame,
    variants: Sequence[str],
    baseline: str,
    reps: int,
    random_state: RandomState,
    rules: Rules | None = None,
) -> pd.DataFrame:
    """Every variant against ``baseline`` on the primary metric, two-sided, on the primary segment and over every
    run's window (:data:`SCREEN_SEGMENTS`): which variants oscillate less or more (descriptive, for the summary; a
    variant changes several things at once, so this names no cause).

    The tests of one segment are one family, judged by ``rules.screen_correction`` (Benjamini-Hochberg) at
    ``rules.level``. ``effect``: 'lower' / 'higher' when the test survives the correction; :data:`NOT_AFTER_CORRECTION`
    when p < level but it does not survive; 'no significant difference' otherwise; 'not measured' when a side has
    fewer than two runs with a value on the primary segment (a variant that never converges has no
    post-convergence oscillation; it is not in the family)."""
    rules = rules or Rules()
    rows = []
    measured = {
        v
        for v in variants
        if np.isfinite(_osc_values(osc, v, PRIMARY_SEGMENT, PRIMARY_METRIC)).sum() >= 2 and v != baseline
    }
    for segment in SCREEN_SEGMENTS:
        seg_rows = []
        for v in variants:
            if v == baseline:
                continue
            # over every run's window, a variant is measured only where it is on the primary segment: a variant
            # whose runs never converge has no oscillation to measure, whichever runs are counted
            x = _osc_values(osc, v, segment, PRIMARY_METRIC) if v in measured else np.zeros(0)
            y = _osc_values(osc, baseline, segment, PRIMARY_METRIC)
            t = inf.compare(x, y, "two-sided", reps, sub_state(random_state, segment, v, baseline))
            seg_rows.append(
                {
                    "segment": segment,
                    "variant": v,
                    "baseline": baseline,
                    "n_runs": t.n,
                    "n_runs_baseline": t.m,
                    "variant_mean": t.variant_mean,
                    "baseline_mean": t.baseline_mean,
                    "difference": t.difference,
                    "ci_low": t.ci_low,
                    "ci_high": t.ci_high,
                    "p_two_sided": t.p_two_sided,
                    "p_min": t.p_min,
                    "correction": "",
                    "p_adjusted": math.nan,
                    "survives": False,
                    "effect": NOT_MEASURED,
                }
            )
        tested = [r for r in seg_rows if math.isfinite(r["p_two_sided"])]
        fo = inf.judge_family([r["p_two_sided"] for r in tested], [r["p_min"] for r in tested], rules.screen_correction)
        for k, r in enumerate(tested):
            r["correction"], r["p_adjusted"], r["survives"] = fo.name, float(fo.adjusted[k]), bool(fo.reject[k])
            if fo.reject[k]:
                r["effect"] = LOWER if r["difference"] < 0 else HIGHER
            elif r["p_two_sided"] < rules.level:
                r["effect"] = NOT_AFTER_CORRECTION
            else:
                r["effect"] = NO_DIFFERENCE
        rows += seg_rows
    base = [c for c in SCREEN_COLUMNS if c not in ("verdict", "rule")]
    margin = rules.margins.get(PRIMARY_METRIC, EQUIVALENCE_MARGIN)
    return judge.screen_verdicts(pd.DataFrame(rows, columns=base), margin).reindex(columns=list(SCREEN_COLUMNS))


# -- the 2x2 factorial -----------------------------------------------------------------------------------
FACTORIAL_COLUMNS = columns("factorial")
FACTORIAL_SEGMENTS = (PRIMARY_SEGMENT, SENSITIVITY_SEGMENT)
AT_FLOOR_NOTE = "both cells at the floor (no fall in any run): this effect carries no information"


def _levels(cells: dict) -> tuple[list, list]:
    a = list(dict.fromkeys(k[0] for k in cells))
    b = list(dict.fromkeys(k[1] for k in cells))
    if len(a) != 2 or len(b) != 2 or len(cells) != 4:
        raise ValueError(f"a 2x2 factorial needs four cells with two levels per factor, got {list(cells)}")
    return a, b


@dataclass(frozen=True)
class FactorialCells:
    """The per-run values of the four cells of a 2x2 factorial on one metric and segment.

    ``values[(i, j)]``: the finite ``(runs,)`` values of the cell at level ``i`` of factor A and ``j`` of factor B
    (1 = the first level in the order of ``Factorial.cells``); ``variants[(i, j)]``: its variant."""

    levels_a: list[str]
    levels_b: list[str]
    values: dict[tuple[int, int], np.ndarray]
    variants: dict[tuple[int, int], str]

    def names(self) -> str:
        """Every cell's levels, variant and runs with a value, in words (``a, b: variant (n runs) | ...``)."""
        return " | ".join(
            f"{a}, {b}: {self.variants[(i + 1, j + 1)]} ({len(self.values[(i + 1, j + 1)])} runs)"
            for i, a in enumerate(self.levels_a)
            for j, b in enumerate(self.levels_b)
        )

    def short(self, runs: int) -> list[str]:
        """The variants of the cells with fewer than ``runs`` runs with a value, in cell order."""
        return [self.variants[k] for k in sorted(self.values) if len(self.values[k]) < runs]

    def cell_of(self, variant: str) -> tuple[int, int]:
        """The (i, j) of ``variant``'s cell (a :class:`KeyError` when it is no cell of the factorial)."""
        for k, v in self.variants.items():
            if v == variant:
                return k
        raise KeyError(f"{variant!r} is no cell of the factorial: {sorted(self.variants.values())}")


def factorial_cells(osc: pd.DataFrame, factorial: Any, segment: str, metric: str) -> FactorialCells:
    """The cells of ``factorial`` (a :class:`study.design.Factorial`) on ``metric`` of the per-run oscillation
    table ``osc`` at ``segment``: each cell's finite per-run values, the levels in declared order."""
    levels_a, levels_b = _levels(dict(factorial.cells))
    keys = {(i + 1, j + 1): (a, b) for i, a in enumerate(levels_a) for j, b in enumerate(levels_b)}
    variants = {k: factorial.cells[ab] for k, ab in keys.items()}
    values = {k: inf._finite(_osc_values(osc, v, segment, metric)) for k, v in variants.items()}
    return FactorialCells(levels_a, levels_b, values, variants)


def _at_floor(cells: dict[tuple[int, int], np.ndarray], *keys: tuple[int, int]) -> bool:
    return all(len(cells[k]) and bool(np.all(cells[k] <= inf.FLOOR + 1e-12)) for k in keys)


def factorial_table(
    osc: pd.DataFrame,
    factorials: Sequence[Any],
    design_variants: Sequence[str],
    reps: int,
    random_state: RandomState,
    metric: str = PRIMARY_METRIC,
) -> pd.DataFrame:
    """Main effects of the two factors, their interaction and factor B's effect at each level of A, on ``metric``
    (per segment of :data:`FACTORIAL_SEGMENTS`), with 95% intervals.

    The effect of a factor is its second level minus its first (the order of ``Factorial.cells``), averaged over
    the other factor's levels; the interaction is how much factor A's effect changes from B's first to its
    second level. ``note`` says when an effect's cells are all at the floor (:data:`AT_FLOOR_NOTE`). ``cells``
    names each cell's variant and its runs with a value. Columns :data:`FACTORIAL_COLUMNS`; ``status`` is
    'tested', or names the cells not in the design (:data:`NOT_IN_STUDY`) or without runs.
    """
    rows = []
    for f in factorials:
        for segment in FACTORIAL_SEGMENTS:
            fc = factorial_cells(osc, f, segment, metric)
            levels_a, levels_b, finite = fc.levels_a, fc.levels_b, fc.values
            names = fc.names()
            empty = fc.short(1)
            absent = [v for v in f.cells.values() if v not in design_variants]
            if absent:
                status = f"{NOT_IN_STUDY}: {', '.join(absent)}"
            elif empty:
                status = f"{NO_RUNS_YET}: {', '.join(empty)}"
            else:
                status = "tested"

            point, ci = inf.factorial_effects(finite, reps, sub_state(random_state, f.name, segment))
            labels = (
                f"{f.factor_a}: {levels_a[1]} - {levels_a[0]}",
                f"{f.factor_b}: {levels_b[1]} - {levels_b[0]}",
                f"interaction: change of the {f.factor_a} effect from {f.factor_b} {levels_b[0]} to {levels_b[1]}",
                f"{f.factor_b} ({levels_b[1]} - {levels_b[0]}) at {f.factor_a} {levels_a[0]}",
                f"{f.factor_b} ({levels_b[1]} - {levels_b[0]}) at {f.factor_a} {levels_a[1]}",
            )
            notes = (
                "",
                "",
                "",
                AT_FLOOR_NOTE if _at_floor(finite, (1, 1), (1, 2)) else "",
                AT_FLOOR_NOTE if _at_floor(finite, (2, 1), (2, 2)) else "",
            )
            for k, (eff, label) in enumerate(zip(inf.FACTORIAL_EFFECTS, labels, strict=True)):
                rows.append(
                    {
                        "factorial": f.name,
                        "segment": segment,
                        "effect": eff,
                        "label": label,
                        "value": float(point[k]),
                        "ci_low": float(ci[0, k]),
                        "ci_high": float(ci[1, k]),
                        "cells": names,
                        "status": status,
                        "note": notes[k],
                    }
                )
    return pd.DataFrame(rows, columns=list(FACTORIAL_COLUMNS))


# -- the dose-response -----------------------------------------------------------------------------------
DOSE_COLUMNS = columns("dose_response")
DOSE_AGG_COLUMNS = columns("dose_response_aggregate")


def dose_response_tables(
    osc: pd.DataFrame,
    late: pd.DataFrame,
    dose_responses: Sequence[Any],
    reps: int,
    random_state: RandomState,
    metric: str = PRIMARY_METRIC,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The oscillation ``metric`` (primary segment) against the history each variant holds.

    Returns (per run: columns :data:`DOSE_COLUMNS`; per variant, the mean with its 95% interval and the mean
    sampled age: :data:`DOSE_AGG_COLUMNS`)."""
    per, agg = [], []
    w = osc[osc["segment"] == PRIMARY_SEGMENT]
    for dr in dose_responses:
        for v, dose in zip(dr.variants, dr.doses, strict=True):
            d = w[w["variant"] == v].merge(
                late[["variant", "seed", "sample_age_mean"]], on=["variant", "seed"], how="left"
            )
            for _, r in d.iterrows():
                per.append(
                    {
                        "hypothesis": dr.hypothesis,
                        "variant": v,
                        "dose": float(dose),
                        "dose_label": dr.dose_label,
                        "seed": int(r["seed"]),
                        "sample_age_mean": float(r["sample_age_mean"]),
                        "value": float(r[metric]),
                    }
                )
            vals = d[metric].to_numpy(float)
            finite = vals[np.isfinite(vals)]
            lo = hi = math.nan
            if len(finite) >= 2:
                _, ci = interval_estimates(
                    {"m": finite[:, None]}, lambda a: a.mean(0), reps, sub_state(random_state, dr.hypothesis, v)
                )
                lo, hi = float(ci["m"][0][0]), float(ci["m"][1][0])
            agg.append(
                {
                    "hypothesis": dr.hypothesis,
                    "variant": v,
                    "dose": float(dose),
                    "dose_label": dr.dose_label,
                    "sample_age_mean": float(d["sample_age_mean"].mean()) if len(d) else math.nan,
                    "value": float(finite.mean()) if len(finite) else math.nan,
                    "ci_low": lo,
                    "ci_high": hi,
                    "n_runs": len(finite),
                }
            )
    return pd.DataFrame(per, columns=list(DOSE_COLUMNS)), pd.DataFrame(agg, columns=list(DOSE_AGG_COLUMNS))
