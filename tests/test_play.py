"""Shipped policies: ``play`` reproduces a committed run's last evaluation exactly, and renders rollouts.

These tests read the committed full-study run folders (results/runs/), fail when one is missing, and never train.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from study import cli, design
from study.config import ConfigError
from study.play import FAILURE_RGB, SUCCESS_RGB, play, write_gif
from study.runs import EVAL_COLUMNS, csv_bytes

# A run whose last evaluation is strictly between 0 and 1 tells apart "reproduced" from "also perfect".
COMMITTED = [("future_k4", 42), ("no_her", 42)]


def committed_run(variant: str, seed: int):
    """The committed run folder of ``variant`` and ``seed``; a test that needs one fails when it is not there."""
    folder = design.run_dir(design.FULL.results_root, variant, seed)
    if not (folder / "actor.safetensors").exists():
        pytest.fail(f"{variant} seed {seed} has no shipped policy: {folder / 'actor.safetensors'} is missing")
    return folder


@pytest.mark.parametrize(("variant", "seed"), COMMITTED)
def test_play_reproduces_the_last_evaluation_exactly(variant, seed):
    folder = committed_run(variant, seed)
    lines = (folder / "evals.csv").read_text().splitlines()
    last = pd.read_csv(folder / "evals.csv").iloc[-1]
    res = play(folder)
    assert len(res.seeds) == res.cfg.eval_episodes == 100
    assert res.success_rate == last["success_rate"]  # exactly: the same goals, weights and forward pass
    # On the machine that trained the run the whole evals.csv line comes back as the same text. Another CPU may
    # round the float32 matmuls differently in the last digits, so here the distance is checked to 1e-6 m:
    # any other goal or weight moves it by millimetres or more.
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


def test_play_renders_the_first_episodes_and_writes_a_gif(tmp_path):
    folder = committed_run("core", 42)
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


def test_play_cli_prints_the_success_rate_and_the_comparison():
    committed_run("no_her", 42)
    out = subprocess.run(
        [sys.executable, "-m", "study", "play", "--variant", "no_her", "--seed", "42"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "no_her seed 42: success 0.00 on 100 test episodes" in out
    assert "the run's last evaluation (episode 500): 0.00 (reproduced exactly)" in out
