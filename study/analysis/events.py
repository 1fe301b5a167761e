"""Event-aligned diagnostics: the training that produced a drop in success, against the training before the
evaluations without one.

Events are the evaluations of each run's common window (:mod:`study.analysis.oscillation`), from the second one
on; an event is a *drop* when its success is at least ``DROP`` below the previous evaluation's. A run's events
share its history, so they are not independent: every interval here resamples whole runs (a cluster bootstrap,
:func:`study.analysis.inference.cluster_bootstrap_difference`), never pooled events.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from study import schema
from study.analysis import inference as inf
from study.analysis.oscillation import DROP, segments
from study.analysis.stats import THRESHOLD, RandomState, sub_state
from study.analysis.tablespec import columns

EVENT_COLUMNS = schema.TRAIN.role("event")
"""The event-aligned diagnostics: the ``event`` role of :mod:`study.schema` (read there at each call)."""
BEFORE, AFTER = 40, 20
"""Episodes shown before and after the evaluation that closes a window."""
WINDOW_COLUMNS = ("variant", "seed", "eval_episode", "is_drop", "drop_size", "lag", "diagnostic", "value", "z")


def event_windows(
    evals: pd.DataFrame,
    train: pd.DataFrame,
    window: tuple[int, int],
    columns: tuple[str, ...] | None = None,
    threshold: float = THRESHOLD,
    drop: float = DROP,
) -> pd.DataFrame:
    """Training diagnostics around every evaluation of the common window, labelled drop or no drop.

    Around each event at episode ``e_t`` the per-episode train.csv values at ``e_t - BEFORE .. e_t + AFTER`` are
    kept with ``lag = episode - e_t``. ``z`` is the value standardized within its run: minus the run's mean and
    divided by its standard deviation over the training episodes of the window, so that runs with different
    scales can be pooled (a z of +1 is one within-run standard deviation above the run's own window mean).
    ``columns``: the diagnostics (default: the schema's ``event`` role); one that ``train`` lacks is left out.
    Columns :data:`WINDOW_COLUMNS`.
    """
    columns = schema.train().role("event") if columns is None else columns
    columns = tuple(c for c in columns if c in train.columns)
    out = []
    for (variant, seed), ev in evals.groupby(["variant", "seed"], sort=False):
        ev = ev.sort_values("episode")
        x, ep = ev["success_rate"].to_numpy(float), ev["episode"].to_numpy(int)
        wep, _ = segments(ep, x, window, threshold)["window"]
        if len(wep) < 2:
            continue
        idx = np.flatnonzero(np.isin(ep, wep))
        tr = train[(train["variant"] == variant) & (train["seed"] == seed)].set_index("episode").sort_index()
        ref_rows = tr.loc[(tr.index > wep[0] - (ep[1] - ep[0])) & (tr.index <= wep[-1])]
        lags = np.arange(-BEFORE, AFTER + 1)
        for col in columns:
            vals = pd.to_numeric(tr[col], errors="coerce")
            ref = pd.to_numeric(ref_rows[col], errors="coerce")
            mu, sd = ref.mean(), ref.std(ddof=1)
            for t in idx[1:]:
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
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=list(WINDOW_COLUMNS))


EFFECT_COLUMNS = columns("event_aligned")


def event_effects(windows: pd.DataFrame, interval: int, reps: int, random_state: RandomState) -> pd.DataFrame:
    """Mean of each diagnostic over the ``interval`` episodes before a drop, against evaluations without one.

    Per variant and diagnostic, each event contributes the mean z (and raw value) over lags ``-interval+1 .. 0``
    (the training that produced the evaluated policy). ``difference_z`` = mean z before drops minus mean z before
    the other evaluations (events pooled); its 95% interval resamples runs (cluster bootstrap); ``defined`` is
    the share of resamples with both kinds of event. Columns :data:`EFFECT_COLUMNS`.
    """
    if windows.empty:
        return pd.DataFrame(columns=list(EFFECT_COLUMNS))
    w = windows[(windows["lag"] > -interval) & (windows["lag"] <= 0)]
    per_event = (
        w.groupby(["variant", "diagnostic", "seed", "eval_episode", "is_drop"], sort=False)[["value", "z"]]
        .mean()
        .reset_index()
    )
    rows = []
    for (variant, diag), g in per_event.groupby(["variant", "diagnostic"], sort=False):
        d = g["is_drop"].to_numpy(bool)
        res = inf.cluster_bootstrap_difference(
            g["z"].to_numpy(float), d, g["seed"].to_numpy(), reps, sub_state(random_state, variant, diag)
        )
        zd, zn = g.loc[d, "z"], g.loc[~d, "z"]
        vd, vn = g.loc[d, "value"], g.loc[~d, "value"]
        rows.append(
            {
                "variant": variant,
                "diagnostic": diag,
                "n_runs": int(g["seed"].nunique()),
                "n_drop": int(d.sum()),
                "n_no_drop": int((~d).sum()),
                "drop_value": float(vd.mean()) if vd.notna().any() else math.nan,
                "no_drop_value": float(vn.mean()) if vn.notna().any() else math.nan,
                "drop_z": float(zd.mean()) if zd.notna().any() else math.nan,
                "no_drop_z": float(zn.mean()) if zn.notna().any() else math.nan,
                "difference_z": res.difference,
                "ci_low": res.ci_low,
                "ci_high": res.ci_high,
                "defined": res.defined,
            }
        )
    return pd.DataFrame(rows, columns=list(EFFECT_COLUMNS))


CURVE_COLUMNS = ("variant", "diagnostic", "is_drop", "lag", "mean", "ci_low", "ci_high", "n_events", "n_runs")


def event_curves(windows: pd.DataFrame, reps: int, random_state: RandomState) -> pd.DataFrame:
    """Mean z of each diagnostic at every lag, before drops and before the other evaluations, with 95% intervals
    that resample runs (the bands of the event-aligned figure). Columns :data:`CURVE_COLUMNS`."""
    if windows.empty:
        return pd.DataFrame(columns=list(CURVE_COLUMNS))
    rows = []
    for variant, gv in windows.groupby("variant", sort=False):
        seeds = np.array(sorted(gv["seed"].unique()))
        weights = inf.cluster_weights(len(seeds), reps, sub_state(random_state, variant)).astype(float)
        for (diag, is_drop), g in gv.groupby(["diagnostic", "is_drop"], sort=False):
            ok = g[np.isfinite(g["z"].to_numpy(float))]
            lags = np.sort(windows["lag"].unique())
            sums = (
                ok.pivot_table(index="seed", columns="lag", values="z", aggfunc="sum")
                .reindex(seeds)
                .reindex(columns=lags)
            )
            counts = (
                ok.pivot_table(index="seed", columns="lag", values="z", aggfunc="count")
                .reindex(seeds)
                .reindex(columns=lags)
            )
            s, n = sums.fillna(0).to_numpy(float), counts.fillna(0).to_numpy(float)
            point, lo, hi = inf.cluster_bootstrap_means(s, n, weights)
            for i, lag in enumerate(lags):
                rows.append(
                    {
                        "variant": variant,
                        "diagnostic": diag,
                        "is_drop": bool(is_drop),
                        "lag": int(lag),
                        "mean": float(point[i]),
                        "ci_low": float(lo[i]),
                        "ci_high": float(hi[i]),
                        "n_events": int(n[:, i].sum()),
                        "n_runs": int((n[:, i] > 0).sum()),
                    }
                )
    return pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
