"""This study's verdicts against the previous study's: every hypothesis comparison, screen row and paper claim of
the previous report, its verdict then and now, what each study measured, and what moved between them.

The previous study's verdict tables are committed under ``<results>/previous/``
(:attr:`study.design.Design.previous_dir`): its report's ``data/<name>.csv`` for each name of :data:`FILES`, copied
unchanged from the design's ``previous_report`` commit (``git show <commit>:report/data/<name>.csv``; docs/protocol.md
gives the commands). Reads files only: without those files nothing is compared.

An item is one headline verdict: a comparison on the primary metric of its primary segment, a screen row of the
primary segment, a claim. Each previous item is *compared* when this study has measured it, and *waiting for runs*
while a run it rests on is not in yet; an item this study adds is not listed (it has no previous verdict).
"""

from __future__ import annotations

import re

import pandas as pd

from study.analysis import comparisons as cmp
from study.analysis.judge import COMPARED, WAITING
from study.analysis.load import PREVIOUS_FILES as FILES
from study.analysis.markdown import fmt, pvalue, signed_ci
from study.analysis.tablespec import columns

COLUMNS = columns("previous_verdicts")
KIND = {"comparisons": "hypothesis", "screen": "screen", "claims": "claim"}


def _headline(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``df`` that carry a headline verdict, indexed by their item label."""
    if name == "comparisons":
        rows = df[(df["segment"] == cmp.PRIMARY_SEGMENT) & df["primary"].astype(str).eq("True")]
        labels = [f"{h}: `{v}` vs `{b}`" for h, v, b in rows[["hypothesis", "variant", "baseline"]].itertuples(False)]
    elif name == "screen":
        rows = df[df["segment"] == cmp.PRIMARY_SEGMENT]
        labels = [f"`{v}` vs `{b}`" for v, b in rows[["variant", "baseline"]].itertuples(False)]
    else:
        rows = df
        labels = [f"claim {c}" for c in rows["claim"].astype(str)]
    return rows.set_axis(labels)


def _num(x: object) -> str:
    """A claim's value in three significant digits (an episode as a whole number), 'n/a' when absent."""
    return "n/a" if pd.isna(x) else f"{float(x):.3g}"


_CLAIM_COUNT = re.compile(r"over (?P<seeds>\d+) seeds|\d+ of (?P<runs>\d+) runs")
"""How a claim's ``measured`` text states the runs it rests on (:mod:`study.analysis.claims` writes "... over
``n`` seeds ..." or "``k`` of ``n`` runs ...")."""


def _claim_count(r: pd.Series) -> str | None:
    """The runs a claim rests on as its measured text states them ('10 seeds', '9 runs'), None when it does not."""
    m = _CLAIM_COUNT.search(str(r["measured"]))
    if m is None:
        return None
    return f"{m['seeds']} seeds" if m["seeds"] else f"{m['runs']} runs"


def _runs(r: pd.Series) -> str:
    return f"{int(r['n_runs'])} vs {int(r['n_runs_baseline'])} runs"


def _measured(name: str, r: pd.Series) -> str:
    """What one study measured for an item, in a few words."""
    if name == "claims":
        value = _num(r["value"])
        if not pd.isna(r["ci_low"]) and not pd.isna(r["ci_high"]):
            value += f" [{_num(r['ci_low'])}, {_num(r['ci_high'])}]"
        return f"value {value}"
    if pd.isna(r["difference"]):
        return f"not measured ({_runs(r)})"
    return (
        f"{signed_ci(r['difference'], r['ci_low'], r['ci_high'])}, p = {pvalue(r['p_two_sided'])} "
        f"(adjusted {pvalue(r['p_adjusted'])}), {_runs(r)}"
    )


def _verdict(name: str, r: pd.Series) -> str:
    return str(r["effect"] if name == "screen" else r["verdict"])


def _moved(name: str, before: pd.Series, now: pd.Series) -> str:
    """What differs between the two studies' inputs of an item: run counts, correction, estimate, p-values."""
    if name == "claims":
        a, b = _num(before["value"]), _num(now["value"])
        n_a, n_b = _claim_count(before), _claim_count(now)
        counted = [f"{n_a} -> {n_b}"] if n_a and n_b and n_a != n_b else []
        return "; ".join(counted + ["the same value" if a == b else f"value {a} -> {b}"])
    parts = []
    if _runs(before) != _runs(now):
        parts.append(f"runs {_runs(before)} -> {_runs(now)}")
    if name == "comparisons" and str(before["correction"]) != str(now["correction"]):
        parts.append(f"correction {before['correction']} -> {now['correction']}")
    for col, label in (("difference", "difference"), ("p_adjusted", "adjusted p")):
        a, b = before[col], now[col]
        text_a = pvalue(a) if col.startswith("p") else fmt(a, 3)
        text_b = pvalue(b) if col.startswith("p") else fmt(b, 3)
        if text_a != text_b:
            parts.append(f"{label} {text_a} -> {text_b}")
    return "; ".join(parts) or "nothing measured moved"


def _waiting(name: str, now: pd.Series | None) -> bool:
    """Whether this study has yet to measure the item: not in its table (the screen lists the variants with runs),
    or a comparison with no usable run of a side (a screen row of no converged run is a verdict: not measured)."""
    if now is None:
        return True
    if name == "comparisons":
        return str(now["status"]) == cmp.NO_RUNS_YET
    return False


def verdict_changes(previous: dict[str, pd.DataFrame], current: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One row per headline item of the previous study's tables (:data:`COLUMNS`), in :data:`FILES` order and the
    previous table's row order: its verdict then and now, whether it changed, what each study measured and what
    moved. ``current`` holds this study's tables of the same names."""
    rows = []
    for name in FILES:
        if name not in previous:
            continue
        before_rows = _headline(name, previous[name])
        now_rows = _headline(name, current[name]) if name in current else pd.DataFrame()
        for item, before in before_rows.iterrows():
            now = now_rows.loc[item] if item in now_rows.index else None
            waiting = _waiting(name, now)
            verdict = "" if waiting else _verdict(name, now)
            rows.append(
                {
                    "kind": KIND[name],
                    "item": item,
                    "status": WAITING if waiting else COMPARED,
                    "previous_verdict": _verdict(name, before),
                    "verdict": verdict,
                    "changed": (not waiting) and verdict != _verdict(name, before),
                    "previous_measured": _measured(name, before),
                    "measured": "" if waiting else _measured(name, now),
                    "moved": "" if waiting else _moved(name, before, now),
                }
            )
    return pd.DataFrame(rows, columns=list(COLUMNS))


def counts(table: pd.DataFrame) -> dict[str, dict[str, int]]:
    """Per kind present: ``items``, ``compared``, ``changed`` and ``waiting`` (how many of its rows)."""
    out = {}
    for kind in dict.fromkeys(table["kind"]):
        g = table[table["kind"] == kind]
        out[kind] = {
            "items": len(g),
            "compared": int((g["status"] == COMPARED).sum()),
            "changed": int(g["changed"].sum()),
            "waiting": int((g["status"] == WAITING).sum()),
        }
    return out
