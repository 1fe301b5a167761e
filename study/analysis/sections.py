"""The report's tables and generated sentences, section by section: Markdown strings and plain values built
from the tables of :func:`study.analysis.analyze.analyze` (the template ``templates/report.md.j2`` holds the words
around them): the summary, results, oscillations, hypotheses, the other implementation and the previous study's
verdicts. The claims and the appendix are in :mod:`study.analysis.appendix`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from study import design as design_mod
from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import figures, judge, metrics, views
from study.analysis import inference as inf
from study.analysis import previous as prev
from study.analysis.analyze import Results
from study.analysis.load import DIFFERENCES_DOC, StudyData
from study.analysis.markdown import ci, fmt, listing, number_word, pct, pvalue, signed, signed_ci
from study.analysis.stats import THRESHOLD
from study.analysis.views import SEGMENT_LABELS
from study.design import BASE_VARIANT

METRIC_LABELS = metrics.LABELS
"""The report's label of each tested metric (:mod:`study.analysis.metrics`)."""


def rows_where(df: pd.DataFrame, **eq: Any) -> pd.DataFrame:
    m = np.ones(len(df), bool)
    for k, v in eq.items():
        m &= (df[k] == v).to_numpy()
    return df[m]


def one_row(df: pd.DataFrame, **eq: Any) -> pd.Series | None:
    r = rows_where(df, **eq)
    return r.iloc[0] if len(r) else None


def agg_ci(agg: pd.DataFrame, v: str, segment: str, metric: str, digits: int = 3, runs: bool = False) -> str:
    """The mean [95% CI] of ``metric``; with ``runs``, followed by the number of runs it rests on."""
    r = one_row(agg, variant=v, segment=segment, metric=metric)
    if r is None:
        return "n/a"
    text = ci(r["value"], r["ci_low"], r["ci_high"], digits)
    return f"{text}, {int(r['n_runs'])} run{'s' if int(r['n_runs']) != 1 else ''}" if runs else text


def ett_text(e: pd.Series | None) -> str:
    """Episodes to threshold: the IQM [CI], marked as a lower bound when some runs never got there."""
    if e is None or int(e["n_reached"]) == 0:
        return "not reached"
    text = ci(e["value"], e["ci_low"], e["ci_high"], 0)
    return text if int(e["n_reached"]) == int(e["n_runs"]) else f">= {text}"


# -- the summary --------------------------------------------------------------------------------------------
HEADLINE_HEADER = [
    "variant",
    "runs",
    "final success, IQM [95% CI]",
    f"episodes to {THRESHOLD:g}, IQM [95% CI]",
    "short-term risk, common window, mean [95% CI], runs",
    "drop rate, common window",
    "vs core: p BH-adjusted over the screen (raw p), two-sided",
]


def headline_rows(res: Results) -> list[list[str]]:
    """One row per variant, numbers from the result tables (tests compare them with the CSVs)."""
    t = res.tables
    fp, se, oa, sc = t["final_performance"], t["sample_efficiency"], t["oscillation_aggregate"], t["screen"]
    rows = []
    for v in res.variants:
        f = one_row(fp, variant=v, metric="last5", aggregate="iqm")
        e = one_row(se, variant=v, metric="episodes_to_threshold")
        s = one_row(sc, variant=v, segment="window")
        vs = (
            "(baseline)"
            if v == BASE_VARIANT
            else (f"{pvalue(s['p_adjusted'])} ({pvalue(s['p_two_sided'])})" if s is not None else "n/a")
        )
        if s is not None and s["effect"] in (cmp.LOWER, cmp.HIGHER):
            vs += f" ({s['effect']}, survives)"
        elif s is not None and s["effect"] == cmp.NOT_AFTER_CORRECTION:
            vs += " (not after correction)"
        rows.append(
            [
                v,
                str(int(f["n_runs"])) if f is not None else "0",
                ci(f["value"], f["ci_low"], f["ci_high"]) if f is not None else "n/a",
                ett_text(e),
                agg_ci(oa, v, "window", "short_term_risk", runs=True),
                agg_ci(oa, v, "window", "drop_rate", 2),
                vs,
            ]
        )
    return rows


def _verdict_part(r: pd.Series) -> str:
    head = f"`{r['variant']}` vs `{r['baseline']}`: **{r['verdict']}**"
    if r["verdict"] in (inf.SUPPORTED, inf.REVERSED):
        return head + (
            f" (difference {signed(r['difference'], 3)}, p = {pvalue(r['p_two_sided'])} two-sided, survives "
            f"{r['correction']}; predicted {r['predicted']})"
        )
    return head + f" ({r['reason']})"


def summary_lines(res: Results) -> dict[str, list[str]]:
    """The summary's verdicts, each a sentence built from the screen and comparison tables."""
    t = res.tables
    sc, comp = t["screen"], t["comparisons"]
    sc = sc[sc["segment"] == "window"]
    base = one_row(t["oscillation_aggregate"], variant=BASE_VARIANT, segment="window", metric="short_term_risk")
    base_v = fmt(base["value"], 2) if base is not None else "n/a"
    out: dict[str, list[str]] = {
        "removes": [],
        "reduces": [],
        "worsens": [],
        "uncorrected": [],
        "same": [],
        "unmeasured": [],
    }
    for _, r in sc.iterrows():
        what = (
            f"`{r['variant']}` ({fmt(r['variant_mean'], 2)} against core's {base_v}, p = {pvalue(r['p_two_sided'])}, "
            f"adjusted {pvalue(r['p_adjusted'])})"
        )
        if r["verdict"] in (judge.REMOVES, judge.REDUCES):
            out["removes" if r["verdict"] == judge.REMOVES else "reduces"].append(what)
        elif r["verdict"] == judge.WORSENS:
            out["worsens"].append(what)
        elif r["effect"] == cmp.NOT_AFTER_CORRECTION:
            out["uncorrected"].append(
                f"`{r['variant']}` ({'lower' if r['difference'] < 0 else 'higher'}, {fmt(r['variant_mean'], 2)} on "
                f"{int(r['n_runs'])} runs, p = {pvalue(r['p_two_sided'])}, adjusted {pvalue(r['p_adjusted'])})"
            )
        elif r["effect"] == cmp.NO_DIFFERENCE:
            out["same"].append(f"`{r['variant']}` (p = {pvalue(r['p_two_sided'])})")
        else:
            out["unmeasured"].append(f"`{r['variant']}`")
    prim = comp[comp["primary"]]
    lines = []
    for h, g in prim.groupby("hypothesis", sort=False):
        tested = g[g["status"] == "tested"]
        one = tested[tested["also_moves"].fillna("") == ""]
        absent = g[g["status"] != "tested"]
        parts = [_verdict_part(r) for _, r in one.iterrows()]
        parts += [
            f"`{r['variant']}` vs `{r['baseline']}` moves a second factor: untested (difference "
            f"{signed(r['difference'], 2)}, p = {pvalue(r['p_two_sided'])} two-sided)"
            for _, r in tested.iterrows()
            if r["also_moves"]
        ]
        if len(absent):
            n_one = int((absent["also_moves"].fillna("") == "").sum())
            parts.append(
                f"{len(absent)} comparison{'s' if len(absent) > 1 else ''} not tested yet"
                + (f" ({n_one} of them one-factor)" if n_one != len(absent) else "")
            )
        q = g["question"].iloc[0]
        corr = one["correction"].dropna()
        fam = f" [{corr.iloc[0]}]" if len(corr) and corr.iloc[0] else ""
        lines.append(f"{h} ({q}){fam}: " + "; ".join(parts) + ".")
    out["hypotheses"] = lines
    supported = prim[(prim["verdict"] == inf.SUPPORTED) & (prim["also_moves"].fillna("") == "")]
    hs = sorted(set(supported["hypothesis"]))
    out["survivors"] = [", ".join(hs)] if hs else []
    h3 = h3_reading(res)
    out["h3"] = [h3] if h3 else []
    diff = sensitivity_differences(res)
    out["sensitivity"] = diff
    return out


H3_TEXT = "the automatic entropy balance"
"""The paper's words for its hypothesis 3 (section 5.2)."""


def h3_reading(res: Results) -> str:
    """What the paper's H3 (the oscillation comes from the automatic entropy balance) comes to, in one paragraph
    built from the H3 comparisons and the temperature 2x2: '' when the comparisons are not in the study."""
    c = res.tables["comparisons"]
    prim = c[c["primary"] & (c["hypothesis"] == "H3")]
    bal = one_row(prim, variant="auto_alpha_high", baseline="core")
    low = one_row(prim, variant="fixed_alpha_low", baseline="core")
    high = one_row(prim, variant="auto_alpha_high", baseline="fixed_alpha")
    if bal is None or bal["status"] != "tested":
        return ""
    parts = [
        f"The paper attributes the oscillation to {H3_TEXT}: the entropy level that the automatic temperature "
        f"keeps. Moving that balance alone (target entropy +1.9 instead of -4 nats, alpha learned in both: "
        f"`auto_alpha_high` vs `core`) changes the short-term risk by {signed(bal['difference'], 3)} "
        f"({fmt(bal['variant_mean'], 3)} against {fmt(bal['baseline_mean'], 3)}, p = {pvalue(bal['p_two_sided'])} "
        f"two-sided): **{bal['verdict']}**"
        + (f", surviving {bal['correction']}" if bal["verdict"] in (inf.SUPPORTED, inf.REVERSED) else "")
        + "."
    ]
    for r, where in ((low, "at core's low level (`fixed_alpha_low` vs `core`)"), (high, "at the high level")):
        if r is None or r["status"] != "tested":
            continue
        parts.append(
            f"Removing the adaptation {where}: difference {signed(r['difference'], 3)}, **{r['verdict']}** "
            f"({r['reason']})."
        )
    f = res.tables["factorial"]
    g = f[(f["factorial"] == TEMPERATURE_FACTORIAL) & (f["segment"] == "window")].set_index("effect")
    if len(g) and g["status"].iloc[0] == "tested":
        lv, ad = g.loc["main_a"], g.loc["main_b"]
        parts.append(
            f"In the level x adaptation 2x2 the level effect is {signed_ci(lv['value'], lv['ci_low'], lv['ci_high'])} "
            f"and the adaptation effect {signed_ci(ad['value'], ad['ci_low'], ad['ci_high'])}"
            + (
                "; at the high level both cells are at the floor, so the adaptation effect rests on the low level alone"
                if g.loc["b_at_a2", "note"]
                else ""
            )
            + "."
        )
    if bal["verdict"] == inf.SUPPORTED and not any(
        r is not None and r["verdict"] == inf.SUPPORTED for r in (low, high)
    ):
        parts.append(
            "So in this study H3 comes to the *level* of the balance: the oscillation goes with the low entropy that "
            "the default target holds, and no test shows that the adaptation itself matters."
        )
    return " ".join(parts)


TEMPERATURE_FACTORIAL = "temperature level x adaptation"
"""The name of the 2x2 of the temperature variants in designs/comparisons.toml."""


def sensitivity_differences(res: Results) -> list[str]:
    """One sentence per comparison or screen row whose verdict differs between the primary segment (runs
    converged by the window's start) and every run's window."""
    out = []
    c = res.tables["comparisons"]
    c = c[(c["metric"] == cmp.PRIMARY_METRIC) & (c["status"] == "tested")]
    for (h, v, b), g in c.groupby(["hypothesis", "variant", "baseline"], sort=False):
        p, a = one_row(g, segment="window"), one_row(g, segment="window_all")
        if p is None or a is None or p["verdict"] == a["verdict"]:
            continue
        out.append(
            f"{h} `{v}` vs `{b}`: **{p['verdict']}** on the runs converged by the window ({int(p['n_runs'])} vs "
            f"{int(p['n_runs_baseline'])}), **{a['verdict']}** over every run ({int(a['n_runs'])} vs "
            f"{int(a['n_runs_baseline'])}: difference {signed(a['difference'], 3)}, p = {pvalue(a['p_two_sided'])})"
        )
    sc = res.tables["screen"]
    for v, g in sc.groupby("variant", sort=False):
        p, a = one_row(g, segment="window"), one_row(g, segment="window_all")
        if p is None or a is None or p["effect"] == a["effect"]:
            continue
        out.append(
            f"screen `{v}` vs core: *{p['effect']}* on the converged runs ({int(p['n_runs'])}), *{a['effect']}* over "
            f"every run ({int(a['n_runs'])}: {fmt(a['variant_mean'], 3)} against {fmt(a['baseline_mean'], 3)}, "
            f"p = {pvalue(a['p_two_sided'])})"
        )
    return out


def claim_lists(claims: pd.DataFrame) -> dict[str, str]:
    """The claim numbers by verdict ('1, 2 (mean)'), 'none' where a verdict has no claim."""
    out = {}
    for verdict in (cl.SUPPORTED, cl.NOT_SUPPORTED, cl.INCONCLUSIVE, cl.DESCRIPTIVE):
        c = claims[claims["verdict"] == verdict]
        out[verdict] = ", ".join(str(x) for x in c["claim"]) or "none"
    return out


# -- results ------------------------------------------------------------------------------------------------
def final_table(res: Results, measure: str) -> str:
    fp = res.tables["final_performance"]
    rows = []
    for v in res.variants:
        d = rows_where(fp, variant=v, metric=measure).set_index("aggregate")
        rows.append([v] + [ci(d.loc[a, "value"], d.loc[a, "ci_low"], d.loc[a, "ci_high"]) for a in figures.FINAL_NAMES])
    return views.render_rows(["variant", *figures.FINAL_NAMES.values()], rows)


def efficiency_table(res: Results) -> str:
    se = res.tables["sample_efficiency"]
    rows = []
    for v in res.variants:
        e = one_row(se, variant=v, metric="episodes_to_threshold")
        a = one_row(se, variant=v, metric="normalized_auc")
        rows.append(
            [v, ett_text(e), f"{int(e['n_reached'])}/{int(e['n_runs'])}", ci(a["value"], a["ci_low"], a["ci_high"])]
        )
    return views.render_rows(
        ["variant", f"episodes to {THRESHOLD:g}, IQM [95% CI]", "runs reaching it", "normalized AUC, IQM [95% CI]"],
        rows,
    )


def few_runs_context(data: StudyData, res: Results) -> dict[str, Any]:
    """The numbers of 'How few runs': the design's seeds, what the IQM drops, the smallest p-values of exact
    permutation tests at these run counts, and the bootstrap's simulated coverage (from ``analyze``)."""
    n = len(data.design.seeds)
    cut = int(0.25 * n)
    return {
        "n": n,
        "word": number_word(n),
        "have": max((len(data.seeds(v)) for v in res.variants), default=0),
        "cut": cut,
        "middle": n - 2 * cut,
        "absent": pct(0.9**n),
        "splits": inf.n_splits(n, n),
        "p_one": pvalue(inf.smallest_p(n, n, "greater")),
        "p_two": pvalue(inf.smallest_p(n, n, "two-sided")),
        "splits_2": inf.n_splits(2, n),
        "p_two_2": pvalue(inf.smallest_p(2, n, "two-sided")),
        "coverage": pct(res.bootstrap_coverage) if n >= 2 else "",
    }


# -- oscillations -------------------------------------------------------------------------------------------
def oscillation_table(res: Results) -> str:
    agg = res.tables["oscillation_aggregate"]
    rows = []
    for v in res.variants:
        w = rows_where(agg, variant=v, segment="window")
        n = int(w["n_runs"].max()) if len(w) else 0
        rows.append(
            [
                v,
                str(n),
                agg_ci(agg, v, "window", "short_term_risk"),
                agg_ci(agg, v, "window", "drop_rate", 2),
                agg_ci(agg, v, "window", "long_term_risk"),
                agg_ci(agg, v, "window", "std"),
                agg_ci(agg, v, "post", "short_term_risk"),
                agg_ci(agg, v, "post", "drop_rate", 2),
                agg_ci(agg, v, "window_all", "short_term_risk", runs=True),
            ]
        )
    return views.render_rows(
        [
            "variant",
            "runs converged by the window",
            "short-term risk",
            "drops per interval",
            "long-term risk",
            "std",
            "short-term risk from first >= 0.9",
            "drops per interval from first >= 0.9",
            "short-term risk, every run's window (runs)",
        ],
        rows,
    )


def screen_table(res: Results) -> str:
    sc = res.tables["screen"]
    w, a = sc[sc["segment"] == "window"], sc[sc["segment"] == "window_all"].set_index("variant")
    rows = []
    for _, r in w.iterrows():
        al = a.loc[r["variant"]] if r["variant"] in a.index else None
        rows.append(
            [
                r["variant"],
                f"{r['n_runs']} vs {r['n_runs_baseline']}",
                fmt(r["variant_mean"], 3),
                fmt(r["baseline_mean"], 3),
                signed_ci(r["difference"], r["ci_low"], r["ci_high"]),
                pvalue(r["p_two_sided"]),
                pvalue(r["p_min"]),
                pvalue(r["p_adjusted"]),
                r["effect"],
                (
                    f"{fmt(al['variant_mean'], 3)} ({al['n_runs']} vs {al['n_runs_baseline']}), p = "
                    f"{pvalue(al['p_two_sided'])}: {al['effect']}"
                    + (" (**differs**)" if al["effect"] != r["effect"] else "")
                )
                if al is not None
                else "n/a",
            ]
        )
    return views.render_rows(
        [
            "variant",
            "runs",
            "short-term risk",
            "core",
            "difference [95% CI]",
            "p (two-sided, exact)",
            "smallest attainable p",
            "BH-adjusted p",
            "result (BH, q = 0.05)",
            "over every run's window",
        ],
        rows,
    )


def fresh_context(res: Results) -> dict[str, Any] | None:
    gaps, summ = res.tables["fresh_goals"], res.tables["fresh_goals_summary"]
    if gaps.empty:
        return None
    allr = one_row(summ, variant="all")
    n_fixed = int(gaps["fixed_episodes"].iloc[0])
    n_fresh = int(gaps["fresh_episodes"].max())
    agg = res.tables["oscillation_aggregate"]
    core_sd = one_row(agg, variant=BASE_VARIANT, segment="window", metric="std")
    return {
        "n_runs": int(allr["n_runs"]),
        "n_fixed": n_fixed,
        "n_fresh": f"{n_fresh:,}",
        "rms_gap": f"{100 * allr['rms_gap']:.1f} points",
        "rms_se": f"{100 * allr['rms_binomial_se']:.1f} points",
        "max_gap": f"{100 * allr['max_abs_gap']:.0f} points",
        "n_beyond": int(allr["n_beyond"]),
        "expected_beyond": f"{inf.ALPHA * int(allr['n_runs']):.1f}",
        "core_sd": f"{100 * core_sd['value']:.0f} points" if core_sd is not None else "n/a",
    }


# -- hypotheses ---------------------------------------------------------------------------------------------
def comparisons_table(res: Results) -> str:
    c = res.tables["comparisons"]
    prim = c[c["primary"]]
    alls = c[(c["segment"] == "window_all") & (c["metric"] == cmp.PRIMARY_METRIC)]
    rows = []
    for _, r in prim.iterrows():
        tested = r["status"] == "tested"
        a = one_row(alls, hypothesis=r["hypothesis"], variant=r["variant"], baseline=r["baseline"])
        sens = "-"
        if a is not None and isinstance(a["verdict"], str):
            sens = f"{a['verdict']} ({int(a['n_runs'])} vs {int(a['n_runs_baseline'])})"
            if a["verdict"] != r["verdict"]:
                sens += " **differs**"
        rows.append(
            [
                r["hypothesis"],
                f"`{r['variant']}` vs `{r['baseline']}`",
                r["factor"] + (f"; **also moves** {r['also_moves']}" if r["also_moves"] else ""),
                r["predicted"],
                f"{int(r['n_runs'])} vs {int(r['n_runs_baseline'])}" if tested else "-",
                signed_ci(r["difference"], r["ci_low"], r["ci_high"]) if tested else "-",
                pvalue(r["p_two_sided"]) if tested else "-",
                pvalue(r["p_min"]) if tested else "-",
                pvalue(r["p_adjusted"]) if tested and math.isfinite(r["p_adjusted"]) else "-",
                pvalue(r["p_equivalence"]) if tested and math.isfinite(r["p_equivalence"]) else "-",
                fmt(r["mde"], 3) if tested else "-",
                r["manipulation"],
                f"**{r['verdict']}**: {r['reason']}",
                sens,
            ]
        )
    return views.render_rows(
        [
            "H",
            "comparison",
            "factor moved",
            "predicted",
            "runs",
            "difference [95% CI]",
            "p (two-sided, exact)",
            "smallest attainable p",
            "Holm-adjusted p (family)",
            f"TOST p (+-{res.margin:g})",
            "MDE (80% power; not a verdict)",
            "manipulation check",
            "verdict",
            "over every run's window",
        ],
        rows,
    )


def family_table(res: Results) -> str:
    """One row per family of hypothesis comparisons and for the screen: its tests, correction and outcome."""
    c = res.tables["comparisons"]
    prim = c[c["primary"] & (c["family"].fillna("") != "")]
    rows = []
    for fam, g in prim.groupby("family", sort=False):
        ok = g["verdict"].isin([inf.SUPPORTED, inf.REVERSED])
        family_untested = g["reason"].astype(str).str.contains("no test of the family can survive").any()
        rows.append(
            [
                fam,
                listing([f"`{v}` vs `{b}`" for v, b in zip(g["variant"], g["baseline"], strict=True)]),
                str(g["correction"].iloc[0]),
                pvalue(float(g["p_min"].min())),
                inf.FAMILY_SIZE
                if family_untested
                else (
                    listing([f"`{v}` vs `{b}`" for v, b in zip(g["variant"][ok], g["baseline"][ok], strict=True)])
                    or "none"
                ),
            ]
        )
    sc = res.tables["screen"]
    w = sc[(sc["segment"] == "window") & (sc["correction"].fillna("") != "")]
    if len(w):
        rows.append(
            [
                "screen against core",
                f"{len(w)} variants with a measured oscillation",
                str(w["correction"].iloc[0]),
                pvalue(float(w["p_min"].min())),
                listing([f"`{v}`" for v in w.loc[w["survives"].astype(bool), "variant"]]) or "none",
            ]
        )
    return views.render_rows(["family", "tests", "correction", "smallest attainable p", "survive"], rows)


def robustness_table(res: Results) -> str:
    c = res.tables["comparisons"]
    tested = c[c["status"] == "tested"]
    rows = []
    for (h, v, b), g in tested.groupby(["hypothesis", "variant", "baseline"], sort=False):
        for segment in cmp.TESTED_SEGMENTS:
            row = [h, f"`{v}` vs `{b}`", SEGMENT_LABELS[segment]]
            for metric in cmp.METRICS:
                r = one_row(g, segment=segment, metric=metric)
                row.append(
                    f"{signed(r['difference'], 3)}, p = {pvalue(r['p_two_sided'])}: {r['verdict']}"
                    if r is not None
                    else "n/a"
                )
            rows.append(row)
    return views.render_rows(["H", "comparison", "segment", *[METRIC_LABELS[m] for m in cmp.METRICS]], rows)


def weak_checks(res: Results) -> list[str]:
    """The reasons of the weak manipulation checks in use ('diagnostic: reason')."""
    m = res.tables["manipulation_checks"]
    if m.empty:
        return []
    w = m[m["note"].fillna("") != ""].drop_duplicates("diagnostic")
    return [f"{cmp.DIAGNOSTIC_NAMES.get(d, d)}: {n}" for d, n in zip(w["diagnostic"], w["note"], strict=True)]


def hypothesis_sentences(res: Results) -> list[str]:
    """One generated sentence per tested comparison: its difference, the test, the verdict and what it rests on."""
    c = res.tables["comparisons"]
    prim = c[c["primary"] & (c["status"] == "tested")]
    out = []
    for _, r in prim.iterrows():
        s = (
            f"{r['hypothesis']} ({r['question']}), `{r['variant']}` minus `{r['baseline']}`: short-term risk "
            f"{fmt(r['variant_mean'], 3)} against {fmt(r['baseline_mean'], 3)} ({int(r['n_runs'])} vs "
            f"{int(r['n_runs_baseline'])} runs), difference {signed(r['difference'])} (95% CI {signed(r['ci_low'])} "
            f"to {signed(r['ci_high'])}); exact permutation test p = {pvalue(r['p_two_sided'])} two-sided (smallest "
            f"attainable {pvalue(r['p_min'])}). **{r['verdict']}**: {r['reason']}."
        )
        if math.isfinite(r["mde"]):
            s += f" At this spread the test detects a difference of {fmt(r['mde'], 3)} with 80% power (not a verdict)"
            if math.isfinite(r["runs_for_margin"]) and r["mde"] > r["margin"]:
                s += f"; ruling out +-{r['margin']:g} would need about {int(r['runs_for_margin'])} runs per arm"
            s += "."
        out.append(s)
    return out


def late_table(res: Results) -> str:
    late = res.tables["late_diagnostics"]
    if late.empty:
        return ""
    g = late.groupby("variant", sort=False)
    cols = [c for c in late.columns if c not in ("variant", "seed")]
    rows = []
    for v, d in g:
        rows.append([v, str(len(d))] + [f"{d[c].mean():.4g}" if d[c].notna().any() else "n/a" for c in cols])
    return views.render_rows(["variant", "runs", *[cmp.DIAGNOSTIC_NAMES.get(c, c) for c in cols]], rows)


def entropy_sentence(res: Results) -> str:
    late = res.tables["late_diagnostics"]
    if late.empty or "entropy" not in late:
        return ""
    m = late.groupby("variant", sort=False)[["alpha", "entropy"]].mean()
    parts = [f"`{v}` alpha {m.loc[v, 'alpha']:.3g}, entropy {m.loc[v, 'entropy']:+.2f} nats" for v in m.index]
    return (
        f"Over the last {cmp.LATE_EPISODES} episodes of training (mean over seeds): " + "; ".join(parts) + ". "
        "A fixed temperature keeps the policy's entropy high, where the learned temperature drives it down to "
        "its target entropy: fixed_alpha changes the temperature's level as well as its adaptation."
        if {"core", "fixed_alpha"} <= set(m.index)
        else "Over the last episodes of training (mean over seeds): " + "; ".join(parts) + "."
    )


def _excludes_zero(r: pd.Series) -> bool:
    return bool(math.isfinite(r["ci_low"]) and (r["ci_low"] > 0 or r["ci_high"] < 0))


def factorial_context(res: Results) -> list[dict[str, str]]:
    f = res.tables["factorial"]
    out = []
    for name, g in f.groupby("factorial", sort=False):
        w, a = g[g["segment"] == "window"], g[g["segment"] == "window_all"].set_index("effect")
        status = w["status"].iloc[0]
        rows = []
        for _, r in w.iterrows():
            al = a.loc[r["effect"]] if r["effect"] in a.index else None
            every = "n/a"
            if al is not None:
                every = signed_ci(al["value"], al["ci_low"], al["ci_high"])
                if _excludes_zero(r) != _excludes_zero(al):
                    now = "no longer" if _excludes_zero(r) else "now"
                    every += f" **differs** (the interval {now} excludes 0)"
            note = r["note"] if isinstance(r["note"], str) and r["note"] else ""
            rows.append(
                [r["label"], signed_ci(r["value"], r["ci_low"], r["ci_high"]) + (f" ({note})" if note else ""), every]
            )
        table = views.render_rows(
            ["effect", "value [95% CI], runs converged by the window", "over every run's window"], rows
        )
        out.append(
            {
                "name": name,
                "status": status,
                "cells": w["cells"].iloc[0],
                "cells_all": a["cells"].iloc[0] if len(a) else "",
                "table": table if status == "tested" else "",
            }
        )
    return out


# -- the margin account ------------------------------------------------------------------------------------
def margin_context(res: Results) -> dict[str, Any] | None:
    """The margin account's tables and numbers (:mod:`study.analysis.margin`); None without converged runs."""
    from study.analysis import margin

    ma, corr, drops = res.tables["margin_account"], res.tables["margin_correlations"], res.tables["margin_drops"]
    d = ma[np.isfinite(ma["median_final_distance_cm"])]
    if d.empty:
        return None
    rows = []
    for v in res.variants:
        g = d[d["variant"] == v]
        if g.empty:
            continue
        rows.append(
            [
                v,
                str(len(g)),
                str(int(g["n_converged_evals"].sum())),
                fmt(float(g["median_final_distance_cm"].median()), 2),
                f"{g['median_final_distance_cm'].min():.2f} - {g['median_final_distance_cm'].max():.2f}",
                fmt(float(g["short_term_risk"].median()), 3),
                str(int(np.isfinite(g["short_term_risk"]).sum())),
            ]
        )
    per_variant = views.render_rows(
        [
            "variant",
            "runs",
            "converged evaluations",
            "final distance (cm), median of the runs' medians",
            "range over runs",
            "short-term risk, median",
            "runs with a risk",
        ],
        rows,
    )
    corr_table = views.table(corr, "margin_correlations")
    traj = views.table(drops, "margin_drops")
    ref = float(drops["reference_distance_cm"].iloc[0]) if len(drops) else math.nan
    at0 = one_row(drops, lag=0)
    pick = {(r["scope"], r["risk"]): r for _, r in corr.iterrows()}
    med = pick.get(("variant medians", "window"))
    within = pick.get(("within variants", "window"))
    reading = []
    if med is not None and math.isfinite(med["rho"]):
        clear = math.isfinite(med["p_value"]) and med["p_value"] < inf.ALPHA
        reading.append(
            f"Over the variants' medians the parking distance and the short-term risk have a Spearman correlation of "
            f"{fmt(med['rho'], 2)} (p = {pvalue(med['p_value'])}): "
            + (
                ("a variant that parks farther from the goal oscillates more" if med["rho"] > 0 else "the reverse")
                if clear
                else "no clear association"
            )
            + "."
        )
    if within is not None and math.isfinite(within["rho"]):
        clear = math.isfinite(within["p_value"]) and within["p_value"] < inf.ALPHA
        reading.append(
            f"Within variants it is {fmt(within['rho'], 2)} (p = {pvalue(within['p_value'])}): "
            + (
                "the association holds between runs of one variant too."
                if clear
                else "between the runs of one variant it is not distinguishable from none, so the association is "
                "one between variants (what a variant changes moves both), not shown run by run."
            )
        )
    if at0 is not None and math.isfinite(at0["mean_distance_cm"]) and math.isfinite(ref):
        reading.append(
            f"At core's drops the mean final distance is {fmt(at0['mean_distance_cm'], 2)} cm against {fmt(ref, 2)} cm "
            "at its other window evaluations"
            + (
                f", still below the {margin.SUCCESS_DISTANCE_CM:g} cm threshold on average: the drops look like goals "
                "pushed just over the threshold, not gross failures."
                if at0["mean_distance_cm"] < margin.SUCCESS_DISTANCE_CM
                else "."
            )
        )
    return {
        "reading": " ".join(reading),
        "converged": f"{margin.CONVERGED_SUCCESS:g}",
        "threshold_cm": f"{margin.SUCCESS_DISTANCE_CM:g}",
        "per_variant": per_variant,
        "correlations": corr_table,
        "trajectory": traj,
        "reference": fmt(ref, 2),
        "at_drop": fmt(at0["mean_distance_cm"], 2) if at0 is not None else "n/a",
        "n_drops": int(at0["n_drops"]) if at0 is not None else 0,
        "rho_medians": fmt(med["rho"], 2) if med is not None else "n/a",
        "p_medians": pvalue(med["p_value"]) if med is not None else "n/a",
        "rho_within": fmt(within["rho"], 2) if within is not None else "n/a",
        "p_within": pvalue(within["p_value"]) if within is not None else "n/a",
    }


def dose_context(res: Results) -> list[dict[str, str]]:
    agg = res.tables["dose_response_aggregate"]
    out = []
    for h, g in agg.groupby("hypothesis", sort=False):
        missing = g.loc[g["n_runs"] == 0, "variant"].tolist()
        table = views.table(g, "dose_response_aggregate", dose_label=g["dose_label"].iloc[0])
        out.append(
            {
                "hypothesis": h,
                "variants": listing([f"`{v}`" for v in g["variant"]]),
                "missing": listing([f"`{v}`" for v in missing]),
                "figure": f"dose_response_{h}" if not missing else "",
                "table": table,
            }
        )
    return out


def events_context(res: Results) -> dict[str, Any]:
    ea = res.tables["event_aligned"]
    with_events = figures.event_variants(res)
    none = [v for v in dict.fromkeys(ea["variant"]) if v not in with_events]
    return {
        "table": views.table(ea, "event_aligned") if (ea["n_drop"] > 0).any() else "",
        "no_drops": listing([f"`{v}`" for v in none]),
        "figures": with_events,
    }


# -- another implementation ------------------------------------------------------------------------------
def implementation_context(res: Results) -> dict[str, str] | None:
    t = res.tables.get("implementations")
    if t is None or t.empty:
        return None
    table = views.table(t, "implementations")
    diffs = res.differences
    doc = views.render(diffs, [views.Col(h, h) for h in diffs.columns]) if len(diffs.columns) else ""
    return {"table": table, "differences": doc, "doc": design_mod.rel_path(DIFFERENCES_DOC)}


# -- the rules of the statistics -------------------------------------------------------------------------
def correction_rule(rules: design_mod.Rules) -> str:
    """The families and their corrections in words (the report and docs/protocol.md state it)."""
    return (
        f"The screen against core is one family per segment, judged by {inf.CORRECTIONS[rules.screen_correction]} "
        f"at q = {rules.level:g} (statsmodels `multipletests`); the one-factor comparisons of each hypothesis form a "
        f"small confirmatory family declared in `designs/comparisons.toml` (its `family`, by default its "
        f"hypothesis), judged by {inf.CORRECTIONS[rules.hypothesis_correction]} at {rules.level:g}. A comparison "
        "that moves a second factor is in no family and gets no verdict. A test that could not survive its family's "
        "correction even if every test of the family gave its smallest attainable p-value is *untested at this "
        "family size*; each family is corrected on its own, so adding a family changes no other family's verdicts."
    )


def statistics_context(res: Results, design: design_mod.Design) -> dict[str, Any]:
    """The template's names for the statistical sections: families, margins, sensitivity, weak checks, the margin
    account."""
    rules = design.rules
    margins = ", ".join(f"{METRIC_LABELS.get(k, k)} {v:g}" for k, v in rules.margins.items()) or "none"
    tol = ", ".join(f"{k} {v:g}" for k, v in rules.held_tolerance.items()) or "none"
    return {
        "correction_rule": correction_rule(rules),
        "family_table": family_table(res),
        "margins": margins,
        "held_tolerance": tol,
        "post_hoc": res.post_hoc,
        "margins_version": rules.margins_from_version,
        "weak_checks": weak_checks(res),
        "margin_account": margin_context(res),
        "h3_text": H3_TEXT,
    }


def previous_context(res: Results, design: design_mod.Design) -> dict[str, Any] | None:
    """The section on the previous study's verdicts (:mod:`study.analysis.previous`): a line per kind of item
    (how many compared, changed, waiting), the table of the changed ones and the items waiting for runs; None
    when ``results/previous/`` holds none of the previous report's tables."""
    t = res.tables.get("previous_verdicts")
    if t is None or t.empty:
        return None
    names = {"hypothesis": "hypothesis comparisons", "screen": "screen rows against core", "claim": "paper claims"}
    lines = []
    for kind, c in prev.counts(t).items():
        line = f"{names[kind].capitalize()}: {c['items']} in the previous report; {c['compared']} compared here"
        line += f", {c['changed']} of them with another verdict" if c["compared"] else ""
        lines.append(line + (f"; {c['waiting']} waiting for runs." if c["waiting"] else "."))
    changed = t[t["changed"]]
    cols = [
        views.Col("item", "item"),
        views.Col("previous verdict", "previous_verdict"),
        views.Col("verdict here", "verdict"),
        views.Col("previous study", "previous_measured"),
        views.Col("this study", "measured"),
        views.Col("what moved", "moved"),
    ]
    waiting = t[t["status"] == prev.WAITING]
    return {
        "lines": lines,
        "changed": views.render(changed, cols) if len(changed) else "",
        "waiting": listing(list(waiting["item"])),
        "commit": design.previous_report,
        "dir": design_mod.rel_path(design.previous_dir),
    }
