"""Aggregation refuses bad data: every corrupted-run case gives a message naming the run and the problem.

One tiny complete run is trained once; each case copies it into a one-run design, damages one thing, and
checks both :func:`study.runs.validate_run` and the report's loader (:func:`study.analysis.load.load_study`).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from study import design
from study.analysis.load import StudyIncomplete, load_study
from study.config import load_config
from study.runs import RunFolder, validate_run

OVERRIDES = {
    "episodes": 4,
    "max_episode_steps": 10,
    "eval_episodes": 2,
    "eval_interval": 2,
    "updates_per_episode": 3,
    "batch_size": 16,
    "hidden_sizes": [16, 16],
    "checkpoint_every": 0,
}


def make_design(root: Path, overrides: dict = OVERRIDES) -> design.Design:
    return design.Design(
        name="validation-test",
        variants=("core",),
        seeds=(3,),
        results_root=root,
        report_dir=root / "report",
        overrides=overrides,
    )


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    from study.train import train_run

    out = tmp_path_factory.mktemp("pristine") / "run"
    train_run(load_config("core", 3, design_overrides=OVERRIDES), out, progress=False)
    return out


def edit_csv(name: str, fn: Callable[[list[str]], list[str]]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        path = folder / name
        lines = path.read_text().split("\n")[:-1]
        path.write_text("\n".join(fn(lines)) + "\n")

    return apply


def set_cell(column: str, row: int, value: str, name: str = "evals.csv") -> Callable[[Path], None]:
    def fn(lines: list[str]) -> list[str]:
        j = lines[0].split(",").index(column)
        cells = lines[row].split(",")
        cells[j] = value
        lines[row] = ",".join(cells)
        return lines

    return edit_csv(name, fn)


def drop_column(column: str, name: str = "evals.csv") -> Callable[[Path], None]:
    def fn(lines: list[str]) -> list[str]:
        j = lines[0].split(",").index(column)
        return [",".join(c for i, c in enumerate(line.split(",")) if i != j) for line in lines]

    return edit_csv(name, fn)


def edit_meta(fn: Callable[[dict], None]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        meta = json.loads((folder / "run.json").read_text())
        fn(meta)
        (folder / "run.json").write_text(json.dumps(meta))

    return apply


def truncate(name: str, n_bytes: int) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[:-n_bytes])

    return apply


def _set(d: dict, key: str, value) -> None:
    d[key] = value


# (case, damage, fragment of the message)
CASES = [
    ("truncated evals.csv, mid-line", truncate("evals.csv", 5), "evals.csv is truncated"),
    ("truncated train.csv, lost rows", edit_csv("train.csv", lambda ls: ls[:3]), "train.csv has 2 rows, the run has 4"),
    ("lost evaluation", edit_csv("evals.csv", lambda ls: ls[:-1]), "evals.csv has 2 evaluations, the design expects 3"),
    ("NaN success rate", set_cell("success_rate", 2, "nan"), "success_rate has values that are not finite"),
    ("success rate above 1", set_cell("success_rate", 1, "1.5"), "success_rate has values that are not finite"),
    ("NaN distance", set_cell("mean_final_distance", 1, ""), "mean_final_distance has values that are not finite"),
    ("NaN loss", set_cell("critic_loss", 4, "nan", "train.csv"), "non-finite ['critic_loss'] in episodes that ran"),
    ("infinite value", set_cell("episode_return", 2, "inf", "train.csv"), "infinite values in columns"),
    ("text in a number", set_cell("success_rate", 1, "abc"), "non-numeric values in columns ['success_rate']"),
    ("missing column", drop_column("mean_final_distance"), "evals.csv lacks columns ['mean_final_distance']"),
    ("missing train column", drop_column("alpha", "train.csv"), "train.csv lacks columns ['alpha']"),
    ("missing file", lambda f: (f / "evals.csv").unlink(), "evals.csv is missing"),
    ("damaged run.json", lambda f: (f / "run.json").write_text("{"), "run.json is missing or not valid JSON"),
    (
        "edited config in run.json",
        edit_meta(lambda m: m["config"].update(gamma=0.98)),
        "run.json config was edited after training",
    ),
    (
        "not complete",
        edit_meta(lambda m: m.update(complete=False, status="running")),
        "not complete (status 'running'",
    ),
    (
        "failed run",
        edit_meta(lambda m: m.update(complete=False, status="failed", reason="non-finite critic_loss")),
        "not complete (status 'failed': non-finite critic_loss",
    ),
    ("old training code", edit_meta(lambda m: _set(m, "code_version", 0)), "training-code version 0"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_corrupted_run_is_refused(case, pristine, tmp_path):
    _, damage, fragment = case
    d = make_design(tmp_path / "results")
    folder = d.run_dir("core", 3)
    shutil.copytree(pristine, folder)
    expected_hash = load_config("core", 3, design_overrides=OVERRIDES).config_hash()
    assert validate_run(folder, expected_hash, 3) == []
    damage(folder)
    problems = validate_run(folder, expected_hash, 3)
    assert any(fragment in p for p in problems), problems
    with pytest.raises(StudyIncomplete) as e:
        load_study(d)
    assert "core seed 3" in str(e.value) and fragment in str(e.value)
    partial = load_study(d, allow_partial=True)
    assert partial.partial and partial.evals.empty and partial.train.empty  # nothing of the run is used


def test_pristine_run_loads(pristine, tmp_path):
    d = make_design(tmp_path / "results")
    shutil.copytree(pristine, d.run_dir("core", 3))
    data = load_study(d)
    assert not data.partial and len(data.evals) == 3 and len(data.train) == 4


def test_results_of_another_design_are_never_mixed_in(pristine, tmp_path):
    """The same run placed in a design with other overrides (like smoke vs full) is refused by its hash."""
    other = make_design(tmp_path / "results", {**OVERRIDES, "updates_per_episode": 4})
    shutil.copytree(pristine, other.run_dir("core", 3))
    with pytest.raises(StudyIncomplete, match=r"core seed 3 rejected: config hash '\w+' differs from the design's"):
        load_study(other)
    data = load_study(other, allow_partial=True)
    assert data.evals.empty and [p.status for p in data.problems] == ["rejected"]


def test_missing_run_is_named(tmp_path):
    d = make_design(tmp_path / "results")
    with pytest.raises(StudyIncomplete, match=r"core seed 3 missing: no run folder"):
        load_study(d)
    assert RunFolder(d.run_dir("core", 3)).read_meta() is None


def test_report_command_refuses_a_corrupted_run(tmp_path, monkeypatch):
    """Through the real CLI: ``python -m study report`` exits 1 naming the damaged run and the missing ones."""
    import subprocess
    import sys

    from study.train import train_run

    monkeypatch.setattr(design, "CACHE_ROOT", tmp_path / "cache")
    root = tmp_path / "results"
    folder = design.run_dir(root, "core", 3)
    train_run(load_config("core", 3, design_overrides=design.SMOKE.overrides), folder, progress=False)
    set_cell("success_rate", 2, "nan")(folder)
    res = subprocess.run(
        [sys.executable, "-m", "study", "report", "--design", "smoke", "--results", str(root)],
        cwd=design.REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 1, res.stderr[-2000:]
    assert "core seed 3 rejected: evals.csv success_rate has values that are not finite" in res.stderr
    assert "no_her seed 3 missing" in res.stderr and "Traceback" not in res.stderr
    assert not (root / "report" / "REPORT.md").exists()
