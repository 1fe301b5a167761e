"""The 'final' HER buffer on real FetchReach transitions."""

import numpy as np
import torch
from rollouts import random_episode

from agents import ReplayBuffer
from study import envs


def rollout(env, T: int, seed: int):
    """A random-action episode: obs (T+1, 10), achieved (T+1, 3), goal (3,), actions (T, 4), env rewards (T,)."""
    return random_episode(env, T, seed)


def make_buffer(env, capacity: int, relabel: str = "final") -> ReplayBuffer:
    return ReplayBuffer(capacity, 10, 3, 4, envs.reward_fn(env), relabel=relabel, rng=np.random.default_rng(0))


def test_rewards_equal_env_compute_reward_and_env_step_rewards(env):
    buf = make_buffer(env, 1000)
    obs, ag, goal, acts, rews = rollout(env, 20, seed=5)
    buf.add_episode(obs, ag, goal, acts, episode=1)
    assert len(buf) == 40
    orig = ~buf.relabeled[:40]
    # original rows: the reward the env itself returned at each step
    np.testing.assert_array_equal(buf.reward[:40][orig], rews.astype(np.float32))
    # every row: compute_reward(achieved_goal_{t+1}, goal) of the env
    expected = env.unwrapped.compute_reward(buf.next_achieved_goal[:40], buf.goal[:40], None)
    np.testing.assert_array_equal(buf.reward[:40], expected)
    # the final step of the relabeled copy reaches its own goal
    assert buf.reward[39] == 0.0


def test_final_goal_is_last_achieved_goal(env):
    buf = make_buffer(env, 1000)
    obs, ag, goal, acts, _ = rollout(env, 20, seed=6)
    buf.add_episode(obs, ag, goal, acts, episode=1)
    rel = buf.relabeled[:40]
    assert rel.sum() == 20
    np.testing.assert_array_equal(buf.goal[:40][rel], np.broadcast_to(ag[-1].astype(np.float32), (20, 3)))
    np.testing.assert_array_equal(buf.goal[:40][~rel], np.broadcast_to(goal.astype(np.float32), (20, 3)))
    np.testing.assert_array_equal(buf.obs[:20], obs[:-1].astype(np.float32))
    np.testing.assert_array_equal(buf.next_obs[:20], obs[1:].astype(np.float32))
    np.testing.assert_array_equal(buf.action[20:40], acts.astype(np.float32))
    np.testing.assert_array_equal(buf.desired_goal[:40], np.broadcast_to(goal.astype(np.float32), (40, 3)))


def test_buffer_wraps_when_full(env):
    buf = make_buffer(env, 100)  # 2.5 episodes of 40 entries
    episodes = [rollout(env, 20, seed=s) for s in range(3)]
    for i, (obs, ag, goal, acts, _) in enumerate(episodes, start=1):
        buf.add_episode(obs, ag, goal, acts, episode=i)
    assert len(buf) == 100 and buf.pos == 20
    # episode 1 filled 0..39 and episode 2 40..79; episode 3 wrote 80..99, then wrapped onto 0..19
    assert (buf.episode[80:100] == 3).all() and (buf.episode[:20] == 3).all()
    assert (buf.episode[20:40] == 1).all() and (buf.episode[40:80] == 2).all()
    obs3 = episodes[2][0].astype(np.float32)
    np.testing.assert_array_equal(buf.obs[80:100], obs3[:-1])  # originals of episode 3
    assert buf.relabeled[:20].all() and not buf.relabeled[80:100].any()


def test_no_her_stores_originals_only(env):
    buf = make_buffer(env, 1000, relabel="none")
    obs, ag, goal, acts, _ = rollout(env, 20, seed=7)
    buf.add_episode(obs, ag, goal, acts, episode=1)
    assert len(buf) == 20 and not buf.relabeled[:20].any()


def test_uniform_sampling_covers_filled_part_only(env):
    buf = make_buffer(env, 1000)
    obs, ag, goal, acts, _ = rollout(env, 20, seed=8)
    buf.add_episode(obs, ag, goal, acts, episode=1)
    b = buf.sample(4000)
    assert b.indices.min() == 0 and b.indices.max() == 39
    counts = np.bincount(b.indices, minlength=40)
    assert counts.min() > 50  # ~100 each
    assert b.obs.shape == (4000, 10) and b.goal.shape == (4000, 3) and b.reward.shape == (4000,)
    assert b.obs.dtype == np.float32


def test_state_dict_roundtrip_restores_sampling(env):
    buf = make_buffer(env, 200)
    obs, ag, goal, acts, _ = rollout(env, 20, seed=9)
    buf.add_episode(obs, ag, goal, acts, episode=1)
    state = buf.state_dict()
    first = buf.sample(16).indices
    other = make_buffer(env, 200)
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.sample(16).indices, first)
    torch.testing.assert_close(torch.from_numpy(other.obs), torch.from_numpy(buf.obs))
