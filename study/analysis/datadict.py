"""The data dictionary of ``report/data/``: every CSV, every column, its unit and how it is computed, from the
registry of output tables (:mod:`study.analysis.tablespec`).

:func:`check_documented` refuses a CSV column that is not in the registry, so the dictionary cannot fall behind
the files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from study import schema
from study.analysis import views
from study.analysis.abstract import SOURCES
from study.analysis.tablespec import FROM_RUN_FILES, OUTPUT_TABLES, run_columns

FILES = {f"{name}.csv": entry for name, entry in OUTPUT_TABLES.items()}
"""The registry of :mod:`study.analysis.tablespec` by file name."""


def file_columns(table: str) -> dict[str, tuple[str, str]]:
    """The documented columns of output table ``table`` (its name, or its CSV's): its registry entry, with the
    run-file columns of :data:`~study.analysis.tablespec.FROM_RUN_FILES` as the schema registers them now (a column
    registered later is documented too)."""
    table = table.removesuffix(".csv")
    cols = OUTPUT_TABLES[table][1]
    if table not in FROM_RUN_FILES:
        return cols
    file, role = FROM_RUN_FILES[table]
    registry = schema.run_file(file)
    fresh = run_columns(registry, registry.names if role is None else registry.role(role))
    keys = list(cols)
    first = next((i for i, k in enumerate(keys) if k in registry), len(keys))
    rest = {k: v for k, v in cols.items() if k not in registry and keys.index(k) >= first}
    return {**{k: cols[k] for k in keys[:first]}, **fresh, **rest}


def check_documented(name: str, df: pd.DataFrame) -> None:
    """Raise if ``name`` (a CSV file name) or one of its columns is not in the registry of output tables."""
    table = name.removesuffix(".csv")
    if table not in OUTPUT_TABLES:
        raise KeyError(f"{name} is not in the data dictionary: add {table!r} to study/analysis/tablespec.py")
    documented = file_columns(table)
    missing = [c for c in df.columns if c not in documented]
    if missing:
        raise KeyError(f"{name}: columns {missing} are not in the data dictionary (study/analysis/tablespec.py)")


def write_readme(path: Path, written: list[str], held: Mapping[str, Sequence[str]] | None = None) -> None:
    """``report/data/README.md`` for the CSVs in ``written`` (in that order). ``held``: file name -> the columns
    that file was written with (a run-file column no run has yet is not in it); a file without an entry is
    documented with every registered column."""
    lines = [
        "# Data dictionary",
        "",
        "Where each number of the abstract and of the README's table lives:",
        "",
        views.render_rows(["number", "file", "row, column"], [[k, f"`{f}`", w] for k, (f, w) in SOURCES.items()]),
        "",
        "Every file here is rebuilt from `results/` (the run folders `runs/**`, `study_log.csv`, `bench_floor.json`, "
        "the version checks `version/*.csv`, the previous study's verdict tables `previous/*.csv` and the stages' "
        "`fresh_goals.csv`, `rollouts/`, `reachability.csv`) by `python -m study report` (code: `study/analysis/`).",
        "Empty cells are missing values (not computable: e.g. an interval from fewer than two runs).",
        "Success rates are fractions in [0, 1]; 'points' in the text are percentage points.",
        "",
    ]
    for name in written:
        desc, cols = OUTPUT_TABLES[name.removesuffix(".csv")][0], file_columns(name.removesuffix(".csv"))
        if held is not None and name in held:  # the columns the file holds
            cols = {c: v for c, v in cols.items() if c in set(held[name])}
        lines += [f"## `{name}`", "", desc, ""]
        rows = pd.DataFrame([{"column": c, "unit": u, "meaning": m} for c, (u, m) in cols.items()])
        lines.append(views.table(rows, "data_dictionary"))
    path.write_text("\n".join(lines))
