"""The paper's claims (docs/protocol.md) other than its hypotheses: what the study measured, with intervals, and a
verdict by rule.

Each ``claim_*`` function takes computed tables and returns rows with: claim (id), text (the paper's claim),
measured (a sentence built from the numbers), value, ci_low, ci_high, verdict, rule (the rule that produced the
verdict, in words). Numbers come from the arguments; nothing here is typed in.

Claims about a particular seed (seed 42 converging at about 200 episodes, seed 1000 at about 300, seed 10's
swing) are *descriptive*: a seed number names an unrelated random stream in another implementation, so they
cannot be reproduced or refuted across implementations; the study shows what its own run of that seed did.
The paper's hypotheses on the causes of the oscillation (claim 5) are tested in :mod:`study.analysis.comparisons`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

from study.analysis.judge import DESCRIPTIVE, INCONCLUSIVE, NOT_SUPPORTED, SUPPORTED
from study.analysis.oscillation import DROP, EXCESS_SD, PRIMARY_SEGMENT
from study.analysis.reachability import wilson_arrays
from study.analysis.stats import LAST_K, THRESHOLD, RandomState, mean_intervals
from study.analysis.tablespec import columns
from study.design import BASE_VARIANT

COLUMNS = columns("claims")
TIME_TOLERANCE = 60
"""Claim 2's 'about': within three evaluation intervals (60 episodes) of the stated episode, or earlier."""
REACH_FRACTION = 0.99
"""Claim 6's 'all targets': at least 99% of the sampled goals reached by the scripted controller."""
STABLE_RATIO = 1.25
"""Claim 4's 'the Q loss stabilizes': the mean critic loss of the last fifth of training is within a factor
1.25 of the fourth fifth's."""
SEED_SENTENCE = (
    "a seed number names an unrelated random stream in another implementation, so a claim about one seed can be "
    "shown, not reproduced or refuted"
)


NO_CORE_RUNS = "no core runs"
"""What a claim on core's runs measured while core has none."""


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.0f}%"


def _ci(lo: float, hi: float, pct: bool = True, fmt: str = ".2f") -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "no interval"
    if pct:
        return f"95% CI [{_pct(lo)}, {_pct(hi)}]"
    return f"95% CI [{lo:{fmt}}, {hi:{fmt}}]"


def _row(claim, text, measured, value, lo, hi, verdict, rule) -> dict:
    return dict(zip(COLUMNS, (claim, text, measured, value, lo, hi, verdict, rule), strict=True))


def claim_final(
    per_run: pd.DataFrame,
    final: pd.DataFrame,
    seeds: Sequence[int] = (),
    eval_episodes: int = 0,
    fresh: pd.DataFrame | None = None,
) -> list[dict]:
    """Claim 1: all five seeds reach 90-95% final success (core, mean of the last five evaluations).

    ``seeds``: the seeds the claim is about (the design's); while one is missing the claim cannot be supported.
    ``eval_episodes``: the fixed test goals behind each evaluation (n). A seed's last-five mean gets a Wilson 95%
    interval over those n goals: the last five evaluations repeat the same goals with changing policies, so they
    are not 5 n independent trials. A seed whose interval lies entirely below 0.9 falls short of the claim
    beyond what the choice of goals explains. ``fresh``: the final actors' success on fresh goals (shown, not
    judged).
    """
    core = per_run[per_run["variant"] == BASE_VARIANT].sort_values("seed")
    agg = final[(final["variant"] == BASE_VARIANT) & (final["metric"] == "last5") & (final["aggregate"] == "iqm")]
    text = "All five seeds reach 90-95% final success."
    rule = (
        f"supported if every core seed of the design is present and its mean success over its last {LAST_K} "
        f"evaluations is >= {THRESHOLD:g}; not supported if a seed's is below {THRESHOLD:g} beyond what the "
        f"{eval_episodes or 'n'} fixed test goals explain (the upper end of its Wilson 95% interval over those goals "
        f"is below {THRESHOLD:g}); inconclusive otherwise"
    )
    if core.empty or agg.empty:
        return [_row("1", text, "no core runs", math.nan, math.nan, math.nan, INCONCLUSIVE, rule)]
    a = agg.iloc[0]
    final_seed = core["final_last5"].to_numpy(float)
    n = np.full(len(core), eval_episodes, float)
    lo, hi = wilson_arrays(final_seed, n) if eval_episodes > 0 else (np.full(len(core), np.nan),) * 2
    fr = {}
    if fresh is not None and len(fresh):
        f = fresh[fresh["variant"] == BASE_VARIANT]
        fr = dict(zip(f["seed"].astype(int), f["fresh_success_rate"].astype(float), strict=True))
    per_seed = ", ".join(
        f"{int(s)}: {_pct(v)}"
        + (f" [{_pct(lo_)}, {_pct(hi_)}]" if math.isfinite(lo_) else "")
        + (f" (fresh goals: {_pct(fr[int(s)])})" if int(s) in fr else "")
        for s, v, lo_, hi_ in zip(core["seed"], final_seed, lo, hi, strict=True)
    )
    short = [int(s) for s, h in zip(core["seed"], hi, strict=True) if h < THRESHOLD]
    missing = [s for s in seeds if s not in set(core["seed"])]
    if short:
        v = NOT_SUPPORTED
    elif final_seed.min() >= THRESHOLD - 1e-9:
        v = INCONCLUSIVE if missing else SUPPORTED
    else:
        v = INCONCLUSIVE
    measured = (
        f"IQM of the last-five mean over {int(a['n_runs'])} seeds {_pct(a['value'])}, "
        f"{_ci(a['ci_low'], a['ci_high'])}; per seed (Wilson 95% interval over the {eval_episodes} fixed test "
        f"goals{'; final actor on fresh goals' if fr else ''}) {per_seed}"
        + (f"; seed(s) {', '.join(map(str, short))} below {_pct(THRESHOLD)} beyond that interval" if short else "")
        + (f"; seeds {', '.join(map(str, missing))} not yet run" if missing else "")
    )
    return [_row("1", text, measured, a["value"], a["ci_low"], a["ci_high"], v, rule)]


def claim_speed(per_run: pd.DataFrame, curves: pd.DataFrame, seeds: Sequence[int] = ()) -> list[dict]:
    """Claim 2: high success after ~200 episodes (seed 42), ~300 (seed 1000); mean above 90% after ~250.

    The per-seed parts are descriptive. The mean over seeds is judged by two readings, each a row: 'stays' (the
    mean curve is at or above 0.9 at every evaluation from some episode no later than 250 + ``TIME_TOLERANCE`` to
    the end of training) and 'first' (the mean first reaches 0.9 no later than that; the paper adds 'despite some
    oscillations'). It is judged only when every seed in ``seeds`` (the design's) is present.
    """
    rows = []
    core = per_run[per_run["variant"] == BASE_VARIANT].set_index("seed")
    for seed, claimed in ((42, 200), (1000, 300)):
        text = f"Seed {seed} reaches high success after about {claimed} episodes."
        rule = f"descriptive: {SEED_SENTENCE}"
        if seed not in core.index:
            rows.append(_row(f"2 (seed {seed})", text, "run missing", math.nan, math.nan, math.nan, DESCRIPTIVE, rule))
            continue
        ep = float(core.loc[seed, "episodes_to_threshold"])
        m = (
            f"this study's seed {seed}: first evaluation at >= {THRESHOLD:g} at episode {ep:.0f}"
            if math.isfinite(ep)
            else (f"this study's seed {seed} never reaches {THRESHOLD:g}")
        )
        rows.append(_row(f"2 (seed {seed})", text, m, ep, math.nan, math.nan, DESCRIPTIVE, rule))
    text = "The mean over seeds is above 90% after about 250 episodes."
    limit = 250 + TIME_TOLERANCE
    rule_stay = (
        f"reading 'stays above': supported if the mean success over seeds is >= {THRESHOLD:g} at every evaluation "
        f"from some episode no later than {limit} (250 + {TIME_TOLERANCE}) to the end of training; not supported "
        "otherwise; inconclusive while a seed is missing"
    )
    rule_first = (
        f"reading 'first crossing' (the paper adds 'despite some oscillations'): supported if the mean success over "
        f"seeds first reaches {THRESHOLD:g} at an evaluation no later than episode {limit} (250 + {TIME_TOLERANCE}); "
        "not supported otherwise; inconclusive while a seed is missing"
    )
    c = curves[curves["variant"] == BASE_VARIANT].sort_values("episode")
    if c.empty:
        rows.append(
            _row("2 (mean, stays above)", text, "no core runs", math.nan, math.nan, math.nan, INCONCLUSIVE, rule_stay)
        )
        rows.append(
            _row(
                "2 (mean, first crossing)", text, "no core runs", math.nan, math.nan, math.nan, INCONCLUSIVE, rule_first
            )
        )
        return rows
    ep, mean = c["episode"].to_numpy(float), c["mean"].to_numpy(float)
    above = mean >= THRESHOLD - 1e-9
    # the first evaluation from which the mean never falls below the threshold again
    below_idx = np.flatnonzero(~above)
    stay = 0 if not len(below_idx) else below_idx[-1] + 1
    stays_from = float(ep[stay]) if stay < len(ep) else math.nan
    first = float(ep[above][0]) if above.any() else math.nan
    v_stay = SUPPORTED if math.isfinite(stays_from) and stays_from <= limit else NOT_SUPPORTED
    v_first = SUPPORTED if math.isfinite(first) and first <= limit else NOT_SUPPORTED
    missing = [s for s in seeds if s not in set(core.index)]
    if missing:
        v_stay = v_first = INCONCLUSIVE
    if math.isfinite(first):
        later = ep >= first
        k = int((~above & later).sum())
        worst = int(np.argmin(np.where(later, mean, np.inf)))
        m = (
            f"mean over {int(c['n_runs'].max())} seeds first >= {THRESHOLD:g} at episode {first:.0f}, then below "
            f"{THRESHOLD:g} at {k} of the {int(later.sum())} evaluations from there (lowest {_pct(mean[worst])} at "
            f"episode {ep[worst]:.0f}); "
            + (
                f"at or above {THRESHOLD:g} at every evaluation from episode {stays_from:.0f}"
                if math.isfinite(stays_from)
                else f"it is below {THRESHOLD:g} at the last evaluation"
            )
        )
    else:
        m = f"the mean over seeds never reaches {THRESHOLD:g}"
    if missing:
        m += f"; seeds {', '.join(map(str, missing))} not yet run"
    rows.append(_row("2 (mean, stays above)", text, m, stays_from, math.nan, math.nan, v_stay, rule_stay))
    rows.append(_row("2 (mean, first crossing)", text, m, first, math.nan, math.nan, v_first, rule_first))
    return rows


def claim_oscillation(osc: pd.DataFrame, window: tuple[int, int]) -> list[dict]:
    """Claim 3: late oscillations (on the common window); seed 10's swing between 80% and 100% (descriptive)."""
    w = osc[(osc["variant"] == BASE_VARIANT) & (osc["segment"] == PRIMARY_SEGMENT)]
    rows = []
    text = "Success oscillates late in training (core)."
    rule = (
        f"on the evaluations of episodes {window[0]}-{window[1]}: supported if most core runs oscillate beyond "
        f"noise (the dispersion test rejects a constant success over the goal distribution, p < 0.05, and the "
        f"variation beyond binomial noise is at least {100 * EXCESS_SD:.0f} points as a standard deviation); not "
        "supported if none does; inconclusive otherwise"
    )
    tested = w[np.isfinite(w["p_value"].astype(float))]
    k, n = int(tested["flagged"].astype(bool).sum()), len(tested)
    if n == 0:
        rows.append(_row("3", text, "no core run converged by the window", *[math.nan] * 3, INCONCLUSIVE, rule))
    else:
        v = SUPPORTED if k > n / 2 else NOT_SUPPORTED if k == 0 else INCONCLUSIVE
        rate = float(tested["drop_rate"].mean())
        m = (
            f"{k} of {n} runs oscillate beyond noise; {int(np.nansum(tested['n_drops']))} drops of >= "
            f"{100 * DROP:.0f} points in all ({rate:.2f} per evaluation interval on average); lowest evaluation "
            f"{_pct(float(tested['min'].min()))}; excess standard deviation "
            f"{100 * float(tested['excess_sd'].mean()):.0f} points on average"
        )
        rows.append(_row("3", text, m, k / n, math.nan, math.nan, v, rule))
    text = "Seed 10 swings between 80% and 100% after converging."
    rule10 = f"descriptive: {SEED_SENTENCE}"
    s10 = osc[(osc["variant"] == BASE_VARIANT) & (osc["segment"] == "post") & (osc["seed"] == 10)]
    if s10.empty or not math.isfinite(float(s10["p_value"].iloc[0])):
        rows.append(
            _row("3 (seed 10)", text, "seed 10 missing or never converged", *[math.nan] * 3, DESCRIPTIVE, rule10)
        )
        return rows
    r = s10.iloc[0]
    m = (
        f"this study's seed 10, after its first evaluation at >= {THRESHOLD:g} (episode {r['start_episode']:.0f}): "
        f"between {_pct(float(r['min']))} and {_pct(float(r['max']))}, {int(r['n_drops'])} drops of >= "
        f"{100 * DROP:.0f} points"
    )
    rows.append(_row("3 (seed 10)", text, m, float(r["std"]), math.nan, math.nan, DESCRIPTIVE, rule10))
    return rows


def training_trends(train: pd.DataFrame, evals: pd.DataFrame) -> pd.DataFrame:
    """Per core run: log(alpha last tenth / first tenth), log(critic loss last fifth / fourth fifth) and
    the Spearman correlation of the actor loss (mean over each evaluation interval) with success.

    Columns: seed, alpha_log_ratio, critic_log_ratio, actor_success_spearman.
    """
    rows = []
    tr = train[train["variant"] == BASE_VARIANT]
    for seed, g in tr.groupby("seed", sort=False):
        g = g.sort_values("episode")
        upd = g[np.isfinite(pd.to_numeric(g["alpha"], errors="coerce"))]
        n = len(upd)
        if n < 10:
            continue
        tenth, fifth = max(1, n // 10), max(1, n // 5)
        alpha = upd["alpha"].to_numpy(float)
        critic = upd["critic_loss"].to_numpy(float)
        a_ratio = math.log(alpha[-tenth:].mean() / alpha[:tenth].mean())
        c_ratio = math.log(critic[-fifth:].mean() / critic[-2 * fifth : -fifth].mean())
        ev = evals[(evals["variant"] == BASE_VARIANT) & (evals["seed"] == seed)].sort_values("episode")
        ep = ev["episode"].to_numpy()
        actor = [
            upd.loc[(upd["episode"] > a) & (upd["episode"] <= b), "actor_loss"].mean()
            for a, b in zip(ep[:-1], ep[1:], strict=True)
        ]
        succ = ev["success_rate"].to_numpy(float)[1:]
        ok = np.isfinite(actor)
        rho = float(sps.spearmanr(np.asarray(actor)[ok], succ[ok]).statistic) if ok.sum() > 2 else math.nan
        rows.append(
            {"seed": int(seed), "alpha_log_ratio": a_ratio, "critic_log_ratio": c_ratio, "actor_success_spearman": rho}
        )
    return pd.DataFrame(rows, columns=["seed", "alpha_log_ratio", "critic_log_ratio", "actor_success_spearman"])


def claim_dynamics(trends: pd.DataFrame, reps: int, random_state: RandomState) -> list[dict]:
    """Claim 4: alpha decreases, the Q loss stabilizes, the policy loss decreases as success rises."""
    names = ("alpha_log_ratio", "critic_log_ratio", "actor_success_spearman")
    t = trends.dropna()
    if t.empty:
        agg = {n: (math.nan, math.nan, math.nan) for n in names}
        n_runs = 0
    else:
        df = mean_intervals({"core": t[list(names)].to_numpy(float)}, names, reps, random_state, "trend")
        agg = {r["aggregate"]: (r["value"], r["ci_low"], r["ci_high"]) for _, r in df.iterrows()}
        n_runs = len(t)
    rows = []
    v, lo, hi = agg["alpha_log_ratio"]
    rule = "supported if the 95% CI of the mean log ratio is below 0; not supported if above 0; inconclusive otherwise"
    verdict = SUPPORTED if hi < 0 else NOT_SUPPORTED if lo > 0 else INCONCLUSIVE
    f = (lambda x: math.exp(x)) if math.isfinite(v) else (lambda x: math.nan)
    m = (
        f"alpha over the last tenth of training / first tenth: x{f(v):.2g} on average over {n_runs} seeds "
        f"(95% CI x{f(lo):.2g} to x{f(hi):.2g})"
        if math.isfinite(lo)
        else f"alpha ratio last/first tenth x{f(v):.2g} ({n_runs} seeds, no interval)"
        if n_runs
        else NO_CORE_RUNS
    )
    rows.append(_row("4 (alpha)", "Alpha decreases over training.", m, v, lo, hi, verdict, rule))
    v, lo, hi = agg["critic_log_ratio"]
    band = math.log(STABLE_RATIO)
    rule = (
        f"supported if the 95% CI of the mean log ratio lies within +-log({STABLE_RATIO:g}); not supported if it "
        "lies entirely outside; inconclusive otherwise"
    )
    if math.isfinite(lo) and -band <= lo and hi <= band:
        verdict = SUPPORTED
    elif math.isfinite(lo) and (lo > band or hi < -band):
        verdict = NOT_SUPPORTED
    else:
        verdict = INCONCLUSIVE
    m = (
        f"critic loss over the last fifth / fourth fifth of training: x{f(v):.2f} on average "
        f"(95% CI x{f(lo):.2f} to x{f(hi):.2f})"
        if math.isfinite(lo)
        else f"critic loss ratio x{f(v):.2f} ({n_runs} seeds, no interval)"
        if n_runs
        else NO_CORE_RUNS
    )
    rows.append(_row("4 (Q loss)", "The Q loss stabilizes.", m, v, lo, hi, verdict, rule))
    v, lo, hi = agg["actor_success_spearman"]
    rule = (
        "supported if the 95% CI of the mean Spearman correlation is below 0; not supported if above 0; "
        "inconclusive otherwise"
    )
    verdict = SUPPORTED if hi < 0 else NOT_SUPPORTED if lo > 0 else INCONCLUSIVE
    m = (
        f"Spearman correlation of actor loss with success across evaluations: {v:.2f} on average, "
        f"{_ci(lo, hi, pct=False)}"
        if n_runs
        else NO_CORE_RUNS
    )
    rows.append(_row("4 (policy loss)", "The policy loss decreases as success rises.", m, v, lo, hi, verdict, rule))
    return rows


V3_DESCRIPTION = (
    "v3's reset (gymnasium-robotics issue 251) restores none of the state its setup built, so after a reset the "
    "robot base is at the origin (issue 1262 of Gymnasium: 'Base position after reset: 0,0,0') while the goals are "
    "still sampled around the gripper of a base at (0.405, 0.48)"
)


def claim_reachability(summary: pd.DataFrame) -> list[dict]:
    """Claim 6: the initial slide fix makes all targets reachable.

    The paper's env is FetchReach-v3, whose reset left the robot base at the origin; gymnasium-robotics 1.4 no
    longer builds it, so the reachability stage rebuilds v3's reset on the v4 class (``v3_reset`` and
    ``v3_reset_paper_slide``). The claim is judged there: on v4 the base is already where the goals are, so both
    slide positions reach every goal and the claim would be vacuous. The rebuilt state is checked against v3's
    description: the base must be at the origin after every reset (``base_x``, ``base_y`` of the summary)."""
    text = "The initial slide position [-0.2, 0.2, 0.0] makes all targets reachable."
    rule = (
        f"judged on v3's reset rebuilt on the v4 class: supported if the scripted controller reaches >= "
        f"{REACH_FRACTION:g} of the goals with the paper's slide and the rebuilt v3 without it does not (else the "
        f"claim is vacuous: inconclusive); not supported if the Wilson 95% CI with the slide lies below "
        f"{REACH_FRACTION:g}; inconclusive otherwise, or when the rebuilt base is not at the origin after reset"
    )
    s = summary.set_index("config") if len(summary) else summary
    have = set(s.index) if len(summary) else set()

    def n(name: str) -> int:
        return int(s.loc[name, "n_goals"]) if name in have else 0

    def part(name: str, label: str) -> str:
        r = s.loc[name]
        return (
            f"{label}: {int(r['n_reached'])}/{int(r['n_goals'])} goals reached "
            f"({_ci(r['ci_low'], r['ci_high'], pct=False, fmt='.3f')})"
        )

    if not n("v3_reset_paper_slide") or not n("v3_reset"):
        m = "the reachability stage has not rebuilt v3's reset"
        if n("paper_slide") and n("stock"):
            m += "; on v4: " + part("paper_slide", "paper slide") + ", " + part("stock", "stock")
        return [_row("6", text, m, math.nan, math.nan, math.nan, INCONCLUSIVE, rule)]
    fix, bug = s.loc["v3_reset_paper_slide"], s.loc["v3_reset"]
    base_ok = all(
        math.isfinite(float(r["base_x"])) and max(abs(float(r["base_x"])), abs(float(r["base_y"]))) < 1e-6
        for r in (fix, bug)
    )
    if not base_ok:
        v = INCONCLUSIVE
    elif fix["fraction"] >= REACH_FRACTION:
        v = INCONCLUSIVE if bug["fraction"] >= REACH_FRACTION else SUPPORTED
    elif fix["ci_high"] < REACH_FRACTION:
        v = NOT_SUPPORTED
    else:
        v = INCONCLUSIVE
    m = (
        f"on v3's reset rebuilt on v4 ({V3_DESCRIPTION}): "
        + part("v3_reset_paper_slide", "paper slide")
        + ", "
        + part("v3_reset", "v3's own slide")
        + (
            f"; base after reset at ({float(bug['base_x']):.3f}, {float(bug['base_y']):.3f}) m in every episode, the "
            f"goals {float(bug['goal_to_base']):.2f} m from it (with the paper's slide "
            f"{float(fix['goal_to_base']):.2f} m)"
            if base_ok
            else "; the rebuilt base is not at the origin after reset, so the rebuild does not match v3"
        )
    )
    if n("paper_slide") and n("stock"):
        m += (
            ". On v4 itself: "
            + part("paper_slide", "paper slide")
            + ", "
            + part("stock", "stock")
            + " (the base is restored at every reset: the fix is not needed there)"
        )
    return [_row("6", text, m, fix["fraction"], fix["ci_low"], fix["ci_high"], v, rule)]
