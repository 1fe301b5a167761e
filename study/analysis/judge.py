"""The verdicts of the report: every label a verdict column can hold, each string defined here once, and the rules
that turn a computed table into verdict columns.

A verdict is a column of the table it is computed from (``verdict``, with ``rule``: the rule that gave it), so a
reader who cites a row cites its verdict. This module imports nothing of the analysis that words or renders the
report: its labels are data, the sentences that use them are the word stage's.
"""

from __future__ import annotations

import math

import pandas as pd

# -- a test of a comparison (the hypotheses' families and the accounts' arms) -------------------------------
SUPPORTED = "supported"
REVERSED = "reversed"
INCONCLUSIVE = "inconclusive"
UNTESTED = "untested"
EQUIVALENT = "equivalent"
NO_INFORMATION = "no information"
TOO_FEW_RUNS = "too few runs"
FAMILY_SIZE = "untested at this family size"
NOT_IN_STUDY = "not in this study yet"
NO_RUNS_YET = "no usable runs yet"

# -- the primary family ------------------------------------------------------------------------------------
DIFFERS = "differs"
EQUIVALENT_WITHIN = "equivalent within"
"""The primary family's verdict of an equivalent test starts with this and ends with the margin: 'equivalent
within ±0.05'."""
NOT_SEPARATED = "not separated"
WAITING = "waiting for runs"
"""A verdict whose runs are not all in: the primary family's, an account's, a previous study's item."""

# -- an account of the mechanism ---------------------------------------------------------------------------
CONTRADICTED = "contradicted"
NOT_JUDGED = "not judged here"

# -- the screen against core -------------------------------------------------------------------------------
LOWER = "lower"
HIGHER = "higher"
NO_DIFFERENCE = "no significant difference"
NOT_MEASURED = "not measured"
"""A variant (or contrast) with fewer than two converged runs on a side: no post-convergence oscillation to
compare."""
NOT_AFTER_CORRECTION = "p < 0.05, not after correction"
REMOVES = "removes"
REDUCES = "reduces"
WORSENS = "worsens"

# -- the paper's claims ------------------------------------------------------------------------------------
NOT_SUPPORTED = "not supported"
DESCRIPTIVE = "descriptive"

# -- the findings and the previous study -------------------------------------------------------------------
UNDECIDED = "undecided"
COMPARED = "compared"

SCREEN_RULE = (
    "exact two-sided permutation test against core, corrected over the segment's family (the correction column); "
    "removes: lower after correction and the variant's mean risk below the equivalence margin ({margin:g}); "
    "reduces: lower after correction, mean at or above the margin; worsens: higher after correction; otherwise "
    "the test's effect label"
)
"""The screen's verdict rule, formatted with the design's equivalence margin (the family's correction is its own
column: the rule of a row does not move when variants join the family)."""


def screen_verdict(effect: str, variant_mean: float, margin: float) -> str:
    """The screen's verdict of one variant from its ``effect`` label (:data:`LOWER`, :data:`HIGHER`, ...) and its
    mean short-term risk: lower and under ``margin`` removes the oscillation, lower and at or above it reduces
    it, higher worsens it; any other effect is its own verdict."""
    if effect == LOWER:
        return REMOVES if math.isfinite(variant_mean) and variant_mean < margin else REDUCES
    if effect == HIGHER:
        return WORSENS
    return effect


def screen_verdicts(screen: pd.DataFrame, margin: float) -> pd.DataFrame:
    """``screen`` (one row per segment and variant: ``effect``, ``variant_mean``) with its ``verdict`` and
    ``rule`` columns filled by :func:`screen_verdict` and :data:`SCREEN_RULE`."""
    out = screen.copy()
    out["verdict"] = [
        screen_verdict(str(e), float(m), margin)
        for e, m in zip(out["effect"], out["variant_mean"].astype(float), strict=True)
    ]
    out["rule"] = [
        SCREEN_RULE.format(margin=margin)
        if v != NOT_MEASURED
        else "fewer than two converged runs on a side: not in the family"
        for v in out["verdict"]
    ]
    return out


COMPARISON_RULE = (
    "exact permutation test of the prediction, corrected over its family (the correction column); supported: "
    "survives in the predicted direction; reversed: survives against it; equivalent: TOST within ±margin; "
    "untested: no run count could survive; inconclusive otherwise"
)
"""The rule of a hypothesis comparison's verdict (:func:`study.analysis.inference.verdict`)."""
IN_NO_FAMILY_RULE = "in no family: the test is shown, not judged against a corrected threshold"


def comparison_rules(comparisons: pd.DataFrame) -> pd.Series:
    """The ``rule`` column of the comparisons table: :data:`COMPARISON_RULE` for a row in a family, else
    :data:`IN_NO_FAMILY_RULE`."""
    return pd.Series(
        [COMPARISON_RULE if c else IN_NO_FAMILY_RULE for c in comparisons["correction"].fillna("")],
        index=comparisons.index,
        dtype=object,
    )
