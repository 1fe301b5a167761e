"""The abstract of the report and the README: the answer first, in at most :data:`MAX_WORDS` words.

A word-stage module: :func:`abstract_context` picks the cells the abstract quotes from the computed tables (the
primary family's ``primary``, the screen's verdicts, the oscillation aggregate, the claims) and formats them; the
sentences are the template ``templates/abstract.md.j2``, chosen by the verdicts. It computes no statistic: every
number is a cell of a table the report writes to ``report/data/`` (:data:`SOURCES` says which).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pandas as pd

from study.analysis import inference as inf
from study.analysis import judge
from study.analysis.markdown import fmt, listing, number_word, pvalue, signed, signed_ci
from study.analysis.oscillation import PRIMARY_SEGMENT, TAIL
from study.analysis.sections import one_row
from study.design import BASE_VARIANT, Design

MAX_WORDS = 200
MAX_NAMED = 10
"""The most variants a list of the abstract names; a longer list is counted, and the table below it names them."""
"""The abstract's length limit (words of its text, Markdown marks aside)."""
SOURCES = {
    "core's short-term risk": ("oscillation_aggregate.csv", "variant=core, segment=window, metric=short_term_risk"),
    "the primary contrasts and interaction": ("primary.csv", "label; columns difference, ci_low, ci_high, verdict"),
    "the collection and objective effects": ("mechanism_effects.csv", "effect; columns value, ci_low, ci_high"),
    "what removes the oscillation": ("screen.csv", "segment=window; column verdict"),
    "the other implementation": ("screen.csv", "segment=window, variant=sb3_core; columns verdict, p_adjusted"),
    "the paper's claims": ("claims.csv", "claim; column verdict"),
    "the README's table: risk [95% CI], runs": (
        "oscillation_aggregate.csv",
        "variant, segment=window, metric=short_term_risk; columns value, ci_low, ci_high, n_runs",
    ),
    "the README's table: p-values, verdict": (
        "screen.csv",
        "variant, segment=window; columns p_adjusted, p_two_sided, verdict, rule",
    ),
}
"""Where each number the abstract prints lives: a description -> (file under report/data/, row key and columns)."""


def _correction(prim: pd.DataFrame) -> str:
    """The primary family's correction in words ('Holm over 3 tests'), '' without a family."""
    if prim.empty:
        return ""
    method = str(prim["correction"].iloc[0])
    return f"{inf.CORRECTIONS.get(method, method)} over {len(prim)} tests"


def _runs_range(design: Design) -> str:
    """How many runs a variant of the design has: 'five' or 'five to ten' (from its seeds and extra seeds)."""
    counts = sorted({len(design.seeds_of(v)) for v in design.variants})
    if not counts:
        return ""
    low, high = number_word(counts[0]), number_word(counts[-1])
    return low if low == high else f"{low} to {high}"


def _names(variants: list[str]) -> str:
    """The variants as a list of names, or counted when there are more than :data:`MAX_NAMED`."""
    if len(variants) > MAX_NAMED:
        return f"{number_word(len(variants))} variants (the table below names them)"
    return listing([f"`{v}`" for v in variants])


def abstract_context(tables: Mapping[str, pd.DataFrame], design: Design) -> dict[str, Any] | None:
    """What ``templates/abstract.md.j2`` words: formatted cells of the result ``tables`` and the verdicts that
    choose its sentences; None while core has no oscillation to report (no converged core run)."""
    agg = tables["oscillation_aggregate"]
    core = one_row(agg, variant=BASE_VARIANT, segment=PRIMARY_SEGMENT, metric="short_term_risk")
    if core is None or not math.isfinite(float(core["value"])):
        return None
    prim = tables.get("primary", pd.DataFrame())
    contrasts = (
        [
            {
                "label": " - ".join(f"`{p}`" for p in str(r["label"]).split(" - ")),
                "value": signed_ci(r["difference"], r["ci_low"], r["ci_high"]),
                "p": pvalue(r["p_adjusted"]),
                "verdict": str(r["verdict"]),
            }
            for _, r in prim[prim["test"] == "contrast"].iterrows()
        ]
        if len(prim)
        else []
    )
    inter = prim[prim["test"] == "interaction"].iloc[0] if len(prim) and (prim["test"] == "interaction").any() else None
    eff = tables.get("mechanism_effects", pd.DataFrame())
    objective = one_row(eff, effect="objective") if len(eff) else None
    sc = tables["screen"]
    sc = sc[sc["segment"] == PRIMARY_SEGMENT] if "segment" in sc else sc
    impl = design.implementation.variant if design.implementation is not None else ""
    changes = sc[sc["variant"] != impl]
    removes = changes.loc[changes["verdict"] == judge.REMOVES, "variant"].tolist()
    reduces = changes.loc[changes["verdict"] == judge.REDUCES, "variant"].tolist()
    worsens = changes.loc[changes["verdict"] == judge.WORSENS, "variant"].tolist()
    unmeasured = changes.loc[changes["verdict"] == judge.NOT_MEASURED, "variant"].tolist()
    other = one_row(sc, variant=impl) if impl else None
    claims = tables["claims"]
    verdicts = claims["verdict"].astype(str) if len(claims) else pd.Series(dtype=str)
    return {
        "core_risk": fmt(core["value"], 2),
        "core_ci": f"[{fmt(core['ci_low'], 2)}, {fmt(core['ci_high'], 2)}]",
        "core_points": f"{100 * float(core['value']):.0f}",
        "core_runs": int(core["n_runs"]),
        "tail": f"{100 * TAIL:.0f}%",
        "runs_range": _runs_range(design),
        "screen_correction": inf.CORRECTIONS.get(design.rules.screen_correction, design.rules.screen_correction),
        "w0": int(design.window[0]),
        "w1": int(design.window[1]),
        "family": str(prim["family"].iloc[0]).removesuffix(" (primary)") if len(prim) else "",
        "n_primary": len(prim),
        "correction": _correction(prim),
        "contrasts": contrasts,
        "all_differ": bool(contrasts) and all(c["verdict"] == judge.DIFFERS for c in contrasts),
        "interaction": (
            {"value": signed(inter["difference"], 2), "verdict": str(inter["verdict"])} if inter is not None else None
        ),
        "objective": (
            signed_ci(objective["value"], objective["ci_low"], objective["ci_high"]) if objective is not None else ""
        ),
        "n_changes": len(changes),
        "removes": _names(removes),
        "n_removes": number_word(len(removes)).capitalize() if removes else "",
        "reduces": _names(reduces),
        "worsens": _names(worsens),
        "n_same": number_word(int((changes["verdict"] == judge.NO_DIFFERENCE).sum())),
        "unmeasured": _names(unmeasured),
        "impl": impl,
        "impl_verdict": str(other["verdict"]) if other is not None else "",
        "impl_risk": fmt(other["variant_mean"], 2) if other is not None else "",
        "impl_p": pvalue(other["p_adjusted"]) if other is not None else "",
        "no_difference": judge.NO_DIFFERENCE,
        "n_claims": len(claims),
        "n_reproduced": number_word(int((verdicts == judge.SUPPORTED).sum())),
        "n_not": number_word(int((verdicts == judge.NOT_SUPPORTED).sum())),
        "n_rest": number_word(int((~verdicts.isin([judge.SUPPORTED, judge.NOT_SUPPORTED])).sum())),
    }


def word_count(text: str) -> int:
    """Words of ``text`` with the Markdown marks (``**``, backticks, link targets) left out."""
    import re

    plain = re.sub(r"\]\([^)]*\)", "]", text)
    plain = re.sub(r"[*`\[\]]", "", plain)
    return len(plain.split())


def screen_rows(tables: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """The short screen table: core, then every variant in the screen's order, each with its short-term risk and
    interval over its converged runs (the oscillation aggregate) beside the screen's p-values and verdict (core's
    verdict empty). A join of two result tables, nothing computed."""
    agg = tables["oscillation_aggregate"]
    agg = agg[(agg["segment"] == PRIMARY_SEGMENT) & (agg["metric"] == "short_term_risk")]
    sc = tables["screen"]
    sc = sc[sc["segment"] == PRIMARY_SEGMENT] if "segment" in sc else sc
    base = pd.DataFrame([{"variant": BASE_VARIANT, "verdict": "", "p_two_sided": math.nan, "p_adjusted": math.nan}])
    rows = pd.concat([base, sc[["variant", "verdict", "p_two_sided", "p_adjusted"]]], ignore_index=True)
    cols = ["variant", "value", "ci_low", "ci_high", "n_runs"]
    return rows.merge(agg[cols], on="variant", how="left")
