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

A temperature schedule (config key ``alpha_schedule``: the temperature replayed, not learned) is the same median of
train.csv's ``alpha`` column, written with the columns ``episode,alpha``::

    python -m study.entropy_schedule --variant core --column alpha --out ablations/schedules/alpha_core.csv

TD3's exploration noise is matched to a schedule's level by its pre-clip Gaussian entropy
(:func:`agents.td3.exploration_entropy`, exact: ``4 * (0.5 * log(2 pi e) + log std)`` on FetchReach's 4-D
``[-1, 1]`` actions) against the mean of the schedule over a window of episodes (:func:`exploration_std_for`)::

    python -m study.entropy_schedule --exploration-std ablations/schedules/entropy_fixed_alpha.csv --window 300 500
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
VALUE_NAMES = {"alpha": "alpha"}
"""A schedule of one of these train.csv columns names its value column so (``episode,alpha``); any other column's
schedule is an entropy schedule (``episode,entropy``)."""
ACT_DIM = 4
"""FetchReach's action dimensions (dx, dy, dz, gripper), each in [-1, 1]: the half-range is 1."""


def value_name(column: str) -> str:
    """The value column of the schedule of train.csv's ``column``: ``alpha`` for the temperature, else ``entropy``."""
    return VALUE_NAMES.get(column, "entropy")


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


def read_schedule(path: Path, value: str = "entropy") -> np.ndarray:
    """The ``value`` column ``(E,)`` of a schedule CSV (``entropy``, or ``alpha`` for a temperature schedule),
    checked: columns ``episode,<value>``, episodes 1..E, finite values (and positive ones for ``alpha``). Raises
    :class:`ConfigError` naming the file and the problem."""
    path = Path(path)
    kind = "behaviour entropy schedule" if value == "entropy" else f"{value} schedule"
    columns = ("episode", value)
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"{kind} {design.rel_path(path)} cannot be read ({e})") from None
    if tuple(df.columns) != columns:
        raise ConfigError(
            f"{kind} {design.rel_path(path)} has columns {list(df.columns)}, expected "
            f"{list(columns)}: write it with `python -m study.entropy_schedule`"
        )
    values = df[value].to_numpy(float)
    if len(df) == 0 or not np.array_equal(df["episode"].to_numpy(), np.arange(1, len(df) + 1)):
        raise ConfigError(f"{kind} {design.rel_path(path)}: episodes must be 1, 2, ..., E")
    if not np.isfinite(values).all():
        raise ConfigError(f"{kind} {design.rel_path(path)} has non-finite values")
    if value == "alpha" and not (values > 0).all():
        raise ConfigError(f"{kind} {design.rel_path(path)} has temperatures <= 0")
    return values


def window_mean(path: Path, first: int, last: int) -> float:
    """The mean of an entropy schedule's values over its episodes ``first..last`` (inclusive, its own episodes)."""
    values = read_schedule(path)
    if not 1 <= first <= last <= len(values):
        raise ConfigError(f"window {first}-{last} is outside the schedule's episodes 1-{len(values)}")
    return float(values[first - 1 : last].mean())


def exploration_std_for(path: Path, first: int, last: int) -> tuple[float, float]:
    """``(entropy, std)``: the mean of the entropy schedule ``path`` over episodes ``first..last``
    (:func:`window_mean`, nats) and the TD3 exploration std whose pre-clip Gaussian has that entropy on
    FetchReach's actions (:func:`agents.td3.exploration_std_from_entropy`, :data:`ACT_DIM` dimensions, half-range
    1). The schedule's entropy is SAC's ``behaviour_entropy`` (the log-density of the squashed draws); the std's is
    the pre-clip Gaussian's, exact (both nats of an action-space density over the four dimensions)."""
    from agents.td3 import exploration_std_from_entropy

    entropy = window_mean(path, first, last)
    return entropy, exploration_std_from_entropy(entropy, ACT_DIM)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m study.entropy_schedule",
        description="Write a behaviour entropy schedule (columns episode,entropy): per training episode, the median "
        "of train.csv's behaviour entropy over a variant's run folders (results/runs/<variant>/seed-*). A collection "
        "arm names the file in its variant TOML (behaviour_entropy_schedule) and follows it by the fraction of "
        "its run.",
    )
    p.add_argument("--variant", help="the variant whose runs give the schedule (e.g. fixed_alpha)")
    p.add_argument("--results", type=Path, default=design.REPO_ROOT / "results", help="results root (default: results)")
    p.add_argument(
        "--column",
        default=SOURCE_COLUMN,
        help=f"the train.csv column (default: {SOURCE_COLUMN}; alpha writes a temperature schedule, episode,alpha)",
    )
    p.add_argument("--out", type=Path, help="the CSV to write (e.g. ablations/schedules/X.csv)")
    p.add_argument(
        "--exploration-std",
        type=Path,
        metavar="SCHEDULE",
        help="instead of writing: print the TD3 exploration std whose pre-clip Gaussian entropy is SCHEDULE's mean "
        "over --window",
    )
    p.add_argument("--window", type=int, nargs=2, default=(300, 500), metavar=("FIRST", "LAST"))
    args = p.parse_args(argv)
    try:
        if args.exploration_std is not None:
            first, last = args.window
            entropy, std = exploration_std_for(args.exploration_std, first, last)
            print(
                f"{design.rel_path(args.exploration_std)} episodes {first}-{last}: mean {entropy:.4f} nats -> "
                f"exploration std {std:.4f} (pre-clip Gaussian, {ACT_DIM} dimensions, half-range 1)"
            )
            return 0
        if not args.variant or args.out is None:
            p.error("--variant and --out are required (or --exploration-std SCHEDULE)")
        runs = sorted((args.results / "runs" / args.variant).glob("seed-*"))
        df = median_entropy(runs, args.column)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    name = value_name(args.column)
    records = df.rename(columns={"entropy": name}).to_dict("records")
    atomic_write_bytes(args.out, csv_bytes(records, ("episode", name)))
    print(f"wrote {args.out}: {len(df)} episodes, the median {args.column} over {len(runs)} runs of {args.variant}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
