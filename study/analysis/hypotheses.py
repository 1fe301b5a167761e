"""The paper's hypotheses on the oscillations (section 5.2), tested by a stated rule on intervals.

Verdict rule (:func:`verdict`), on the 95% interval [lo, hi] of the difference ``variant - core`` of a
metric (positive = the variant oscillates more):

- the hypothesis predicts a direction ('greater' or 'less'):
  *supported* if the interval excludes 0 on the predicted side; *not supported* if it excludes 0 on the
  other side, or lies inside the equivalence margin [-m, m] (the effect is too small to matter);
  *inconclusive* otherwise;
- the hypothesis predicts a difference of unknown sign ('different'): *supported* if the interval excludes
  0, *not supported* if it lies inside [-m, m], *inconclusive* otherwise;
- no interval (fewer than two runs on a side): *inconclusive*.

The primary metric, on which each verdict rests, is the post-convergence short-term risk (the CVaR of the
worst 20% drops between evaluations): the thing the paper describes. The other metrics are tested by the
same rule and reported next to it, so that a reader sees whether the verdict depends on the metric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from study.analysis.oscillation import DROP, post_convergence
from study.analysis.stats import THRESHOLD, RandomState, difference_of_means_nan
from study.design import BASE_VARIANT

SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE = "supported", "not supported", "inconclusive"
DIRECTIONS = ("greater", "less", "different")


def verdict(lo: float, hi: float, direction: str, margin: float) -> str:
    """The verdict of the module docstring's rule for the interval [lo, hi] of ``variant - baseline``."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return INCONCLUSIVE
    equivalent = -margin <= lo and hi <= margin
    if direction == "different":
        if lo > 0 or hi < 0:
            return SUPPORTED
        return NOT_SUPPORTED if equivalent else INCONCLUSIVE
    above, below = lo > 0, hi < 0
    if (direction == "greater" and above) or (direction == "less" and below):
        return SUPPORTED
    if above or below or equivalent:
        return NOT_SUPPORTED
    return INCONCLUSIVE


PRIMARY_METRIC = "short_term_risk"
METRIC_MARGINS = {"short_term_risk": 0.03, "long_term_risk": 0.03, "std": 0.02, "n_drops": 1.0}
"""Equivalence margins: 3 points of success for the CVaRs (about one binomial standard error at p = 0.9
with 100 test episodes), 2 points for the standard deviation, one drop for the count of drops."""


@dataclass(frozen=True)
class Hypothesis:
    key: str
    cause: str
    """The paper's words, shortened."""
    variant: str
    direction: str
    prediction: str


HYPOTHESES = (
    Hypothesis(
        "H1",
        "replay buffer composition: old, less optimal transitions cause conflicting updates",
        "large_buffer",
        "greater",
        "a 1,000,000-entry buffer keeps (and samples) far older transitions, so it should oscillate more",
    ),
    Hypothesis(
        "H2",
        "goal distribution mismatch of the relabeled (hindsight) goals",
        "future_k4",
        "less",
        "'future' relabeling draws goals from every later step of an episode, a broader distribution than "
        "the final achieved goal, so it should oscillate less",
    ),
    Hypothesis(
        "H3",
        "the automatic entropy balance in late training",
        "fixed_alpha",
        "less",
        "with the temperature fixed there is no entropy balance to go wrong, so it should oscillate less",
    ),
    Hypothesis(
        "H4",
        "a fixed hindsight ratio becomes suboptimal once the task is mastered",
        "future_k4",
        "different",
        "if the ratio matters, a relabeled share of 0.8 instead of 0.5 should change the late oscillation (either way)",
    ),
)


def evaluate_hypotheses(osc_per_run: pd.DataFrame, reps: int, random_state: RandomState) -> pd.DataFrame:
    """Every hypothesis x metric: the difference of means ``variant - core`` after convergence, its 95%
    interval and the verdict. Columns: hypothesis, variant, baseline, metric, primary, direction, margin,
    variant_mean, baseline_mean, difference, ci_low, ci_high, n_runs, n_runs_baseline, verdict, reason."""
    post = osc_per_run[osc_per_run["segment"] == "post"]
    metrics = list(METRIC_MARGINS)
    y_all = post.loc[post["variant"] == BASE_VARIANT, metrics].to_numpy(float)
    rows = []
    diffs: dict[str, tuple] = {}  # one bootstrap per variant: H2 and H4 share future_k4 - core
    for h in HYPOTHESES:
        x_all = post.loc[post["variant"] == h.variant, metrics].to_numpy(float)
        if h.variant not in diffs:
            diffs[h.variant] = difference_of_means_nan(x_all, y_all, reps, random_state)
        d, ci, nx, ny = diffs[h.variant]
        for j, (metric, margin) in enumerate(METRIC_MARGINS.items()):
            x, y = x_all[:, j], y_all[:, j]
            x, y = x[np.isfinite(x)], y[np.isfinite(y)]
            row = {
                "hypothesis": h.key,
                "variant": h.variant,
                "baseline": BASE_VARIANT,
                "metric": metric,
                "primary": metric == PRIMARY_METRIC,
                "direction": h.direction,
                "margin": margin,
                "variant_mean": float(x.mean()) if len(x) else math.nan,
                "baseline_mean": float(y.mean()) if len(y) else math.nan,
                "n_runs": int(nx[j]),
                "n_runs_baseline": int(ny[j]),
                "difference": float(d[j]),
                "ci_low": float(ci[0, j]),
                "ci_high": float(ci[1, j]),
            }
            row["verdict"] = verdict(row["ci_low"], row["ci_high"], h.direction, margin)
            if not len(x) or not len(y):
                who = h.variant if not len(x) else BASE_VARIANT
                if not (osc_per_run["variant"] == who).any():
                    row["reason"] = f"no usable {who} runs yet"
                else:
                    row["reason"] = f"no {who} run reached {THRESHOLD:g}: nothing to compare after convergence"
            elif min(len(x), len(y)) < 2:
                row["reason"] = "fewer than two runs on a side: no interval"
            else:
                row["reason"] = ""
            rows.append(row)
    return pd.DataFrame(rows)


# -- event-aligned diagnostics -----------------------------------------------------------------------------
EVENT_COLUMNS = ("alpha", "entropy", "critic_loss", "mean_q", "sample_age_mean", "relabel_goal_dist")
BEFORE, AFTER = 40, 20
"""Episodes shown before and after the evaluation that closes a window."""


def event_windows(
    evals: pd.DataFrame,
    train: pd.DataFrame,
    columns: tuple[str, ...] = EVENT_COLUMNS,
    threshold: float = THRESHOLD,
    drop: float = DROP,
) -> pd.DataFrame:
    """Training diagnostics around every post-convergence evaluation, labelled drop or no drop.

    For every run, every evaluation t after the run first reaches ``threshold`` (from the second such
    evaluation on) is an event: a *drop* when its success is at least ``drop`` below the previous
    evaluation's. Around each event the per-episode train.csv values at episodes ``e_t - BEFORE ..
    e_t + AFTER`` are kept with ``lag = episode - e_t``. ``z`` standardizes each diagnostic within the run
    over its episodes from convergence on, so that runs with different scales can be pooled.
    Columns: variant, seed, eval_episode, is_drop, drop_size, lag, diagnostic, value, z.
    """
    out = []
    for (variant, seed), ev in evals.groupby(["variant", "seed"], sort=False):
        ev = ev.sort_values("episode")
        x, ep = ev["success_rate"].to_numpy(float), ev["episode"].to_numpy(int)
        post = post_convergence(x, threshold)
        if len(post) < 2:
            continue
        start = len(x) - len(post)
        tr = train[(train["variant"] == variant) & (train["seed"] == seed)].set_index("episode").sort_index()
        after_conv = tr.loc[tr.index >= ep[start]]
        for col in columns:
            vals = pd.to_numeric(tr[col], errors="coerce")
            ref = pd.to_numeric(after_conv[col], errors="coerce")
            mu, sd = ref.mean(), ref.std(ddof=1)
            for t in range(start + 1, len(x)):
                lags = np.arange(-BEFORE, AFTER + 1)
                w = vals.reindex(ep[t] + lags)
                z = (w - mu) / sd if sd and np.isfinite(sd) and sd > 0 else w * np.nan
                out.append(
                    pd.DataFrame(
                        {
                            "variant": variant,
                            "seed": int(seed),
                            "eval_episode": int(ep[t]),
                            "is_drop": bool(x[t] - x[t - 1] <= -drop + 1e-9),
                            "drop_size": float(x[t - 1] - x[t]),
                            "lag": lags,
                            "diagnostic": col,
                            "value": w.to_numpy(float),
                            "z": z.to_numpy(float),
                        }
                    )
                )
    cols = ["variant", "seed", "eval_episode", "is_drop", "drop_size", "lag", "diagnostic", "value", "z"]
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=cols)


def event_effects(windows: pd.DataFrame, interval: int, reps: int, random_state: RandomState) -> pd.DataFrame:
    """Mean of each diagnostic over the ``interval`` episodes before a drop, against windows without one.

    Per variant and diagnostic, each event contributes the mean z (and raw value) over lags
    ``-interval+1 .. 0`` (the training that produced the evaluated policy). The difference drop minus no drop
    of the mean z has a 95% interval from rliable's independent stratified bootstrap over events (events are
    pooled over seeds). Columns: variant, diagnostic, n_drop, n_no_drop, drop_value, no_drop_value,
    drop_z, no_drop_z, difference_z, ci_low, ci_high.
    """
    cols = ["variant", "diagnostic", "n_drop", "n_no_drop", "drop_value", "no_drop_value", "drop_z", "no_drop_z"]
    cols += ["difference_z", "ci_low", "ci_high"]
    if windows.empty:
        return pd.DataFrame(columns=cols)
    w = windows[(windows["lag"] > -interval) & (windows["lag"] <= 0)]
    per_event = (
        w.groupby(["variant", "diagnostic", "seed", "eval_episode", "is_drop"], sort=False)[["value", "z"]]
        .mean()
        .reset_index()
    )
    rows = []
    for variant, gv in per_event.groupby("variant", sort=False):
        wide = gv.pivot_table(index=["seed", "eval_episode", "is_drop"], columns="diagnostic", values=["value", "z"])
        diags = [d for d in dict.fromkeys(gv["diagnostic"])]
        is_drop = wide.index.get_level_values("is_drop").to_numpy(bool)
        z = wide["z"].reindex(columns=diags).to_numpy(float)
        val = wide["value"].reindex(columns=diags).to_numpy(float)
        diff, ci, n_d, n_nd = difference_of_means_nan(z[is_drop], z[~is_drop], reps, random_state)
        for j, diag in enumerate(diags):
            zd, zn = z[is_drop, j], z[~is_drop, j]
            vd, vn = val[is_drop, j], val[~is_drop, j]
            rows.append(
                {
                    "variant": variant,
                    "diagnostic": diag,
                    "n_drop": int(n_d[j]),
                    "n_no_drop": int(n_nd[j]),
                    "drop_value": float(np.nanmean(vd)) if np.isfinite(vd).any() else math.nan,
                    "no_drop_value": float(np.nanmean(vn)) if np.isfinite(vn).any() else math.nan,
                    "drop_z": float(np.nanmean(zd)) if np.isfinite(zd).any() else math.nan,
                    "no_drop_z": float(np.nanmean(zn)) if np.isfinite(zn).any() else math.nan,
                    "difference_z": float(diff[j]),
                    "ci_low": float(ci[0, j]),
                    "ci_high": float(ci[1, j]),
                }
            )
    return pd.DataFrame(rows, columns=cols)


def relabel_statistics(train: pd.DataFrame, last_fraction: float = 0.4) -> pd.DataFrame:
    """H2's relabeling figures per run over the last ``last_fraction`` of training: the mean distance
    between relabeled and original goals (m), the share of relabeled samples with reward 0 and the
    relabeled share of sampled batches. Columns: variant, seed, relabel_goal_dist, relabeled_reward0_frac,
    relabeled_frac."""
    rows = []
    cols = ["relabel_goal_dist", "relabeled_reward0_frac", "relabeled_frac"]
    for (variant, seed), g in train.groupby(["variant", "seed"], sort=False):
        last = g[g["episode"] > g["episode"].max() * (1 - last_fraction)]
        row = {"variant": variant, "seed": int(seed)}
        row.update({c: float(pd.to_numeric(last[c], errors="coerce").mean()) for c in cols})
        rows.append(row)
    return pd.DataFrame(rows, columns=["variant", "seed", *cols])
