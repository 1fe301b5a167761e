"""Build ``report/``: REPORT.md, figures (PNG + PDF) and data (CSVs + data dictionary) from the run outputs.

Every number in REPORT.md is formatted from the tables of :func:`study.analysis.analyze.analyze`, which are
the same tables written to ``data/``; every verdict comes from a rule in code.
"""

from __future__ import annotations

import math
import platform
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from study import design as design_mod
from study.analysis import compute, datadict, figures
from study.analysis import hypotheses as hy
from study.analysis import oscillation as osc
from study.analysis import reachability as reach
from study.analysis.analyze import REPORT_SEED, Results, add_reachability, analyze, bootstrap_coverage, fmt
from study.analysis.stats import THRESHOLD
from study.analysis.tables import StudyData, load_study
from study.config import ConfigError, load_config, read_variant_file
from study.design import BASE_VARIANT, Design
from study.runs import code_commit, package_versions

REACH_CACHE = "reachability_goals.csv"
CSV_ORDER = (
    "evaluations",
    "per_run",
    "final_performance",
    "curves",
    "sample_efficiency",
    "performance_profiles",
    "probability_of_improvement",
    "oscillation_per_run",
    "oscillation_aggregate",
    "across_runs",
    "hypotheses",
    "event_aligned",
    "relabeling",
    "training_trends",
    "claims",
    "reachability",
    "reachability_goals",
    "rollouts",
    "compute",
    "runs",
    "missing_runs",
)
ROLLOUT_VARIANTS = (BASE_VARIANT, "no_her")
"""The shipped policies the report renders: the paper's agent reaching targets, and the ablation that fails."""


@dataclass
class BuildInfo:
    seconds: float
    report: Path


def _ci(v: float, lo: float, hi: float, digits: int = 2) -> str:
    """'v [lo, hi]' (or 'v' when there is no interval)."""
    if not math.isfinite(v):
        return "n/a"
    if math.isfinite(lo) and math.isfinite(hi):
        return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
    return f"{v:.{digits}f}"


def md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def _fig(lines: list[str], name: str, alt: str) -> None:
    lines += [f"![{alt}](figures/{name}.png)", "", f"<sub>PDF: [figures/{name}.pdf](figures/{name}.pdf)</sub>", ""]


def _reachability_goals(design: Design, n_goals: int) -> pd.DataFrame:
    """The cached per-goal reachability table of this report (or the full report's), else computed."""
    path = design.report_dir / "data" / REACH_CACHE
    other = design_mod.FULL.report_dir / "data" / REACH_CACHE
    if not path.exists() and other.exists() and other != path:
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(other, path)
    return reach.cached(path, n_goals)


# -- sections ----------------------------------------------------------------------------------------------
def _ett(e: pd.Series) -> str:
    """Episodes to threshold: the IQM [CI], marked as a lower bound when some runs never got there."""
    if int(e["n_reached"]) == 0:
        return "not reached"
    text = _ci(e["value"], e["ci_low"], e["ci_high"], 0)
    return text if int(e["n_reached"]) == int(e["n_runs"]) else f">= {text}"


def headline_rows(res: Results) -> tuple[list[str], list[list[str]]]:
    """The summary table: one row per variant, numbers from the result tables (tests compare with CSVs)."""
    t = res.tables
    fp, se, oa, poi = (
        t["final_performance"],
        t["sample_efficiency"],
        t["oscillation_aggregate"],
        t["probability_of_improvement"],
    )
    header = [
        "variant",
        "runs",
        "final success, IQM [95% CI]",
        "final success, mean [95% CI]",
        f"episodes to {THRESHOLD:g}, IQM [95% CI]",
        f"runs reaching {THRESHOLD:g}",
        "short-term risk after convergence, mean [95% CI]",
        "P(better than core) [95% CI]",
    ]
    rows = []
    for v in res.variants:
        f = fp[(fp["variant"] == v) & (fp["metric"] == "last5")].set_index("aggregate")
        e = se[(se["variant"] == v) & (se["metric"] == "episodes_to_threshold")].iloc[0]
        o = oa[(oa["variant"] == v) & (oa["segment"] == "post") & (oa["metric"] == "short_term_risk")]
        p = poi[poi["variant"] == v]
        rows.append(
            [
                v,
                str(int(f.loc["iqm", "n_runs"])),
                _ci(f.loc["iqm", "value"], f.loc["iqm", "ci_low"], f.loc["iqm", "ci_high"]),
                _ci(f.loc["mean", "value"], f.loc["mean", "ci_low"], f.loc["mean", "ci_high"]),
                _ett(e),
                f"{int(e['n_reached'])}/{int(e['n_runs'])}",
                _ci(o["value"].iloc[0], o["ci_low"].iloc[0], o["ci_high"].iloc[0], 3) if len(o) else "n/a",
                _ci(p["probability"].iloc[0], p["ci_low"].iloc[0], p["ci_high"].iloc[0]) if len(p) else "(baseline)",
            ]
        )
    return header, rows


def _verdict_list(claims: pd.DataFrame, verdict: str) -> str:
    c = claims[claims["verdict"] == verdict]
    return (
        "; ".join(f"{r['claim']}: {r['text'][0].lower()}{r['text'][1:].rstrip('.')}" for _, r in c.iterrows()) or "none"
    )


def _core_config(design: Design):
    try:
        return load_config(BASE_VARIANT, design.seeds[0], design_overrides=design.overrides)
    except ConfigError:
        return None


def _description(variant: str) -> str:
    try:
        return str(read_variant_file(design_mod.variant_file(variant)).get("description", ""))
    except ConfigError:
        return "(no variant file yet)"


def render(design: Design, data: StudyData, res: Results, reps: int) -> str:
    """The text of REPORT.md."""
    t = res.tables
    L: list[str] = []
    n_all = len(design.runs())
    n_used = len(data.runs)
    if data.partial:
        groups: dict[tuple[str, str], list[str]] = {}
        for p in data.problems:
            groups.setdefault((p.variant, p.status), []).append(str(p.seed))
        listed = "; ".join(
            f"{v} seed{'s' if len(ss) > 1 else ''} {', '.join(ss)} ({status})" for (v, status), ss in groups.items()
        )
        L += [
            f"**PARTIAL REPORT: {len(data.problems)} of {n_all} runs are missing or rejected: {listed}.** "
            "Reasons are in the Provenance section and `data/missing_runs.csv`.",
            "",
        ]
    L += [f"# SAC+HER on FetchReach-v4: reproduction and oscillation study ({design.name} design)", ""]

    # Summary
    claims = t["claims"]
    L += ["## Summary", ""]
    L += [
        f"This report is built from {n_used} of the {n_all} runs of the `{design.name}` design "
        f"({len(data.variants)} variants with data: {', '.join(f'`{v}`' for v in data.variants) or 'none'}; "
        f"seeds {', '.join(map(str, design.seeds))}). Intervals are 95% percentile stratified-bootstrap "
        f"intervals over runs (rliable, {reps:,} resamples).",
        "",
        "The paper's claims (numbered as in PROTOCOL.md; details in section 'The paper's claims'):",
        "",
        f"- **Reproduced** (supported): {_verdict_list(claims, hy.SUPPORTED)}.",
        f"- **Not reproduced** (not supported): {_verdict_list(claims, hy.NOT_SUPPORTED)}.",
        f"- **Inconclusive**: {_verdict_list(claims, hy.INCONCLUSIVE)}.",
        "",
    ]
    if data.partial and data.variants:
        per_variant = sorted({len(data.seeds(v)) for v in data.variants})
        L += [
            f"*Provisional*: these verdicts rest on {' to '.join(map(str, per_variant))} of the "
            f"{len(design.seeds)} seeds per variant; with so few runs the bootstrap intervals are much too narrow "
            "(section 'How few runs five seeds are'), and verdicts will change as the missing runs are added.",
            "",
        ]
    if res.variants:
        header, rows = headline_rows(res)
        L += ["Final success is the mean of each run's last five evaluations.", ""]
        L += md_table(header, rows)

    # Setup
    cfg = _core_config(design)
    L += ["## Setup and deviations from the paper", ""]
    if cfg is not None:
        L += [
            f"Every run trains SAC with HER on gymnasium-robotics `FetchReach-v4` for {cfg.episodes} episodes of "
            f"{cfg.max_episode_steps} steps, with {cfg.updates_per_episode} gradient updates after each episode "
            f"(batch {cfg.batch_size}, replay buffer {cfg.buffer_size:,} entries, hidden layers "
            f"{list(cfg.hidden_sizes)}, gamma {cfg.gamma}, tau {cfg.tau}, learning rates {cfg.actor_lr:g}, "
            f"initial alpha {cfg.alpha_init:g}). The deterministic policy is evaluated at episode 0 and every "
            f"{cfg.eval_interval} episodes on {cfg.eval_episodes} fixed test goals per run. "
            f"Seeds: {', '.join(map(str, design.seeds))}.",
            "",
        ]
    if design.overrides:
        L += [
            f"**This is the `{design.name}` design**: its runs override "
            + ", ".join(f"`{k} = {v}`" for k, v in design.overrides.items())
            + ". Its numbers test the pipeline, not the paper.",
            "",
        ]
    L += [
        "Deviations from the paper (PROTOCOL.md decides where the paper is vague or wrong):",
        "",
        "- `FetchReach-v4`, not `-v3`: v3 placed the robot base so that targets were out of reach "
        "(gymnasium-robotics issues 251/264/269, fixed in v4). The paper's initial slide position is not adopted; "
        "its claim is checked (section Reachability).",
        "- The action is 4-D (dx, dy, dz, gripper), not 'seven joints plus gripper'.",
        "- The relabeled reward is the env's sparse reward, not the paper's dense -||g' - ag|| formula.",
        "- Test goals are a fixed set per run, so that differences between evaluations come from the policy.",
        "",
    ]
    L += md_table(["variant", "what it changes"], [[f"`{v}`", _description(v)] for v in design.variants])

    if not res.variants:
        L += ["## Results", "", "No usable runs: nothing to analyze yet.", ""]
    else:
        _results(L, data, res)
        _oscillations(L, res)
        _hypotheses(L, res)
    _rollouts(L, res)
    _claims(L, res)
    _reachability(L, res)
    _reproduce(L, design)
    _cite(L)
    _provenance(L, design, data, res, reps)
    return "\n".join(L) + "\n"


def _results(L: list[str], data: StudyData, res: Results) -> None:
    t = res.tables
    L += ["## Results", "", "### Final performance", ""]
    _fig(L, "final_performance", "final success aggregates with 95% CIs")
    rows = []
    for v in res.variants:
        for measure, label in (("last", "last evaluation"), ("last5", "mean of last five")):
            d = t["final_performance"][
                (t["final_performance"]["variant"] == v) & (t["final_performance"]["metric"] == measure)
            ]
            d = d.set_index("aggregate")
            rows.append(
                [v, label]
                + [
                    _ci(d.loc[a, "value"], d.loc[a, "ci_low"], d.loc[a, "ci_high"])
                    for a in ("iqm", "mean", "median", "optimality_gap")
                ]
            )
    L += md_table(["variant", "final measure", "IQM", "mean", "median", "optimality gap"], rows)
    L += ["### Sample efficiency", ""]
    _fig(L, "curves", "IQM success curves with 95% CIs")
    rows = []
    se = t["sample_efficiency"]
    for v in res.variants:
        e = se[(se["variant"] == v) & (se["metric"] == "episodes_to_threshold")].iloc[0]
        a = se[(se["variant"] == v) & (se["metric"] == "normalized_auc")].iloc[0]
        rows.append(
            [
                v,
                _ett(e),
                f"{int(e['n_reached'])}/{int(e['n_runs'])}",
                _ci(a["value"], a["ci_low"], a["ci_high"]),
            ]
        )
    L += [
        f"Episodes to {THRESHOLD:g}: the first evaluation at which a run reaches it; a run that never does counts "
        f"as its last evaluation plus one interval ({res.interval} episodes), so the IQM is a lower bound when not "
        "every run got there. Normalized AUC: area under the success curve over the episode span.",
        "",
    ]
    L += md_table(
        ["variant", f"episodes to {THRESHOLD:g}, IQM [95% CI]", "runs reaching it", "normalized AUC, IQM [95% CI]"],
        rows,
    )
    L += ["### Score distributions", ""]
    _fig(L, "performance_profiles", "performance profiles")
    poi = t["probability_of_improvement"]
    if len(poi):
        L += ["### Probability of improvement over core", ""]
        _fig(L, "probability_of_improvement", "probability of improvement over core")
        L += md_table(
            ["variant", "P(variant > core) [95% CI]", "runs"],
            [
                [
                    r["variant"],
                    _ci(r["probability"], r["ci_low"], r["ci_high"]),
                    f"{r['n_runs']} vs {r['n_runs_baseline']}",
                ]
                for _, r in poi.iterrows()
            ],
        )
    _few_runs(L, data, res)


_WORDS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight", 9: "nine", 10: "ten"}


def _few_runs(L: list[str], data: StudyData, res: Results) -> None:
    n = len(data.design.seeds)
    have = max((len(data.seeds(v)) for v in res.variants), default=0)
    word = _WORDS.get(n, str(n))
    rng = np.random.default_rng(REPORT_SEED + 1)
    cut = int(0.25 * n)
    miss = 0.9**n
    L += [f"### How few runs {word} seeds are", ""]
    text = (
        f"The design has {word} seeds per variant"
        + (f" ({have} present so far)" if have < n else "")
        + f". The IQM of {n} runs drops the {cut} lowest and {cut} highest and averages the middle "
        f"{n - 2 * cut}. A run-level event with probability 10% (a seed that fails, say) is absent from all {n} "
        f"seeds with probability {100 * miss:.0f}%, so 'no seed failed' says little about how often seeds fail. "
        f"The probability of improvement between two variants of {n} runs can only take multiples of "
        f"1/{2 * n * n} (ties count half)."
    )
    if n >= 2:
        cov = bootstrap_coverage(n, rng)
        text += (
            f" The percentile bootstrap is optimistic with so few runs: in a simulation with {n} normal runs "
            f"(code: `bootstrap_coverage`), its nominal 95% interval for the mean covered the true mean "
            f"{100 * cov:.0f}% of the time."
        )
    text += (
        " Read the intervals as honest about the spread of these seeds but narrower than a 95% interval should "
        "be: they can show large differences between variants, not rule out small ones, and a variant that "
        "looks equal to core may differ from it by as much as its interval is wide. An interval from a single "
        "run is not shown at all."
    )
    L += [text, ""]


def _oscillations(L: list[str], res: Results) -> None:
    t = res.tables
    o, agg = t["oscillation_per_run"], t["oscillation_aggregate"]
    L += [
        "## Oscillations",
        "",
        f"Metrics after Chan et al. (2020), computed on each run's success curve from its first evaluation at "
        f">= {THRESHOLD:g} to the end ('after convergence'; a run needs {osc.MIN_POINTS} evaluations there) and "
        "on the whole curve: *dispersion* = interquartile range of the first differences; *short-term risk* = "
        f"CVaR of the drops between consecutive evaluations, the mean of the worst {100 * osc.TAIL:.0f}% "
        "(at least one); *long-term risk* = CVaR of the drawdown (running peak minus value), the mean of its "
        f"largest {100 * osc.TAIL:.0f}%. A {100 * osc.TAIL:.0f}% tail, not 5%: with 13-25 differences after "
        "convergence, 5% is a single point (the largest drop, as noisy as a statistic gets); 20% averages the 3-5 "
        "worst. Plain figures next to them: standard deviation, minimum, and the number of drops of at least "
        f"{100 * osc.DROP:.0f} points. Means over runs with 95% intervals.",
        "",
    ]
    _fig(L, "oscillation", "oscillation metrics per variant")
    rows = []
    names = ("short_term_risk", "long_term_risk", "dispersion_iqr", "std", "n_drops", "noise_share")
    for v in res.variants:
        a = agg[(agg["variant"] == v) & (agg["segment"] == "post")].set_index("metric")
        n = int(a["n_runs"].max()) if len(a) else 0
        rows.append(
            [v, str(n)]
            + [
                _ci(a.loc[m, "value"], a.loc[m, "ci_low"], a.loc[m, "ci_high"], 3) if m in a.index else "n/a"
                for m in names
            ]
        )
    L += md_table(
        [
            "variant",
            "converged runs",
            "short-term risk",
            "long-term risk",
            "dispersion (IQR)",
            "std",
            "drops >= 10 pts",
            "share explained by noise",
        ],
        rows,
    )
    rows = []
    for v in res.variants:
        a = agg[(agg["variant"] == v) & (agg["segment"] == "whole")].set_index("metric")
        rows.append(
            [v]
            + [
                _ci(a.loc[m, "value"], a.loc[m, "ci_low"], a.loc[m, "ci_high"], 3) if m in a.index else "n/a"
                for m in names[:5]
            ]
        )
    L += ["Over the whole curve (including the learning phase):", ""]
    L += md_table(["variant", "short-term risk", "long-term risk", "dispersion (IQR)", "std", "drops >= 10 pts"], rows)

    L += [
        "### Evaluation noise",
        "",
        "A success rate from n test episodes with a constant true rate p varies with the binomial variance "
        "p(1-p)/n. For every run the *dispersion test* asks whether the evaluations after convergence vary more "
        "than that: the statistic is the observed variance over the binomial variance (Pearson's chi-square of "
        "the evaluations' success/failure counts) and its p-value comes from the exact conditional null "
        f"(multivariate hypergeometric, {osc.N_SIM:,} Monte Carlo draws; valid near p = 1, where the chi-square "
        "approximation is not). *Share explained by noise* = min(1, binomial variance / observed variance). "
        "The test asks whether the rate is constant after convergence, so a slow rise after first reaching "
        f"{THRESHOLD:g} also counts as variation beyond noise; the per-seed figures show which it is.",
        "",
    ]
    _fig(L, "noise_floor", "observed SD against binomial noise SD")
    post = o[o["segment"] == "post"]
    rows = []
    for _, r in post.iterrows():
        if not math.isfinite(r["p_value"]):
            rows.append(
                [
                    r["variant"],
                    str(r["seed"]),
                    "never converged"
                    if not math.isfinite(r["start_episode"])
                    else f"{r['start_episode']:.0f} (too late)",
                ]
                + ["n/a"] * 7
            )
            continue
        rows.append(
            [
                r["variant"],
                str(r["seed"]),
                f"{r['start_episode']:.0f}",
                str(int(r["n_points"])),
                f"{r['mean']:.3f}",
                f"{r['min']:.2f} - {r['max']:.2f}",
                str(int(r["n_drops"])),
                f"{r['variance_ratio']:.2f}",
                f"{r['noise_share']:.2f}",
                f"{r['p_value']:.3f}" + (" *" if r["flagged"] else ""),
            ]
        )
    L += md_table(
        [
            "variant",
            "seed",
            "converged at episode",
            "evaluations",
            "mean",
            "range",
            "drops >= 10 pts",
            "variance / binomial",
            "share explained by noise",
            "p (* < 0.05)",
        ],
        rows,
    )
    ar = t["across_runs"]
    L += [
        "### Across runs",
        "",
        f"Dispersion across runs = IQR of final success over seeds; risk across runs = CVaR of its lower "
        f"{100 * osc.TAIL:.0f}% (with five runs, the worst run).",
        "",
    ]
    L += md_table(
        ["variant", "final measure", "IQR across runs", "CVaR (worst runs)", "runs"],
        [[r["variant"], r["measure"], fmt(r["iqr"]), fmt(r["cvar_low"]), str(r["n_runs"])] for _, r in ar.iterrows()],
    )
    L += ["### Every seed", ""]
    for v in res.variants:
        _fig(L, f"seeds_{v}", f"per-seed success curves of {v}")


_EVENT_EVIDENCE = {"H1": ("sample_age_mean",), "H2": ("relabel_goal_dist",), "H3": ("alpha", "entropy"), "H4": ()}


def hypothesis_sentences(res: Results) -> list[str]:
    """One generated sentence per hypothesis: the primary difference, its verdict, and the event-aligned
    evidence in core (the diagnostic before drops against evaluations without a drop)."""
    h, ea = res.tables["hypotheses"], res.tables["event_aligned"]
    rl = res.tables["relabeling"].groupby("variant").mean(numeric_only=True)
    out = []
    for x in hy.HYPOTHESES:
        r = h[(h["hypothesis"] == x.key) & h["primary"]].iloc[0]
        if math.isfinite(r["difference"]):
            ci = (
                f" (95% CI {r['ci_low']:+.3f} to {r['ci_high']:+.3f})"
                if math.isfinite(r["ci_low"])
                else " (no interval: fewer than two runs on a side)"
            )
            s = (
                f"{x.key}: `{x.variant}` minus `core` in post-convergence short-term risk is "
                f"{r['difference']:+.3f}{ci}, predicted {r['direction']}: **{r['verdict']}**."
            )
        else:
            s = f"{x.key}: not testable yet ({r['reason']}): **{r['verdict']}**."
        diags = _EVENT_EVIDENCE[x.key]
        for who in dict.fromkeys((BASE_VARIANT, x.variant)) if diags else ():
            e = ea[(ea["variant"] == who) & ea["diagnostic"].isin(diags)]
            e = e[e["n_drop"] > 0]
            if e.empty:
                s += f" `{who}` has no post-convergence drop to align {', '.join(diags)} on."
                continue
            parts = []
            for _, r in e.iterrows():
                ci = f" [{r['ci_low']:+.2f}, {r['ci_high']:+.2f}]" if math.isfinite(r["ci_low"]) else ""
                parts.append(f"{r['diagnostic']} z = {r['difference_z']:+.2f}{ci}")
            s += (
                f" In `{who}`, the {res.interval} episodes before its {int(e['n_drop'].max())} drop(s) against "
                f"the {int(e['n_no_drop'].max())} evaluations without one: {'; '.join(parts)}."
            )
        if x.key == "H2" and {x.variant, BASE_VARIANT} <= set(rl.index):
            s += (
                f" Late relabeled-goal distance to the original goal: {rl.loc[x.variant, 'relabel_goal_dist']:.3f} m "
                f"(`{x.variant}`) vs {rl.loc[BASE_VARIANT, 'relabel_goal_dist']:.3f} m (`core`); relabeled samples "
                f"with reward 0: {rl.loc[x.variant, 'relabeled_reward0_frac']:.2f} vs "
                f"{rl.loc[BASE_VARIANT, 'relabeled_reward0_frac']:.2f}."
            )
        if x.key == "H4" and {x.variant, BASE_VARIANT} <= set(rl.index):
            s += (
                f" Measured relabeled share of sampled batches: {rl.loc[x.variant, 'relabeled_frac']:.2f} "
                f"(`{x.variant}`) vs {rl.loc[BASE_VARIANT, 'relabeled_frac']:.2f} (`core`)."
            )
        out.append(s)
    return out


def _hypotheses(L: list[str], res: Results) -> None:
    t = res.tables
    h = t["hypotheses"]
    L += [
        "## Hypotheses",
        "",
        "The paper (section 5.2) names four possible causes of the oscillations. Each is tested with the variant "
        "that removes or changes it, on the difference `variant - core` of an oscillation metric after "
        "convergence (mean over runs; 95% interval with the runs of each side resampled independently).",
        "",
        "**Verdict rule.** For a predicted direction: *supported* if the 95% interval of the difference excludes "
        "0 on the predicted side; *not supported* if it excludes 0 on the other side or lies entirely within the "
        "equivalence margin; *inconclusive* otherwise. For a predicted difference of unknown sign: *supported* if "
        "the interval excludes 0, *not supported* if it lies within the margin, *inconclusive* otherwise. No "
        "interval (a side with fewer than two converged runs): *inconclusive*. The verdict rests on the primary "
        "metric, the short-term risk; margins: "
        + ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in hy.METRIC_MARGINS.items())
        + ". The other metrics are tested by the same rule as a robustness check.",
        "",
    ]
    rows = []
    spec = {x.key: x for x in hy.HYPOTHESES}
    for key in spec:
        for _, r in h[h["hypothesis"] == key].iterrows():
            rows.append(
                [
                    key if r["primary"] else "",
                    f"`{r['variant']}`" if r["primary"] else "",
                    r["metric"].replace("_", " ") + (" (primary)" if r["primary"] else ""),
                    r["direction"],
                    fmt(r["variant_mean"], 3),
                    fmt(r["baseline_mean"], 3),
                    _ci(r["difference"], r["ci_low"], r["ci_high"], 3),
                    f"{r['n_runs']} vs {r['n_runs_baseline']}",
                    f"**{r['verdict']}**" if r["primary"] else r["verdict"],
                ]
            )
    for x in hy.HYPOTHESES:
        L += [f"- **{x.key}** ({x.cause}): `{x.variant}` vs `core`. Prediction: {x.prediction}."]
    L += [
        "",
        "H2 and H4 share one comparison: `future_k4` changes both where relabeled goals come from and the "
        "relabeled share (0.8 instead of 0.5), so the data cannot separate the two causes; they make opposite or "
        "unsigned predictions on the same difference.",
        "",
    ]
    L += md_table(
        ["H", "variant", "metric", "prediction", "variant mean", "core mean", "difference [95% CI]", "runs", "verdict"],
        rows,
    )
    L += ["**What the data say.**", ""]
    L += [f"- {line}" for line in hypothesis_sentences(res)]
    L += [""]
    _fig(L, "hypotheses", "hypothesis differences with CIs")
    ea = t["event_aligned"]
    L += [
        "### Event-aligned diagnostics",
        "",
        f"For every evaluation after convergence, the training diagnostics of the {res.interval} episodes that "
        f"produced the evaluated policy, for evaluations {100 * osc.DROP:.0f}+ points below the previous one "
        "(drops) against the others. Each diagnostic is standardized within its run (z, after convergence); "
        "events are pooled over seeds. H1 predicts older sampled entries before drops; H3 predicts alpha and "
        "entropy excursions before drops.",
        "",
    ]
    if BASE_VARIANT in res.variants:
        _fig(L, f"events_{BASE_VARIANT}", "event-aligned diagnostics of core")
    rows = [
        [
            r["variant"],
            r["diagnostic"],
            f"{r['n_drop']} / {r['n_no_drop']}",
            fmt(r["drop_value"], 4),
            fmt(r["no_drop_value"], 4),
            _ci(r["difference_z"], r["ci_low"], r["ci_high"]),
        ]
        for _, r in ea.iterrows()
    ]
    if rows:
        L += md_table(
            [
                "variant",
                "diagnostic",
                "events: drop / no drop",
                "mean before drops",
                "mean otherwise",
                "difference in z [95% CI]",
            ],
            rows,
        )
    else:
        L += ["No run has evaluations after convergence: no events.", ""]
    rl = t["relabeling"].groupby("variant", sort=False).mean(numeric_only=True).reset_index()
    L += ["### Relabeling statistics (H2)", "", "Over the last 40% of training, mean over seeds:", ""]
    L += md_table(
        [
            "variant",
            "relabeled-goal distance to the original goal (m)",
            "relabeled samples with reward 0",
            "relabeled share of batches",
        ],
        [
            [r["variant"], fmt(r["relabel_goal_dist"], 3), fmt(r["relabeled_reward0_frac"]), fmt(r["relabeled_frac"])]
            for _, r in rl.iterrows()
        ],
    )
    L += ["### Training diagnostics", ""]
    _fig(L, "training", "training diagnostics per variant")


def _claims(L: list[str], res: Results) -> None:
    c = res.tables["claims"]
    L += [
        "## The paper's claims",
        "",
        "Each claim of PROTOCOL.md, what this study measured, and the verdict of the stated rule.",
        "",
    ]
    L += md_table(
        ["claim", "the paper says", "measured", "verdict", "rule"],
        [[r["claim"], r["text"], r["measured"], f"**{r['verdict']}**", r["rule"]] for _, r in c.iterrows()],
    )


def _rollouts(L: list[str], res: Results) -> None:
    ro = res.tables.get("rollouts")
    if ro is None or not len(ro):
        return
    L += [
        "## Shipped policies",
        "",
        "Every run ships its final actor (`actor.safetensors`, weights only). `python -m study play --variant "
        "<variant> --seed <seed>` plays it on the run's own test goals; with the same goals, weights and forward "
        "pass it reproduces the run's last evaluation:",
        "",
    ]
    L += md_table(
        ["policy", "success on the test goals (played)", "last evaluation (evals.csv)", "reproduced", "GIF"],
        [
            [
                f"`{r['variant']}` seed {r['seed']}",
                f"{r['success_rate']:.2f} of {r['test_episodes']} "
                f"(mean final distance {r['mean_final_distance']:.3f} m)"
                if r["test_episodes"]
                else "not played",
                f"{r['last_eval_success_rate']:.2f} at episode {r['last_eval_episode']}",
                "yes" if r["reproduced"] else "**no**",
                f"[{r['gif']}]({r['gif']})" if r["gif"] else f"not rendered ({r['render_error']})",
            ]
            for _, r in ro.iterrows()
        ],
    )
    shown = ro[ro["gif"].astype(str) != ""]
    if len(shown):
        L += [
            "The first test episodes of each policy (a green frame: the gripper is within 5 cm of the red target at "
            "the final step; red: it is not):",
            "",
        ]
        L += [" ".join(f"![{r['variant']} rollouts]({r['gif']})" for _, r in shown.iterrows()), ""]
        _fig(L, "rollouts", "stills of the first test episode of each policy")


def _reachability(L: list[str], res: Results) -> None:
    s = res.tables.get("reachability")
    if s is None:
        return
    n = int(s["n_goals"].iloc[0])
    L += [
        "## Reachability",
        "",
        f"A scripted proportional controller (action = clip({reach.GAIN:g} x (goal - gripper), -1, 1)) tries {n:,} "
        f"sampled goals for up to {reach.STEPS} steps each, on the stock env and with the paper's initial slide "
        "position. A goal is reached when the env reports success at some step. Intervals: Wilson 95%.",
        "",
    ]
    L += md_table(
        ["env", "goals reached", "fraction [95% CI]", "median steps"],
        [
            [
                r["config"],
                f"{r['n_reached']}/{r['n_goals']}",
                _ci(r["fraction"], r["ci_low"], r["ci_high"], 3),
                fmt(r["median_steps"], 0),
            ]
            for _, r in s.iterrows()
        ],
    )
    _fig(L, "reachability", "reachability of sampled goals")


def _reproduce(L: list[str], design: Design) -> None:
    L += [
        "## How to reproduce",
        "",
        "```",
        "git clone <this repository> && cd <it>",
        f"make study STUDY={design.name}     # trains every missing or stale run, then builds this report",
        f"make report STUDY={design.name}    # rebuilds the report from existing runs only",
        f"python -m study report --design {design.name} --allow-partial   # a report while runs are missing",
        "```",
        "",
        f"Runs land in `{design_mod.rel_path(design.runs_dir)}/<variant>/seed-<seed>/` "
        "(evals.csv, train.csv, run.json, actor.safetensors). The statistics read the CSV and JSON files only; "
        "the section 'Shipped policies' plays two of the actors.",
        "",
    ]


def _cite(L: list[str]) -> None:
    L += [
        "## How to cite",
        "",
        "Cite the software with `CITATION.cff` at the repository root (GitHub's 'Cite this repository'). "
        "For numbers, cite the CSVs in `report/data/` (columns in `report/data/README.md`): "
        "`final_performance.csv` (final success aggregates), `curves.csv` (IQM curves), "
        "`sample_efficiency.csv`, `probability_of_improvement.csv`, `oscillation_per_run.csv` and "
        "`oscillation_aggregate.csv` (oscillation metrics and the noise test), `hypotheses.csv`, `claims.csv`, "
        "`reachability.csv`, and `evaluations.csv` for every raw evaluation.",
        "",
    ]


REPORT_CODE = ("study", "agents", "ablations", "notebooks")
"""The folders of code that a report is built from (with the design's results folder, :func:`report_inputs`)."""


def report_inputs(design: Design) -> list[str]:
    """The repository paths a report of ``design`` reads: the code folders and the results folder (when the
    results are inside the repository)."""
    results = design_mod.rel_path(design.results_root)
    return [*REPORT_CODE, *([results] if not Path(results).is_absolute() else [])]


def inputs_commit(design: Design) -> str:
    """The last commit that changed the report's inputs (``-dirty`` when they have uncommitted changes), so that
    rebuilding the committed report at a later commit that changed nothing it reads gives the identical report."""
    return code_commit(report_inputs(design))


def _provenance(L: list[str], design: Design, data: StudyData, res: Results, reps: int) -> None:
    runs = data.runs
    L += ["## Provenance", ""]
    commits = sorted(set(runs["commit"].dropna())) if len(runs) else []
    L += [
        f"- Report built from commit `{inputs_commit(design)}`, the last commit that changed what it reads "
        f"({', '.join(f'`{p}`' for p in report_inputs(design))}), with Python {platform.python_version()}; "
        f"{reps:,} bootstrap resamples, random seed {REPORT_SEED}.",
        f"- Runs trained at commit(s): {', '.join(f'`{c}`' for c in commits) or 'none'}.",
    ]
    if len(runs):
        pk = runs["packages"].iloc[0]
        same = bool((runs["packages"] == pk).all())
        import json

        pkg = json.loads(pk)
        L += [
            "- Packages of the runs"
            + (" (identical for every run)" if same else " (of the first run; they differ between runs, see runs.csv)")
            + ": "
            + ", ".join(f"{k} {v}" for k, v in pkg.items())
            + ".",
            f"- Machines: {', '.join(sorted(set(runs['platform'].astype(str))))}; devices: "
            f"{', '.join(sorted(set(runs['device'].astype(str))))}.",
        ]
    here = package_versions()
    L += [
        "- Packages of the report build: "
        + ", ".join(f"{k} {here[k]}" for k in ("numpy", "pandas", "rliable", "scipy", "matplotlib"))
        + ".",
        "",
    ]
    if len(runs):
        rows = [
            [
                r["variant"],
                str(r["seed"]),
                f"{r['wall_s']:.0f}" if r["wall_s"] is not None else "n/a",
                str(r["device"]),
                str(r["config_hash"]),
                str(r["commit"])[:12],
            ]
            for _, r in runs.iterrows()
        ]
        L += md_table(["variant", "seed", "wall time (s)", "device", "config hash", "commit"], rows)
    _compute(L, res)
    if data.problems:
        L += ["Runs missing or rejected:", ""]
        L += md_table(
            ["variant", "seed", "status", "reasons"],
            [[p.variant, str(p.seed), p.status, "; ".join(p.reasons)] for p in data.problems],
        )
    else:
        L += ["No run of the design is missing.", ""]


def _compute(L: list[str], res: Results) -> None:
    c = res.tables.get("compute")
    if c is None or not len(c):
        return
    q = dict(zip(c["quantity"], c["value"], strict=True))
    L += ["### Compute", ""]
    text = (
        f"{q['runs_finished']} finished runs took {float(q['run_wall_s_sum']) / 3600:.1f} h of wall time in all "
        f"(each run, or each group of runs trained together, on one core, a grouped run counting its share; "
        f"the longest {float(q['run_wall_s_max']) / 60:.0f} min)."
    )
    if "floor_run_s" in q:
        text += (
            f" The floor of one run, its {float(q['floor_env_step_s']) * 1e3:.3f} ms physics step times its "
            f"environment steps plus its {float(q['floor_update_s']) * 1e3:.3f} ms of update matmuls times its "
            f"updates, is {float(q['floor_run_s']) / 60:.1f} min; the runs took "
            f"{float(q.get('run_time_vs_floor', float('nan'))):.2f}x their floor. The whole design's floor on this "
            f"machine is {float(q['study_floor_s']) / 3600:.2f} h (floors measured on: {q['floor_machine']})."
        )
    else:
        text += " No floor measurement (`results/bench_floor.json`): run `.venv/bin/python bench/bench.py --floor`."
    if "invocations" in q:
        text += (
            f" `make study` ran {q['invocations']} time(s) with {q['invocations_jobs']} job(s), "
            f"{float(q['invocations_wall_s']) / 3600:.2f} h of wall time in all, and finished "
            f"{q['invocations_runs_trained']} runs"
            + (
                f": {float(q['invocations_vs_floor']):.2f}x the floor of those runs."
                if "invocations_vs_floor" in q
                else "."
            )
        )
    L += [text, "", "All rows, with how each is computed: `data/compute.csv`.", ""]


# -- figures and files -------------------------------------------------------------------------------------
def make_figures(res: Results, data: StudyData, figdir: Path) -> list[Path]:
    """Every figure of the report (PNG + PDF); returns the PNG paths."""
    t = res.tables
    colors = figures.variant_colors(data.design.variants)
    out = []
    if "reachability_goals" in t:
        out.append(figures.save(figures.reachability(t["reachability_goals"]), figdir, "reachability"))
    v = res.variants
    if not v:
        return out
    out.append(figures.save(figures.final(t["final_performance"], v, colors), figdir, "final_performance"))
    out.append(figures.save(figures.curves(t["curves"], v, colors, THRESHOLD), figdir, "curves"))
    out.append(
        figures.save(
            figures.profiles(
                res.profiles, res.profile_cis, np.asarray(t["performance_profiles"]["tau"].unique()), colors
            ),
            figdir,
            "performance_profiles",
        )
    )
    if len(t["probability_of_improvement"]):
        out.append(
            figures.save(
                figures.improvement(t["probability_of_improvement"], colors), figdir, "probability_of_improvement"
            )
        )
    out.append(figures.save(figures.oscillation(t["oscillation_aggregate"], v, colors), figdir, "oscillation"))
    out.append(figures.save(figures.noise(t["oscillation_per_run"], v, colors), figdir, "noise_floor"))
    for variant in v:
        ev = t["evaluations"][t["evaluations"]["variant"] == variant]
        o = t["oscillation_per_run"][t["oscillation_per_run"]["variant"] == variant]
        out.append(
            figures.save(
                figures.seeds(ev, o, variant, colors[variant], THRESHOLD, osc.DROP), figdir, f"seeds_{variant}"
            )
        )
    out.append(figures.save(figures.hypotheses(t["hypotheses"]), figdir, "hypotheses"))
    if BASE_VARIANT in v:
        out.append(
            figures.save(
                figures.events(res.event_windows, BASE_VARIANT, res.interval, colors[BASE_VARIANT]),
                figdir,
                f"events_{BASE_VARIANT}",
            )
        )
    out.append(figures.save(figures.training(data.train, v, colors), figdir, "training"))
    return out


def make_rollouts(design: Design, data: StudyData, figdir: Path) -> pd.DataFrame:
    """Play the shipped policies of :data:`ROLLOUT_VARIANTS` (seed ``design.rollout_seed``): their success on
    the run's test goals next to the run's last evaluation, a GIF each and one strip of stills
    (``rollouts.png``). Rendering needs offscreen OpenGL (``MUJOCO_GL=egl``); where it fails the success rates
    are still measured and the error is kept in the table. Returns the rows of ``rollouts.csv``."""
    from study.play import play, write_gif

    seed = design.rollout_seed if design.rollout_seed in design.seeds else design.seeds[0]
    usable = set(zip(data.runs["variant"], data.runs["seed"], strict=True)) if len(data.runs) else set()
    rows, strip = [], []
    for v in ROLLOUT_VARIANTS:
        if v not in design.variants or (v, seed) not in usable:
            continue
        folder = design.run_dir(v, seed)
        last = pd.read_csv(folder / "evals.csv").iloc[-1]
        if not (folder / "actor.safetensors").exists():
            rows.append(
                {
                    "variant": v,
                    "seed": seed,
                    "test_episodes": 0,
                    "last_eval_episode": int(last["episode"]),
                    "last_eval_success_rate": float(last["success_rate"]),
                    "reproduced": False,
                    "shown_episodes": 0,
                    "shown_successes": 0,
                    "gif": "",
                    "render_error": "no shipped policy (actor.safetensors is missing)",
                }
            )
            continue
        error = ""
        try:
            r = play(
                folder,
                render_episodes=design.rollout_episodes,
                stride=design.rollout_stride,
                size=design.rollout_size,
            )
            write_gif(r, figdir / f"rollout_{v}.gif")
        except Exception as e:  # no OpenGL: measure without frames, say why in the report
            error = f"{type(e).__name__}: {e}".splitlines()[0]
            r = play(folder)
        k = 0 if r.frames is None else r.frames.shape[0]
        rows.append(
            {
                "variant": v,
                "seed": seed,
                "test_episodes": len(r.seeds),
                "success_rate": r.success_rate,
                "last_eval_episode": int(last["episode"]),
                "last_eval_success_rate": float(last["success_rate"]),
                "reproduced": bool(r.success_rate == float(last["success_rate"])),
                "mean_final_distance": float(r.final_distances.mean()),
                "shown_episodes": k,
                "shown_successes": int(r.successes[:k].sum()),
                "gif": f"figures/rollout_{v}.gif" if k else "",
                "render_error": error,
            }
        )
        if k:
            label = f"{v}\nseed {seed}\nsuccess {r.success_rate:.2f}"
            strip.append((label, r.frames[0], r.frame_steps, bool(r.successes[0])))
    if strip:
        figures.save(figures.rollout_strip(strip), figdir, "rollouts")
    return pd.DataFrame(rows, columns=list(datadict.FILES["rollouts.csv"][1]))


CSV_FLOAT_FORMAT = "%.6g"


def csv_text(df: pd.DataFrame) -> str:
    """A table as written to ``report/data/`` (what :func:`write_csvs` writes for it)."""
    return df.to_csv(index=False, float_format=CSV_FLOAT_FORMAT)


def missing_runs_table(data: StudyData) -> pd.DataFrame:
    """The runs of the design that are not in the report (missing or rejected), and why."""
    return pd.DataFrame(
        [
            {"variant": p.variant, "seed": p.seed, "status": p.status, "reasons": "; ".join(p.reasons)}
            for p in data.problems
        ],
        columns=["variant", "seed", "status", "reasons"],
    )


def write_csvs(res: Results, data: StudyData, datadir: Path) -> list[str]:
    """Every table to ``datadir/<name>.csv`` (documented columns only); returns the file names."""
    datadir.mkdir(parents=True, exist_ok=True)
    tables = dict(res.tables)
    tables["runs"] = data.runs
    tables["missing_runs"] = missing_runs_table(data)
    written = []
    for name in CSV_ORDER:
        if name not in tables:
            continue
        fname = f"{name}.csv"
        datadict.check_documented(fname, tables[name])
        if name != "reachability_goals":  # the cache is written by study.analysis.reachability
            (datadir / fname).write_text(csv_text(tables[name]))
        written.append(fname)
    datadict.write_readme(datadir / "README.md", written)
    return written


def build_report(
    design: Design, allow_partial: bool = False, reps: int | None = None, reach_goals: int = reach.N_GOALS
) -> Path:
    """Build ``design.report_dir``: REPORT.md, figures/ and data/ from the design's run folders.

    Raises :class:`study.analysis.tables.StudyIncomplete` when runs are missing or rejected, unless
    ``allow_partial`` (then REPORT.md's first line says PARTIAL and lists them). ``reps`` defaults to
    ``design.bootstrap_reps``. Returns the path of REPORT.md.
    """
    reps = int(reps or design.bootstrap_reps)
    data = load_study(design, allow_partial)
    out = design.report_dir
    res = analyze(data, reps)
    add_reachability(res, _reachability_goals(design, reach_goals))
    figdir = out / "figures"
    if figdir.exists():
        for old in [*figdir.glob("*.png"), *figdir.glob("*.pdf"), *figdir.glob("*.gif")]:
            old.unlink()
    make_figures(res, data, figdir)
    res.tables["rollouts"] = make_rollouts(design, data, figdir)
    res.tables["compute"] = compute.compute_table(design, data.runs)
    write_csvs(res, data, out / "data")
    report = out / "REPORT.md"
    tmp = report.with_name(".REPORT.md.tmp")
    tmp.write_text(render(design, data, res, reps))
    tmp.replace(report)
    return report


def timed_build(design: Design, **kwargs) -> BuildInfo:
    """:func:`build_report` and its wall time."""
    t0 = time.perf_counter()
    path = build_report(design, **kwargs)
    return BuildInfo(time.perf_counter() - t0, path)


def write_html(notebook: Path, html: Path) -> Path:
    """An HTML rendering of an executed notebook with the code cells hidden (nbconvert, exclude_input)."""
    import nbformat
    from nbconvert import HTMLExporter

    nb = nbformat.read(str(notebook), as_version=4)
    body, _ = HTMLExporter(
        exclude_input=True, exclude_input_prompt=True, exclude_output_prompt=True
    ).from_notebook_node(nb)
    tmp = html.with_name(f".{html.name}.tmp")
    tmp.write_text(body)
    tmp.replace(html)
    return html


def render_notebook(design: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
    """Execute ``notebooks/report.py`` for ``design`` (which builds the report) to
    ``<report_dir>/report.ipynb``, then write ``<report_dir>/REPORT.html`` with the code hidden.

    Checks the runs first, so that a missing run stops here with the list (unless ``allow_partial``).
    """
    from study.notebooks import execute_notebook

    load_study(design, allow_partial)
    out = design.report_dir / "report.ipynb"
    params = {
        "design": design.name,
        "results_root": str(design.results_root),
        "report_dir": str(design.report_dir),
        "allow_partial": allow_partial,
        "reps": reps,
    }
    execute_notebook("report", out, params)
    return out, write_html(out, design.report_dir / "REPORT.html")
