"""HER 'future' sampling on real FetchReach episodes, checked against an independent record of each episode."""

import numpy as np
import pytest
from rollouts import random_episode

from agents import FutureReplayBuffer
from study import envs

T = 12


@pytest.fixture(scope="module")
def episodes(env):
    """Random-action episodes of varying length L in 5..T: dicts with obs (L+1, 10), ag (L+1, 3), goal (3,),
    action (L, 4) and the env's own step rewards (L,)."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(14):
        L = int(rng.integers(5, T + 1))
        obs, ag, goal, acts, rews = random_episode(env, L, seed=100 + i)
        f32 = np.float32
        out.append(
            {
                "obs": obs.astype(f32),
                "ag": ag.astype(f32),
                "goal": goal.astype(f32),
                "action": acts.astype(f32),
                "reward": rews.astype(f32),
            }
        )
    return out


def make(env, capacity: int, k: int = 4, seed: int = 0) -> FutureReplayBuffer:
    return FutureReplayBuffer(capacity, 10, 3, 4, envs.reward_fn(env), k=k, rng=np.random.default_rng(seed))


def add(buf: FutureReplayBuffer, ep: dict, i: int) -> np.ndarray:
    return buf.add_episode(ep["obs"], ep["ag"], ep["goal"], ep["action"], episode=i)


def fully_present(buf: FutureReplayBuffer, episodes: list[dict], i: int) -> bool:
    """Ground truth without the buffer's metadata: all L transitions of episode i are still stored, in order."""
    pos = np.flatnonzero(buf.episode[: buf.size] == i)
    if len(pos) != len(episodes[i]["action"]):
        return False
    rows = buf.obs[pos]
    return any(np.array_equal(np.roll(rows, -s, axis=0), episodes[i]["obs"][:-1]) for s in range(len(pos)))


def test_samples_against_the_episode_record(env, episodes):
    buf = make(env, capacity=50)  # not a multiple of any episode length: episodes wrap and get cut
    n_checked_partial = 0
    for i, ep in enumerate(episodes):
        add(buf, ep, i)
        present = {j for j in range(i + 1) if fully_present(buf, episodes, j)}
        batch = buf.sample(2000)
        e = batch.stored_episode
        t = buf.step[batch.indices]

        # no sample comes from an episode that is partly (or wholly) overwritten
        assert set(np.unique(e).tolist()) <= present
        partial = [j for j in range(i + 1) if j not in present and np.any(buf.episode[: buf.size] == j)]
        n_checked_partial += len(partial)
        assert len(buf) == buf.size - sum(int(np.sum(buf.episode[: buf.size] == j)) for j in partial)

        # the sampled row is transition t of its own episode
        obs_true = np.stack([episodes[j]["obs"][s] for j, s in zip(e, t, strict=True)])
        np.testing.assert_array_equal(batch.obs, obs_true)

        # originals keep the episode's goal and the env's own step reward
        orig = ~batch.relabeled
        np.testing.assert_array_equal(batch.goal[orig], batch.desired_goal[orig])
        r_env = np.array([episodes[j]["reward"][s] for j, s in zip(e[orig], t[orig], strict=True)])
        np.testing.assert_array_equal(batch.reward[orig], r_env)

        # relabeled goals: ag_{t'} of the same episode with t < t' <= L (the achieved goal after step t counts)
        rel = np.flatnonzero(batch.relabeled)
        for r in rel:
            ag = episodes[e[r]]["ag"]
            match = np.flatnonzero(np.all(ag == batch.goal[r], axis=1))
            L = len(ag) - 1
            assert np.any((match >= t[r] + 1) & (match <= L)), "relabeled goal is not a future achieved goal"
        # rewards of relabeled rows equal the real env's compute_reward(ag_{t+1}, g')
        next_ag = np.stack([episodes[j]["ag"][s + 1] for j, s in zip(e[rel], t[rel], strict=True)])
        want = env.unwrapped.compute_reward(next_ag, batch.goal[rel], None)
        np.testing.assert_array_equal(batch.reward[rel], want.astype(np.float32))
        np.testing.assert_array_equal(batch.desired_goal, np.stack([episodes[j]["goal"] for j in e]))
    assert n_checked_partial > 0, "the test never saw a partly overwritten episode"


def test_relabel_fraction_and_future_offsets(env, episodes):
    buf = make(env, capacity=2000, k=4)
    for i, ep in enumerate(episodes):
        add(buf, ep, i)
    batch = buf.sample(50_000)
    frac = batch.relabeled.mean()
    assert abs(frac - 0.8) < 0.01  # sd = sqrt(0.16 / 50000) = 0.0018
    # the future step t' is uniform on {t+1, ..., L}: for the last transition it is always L,
    # for the first its mean is (L + 2) / 2
    e, t = batch.stored_episode, buf.step[batch.indices]
    L = buf.ep_len[batch.indices]
    rel = batch.relabeled
    t_future = np.array(
        [
            np.flatnonzero(np.all(episodes[j]["ag"] == g, axis=1)).max()
            for j, g in zip(e[rel], batch.goal[rel], strict=True)
        ]
    )
    last = t[rel] == L[rel] - 1
    np.testing.assert_array_equal(t_future[last], L[rel][last])
    first = t[rel] == 0
    offset = (t_future[first] - 1) / (L[rel][first] - 1)  # uniform on {0, 1/(L-1), ..., 1}
    assert abs(offset.mean() - 0.5) < 0.02  # sd of the mean is about 0.005
    # ag_{t+1} is among the future goals (inclusive convention): those rows have reward 0 by construction
    at_next = t_future == t[rel] + 1
    assert at_next.any() and np.all(batch.reward[rel][at_next] == 0)
    # k = 1 relabels half
    buf1 = make(env, capacity=2000, k=1)
    for i, ep in enumerate(episodes):
        add(buf1, ep, i)
    assert abs(buf1.sample(50_000).relabeled.mean() - 0.5) < 0.01


def test_stores_originals_only_with_episode_metadata(env, episodes):
    buf = make(env, capacity=500)
    for i, ep in enumerate(episodes[:3]):
        pos = add(buf, ep, i)
        L = len(ep["action"])
        np.testing.assert_array_equal(buf.step[pos], np.arange(L))
        assert np.all(buf.ep_start[pos] == pos[0]) and np.all(buf.ep_len[pos] == L)
    assert not buf.relabeled[: buf.size].any()
    np.testing.assert_array_equal(buf.goal[: buf.size], buf.desired_goal[: buf.size])
    assert buf.size == sum(len(ep["action"]) for ep in episodes[:3])


def test_state_dict_round_trip_resumes_identical_sampling(env, episodes):
    a = make(env, capacity=40, seed=3)
    for i, ep in enumerate(episodes[:6]):
        add(a, ep, i)
    b = make(env, capacity=40, seed=99)
    b.load_state_dict(a.state_dict())
    assert (b.n_stale, b.next_uid, len(b)) == (a.n_stale, a.next_uid, len(a))
    for name in ("goal", "reward", "indices", "relabeled"):
        np.testing.assert_array_equal(getattr(a.sample(256), name), getattr(b.sample(256), name))
