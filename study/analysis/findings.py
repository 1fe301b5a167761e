"""The report's findings in plain words: a few sentences for a reader who is not the author, at the top of
REPORT.md and of the README.

Each finding is worded by the computed result it reports: :func:`select` picks the template of a topic by the
key the tables give (a verdict, an effect, or which lists are non-empty), so that a sentence changes when its
verdict does and cannot go stale. The templates are data (:data:`TEMPLATES`); a new verdict label is one more
entry, and a label without an entry falls back to the topic's ``"other"`` template. Every finding names the
section whose table backs it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import pandas as pd

from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import inference as inf
from study.analysis import judge
from study.analysis import mechanism as mech
from study.analysis import previous as prev
from study.analysis import primary as prim
from study.analysis.judge import UNDECIDED
from study.analysis.markdown import finite, fmt, listing, number_word, pvalue, signed_ci
from study.design import BASE_VARIANT

"""A hypothesis none of whose one-factor comparisons came out supported, reversed or without effect."""

TEMPLATES: dict[str, dict[str, str]] = {
    "stops": {
        "removes+reduces": (
            "**{n_stop} of the {n_changes} changes to the agent remove or reduce the oscillation.** After it "
            "converges, core's success still falls by about {core_pts} points in its worst drops between "
            "evaluations; {removes} {remove_verb} that under {margin_pts} points and {reduces} {reduce_verb} it (each "
            "against core, surviving the correction over the screen; [summary table](#summary))."
        ),
        "removes": (
            "**{n_stop} of the {n_changes} changes to the agent remove the oscillation.** After it converges, core's "
            "success still falls by about {core_pts} points in its worst drops between evaluations; {removes} "
            "{remove_verb} that under {margin_pts} points (each against core, surviving the correction over the "
            "screen; [summary table](#summary))."
        ),
        "reduces": (
            "**{n_stop} of the {n_changes} changes to the agent reduce the oscillation, none removes it.** After it "
            "converges, core's success still falls by about {core_pts} points in its worst drops between "
            "evaluations; {reduces} {reduce_verb} that (each against core, surviving the correction over the screen; "
            "[summary table](#summary))."
        ),
        "none": (
            "**None of the {n_changes} changes to the agent reduces the oscillation.** After it converges, core's "
            "success still falls by about {core_pts} points in its worst drops between evaluations, and no variant "
            "is lower after the correction over the screen ([summary table](#summary))."
        ),
    },
    "rest": {
        "worsens": (
            "**{worsens} make it worse** (significantly above core){same_clause}{nac_clause}{unmeasured_clause} "
            "([summary table](#summary))."
        ),
        "same": (
            "**The other changes show no significant difference from core:** {same} (with at most {n_seeds} runs "
            "each, only large differences are detectable){nac_clause}{unmeasured_clause} ([summary table](#summary))."
        ),
        "none": (
            "**Every change to the agent moves the oscillation**{nac_clause}{unmeasured_clause} "
            "([summary table](#summary))."
        ),
    },
    "implementation": {
        cmp.NO_DIFFERENCE: (
            "**Stable-Baselines3 oscillates too.** Trained with Stable-Baselines3's SAC and HER (`{variant}`), "
            "the same agent's success falls by about {value_pts} points in its worst drops, against core's "
            "{core_pts} (p = {p}, no significant difference): the oscillation is not peculiar to this implementation "
            "([another implementation](#the-same-protocol-in-another-implementation))."
        ),
        cmp.LOWER: (
            "**Stable-Baselines3 oscillates less.** Trained with Stable-Baselines3's SAC and HER (`{variant}`), "
            "the same agent's success falls by about {value_pts} points in its worst drops, against core's "
            "{core_pts} (p = {p}) "
            "([another implementation](#the-same-protocol-in-another-implementation))."
        ),
        cmp.HIGHER: (
            "**Stable-Baselines3 oscillates more.** Trained with Stable-Baselines3's SAC and HER (`{variant}`), "
            "the same agent's success falls by about {value_pts} points in its worst drops, against core's "
            "{core_pts} (p = {p}) "
            "([another implementation](#the-same-protocol-in-another-implementation))."
        ),
        cmp.NOT_MEASURED: (
            "**Stable-Baselines3's oscillation is not measured:** fewer than two of its runs (`{variant}`) converged "
            "by the common window ([another implementation](#the-same-protocol-in-another-implementation))."
        ),
        "other": (
            "**Stable-Baselines3 (`{variant}`) against core: {effect}** (short-term risk {value} against {core}, "
            "p = {p}; [another implementation](#the-same-protocol-in-another-implementation))."
        ),
    },
    "hypotheses": {
        "supported": (
            "**The paper's explanations of the oscillation: {supported_names} {supported_verb} supported** by a "
            "comparison that changes only that factor and survives its family's correction ({details}){clauses} "
            "([hypotheses](#hypotheses))."
        ),
        "none": (
            "**None of the paper's {n_hyp} explanations of the oscillation is supported** by a comparison that changes "
            "only that factor{clauses} ([hypotheses](#hypotheses))."
        ),
    },
    "hypothesis_clause": {
        inf.REVERSED: "{names} {are} reversed: the oscillation moves the opposite way to the paper's prediction",
        inf.EQUIVALENT: "{names} {show} no difference beyond the equivalence margin",
        inf.EQUIVALENT + " (post hoc)": (
            "{names} {show} no difference beyond the equivalence margin (a margin fixed after these runs: post hoc)"
        ),
        UNDECIDED: "{names} {stay} undecided (inconclusive, or the comparison did not move only its factor)",
        "other": "{names}: {verdict}",
    },
    "mechanism": {
        "other": (
            "**How the oscillation arises: {verdicts}.** {primary}{margin} {small} Still open: {open} "
            "([the mechanism](#the-mechanism-margin-coverage-or-objective))"
        ),
    },
    "account": {
        mech.SUPPORTED: "the {account} account ({gloss}) is supported",
        mech.CONTRADICTED: "the {account} account ({gloss}) is contradicted",
        mech.NOT_SEPARATED: "the {account} account ({gloss}) is not separated",
        mech.WAITING: "the {account} account ({gloss}) waits for runs",
        mech.WAITING + "+" + mech.SUPPORTED: (
            "the {account} account ({gloss}) is supported by the arms run so far and waits for the others"
        ),
        mech.WAITING + "+" + mech.NOT_SEPARATED: (
            "the {account} account ({gloss}) is not separated by the arms run so far and waits for the others"
        ),
        mech.NOT_JUDGED: "the {account} account ({gloss}) is not judged by the arm contrasts",
        mech.NOT_MEASURED: (
            "the {account} account ({gloss}) is not measured: too few runs of its arms converged to have an oscillation"
        ),
        "other": "the {account} account ({gloss}): {verdict}",
    },
    "claims": {
        "mixed": (
            "**Of the paper's other claims, {n_sup} reproduced and {n_not} did not.** Reproduced: {supported}. Not "
            "reproduced: {not_supported}.{rest} ([the paper's claims](#the-papers-claims))"
        ),
        "all": (
            "**The paper's other claims reproduced:** {supported}.{rest} ([the paper's claims](#the-papers-claims))"
        ),
        "none": (
            "**None of the paper's other claims reproduced:** {not_supported}.{rest} "
            "([the paper's claims](#the-papers-claims))"
        ),
        "open": "**The paper's other claims are not decided yet.**{rest} ([the paper's claims](#the-papers-claims))",
    },
}


def select(topic: str, key: str) -> str:
    """The template of ``topic`` for ``key`` (a verdict, an effect or a case name), else the topic's ``"other"``
    template; a topic without either is an error that names the key and the keys it has."""
    options = TEMPLATES[topic]
    if key in options:
        return options[key]
    if "other" in options:
        return options["other"]
    raise KeyError(f"no finding template for {key!r} in {topic!r} (has {sorted(options)}); add one to TEMPLATES")


def _points(x: float) -> str:
    """A success-rate difference in points ('23' for 0.227), 'n/a' when not finite."""
    return f"{100 * float(x):.0f}" if finite(x) else "n/a"


def _names(variants: Sequence[str]) -> str:
    return listing([f"`{v}`" for v in variants])


def _plural(n: int, one: str, many: str) -> str:
    return one if n == 1 else many


def oscillation_findings(
    screen: pd.DataFrame,
    core_risk: float,
    n_seeds: int,
    margin: float = cmp.EQUIVALENCE_MARGIN,
    implementation: str = "",
) -> list[str]:
    """Two findings from the screen against core (variant, variant_mean, p_two_sided, effect, verdict): what
    lowers the oscillation, and what does not. ``core_risk``: core's short-term risk over the common window;
    ``margin``: the design's equivalence margin of the short-term risk, by which the screen's verdict says
    "removes" (:func:`study.analysis.judge.screen_verdict`); ``implementation``: the variant trained by another
    implementation (the design's), which is not a change to the agent."""
    sc = screen[screen["variant"] != implementation]
    removes = sc.loc[sc["verdict"] == judge.REMOVES, "variant"].tolist()
    reduces = sc.loc[sc["verdict"] == judge.REDUCES, "variant"].tolist()
    worsens = sc.loc[sc["verdict"] == judge.WORSENS, "variant"].tolist()
    same = sc.loc[sc["effect"] == cmp.NO_DIFFERENCE, "variant"].tolist()
    unmeasured = sc.loc[sc["effect"] == cmp.NOT_MEASURED, "variant"].tolist()
    not_after = sc.loc[sc["effect"] == cmp.NOT_AFTER_CORRECTION, "variant"].tolist()
    key = "+".join(k for k, x in (("removes", removes), ("reduces", reduces)) if x) or "none"
    stops = select("stops", key).format(
        n_stop=number_word(len(removes) + len(reduces)).capitalize(),
        reduce_verb=_plural(len(reduces), "lowers", "lower"),
        remove_verb=_plural(len(removes), "brings", "bring"),
        n_changes=len(sc),
        core_pts=_points(core_risk),
        margin_pts=f"{100 * margin:.0f}",
        removes=_names(removes),
        reduces=_names(reduces),
    )
    unmeasured_clause = (
        f"; {_names(unmeasured)} never {_plural(len(unmeasured), 'converges', 'converge')}, so "
        f"{_plural(len(unmeasured), 'it has', 'they have')} no oscillation to measure"
        if unmeasured
        else ""
    )
    rest = select("rest", "worsens" if worsens else "same" if same else "none").format(
        worsens=_names(worsens),
        same=_names(same),
        same_clause=f"; {_names(same)} show no significant difference" if same else "",
        unmeasured_clause=unmeasured_clause,
        nac_clause=(
            f"; {_names(not_after)} {_plural(len(not_after), 'differs', 'differ')} from core at p < 0.05 but not "
            "after the correction for the screen's many tests"
            if not_after
            else ""
        ),
        n_seeds=number_word(_most_runs(sc[sc["effect"] == cmp.NO_DIFFERENCE], n_seeds)),
    )
    return [stops, rest]


def _most_runs(rows: pd.DataFrame, n_seeds: int) -> int:
    """The most runs any of ``rows`` (screen rows) has, its variant's or core's (``n_seeds`` without the counts)."""
    cols = [c for c in ("n_runs", "n_runs_baseline") if c in rows]
    if rows.empty or not cols:
        return n_seeds
    return int(rows[cols].max().max())


def implementation_finding(screen: pd.DataFrame, core_risk: float, implementation: str) -> list[str]:
    """The other implementation (the variant ``implementation``) against core (its screen row), or nothing when it
    has no runs in the study."""
    row = screen[screen["variant"] == implementation]
    if row.empty:
        return []
    r = row.iloc[0]
    return [
        select("implementation", str(r["effect"])).format(
            variant=implementation,
            value=fmt(r["variant_mean"], 2),
            core=fmt(core_risk, 2),
            value_pts=_points(r["variant_mean"]),
            core_pts=_points(core_risk),
            p=pvalue(r["p_two_sided"]),
            effect=r["effect"],
        )
    ]


def hypothesis_verdicts(comparisons: pd.DataFrame) -> dict[str, tuple[str, str]]:
    """Per hypothesis of the paper (H1, H2, ...): ``(question, verdict)`` over its one-factor comparisons of the
    primary metric: supported if one is, else reversed if one is, else equivalent if every one was shown
    equivalent within its margin, else undecided."""
    prim = comparisons[comparisons["primary"] & comparisons["hypothesis"].astype(str).str.startswith("H")]
    out = {}
    for h, g in prim.groupby("hypothesis", sort=True):
        one = g[g["also_moves"].fillna("") == ""]
        verdicts = set(one["verdict"])
        if inf.SUPPORTED in verdicts:
            v = inf.SUPPORTED
        elif inf.REVERSED in verdicts:
            v = inf.REVERSED
        elif verdicts and all(str(x).startswith(inf.EQUIVALENT) for x in verdicts):
            v = inf.EQUIVALENT + (" (post hoc)" if any("post hoc" in str(x) for x in verdicts) else "")
        else:
            v = UNDECIDED
        out[str(h)] = (str(g["question"].iloc[0]), v)
    return out


def hypotheses_finding(comparisons: pd.DataFrame) -> list[str]:
    """One finding on the paper's hypotheses, a clause per verdict."""
    verdicts = hypothesis_verdicts(comparisons)
    if not verdicts:
        return []
    by: dict[str, list[str]] = {}
    for h, (q, v) in verdicts.items():
        by.setdefault(v, []).append(f"{h} ({q})")
    supported = by.pop(inf.SUPPORTED, [])
    supported_hyps = [h for h, (_, v) in verdicts.items() if v == inf.SUPPORTED]
    details = "; ".join(  # only the supported hypotheses' own comparisons, not another family's
        f"`{r['variant']}` vs `{r['baseline']}`: {r['factor']}" if "factor" in r else f"`{r['variant']}`"
        for _, r in comparisons[
            comparisons["primary"]
            & (comparisons["verdict"] == inf.SUPPORTED)
            & (comparisons["also_moves"].fillna("") == "")
            & comparisons["hypothesis"].astype(str).isin(supported_hyps)
        ].iterrows()
    )
    verbs = {"are": ("is", "are"), "show": ("shows", "show"), "stay": ("stays", "stay")}
    clauses = [
        select("hypothesis_clause", v).format(
            names=listing(names), verdict=v, **{k: _plural(len(names), *w) for k, w in verbs.items()}
        )
        for v, names in by.items()
    ]
    return [
        select("hypotheses", "supported" if supported else "none").format(
            supported_names=listing(supported),
            supported_verb=_plural(len(supported), "is", "are"),
            details=details,
            n_hyp=number_word(len(verdicts)),
            clauses="; " + "; ".join(clauses) if clauses else "",
        )
    ]


def _claim_texts(c: pd.DataFrame) -> str:
    """The claims' texts as a list, each once: two rows of one claim with the same text (two readings of it) are
    one item naming both readings."""
    texts: dict[str, list[str]] = {}
    for n, t in zip(c["claim"], c["text"], strict=True):
        texts.setdefault(str(t), []).append(str(n))
    out = []
    for t, ns in texts.items():
        t = t.rstrip(".")
        t = t[0].lower() + t[1:] if len(t) > 1 and t[1].islower() else t
        # "2 (mean, first crossing)" -> "2, mean, first crossing"; two readings of claim 2 -> "2, mean: stays above
        # and first crossing"
        parts = [n.replace(" (", ", ").rstrip(")") for n in ns]
        if len(parts) > 1 and len({p.rsplit(", ", 1)[0] for p in parts}) == 1 and all(", " in p for p in parts):
            label = f"{parts[0].rsplit(', ', 1)[0]}: {listing([p.rsplit(', ', 1)[1] for p in parts])}"
        else:
            label = "; ".join(parts)
        out.append(f"{t[:-1]}; claim {label})" if t.endswith(")") else f"{t} (claim {label})")
    return listing(out)


def claims_finding(claims: pd.DataFrame) -> list[str]:
    """One finding on the paper's other claims (claim, text, verdict): what reproduced and what did not."""
    if claims.empty:
        return []
    sup = claims[claims["verdict"] == cl.SUPPORTED]
    nots = claims[claims["verdict"] == cl.NOT_SUPPORTED]
    others = claims[~claims["verdict"].isin([cl.SUPPORTED, cl.NOT_SUPPORTED])]
    counts = others["verdict"].value_counts()
    rest = " The rest: " + listing([f"{number_word(n)} {v}" for v, n in counts.items()]) + "." if len(others) else ""
    key = "mixed" if len(sup) and len(nots) else "all" if len(sup) else "none" if len(nots) else "open"
    return [
        select("claims", key).format(
            n_sup=number_word(sup["text"].nunique()),
            n_not=number_word(nots["text"].nunique()),
            supported=_claim_texts(sup),
            not_supported=_claim_texts(nots),
            rest=rest,
        )
    ]


def previous_finding(changes: pd.DataFrame) -> list[str]:
    """One finding on the previous study's verdicts (``previous_verdicts``): how many of its headline verdicts
    this study has compared, which changed (then -> now) and how many wait for runs; none without that table."""
    if changes.empty:
        return []
    compared = changes[changes["status"] == prev.COMPARED]
    changed = compared[compared["changed"].astype(bool)]
    n_wait = len(changes) - len(compared)
    kinds = {"hypothesis": "hypotheses", "screen": "the screen against core", "claim": "the claims"}
    groups = (
        [
            f"{kinds.get(str(k), str(k))}: "
            + listing([f"{r.item} ({r.previous_verdict} -> {r.verdict})" for r in g.itertuples()])
            for k, g in changed.groupby("kind", sort=False)
        ]
        if "kind" in changed
        else [listing([f"{r.item} ({r.previous_verdict} -> {r.verdict})" for r in changed.itertuples()])]
    )
    what = "none of them changed" if changed.empty else f"{number_word(len(changed))} changed ({'; '.join(groups)})"
    wait = f"; {number_word(n_wait)} {'waits' if n_wait == 1 else 'wait'} for runs" if n_wait else ""
    are = "is" if len(compared) == 1 else "are"
    return [
        f"**Against the previous study.** Of its {len(changes)} headline verdicts, {number_word(len(compared))} "
        f"{are} compared here and {what}{wait} (section 'Against the previous study')."
    ]


ACCOUNT_GLOSS = {
    "margin": "a small distance margin under the 5 cm threshold",
    "coverage": "narrow replay data",
    "objective": "the entropy-softened objective",
}
"""Each mechanism account in a few plain words, for the finding."""


def _account_verdicts(arms: pd.DataFrame) -> dict[str, tuple[str, list[str], list[str]]]:
    """Per account of the arm contrasts (``mechanism_arms``): its verdict (the rule's own once every arm it
    judges is in), the arms of its judged contrasts that still have no runs, and those whose runs are in but too
    few converged (not measured). An account waiting for runs gets ``waiting+<verdict of the arms in>`` when some
    are measured: ``supported`` when all of those agree."""
    out = {}
    for account, g in arms.groupby("account", sort=False):
        verdict = str(g["verdict"].iloc[0])
        judged = g[g["outcome"] != mech.NOT_JUDGED]
        waiting = judged.loc[judged["outcome"] == mech.WAITING, "variant"].astype(str).tolist()
        unmeasured = judged.loc[judged["outcome"] == mech.NOT_MEASURED, "variant"].astype(str).tolist()
        done = judged[~judged["outcome"].isin([mech.WAITING, mech.NOT_MEASURED])]
        if verdict == mech.WAITING and len(done):
            verdict += "+" + (mech.SUPPORTED if set(done["outcome"]) == {"agrees"} else mech.NOT_SEPARATED)
        out[str(account)] = (verdict, waiting, unmeasured)
    return out


def _primary_clause(primary: pd.DataFrame) -> str:
    """The primary family's tests in one sentence: each contrast's difference, interval and verdict."""
    done = primary[primary["verdict"] != prim.WAITING]
    if done.empty:
        return ""
    first = done.iloc[0]
    parts = [
        f"{'`' + r['variant'] + '` - `' + r['baseline'] + '`' if r['test'] == 'contrast' else 'their interaction'} "
        f"{signed_ci(r['difference'], r['ci_low'], r['ci_high'], 2)} ({r['verdict']})"
        for _, r in done.iterrows()
    ]
    correction = inf.CORRECTIONS.get(str(first["correction"]), str(first["correction"]))
    family = str(first["family"]).removesuffix(" (primary)")
    return (
        f"In the primary family ({family}; short-term risk, {correction} over {len(primary)} tests, runs "
        f"{listing([str(r) for r in done['runs']])}): {'; '.join(parts)}."
    )


def _margin_clause(predictors: pd.DataFrame) -> str:
    """The margin predictor's within-variant rank correlation with the short-term risk, when computed."""
    row = predictors[(predictors["predictor"] == mech.MARGIN_PREDICTOR) & (predictors["scope"] == "within variants")]
    if row.empty or not finite(row["rho"].iloc[0]):
        return ""
    r = row.iloc[0]
    return (
        f" Within a variant, a run's final-distance margin (5 cm minus its mean final distance to the goal) and its "
        f"short-term risk have Spearman rho "
        f"{fmt(r['rho'], 2)} (Holm p = {pvalue(r['p_holm'])} over the predictors, {int(r['n_runs'])} runs)."
    )


def _arms(variants: Sequence[str]) -> str:
    """The arms an account waits for: named when few, counted when many."""
    return _names(variants) if len(variants) <= 3 else f"{number_word(len(variants))} arms"


def mechanism_finding(tables: Mapping[str, pd.DataFrame]) -> list[str]:
    """One finding on how the oscillation arises: each account's verdict over the mechanism arms (margin,
    coverage, objective), the primary family's tests, the margin predictor, what five or ten seeds cannot show,
    and what is still open (the arms an account that is not contradicted waits for, or the accounts the runs do
    not separate). Nothing when the design has no mechanism arms or none has runs."""
    arms = tables.get("mechanism_arms", pd.DataFrame())
    if arms.empty or not (arms["n_runs"] > 0).any():
        return []
    verdicts = _account_verdicts(arms)
    words = [
        select("account", v).format(account=a, gloss=ACCOUNT_GLOSS.get(a, a), verdict=v)
        for a, (v, _, _) in verdicts.items()
    ]
    open_items = []
    for a, (v, waiting, unmeasured) in verdicts.items():
        if v == mech.CONTRADICTED:
            continue  # a contradiction stands whatever the arms still to run show
        if waiting:
            open_items.append(f"the {a} account waits for {_arms(waiting)}")
        elif v == mech.NOT_MEASURED:
            open_items.append(
                f"the {a} account is left to the thresholds and predictors, as its "
                f"{_plural(len(unmeasured), 'arm', 'arms')} ({_arms(unmeasured)}) did not converge"
            )
        elif v == mech.NOT_SEPARATED:
            open_items.append(f"the {a} account needs more runs of the contrasts that left it unclear")
        elif v == mech.NOT_JUDGED:
            open_items.append(f"the {a} account is judged by the thresholds and predictors, not by an arm")
    return [
        select("mechanism", "other").format(
            verdicts="; ".join(words),
            primary=_primary_clause(tables.get("primary", pd.DataFrame(columns=["verdict"]))),
            margin=_margin_clause(tables.get("mechanism_predictors", pd.DataFrame(columns=["predictor", "scope"]))),
            small=prim.SMALL_EFFECTS,
            open=listing(open_items) + "." if open_items else "nothing: every account has its verdict.",
        )
    ]


def findings(
    tables: Mapping[str, pd.DataFrame],
    n_seeds: int,
    margin: float = cmp.EQUIVALENCE_MARGIN,
    implementation: str = "",
) -> list[str]:
    """The findings, in order: what lowers the oscillation, what does not, the other implementation, the paper's
    hypotheses, how the oscillation arises (the mechanism accounts), the paper's other claims, the previous study's
    verdicts. ``tables``: the result tables (screen, oscillation_aggregate, comparisons, claims, and the
    mechanism's arms, primary and predictors tables and previous_verdicts where the design has them) of
    :func:`study.analysis.analyze.analyze`; ``margin``: the design's equivalence margin of the short-term risk
    (``Results.margin``); ``implementation``: the variant trained by another implementation (the design's), '' for
    none."""
    agg = tables["oscillation_aggregate"]
    base = agg[(agg["variant"] == BASE_VARIANT) & (agg["segment"] == "window") & (agg["metric"] == "short_term_risk")]
    core_risk = float(base["value"].iloc[0]) if len(base) else float("nan")
    screen = tables["screen"]
    if "segment" in screen:  # the primary window only: the every-run sensitivity rows are the report's, not these
        screen = screen[screen["segment"] == "window"]
    out = oscillation_findings(screen, core_risk, n_seeds, margin, implementation) if len(screen) else []
    out += implementation_finding(screen, core_risk, implementation) if len(screen) and implementation else []
    out += hypotheses_finding(tables["comparisons"]) if len(tables["comparisons"]) else []
    out += mechanism_finding(tables)
    out += claims_finding(tables["claims"])
    out += previous_finding(tables.get("previous_verdicts", pd.DataFrame()))
    return out
