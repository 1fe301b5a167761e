"""A complete run is never replaced by accident: the README's examples, the CLI, the scheduler and the Ray driver.

Only the design's own retrain of a stale or incomplete run, and ``train --force``, replace a run folder's files
(:func:`study.runs.check_target`). The README's ``train`` examples run in a copy of the repository (a git clone
with the working tree's changes on top) and leave ``git status`` of its ``results/`` empty.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from study import design, schedule
from study.config import TRAINING_CODE_VERSION, load_config
from study.runs import RunExistsError, RunFolder, check_target

README_TRAIN = ".venv/bin/python -m study train "


@pytest.fixture(autouse=True)
def cache_root(tmp_path, monkeypatch):
    monkeypatch.setattr(design, "CACHE_ROOT", tmp_path / "cache")
    monkeypatch.setenv("STUDY_CACHE", str(tmp_path / "cache"))


def files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def git(repo: Path, *args: str, stdin: bytes | None = None) -> str:
    res = subprocess.run(["git", "-C", str(repo), *args], input=stdin, capture_output=True, check=True)
    return res.stdout.decode()


def clone_with_changes(dest: Path) -> Path:
    """A clone of the repository with the working tree's uncommitted changes and untracked files applied,
    except under results/: its results/ is exactly the committed one."""
    root = design.REPO_ROOT
    subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(root), str(dest)], check=True, capture_output=True)
    diff = subprocess.run(
        ["git", "-C", str(root), "diff", "--binary", "HEAD", "--", ".", ":(exclude)results"],
        capture_output=True,
        check=True,
    ).stdout
    if diff:
        git(dest, "apply", "--whitespace=nowarn", "-", stdin=diff)
    for rel in git(root, "ls-files", "--others", "--exclude-standard", "-z").split("\0"):
        if rel and not rel.startswith("results/") and (root / rel).is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / rel, dest / rel)
    return dest


def readme_train_examples() -> list[list[str]]:
    """The ``train`` commands of the README's and docs/usage.md's code blocks (the README's examples moved there),
    as argument lists after ``python -m study``."""
    out = []
    pages = (design.REPO_ROOT / "README.md", design.REPO_ROOT / "docs" / "usage.md")
    for line in "\n".join(p.read_text() for p in pages).splitlines():
        if line.startswith(README_TRAIN):
            out.append(shlex.split(line.removeprefix(".venv/bin/python -m study "), comments=True))
    return out


def test_the_readme_train_examples_leave_the_committed_results_alone(tmp_path):
    """The full-protocol example says "up to date" when its run is committed (complete) and trains nothing; while it
    is not (a retrain in progress) its target is that run's folder of the design (no scratch). The short one trains,
    exactly as written, into the git-ignored scratch root; written to results/ on purpose over a committed run it is
    refused. ``git status`` shows no change under results/ afterwards."""
    examples = readme_train_examples()
    full = [e for e in examples if "--episodes" not in e and "--set" not in e]
    short = [e for e in examples if "--episodes" in e]
    assert len(full) == 1 and len(short) == 1, examples
    repo = clone_with_changes(tmp_path / "clone")
    env = {k: v for k, v in os.environ.items() if not k.startswith("STUDY_")}
    env |= {"PYTHONPATH": str(repo), "TQDM_DISABLE": "1"}

    def run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "study", *args]
        return subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)

    where = subprocess.run(
        [sys.executable, "-c", "import study; print(study.__file__)"], cwd=repo, env=env, capture_output=True, text=True
    )
    assert Path(where.stdout.strip()).resolve() == (repo / "study" / "__init__.py").resolve()
    assert git(repo, "status", "--porcelain", "--", "results/") == ""

    variant, seed = full[0][full[0].index("--variant") + 1], full[0][full[0].index("--seed") + 1]
    committed = repo / "results" / "runs" / variant / f"seed-{seed}"
    if schedule.run_state(design.FULL, variant, int(seed)).status == "done":
        before = files(committed)
        res = run(full[0], timeout=120)  # the protocol's 500 episodes would take minutes: it must not train
        assert res.returncode == 0, res.stderr
        assert res.stdout.startswith(f"{variant} seed {seed}: up to date in results/runs/{variant}/seed-{seed}"), (
            res.stdout
        )
        assert "Traceback" not in res.stderr and files(committed) == before
    else:  # not committed yet (a retrain in progress): it is the design's own run, trained in place as make study would
        target, scratch = schedule.train_target(load_config(variant, int(seed)))
        assert (target, scratch) == (design.FULL.run_dir(variant, int(seed)), "")

    res = run(short[0], timeout=900)
    assert res.returncode == 0, res.stderr
    variant, seed = short[0][short[0].index("--variant") + 1], short[0][short[0].index("--seed") + 1]
    scratch = f"results-scratch/runs/{variant}/seed-{seed}"
    assert f"writing to {scratch}, git-ignored" in res.stderr.splitlines()[0], res.stderr
    assert res.stdout.strip().endswith(f"-> {scratch}"), res.stdout
    meta = json.loads((repo / scratch / "run.json").read_text())
    assert meta["complete"] is True and meta["config"]["episodes"] == 40 and meta["config"]["eval_episodes"] == 20
    subprocess.run(["git", "-C", str(repo), "check-ignore", "-q", f"{scratch}/run.json"], check=True)

    again = run(short[0], timeout=120)
    assert again.returncode == 0 and again.stdout.startswith(f"{variant} seed {seed}: up to date in {scratch}")

    committed = repo / "results" / "runs" / variant / f"seed-{seed}"
    if (committed / "run.json").exists():  # a committed run of the design: written to results/ on purpose, refused
        before = files(committed)
        refused = run([*short[0], "--results", "results"], timeout=120)
        assert refused.returncode == 2, refused.stderr
        first = refused.stderr.splitlines()[0]
        assert first.startswith(f"error: results/runs/{variant}/seed-{seed} holds a complete run of another config")
        assert "--out DIR" in first and "--force" in first and "Traceback" not in refused.stderr
        assert files(committed) == before
    assert git(repo, "status", "--porcelain", "--", "results/") == ""


# -- the CLI on a folder of its own --------------------------------------------------------------------------
TINY = ["--seed", "3", "--episodes", "4", "--no-progress"]
TINY += [
    f"--set={kv}"
    for kv in (
        "max_episode_steps=10",
        "eval_episodes=2",
        "eval_interval=2",
        "updates_per_episode=3",
        "batch_size=16",
        "hidden_sizes=[16,16]",
        "checkpoint_every=0",
    )
]


def study_cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "study", *args]
    return subprocess.run(cmd, cwd=design.REPO_ROOT, capture_output=True, text=True, timeout=300)


def test_train_says_up_to_date_refuses_another_config_and_replaces_only_with_force(tmp_path):
    out = tmp_path / "run"
    res = study_cli("train", *TINY, "--out", str(out))
    assert res.returncode == 0, res.stderr
    (out / "train.ipynb").write_text("{}")  # a notebook of this run, as the scheduler would add
    trained = files(out)

    res = study_cli("train", *TINY, "--out", str(out))
    assert res.returncode == 0 and res.stdout.startswith(f"core seed 3: up to date in {out}"), res.stdout
    assert files(out) == trained

    res = study_cli("train", *TINY, "--set", "batch_size=8", "--out", str(out))
    assert res.returncode == 2, res.stderr
    first = res.stderr.splitlines()[0]
    assert first.startswith(f"error: {out} holds a complete run of another config or code (config hash ")
    assert first.endswith("nothing was written: write it elsewhere with --out DIR, or replace that run with --force")
    assert "Traceback" not in res.stderr and files(out) == trained

    res = study_cli("train", *TINY, "--set", "batch_size=8", "--out", str(out), "--force")
    assert res.returncode == 0, res.stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["complete"] is True and meta["config"]["batch_size"] == 8
    assert not (out / "train.ipynb").exists(), "nothing of the replaced run survives next to the new one"


# -- the scheduler -----------------------------------------------------------------------------------------
def smoke(root: Path) -> design.Design:
    return dataclasses.replace(
        design.SMOKE, variants=("core",), seeds=(3,), results_root=root, report_dir=root / "report"
    )


def make_stale(folder: Path, config_hash: str = "0123456789abcdef") -> None:
    """The run as an older config of its variant would have left it: complete, another config hash."""
    meta = json.loads((folder / "run.json").read_text())
    meta["config_hash"] = config_hash
    (folder / "run.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


def test_the_scheduler_replaces_only_its_own_stale_runs(tmp_path):
    d = smoke(tmp_path / "results")
    folder, trained = schedule.train_one(d, "core", 3)
    assert trained
    done = files(folder.path)
    assert schedule.train_one(d, "core", 3) == (folder, False)
    assert schedule.train_group_runs(d, [("core", 3)]) == [(folder, False)]
    # the train notebook run by hand with other episodes: the design's run is not replaced
    with pytest.raises(RunExistsError, match=r"holds a complete run of another config .* it is smoke's run"):
        schedule.train_one(d, "core", 3, episodes=4)
    assert files(folder.path) == done
    # a stale run (the variant file changed since) is its design's to retrain
    make_stale(folder.path)
    assert schedule.run_state(d, "core", 3).status == "stale"
    assert schedule.train_one(d, "core", 3) == (folder, True)
    assert files(folder.path)["evals.csv"] == done["evals.csv"]
    assert schedule.run_state(d, "core", 3).status == "done"


def test_check_target_is_the_one_rule(tmp_path):
    d = smoke(tmp_path / "results")
    folder, _ = schedule.train_one(d, "core", 3)
    own = schedule.run_config(d, "core", 3).config_hash()
    v = TRAINING_CODE_VERSION
    assert check_target(tmp_path / "empty", "x", v) is True  # nothing there
    assert check_target(folder.path, own, v) is False  # up to date
    assert check_target(folder.path, own, v, force=True) is True
    with pytest.raises(RunExistsError, match="config hash"):
        check_target(folder.path, "another", v)
    with pytest.raises(RunExistsError, match=f"training-code version {v}, this code's is {v + 1}"):
        check_target(folder.path, own, v + 1)
    assert check_target(folder.path, own, v + 1, retrain_hash=own) is True  # the design's retrain
    meta = json.loads((folder.path / "run.json").read_text())
    (folder.path / "run.json").write_text(json.dumps({**meta, "complete": False, "status": "running"}))
    assert check_target(folder.path, "another", v) is True  # an interrupted run is not a finished one


# -- the Ray driver (no cluster: the files a task returns) ----------------------------------------------------
def test_the_ray_driver_never_replaces_a_finished_run(tmp_path):
    pytest.importorskip("ray")
    from study.ray_executor import RayExecutor, keeps_run, write_outcome

    d = smoke(tmp_path / "results")
    folder, _ = schedule.train_one(d, "core", 3)
    job = schedule.train_job(d, "core", 3)
    rel = Path("runs/core/seed-3")
    done = files(folder.path)
    meta = json.loads(done["run.json"])

    def returned(config_hash: str) -> dict[str, bytes]:
        run = json.dumps({**meta, "config_hash": config_hash, "wall_s": 1.0}).encode()
        return {
            f"{rel}/run.json": run,
            f"{rel}/evals.csv": b"episode\n",
            f"{rel}/train.ipynb": b"{}",
            "logs/core-seed-3.log": b"log",
        }

    # up to date on the driver: only the notebook and the log are written
    assert keeps_run(job)
    write_outcome(job, returned(meta["config_hash"]))
    after = files(folder.path)
    assert after.pop("train.ipynb") == b"{}" and after == done
    assert job.log.read_text() == "log"
    # a task that returned nothing leaves the finished run as it is
    RayExecutor(local_cpus=1)._lost(job, "worker died")
    assert {k: v for k, v in files(folder.path).items() if k != "train.ipynb"} == done
    assert "worker died" in job.log.read_text()
    # a stale run is replaced by its design's retrain only
    make_stale(folder.path)
    stale = files(folder.path)
    with pytest.raises(RunExistsError, match="returned another run than its design's"):
        write_outcome(job, returned("fedcba9876543210"))
    assert files(folder.path) == stale
    write_outcome(job, returned(meta["config_hash"]))
    assert json.loads((folder.path / "run.json").read_text())["wall_s"] == 1.0
    assert RunFolder(folder.path).evals_csv.read_bytes() == b"episode\n"
