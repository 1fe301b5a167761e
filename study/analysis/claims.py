"""The paper's six claims (PROTOCOL.md): what the study measured, with intervals, and a verdict by rule.

Each ``claim_*`` function takes computed tables and returns rows with: claim (id), text (the paper's
claim), measured (a sentence built from the numbers), value, ci_low, ci_high, verdict, rule (the rule
that produced the verdict, in words). Numbers come from the arguments; nothing here is typed in.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats as sps

from study.analysis.hypotheses import HYPOTHESES, INCONCLUSIVE, NOT_SUPPORTED, PRIMARY_METRIC, SUPPORTED
from study.analysis.oscillation import ALPHA_LEVEL, DROP
from study.analysis.reachability import wilson_arrays
from study.analysis.stats import LAST_K, THRESHOLD, RandomState, mean_intervals
from study.design import BASE_VARIANT

COLUMNS = ("claim", "text", "measured", "value", "ci_low", "ci_high", "verdict", "rule")
TIME_TOLERANCE = 60
"""Claim 2's 'about': within three evaluation intervals (60 episodes) of the stated episode, or earlier."""
SWING_LOW, SWING_HIGH = 0.85, 0.95
"""Claim 3's 'between 80% and 100%': the post-convergence range reaches below 0.85 and above 0.95."""
REACH_FRACTION = 0.99
"""Claim 6's 'all targets': at least 99% of the sampled goals reached by the scripted controller."""
STABLE_RATIO = 1.25
"""Claim 4's 'the Q loss stabilizes': the mean critic loss of the last fifth of training is within a factor
1.25 of the fourth fifth's."""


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
    per_run: pd.DataFrame, final: pd.DataFrame, seeds: tuple[int, ...] = (), eval_episodes: int = 0
) -> list[dict]:
    """Claim 1: all five seeds reach 90-95% final success (core, mean of the last five evaluations).

    ``seeds``: the seeds the claim is about (the design's); while one is missing the claim cannot be
    supported. ``eval_episodes``: the test episodes behind each evaluation (n), so that a seed's last-five mean
    is a proportion of ``5 n`` episodes with a Wilson 95% interval: a seed whose interval lies entirely below
    0.9 falls short of the claim beyond evaluation noise.
    """
    core = per_run[per_run["variant"] == BASE_VARIANT].sort_values("seed")
    agg = final[(final["variant"] == BASE_VARIANT) & (final["metric"] == "last5") & (final["aggregate"] == "iqm")]
    text = "All five seeds reach 90-95% final success."
    rule = (
        f"supported if every core seed of the design is present and its mean success over its last "
        f"{LAST_K} evaluations is >= {THRESHOLD:g}; not supported if a seed's is below {THRESHOLD:g} beyond "
        f"evaluation noise (the upper end of its Wilson 95% interval over those {LAST_K} x n test episodes is "
        f"below {THRESHOLD:g}); inconclusive otherwise"
    )
    if core.empty or agg.empty:
        return [_row("1", text, "no core runs", math.nan, math.nan, math.nan, INCONCLUSIVE, rule)]
    a = agg.iloc[0]
    final_seed = core["final_last5"].to_numpy(float)
    n = np.full(len(core), LAST_K * eval_episodes, float)
    lo, hi = wilson_arrays(final_seed, n) if eval_episodes > 0 else (np.full(len(core), np.nan),) * 2
    per_seed = ", ".join(
        f"{int(s)}: {_pct(v)}" + (f" [{_pct(lo_)}, {_pct(hi_)}]" if math.isfinite(lo_) else "")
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
        f"{_ci(a['ci_low'], a['ci_high'])}; per seed (Wilson 95% interval over {LAST_K} x {eval_episodes} "
        f"test episodes) {per_seed}"
        + (f"; seed(s) {', '.join(map(str, short))} below {_pct(THRESHOLD)} beyond evaluation noise" if short else "")
        + (f"; seeds {', '.join(map(str, missing))} not yet run" if missing else "")
    )
    return [_row("1", text, measured, a["value"], a["ci_low"], a["ci_high"], v, rule)]


def claim_speed(per_run: pd.DataFrame, curves: pd.DataFrame, seeds: tuple[int, ...] = ()) -> list[dict]:
    """Claim 2: high success after ~200 episodes (seed 42), ~300 (seed 1000); mean above 90% after ~250.

    The mean over seeds is judged only when every seed in ``seeds`` (the design's) is present.
    """
    rule = (
        f"supported if the first evaluation at >= {THRESHOLD:g} comes no later than the stated episode + "
        f"{TIME_TOLERANCE} (three evaluation intervals); not supported if later or never; inconclusive if a "
        "run it needs is missing"
    )
    rows = []
    core = per_run[per_run["variant"] == BASE_VARIANT].set_index("seed")
    for seed, claimed in ((42, 200), (1000, 300)):
        text = f"Seed {seed} reaches high success after about {claimed} episodes."
        if seed not in core.index:
            rows.append(_row(f"2 (seed {seed})", text, "run missing", math.nan, math.nan, math.nan, INCONCLUSIVE, rule))
            continue
        ep = float(core.loc[seed, "episodes_to_threshold"])
        v = SUPPORTED if math.isfinite(ep) and ep <= claimed + TIME_TOLERANCE else NOT_SUPPORTED
        m = f"first evaluation at >= {THRESHOLD:g}: episode {ep:.0f}" if math.isfinite(ep) else "never reached"
        rows.append(_row(f"2 (seed {seed})", text, m, ep, math.nan, math.nan, v, rule))
    text = "The mean over seeds is above 90% after about 250 episodes."
    c = curves[curves["variant"] == BASE_VARIANT].sort_values("episode")
    if c.empty:
        rows.append(_row("2 (mean)", text, "no core runs", math.nan, math.nan, math.nan, INCONCLUSIVE, rule))
        return rows
    above = c[c["mean"] >= THRESHOLD - 1e-9]
    ep = float(above["episode"].iloc[0]) if len(above) else math.nan
    v = SUPPORTED if math.isfinite(ep) and ep <= 250 + TIME_TOLERANCE else NOT_SUPPORTED
    missing = [s for s in seeds if s not in set(core.index)]
    if missing:
        v = INCONCLUSIVE
    if math.isfinite(ep):
        r = above.iloc[0]
        m = (
            f"mean over {int(r['n_runs'])} seeds first >= {THRESHOLD:g} at episode {ep:.0f} "
            f"(IQM there {_pct(r['iqm'])}, {_ci(r['ci_low'], r['ci_high'])})"
        )
    else:
        m = f"the mean over seeds never reaches {THRESHOLD:g}"
    if missing:
        m += f"; seeds {', '.join(map(str, missing))} not yet run"
    rows.append(_row("2 (mean)", text, m, ep, math.nan, math.nan, v, rule))
    return rows


def claim_oscillation(osc: pd.DataFrame) -> list[dict]:
    """Claim 3: late oscillations; seed 10 swings between 80% and 100% after converging."""
    post = osc[(osc["variant"] == BASE_VARIANT) & (osc["segment"] == "post")]
    rows = []
    text = "Success oscillates late in training (core)."
    rule = (
        f"supported if most core runs are more variable after convergence than evaluation noise allows "
        f"(dispersion test p < {ALPHA_LEVEL:g}); not supported if none is; inconclusive otherwise"
    )
    tested = post[np.isfinite(post["p_value"])]
    k, n = int(tested["flagged"].sum()), len(tested)
    if n == 0:
        rows.append(_row("3", text, "no core run converged", math.nan, math.nan, math.nan, INCONCLUSIVE, rule))
    else:
        v = SUPPORTED if k > n / 2 else NOT_SUPPORTED if k == 0 else INCONCLUSIVE
        share = float(tested["noise_share"].mean())
        drops = int(np.nansum(tested["n_drops"]))
        m = (
            f"{k} of {n} converged runs vary more than binomial noise (p < {ALPHA_LEVEL:g}); "
            f"{drops} drops of >= {100 * DROP:.0f} points after convergence in all; evaluation noise explains "
            f"{_pct(share)} of the post-convergence variance on average"
        )
        rows.append(_row("3", text, m, k / n, math.nan, math.nan, v, rule))
    text = "Seed 10 swings between 80% and 100% after converging."
    rule10 = (
        f"supported if seed 10's post-convergence range goes below {SWING_LOW:g} and above {SWING_HIGH:g} and "
        f"the dispersion test rejects binomial noise (p < {ALPHA_LEVEL:g}); not supported if the range does not "
        "reach that wide; inconclusive if it does but noise alone could produce it"
    )
    s10 = post[post["seed"] == 10]
    if s10.empty or not math.isfinite(float(s10["p_value"].iloc[0])):
        rows.append(
            _row("3 (seed 10)", text, "seed 10 missing or never converged", *[math.nan] * 3, INCONCLUSIVE, rule10)
        )
        return rows
    r = s10.iloc[0]
    lo, hi = float(r["min"]), float(r["max"])
    wide = lo <= SWING_LOW + 1e-9 and hi >= SWING_HIGH - 1e-9
    v = (SUPPORTED if r["p_value"] < ALPHA_LEVEL else INCONCLUSIVE) if wide else NOT_SUPPORTED
    m = (
        f"after episode {r['start_episode']:.0f}: between {_pct(lo)} and {_pct(hi)}, {int(r['n_drops'])} drops of "
        f">= {100 * DROP:.0f} points, dispersion test p = {r['p_value']:.3f}, noise explains {_pct(r['noise_share'])} "
        "of the variance"
    )
    rows.append(_row("3 (seed 10)", text, m, float(r["std"]), math.nan, math.nan, v, rule10))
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
    )
    rows.append(_row("4 (policy loss)", "The policy loss decreases as success rises.", m, v, lo, hi, verdict, rule))
    return rows


def claim_causes(hypotheses: pd.DataFrame) -> list[dict]:
    """Claim 5: one row per hypothesis, from the primary metric's verdict."""
    rows = []
    prim = hypotheses[hypotheses["primary"]].set_index("hypothesis")
    for h in HYPOTHESES:
        r = prim.loc[h.key]
        m = (
            f"{h.variant} - core, post-convergence {PRIMARY_METRIC.replace('_', ' ')}: {r['difference']:+.3f} "
            f"{_ci(r['ci_low'], r['ci_high'], pct=False, fmt='+.3f')} ({int(r['n_runs'])} vs "
            f"{int(r['n_runs_baseline'])} runs)"
            if math.isfinite(r["difference"])
            else f"not measurable: {r['reason']}"
        )
        rows.append(
            _row(
                f"5 ({h.key})",
                f"Oscillation cause: {h.cause}.",
                m,
                r["difference"],
                r["ci_low"],
                r["ci_high"],
                r["verdict"],
                "the hypotheses rule (section Hypotheses)",
            )
        )
    return rows


def claim_reachability(summary: pd.DataFrame) -> list[dict]:
    """Claim 6: the initial slide fix makes all targets reachable."""
    s = summary.set_index("config")
    text = "The initial slide position [-0.2, 0.2, 0.0] makes all targets reachable."
    rule = (
        f"supported if the scripted controller reaches >= {REACH_FRACTION:g} of the goals with the paper's slide; "
        f"not supported if the Wilson 95% CI lies below {REACH_FRACTION:g}; inconclusive otherwise"
    )
    p = s.loc["paper_slide"]
    st = s.loc["stock"]
    if p["fraction"] >= REACH_FRACTION:
        v = SUPPORTED
    elif p["ci_high"] < REACH_FRACTION:
        v = NOT_SUPPORTED
    else:
        v = INCONCLUSIVE
    m = (
        f"paper slide: {int(p['n_reached'])}/{int(p['n_goals'])} goals reached "
        f"({_ci(p['ci_low'], p['ci_high'], pct=False, fmt='.3f')}); stock v4: "
        f"{int(st['n_reached'])}/{int(st['n_goals'])} ({_ci(st['ci_low'], st['ci_high'], pct=False, fmt='.3f')})"
    )
    if st["fraction"] >= REACH_FRACTION:
        m += ". The stock v4 env already reaches them: on v4 the slide fix is not needed (v4 fixed the v3 bug)"
    return [_row("6", text, m, p["fraction"], p["ci_low"], p["ci_high"], v, rule)]
