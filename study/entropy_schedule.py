"""Behaviour entropy schedules: the median per-episode behaviour entropy of a variant's committed runs, as a CSV.

A collection arm (config key ``behaviour_entropy_schedule``) scales its behaviour so that the behaviour's entropy
(train.csv's ``behaviour_entropy``: the log-density of the episode's own draws) follows such a schedule. The
schedule is a CSV with the columns ``episode,entropy``: one row per training episode ``1..E``, ``entropy`` the
median over the variant's run folders of train.csv's ``behaviour_entropy`` at that episode (nats; seeds whose value
is missing at an episode are left out of its median). The schedule is in the unit the arm is scaled by: the policy
entropy on replay batches (train.csv's ``entropy``) is another quantity, of other states and goals. A run of
another length reads it by the fraction of the run (:func:`agents.behaviour.schedule_value`).

Write one from the committed runs with::

    python -m study.entropy_schedule --variant fixed_alpha --out ablations/schedules/entropy_fixed_alpha.csv
    python -m study.entropy_schedule --variant core --out ablations/schedules/entropy_core.csv
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from study import design
from study.errors import ConfigError
from study.runs import atomic_write_bytes, csv_bytes

COLUMNS = ("episode", "entropy")
SOURCE_COLUMN = "behaviour_entropy"
"""The train.csv column a schedule is the median of."""


def median_entropy(run_dirs: list[Path], column: str = SOURCE_COLUMN) -> pd.DataFrame:
    """The ``episode,entropy`` schedule of the run folders ``run_dirs``: per episode the median of train.csv's
    ``column`` over the runs (``(E, 2)``, E the longest run's episodes). Raises :class:`ConfigError` when a
    folder has no train.csv or lacks the column, or an episode has no value in any run."""
    if not run_dirs:
        raise ConfigError("no run folders to take the entropy schedule from")
    series = {}
    for d in run_dirs:
        f = Path(d) / "train.csv"
        if not f.is_file():
            raise ConfigError(f"{design.rel_path(f)} is missing: train that run first or leave its folder out")
        df = pd.read_csv(f)
        if column not in df.columns:
            raise ConfigError(
                f"{design.rel_path(f)} has no column {column!r} (a run of an earlier training-code version?): "
                "take the schedule from runs that log it"
            )
        series[str(d)] = df.set_index("episode")[column]
    wide = pd.DataFrame(series).sort_index()
    med = wide.median(axis=1, skipna=True)
    if med.isna().any():
        missing = med.index[med.isna()].tolist()
        raise ConfigError(f"episodes {missing[:10]} have no entropy in any of the runs: no schedule there")
    if not np.array_equal(med.index.to_numpy(), np.arange(1, len(med) + 1)):
        raise ConfigError("the runs' train.csv episodes are not 1, 2, 3, ...")
    return pd.DataFrame({"episode": med.index.astype(int), "entropy": med.to_numpy(float)})


def read_schedule(path: Path) -> np.ndarray:
    """The ``entropy`` column ``(E,)`` of a schedule CSV, checked: columns ``episode,entropy``, episodes 1..E,
    finite entropies. Raises :class:`ConfigError` naming the file and the problem."""
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"behaviour entropy schedule {design.rel_path(path)} cannot be read ({e})") from None
    if tuple(df.columns) != COLUMNS:
        raise ConfigError(
            f"behaviour entropy schedule {design.rel_path(path)} has columns {list(df.columns)}, expected "
            f"{list(COLUMNS)}: write it with `python -m study.entropy_schedule`"
        )
    values = df["entropy"].to_numpy(float)
    if len(df) == 0 or not np.array_equal(df["episode"].to_numpy(), np.arange(1, len(df) + 1)):
        raise ConfigError(f"behaviour entropy schedule {design.rel_path(path)}: episodes must be 1, 2, ..., E")
    if not np.isfinite(values).all():
        raise ConfigError(f"behaviour entropy schedule {design.rel_path(path)} has non-finite entropies")
    return values


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m study.entropy_schedule",
        description="Write a behaviour entropy schedule (columns episode,entropy): per training episode, the median "
        "of train.csv's behaviour entropy over a variant's run folders (results/runs/<variant>/seed-*). A collection "
        "arm names the file in its variant TOML (behaviour_entropy_schedule) and follows it by the fraction of "
        "its run.",
    )
    p.add_argument("--variant", required=True, help="the variant whose runs give the schedule (e.g. fixed_alpha)")
    p.add_argument("--results", type=Path, default=design.REPO_ROOT / "results", help="results root (default: results)")
    p.add_argument("--column", default=SOURCE_COLUMN, help=f"the train.csv column (default: {SOURCE_COLUMN})")
    p.add_argument("--out", type=Path, required=True, help="the CSV to write (e.g. ablations/schedules/X.csv)")
    args = p.parse_args(argv)
    runs = sorted((args.results / "runs" / args.variant).glob("seed-*"))
    try:
        df = median_entropy(runs, args.column)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    atomic_write_bytes(args.out, csv_bytes(df.to_dict("records"), COLUMNS))
    print(f"wrote {args.out}: {len(df)} episodes, the median {args.column} over {len(runs)} runs of {args.variant}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
