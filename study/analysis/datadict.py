"""The data dictionary of ``report/data/``: every CSV, every column, its unit and how it is computed.

:func:`write_readme` refuses to write a CSV column that is not documented here, so the dictionary cannot
fall behind the files.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from study.analysis.markdown import md_table
from study.analysis.tablespec import OUTPUT_TABLES

FILES = {f"{name}.csv": entry for name, entry in OUTPUT_TABLES.items()}
"""The registry of :mod:`study.analysis.tablespec` by file name."""


def check_documented(name: str, df: pd.DataFrame) -> None:
    """Raise if ``name`` or one of its columns is not in the dictionary."""
    if name not in FILES:
        raise KeyError(f"{name} is not in the data dictionary (study/analysis/datadict.py)")
    missing = [c for c in df.columns if c not in FILES[name][1]]
    if missing:
        raise KeyError(f"{name}: columns {missing} are not in the data dictionary (study/analysis/datadict.py)")


def write_readme(path: Path, written: list[str]) -> None:
    """``report/data/README.md`` for the CSVs in ``written`` (in that order)."""
    lines = [
        "# Data dictionary",
        "",
        "Every file here is rebuilt from `results/` (the run folders `runs/**`, `study_log.csv`, `bench_floor.json` "
        "and the stages' `fresh_goals.csv`, `rollouts/`, `reachability.csv`) by `python -m study report` (code: "
        "`study/analysis/`).",
        "Empty cells are missing values (not computable: e.g. an interval from fewer than two runs).",
        "Success rates are fractions in [0, 1]; 'points' in the text are percentage points.",
        "",
    ]
    for name in written:
        desc, cols = FILES[name]
        lines += [f"## `{name}`", "", desc, ""]
        lines.append(md_table(["column", "unit", "meaning"], [[f"`{c}`", u, m] for c, (u, m) in cols.items()]))
    path.write_text("\n".join(lines))
