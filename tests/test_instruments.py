"""The instruments (study/instruments.py): each figure against a brute-force recomputation, and a run with them on
computes, byte for byte, what it computes with them off."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import torch

from agents import FinalSampleReplayBuffer, FutureReplayBuffer, PrioritizedReplayBuffer, ReplayBuffer
from study import envs, instruments, schema
from study.config import load_config
from study.instruments import EVAL_FIGURES, TRAIN_FIGURES
from study.train import Trainer, train_run

TINY = {"episodes": 4, "eval_episodes": 5, "eval_interval": 2, "max_episode_steps": 25, "updates_per_episode": 6}


def columns(csv: bytes, names: tuple[str, ...]) -> list[str]:
    """The lines of ``csv`` cut to the columns ``names``, each field's text as written."""
    lines = csv.decode().splitlines()
    header = lines[0].split(",")
    keep = [header.index(n) for n in names]
    return [",".join(line.split(",")[i] for i in keep) for line in lines]


# -- the switch ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["core", "future_k4", "per"])
def test_with_the_instruments_a_run_computes_what_it_computes_without_them(tmp_path, variant):
    cfg = load_config(variant, 3, TINY)
    on, off = tmp_path / "on", tmp_path / "off"
    train_run(cfg, on, progress=False)
    train_run(cfg, off, progress=False, instruments=False)
    old_train, old_evals = schema.train().required(2), schema.evals().required(2)  # the version-2 columns
    assert columns((on / "train.csv").read_bytes(), old_train) == columns((off / "train.csv").read_bytes(), old_train)
    assert columns((on / "evals.csv").read_bytes(), old_evals) == columns((off / "evals.csv").read_bytes(), old_evals)
    assert (on / "actor.safetensors").read_bytes() == (off / "actor.safetensors").read_bytes()
    # on: the figures are there (every batch of these variants has original and relabeled rows); off: empty
    train_on, train_off = pd.read_csv(on / "train.csv"), pd.read_csv(off / "train.csv")
    updated = train_on["updates"].diff().fillna(train_on["updates"]) > 0
    assert updated.sum() >= 2 and train_on.loc[updated, list(TRAIN_FIGURES)].notna().all().all()
    assert train_off[list(TRAIN_FIGURES)].isna().all().all()
    assert pd.read_csv(on / "evals.csv")["initial_q"].notna().all()
    assert pd.read_csv(off / "evals.csv")["initial_q"].isna().all()
    assert (on / "eval_goals.csv").exists() and not (off / "eval_goals.csv").exists()


# -- eval_goals.csv and initial_q -------------------------------------------------------------------------------
def test_eval_goals_csv_agrees_with_evals_csv_and_the_env_threshold(tmp_path):
    cfg = load_config("core", 4, TINY)
    train_run(cfg, tmp_path, progress=False)
    evals = pd.read_csv(tmp_path / "evals.csv")
    goals = pd.read_csv(tmp_path / "eval_goals.csv")
    assert tuple(goals.columns) == schema.eval_goals().names
    assert goals["episode"].tolist() == [e for e in evals["episode"] for _ in range(cfg.eval_episodes)]
    assert goals["goal"].tolist() == list(range(cfg.eval_episodes)) * len(evals)
    assert (goals["min_distance"] <= goals["final_distance"]).all()
    threshold = envs.make_env().unwrapped.distance_threshold
    per_eval = goals.groupby("episode")
    np.testing.assert_allclose(per_eval["final_distance"].mean(), evals["mean_final_distance"], rtol=1e-8)
    success = per_eval["final_distance"].apply(lambda d: (d < threshold).mean())
    np.testing.assert_array_equal(success.to_numpy(), evals["success_rate"].to_numpy())


def brute_force_evaluation(trainer: Trainer) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Each test goal replayed alone in a plain env (no batched stepping) with the trainer's deterministic actor:
    ``final (n,)``, ``closest (n,)`` distances after each step, the env's ``is_success (n,)`` at the last step,
    and both critics' mean Q at the first states."""
    cfg = trainer.cfg
    env = envs.make_env(cfg.max_episode_steps)
    final, closest, success, q = [], [], [], []
    for seed in envs.test_seeds(cfg.seed, cfg.eval_episodes):
        o, _ = env.reset(seed=seed)
        x = torch.as_tensor(np.concatenate([o["observation"], o["desired_goal"]]), dtype=torch.float32)[None]
        with torch.no_grad():
            a0 = trainer.agent.actor.deterministic(x)
            q.append(trainer.agent.critic(x, a0).numpy().reshape(-1))
        dists = []
        for _ in range(cfg.max_episode_steps):
            x = torch.as_tensor(np.concatenate([o["observation"], o["desired_goal"]]), dtype=torch.float32)[None]
            with torch.no_grad():
                a = trainer.agent.actor.deterministic(x)[0].numpy()
            o, _, _, _, info = env.step(a)
            dists.append(math.dist(o["achieved_goal"], o["desired_goal"]))
        final.append(dists[-1])
        closest.append(min(dists))
        success.append(bool(info["is_success"]))
    env.close()
    return np.array(final), np.array(closest), np.array(success), float(np.mean(q))


def test_eval_goals_and_initial_q_equal_a_brute_force_evaluation():
    trainer = Trainer(load_config("core", 6, {**TINY, "max_episode_steps": 30}))
    for _ in range(3):
        trainer.step_episode()  # updates from the third episode: the critic is not at its initial weights
    assert trainer.updates > 0
    row = trainer.evaluate()
    final, closest, success, q = brute_force_evaluation(trainer)
    rows = pd.DataFrame(trainer.eval_goal_rows)
    mine = rows[rows["episode"] == trainer.episode]
    assert mine["goal"].tolist() == list(range(len(final)))
    np.testing.assert_allclose(mine["final_distance"], final, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(mine["min_distance"], closest, rtol=1e-6, atol=1e-7)
    assert ((mine["final_distance"] < 0.05).to_numpy() == success).all()
    assert row["success_rate"] == success.mean()
    assert math.isclose(row["initial_q"], q, rel_tol=1e-5, abs_tol=1e-6)
    # a policy whose distance falls and rises again: the minimum is not the final distance
    goals = envs.EvalEnvs(envs.test_seeds(1, 6), max_episode_steps=30)

    calls = itertools.count(1)

    def overshoot(x):
        obs, goal = x[:, :10], x[:, 10:]
        toward = np.clip(10 * (goal - obs[:, :3]), -1, 1) if next(calls) < 15 else np.tile([1.0, 0, 0], (len(x), 1))
        return np.concatenate([toward, np.zeros((len(x), 1))], axis=1).astype(np.float32)

    res = goals.run(overshoot)
    assert (res.min_distances < 0.05).all() and (res.final_distances > res.min_distances + 0.05).all()


# -- the batch figures ------------------------------------------------------------------------------------------
def filled(buffer_cls, env, **kw):
    """A buffer of ``buffer_cls`` holding six 20-step episodes of the real env with seeded random actions."""
    rng = np.random.default_rng(0)
    buf = buffer_cls(2000, 10, 3, 4, envs.reward_fn(env), rng=np.random.default_rng(1), **kw)
    for ep in range(6):
        o, _ = env.reset(seed=100 + ep)
        obs, ag = [o["observation"]], [o["achieved_goal"]]
        acts = rng.uniform(-1, 1, (20, 4)).astype(np.float32)
        for a in acts:
            o, *_ = env.step(a)
            obs.append(o["observation"])
            ag.append(o["achieved_goal"])
        buf.add_episode(np.array(obs, np.float32), np.array(ag, np.float32), o["desired_goal"], acts, ep + 1)
    return buf


def brute_energy(x: np.ndarray, y: np.ndarray) -> float:
    def mean_dist(a, b):
        return sum(math.dist(p, q) for p, q in itertools.product(a, b)) / (len(a) * len(b))

    return 2 * mean_dist(x, y) - mean_dist(x, x) - mean_dist(y, y)


@pytest.mark.parametrize(
    "buffer_cls, kw",
    [
        (ReplayBuffer, {}),
        (FutureReplayBuffer, {"k": 4}),
        (FinalSampleReplayBuffer, {"k": 1}),
        (PrioritizedReplayBuffer, {}),
    ],
    ids=["final", "future", "final_sampled", "per"],
)
def test_each_batch_figure_equals_its_brute_force_recomputation(env, buffer_cls, kw):
    buf = filled(buffer_cls, env, **kw)
    batch = buf.sample(256)
    goals = instruments.sample_goals(instruments.goal_seed(3), 60)
    reference = instruments.GoalReference(goals, float(np.mean([[math.dist(p, q) for q in goals] for p in goals])))
    got = instruments.batch_instruments(batch, reference)
    original = [i for i in range(len(batch.reward)) if not batch.relabeled[i]]
    relabeled = [i for i in range(len(batch.reward)) if batch.relabeled[i]]
    assert original and relabeled
    # reward 0 of the original rows, recomputed by the env's compute_reward from the next observation's gripper
    # position (FetchReach's achieved goal) and the row's goal
    unwrapped = env.unwrapped
    zero = [unwrapped.compute_reward(batch.next_obs[i][:3], batch.goal[i], None) == 0 for i in original]
    assert got["original_reward0_frac"] == sum(zero) / len(original)
    np.testing.assert_array_equal(batch.next_achieved_goal, batch.next_obs[:, :3])
    near = [0.03 <= math.dist(batch.next_obs[i][:3], batch.goal[i]) <= 0.07 for i in range(len(batch.reward))]
    assert got["boundary_frac"] == sum(near) / len(near)
    assert 0 < sum(near) < len(near)  # the band holds some rows and not all: the check could fail
    assert math.isclose(got["goal_energy_distance"], brute_energy(batch.goal[relabeled], goals), rel_tol=1e-9)


def test_the_batch_figures_without_original_or_relabeled_rows_are_nan():
    goals = instruments.sample_goals(5, 20)
    reference = instruments.GoalReference(goals, float(np.mean([[math.dist(p, q) for q in goals] for p in goals])))
    g = goals[:4].astype(np.float32)
    all_relabeled = instruments.row_instruments(np.zeros(4), np.ones(4, bool), g, g, reference)
    assert math.isnan(all_relabeled["original_reward0_frac"]) and all_relabeled["boundary_frac"] == 0
    none_relabeled = instruments.row_instruments(-np.ones(4), np.zeros(4, bool), g, g + [0.05, 0, 0], reference)
    assert none_relabeled["original_reward0_frac"] == 0 and math.isnan(none_relabeled["goal_energy_distance"])
    assert none_relabeled["boundary_frac"] == 1


def test_the_energy_distance_is_scipys_in_one_dimension_and_zero_only_for_equal_samples():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=40), rng.normal(0.5, 2.0, size=70)
    # scipy's energy_distance is sqrt(2 E|X-Y| - E|X-X'| - E|Y-Y'|) of the empirical distributions (1-D only)
    assert math.isclose(instruments.energy_distance(x[:, None], y[:, None]), scipy.stats.energy_distance(x, y) ** 2)
    a = rng.normal(size=(30, 3))
    assert instruments.energy_distance(a, a) == 0
    assert instruments.energy_distance(a, a + [0.1, 0, 0]) > 0


def test_the_reference_goals_are_the_envs_own_goal_draws():
    """sample_goals(seed) draws the goals of an env reset with ``seed`` and of the resets after it, and leaves the
    generator of the env it borrows as it was."""
    seed = instruments.goal_seed(42)
    goals = instruments.sample_goals(seed, 5)
    env = envs.make_env()
    resets = [env.reset(seed=seed)[0]["desired_goal"]] + [env.reset()[0]["desired_goal"] for _ in range(4)]
    np.testing.assert_array_equal(goals, np.stack(resets))
    state = env.unwrapped.np_random.bit_generator.state
    np.testing.assert_array_equal(instruments.sample_goals(seed, 5, env), goals)  # with a borrowed env: the same
    assert env.unwrapped.np_random.bit_generator.state == state
    env.close()
    assert instruments.goal_seed(42) != instruments.goal_seed(43)
    ref = instruments.GoalReference.for_run(42)
    assert ref.goals.shape == (instruments.GOAL_SAMPLE_SIZE, 3)
    half = (ref.goals.max(0) - ref.goals.min(0)) / 2  # FetchReach's goals: a 30 cm cube around the gripper
    np.testing.assert_allclose(half, envs.make_env().unwrapped.target_range, atol=0.01)


def test_the_instruments_columns_are_registered_from_version_3_on():
    for registry, names in ((schema.train(), TRAIN_FIGURES), (schema.evals(), EVAL_FIGURES)):
        assert all(registry.column(c).since == 3 for c in names)
    assert schema.eval_goals().required(3) == ("episode", "goal", "final_distance", "min_distance")
    assert schema.eval_goals().required(2) == ()
