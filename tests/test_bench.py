"""The benchmark scripts run end to end at tiny sizes and print their tables (nothing here is timed)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import profiles  # noqa: E402

import bench  # noqa: E402


def test_bench_rows_give_finite_ratios_and_a_table():
    r = {
        "env": bench.bench_env_step(reps=1, n=20),
        "lockstep": bench.bench_lockstep(reps=1, n_seeds=2, n=2),
    }
    for row in ("ratio", "stock_ratio"):
        assert math.isfinite(r["env"][row]) and r["env"][row] > 0
    assert r["lockstep"]["n_seeds"] == 2 and r["lockstep"]["per_seed_s"] > 0
    text = bench.table(r, argparse.Namespace(episodes=60, seed=42))
    assert "env step (FastFetch) vs mj_step x20" in text
    assert "in lockstep, 2 seeds" in text


def test_profiles_account_for_the_whole_time():
    update = profiles.profile_update(2, n=2)
    assert "matrix products" in update and "total under the profiler" in update
    step = profiles.profile_env_step(n=100)
    rows = [line.split("|") for line in step.splitlines() if line.startswith("| ")][1:]  # after the header
    parts = [r for r in rows if not r[1].strip().startswith("total")]
    assert [r[1].split()[0] for r in parts] == ["mj_step", "mj_forward", "the"]  # physics, callback, the rest
    shares = [int(r[3].strip().rstrip("%")) for r in parts]
    assert 97 <= sum(shares) <= 103  # the parts add up to the profiled total (each share rounded)
