"""Shipped policies: ``play`` reproduces a run's last evaluation exactly, and renders rollouts.

The runs played here are trained for the test, a few episodes each, into a scratch results root: the committed
runs are played by the rollouts stage (tests/test_committed.py checks that table against playing them again).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from study import cli, design
from study.config import ConfigError, load_config
from study.play import FAILURE_RGB, SUCCESS_RGB, play, write_gif
from study.runs import EVAL_COLUMNS, csv_bytes
from study.train import train_run

SHORT = {"episodes": 4, "eval_interval": 2, "eval_episodes": 10, "updates_per_episode": 5, "batch_size": 16}
"""A few episodes of the protocol's 100 steps each: enough for a shipped actor and a last evaluation."""
SHIPPED = [("core", 42), ("no_her", 42)]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A results root holding the runs of :data:`SHIPPED`, trained here."""
    root = tmp_path_factory.mktemp("shipped") / "results"
    for variant, seed in SHIPPED:
        train_run(load_config(variant, seed, SHORT), design.run_dir(root, variant, seed), progress=False)
    return root


def shipped_run(results, variant: str, seed: int):
    folder = design.run_dir(results, variant, seed)
    assert (folder / "actor.safetensors").exists(), f"{variant} seed {seed}: no shipped policy at {folder}"
    return folder


@pytest.mark.parametrize(("variant", "seed"), SHIPPED)
def test_play_reproduces_the_last_evaluation_exactly(results, variant, seed):
    folder = shipped_run(results, variant, seed)
    lines = (folder / "evals.csv").read_text().splitlines()
    last = pd.read_csv(folder / "evals.csv").iloc[-1]
    res = play(folder)
    assert len(res.seeds) == res.cfg.eval_episodes == SHORT["eval_episodes"]
    assert res.success_rate == last["success_rate"]  # exactly: the same goals, weights and forward pass
    # On the machine that trained the run the whole evals.csv line comes back as the same text; the distance is
    # checked to 1e-6 m, as for a run trained on another CPU: any other goal or weight moves it by millimetres.
    row = {
        "episode": int(last["episode"]),
        "env_steps": int(last["env_steps"]),
        "success_rate": res.success_rate,
        "mean_final_distance": float(res.final_distances.mean()),
    }
    text = csv_bytes([row], EVAL_COLUMNS).decode().splitlines()[1]
    assert text.split(",")[:3] == lines[-1].split(",")[:3]
    assert abs(row["mean_final_distance"] - float(last["mean_final_distance"])) < 1e-6, (text, lines[-1])
    assert res.frames is None


def test_play_renders_the_first_episodes_and_writes_a_gif(results, tmp_path):
    folder = shipped_run(results, "core", 42)
    res = play(folder, episodes=2, render_episodes=2, stride=25, size=48)
    # after the reset, then after steps 25, 50, 75 and 100 (stride 25; the final step is always included)
    assert res.frames.shape == (2, 5, 48, 48, 3) and res.frames.dtype == np.uint8
    assert res.frames[:, 0].std() > 0 and not np.array_equal(res.frames[:, 0], res.frames[:, -1])  # it moved
    gif = write_gif(res, tmp_path / "core.gif", fps=10, hold_s=0.5)
    im = Image.open(gif)
    assert im.format == "GIF" and im.n_frames >= 2 and im.size == (2 * (48 + 8), 48 + 8)
    im.seek(im.n_frames - 1)
    last = np.asarray(im.convert("RGB"))
    for i, ok in enumerate(res.successes[:2]):
        corner = tuple(int(c) for c in last[1, i * 56 + 1])  # the held last frame is framed by the outcome
        expected = SUCCESS_RGB if ok else FAILURE_RGB
        assert max(abs(a - b) for a, b in zip(corner, expected, strict=True)) <= 8, (corner, expected)


def test_play_refuses_a_folder_without_a_finished_run(tmp_path):
    with pytest.raises(ConfigError, match="not a run folder"):
        play(tmp_path)
    (tmp_path / "run.json").write_text('{"complete": false, "status": "running"}')
    with pytest.raises(ConfigError, match="not a finished run"):
        play(tmp_path)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--variant", "no_such_variant"], "unknown variant 'no_such_variant'; known variants: core"),
        (["--render", "out.mp4"], "give a path ending in .gif"),
        (["--seed", "7"], "core has no shipped run in "),
    ],
)
def test_play_cli_bad_input(argv, message, tmp_path, capsys):
    assert cli.main(["play", "--results", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


def test_play_cli_prints_the_success_rate_and_the_comparison(results):
    last = pd.read_csv(shipped_run(results, "no_her", 42) / "evals.csv").iloc[-1]
    out = subprocess.run(
        [sys.executable, "-m", "study", "play", "--results", str(results), "--variant", "no_her", "--seed", "42"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    n = SHORT["eval_episodes"]
    assert f"no_her seed 42: success {last['success_rate']:.2f} on {n} test episodes" in out
    assert (
        f"the run's last evaluation (episode {SHORT['episodes']}): {last['success_rate']:.2f} (reproduced exactly)"
        in out
    )


def test_the_documented_play_example_prints_what_the_docs_show():
    """docs/usage.md's ``play`` example, run on the committed policy: its printed lines are the ones the page shows
    under it (``#   ...``)."""
    from study import design

    lines = (design.REPO_ROOT / "docs" / "usage.md").read_text().splitlines()
    start = next(
        i
        for i, line in enumerate(lines)
        if line.startswith(".venv/bin/python -m study play ") and "--render" not in line
    )
    shown = []
    for line in lines[start + 1 :]:
        if not line.startswith("#   "):
            break
        shown.append(line.removeprefix("#   "))
    args = lines[start].removeprefix(".venv/bin/python -m study ").split()
    out = subprocess.run([sys.executable, "-m", "study", *args], capture_output=True, text=True, check=True).stdout
    assert shown and out.strip().splitlines()[-len(shown) :] == shown
