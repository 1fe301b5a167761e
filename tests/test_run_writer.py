"""The one run writer (study.runs.RunWriter) that both trainers use, run.json's machine block, and the list of
training identities proven equivalent (study.runs.proven_identities, tests/fixtures/prove_identity.py).

Nothing here trains: the writer is driven by a stand-in trainer (a :class:`study.runs.RunLog` with made-up rows);
that the real trainers write the bytes they wrote before is tests/test_train.py's, test_resume.py's,
test_group.py's, test_sb3.py's and the pinned fixture's (tests/test_numerics.py).
"""

from __future__ import annotations

import datetime
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import torch

from study import design, numerics, runs
from study.config import load_config
from study.runs import RunLog, RunWriteError, RunWriter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fixtures"))

import prove_identity  # noqa: E402


class FakeTrainer(RunLog):
    """A trainer that appends made-up rows: one train row per episode, an evaluation every ``eval_interval``."""

    def __init__(self, instruments: bool = True, **overrides: Any) -> None:
        super().__init__(instruments)
        self.cfg = load_config("core", 1, {"episodes": 4, "eval_interval": 2, "checkpoint_every": 0, **overrides})
        self.device = torch.device("cpu")

    def evaluate(self) -> dict[str, Any]:
        row = {"episode": self.episode, "env_steps": 10 * self.episode, "success_rate": 0.5, "mean_final_distance": 0.1}
        self.evals.append(row)
        if self.instruments:
            self.eval_goal_rows.append(
                {"episode": self.episode, "goal": 0, "final_distance": 0.1, "min_distance": 0.05}
            )
        return row

    def step(self) -> None:
        self.episode += 1
        self.train_rows.append({"episode": self.episode, "train_success": 1.0, "episode_return": -3.0})
        if self.episode % self.cfg.eval_interval == 0:
            self.timed_evaluate()

    def actor_state(self) -> dict[str, torch.Tensor]:
        return {"w": torch.arange(4, dtype=torch.float32)}

    def run_json_keys(self) -> dict[str, Any]:
        return {"implementation": "fake"}


def meta(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "run.json").read_text())


@pytest.fixture(autouse=True)
def cache_root(tmp_path, monkeypatch):
    monkeypatch.setattr(design, "CACHE_ROOT", tmp_path / "cache")  # checkpoints and locks outside the repository


def test_a_run_is_written_running_then_at_each_evaluation_then_complete(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / ".train.csv.abc.tmp").write_text("half")  # what a killed atomic write leaves behind
    log = FakeTrainer()
    writer = RunWriter(out, log, extra={"group": ["a", "b"]})
    assert not (out / ".train.csv.abc.tmp").exists()
    writer.running()
    m = meta(out)
    assert (m["status"], m["complete"], m["implementation"], m["group"]) == ("running", False, "fake", ["a", "b"])
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]
    log.timed_evaluate()  # episode 0: no CSV yet
    for episode in range(1, 5):
        log.step()
        writer.after_episode()
        if episode == 1:
            assert not (out / "evals.csv").exists()  # not an evaluation episode: nothing written
        if episode == 2:
            assert {p.name: p.read_bytes() for p in out.glob("*.csv")} == log.csv_files()
            assert len(log.evals) == 2 and meta(out)["complete"] is False
    result = writer.complete()
    m = meta(out)
    assert (m["status"], m["complete"], m["episodes_done"], m["group"]) == ("complete", True, 4, ["a", "b"])
    assert m["timings"]["eval_wall_s"] == log.eval_wall_s and len(log.eval_wall_s) == 3
    assert set(runs.machine()) <= set(m["machine"]) and m["training_identity"] == runs.training_identity()
    assert {p.name: p.read_bytes() for p in out.glob("*.csv")} == log.csv_files()
    from safetensors.torch import load_file

    assert torch.equal(load_file(out / "actor.safetensors")["w"], torch.arange(4, dtype=torch.float32))
    assert (result.path, result.evals, result.train, result.timings) == (out, log.evals, log.train_rows, log.timings)
    assert result.wall_s == pytest.approx(m["wall_s"], abs=1e-3)


def test_without_the_instruments_no_eval_goals_file_is_written(tmp_path):
    log = FakeTrainer(instruments=False)
    writer = RunWriter(tmp_path / "run", log)
    log.timed_evaluate()
    writer.complete()
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "actor.safetensors",
        "evals.csv",
        "run.json",
        "train.csv",
    ]


def test_a_failed_run_keeps_its_rows_and_names_the_reason(tmp_path):
    out = tmp_path / "run"
    log = FakeTrainer()
    writer = RunWriter(out, log)
    writer.running()
    log.timed_evaluate()
    log.step()
    writer.failed(ValueError("non-finite critic_loss at episode 1"))
    m = meta(out)
    assert (m["status"], m["complete"], m["reason"]) == ("failed", False, "non-finite critic_loss at episode 1")
    assert (out / "train.csv").read_bytes() == log.train_bytes()
    assert not (out / "actor.safetensors").exists()

    other = tmp_path / "other"  # after a failed write nothing more is tried: the files stay as they were
    writer = RunWriter(other, FakeTrainer())
    writer.running()
    before = {p.name: p.read_bytes() for p in other.iterdir()}
    writer.failed(RunWriteError("disk full"))
    assert {p.name: p.read_bytes() for p in other.iterdir()} == before


def test_without_a_folder_nothing_is_written_and_the_result_is_returned(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    log = FakeTrainer()
    writer = RunWriter(None, log, checkpoints=True)
    writer.running()
    log.timed_evaluate()
    log.step()
    writer.after_episode()
    writer.failed(ValueError("x"))
    result = writer.complete()
    assert list(tmp_path.iterdir()) == [] and writer.checkpoint is None and writer.resume() is None
    assert result.path is None and result.train == log.train_rows


def test_the_checkpoint_is_the_run_folders_only_where_the_trainer_resumes_and_the_config_asks(tmp_path):
    from study import checkpoint

    out = tmp_path / "run"
    assert RunWriter(out, FakeTrainer(checkpoint_every=2), checkpoints=True).checkpoint == checkpoint.path_for(out)
    assert RunWriter(out, FakeTrainer(checkpoint_every=2)).checkpoint is None  # an sb3 run writes none
    assert RunWriter(out, FakeTrainer(checkpoint_every=0), checkpoints=True).checkpoint is None


def test_both_trainers_write_their_run_folder_through_the_one_writer():
    """No trainer writes a file of its run folder itself: the rows are RunLog's, the files RunWriter's."""
    from study import sb3, train

    assert issubclass(train.Trainer, RunLog) and issubclass(sb3.SB3Trainer, RunLog)
    for module in (train, sb3):
        source = Path(module.__file__).read_text()
        for writes in ("atomic_write", "write_meta", "csv_bytes", "safetensors.torch", "run_meta("):
            assert writes not in source, f"{Path(module.__file__).name} writes {writes} itself"


# -- run.json's machine block ---------------------------------------------------------------------------------
def test_the_machine_block_keeps_its_keys_and_adds_the_cpu_as_a_reader_needs_it():
    m = runs.machine()
    ident = numerics.cpu_identity()
    assert m["cpu_model"] == numerics.cpu_model() and m["cpu_vendor"] == numerics.cpu_vendor()
    assert {"platform", "processor", "cpus"} <= set(m)  # the keys of the committed runs, unchanged
    assert (m["cpu_family"], m["cpu_model_number"], m["cpu_stepping"]) == (
        ident["family"],
        ident["model"],
        ident["stepping"],
    )
    assert m["cpu_caches"] == numerics.cpu_caches()
    assert list(m["cpu_flags"]) == list(numerics.KERNEL_FLAGS)
    json.dumps(m)  # plain JSON values


# -- the list of training identities proven equivalent --------------------------------------------------------
HEADER = "# identities proven here\n# (a comment kept byte for byte)\n"


def entry(identity: str = "0123456789abcdef", **more: Any) -> dict[str, Any]:
    return {
        "identity": identity,
        "date": datetime.date(2026, 1, 2),
        "cpu": 'AMD "EPYC" (family 25)',
        "fixture": runs.SAME,
        "prefix": runs.SAME,
    } | more


def test_identities_are_appended_to_the_list_and_read_back(tmp_path):
    path = tmp_path / "ids.toml"
    assert runs.proven_identities(path) == []
    path.write_text(HEADER)
    runs.record_identity(entry(fixture_s=15.5, code_version=3), path)
    runs.record_identity(entry("fedcba9876543210"), path)
    assert path.read_text().startswith(HEADER + "\n[[identity]]\n")
    got = runs.proven_identities(path)
    assert [e["identity"] for e in got] == ["0123456789abcdef", "fedcba9876543210"]
    assert got[0] == entry(fixture_s=15.5, code_version=3) and tomllib.loads(path.read_text())
    with pytest.raises(ValueError, match=r"lacks \['prefix'\]"):
        runs.record_identity({k: v for k, v in entry().items() if k != "prefix"}, path)
    with pytest.raises(TypeError, match="no TOML value"):
        runs.record_identity(entry(extra=[1, 2]), path)
    assert len(runs.proven_identities(path)) == 2  # a refused entry leaves the list as it was


def test_the_committed_list_is_where_the_design_says():
    assert design.TRAINING_IDENTITIES == design.REPO_ROOT / "results" / "training_identities.toml"
    assert runs.proven_identities() == runs.proven_identities(design.TRAINING_IDENTITIES)


@pytest.mark.parametrize(
    "fixture,prefix,recorded", [(runs.SAME, runs.SAME, True), ("train.csv: row 3", runs.SAME, False)]
)
def test_the_proof_records_an_identity_only_when_both_retrains_give_the_committed_bytes(
    tmp_path, monkeypatch, fixture, prefix, recorded
):
    path = tmp_path / "ids.toml"
    path.write_text(HEADER)
    monkeypatch.setattr(prove_identity, "package_mismatch", dict)
    monkeypatch.setattr(prove_identity, "fixture_result", lambda: (fixture, 1.0))
    monkeypatch.setattr(prove_identity, "prefix_result", lambda: (prefix, 2.0))
    proven, e = prove_identity.prove(path=path)
    assert proven is recorded and e["identity"] == runs.training_identity() and e["cpu"] == numerics.cpu_description()
    listed = runs.proven_identities(path)
    assert [x["identity"] for x in listed] == ([e["identity"]] if recorded else [])
    if recorded:
        assert (listed[0]["fixture_s"], listed[0]["prefix_s"]) == (1.0, 2.0)
        again, e = prove_identity.prove(path=path)  # proven again on the same CPU: listed once
        assert again and e["recorded"] is False and len(runs.proven_identities(path)) == 1
    else:
        assert path.read_text() == HEADER


def test_the_proof_refuses_to_run_on_packages_other_than_the_fixtures(monkeypatch, tmp_path):
    monkeypatch.setattr(prove_identity, "package_mismatch", lambda: {"torch": ("2.0", "2.13.0+cpu")})
    with pytest.raises(SystemExit, match="not the fixture's"):
        prove_identity.prove(path=tmp_path / "ids.toml")
