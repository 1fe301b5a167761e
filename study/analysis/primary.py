"""The design's primary family of tests: the contrasts its ``[primary]`` table names before any run of the version
that tests them, and the interaction of their 2x2 factorial, corrected together.

:func:`primary_table` gives one row per test, in the family's order: each contrast (variant minus baseline of the
family's metric on the primary segment, the common window), then the factorial's interaction (the change of the
first contrast's effect between the two levels of the other factor: a difference of differences). Every test has a
95% bootstrap interval, a two-sided p-value and the p-value of equivalence within the family's margin (TOST); the
family's correction is applied to its two-sided p-values and, separately, to its TOST p-values, and each test gets
a verdict by :data:`PRIMARY_RULE` (:func:`primary_verdict`).

The contrasts' tests are the exact permutation tests of :mod:`study.analysis.inference` (every split of the runs:
10 vs 10 has C(20, 10) = 184,756 splits, the smallest two-sided p-value 2 / C(20, 10), about 1.08e-5). The
interaction's test is the Freedman-Lane residual permutation test (Freedman and Lane 1983; :func:`interaction_p`):
approximate, since the additive fit whose residuals it permutes is estimated.

A design without ``[primary]`` has no primary family: the table is empty, and the report says that every comparison
is secondary (a family is never chosen after the runs).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from study.analysis import comparisons as cmp
from study.analysis import inference as inf
from study.analysis.judge import DIFFERS, EQUIVALENT_WITHIN, NOT_SEPARATED, WAITING
from study.analysis.oscillation import PRIMARY_SEGMENT
from study.analysis.stats import RandomState, as_generator, sub_state
from study.analysis.tablespec import columns

PRIMARY_COLUMNS = columns("primary")
INTERACTION_PERMUTATIONS = 100_000
"""Random permutations of the interaction's test when its distinct assignments exceed
:data:`study.analysis.inference.EXACT_LIMIT` (every one is enumerated otherwise)."""
CONTRAST, INTERACTION = "contrast", "interaction"
EQUIVALENT = EQUIVALENT_WITHIN
"""The verdict of an equivalent test starts with this and ends with the margin: 'equivalent within ±0.05'."""
MIN_RUNS = 2
"""A test is computed when every cell it uses has at least this many runs with a value."""
PRIMARY_RULE = (
    "every test of the primary family is two-sided. A contrast is the variant's mean minus the baseline's over "
    "their runs, tested by the exact permutation test (every split of the runs, by |difference|); the "
    "interaction is the change of the first contrast's effect between the two levels of the other factor (a "
    "difference of differences of cell means), tested by the Freedman-Lane permutation test (the residuals of "
    "the additive two-factor fit permuted over all runs of the four cells, the difference of differences "
    "recomputed each time; approximate, since that fit is estimated). Equivalence to no change within "
    "±margin is two one-sided tests (TOST) of the same kind, the larger p-value. The family's two-sided p-values "
    "are corrected together by {correction}, and its TOST p-values separately. Verdict: *differs* when the "
    "corrected two-sided p < {level:g} and the 95% bootstrap interval excludes 0; else *equivalent within "
    "±margin* when the corrected TOST p < {level:g}; else *not separated*; *waiting for runs* when a cell "
    "the test uses has fewer than two runs with a value (the test keeps its place in the family at p = 1)"
)
"""The verdict rule of :func:`primary_verdict`, formatted with the family's correction (in words) and level."""
SMALL_EFFECTS = (
    "Five or ten seeds a cell show large effects only: a test that does not separate cannot rule out a small "
    "effect, and equivalence within the margin needs runs that vary much less than the margin."
)
"""What the family's run counts can and cannot show (the report says it beside the table)."""


def primary_rule(correction: str, level: float) -> str:
    """:data:`PRIMARY_RULE` for the family's ``correction`` (statsmodels name) and ``level``."""
    return PRIMARY_RULE.format(correction=inf.CORRECTIONS.get(correction, correction), level=level)


def primary_verdict(
    n_min: int, p_adjusted: float, ci_low: float, ci_high: float, p_tost_adjusted: float, margin: float, level: float
) -> str:
    """The verdict of one test by :data:`PRIMARY_RULE`: ``n_min`` is the fewest runs of a cell the test uses,
    the p-values are the family's corrected ones."""
    if n_min < MIN_RUNS:
        return WAITING
    if p_adjusted < level and (ci_low > 0 or ci_high < 0):
        return DIFFERS
    if p_tost_adjusted < level:
        return f"{EQUIVALENT} ±{margin:g}"
    return NOT_SEPARATED


# -- the interaction --------------------------------------------------------------------------------------------
def interaction_weights(fc: cmp.FactorialCells, contrast: tuple[str, str]) -> dict[tuple[int, int], int]:
    """The weights ``(i, j) -> +1 / -1`` of the four cells in the difference of differences oriented by the
    one-factor ``contrast`` (variant, baseline): the same move of its factor at the other level of the other factor,
    minus the contrast. A :class:`ValueError` when the contrast moves both factors (a diagonal of the 2x2)."""
    (iv, jv), (ib, jb) = fc.cell_of(contrast[0]), fc.cell_of(contrast[1])
    if jv == jb and iv != ib:  # moves factor A at B's level jv
        o = 3 - jv
        return {(iv, o): 1, (ib, o): -1, (iv, jv): -1, (ib, jv): 1}
    if iv == ib and jv != jb:  # moves factor B at A's level iv
        o = 3 - iv
        return {(o, jv): 1, (o, jb): -1, (iv, jv): -1, (iv, jb): 1}
    raise ValueError(
        f"the interaction is oriented by a contrast that moves one factor; {contrast[0]} - {contrast[1]} moves both"
    )


def _assignments(sizes: list[int]) -> np.ndarray:
    """Every distinct assignment of ``sum(sizes)`` positions to groups of ``sizes``: ``(count, N)`` arrays of
    positions, group by group (the first ``sizes[0]`` entries are group 0's positions, and so on)."""
    n = sum(sizes)
    out: list[tuple[int, ...]] = []

    def rec(left: tuple[int, ...], k: int, acc: tuple[int, ...]) -> None:
        if k == len(sizes) - 1:
            out.append(acc + left)
            return
        for c in itertools.combinations(left, sizes[k]):
            rest = tuple(i for i in left if i not in c)
            rec(rest, k + 1, acc + c)

    rec(tuple(range(n)), 0, ())
    return np.asarray(out, int).reshape(len(out), n)


def n_assignments(sizes: list[int]) -> int:
    """Distinct assignments of the runs to cells of ``sizes``: the multinomial ``N! / prod(n_k!)``."""
    return math.factorial(sum(sizes)) // math.prod(math.factorial(s) for s in sizes)


def interaction_p(
    values: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], int],
    alternative: str,
    null: float = 0.0,
    random_state: RandomState = 0,
    exact_limit: int = inf.EXACT_LIMIT,
    permutations: int = INTERACTION_PERMUTATIONS,
) -> float:
    """Freedman-Lane permutation p-value of the difference of differences ``D = sum_k w_k mean(cell k)`` against
    ``D = null``.

    ``values[(i, j)]``: a cell's ``(runs,)`` values; ``weights``: :func:`interaction_weights`. ``null`` is taken
    out of the data first (subtracted from the runs of the first cell of weight +1, which moves D by ``-null``),
    then the additive model (intercept, factor A, factor B: ordinary least squares) is fitted
    and its residuals are permuted over all runs of the four cells; D of the fitted values is 0 whatever the fit,
    so each permutation's D is the D of the permuted residuals. ``alternative``: 'greater' (D above ``null``),
    'less' or 'two-sided' (by ``|D - null|``). Exact (the share of every distinct assignment of the residuals to
    the cells, the observed one included) when there are at most ``exact_limit`` of them, else ``(1 + b) / (1 +
    permutations)`` with ``b`` of ``permutations`` random ones at least as extreme. Approximate: exchangeable
    residuals are assumed, and the fit is estimated. NaN when a cell has fewer than two runs."""
    keys = [(1, 1), (1, 2), (2, 1), (2, 2)]
    cells = [inf._finite(values[k]) for k in keys]
    if min(len(c) for c in cells) < MIN_RUNS:
        return math.nan
    sizes = [len(c) for c in cells]
    y = np.concatenate(cells)
    plus = next(k for k in keys if weights[k] == 1)
    label = np.repeat(np.arange(4), sizes)
    y = y - null * (label == keys.index(plus))
    a = np.isin(label, (2, 3)).astype(float)
    b = np.isin(label, (1, 3)).astype(float)
    x = np.stack([np.ones_like(y), a, b], axis=1)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ coef
    w = np.array([weights[k] for k in keys], float)
    bounds = np.cumsum([0, *sizes])

    def stat(r: np.ndarray) -> np.ndarray:  # r: (P, N) residuals in cell order
        return sum(w[k] * r[:, bounds[k] : bounds[k + 1]].mean(axis=1) for k in range(4))

    obs = float(stat(resid[None, :])[0])
    count = n_assignments(sizes)
    if count <= exact_limit:
        null_d = stat(resid[_assignments(sizes)])
        total, extra = len(null_d), 0
    else:
        rng = as_generator(random_state)
        null_d = np.concatenate(
            [
                stat(rng.permuted(np.tile(resid, (m, 1)), axis=1))
                for m in np.diff(np.r_[0:permutations:20_000, permutations])
            ]
        )
        total, extra = len(null_d) + 1, 1
    eps = 1e-12
    if alternative == "two-sided":
        hits = np.sum(np.abs(null_d) >= abs(obs) - eps)
    elif alternative == "greater":
        hits = np.sum(null_d >= obs - eps)
    elif alternative == "less":
        hits = np.sum(null_d <= obs + eps)
    else:
        raise ValueError(f"alternative must be 'greater', 'less' or 'two-sided', got {alternative!r}")
    return float((hits + extra) / total)


def interaction_tost_p(
    values: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], int],
    margin: float,
    random_state: RandomState = 0,
    exact_limit: int = inf.EXACT_LIMIT,
) -> float:
    """Equivalence of the difference of differences to 0 within ``+-margin``: the larger of the one-sided
    :func:`interaction_p` against ``-margin`` ('greater') and against ``+margin`` ('less'). NaN as
    :func:`interaction_p`, or with a margin that is not positive."""
    if not (math.isfinite(margin) and margin > 0):
        return math.nan
    lo = interaction_p(values, weights, "greater", -margin, sub_state(random_state, "low"), exact_limit)
    hi = interaction_p(values, weights, "less", margin, sub_state(random_state, "high"), exact_limit)
    return float(max(lo, hi))


def interaction_smallest_p(sizes: list[int], exact_limit: int = inf.EXACT_LIMIT) -> float:
    """The smallest p-value :func:`interaction_p` can give for cells of ``sizes`` (one over the count of its
    assignments, or of its random permutations plus one)."""
    if min(sizes) < MIN_RUNS:
        return math.nan
    count = n_assignments(sizes)
    return 1 / count if count <= exact_limit else 1 / (INTERACTION_PERMUTATIONS + 1)


# -- the table ------------------------------------------------------------------------------------------------
def _post_hoc(runs: pd.DataFrame | None, variants: list[str], version: int) -> bool:
    """Whether a run of ``variants`` was trained by a code version older than ``version`` (or records none)."""
    if runs is None or runs.empty or "code_version" not in runs:
        return False
    v = pd.to_numeric(runs.loc[runs["variant"].isin(variants), "code_version"], errors="coerce")
    return bool(v.isna().any() or (v < version).any())


def primary_table(
    osc_per_run: pd.DataFrame,
    primary: Any,
    factorial: Any,
    reps: int,
    random_state: RandomState,
    level: float,
    runs: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The primary family's tests (:data:`PRIMARY_RULE`) on the per-run oscillation table: one row per contrast of
    ``primary.contrasts`` (a :class:`study.design.Primary`), then the interaction of ``factorial`` (the
    :class:`study.design.Factorial` it names) when ``primary.interaction``. ``runs``: the report's runs table
    (variant, seed, code_version), for the ``post_hoc`` flag. Columns :data:`PRIMARY_COLUMNS`; an empty table
    when ``primary`` is None (no primary family)."""
    if primary is None:
        return pd.DataFrame(columns=list(PRIMARY_COLUMNS))
    fc = cmp.factorial_cells(osc_per_run, factorial, PRIMARY_SEGMENT, primary.metric)
    margin = float(primary.margin)
    common = {
        "family": primary.family,
        "metric": primary.metric,
        "margin": margin,
        "correction": primary.correction,
        "level": level,
        "fixed_from_version": primary.fixed_from_version,
        "cells": fc.names(),
    }
    rows, p_min_tost = [], []
    for v, b in primary.contrasts:
        x, y = fc.values[fc.cell_of(v)], fc.values[fc.cell_of(b)]
        t = inf.compare(x, y, "two-sided", reps, sub_state(random_state, v, b), margin)
        rows.append(
            common
            | {
                "test": CONTRAST,
                "label": f"{v} - {b}",
                "variant": v,
                "baseline": b,
                "n_runs": t.n,
                "n_runs_baseline": t.m,
                "runs": f"{t.n} vs {t.m}",
                "difference": t.difference,
                "ci_low": t.ci_low,
                "ci_high": t.ci_high,
                "p_two_sided": t.p_two_sided,
                "p_min": t.p_min,
                "p_tost": t.p_equivalence,
                "post_hoc": _post_hoc(runs, [v, b], primary.fixed_from_version),
                "_n": min(t.n, t.m),
            }
        )
        p_min_tost.append(inf.smallest_p(t.n, t.m, "greater"))
    if primary.interaction:
        w = interaction_weights(fc, primary.contrasts[0])
        sizes = [len(fc.values[k]) for k in sorted(fc.values)]
        rs = sub_state(random_state, INTERACTION)
        point, ci = inf.factorial_effects(fc.values, reps, sub_state(rs, "bootstrap"))
        sign = w[(2, 2)]  # the factorial's interaction is (2,2) - (1,2) - (2,1) + (1,1)
        lo, hi = sorted((sign * ci[0, 2], sign * ci[1, 2]))
        v0, b0 = primary.contrasts[0]
        plus = [fc.variants[k] for k in sorted(w) if w[k] == 1]
        minus = [fc.variants[k] for k in sorted(w) if w[k] == -1]
        v1 = next(v for v in plus if v not in (v0, b0))  # the same move at the other level of the other factor
        b1 = next(v for v in minus if v not in (v0, b0))
        rows.append(
            common
            | {
                "test": INTERACTION,
                "label": f"({v1} - {b1}) - ({v0} - {b0})",
                "variant": " + ".join(plus),
                "baseline": " + ".join(minus),
                "n_runs": min(sizes),
                "n_runs_baseline": max(sizes),
                "runs": " / ".join(str(s) for s in sizes),
                "difference": float(sign * point[2]) if np.isfinite(point[2]) else math.nan,
                "ci_low": float(lo) if min(sizes) >= MIN_RUNS else math.nan,
                "ci_high": float(hi) if min(sizes) >= MIN_RUNS else math.nan,
                "p_two_sided": interaction_p(fc.values, w, "two-sided", 0.0, sub_state(rs, "two-sided")),
                "p_min": interaction_smallest_p(sizes),
                "p_tost": interaction_tost_p(fc.values, w, margin, sub_state(rs, "tost")),
                "post_hoc": _post_hoc(runs, list(fc.variants.values()), primary.fixed_from_version),
                "_n": min(sizes),
            }
        )
        p_min_tost.append(interaction_smallest_p(sizes))
    two = inf.judge_family([r["p_two_sided"] for r in rows], [r["p_min"] for r in rows], primary.correction, level)
    tost = inf.judge_family([r["p_tost"] for r in rows], p_min_tost, primary.correction, level)
    for k, r in enumerate(rows):
        n = r.pop("_n")
        ok = n >= MIN_RUNS
        r["p_adjusted"] = float(two.adjusted[k]) if ok else math.nan
        r["p_tost_adjusted"] = float(tost.adjusted[k]) if ok and math.isfinite(r["p_tost"]) else math.nan
        r["verdict"] = primary_verdict(
            n,
            r["p_adjusted"],
            r["ci_low"],
            r["ci_high"],
            r["p_tost_adjusted"] if math.isfinite(r["p_tost_adjusted"]) else 1.0,
            margin,
            level,
        )
    return pd.DataFrame(rows, columns=list(PRIMARY_COLUMNS))
