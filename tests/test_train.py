"""End-to-end runs on the real env: outputs, evaluation protocol and reproducibility."""

import json

import numpy as np
import pandas as pd
import pytest

from study import envs
from study.config import load_config
from study.runs import EVAL_COLUMNS, TRAIN_COLUMNS_WITH_BEHAVIOUR
from study.train import Trainer, train_run

TINY = {"eval_episodes": 4, "eval_interval": 1, "max_episode_steps": 15, "updates_per_episode": 10}


def short_run(tmp_path, seed: int, name: str):
    cfg = load_config("core", seed, {"episodes": 3, **TINY})
    out = tmp_path / name
    train_run(cfg, out, progress=False)
    return out


def test_same_seed_identical_csvs_different_seed_differs(tmp_path):
    a = short_run(tmp_path, 7, "a")
    b = short_run(tmp_path, 7, "b")
    c = short_run(tmp_path, 8, "c")
    for name in ("evals.csv", "train.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
        assert (a / name).read_bytes() != (c / name).read_bytes()


def test_run_folder_contents(tmp_path):
    out = short_run(tmp_path, 3, "r")
    evals = pd.read_csv(out / "evals.csv")
    train = pd.read_csv(out / "train.csv")
    assert tuple(evals.columns) == EVAL_COLUMNS and tuple(train.columns) == TRAIN_COLUMNS_WITH_BEHAVIOUR
    assert evals["episode"].tolist() == [0, 1, 2, 3]
    assert evals["env_steps"].tolist() == [0, 15, 30, 45]
    # updates start once the buffer holds one batch of 64 (2 x 15 entries per episode): after episode 3
    assert train["updates"].tolist() == [0, 0, 10]
    assert train["critic_loss"].isna().tolist() == [True, True, False]
    assert train["buffer_fill"].tolist() == [30, 60, 90]
    assert train[["per_weight_mean", "per_beta"]].isna().all().all()  # not a PER run: empty, not zero
    assert train["relabeled_frac"].dropna().between(0, 1).all() and train["relabeled_frac"].notna().sum() == 1
    meta = json.loads((out / "run.json").read_text())
    assert meta["complete"] is True and meta["status"] == "complete"
    assert meta["config_hash"] == load_config("core", 3, {"episodes": 3, **TINY}).config_hash()
    for key in ("commit", "packages", "device", "seed", "wall_s", "timings", "code_version", "config"):
        assert key in meta
    assert len(meta["timings"]["eval_wall_s"]) == 4
    assert (out / "actor.safetensors").stat().st_size > 1000


def test_training_and_evaluation_flush_subnormals(tmp_path):
    """Set by the Trainer (local, grouped and Ray runs build one) and by play (the stages, the notebooks), and
    recorded in run.json; a float32 subnormal times one is zero only when the thread flushes them."""
    import torch

    from agents import subnormals_flushed
    from study.play import play

    try:
        torch.set_flush_denormal(False)
        assert not subnormals_flushed()
        out = short_run(tmp_path, 3, "r")
        assert subnormals_flushed()
        assert json.loads((out / "run.json").read_text())["subnormals_flushed"] is True
        torch.set_flush_denormal(False)
        play(out)
        assert subnormals_flushed()
    finally:
        torch.set_flush_denormal(True)


def test_evaluation_is_100_episodes_of_100_steps_with_fixed_goals():
    cfg = load_config("core", 42, {"updates_per_episode": 0})
    trainer = Trainer(cfg)
    steps = []
    calls = []

    def policy(x):
        calls.append(x.shape)
        return trainer.agent.act(trainer._tensor(x), deterministic=True).numpy()

    res = trainer.eval_envs.run(policy, frames=lambda t, _: steps.append(t))
    assert len(res.successes) == 100 and 0.0 <= res.success_rate <= 1.0
    assert len(calls) == 100 and all(s == (100, 13) for s in calls)  # one batched policy call per step
    assert steps == list(range(-1, 100))  # after the reset, then after every step
    _, _, goals_a = trainer.eval_envs.reset()
    _, _, goals_b = trainer.eval_envs.reset()
    np.testing.assert_array_equal(goals_a, goals_b)  # the same test goals at every evaluation
    assert len(np.unique(goals_a, axis=0)) == 100
    # and they differ between runs
    other = envs.EvalEnvs(envs.test_seeds(43, 100))
    assert not np.array_equal(other.reset()[2], goals_a)


def test_success_is_measured_at_the_final_step():
    """A scripted controller that reaches the goal must score 1.0; one that stays put scores the start rate."""
    ev = envs.EvalEnvs(envs.test_seeds(1, 10), max_episode_steps=30)
    state = {}

    def reach(x):
        obs, goal = x[:, :10], x[:, 10:]
        return np.concatenate([np.clip(10 * (goal - obs[:, :3]), -1, 1), np.zeros((len(x), 1))], axis=1)

    res = ev.run(reach)
    assert res.success_rate == 1.0 and res.mean_final_distance < 0.05
    res0 = ev.run(lambda x: np.zeros((len(x), 4), np.float32))
    assert res0.success_rate < 0.5
    state["ok"] = True


@pytest.mark.slow
def test_core_seed_42_learns(tmp_path):
    """The paper's agent reaches >= 0.9 evaluation success within the protocol's 500 episodes."""
    cfg = load_config("core", 42)
    result = train_run(cfg, tmp_path / "core-42", progress=False)
    best = max(r["success_rate"] for r in result.evals)
    assert best >= 0.9, [r["success_rate"] for r in result.evals]
