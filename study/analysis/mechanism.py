"""How a converged policy falls: the tables that separate the margin, coverage and objective accounts of the
oscillation, computed from the run folders only.

Three accounts fit the oscillation of a converged policy. *Margin*: the policy parks the gripper a little inside
the 5 cm success threshold and ordinary training wobble pushes many goals across it. *Coverage*: the replay of a
near-deterministic recent policy is narrow, so failures and boundary states leave the data. *Objective*: a high
temperature changes the objective itself and smooths the critic whatever the data. The tables:

- the primary family (:mod:`study.analysis.primary`): the contrasts the design's ``[primary]`` table names and the
  interaction of their factorial, corrected together, each with a verdict;
- :func:`effects_2x2` and :func:`accounts_2x2`: the collection x objective 2x2 (core, wide_collect,
  fixed_alpha_narrow, fixed_alpha: the design's ``[primary]`` factorial, or else its declared factorial
  :data:`FACTORIAL_NAME`; :func:`mechanism_design`) on the primary metric, its main effects and interaction, and
  per account the predictions declared in the comparisons file (``accounts`` of each arm's comparison) beside the
  observed contrasts, with a verdict by :data:`ACCOUNT_RULE`;
- :func:`dose_tables`: the short-term risk against each arm family's own factor (the design's dose families, the
  ``[[dose_family]]`` entries of designs/comparisons.toml: the fixed temperature, the target entropy, the history
  held in episodes), the dose read from each run's config;
- :func:`threshold_tables`: from the per-goal file (:data:`EVAL_GOALS_FILE`), success and short-term risk at
  every threshold of :data:`THRESHOLDS_CM` and "success at any step", on the runs converged at the protocol's 5 cm;
- :func:`drop_anatomy`: at every drop of the common window (:data:`study.analysis.oscillation.DROP`), the share of
  goals that change success, the shift of the median per-goal distance, the classification by
  :data:`DROP_RULE`, and where the lost goals lie (:func:`goal_offsets`: the test goals' positions, derived from
  the run seed as the evaluation derives them);
- :func:`predictor_tables`: which late diagnostic (:data:`PREDICTORS`) predicts the short-term risk across runs,
  Spearman over the variants' medians and within variants (the risks permuted among the runs of each variant).

Every analysis skips a run that lacks a column or file it needs; :func:`skipped_table` names them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from study import schema
from study.analysis import comparisons as cmp
from study.analysis import inference as inf
from study.analysis import margin as mg
from study.analysis import oscillation as osc
from study.analysis import primary as prim
from study.analysis.judge import CONTRADICTED, NOT_JUDGED, NOT_MEASURED, NOT_SEPARATED, SUPPORTED, WAITING
from study.analysis.load import EVAL_GOALS_FILE, TRAIN_INSTRUMENTS, Instruments
from study.analysis.stats import RandomState, as_generator, interval_estimates, sub_state
from study.design import DOSE_KINDS, DoseFamily, Factorial, Primary
from study.seeding import test_seeds

# -- the instruments ------------------------------------------------------------------------------------------
LATE_INSTRUMENTS = tuple(c for c in schema.TRAIN.role("late") if schema.TRAIN.column(c).since > 2)
"""The instrument columns the late diagnostics and the manipulation checks average (where some run logs them):
the late-mean columns of :mod:`study.schema` that the version-2 runs do not have."""
EVAL_INSTRUMENTS = schema.EVALS.since(2)
"""evals.csv columns of the instrumented runs."""
SUCCESS_M = 0.05
"""The env's success threshold (``distance_threshold``), in m."""
THRESHOLDS_CM = (2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 10.0)
"""Success thresholds of the threshold table: success = final distance < threshold."""
ANY_STEP = "any step"
"""The criterion 'success at any step': the episode's minimum distance < the 5 cm threshold."""
FINAL = "final step"
TARGET_RANGE_M = 0.15
"""FetchReach samples a goal uniformly in a cube of +-0.15 m around the gripper's initial position."""
DEFAULT_TARGET_ENTROPY = -4.0
"""The automatic temperature's target entropy when the config leaves it unset: minus the action dimension."""
LEVEL = 0.05


# -- the collection x objective 2x2 ------------------------------------------------------------------------------
FACTORIAL_NAME = "collection x objective"
"""The declared ``[[factorial]]`` the mechanism tables fall back to when the design names no ``[primary]``."""
DEFAULT_METRIC = "short_term_risk"
"""The metric of the mechanism tables when the design names no ``[primary]``."""


@dataclass(frozen=True)
class MechanismDesign:
    """Which 2x2 and which arm contrasts the mechanism tables use (:func:`mechanism_design`)."""

    factorial: Factorial | None
    """The 2x2 (None: the design declares none, and the 2x2 tables are empty)."""
    contrasts: tuple[tuple[str, str], ...]
    """The arm contrasts (variant, baseline) the accounts are judged on."""
    metric: str
    margin: float
    primary: Primary | None
    """The design's primary family, or None."""
    source: str
    """Where the 2x2 comes from, in words (the report says it)."""

    @property
    def cells(self) -> tuple[str, ...]:
        return self.factorial.variants if self.factorial is not None else ()


def mechanism_design(design: Any, margin: float) -> MechanismDesign:
    """The 2x2 of the mechanism tables from ``design`` (a :class:`study.design.Design`): its ``[primary]`` table's
    factorial, contrasts, metric and margin when it has one; else its declared factorial named
    :data:`FACTORIAL_NAME` (whether or not its variants are in the design, so that the report names the cells it
    waits for), the contrasts being the declared comparisons between two of its cells at the same level of its
    second factor (each moves the first factor only: the collection arms), on :data:`DEFAULT_METRIC` with
    ``margin``; else no 2x2. A design without ``[primary]`` has no primary family whatever it declares."""
    p = getattr(design, "primary", None)
    declared = tuple(getattr(design, "declared_factorials", ()))
    if p is not None:
        fac = next((f for f in declared if f.name == p.factorial), None)
        if fac is None:
            raise ValueError(
                f"the [primary] family names factorial {p.factorial!r}, which the design does not declare "
                f"({[f.name for f in declared]}); declare it in the comparisons file"
            )
        src = f"the design's [primary] family {p.family!r} (factorial {fac.name!r})"
        return MechanismDesign(fac, tuple(p.contrasts), p.metric, float(p.margin), p, src)
    fac = next((f for f in declared if f.name == FACTORIAL_NAME), None)
    if fac is None:
        src = f"none: the design names no [primary] family and declares no factorial {FACTORIAL_NAME!r}"
        return MechanismDesign(None, (), DEFAULT_METRIC, float(margin), None, src)
    level_b = {v: b for (_, b), v in fac.cells.items()}
    pairs = [
        (c.variant, c.baseline)
        for c in getattr(design, "declared_comparisons", ())
        if c.variant in level_b and c.baseline in level_b
        if c.variant != c.baseline and level_b[c.variant] == level_b[c.baseline]
    ]
    src = f"the declared factorial {fac.name!r} (the design names no [primary] family)"
    return MechanismDesign(fac, tuple(dict.fromkeys(pairs)), DEFAULT_METRIC, float(margin), None, src)


ACCOUNTS = ("margin", "coverage", "objective")
ACCOUNT_DIRECTIONS = ("higher", "lower", "same", "follows margin")
"""What an account may predict for an arm's short-term risk against its baseline's: a direction, no change, or
'follows margin' (no direction of its own: the risk tracks the measured margin, judged by the predictors)."""
ACCOUNT_RULE = (
    "each arm contrast an account predicts a direction or no change for is classified. A predicted direction "
    "*agrees* when the one-sided exact permutation test in that direction gives p < 0.05 after Holm's correction "
    "over the account's contrasts and the 95% bootstrap interval of the difference excludes 0 on that side; it "
    "is *against* when the two-sided permutation test gives p < 0.05 after Holm with the interval on the other "
    "side of 0, or when the contrast is equivalent to no change (the TOST within the design's margin of the "
    "short-term risk, p < 0.05 after Holm). A predicted no change "
    "agrees when the contrast is equivalent to no change (TOST, p < 0.05 after Holm) and is against when the "
    "two-sided test gives p < 0.05 after Holm and the interval excludes 0. An account is *contradicted* when "
    "any contrast is against it, *supported* when every contrast agrees, and *not separated* otherwise "
    "(the runs cannot tell). A contrast whose runs are all in but with fewer than two converged runs on a side "
    "has no short-term risk to compare: it is *not measured* and judges nothing, and an account with only such "
    "contrasts is not measured. 'follows margin' predictions are judged by the predictor table, not here"
)

# -- the dose-responses -------------------------------------------------------------------------------------------

# -- the drop anatomy -------------------------------------------------------------------------------------------
SHIFT_RATIO = 0.5
"""A drop is a *shift* when the goals that stay successful move outward at least half as far as the goals it loses
(the median rise of their final distances)."""
NEAR_FACTOR = 1.5
"""A lost goal is a *near miss* when its final distance at the drop is below 1.5 x the threshold (7.5 cm)."""
DROP_RULE = (
    f"a drop (success at least {100 * osc.DROP:.0f} points below the previous evaluation, both in a converged run's "
    "common window) is a *shift* when the goals that succeed at both evaluations move outward with the lost ones: "
    f"the median rise of their final distances is at least {SHIFT_RATIO:g} x the median rise of the lost goals' (the "
    "whole distribution moves and the goals nearest the threshold cross it: the margin account); it is *few goals* "
    "otherwise (the bulk stays where it was and the drop is carried by the goals that fail: the coverage account). "
    "A scale-free rule: a tight distribution that parks near the threshold needs only a small shift to lose many goals"
)
SHIFT, FEW = "shift", "few goals"

# -- the predictors ---------------------------------------------------------------------------------------------
MARGIN_PREDICTOR = "final-distance margin"
PREDICTORS: dict[str, str] = {
    "late policy entropy": "entropy",
    "behaviour entropy": "behaviour_entropy",
    "boundary-data share": "boundary_frac",
    "sampled age": "sample_age_mean",
    MARGIN_PREDICTOR: "mean_final_distance",
}
"""Predictor -> the column it is computed from: the late mean (last 100 training episodes) of a train.csv column,
or for the margin 5 cm minus the mean final distance (cm) at the run's converged evaluations (success >= 0.99)."""
LATE_EPISODES = 100
PERMUTATIONS = mg.PERMUTATIONS


# -- shared pieces ------------------------------------------------------------------------------------------------
def _window_values(osc_per_run: pd.DataFrame, variant: str, metric: str = "short_term_risk") -> np.ndarray:
    d = osc_per_run[(osc_per_run["variant"] == variant) & (osc_per_run["segment"] == osc.PRIMARY_SEGMENT)]
    return d[metric].to_numpy(float)


def converged_runs(osc_per_run: pd.DataFrame) -> set[tuple[str, int]]:
    """The runs converged at the protocol's threshold by the common window's start (they have a primary-segment
    short-term risk)."""
    w = osc_per_run[(osc_per_run["segment"] == osc.PRIMARY_SEGMENT) & (osc_per_run["n_points"] > 0)]
    return {(str(v), int(s)) for v, s in w[["variant", "seed"]].itertuples(index=False)}


# -- the 2x2 ------------------------------------------------------------------------------------------------------
EFFECT_COLUMNS = ("effect", "label", "value", "ci_low", "ci_high", "p_value", "cells", "status")
ACCOUNT_COLUMNS = (
    "account",
    "contrast",
    "variant",
    "baseline",
    "predicted",
    "n_runs",
    "n_runs_baseline",
    "difference",
    "ci_low",
    "ci_high",
    "p_deciding",
    "p_holm",
    "p_against",
    "p_against_holm",
    "outcome",
    "verdict",
)


def stratified_permutation_p(
    strata: Sequence[tuple[np.ndarray, np.ndarray]], alternative: str, random_state: RandomState = 0
) -> float:
    """Permutation p-value of the mean over strata of ``mean(x) - mean(y)``, the labels permuted inside each
    stratum only (a main effect of a 2x2 with the other factor held): exact over every combination of splits when
    there are at most :data:`study.analysis.inference.EXACT_LIMIT`, else 100,000 random ones, counted with the
    observed split as ``(1 + hits) / (1 + 100,000)`` (never 0).

    ``strata``: pairs ``(x (n,), y (m,))``; ``alternative``: 'greater', 'less' or 'two-sided' (by the absolute
    statistic). NaN when a stratum has a side with fewer than two runs."""
    parts = []
    for x, y in strata:
        x, y = inf._finite(x), inf._finite(y)
        if min(len(x), len(y)) < 2:
            return math.nan
        parts.append((x, y))
    total = math.prod(inf.n_splits(len(x), len(y)) for x, y in parts)
    obs = float(np.mean([x.mean() - y.mean() for x, y in parts]))
    extra = 0  # the exact null holds the observed split; a random one counts it once more: (1 + hits) / (1 + n)
    if total <= inf.EXACT_LIMIT:
        dists = []
        for x, y in parts:
            pool, n = np.concatenate([x, y]), len(x)
            idx = np.array(list(itertools.combinations(range(len(pool)), n)))
            mask = np.zeros((len(idx), len(pool)), bool)
            mask[np.arange(len(idx))[:, None], idx] = True
            s = pool.sum()
            sx = (mask * pool).sum(axis=1)
            dists.append(sx / n - (s - sx) / len(y))
        null = dists[0]
        for d in dists[1:]:
            null = (null[:, None] + d[None, :]).reshape(-1)
        null = null / len(dists)
    else:
        rng = as_generator(random_state)
        null = np.zeros(100_000)
        for x, y in parts:
            pool, n = np.concatenate([x, y]), len(x)
            perm = rng.permuted(np.tile(pool, (len(null), 1)), axis=1)
            null += perm[:, :n].mean(axis=1) - perm[:, n:].mean(axis=1)
        null = null / len(parts)
        extra = 1
    eps = 1e-12
    if alternative == "two-sided":
        hits = np.sum(np.abs(null) >= abs(obs) - eps)
    elif alternative == "greater":
        hits = np.sum(null >= obs - eps)
    else:
        hits = np.sum(null <= obs + eps)
    return float((hits + extra) / (len(null) + extra))


def effects_2x2(
    osc_per_run: pd.DataFrame,
    reps: int,
    random_state: RandomState,
    factorial: Factorial | None,
    metric: str = DEFAULT_METRIC,
) -> pd.DataFrame:
    """The main effects of the 2x2 ``factorial`` and their interaction on ``metric`` (primary segment), with 95%
    intervals (the stratified bootstrap of :func:`study.analysis.inference.factorial_effects`), the two-sided
    exact permutation test of each main effect inside each level of the other factor
    (:func:`stratified_permutation_p`) and the Freedman-Lane test of the interaction
    (:func:`study.analysis.primary.interaction_p`). Columns :data:`EFFECT_COLUMNS`; ``status`` names the cells
    without two runs; no rows without a factorial."""
    if factorial is None:
        return pd.DataFrame(columns=list(EFFECT_COLUMNS))
    fc = cmp.factorial_cells(osc_per_run, factorial, osc.PRIMARY_SEGMENT, metric)
    levels_a, levels_b, finite = fc.levels_a, fc.levels_b, fc.values
    empty = fc.short(2)
    status = f"{WAITING}: {', '.join(empty)}" if empty else "tested"
    point, ci = inf.factorial_effects(finite, reps, sub_state(random_state, "effects"))
    p_a = stratified_permutation_p(
        [(finite[(2, 1)], finite[(1, 1)]), (finite[(2, 2)], finite[(1, 2)])], "two-sided", sub_state(random_state, "a")
    )
    p_b = stratified_permutation_p(
        [(finite[(1, 2)], finite[(1, 1)]), (finite[(2, 2)], finite[(2, 1)])], "two-sided", sub_state(random_state, "b")
    )
    weights = {(2, 2): 1, (1, 2): -1, (2, 1): -1, (1, 1): 1}  # the factorial's own interaction
    p_ab = prim.interaction_p(finite, weights, "two-sided", 0.0, sub_state(random_state, "interaction"))
    fa, fb = factorial.factor_a, factorial.factor_b
    labels = (
        f"{fa}: {levels_a[1]} - {levels_a[0]}",
        f"{fb}: {levels_b[1]} - {levels_b[0]}",
        f"interaction: change of the {fa} effect from {fb} {levels_b[0]} to {levels_b[1]}",
    )
    rows = []
    for k, (eff, label, p) in enumerate(zip((fa, fb, "interaction"), labels, (p_a, p_b, p_ab), strict=True)):
        rows.append(
            {
                "effect": eff,
                "label": label,
                "value": float(point[k]),
                "ci_low": float(ci[0, k]),
                "ci_high": float(ci[1, k]),
                "p_value": p,
                "cells": fc.names(),
                "status": status,
            }
        )
    return pd.DataFrame(rows, columns=list(EFFECT_COLUMNS))


def declared_predictions(comparisons: Sequence[Any]) -> dict[tuple[str, str], dict[str, str]]:
    """(variant, baseline) -> {account: predicted direction} of every comparison that declares ``accounts``."""
    out = {}
    for c in comparisons:
        acc = dict(getattr(c, "accounts", ()) or ())
        if acc:
            out[(c.variant, c.baseline)] = acc
    return out


def _outcome(t: inf.ComparisonTest, predicted: str) -> tuple[float, float]:
    """(p of the test that makes the contrast agree, p of the test that makes it against) before correction: for
    a direction, the one-sided test in it, and the two-sided test when the difference lies on the other side of 0
    or else the TOST of no change; for 'same', the TOST and the two-sided test."""
    if predicted == "same":
        return t.p_equivalence, t.p_two_sided
    wrong_side = t.difference > 0 if predicted == "lower" else t.difference < 0
    return t.p_predicted, t.p_two_sided if wrong_side else t.p_equivalence


def accounts_2x2(
    osc_per_run: pd.DataFrame,
    predictions: Mapping[tuple[str, str], Mapping[str, str]],
    reps: int,
    random_state: RandomState,
    margin: float,
    contrasts: Sequence[tuple[str, str]],
    metric: str = DEFAULT_METRIC,
) -> pd.DataFrame:
    """Per account and arm contrast (variant minus baseline, ``metric`` over the common window): the declared
    prediction, the observed difference with its interval and tests, the contrast's outcome and the account's
    verdict by :data:`ACCOUNT_RULE`. ``predictions``: :func:`declared_predictions`. Columns
    :data:`ACCOUNT_COLUMNS`; a contrast without runs on both sides gives the outcome :data:`WAITING`, one whose
    runs are in with fewer than two converged on a side :data:`NOT_MEASURED`."""
    tests, values = {}, {}
    for v, b in contrasts:
        x, y = _window_values(osc_per_run, v, metric), _window_values(osc_per_run, b, metric)
        values[(v, b)] = (x, y)
        tests[(v, b)] = inf.compare(x, y, "two-sided", reps, sub_state(random_state, v, b), margin)
    rows = []
    for account in ACCOUNTS:
        acc_rows = []
        for v, b in contrasts:
            pred = dict(predictions.get((v, b), {})).get(account, "")
            t = tests[(v, b)]
            if pred in ("higher", "lower"):  # the one-sided test in the predicted direction
                x, y = values[(v, b)]
                alt = "less" if pred == "lower" else "greater"
                t = replace(t, predicted=pred, p_predicted=inf.permutation_p(x, y, alt, sub_state(random_state, v, b)))
            p_agree, p_against = _outcome(t, pred) if pred in ("higher", "lower", "same") else (math.nan, math.nan)
            acc_rows.append(
                {
                    "account": account,
                    "contrast": f"{v} - {b}",
                    "variant": v,
                    "baseline": b,
                    "predicted": pred or "not declared",
                    "n_runs": t.n,
                    "n_runs_baseline": t.m,
                    "difference": t.difference,
                    "ci_low": t.ci_low,
                    "ci_high": t.ci_high,
                    "p_deciding": p_agree,
                    "p_against": p_against,
                    "_t": t,
                }
            )
        judged = [r for r in acc_rows if r["predicted"] in ("higher", "lower", "same")]
        for r, pa, pg in zip(
            judged,
            inf.holm([r["p_deciding"] for r in judged]),
            inf.holm([r["p_against"] for r in judged]),
            strict=True,
        ):
            r["p_holm"], r["p_against_holm"] = pa, pg
        outcomes = []
        for r in acc_rows:
            t = r.pop("_t")
            r.setdefault("p_holm", math.nan)
            r.setdefault("p_against_holm", math.nan)
            pred = r["predicted"]
            if pred not in ("higher", "lower", "same"):
                r["outcome"] = NOT_JUDGED
                continue
            if min(t.n, t.m) < 2:
                present = min(map(len, values[(r["variant"], r["baseline"])]))  # runs in, converged or not (NaN)
                r["outcome"] = NOT_MEASURED if present >= 2 else WAITING
            else:
                lo, hi = t.ci_low, t.ci_high
                below, above = hi < 0, lo > 0
                if pred == "same":
                    agree = r["p_holm"] < LEVEL
                    against = r["p_against_holm"] < LEVEL and (below or above)
                else:
                    on_side, other = (below, above) if pred == "lower" else (above, below)
                    agree = r["p_holm"] < LEVEL and on_side
                    wrong_side = t.difference > 0 if pred == "lower" else t.difference < 0
                    against = r["p_against_holm"] < LEVEL and (other if wrong_side else True)
                r["outcome"] = "against" if against else ("agrees" if agree else "unclear")
            outcomes.append(r["outcome"])
        measured = [o for o in outcomes if o != NOT_MEASURED]
        if outcomes and not measured:
            verdict = NOT_MEASURED
        elif not outcomes:
            verdict = NOT_JUDGED
        elif "against" in measured:
            verdict = CONTRADICTED
        elif WAITING in measured:
            verdict = WAITING
        elif all(o == "agrees" for o in measured):
            verdict = SUPPORTED
        else:
            verdict = NOT_SEPARATED
        for r in acc_rows:
            r["verdict"] = verdict
        rows += acc_rows
    return pd.DataFrame(rows, columns=list(ACCOUNT_COLUMNS))


# -- the dose-responses -------------------------------------------------------------------------------------------
DOSE_COLUMNS = ("family", "variant", "dose", "late_diagnostic", "late_value", "value", "ci_low", "ci_high", "n_runs")


def dose_of(kind: str, cfg: Mapping[str, Any]) -> float:
    """A run's dose of the ``kind`` (:data:`study.design.DOSE_KINDS`) in the factor's own unit, from its config:
    the fixed temperature (``alpha_init`` with ``learn_alpha`` false), the target entropy (unset:
    :data:`DEFAULT_TARGET_ENTROPY`) with a learned temperature, or the episodes of history the buffer holds
    (capacity / entries per episode, at most the run's episodes; 'final' relabeling with stored copies puts two
    entries per collected step). NaN when the config does not fit."""
    if kind == "fixed_alpha":
        return float(cfg["alpha_init"]) if cfg.get("learn_alpha") is False and "alpha_init" in cfg else math.nan
    if kind == "target_entropy":
        if cfg.get("learn_alpha") is not True:
            return math.nan
        te = cfg.get("target_entropy")
        return DEFAULT_TARGET_ENTROPY if te is None else float(te)
    if kind == "history_episodes":
        try:
            per_step = 2 if cfg.get("her") == "final" and not cfg.get("her_sampling", False) else 1
            held = float(cfg["buffer_size"]) / (float(cfg["max_episode_steps"]) * per_step)
            return min(held, float(cfg["episodes"]))
        except (KeyError, TypeError, ValueError):
            return math.nan
    raise ValueError(f"unknown dose kind {kind!r}; use one of {list(DOSE_KINDS)}")


def dose_tables(
    osc_per_run: pd.DataFrame,
    late: pd.DataFrame,
    configs: Mapping[tuple[str, int], Mapping[str, Any]],
    reps: int,
    random_state: RandomState,
    families: Sequence[DoseFamily] = (),
) -> pd.DataFrame:
    """Per family and variant with runs: its dose (the median over its runs' configs), the late mean of the
    family's diagnostic (``late``), and the mean short-term risk over the common window with its 95%
    interval (rliable). Columns :data:`DOSE_COLUMNS`; variants without runs are left out."""
    rows = []
    w = osc_per_run[osc_per_run["segment"] == osc.PRIMARY_SEGMENT]
    for family in families:
        fam, variants, diag = family.name, family.variants, family.late
        for v in variants:
            seeds = [s for (vv, s) in configs if vv == v]
            if not seeds:
                continue
            doses = [dose_of(family.dose, configs[(v, s)]) for s in seeds]
            vals = w.loc[w["variant"] == v, "short_term_risk"].to_numpy(float)
            finite = vals[np.isfinite(vals)]
            lo = hi = math.nan
            if len(finite) >= 2:
                _, ci = interval_estimates(
                    {"m": finite[:, None]}, lambda a: a.mean(0), reps, sub_state(random_state, fam, v)
                )
                lo, hi = float(ci["m"][0][0]), float(ci["m"][1][0])
            lv = late.loc[late["variant"] == v, diag].to_numpy(float) if diag in late else np.array([])
            rows.append(
                {
                    "family": fam,
                    "variant": v,
                    "dose": float(np.nanmedian(doses)) if np.isfinite(doses).any() else math.nan,
                    "late_diagnostic": diag,
                    "late_value": float(np.nanmean(lv)) if np.isfinite(lv).any() else math.nan,
                    "value": float(finite.mean()) if len(finite) else math.nan,
                    "ci_low": lo,
                    "ci_high": hi,
                    "n_runs": len(finite),
                }
            )
    return pd.DataFrame(rows, columns=list(DOSE_COLUMNS))


# -- thresholds ---------------------------------------------------------------------------------------------------
THRESHOLD_RUN_COLUMNS = ("variant", "seed", "criterion", "threshold_cm", "mean_success", "short_term_risk", "drop_rate")
THRESHOLD_COLUMNS = (
    "variant",
    "criterion",
    "threshold_cm",
    "mean_success",
    "short_term_risk",
    "ci_low",
    "ci_high",
    "drop_rate",
    "n_runs",
)


def success_curves(goals: pd.DataFrame, thresholds_cm: Sequence[float] = THRESHOLDS_CM) -> pd.DataFrame:
    """Per run and evaluation, the share of test goals that succeed at each threshold (final distance below it)
    and at any step (minimum distance below 5 cm). Columns variant, seed, episode, then one per criterion: the
    threshold in cm as text ('2.5', ...) and :data:`ANY_STEP`."""
    g = goals.copy()
    for t in thresholds_cm:
        g[f"{t:g}"] = (g["final_distance"] < t / 100).astype(float)
    g[ANY_STEP] = (g["min_distance"] < SUCCESS_M).astype(float)
    cols = [f"{t:g}" for t in thresholds_cm] + [ANY_STEP]
    return g.groupby(["variant", "seed", "episode"], sort=False)[cols].mean().reset_index()


def threshold_tables(
    goals: pd.DataFrame,
    converged: set[tuple[str, int]],
    window: tuple[int, int],
    variants: Sequence[str],
    reps: int,
    random_state: RandomState,
    thresholds_cm: Sequence[float] = THRESHOLDS_CM,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The oscillation at every threshold, on the ``converged`` runs (converged at the protocol's 5 cm by the
    window's start): per run and criterion over the evaluations of the common ``window``, the mean success, the
    short-term risk and the drop rate of the success curve at that criterion; per variant, their means with the
    risk's 95% interval (rliable, one bootstrap per variant over every criterion).

    Returns (per run: :data:`THRESHOLD_RUN_COLUMNS`, per variant: :data:`THRESHOLD_COLUMNS`)."""
    per: list[dict[str, Any]] = []
    if len(goals):
        curves = success_curves(goals, thresholds_cm)
        crit = [(FINAL, float(t), f"{t:g}") for t in thresholds_cm] + [(ANY_STEP, SUCCESS_M * 100, ANY_STEP)]
        for (v, s), c in curves.groupby(["variant", "seed"], sort=False):
            if (v, int(s)) not in converged:
                continue
            c = c.sort_values("episode")
            c = c[osc.in_window(c["episode"].to_numpy(), window)]
            for name, thr, col in crit:
                x = c[col].to_numpy(float)
                per.append(
                    {
                        "variant": v,
                        "seed": int(s),
                        "criterion": name,
                        "threshold_cm": thr,
                        "mean_success": float(x.mean()) if len(x) else math.nan,
                        "short_term_risk": osc.short_term_risk(x),
                        "drop_rate": osc.drop_rate(x),
                    }
                )
    per_df = pd.DataFrame(per, columns=list(THRESHOLD_RUN_COLUMNS))
    agg = []
    for v in variants:
        d = per_df[per_df["variant"] == v]
        if d.empty:
            continue
        keys = list(dict.fromkeys(zip(d["criterion"], d["threshold_cm"], strict=True)))
        wide = d.pivot_table(index="seed", columns=["criterion", "threshold_cm"], values="short_term_risk", sort=False)
        wide = wide[keys].dropna()
        lo = hi = np.full(len(keys), np.nan)
        if len(wide) >= 2:
            _, ci = interval_estimates(
                {"r": wide.to_numpy(float)}, lambda a: a.mean(0), reps, sub_state(random_state, v)
            )
            lo, hi = ci["r"][0], ci["r"][1]
        for k, (name, thr) in enumerate(keys):
            e = d[(d["criterion"] == name) & (d["threshold_cm"] == thr)]
            r = e["short_term_risk"].to_numpy(float)
            agg.append(
                {
                    "variant": v,
                    "criterion": name,
                    "threshold_cm": thr,
                    "mean_success": float(e["mean_success"].mean()),
                    "short_term_risk": float(np.nanmean(r)) if np.isfinite(r).any() else math.nan,
                    "ci_low": float(lo[k]),
                    "ci_high": float(hi[k]),
                    "drop_rate": float(e["drop_rate"].mean()),
                    "n_runs": int(np.isfinite(r).sum()),
                }
            )
    return per_df, pd.DataFrame(agg, columns=list(THRESHOLD_COLUMNS))


# -- drop anatomy -------------------------------------------------------------------------------------------------
def goal_offsets(run_seed: int, n: int) -> np.ndarray:
    """``(n, 3)`` positions (m) of a run's test goals relative to the gripper's initial position: FetchReach's
    reset draws the goal's offset uniformly in +-:data:`TARGET_RANGE_M` from a generator seeded with the reset
    seed (gymnasium's ``np_random``: PCG64 over ``SeedSequence(seed)``), before any other draw."""
    out = np.empty((n, 3))
    for i, s in enumerate(test_seeds(run_seed, n)):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(s)))
        out[i] = rng.uniform(-TARGET_RANGE_M, TARGET_RANGE_M, size=3)
    return out


DROP_COLUMNS = (
    "variant",
    "seed",
    "episode",
    "success_before",
    "success_at",
    "n_goals",
    "frac_changed",
    "frac_lost",
    "frac_gained",
    "median_before_cm",
    "median_at_cm",
    "median_shift_cm",
    "kept_rise_cm",
    "lost_rise_cm",
    "shift_ratio",
    "lost_near_frac",
    "lost_spread_ratio",
    "kind",
)
GOAL_FAILURE_COLUMNS = ("variant", "seed", "goal", "x_cm", "y_cm", "z_cm", "n_drops", "n_lost", "median_distance_cm")


def _mean_pairwise(p: np.ndarray) -> float:
    if len(p) < 2:
        return math.nan
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    return float(d[np.triu_indices(len(p), 1)].mean())


def drop_anatomy(
    goals: pd.DataFrame, converged: set[tuple[str, int]], window: tuple[int, int]
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every drop of a converged run's common window, from the per-goal file: between the previous evaluation and
    the drop, the share of goals that change success (lost and gained), the median per-goal final distance before
    and at the drop and its shift, the median rise of the kept goals' and of the lost goals' distances and their
    ratio, the share of lost goals that are near misses (below :data:`NEAR_FACTOR` x 5 cm),
    the lost goals' spread (mean pairwise distance of their positions over that of all test goals: about 1 when
    the failures are spread like the goals, small when they lie in one region) and the kind by :data:`DROP_RULE`.

    Per goal of every converged run with drops: its position (:func:`goal_offsets`, cm), at how many of the
    run's drops it was lost, and its median final distance over the window. Returns (drops:
    :data:`DROP_COLUMNS`, goals: :data:`GOAL_FAILURE_COLUMNS`)."""
    drops, per_goal = [], []
    for (v, s), g in goals.groupby(["variant", "seed"], sort=False):
        if (v, int(s)) not in converged:
            continue
        wide = g.pivot_table(index="goal", columns="episode", values="final_distance").sort_index(axis=1)
        eps = wide.columns.to_numpy()
        succ = (wide < SUCCESS_M).mean(axis=0).to_numpy(float)
        pos = goal_offsets(int(s), len(wide)) * 100
        all_spread = _mean_pairwise(pos)
        n_lost = np.zeros(len(wide), int)
        n_drops = 0
        for t in osc.drop_indices(succ):
            if not (window[0] <= eps[t] <= window[1] and window[0] <= eps[t - 1]):
                continue
            before, at = wide.iloc[:, t - 1].to_numpy(float), wide.iloc[:, t].to_numpy(float)
            ok0, ok1 = before < SUCCESS_M, at < SUCCESS_M
            lost, gained = ok0 & ~ok1, ~ok0 & ok1
            n_lost += lost
            n_drops += 1
            shift = 100 * (np.median(at) - np.median(before))
            kept = ok0 & ok1
            kept_rise = float(100 * np.median(at[kept] - before[kept])) if kept.any() else math.nan
            lost_rise = float(100 * np.median(at[lost] - before[lost])) if lost.any() else math.nan
            ratio = kept_rise / lost_rise if lost.any() and kept.any() and lost_rise > 0 else math.nan
            kind = SHIFT if (not kept.any()) or (math.isfinite(ratio) and ratio >= SHIFT_RATIO - 1e-9) else FEW
            drops.append(
                {
                    "variant": v,
                    "seed": int(s),
                    "episode": int(eps[t]),
                    "success_before": float(ok0.mean()),
                    "success_at": float(ok1.mean()),
                    "n_goals": len(at),
                    "frac_changed": float((ok0 != ok1).mean()),
                    "frac_lost": float(lost.mean()),
                    "frac_gained": float(gained.mean()),
                    "median_before_cm": float(100 * np.median(before)),
                    "median_at_cm": float(100 * np.median(at)),
                    "median_shift_cm": float(shift),
                    "kept_rise_cm": kept_rise,
                    "lost_rise_cm": lost_rise,
                    "shift_ratio": ratio,
                    "lost_near_frac": float((at[lost] < NEAR_FACTOR * SUCCESS_M).mean()) if lost.any() else math.nan,
                    "lost_spread_ratio": _mean_pairwise(pos[lost]) / all_spread if lost.sum() >= 2 else math.nan,
                    "kind": kind,
                }
            )
        if not n_drops:
            continue
        in_win = osc.in_window(eps, window)
        med = 100 * np.median(wide.to_numpy(float)[:, in_win], axis=1)
        for i, goal in enumerate(wide.index):
            per_goal.append(
                {
                    "variant": v,
                    "seed": int(s),
                    "goal": int(goal),
                    "x_cm": float(pos[i, 0]),
                    "y_cm": float(pos[i, 1]),
                    "z_cm": float(pos[i, 2]),
                    "n_drops": n_drops,
                    "n_lost": int(n_lost[i]),
                    "median_distance_cm": float(med[i]),
                }
            )
    return pd.DataFrame(drops, columns=list(DROP_COLUMNS)), pd.DataFrame(per_goal, columns=list(GOAL_FAILURE_COLUMNS))


# -- predictors ---------------------------------------------------------------------------------------------------
PREDICTOR_RUN_COLUMNS = ("variant", "seed", "short_term_risk", *PREDICTORS)
PREDICTOR_COLUMNS = ("predictor", "column", "scope", "n", "rho", "p_value", "p_holm", "n_runs", "n_runs_skipped")


def predictor_runs(
    evaluations: pd.DataFrame, osc_per_run: pd.DataFrame, late: pd.DataFrame, converged_success: float = 0.99
) -> pd.DataFrame:
    """Per run: its short-term risk over the common window and every predictor of :data:`PREDICTORS` (NaN where
    the run lacks the column). The margin is 5 cm minus the mean over the run's converged evaluations (success >=
    ``converged_success``) of evals.csv's ``mean_final_distance``, in cm. Columns :data:`PREDICTOR_RUN_COLUMNS`."""
    risk = osc_per_run[osc_per_run["segment"] == osc.PRIMARY_SEGMENT].set_index(["variant", "seed"])["short_term_risk"]
    late_i = late.set_index(["variant", "seed"]) if len(late) else late
    rows = []
    for (v, s), g in evaluations.groupby(["variant", "seed"], sort=False):
        key = (v, int(s))
        conv = g[g["success_rate"] >= converged_success - 1e-9]
        d = pd.to_numeric(conv["mean_final_distance"], errors="coerce").to_numpy(float)
        d = d[np.isfinite(d)]
        row: dict[str, Any] = {"variant": v, "seed": int(s), "short_term_risk": float(risk.get(key, math.nan))}
        for name, col in PREDICTORS.items():
            if name == MARGIN_PREDICTOR:
                row[name] = 100 * SUCCESS_M - 100 * float(d.mean()) if len(d) else math.nan
            elif len(late) and col in late_i.columns and key in late_i.index:
                row[name] = float(late_i.at[key, col])
            else:
                row[name] = math.nan
        rows.append(row)
    return pd.DataFrame(rows, columns=list(PREDICTOR_RUN_COLUMNS))


def predictor_tables(runs: pd.DataFrame, random_state: RandomState) -> pd.DataFrame:
    """Spearman correlation of each predictor with the short-term risk over the runs that have both: over the
    variants' medians (permutation p over the variants) and within variants (the risks permuted among the runs of
    each variant only: :func:`study.analysis.margin.within_variant_test`); Holm over the predictors of a scope.
    ``n``: variants, or variants that count within. Columns :data:`PREDICTOR_COLUMNS`."""
    rows = []
    for name, col in PREDICTORS.items():
        ok = np.isfinite(runs[name].to_numpy(float)) & np.isfinite(runs["short_term_risk"].to_numpy(float))
        d = runs[ok]
        skipped = int((~np.isfinite(runs[name].to_numpy(float))).sum())
        med = d.groupby("variant", sort=False)[[name, "short_term_risk"]].median()
        x, y = med[name].to_numpy(float), med["short_term_risk"].to_numpy(float)
        rho = mg._spearman(x, y)
        p = mg._spearman_test(x, y, sub_state(random_state, name, "medians")) if math.isfinite(rho) else math.nan
        base = {"predictor": name, "column": col, "n_runs": len(d), "n_runs_skipped": skipped}
        rows.append(base | {"scope": "variant medians", "n": len(med), "rho": rho, "p_value": p})
        wr, wp, k = mg.within_variant_test(
            d[name].to_numpy(float),
            d["short_term_risk"].to_numpy(float),
            d["variant"].to_numpy(),
            sub_state(random_state, name, "within"),
        )
        rows.append(base | {"scope": "within variants", "n": k, "rho": wr, "p_value": wp})
    out = pd.DataFrame(rows)
    out["p_holm"] = np.nan
    for _, g in out.groupby("scope", sort=False):
        out.loc[g.index, "p_holm"] = inf.holm(g["p_value"].to_numpy(float))
    return out[list(PREDICTOR_COLUMNS)]


# -- skipped runs -------------------------------------------------------------------------------------------------
ANALYSIS_NEEDS: dict[str, tuple[str, ...]] = {
    "thresholds": (EVAL_GOALS_FILE,),
    "drop anatomy": (EVAL_GOALS_FILE,),
    "predictor: behaviour entropy": ("behaviour_entropy",),
    "predictor: boundary-data share": ("boundary_frac",),
}
"""What each analysis needs beyond the v2 run files (the others need only evals.csv and train.csv)."""
SKIPPED_COLUMNS = ("analysis", "needs", "variant", "n_skipped", "seeds_skipped", "n_used")


def skipped_table(inst: Instruments, variants: Sequence[str]) -> pd.DataFrame:
    """Per analysis of :data:`ANALYSIS_NEEDS` and variant with usable runs: how many runs it skips for lacking a
    column or file it needs (and their seeds) and how many it uses. Only rows that skip a run. Columns
    :data:`SKIPPED_COLUMNS`."""
    rows = []
    for analysis, needs in ANALYSIS_NEEDS.items():
        for v in variants:
            seeds = sorted(s for (vv, s) in inst.missing if vv == v)
            lacking = [s for s in seeds if any(not inst.has(v, s, n) for n in needs)]
            if lacking:
                rows.append(
                    {
                        "analysis": analysis,
                        "needs": ", ".join(needs),
                        "variant": v,
                        "n_skipped": len(lacking),
                        "seeds_skipped": " ".join(map(str, lacking)),
                        "n_used": len(seeds) - len(lacking),
                    }
                )
    return pd.DataFrame(rows, columns=list(SKIPPED_COLUMNS))


# -- everything ---------------------------------------------------------------------------------------------------
TABLES = (
    "primary",
    "mechanism_effects",
    "mechanism_accounts",
    "mechanism_arms",
    "mechanism_doses",
    "mechanism_thresholds",
    "mechanism_threshold_runs",
    "mechanism_drops",
    "mechanism_goal_failures",
    "mechanism_predictors",
    "mechanism_predictor_runs",
    "mechanism_skipped",
)
"""The tables :func:`tables` returns (each written to ``report/data/<name>.csv``)."""


def tables(
    data: Any,
    evaluations: pd.DataFrame,
    osc_per_run: pd.DataFrame,
    reps: int,
    seed: Any,
    margin: float,
    instruments: Instruments | None = None,
) -> dict[str, pd.DataFrame]:
    """Every table of :data:`TABLES` for the usable runs of ``data`` (a :class:`study.analysis.load.StudyData`),
    from the report's evaluations and per-run oscillation tables. ``seed(name)`` gives each table's random state
    (``analyze``'s :func:`study.analysis.stats.table_seed`); ``margin``: the equivalence margin of the short-term
    risk (the 2x2's when the design names no ``[primary]``; :func:`mechanism_design`). The primary family's table
    (:func:`study.analysis.primary.primary_table`) draws from ``seed("primary")``. The instruments are the loaded
    ones (``data.instruments``) unless given."""
    design = data.design
    md = mechanism_design(design, margin)
    inst = instruments or data.instruments
    if inst is None:
        raise ValueError("the study data carries no instruments: load it with study.analysis.load.load_study")
    window = tuple(int(e) for e in design.window)
    conv = converged_runs(osc_per_run)
    train = data.train
    new = [c for c in TRAIN_INSTRUMENTS if c not in train.columns]
    if new and len(inst.train):
        train = train.merge(
            inst.train[["variant", "seed", "episode", *new]], on=["variant", "seed", "episode"], how="left"
        )
    cols = sorted({c for c in (*PREDICTORS.values(), *(f.late for f in design.dose_families)) if c in train.columns})
    late = cmp.late_means(train, cols, LATE_EPISODES, keep_missing=True)
    level = float(getattr(getattr(design, "rules", None), "level", LEVEL))
    out = {
        "primary": prim.primary_table(osc_per_run, md.primary, md.factorial, reps, seed("primary"), level, data.runs),
        "mechanism_effects": effects_2x2(osc_per_run, reps, seed("mechanism_effects"), md.factorial, md.metric),
        "mechanism_accounts": accounts_2x2(
            osc_per_run,
            declared_predictions(design.declared_comparisons),
            reps,
            seed("mechanism_accounts"),
            md.margin,
            md.contrasts,
            md.metric,
        ),
        "mechanism_arms": accounts_2x2(
            osc_per_run,
            declared_predictions(design.declared_comparisons),
            reps,
            seed("mechanism_arms"),
            margin,
            # the arms the report shows: a planned arm joins once its variant is in the design
            [(c.variant, c.baseline) for c in design.reported_comparisons if c.accounts],
        ),
        "mechanism_doses": dose_tables(
            osc_per_run, late, inst.configs, reps, seed("mechanism_doses"), design.dose_families
        ),
    }
    keep = np.array([k in conv for k in zip(inst.goals["variant"], inst.goals["seed"], strict=True)], bool)
    goals = inst.goals[keep]
    out["mechanism_threshold_runs"], out["mechanism_thresholds"] = threshold_tables(
        goals, conv, window, list(data.variants), reps, seed("mechanism_thresholds")
    )
    out["mechanism_drops"], out["mechanism_goal_failures"] = drop_anatomy(goals, conv, window)
    pr = predictor_runs(evaluations, osc_per_run, late)
    out["mechanism_predictor_runs"] = pr
    out["mechanism_predictors"] = predictor_tables(pr, seed("mechanism_predictors"))
    out["mechanism_skipped"] = skipped_table(inst, list(data.variants))
    return {k: out[k] for k in TABLES}
