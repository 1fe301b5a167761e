"""The report's mechanism section in words and tables: the 2x2's effects and accounts, the primary family's words,
the arms, doses, thresholds, drop anatomy and predictors as Markdown (through :func:`study.analysis.views.render_rows`),
from the tables :func:`study.analysis.mechanism.tables` computed; it computes no statistic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from study.analysis import inference as inf
from study.analysis import primary as prim
from study.analysis import views
from study.analysis.load import EVAL_GOALS_FILE
from study.analysis.mechanism import (
    ACCOUNT_RULE,
    ACCOUNTS,
    DROP_RULE,
    FEW,
    FINAL,
    LATE_EPISODES,
    SHIFT,
    THRESHOLDS_CM,
    mechanism_design,
)


# -- the report section -------------------------------------------------------------------------------------------
def _ci(value: float, lo: float, hi: float, digits: int = 3) -> str:
    from study.analysis.markdown import fmt

    if not math.isfinite(value):
        return "n/a"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return fmt(value, digits)
    return f"{fmt(value, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


COLLECTION_PREDICTOR = "behaviour entropy"
"""The predictor that measures the collection a run reached (:data:`PREDICTORS`)."""


def collection_levels(predictor_runs: pd.DataFrame, factorial: Any) -> str | None:
    """The collection each cell of ``factorial`` (a :class:`study.design.Factorial`) reached, in words: per level
    of its first factor, each cell's median over its runs of the late behaviour entropy (``predictor_runs``:
    the ``mechanism_predictor_runs`` table) and how far apart the cells of that level are. None when no cell has a
    run with the value."""
    from study.analysis.markdown import fmt, listing

    col = COLLECTION_PREDICTOR
    have = predictor_runs if col in predictor_runs else pd.DataFrame(columns=["variant", col])
    parts = []
    for level in dict.fromkeys(a for a, _ in factorial.cells):
        cells = [v for (a, _), v in factorial.cells.items() if a == level]
        med = {v: float(have.loc[have["variant"] == v, col].dropna().median()) for v in cells}
        shown = [f"`{v}` {fmt(m, 2)}" for v, m in med.items() if math.isfinite(m)]
        if not shown:
            continue
        done = [m for m in med.values() if math.isfinite(m)]
        apart = f" ({fmt(max(done) - min(done), 2)} apart)" if len(done) == len(cells) and len(done) > 1 else ""
        parts.append(f"{level}: {listing(shown)} nats{apart}")
    if not parts:
        return None
    return (
        "The collection each cell reached (train.csv's `behaviour_entropy`, mean over the last "
        f"{LATE_EPISODES} training episodes, median over the cell's runs): " + "; ".join(parts) + ". A "
        f"{factorial.factor_a} effect is an effect of the levels as reached, not as named."
    )


def _waiting(variants: Sequence[str], present: set[str]) -> list[str]:
    return [f"`{v}`" for v in variants if v not in present]


def primary_context(table: pd.DataFrame, design: Any = None) -> dict[str, Any] | None:
    """The words around the primary family's table (``table``: :func:`study.analysis.primary.primary_table`):
    its name, metric, margin, correction and rule, the version before which it was fixed, the tests waiting for
    runs, the runs with a value per side of its first contrast (beside the design's, when ``design`` is given) and
    the smallest exact two-sided p-value those allow (the table's ``p_min``). None when the design names no
    primary family (an empty table)."""
    from study.analysis.markdown import listing, pvalue

    if table is None or table.empty:
        return None
    first = table.iloc[0]
    planned = None
    if design is not None and getattr(design, "seeds", None):
        planned = {
            "n": int(first["n_runs"]),
            "m": int(first["n_runs_baseline"]),
            "design_n": len(design.seeds_of(first["variant"])),
            "design_m": len(design.seeds_of(first["baseline"])),
            "p_min": pvalue(float(first["p_min"])),
        }
    waiting = table[table["verdict"] == prim.WAITING]
    return {
        "family": first["family"],
        "metric": first["metric"],
        "margin": f"{float(first['margin']):g}",
        "correction": inf.CORRECTIONS.get(first["correction"], first["correction"]),
        "level": f"{float(first['level']):g}",
        "rule": prim.primary_rule(first["correction"], float(first["level"])),
        "version": int(first["fixed_from_version"]),
        "post_hoc": bool(table["post_hoc"].astype(bool).any()),
        "n_tests": len(table),
        "waiting": listing([f"{r['label']}" for _, r in waiting.iterrows()]),
        "planned": planned,
        "small_effects": prim.SMALL_EFFECTS,
    }


def report_context(
    tables: Mapping[str, pd.DataFrame], variants: Sequence[str], figures: set[str], design: Any = None
) -> dict[str, Any]:
    """What the report's mechanism section shows: its tables as Markdown (None where nothing is computable yet),
    the variants each part waits for, the rules, and the figures drawn (``figures``: their names). ``design``
    gives the 2x2's cells (:func:`mechanism_design`; without it, or without a 2x2, the 2x2 parts are None) and the
    primary family's planned runs."""
    from study.analysis.markdown import fmt, listing, pvalue

    present = set(variants)
    eff, acc = tables["mechanism_effects"], tables["mechanism_accounts"]
    md = mechanism_design(design, math.nan) if design is not None else None
    cells = list(md.cells) if md is not None else []
    tested = bool(len(eff)) and (eff["status"] == "tested").all()
    effects = (
        views.render_rows(
            ["effect", "value [95% CI]", "p (two-sided permutation; interaction: Freedman-Lane)"],
            [[r["label"], _ci(r["value"], r["ci_low"], r["ci_high"]), pvalue(r["p_value"])] for _, r in eff.iterrows()],
        )
        if tested
        else None
    )
    accounts = (
        None
        if acc.empty
        else views.render_rows(
            ["account", "contrast", "predicted", "difference [95% CI]", "outcome", "verdict"],
            [
                [
                    r["account"],
                    r["contrast"],
                    r["predicted"],
                    _ci(r["difference"], r["ci_low"], r["ci_high"]),
                    r["outcome"],
                    f"**{r['verdict']}**",
                ]
                for _, r in acc.iterrows()
            ],
        )
    )
    arms = tables["mechanism_arms"]
    arm_rows = []
    for (v, b), g in arms.groupby(["variant", "baseline"], sort=False):
        first = g.iloc[0]
        by = {r["account"]: r for _, r in g.iterrows()}
        arm_rows.append(
            [f"`{v}` - `{b}`", f"{int(first['n_runs'])} / {int(first['n_runs_baseline'])}"]
            + [_ci(first["difference"], first["ci_low"], first["ci_high"])]
            + [
                f"{by[a]['predicted']} ({by[a]['outcome']})"
                if a in by and by[a]["predicted"] != "not declared"
                else "-"
                for a in ACCOUNTS
            ]
        )
    arm_verdicts = {a: str(g["verdict"].iloc[0]) for a, g in arms.groupby("account", sort=False)}
    doses = tables["mechanism_doses"]
    dose_rows = [
        [
            r["family"],
            f"`{r['variant']}`",
            fmt(r["dose"], 3),
            f"{r['late_diagnostic']} {fmt(r['late_value'], 3)}",
            _ci(r["value"], r["ci_low"], r["ci_high"]),
            str(int(r["n_runs"])),
        ]
        for _, r in doses.iterrows()
    ]
    dose_waiting = [
        f"{f.name}: {listing(w)}"
        for f in (design.dose_families if design is not None else ())
        if (w := _waiting(f.variants, set(doses["variant"])))
    ]
    thr = tables["mechanism_thresholds"]
    thr_table = None
    if len(thr):
        keys = list(dict.fromkeys(zip(thr["criterion"], thr["threshold_cm"], strict=True)))
        header = ["variant", "runs"] + [f"{t:g} cm" if c == FINAL else f"{c} ({t:g} cm)" for c, t in keys]
        rows = []
        for v in variants:
            d = thr[thr["variant"] == v]
            if d.empty:
                continue
            vals = {(c, t): r for c, t, r in zip(d["criterion"], d["threshold_cm"], d["short_term_risk"], strict=True)}
            rows.append([f"`{v}`", str(int(d["n_runs"].max()))] + [fmt(vals.get(k, math.nan), 3) for k in keys])
        thr_table = views.render_rows(header, rows)
    drops = tables["mechanism_drops"]
    drop_table = None
    if len(drops):
        rows = []
        for v in variants:
            d = drops[drops["variant"] == v]
            if d.empty:
                continue
            rows.append(
                [
                    f"`{v}`",
                    str(len(d)),
                    str(int((d["kind"] == SHIFT).sum())),
                    str(int((d["kind"] == FEW).sum())),
                    fmt(float(d["frac_changed"].median()), 2),
                    fmt(float(d["median_shift_cm"].median()), 2),
                    fmt(float(d["shift_ratio"].median()), 2),
                    fmt(float(d["lost_near_frac"].median()), 2),
                    fmt(float(d["lost_spread_ratio"].median()), 2),
                ]
            )
        drop_table = views.render_rows(
            [
                "variant",
                "drops",
                SHIFT,
                FEW,
                "goals changing success (median share)",
                "median distance shift (cm)",
                "kept / lost rise (median)",
                "lost goals that are near misses",
                "lost goals' spread / all goals'",
            ],
            rows,
        )
    pred = tables["mechanism_predictors"]
    pred_table = views.render_rows(
        ["predictor", "computed from", "scope", "n", "Spearman rho", "p", "p (Holm)", "runs without a value"],
        [
            [
                r["predictor"],
                f"`{r['column']}`",
                r["scope"],
                str(int(r["n"])),
                fmt(r["rho"], 2),
                pvalue(r["p_value"]),
                pvalue(r["p_holm"]),
                str(int(r["n_runs_skipped"])),
            ]
            for _, r in pred.iterrows()
        ],
    )
    sk = tables["mechanism_skipped"]
    skipped = None
    if len(sk):
        rows = []
        for (analysis, needs), g in sk.groupby(["analysis", "needs"], sort=False):
            used = int(g["n_used"].sum())
            rows.append(
                [
                    analysis,
                    f"`{needs}`",
                    f"{int(g['n_skipped'].sum())} of {int(g['n_skipped'].sum()) + used}",
                    "every variant"
                    if set(g["variant"]) >= present and not used
                    else listing([f"`{v}`" for v in g["variant"]]),
                ]
            )
        skipped = views.render_rows(["analysis", "needs", "runs skipped", "variants"], rows)
    return {
        "primary": primary_context(tables.get("primary", pd.DataFrame()), design),
        "has_2x2": bool(cells),
        "source_2x2": md.source if md is not None else "",
        "cells": listing([f"`{v}`" for v in cells]),
        "waiting_2x2": listing(_waiting(cells, present)),
        "collection_2x2": collection_levels(tables["mechanism_predictor_runs"], md.factorial) if cells else None,
        "effects": effects,
        "accounts": accounts,
        "account_rule": ACCOUNT_RULE,
        "arms": views.render_rows(["arm - baseline", "runs", "difference [95% CI]", *ACCOUNTS], arm_rows)
        if arm_rows
        else None,
        "arm_verdicts": listing([f"{a} **{arm_verdicts[a]}**" for a in ACCOUNTS if a in arm_verdicts]),
        "doses": views.render_rows(
            ["factor", "variant", "dose", "late diagnostic", "short-term risk [95% CI]", "runs"], dose_rows
        )
        if dose_rows
        else None,
        "dose_waiting": dose_waiting,
        "thresholds": thr_table,
        "thresholds_cm": listing([f"{t:g}" for t in THRESHOLDS_CM]),
        "drops": drop_table,
        "drop_rule": DROP_RULE,
        "predictors": pred_table,
        "skipped": skipped,
        "goals_file": EVAL_GOALS_FILE,
        "figures": figures,
    }
