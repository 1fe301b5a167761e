"""Evaluation noise, as far as the data measure it: the 100 fixed test goals of a run against fresh goals.

With fixed test goals, a deterministic policy and a deterministic simulator an evaluation has no repeat noise
(``play`` reproduces a run's last evaluation exactly). What the fixed goals can get wrong is the policy's
success over the whole goal distribution: 100 goals are one sample of it, and a success rate on them has a
binomial standard error ``sqrt(p(1-p)/100)`` as an estimate of it. The fresh-goal stage (``study.stages``)
evaluates every final actor on ``FRESH_FACTOR x 100`` goals it never saw; the gap between the two success rates
is what the fixed sample gets wrong, and it should be about that standard error if the fixed goals are a
typical sample.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from statsmodels.stats.proportion import test_proportions_2indep

from study.analysis.inference import ALPHA
from study.analysis.tablespec import columns

GAP_COLUMNS = columns("fresh_goals")


def fresh_goal_gaps(fresh: pd.DataFrame, evals: pd.DataFrame) -> pd.DataFrame:
    """Per run: its last evaluation on the fixed goals against its final actor on fresh goals.

    ``fresh``: rows of ``fresh_goals.csv`` for the current runs; ``evals``: the tidy evaluations. ``gap`` = fixed -
    fresh success; ``binomial_se`` = sqrt(p(1-p)/n_fixed) at the fresh rate p (the standard error of a fixed-set
    success rate as an estimate of the success over the goal distribution); ``gap_se`` adds the fresh estimate's
    own sqrt(p(1-p)/n_fresh); ``p_value``: statsmodels ``test_proportions_2indep`` (Agresti-Caffo) of equal
    success on the two goal sets. Columns :data:`GAP_COLUMNS`.
    """
    if fresh.empty or evals.empty:
        return pd.DataFrame(columns=list(GAP_COLUMNS))
    last = evals.sort_values("episode").groupby(["variant", "seed"], sort=False).tail(1)
    last = last[["variant", "seed", "success_rate", "eval_episodes"]]
    df = fresh.merge(last, on=["variant", "seed"], how="inner")
    rows = []
    for _, r in df.iterrows():
        nf, pf = int(r["eval_episodes"]), float(r["success_rate"])
        nr, pr = int(r["fresh_episodes"]), float(r["fresh_success_rate"])
        kf, kr = round(pf * nf), int(r["fresh_successes"])
        with np.errstate(divide="ignore", invalid="ignore"):  # its odds ratio is undefined at a rate of 1
            res = test_proportions_2indep(kf, nf, kr, nr, method="agresti-caffo", compare="diff")
        rows.append(
            {
                "variant": r["variant"],
                "seed": int(r["seed"]),
                "fixed_episodes": nf,
                "fixed_success_rate": pf,
                "fresh_episodes": nr,
                "fresh_success_rate": pr,
                "gap": pf - pr,
                "binomial_se": math.sqrt(pr * (1 - pr) / nf),
                "gap_se": math.sqrt(pr * (1 - pr) / nf + pr * (1 - pr) / nr),
                "p_value": float(res.pvalue),
            }
        )
    order = {v: i for i, v in enumerate(dict.fromkeys(evals["variant"]))}
    out = pd.DataFrame(rows, columns=list(GAP_COLUMNS))
    return out.sort_values(["variant", "seed"], key=lambda s: s.map(order) if s.name == "variant" else s).reset_index(
        drop=True
    )


SUMMARY_COLUMNS = columns("fresh_goals_summary")


def fresh_goal_summary(gaps: pd.DataFrame) -> pd.DataFrame:
    """Per variant and over all runs ('all'): the mean and root-mean-square gap, the root-mean-square binomial
    standard error of the fixed set, the largest gap and how many runs differ beyond it (p < 0.05).
    Columns :data:`SUMMARY_COLUMNS`."""
    rows = []
    groups = [(v, g) for v, g in gaps.groupby("variant", sort=False)] + ([("all", gaps)] if len(gaps) else [])
    for v, g in groups:
        gap = g["gap"].to_numpy(float)
        rows.append(
            {
                "variant": v,
                "n_runs": len(g),
                "mean_gap": float(gap.mean()),
                "rms_gap": float(np.sqrt(np.mean(gap**2))),
                "rms_binomial_se": float(np.sqrt(np.mean(g["binomial_se"].to_numpy(float) ** 2))),
                "max_abs_gap": float(np.abs(gap).max()),
                "n_beyond": int((g["p_value"].to_numpy(float) < ALPHA).sum()),
            }
        )
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
