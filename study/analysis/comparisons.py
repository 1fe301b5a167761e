"""The paper's hypotheses tested by the design's comparisons, with manipulation checks, the 2x2 HER factorial and
the buffer dose-response.

A comparison (``study.design.Comparison``) names a variant, its baseline, the factor it moves, the predicted
direction of the variant's post-convergence oscillation, the train.csv diagnostics that must move (``moved``)
and those that must not (``held``), and ``also_moves`` when it moves a second factor. Each comparison is tested
on the per-run oscillation metrics of :mod:`study.analysis.oscillation` by :func:`study.analysis.inference.compare`
and judged by :func:`study.analysis.inference.verdict`; the primary metric (:data:`PRIMARY_METRIC` on the
primary segment) decides, the others are the same test as a robustness check.

Manipulation check (:data:`MANIPULATION_RULE`): the late-training mean (last :data:`LATE_EPISODES` episodes) of
each diagnostic per run, variant minus baseline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from study.analysis import inference as inf
from study.analysis.oscillation import PRIMARY_SEGMENT, SEGMENTS
from study.analysis.stats import RandomState, interval_estimates

PRIMARY_METRIC = "short_term_risk"
"""The oscillation metric on which every verdict rests: the CVaR of the worst 20% of drops between evaluations."""
METRICS = ("short_term_risk", "drop_rate", "long_term_risk", "std")
"""Metrics tested for every comparison (the primary first); the dispersion IQR is not among them (it misses
rare crashes)."""
EQUIVALENCE_MARGIN = 0.03
"""A difference in short-term risk too small to matter: 3 points of success, about one binomial standard error
of a 100-goal success rate at 0.9. Reported as the runs per arm that would rule it out at the observed spread."""
LATE_EPISODES = 100
"""Manipulation checks and late diagnostics average the last 100 training episodes of each run."""
MOVED_RELATIVE = 0.10
HELD_RELATIVE = 0.10
MANIPULATION_RULE = (
    f"a *moved* diagnostic passes when the 95% interval of the difference of late means (last {LATE_EPISODES} "
    f"episodes of each run) excludes 0 and the difference is more than {MOVED_RELATIVE:.0%} of the baseline's mean; "
    f"a *held* diagnostic passes when the difference is within {HELD_RELATIVE:.0%} of the baseline's mean. The "
    "comparison passes when every listed diagnostic passes; otherwise its verdict is *untested*."
)
NOT_IN_STUDY = "not in this study yet"
DIAGNOSTIC_NAMES = {
    "alpha": "temperature alpha",
    "entropy": "policy entropy (nats)",
    "sample_age_mean": "mean sampled age (episodes)",
    "sample_age_p90": "90th percentile of sampled age (episodes)",
    "relabeled_frac": "relabeled share of sampled batches",
    "relabel_goal_dist": "relabeled-goal distance to the original goal (m)",
    "relabeled_reward0_frac": "relabeled samples with reward 0",
    "buffer_fill": "buffer fill (entries)",
}


def _hypotheses(c: Any) -> str:
    return str(c.hypothesis)


# -- late diagnostics and manipulation checks --------------------------------------------------------------
def late_means(train: pd.DataFrame, columns: Sequence[str], last: int = LATE_EPISODES) -> pd.DataFrame:
    """Per run, the mean of each of ``columns`` over its last ``last`` training episodes.

    Columns: variant, seed, then ``columns`` (NaN where a run never logs the diagnostic)."""
    cols = [c for c in columns if c in train.columns]
    rows = []
    for (variant, seed), g in train.groupby(["variant", "seed"], sort=False):
        tail = g[g["episode"] > g["episode"].max() - last]
        row: dict[str, Any] = {"variant": variant, "seed": int(seed)}
        row.update({c: float(pd.to_numeric(tail[c], errors="coerce").mean()) for c in cols})
        rows.append(row)
    return pd.DataFrame(rows, columns=["variant", "seed", *cols])


MANIPULATION_COLUMNS = (
    "hypothesis",
    "variant",
    "baseline",
    "diagnostic",
    "role",
    "variant_mean",
    "baseline_mean",
    "difference",
    "ci_low",
    "ci_high",
    "relative",
    "passes",
)


def manipulation_checks(
    late: pd.DataFrame, comparisons: Sequence[Any], reps: int, random_state: RandomState
) -> pd.DataFrame:
    """One row per comparison and listed diagnostic (columns :data:`MANIPULATION_COLUMNS`), for the comparisons
    whose two variants have runs in ``late`` (the table of :func:`late_means`)."""
    rows = []
    present = set(late["variant"])
    for c in comparisons:
        if not {c.variant, c.baseline} <= present:
            continue
        for role, diags in (("moved", tuple(c.moved)), ("held", tuple(c.held))):
            for d in diags:
                x = late.loc[late["variant"] == c.variant, d].to_numpy(float) if d in late else np.array([np.nan])
                y = late.loc[late["variant"] == c.baseline, d].to_numpy(float) if d in late else np.array([np.nan])
                lo, hi = inf.bootstrap_difference(x, y, reps, random_state)
                xm = float(np.nanmean(x)) if np.isfinite(x).any() else math.nan
                ym = float(np.nanmean(y)) if np.isfinite(y).any() else math.nan
                rel = abs(xm - ym) / abs(ym) if math.isfinite(ym) and ym != 0 else math.nan
                if not (math.isfinite(xm) and math.isfinite(ym)):
                    ok = False
                elif role == "moved":
                    excludes = math.isfinite(lo) and (lo > 0 or hi < 0)
                    ok = bool(excludes and (rel > MOVED_RELATIVE if math.isfinite(rel) else xm != ym))
                else:
                    ok = bool(rel <= HELD_RELATIVE if math.isfinite(rel) else xm == ym)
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
                        "relative": rel,
                        "passes": ok,
                    }
                )
    return pd.DataFrame(rows, columns=list(MANIPULATION_COLUMNS))


# -- the comparisons -------------------------------------------------------------------------------------
COMPARISON_COLUMNS = (
    "hypothesis",
    "question",
    "variant",
    "baseline",
    "factor",
    "predicted",
    "also_moves",
    "status",
    "segment",
    "metric",
    "primary",
    "n_runs",
    "n_runs_baseline",
    "variant_mean",
    "baseline_mean",
    "difference",
    "ci_low",
    "ci_high",
    "p_predicted",
    "p_two_sided",
    "p_min",
    "sd",
    "mde",
    "runs_for_margin",
    "manipulation",
    "verdict",
    "reason",
)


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
) -> pd.DataFrame:
    """Every declared comparison x segment (window, post) x metric of :data:`METRICS`: the tests and the verdict.

    ``status``: 'tested' when both variants have runs; :data:`NOT_IN_STUDY` when one is not in the design;
    'no usable runs yet' when it is but has no run. Columns :data:`COMPARISON_COLUMNS`; ``primary`` marks the
    row whose verdict is the comparison's.
    """
    rows = []
    present = set(osc["variant"])
    for c in comparisons:
        base = {
            "hypothesis": _hypotheses(c),
            "question": c.question,
            "variant": c.variant,
            "baseline": c.baseline,
            "factor": c.factor,
            "predicted": c.predicted,
            "also_moves": c.also_moves,
        }
        missing = [v for v in (c.variant, c.baseline) if v not in design_variants]
        empty = [v for v in (c.variant, c.baseline) if v in design_variants and v not in present]
        if missing or empty:
            status = NOT_IN_STUDY if missing else "no usable runs yet"
            who = ", ".join(missing or empty)
            rows.append(
                base
                | {
                    "status": status,
                    "segment": PRIMARY_SEGMENT,
                    "metric": PRIMARY_METRIC,
                    "primary": True,
                    "manipulation": "n/a",
                    "verdict": inf.UNTESTED,
                    "reason": f"{status}: {who}",
                }
            )
            continue
        m = manipulation[(manipulation["variant"] == c.variant) & (manipulation["baseline"] == c.baseline)]
        m = m[m["hypothesis"] == _hypotheses(c)]
        failed = m.loc[~m["passes"].astype(bool), "diagnostic"].tolist()
        manip = "pass" if len(m) and not failed else ("fail: " + ", ".join(failed) if failed else "none declared")
        untested = ""
        if c.also_moves:
            untested = f"also moves {c.also_moves}"
        elif failed:
            untested = f"manipulation check fails ({', '.join(failed)})"
        for segment in (s for s in SEGMENTS if s != "whole"):
            for metric in METRICS:
                x = _osc_values(osc, c.variant, segment, metric)
                y = _osc_values(osc, c.baseline, segment, metric)
                t = inf.compare(x, y, c.predicted, reps, random_state)
                v, why = inf.verdict(t, untested)
                rows.append(
                    base
                    | {
                        "status": "tested",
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
                        "sd": t.sd,
                        "mde": t.mde,
                        "runs_for_margin": inf.runs_for_effect(
                            EQUIVALENCE_MARGIN, t.sd, "two-sided" if c.predicted == "two-sided" else "greater"
                        )
                        if metric == PRIMARY_METRIC
                        else math.nan,
                        "manipulation": manip,
                        "verdict": v,
                        "reason": why,
                    }
                )
    return pd.DataFrame(rows, columns=list(COMPARISON_COLUMNS))


SCREEN_COLUMNS = (
    "variant",
    "baseline",
    "n_runs",
    "n_runs_baseline",
    "variant_mean",
    "baseline_mean",
    "difference",
    "ci_low",
    "ci_high",
    "p_two_sided",
    "effect",
)
LOWER, HIGHER, NO_DIFFERENCE, NOT_MEASURED = "lower", "higher", "no significant difference", "not measured"


def screen(
    osc: pd.DataFrame, variants: Sequence[str], baseline: str, reps: int, random_state: RandomState
) -> pd.DataFrame:
    """Every variant against ``baseline`` on the primary metric and segment, two-sided: which variants oscillate
    less or more (descriptive, for the summary; a variant changes several things at once, so this names no cause).

    ``effect``: 'lower' / 'higher' when the exact permutation test gives p < 0.05, else 'no significant
    difference'; 'not measured' when a side has fewer than two runs with a value (a variant that never converges
    has no post-convergence oscillation)."""
    rows = []
    for v in variants:
        if v == baseline:
            continue
        x = _osc_values(osc, v, PRIMARY_SEGMENT, PRIMARY_METRIC)
        y = _osc_values(osc, baseline, PRIMARY_SEGMENT, PRIMARY_METRIC)
        t = inf.compare(x, y, "two-sided", reps, random_state)
        if not math.isfinite(t.p_two_sided):
            effect = NOT_MEASURED
        elif t.p_two_sided < inf.ALPHA:
            effect = LOWER if t.difference < 0 else HIGHER
        else:
            effect = NO_DIFFERENCE
        rows.append(
            {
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
                "effect": effect,
            }
        )
    return pd.DataFrame(rows, columns=list(SCREEN_COLUMNS))


# -- the 2x2 factorial -----------------------------------------------------------------------------------
FACTORIAL_COLUMNS = ("factorial", "effect", "label", "value", "ci_low", "ci_high", "cells", "status")


def _levels(cells: dict) -> tuple[list, list]:
    a = list(dict.fromkeys(k[0] for k in cells))
    b = list(dict.fromkeys(k[1] for k in cells))
    if len(a) != 2 or len(b) != 2 or len(cells) != 4:
        raise ValueError(f"a 2x2 factorial needs four cells with two levels per factor, got {list(cells)}")
    return a, b


def factorial_table(
    osc: pd.DataFrame,
    factorials: Sequence[Any],
    design_variants: Sequence[str],
    reps: int,
    random_state: RandomState,
    metric: str = PRIMARY_METRIC,
) -> pd.DataFrame:
    """Main effects of the two factors and their interaction on ``metric`` (primary segment), with 95% intervals.

    The effect of a factor is its second level minus its first (the order of ``Factorial.cells``), averaged over
    the other factor's levels; the interaction is how much factor A's effect changes from B's first to its
    second level. Columns :data:`FACTORIAL_COLUMNS`; ``status`` is 'tested', or names the cells not in the
    design (:data:`NOT_IN_STUDY`) or without runs.
    """
    rows = []
    for f in factorials:
        levels_a, levels_b = _levels(dict(f.cells))
        cells = {
            (i + 1, j + 1): _osc_values(osc, f.cells[(a, b)], PRIMARY_SEGMENT, metric)
            for i, a in enumerate(levels_a)
            for j, b in enumerate(levels_b)
        }
        names = " | ".join(f"{a}, {b}: {f.cells[(a, b)]}" for a in levels_a for b in levels_b)
        empty = [
            f.cells[(a, b)]
            for i, a in enumerate(levels_a)
            for j, b in enumerate(levels_b)
            if not np.isfinite(cells[(i + 1, j + 1)]).any()
        ]
        absent = [v for v in f.cells.values() if v not in design_variants]
        if absent:
            status = f"{NOT_IN_STUDY}: {', '.join(absent)}"
        elif empty:
            status = f"no usable runs yet: {', '.join(empty)}"
        else:
            status = "tested"
        point, ci = inf.factorial_effects(cells, reps, random_state)
        labels = (
            f"{f.factor_a}: {levels_a[1]} - {levels_a[0]}",
            f"{f.factor_b}: {levels_b[1]} - {levels_b[0]}",
            f"interaction: change of the {f.factor_a} effect from {f.factor_b} {levels_b[0]} to {levels_b[1]}",
        )
        for k, (eff, label) in enumerate(zip(inf.FACTORIAL_EFFECTS, labels, strict=True)):
            rows.append(
                {
                    "factorial": f.name,
                    "effect": eff,
                    "label": label,
                    "value": float(point[k]),
                    "ci_low": float(ci[0, k]),
                    "ci_high": float(ci[1, k]),
                    "cells": names,
                    "status": status,
                }
            )
    return pd.DataFrame(rows, columns=list(FACTORIAL_COLUMNS))


# -- the dose-response -----------------------------------------------------------------------------------
DOSE_COLUMNS = ("hypothesis", "variant", "dose", "dose_label", "seed", "sample_age_mean", "value")
DOSE_AGG_COLUMNS = (
    "hypothesis",
    "variant",
    "dose",
    "dose_label",
    "sample_age_mean",
    "value",
    "ci_low",
    "ci_high",
    "n_runs",
)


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
                _, ci = interval_estimates({"m": finite[:, None]}, lambda a: a.mean(0), reps, random_state)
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
