"""Prioritized replay: priorities, weights and the beta schedule against hand-computed values on a tiny buffer."""

import numpy as np
import pytest
from rollouts import random_episode

from agents import PrioritizedReplayBuffer, linear_beta
from study import envs
from study.config import load_config
from study.train import Trainer


def episode(env, seed: int):
    """A 2-step random-action episode: obs (3, 10), achieved (3, 3), goal (3,), actions (2, 4)."""
    return random_episode(env, 2, seed)[:4]


def tiny(env, **kw) -> PrioritizedReplayBuffer:
    """4 entries from two 2-step episodes without relabeling; priorities (|delta| + eps) ** 0.5 = 1, 2, 3, 4."""
    kw = {"alpha": 0.5, "beta_start": 0.4, "beta_end": 1.0, "eps": 1e-6, "total_updates": 3} | kw
    buf = PrioritizedReplayBuffer(4, 10, 3, 4, envs.reward_fn(env), relabel="none", rng=np.random.default_rng(0), **kw)
    for i in range(2):
        buf.add_episode(*episode(env, i), episode=i)
    return buf


def test_linear_beta_by_hand():
    assert [linear_beta(u, 5, 0.4, 1.0) for u in range(5)] == pytest.approx([0.4, 0.55, 0.7, 0.85, 1.0])
    assert linear_beta(9, 5, 0.4, 1.0) == 1.0  # held at the end
    assert linear_beta(0, 1, 0.4, 1.0) == 0.4


def test_new_entries_start_at_max_priority_then_td_sets_them(env):
    buf = tiny(env)
    np.testing.assert_array_equal(buf.tree.values, [1.0, 1.0, 1.0, 1.0])  # max priority 1 ** alpha before any TD
    # two critics; the mean of |td| over them is 1, 4, 9, 16, so (|delta| + 1e-6) ** 0.5 = 1, 2, 3, 4 (to 1e-6)
    td = np.array([[1.0, -3.0, 9.0, -20.0], [-1.0, 5.0, -9.0, 12.0]])
    buf.update_priorities(np.arange(4), td)
    np.testing.assert_allclose(buf.tree.values, [1.0, 2.0, 3.0, 4.0], rtol=1e-6)
    np.testing.assert_allclose(buf.probabilities(np.arange(4)), [0.1, 0.2, 0.3, 0.4], rtol=1e-6)
    assert buf.max_priority == pytest.approx(16.0)
    # a new episode overwrites positions 0 and 1 and enters at the max priority 16 ** 0.5 = 4
    buf.add_episode(*episode(env, 5), episode=2)
    np.testing.assert_allclose(buf.tree.values, [4.0, 4.0, 3.0, 4.0], rtol=1e-6)
    # a (B,) TD vector is taken as |delta| directly
    buf.update_priorities(np.array([2]), np.array([-0.25]))
    assert buf.tree.values[2] == pytest.approx(np.sqrt(0.25 + 1e-6), rel=1e-12)


def test_importance_weights_by_hand(env):
    buf = tiny(env)
    buf.update_priorities(np.arange(4), np.array([1.0, 4.0, 9.0, 16.0]) - 1e-6)  # P = 0.1, 0.2, 0.3, 0.4
    # w_i = (N P_i) ** -beta / max over the batch; N = 4
    np.testing.assert_allclose(buf.importance_weights(np.arange(4), 1.0), [1.0, 0.5, 1 / 3, 0.25], rtol=1e-6)
    np.testing.assert_allclose(buf.importance_weights(np.array([1, 3]), 0.5), [1.0, np.sqrt(0.5)], rtol=1e-6)
    np.testing.assert_allclose(buf.importance_weights(np.array([3, 3]), 0.7), [1.0, 1.0])
    # beta of successive batches follows the schedule: 0.4, 0.7, 1.0, then held
    for beta in (0.4, 0.7, 1.0, 1.0):
        batch = buf.sample(8)
        assert buf.beta == pytest.approx(beta)
        p = np.array([0.1, 0.2, 0.3, 0.4])[batch.indices]
        w = (4 * p) ** -beta
        np.testing.assert_allclose(batch.weights, w / w.max(), rtol=1e-6)
        assert batch.weights.dtype == np.float32 and batch.weights.max() == 1.0


def test_sampling_frequencies_follow_priorities(env):
    buf = tiny(env)
    buf.update_priorities(np.arange(4), np.array([1.0, 4.0, 9.0, 16.0]) - 1e-6)
    idx = np.concatenate([buf.sample(5000).indices for _ in range(40)])
    freq = np.bincount(idx, minlength=4) / len(idx)
    np.testing.assert_allclose(freq, [0.1, 0.2, 0.3, 0.4], atol=0.005)  # sd <= 0.0011 on 200k draws


def test_unfilled_entries_are_never_sampled(env):
    buf = PrioritizedReplayBuffer(10, 10, 3, 4, envs.reward_fn(env), relabel="final", rng=np.random.default_rng(1))
    buf.add_episode(*episode(env, 0), episode=0)  # 2 originals + 2 relabeled copies
    assert set(np.unique(buf.sample(10_000).indices).tolist()) == {0, 1, 2, 3}


def test_state_dict_round_trip(env):
    a = tiny(env)
    a.update_priorities(np.arange(4), np.array([0.3, 2.0, 0.1, 5.0]))
    a.sample(4)
    b = tiny(env, total_updates=3)
    b.load_state_dict(a.state_dict())
    assert (b.max_priority, b.n_sampled, b.beta) == (a.max_priority, a.n_sampled, a.beta)
    x, y = a.sample(64), b.sample(64)
    np.testing.assert_array_equal(x.indices, y.indices)
    np.testing.assert_array_equal(x.weights, y.weights)


def test_trainer_wires_priorities_weights_and_beta(tmp_path):
    """Through the real training loop: TD refreshes priorities, beta follows the run's planned updates."""
    overrides = {"episodes": 4, "max_episode_steps": 10, "eval_episodes": 2, "eval_interval": 2}
    cfg = load_config("per", 3, overrides | {"updates_per_episode": 5, "batch_size": 16})
    trainer = Trainer(cfg)
    assert isinstance(trainer.buffer, PrioritizedReplayBuffer) and trainer.buffer.total_updates == 20
    for _ in range(3):
        trainer.step_episode()
    buf = trainer.buffer
    assert not np.allclose(buf.tree.values[: len(buf)], buf.tree.values[0])  # priorities moved off the init
    row = trainer.train_rows[-1]
    assert row["per_beta"] == pytest.approx(linear_beta(row["updates"] - 1, 20, 0.4, 1.0))
    assert 0 < row["per_weight_mean"] <= 1 and row["per_weight_max"] == 1.0
    trainer.eval_envs.close()
