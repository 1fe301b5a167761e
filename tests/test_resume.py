"""Checkpoints and resume: a run killed with SIGKILL and started again equals the uninterrupted run, byte for byte.

The kill-and-resume test drives the real CLI (``python -m study train``) in subprocesses and kills one run
several times at different points; the other tests check the checkpoint itself in-process.
"""

from __future__ import annotations

import io
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from study import checkpoint, design
from study.config import load_config
from study.runs import RunFolder
from study.train import Trainer, train_run

EPISODES = 30
OVERRIDES = {
    "max_episode_steps": 10,
    "eval_episodes": 3,
    "eval_interval": 3,
    "updates_per_episode": 5,
    "checkpoint_every": 2,
    "batch_size": 16,
    "hidden_sizes": [32, 32],
}


@pytest.fixture(autouse=True)
def cache_root(tmp_path, monkeypatch):
    """Checkpoints of these tests go to a temporary cache, never to the repository's .cache/."""
    root = tmp_path / "cache"
    monkeypatch.setattr(design, "CACHE_ROOT", root)
    monkeypatch.setenv("STUDY_CACHE", str(root))
    return root


def cli_args(out: Path, seed: int = 3) -> list[str]:
    args = [sys.executable, "-m", "study", "train", "--seed", str(seed), "--episodes", str(EPISODES), "--out", str(out)]
    for k, v in OVERRIDES.items():
        args += ["--set", f"{k}={v}".replace(" ", "")]
    return args


def start(out: Path, log: Path) -> subprocess.Popen:
    env = {**os.environ, "TQDM_MININTERVAL": "0"}  # the progress bar prints every episode: how far it got
    return subprocess.Popen(
        cli_args(out), cwd=design.REPO_ROOT, stdout=subprocess.DEVNULL, stderr=log.open("w"), env=env
    )


def wait_for(cond, proc: subprocess.Popen, timeout: float = 60.0) -> bool:
    """Poll ``cond()`` every 10 ms; False when the process ended first."""
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            return False
        assert time.monotonic() - t0 < timeout, "the training process made no progress"
        time.sleep(0.01)
    return True


def file_id(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns


def episodes_reached(log: Path) -> int:
    """The last episode count the progress bar printed (tqdm writes ``N/EPISODES``)."""
    found = re.findall(rf"(\d+)/{EPISODES}\b", log.read_text(errors="replace"))
    return int(found[-1]) if found else 0


def test_sigkill_at_several_points_then_resume_is_byte_identical(tmp_path):
    ref_out, out = tmp_path / "uninterrupted", tmp_path / "killed"
    ckpt = checkpoint.path_for(out)
    rng = random.Random(6)
    # (name, wait for a checkpoint newer than the one at the start, extra random delay in seconds)
    kill_points = [
        ("before the first checkpoint (run.json just written)", False, 0.0),
        ("as soon as the first checkpoint exists", True, 0.0),
        *((f"random moment #{i}", True, rng.uniform(0.0, 0.4)) for i in range(1, 3)),
    ]
    report = []
    for i, (name, after_checkpoint, delay) in enumerate(kill_points):
        log = tmp_path / f"log-{i}.txt"
        before = file_id(ckpt)
        proc = start(out, log)
        if after_checkpoint:
            ok = wait_for(lambda b=before: file_id(ckpt) not in (None, b), proc)
        else:
            ok = wait_for(lambda: (out / "run.json").exists(), proc)
        time.sleep(delay)
        assert ok and proc.poll() is None, f"the run ended before kill point {name!r}"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
        saved = checkpoint.read(ckpt)["episode"] if ckpt.exists() else 0
        reached = episodes_reached(log)
        report.append(
            f"{name}: killed after episode {reached}, last checkpoint at episode {saved}: "
            f"{reached - saved} finished episodes (and the one in progress) are recomputed on restart"
        )
        assert saved <= reached
    (out / f".evals.csv.{os.getpid()}.tmp").write_bytes(b"half a file")  # as a kill inside a write leaves it
    final = subprocess.run(cli_args(out), cwd=design.REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert final.returncode == 0, final.stderr[-2000:]
    # the uninterrupted run, in this process: the same config through the same train_run the CLI calls
    train_run(load_config("core", 3, {**OVERRIDES, "episodes": EPISODES}), ref_out, progress=False)
    print("\n".join(report))
    for name in ("evals.csv", "train.csv", "eval_goals.csv"):
        assert (out / name).read_bytes() == (ref_out / name).read_bytes(), name
    assert (out / "actor.safetensors").read_bytes() == (ref_out / "actor.safetensors").read_bytes()
    meta = (out / "run.json").read_text()
    assert '"complete": true' in meta and '"resumed_from"' in meta
    assert not ckpt.exists() and not ckpt.parent.exists(), "the checkpoint is removed when the run completes"
    assert not list(out.glob(".*.tmp")), "temporary files of killed writes are cleaned up"


# -- in-process checks of the checkpoint ---------------------------------------------------------------------
TINY = {**OVERRIDES, "episodes": 8, "eval_interval": 2}


def tiny(variant: str = "core", **extra) -> object:
    return load_config(variant, 5, {**TINY, **extra})


def run_bytes(out: Path) -> tuple[bytes, bytes, bytes]:
    return tuple((out / name).read_bytes() for name in ("evals.csv", "train.csv", "eval_goals.csv"))


@pytest.mark.parametrize(
    "variant", ["core", "no_her", "future_k4", "per", "fixed_alpha", "final_k1", "reservoir", "auto_alpha_high"]
)
def test_checkpoint_round_trip_continues_identically(variant):
    """Save after 3 episodes, restore into a fresh trainer: both continue with identical numbers."""
    a = Trainer(tiny(variant))
    for _ in range(3):
        a.step_episode()
    blob = checkpoint.to_bytes(checkpoint.trainer_state(a, 1.0, []))
    saved = {k: v.copy() for k, v in a.buffer.state_dict()["arrays"].items()}
    for _ in range(3):
        a.step_episode()
    b = Trainer(tiny(variant))  # after a is done: both use torch's global generator
    checkpoint.restore(b, checkpoint.from_storable(torch.load(io.BytesIO(blob), weights_only=True)))
    for k, v in saved.items():
        np.testing.assert_array_equal(v, b.buffer.state_dict()["arrays"][k], err_msg=k)
    for _ in range(3):
        b.step_episode()
    assert a.evals_bytes() == b.evals_bytes() and a.train_bytes() == b.train_bytes()
    assert a.eval_goals_bytes() == b.eval_goals_bytes() and len(a.eval_goal_rows) == 3 * 3  # 3 evaluations, 3 goals


def test_trimmed_buffer_checkpoint_is_small():
    """A 1e6-entry buffer holding a few episodes is stored up to its fill level, not at full capacity."""
    t = Trainer(tiny(buffer_size=1_000_000))
    t.step_episode()
    assert len(checkpoint.to_bytes(checkpoint.trainer_state(t, 0.0, []))) < 5_000_000


def test_checkpoint_with_code_is_refused(tmp_path, capsys):
    """A checkpoint that would need unpickling code is not loaded: the run starts from episode 0."""
    cfg = tiny()
    out = tmp_path / "run"
    ckpt = checkpoint.path_for(out)
    ckpt.parent.mkdir(parents=True)
    torch.save({"format": checkpoint.FORMAT_VERSION, "payload": Path("/etc/passwd")}, ckpt)  # a non-tensor object
    train_run(cfg, out, progress=False)
    assert "cannot be read" in capsys.readouterr().err
    ref = tmp_path / "ref"
    train_run(cfg, ref, progress=False)
    assert run_bytes(out) == run_bytes(ref)


def test_checkpoint_of_another_config_is_ignored(tmp_path, capsys, monkeypatch):
    """A left-over checkpoint written with another config (here: another seed) never leaks into a run."""
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "remove", lambda path: None)  # keep the checkpoint of the finished run
        train_run(load_config("core", 9, TINY), out, progress=False)
    assert checkpoint.path_for(out).exists()
    cfg = tiny()
    train_run(cfg, out, progress=False)
    assert "config_hash" in capsys.readouterr().err
    ref = tmp_path / "ref"
    train_run(cfg, ref, progress=False)
    assert run_bytes(out) == run_bytes(ref)


@pytest.mark.parametrize("older", [True, False], ids=["without eval_goals rows", "instruments off"])
def test_a_checkpoint_without_the_instruments_rows_is_ignored(tmp_path, capsys, monkeypatch, older):
    """A checkpoint that cannot carry eval_goals.csv on (written by code before the instruments, or by a run with
    them off) is not resumed: the run starts over and ends with the files of an uninterrupted run."""
    cfg, out = tiny(), tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "remove", lambda path: None)
        train_run(cfg, out, progress=False, instruments=older)  # off: the other setting
    path = checkpoint.path_for(out)
    if older:  # as code before the instruments wrote it: no rows, no setting
        state = checkpoint.read(path)
        del state["eval_goal_rows"], state["instruments"]
        path.write_bytes(checkpoint.to_bytes(state))
    train_run(cfg, out, progress=False)
    assert "instruments" in capsys.readouterr().err
    ref = tmp_path / "ref"
    train_run(cfg, ref, progress=False)
    assert run_bytes(out) == run_bytes(ref)


def test_killed_after_completion_before_checkpoint_removal(tmp_path, monkeypatch):
    """If the process dies between the final run.json and the checkpoint's removal, a rerun gives the same run."""
    cfg = tiny()
    out, ref = tmp_path / "run", tmp_path / "ref"
    train_run(cfg, ref, progress=False)
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "remove", lambda path: None)
        train_run(cfg, out, progress=False)
    assert checkpoint.read(checkpoint.path_for(out))["episode"] == 6
    train_run(cfg, out, progress=False)
    assert run_bytes(out) == run_bytes(ref)
    assert not checkpoint.path_for(out).exists()


def test_resume_false_starts_over(tmp_path, monkeypatch, capsys):
    """``resume=False`` (``--no-resume``) ignores a usable checkpoint; the default picks it up and says so."""
    cfg, out = tiny(), tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "remove", lambda path: None)
        train_run(cfg, out, progress=False)
        capsys.readouterr()
        train_run(cfg, out, progress=False, resume=False)
        assert "resuming" not in capsys.readouterr().err
        train_run(cfg, out, progress=False)
        assert "note: resuming from the checkpoint at episode 6" in capsys.readouterr().err


def test_checkpoint_location_is_outside_results(tmp_path):
    p = checkpoint.path_for(design.SMOKE.run_dir("core", 3))
    assert p == design.SMOKE.checkpoints_dir / "core" / "seed-3" / checkpoint.FILE_NAME
    q = checkpoint.path_for(tmp_path / "x")
    assert q.parent.parent == design.CACHE_ROOT / "checkpoints" / "other"
    assert design.FULL.results_root not in p.parents and design.FULL.results_root not in q.parents


# -- the smoke study killed at a random moment ---------------------------------------------------------------
STUDY_SCRIPT = """
import dataclasses, sys
from study import design, schedule
d = schedule.resolve_design(dataclasses.replace(design.SMOKE, variants=("core",)), sys.argv[1])
result = schedule.run_study(d, jobs=2, progress=False, report=False)
print(result.summary())
sys.exit(result.exit_code)
"""


# two papermill notebooks twice: ~40 s on an idle 2-core machine; in `make test`, since resuming is a promise
def test_killed_smoke_study_resumes_to_the_same_results(tmp_path, cache_root):
    """The smoke study (core, both seeds, two jobs) is SIGKILLed as a process group (a power cut) once a run
    has checkpointed; restarted, it completes and its CSVs equal runs that were never interrupted."""
    from study.analysis.load import load_study

    root = tmp_path / "results"
    d = design.SMOKE
    cmd = [sys.executable, "-c", STUDY_SCRIPT, str(root)]
    proc = subprocess.Popen(
        cmd, cwd=design.REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True
    )
    found = wait_for(lambda: any(cache_root.glob("checkpoints/**/checkpoint.pt")), proc, timeout=120)
    time.sleep(random.Random(7).uniform(0.0, 0.5))
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert found, proc.stdout.read().decode()[-3000:]
    killed = {s: RunFolder(root / "runs" / "core" / f"seed-{s}").is_complete() for s in d.seeds}
    assert not all(killed.values()), "the kill came after the study finished"
    # the report builder never reads a partial run: incomplete ones are listed as problems, not loaded
    partial = load_study(schedule_design(root), allow_partial=True)
    assert {p.seed for p in partial.problems} == {s for s, done in killed.items() if not done}
    assert set(partial.evals["seed"]) == {s for s, done in killed.items() if done}
    done_before = {
        s: (root / "runs" / "core" / f"seed-{s}" / "run.json").read_bytes() for s, ok in killed.items() if ok
    }
    res = subprocess.run(cmd, cwd=design.REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for s in d.seeds:
        out = root / "runs" / "core" / f"seed-{s}"
        ref = tmp_path / "ref" / f"seed-{s}"
        train_run(load_config("core", s, design_overrides=d.overrides), ref, progress=False)
        assert run_bytes(out) == run_bytes(ref), f"seed {s}"
        assert RunFolder(out).is_complete()
    for s, before in done_before.items():  # a run that had finished was not trained again
        assert (root / "runs" / "core" / f"seed-{s}" / "run.json").read_bytes() == before
    assert not any(cache_root.glob("checkpoints/**/checkpoint.pt"))


def schedule_design(root: Path) -> design.Design:
    import dataclasses

    from study import schedule

    return schedule.resolve_design(dataclasses.replace(design.SMOKE, variants=("core",)), root)


def test_a_group_stopped_mid_episode_resumes_to_the_runs_trained_alone(tmp_path, monkeypatch):
    """A group of mixed members (learned and fixed temperatures, prioritized replay) is stopped while its
    members write their episode-4 checkpoints (two have written it, two hold episode 2); started again, it catches
    up and writes each run's files as trained alone."""
    import json

    from study.group import train_group

    runs = [("core", 3), ("fixed_alpha", 3), ("auto_alpha_high", 3), ("per", 3)]
    cfgs = [load_config(v, s, {**TINY, "episodes": 6}) for v, s in runs]
    alone = []
    for c in cfgs:
        alone.append(tmp_path / "alone" / c.variant)
        train_run(c, alone[-1], progress=False)
    grouped = [tmp_path / "group" / c.variant for c in cfgs]
    real = checkpoint.save

    def save_then_stop(trainer, path, wall_s, resumed_from=None):
        real(trainer, path, wall_s, resumed_from)
        if trainer.episode == 4 and trainer.cfg.variant == "fixed_alpha":
            raise KeyboardInterrupt  # as a stopped process: nothing after this point runs

    monkeypatch.setattr(checkpoint, "save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        train_group(cfgs, grouped, progress=False)
    monkeypatch.setattr(checkpoint, "save", real)
    assert [checkpoint.read(checkpoint.path_for(g))["episode"] for g in grouped] == [4, 4, 2, 2]
    assert not any(json.loads((g / "run.json").read_text())["complete"] for g in grouped)
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        for name in ("evals.csv", "train.csv", "eval_goals.csv", "actor.safetensors"):
            assert (a / name).read_bytes() == (g / name).read_bytes(), (g, name)
    resumed = [json.loads((g / "run.json").read_text()).get("resumed_from") for g in grouped]
    assert resumed == [[4], [4], [2], [2]]
