"""What the training-code version changes: the previous version's runs retrained over their first episodes and
compared value by value, as ``python -m study.prefix`` measures it (one CSV per check under
``<results>/version/``, :attr:`study.design.Design.version_dir`).

The checks (:data:`CHECKS`, each file named after its key), all on seed 42 of every variant of the previous
version:

- ``previous_code``: the previous version's own code (a worktree at the design's ``previous_report`` commit, with
  this ``study/prefix.py`` copied in) retraining the committed runs' first episodes on this machine. A difference
  here is the CPU's, not the code's: the committed runs were trained on another machine.
- ``pin_off``: this code with the numerics pin off (``STUDY_PIN_NUMERICS=0``) against the previous code's prefix
  of ``previous_code``, retrained on the same machine and kept with ``--keep`` (``--results`` names it). Equal
  means the new instruments and arms change nothing the previous version computed.
- ``pin_on_here``: this code as the study trains it (pin on) against that same kept prefix, stopped at the first
  difference (``--first``): the first row and column the pinned numerics themselves change, the CPU held fixed.
- ``pin_on``: this code, pin on, against the committed runs, to the first difference: where a committed run of
  the previous version and a run of this one first part (the pin's change and the CPU's together).

Reads files only; a check whose file is missing is reported as not measured.
"""

from __future__ import annotations

import pandas as pd

from study.analysis.load import VERSION_CHECKS as CHECKS


def _cell(rows: pd.DataFrame) -> str:
    """One check of one variant in words: equal over the rows compared, or the first difference."""
    if rows.empty:
        return "not measured"
    parts = []
    for _, r in rows.iterrows():
        name = r["file"].removesuffix(".csv")
        if str(r["equal"]) == "True":
            n = int(r["rows_compared"])
            parts.append(f"{name}: equal ({n} row{'s' if n != 1 else ''})")
        else:
            where = f"episode {r['first_episode']} `{r['first_column']}`"
            parts.append(f"{name}: {where} ({r['committed']} vs {r['retrained']})")
    return "; ".join(parts)


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """One row per variant: ``variant`` and one text cell per check of :data:`CHECKS` (its files' outcomes)."""
    out = []
    for v in sorted(set(table["variant"])):
        row = {"variant": v}
        for check in CHECKS:
            row[check] = _cell(table[(table["variant"] == v) & (table["check"] == check)])
        out.append(row)
    return pd.DataFrame(out, columns=["variant", *CHECKS])


def counts(table: pd.DataFrame) -> dict[str, dict[str, object]]:
    """Per check present: ``variants`` (how many), ``equal`` (how many have every file equal), ``cpus``,
    ``pinned`` and ``versions`` (the distinct values of the columns cpu, pinned and code_version, sorted)."""
    out: dict[str, dict[str, object]] = {}
    for check in CHECKS:
        g = table[table["check"] == check]
        if g.empty:
            continue
        eq = g.groupby("variant")["equal"].agg(lambda s: bool((s.astype(str) == "True").all()))
        out[check] = {
            "variants": int(len(eq)),
            "equal": int(eq.sum()),
            "cpus": sorted(set(g["cpu"].astype(str))),
            "pinned": sorted(set(g["pinned"].astype(str))),
            "versions": sorted(set(g["code_version"].astype(str))),
        }
    return out
