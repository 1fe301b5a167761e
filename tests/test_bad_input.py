"""Bad input and runs that go wrong: each gets a message naming the problem and the fix, and a non-zero exit.

Config mistakes go through the real CLI in a subprocess (they are caught before torch is imported, so each
takes a fraction of a second); write failures and divergence run the CLI in-process with a fault injected.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from agents import DIAGNOSTICS, SAC, SACConfig
from study import cli, design, guard, schedule
from study.runs import RunBusyError

TINY = [
    "--seed",
    "3",
    "--episodes",
    "4",
    "--set",
    "max_episode_steps=10",
    "--set",
    "eval_episodes=2",
    "--set",
    "eval_interval=2",
    "--set",
    "updates_per_episode=3",
    "--set",
    "batch_size=16",
    "--set",
    "hidden_sizes=[16,16]",
    "--set",
    "checkpoint_every=0",
]


@pytest.fixture(autouse=True)
def cache_root(tmp_path, monkeypatch):
    monkeypatch.setattr(design, "CACHE_ROOT", tmp_path / "cache")
    monkeypatch.setenv("STUDY_CACHE", str(tmp_path / "cache"))


def study_cli(*args: str, cwd: Path = design.REPO_ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "study", *args], cwd=cwd, capture_output=True, text=True, timeout=120)


# (what was tried, CLI arguments, exit code, fragments the message must contain)
BAD_INPUTS = [
    ("unknown variant", ["train", "--variant", "cor"], 2, ["unknown variant 'cor'", "Known variants: core"]),
    (
        "misspelled variant",
        ["train", "--variant", "pre"],
        2,
        ["error: unknown variant 'pre' (did you mean 'per'?): no file", "Known variants: core"],
    ),
    (
        "seed given as a config key",
        ["train", "--set", "seed=5"],
        2,
        ["error: command-line override: 'seed' cannot be set as a config key: a run's seed comes from --seed"],
    ),
    (
        "variant given as a config key",
        ["train", "--set", "variant=per"],
        2,
        ["error: command-line override: 'variant' cannot be set as a config key: the variant comes from --variant"],
    ),
    (
        "misspelled key",
        ["train", "--set", "episdoes=30"],
        2,
        ["unknown key 'episdoes'", "did you mean 'episodes'?"],
    ),
    ("bad type", ["train", "--set", "batch_size=abc"], 2, ["'batch_size' must be an integer, got 'abc'"]),
    ("bad type (bool)", ["train", "--set", "learn_alpha=1"], 2, ["'learn_alpha' must be true or false"]),
    ("value out of range", ["train", "--set", "gamma=1.5"], 2, ["'gamma' must be a number in [0, 1]"]),
    ("seed not an integer", ["train", "--seed", "1.5"], 2, ["seed must be an integer, got '1.5'"]),
    ("negative seed", ["train", "--seed", "-3"], 2, ["seed must be a non-negative integer"]),
    (
        "episodes below one evaluation interval",
        ["train", "--episodes", "5"],
        2,
        ["(5) is below one evaluation interval (20)", "Use episodes >= 20 or lower eval_interval"],
    ),
    ("episodes zero", ["train", "--episodes", "0"], 2, ["expected a positive integer, got 0"]),
    ("override without '='", ["train", "--set", "episodes"], 2, ["must look like key=value"]),
    (
        "key of another variant",
        ["train", "--set", "per_alpha=0.5"],
        2,
        ["'per_alpha' only applies to a prioritized buffer", "set prioritized = true"],
    ),
    (
        "reservoir with prioritized replay",
        ["train", "--variant", "reservoir", "--set", "prioritized=true"],
        2,
        ["'buffer_policy' = \"reservoir\" and 'prioritized' = true cannot be combined", "prioritized = false"],
    ),
    (
        "sampling-time final with prioritized replay",
        ["train", "--variant", "final_k1", "--set", "prioritized=true"],
        2,
        ["key 'prioritized' = true is not supported with her_sampling = true", "Set prioritized = false"],
    ),
    (
        "misspelled study design",
        ["study", "--design", "ful"],
        2,
        [
            "error: argument --design: unknown study design 'ful' (did you mean 'full'?); choose one of full, pilot, "
            "pilot_v4, smoke"
        ],
    ),
    (
        "misspelled variant of an ablation",
        ["ablation", "pre", "--design", "smoke"],
        2,
        [
            "error: unknown variant 'pre' (did you mean 'per'?); the variants of the smoke design: "
            "alpha_switch, auto_alpha_high"
        ],
    ),
    (
        "ablation without a variant",
        ["ablation", "--design", "smoke"],
        2,
        ["error: name the variant: python -m study ablation <variant> (make ablation NAME=<variant>); the variants"],
    ),
    (
        "play a seed that was not shipped",
        ["play", "--variant", "core", "--seed", "7"],
        2,
        ["error: core has no ", " in results/runs/core/"],  # no seed 7 (the seeds that are, or none yet)
    ),
    (
        "play a misspelled variant",
        ["play", "--variant", "no_hre"],
        2,
        ["error: unknown variant 'no_hre' (did you mean 'no_her'?); known variants: core"],
    ),
    (
        "play from a results root that does not exist",
        ["play", "--results", "/nonexistent/results"],
        2,
        ["error: results root /nonexistent/results does not exist: --results names a folder holding runs/"],
    ),
    (
        "report from a results root that does not exist",
        ["report", "--results", "/nonexistent/results"],
        2,
        ["error: results root /nonexistent/results does not exist: --results names a folder holding runs/"],
    ),
    (
        "stages on a results root that does not exist",
        ["stages", "--results", "/nonexistent/results"],
        2,
        ["error: results root /nonexistent/results does not exist: --results names a folder holding runs/"],
    ),
    ("unknown subcommand option", ["study", "--dryrun"], 2, ["error: unrecognized arguments: --dryrun"]),
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_message_and_exit_code(case, tmp_path):
    """The first line of stderr is the message (argparse's usage comes after it), with the exit status, no
    traceback, nothing written; the first fragment starts that line when it starts with 'error:'."""
    _, args, code, fragments = case
    res = study_cli(*args, "--out", str(tmp_path / "run")) if args[0] == "train" else study_cli(*args)
    assert res.returncode == code, res.stderr
    first = res.stderr.splitlines()[0]
    assert first.startswith("error: "), res.stderr
    if fragments[0].startswith("error: "):
        assert first.startswith(fragments[0]), first
    for fragment in fragments:
        assert fragment in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "run").exists(), "nothing is written for a rejected config"


FULL_NO_HER_LINE = next(
    i
    for i, line in enumerate((design.REPO_ROOT / "designs" / "full.toml").read_text().splitlines(), 1)
    if '"no_her",' in line
)
"""The line of the full design file that lists no_her (the error names it)."""


@pytest.mark.parametrize(
    ("where", "old", "new", "message"),
    [
        (
            "full.toml",
            '"no_her",',
            '"no_hre",',
            f"full.toml:{FULL_NO_HER_LINE}: unknown variant 'no_hre' (did you mean 'no_her'?): no file "
            "ablations/no_hre.toml",
        ),
        (
            "comparisons.toml",
            'variant = "buffer_20k"',
            'variant = "buffer_2k"',
            "variant 'buffer_2k' (did you mean 'buffer_20k'?) has no file in",
        ),
    ],
    ids=["design file", "comparisons file"],
)
def test_a_misspelled_design_entry_gets_a_suggestion(where, old, new, message, tmp_path):
    """A variant misspelled in a design file or in the comparisons it names stops every command at once."""
    designs = tmp_path / "designs"
    designs.mkdir()
    for f in (design.REPO_ROOT / "designs").glob("*.toml"):
        text = f.read_text()
        (designs / f.name).write_text(text.replace(old, new, 1) if f.name == where else text)
    assert new in (designs / where).read_text()
    env = {**os.environ, "STUDY_DESIGNS": str(designs)}
    res = subprocess.run(
        [sys.executable, "-m", "study", "variants"], cwd=design.REPO_ROOT, capture_output=True, text=True, env=env
    )
    assert res.returncode == 2, res.stderr
    first = res.stderr.splitlines()[0]
    assert first.startswith("error: ") and message in first, first
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("command", ["train", "variants", "study", "ablation", "report", "stages", "play"])
def test_every_subcommand_help_has_a_description_and_an_example(command):
    res = study_cli(command, "--help")
    assert res.returncode == 0 and res.stderr == "", res.stderr
    usage, description = res.stdout.split("\n\n")[:2]
    assert usage.startswith(f"usage: python -m study {command}")
    assert len(description.splitlines()) == 1 and description.endswith("."), description
    examples = res.stdout.split("example")[-1]
    assert f"python -m study {command}" in examples, res.stdout
    if command == "train":
        assert "results/runs/<variant>/seed-<seed>/" in res.stdout and "results-scratch/" in res.stdout


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path):
    """On a results root with one finished smoke run: the plan names what would train and what is up to date."""
    d = dataclasses.replace(design.SMOKE, results_root=tmp_path / "results", report_dir=tmp_path / "results/report")
    from study import schedule

    schedule.train_one(d, "core", 3)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if "cache" not in p.parts)
    res = study_cli("study", "--design", "smoke", "--results", str(d.results_root), "--dry-run")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    n = len(d.runs())
    assert f"{n} runs: 1 done, {n - 1} missing, 0 incomplete, 0 stale" in out
    assert f"would train {n - 1 - len(schedule.needs_extra(d, schedule.plan(d)))} runs in" in out
    assert "  core/seed-10: missing (no run.json)" in out and "up to date:\n  core: seeds 3\n" in out
    assert "would run the stages, then rebuild the report" in out
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if "cache" not in p.parts)
    assert after == before, "a dry run writes nothing"
    abl = study_cli("ablation", "per", "--design", "smoke", "--results", str(d.results_root), "--dry-run")
    assert abl.returncode == 0, abl.stderr
    assert "4 runs: 1 done, 3 missing" in abl.stdout and "would execute the ablation notebook" in abl.stdout


def test_dry_run_of_the_committed_study_trains_exactly_the_runs_not_committed():
    """Whatever part of the design is committed: the dry run counts it as done and would train the rest, a variant
    without any run on one line."""
    res = study_cli("study", "--dry-run")
    assert res.returncode == 0, res.stderr
    d = design.FULL
    n = len(d.runs())
    done = [(v, s) for v, s in d.runs() if schedule.run_state(d, v, s).status == "done"]
    missing = n - len(done)
    assert f"{n} runs: {len(done)} done, {missing} missing, 0 incomplete, 0 stale\n" in res.stdout
    if not missing:
        assert "would train nothing\n" in res.stdout
        return
    assert f"would train {missing - len(schedule.needs_extra(d, schedule.plan(d)))} runs in" in res.stdout
    for v in d.variants:
        if not any(dv == v for dv, _ in done):
            assert f"  {v}: every seed ({', '.join(map(str, d.seeds_of(v)))}): missing" in res.stdout


def test_make_ablation_without_a_name_lists_the_variants():
    res = subprocess.run(
        ["make", "-s", "ablation", "STUDY=smoke", f"PY={sys.executable}", "STAMP=", "BENCH_STAMP=", "JOBS=1"],
        cwd=design.REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode != 0
    first = res.stderr.splitlines()[0]
    assert first.startswith("error: name the variant:") and "per" in first, res.stderr
    assert "Traceback" not in res.stderr


def test_misspelled_key_in_a_variant_file(tmp_path):
    from study.config import ConfigError, read_variant_file

    bad = tmp_path / "mine.toml"
    bad.write_text('her = "final"\nbuffer_sise = 100\n')
    with pytest.raises(ConfigError, match=r"unknown key 'buffer_sise'\. did you mean 'buffer_size'\?"):
        read_variant_file(bad)
    bad.write_text("batch_size = 6.5\n")
    with pytest.raises(ConfigError, match=r"key 'batch_size' must be an integer, got 6\.5"):
        read_variant_file(bad)


# -- runs that go wrong --------------------------------------------------------------------------------------
def test_unwritable_results_directory(tmp_path, capsys):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the results directory should be\n")
    code = cli.main(["train", *TINY, "--no-progress", "--out", str(blocker / "run")])
    err = capsys.readouterr().err
    assert code == 1
    assert "error: cannot write" in err and "Not a directory" in err and "Traceback" not in err
    assert blocker.read_text() == "a file where the results directory should be\n"


class _FullDisk:
    """A file object whose ``write`` fails as on a full disk."""

    def __init__(self, f):
        self.f = f

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")


def test_full_disk_keeps_earlier_files(tmp_path, monkeypatch, capsys):
    """The disk fills up at the second write of train.csv: exit 1, message, every earlier file intact."""
    out = tmp_path / "run"
    real_fdopen = os.fdopen
    seen: dict[str, bytes] = {}

    def fdopen(fd, mode="r", *a, **k):
        name = os.readlink(f"/proc/self/fd/{fd}")
        f = real_fdopen(fd, mode, *a, **k)
        if ".train.csv." in name and (out / "train.csv").exists():
            seen.update({p.name: p.read_bytes() for p in out.iterdir() if not p.name.endswith(".tmp")})
            return _FullDisk(f)
        return f

    monkeypatch.setattr(os, "fdopen", fdopen)
    code = cli.main(["train", *TINY, "--no-progress", "--out", str(out)])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == 1
    assert "error: cannot write" in err and "No space left on device" in err and "intact" in err
    assert seen and {p.name: p.read_bytes() for p in out.iterdir()} == seen  # nothing changed, no temp file
    assert json.loads((out / "run.json").read_text())["complete"] is False


@pytest.mark.parametrize("variant", ["core", "per"])  # per: the NaN TD error reaches the sum-tree first
def test_non_finite_loss_stops_the_run(variant, tmp_path, monkeypatch, capsys):
    """A NaN critic loss at update 8 stops the run, names episode, update and diagnostics; run.json: failed."""
    real_update = SAC.update
    calls = {"n": 0}

    def update(self, *args, **kwargs):
        d, td = real_update(self, *args, **kwargs)
        calls["n"] += 1
        if calls["n"] >= 8:
            d = d.clone()
            d[DIAGNOSTICS.index("critic_loss")] = math.nan
            td = td * math.nan
        return d, td

    monkeypatch.setattr(SAC, "update", update)
    out = tmp_path / "run"
    code = cli.main(["train", "--variant", variant, *TINY, "--no-progress", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    # 16-entry batches start after episode 1 (2 x 10 entries); 3 updates per episode: update 8 is in episode 3
    assert "non-finite critic_loss at episode 3, update 8 of the run (update 2 of the episode)" in err
    assert "the update before: critic_loss=" in err and "Lower the learning rates" in err
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "failed" and meta["complete"] is False
    assert "episode 3, update 8" in meta["reason"]


def test_non_finite_parameter_is_caught():
    agent = SAC(SACConfig(obs_dim=10, goal_dim=3, act_dim=4, hidden_sizes=(8,)), [-1.0] * 4, [1.0] * 4)
    values = np.zeros((3, len(DIAGNOSTICS)), np.float32)
    guard.check_episode(agent, values, 4, 12)  # finite: nothing happens
    with torch.no_grad():
        agent.critic_target.out.weight[0, 0, 0] = math.inf
    with pytest.raises(guard.NonFiniteError, match=r"non-finite parameters \(critic_target\..*\) after episode 4"):
        guard.check_episode(agent, values, 4, 12)


def test_a_run_folder_being_trained_is_refused_and_left_alone(tmp_path, capsys):
    """A second trainer of the same folder (e.g. make ablation during make study) stops at once, deletes nothing."""
    from study import schedule
    from study.runs import run_lock

    out = tmp_path / "run"
    assert cli.main(["train", *TINY, "--no-progress", "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    with run_lock(out, design.lock_dir(out)):  # the first trainer, still running
        code = cli.main(["train", *TINY, "--no-progress", "--no-resume", "--force", "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 1 and "Traceback" not in err
        assert f"{out} is being trained by another process right now (pid {os.getpid()})" in err
        # the scheduler's path takes the lock before it deletes an old run's files
        d = dataclasses.replace(design.SMOKE, results_root=tmp_path / "results")
        target = d.run_dir("core", 3)
        target.mkdir(parents=True)
        (target / "run.json").write_text('{"complete": false, "status": "running"}')
        with run_lock(target, design.lock_dir(target)):
            with pytest.raises(RunBusyError):
                schedule.train_one(d, "core", 3)
        assert (target / "run.json").exists()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # once the holder is gone the lock is free again (the kernel drops it with the descriptor)
    with run_lock(out, design.lock_dir(out)):
        pass


def test_atomic_writes_get_the_mode_of_a_plain_write(tmp_path):
    """Results written atomically are readable as a plain write would leave them (not mkstemp's 0o600), so that
    a run trained locally and one written back from a Ray worker have the same modes."""
    from study.runs import atomic_write_bytes

    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "atomic.csv", b"a\n")
        (tmp_path / "plain.csv").write_bytes(b"a\n")
        os.umask(0o077)
        atomic_write_bytes(tmp_path / "private.csv", b"a\n")
    finally:
        os.umask(old)
    assert (tmp_path / "atomic.csv").stat().st_mode == (tmp_path / "plain.csv").stat().st_mode
    assert (tmp_path / "atomic.csv").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "private.csv").stat().st_mode & 0o777 == 0o600
