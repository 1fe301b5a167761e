"""The benchmark scripts run end to end at tiny sizes and print their tables (nothing here is timed)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pytest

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


def test_trained_state_and_sb3_rows_and_the_kept_output(tmp_path):
    r = {
        "trained_update": bench.bench_trained_update(reps=1, n_seeds=2, episodes=2, n=2),
        "env": bench.bench_env_step(reps=1, n=20),
        "update": {"ours_s": 1e-3, "floor_s": 5e-4, "ratio": 2.0, "updates_per_s": 1e3, "train_step_s": 2e-3},
        "ours": bench.run_ours(2, 42, interval=1),
        "sb3": bench.run_sb3(2, 42, interval=1),
    }
    tu = r["trained_update"]
    assert tu["n_seeds"] == 2 and tu["lockstep_per_seed_s"] > 0 and tu["alone_s"] > 0 and tu["unflushed_s"] > 0
    assert tu["subnormal_flushed_run"] == 0  # a flushed run holds no subnormal floats
    assert r["sb3"]["n_evals"] == 3 and 0 <= r["sb3"]["success"] <= 1
    text = bench.table(r, argparse.Namespace(episodes=2, seed=42))
    assert "in lockstep, 2 seeds, per seed" in text and "vs SB3" in text
    assert f"study: {len(bench.design.FULL.runs())} runs on 2 jobs" in text
    bench.write_output(tmp_path / "out", r, text, ["--episodes", "2"])
    kept = (tmp_path / "out" / "table.md").read_text()
    assert kept.startswith("# The benchmark table, ") and text in kept and "`bench/bench.py --episodes 2`" in kept


def test_profiles_find_the_physics_and_the_update_operators():
    update = profiles.profile_update(2, n=2)
    matmul = next(line for line in update.splitlines() if line.startswith("| matrix products"))
    assert float(matmul.split("|")[2].split()[0]) > 0  # the profiler's bmm/baddbmm events were matched
    step = profiles.profile_env_step(n=100)
    rows = {r[1].split()[0]: r for r in (line.split("|") for line in step.splitlines() if line.startswith("| "))}
    seconds = {k: float(rows[k][2]) for k in ("mj_step", "mj_kinematics", "the")}  # "the rest"
    assert seconds["mj_kinematics"] > 0  # the builtins were found by name in cProfile's table
    assert seconds["mj_step"] == max(seconds.values())  # 20 substeps of physics outweigh the rest of a step


def test_group_size_rows_and_the_quick_mode(capsys):
    r = {"group_sizes": bench.bench_group_sizes(reps=1, sizes=(2, 3), n=1)}
    assert set(r["group_sizes"]["sizes"]) == {"2", "3"} and r["group_sizes"]["floor_s"] > 0
    assert all(row["per_seed_s"] > 0 and row["ratio"] > 0 for row in r["group_sizes"]["sizes"].values())
    text = bench.table(r, argparse.Namespace(episodes=60, seed=42))
    assert "group of 2 seeds (side by side), per seed" in text and "group of 3 seeds" in text
    with pytest.raises(SystemExit):
        bench.main(["--only", "env,bogus"])
    assert "unknown row(s) bogus" in capsys.readouterr().err
    bench.main(["--only", "env", "--reps", "1"])  # one row measured, the others skipped
    out = capsys.readouterr().out
    assert "env step (FastFetch) vs mj_step x20" in out and "SAC update" not in out and "evaluation" not in out


def test_a_benchmark_group_has_as_many_distinct_seeds_as_it_is_asked_for():
    for n in (3, 5, 15, 25):
        seeds = bench.group_seeds(n)
        assert len(seeds) == len(set(seeds)) == n  # the design holds fewer seeds than the study's group size
        assert seeds[: min(n, 5)] == list(bench.design.FULL.seeds[: min(n, 5)])
