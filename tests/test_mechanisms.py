"""The one-factor mechanism buffers against brute force: HER 'final' relabeled at sampling time, and the
reservoir (Vitter's Algorithm R) over core's store-both entries."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from rollouts import random_episode
from scipy import stats

from agents import FinalSampleReplayBuffer, ReservoirReplayBuffer
from study import envs

T = 12


@pytest.fixture(scope="module")
def fetch(env):
    """The shared FetchReach env (conftest.py); episodes here are at most T steps."""
    return env


@pytest.fixture(scope="module")
def episodes(fetch):
    """Random-action FetchReach episodes of length L in 5..T: obs (L+1, 10), ag (L+1, 3), goal (3,), action (L, 4)
    and the env's own step rewards (L,), all float32."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(14):
        L = int(rng.integers(5, T + 1))
        obs, ag, goal, acts, rews = random_episode(fetch, L, seed=200 + i)
        out.append(
            {
                k: v.astype(np.float32)
                for k, v in zip(("obs", "ag", "goal", "action", "reward"), (obs, ag, goal, acts, rews), strict=True)
            }
        )
    return out


def add(buf, ep: dict, i: int) -> np.ndarray:
    return buf.add_episode(ep["obs"], ep["ag"], ep["goal"], ep["action"], episode=i)


# -- HER 'final' at sampling time ------------------------------------------------------------------------------
def final_buffer(fetch, capacity: int, k: int = 1, seed: int = 0) -> FinalSampleReplayBuffer:
    return FinalSampleReplayBuffer(capacity, 10, 3, 4, envs.reward_fn(fetch), k=k, rng=np.random.default_rng(seed))


def test_final_sampling_against_the_episode_record(fetch, episodes):
    """Every relabeled goal is the final achieved goal of the row's own episode, its reward is the env's
    compute_reward, originals keep their goal and step reward, and no row of a partly overwritten episode is
    ever drawn (so goals never mix across episodes)."""
    buf = final_buffer(fetch, capacity=50)  # episodes wrap and get cut
    saw_partial = False
    for i, ep in enumerate(episodes):
        add(buf, ep, i)
        held = buf.episode[: buf.size]
        whole = {j for j in range(i + 1) if np.sum(held == j) == len(episodes[j]["action"])}
        saw_partial |= any(np.sum(held == j) not in (0, len(episodes[j]["action"])) for j in range(i + 1))
        batch = buf.sample(2000)
        e, t = batch.stored_episode, buf.step[batch.indices]
        assert set(np.unique(e).tolist()) <= whole
        np.testing.assert_array_equal(batch.obs, np.stack([episodes[j]["obs"][s] for j, s in zip(e, t, strict=True)]))
        np.testing.assert_array_equal(batch.desired_goal, np.stack([episodes[j]["goal"] for j in e]))
        orig, rel = ~batch.relabeled, batch.relabeled
        np.testing.assert_array_equal(batch.goal[orig], batch.desired_goal[orig])
        want_r = [episodes[j]["reward"][s] for j, s in zip(e[orig], t[orig], strict=True)]
        np.testing.assert_array_equal(batch.reward[orig], np.array(want_r, np.float32))
        final_ag = np.stack([episodes[j]["ag"][-1] for j in e[rel]])
        np.testing.assert_array_equal(batch.goal[rel], final_ag)
        next_ag = np.stack([episodes[j]["ag"][s + 1] for j, s in zip(e[rel], t[rel], strict=True)])
        want = fetch.unwrapped.compute_reward(next_ag, final_ag, None).astype(np.float32)
        np.testing.assert_array_equal(batch.reward[rel], want)
    assert saw_partial, "the test never saw a partly overwritten episode"


@pytest.mark.parametrize("k", [1, 4])
def test_final_sampling_relabels_a_binomial_share(fetch, episodes, k):
    buf = final_buffer(fetch, capacity=2000, k=k, seed=k)
    for i, ep in enumerate(episodes):
        add(buf, ep, i)
    n, p = 50_000, k / (k + 1)
    share = buf.sample(n).relabeled.mean()
    assert abs(share - p) < 4 * np.sqrt(p * (1 - p) / n)  # four binomial standard errors
    # the last transition relabeled with ag_T earns reward 0 by construction
    batch = buf.sample(n)
    last = batch.relabeled & (buf.step[batch.indices] == buf.ep_len[batch.indices] - 1)
    assert last.any() and np.all(batch.reward[last] == 0)


def test_final_sampling_stores_each_transition_once(fetch, episodes):
    buf = final_buffer(fetch, capacity=500)
    for i, ep in enumerate(episodes[:3]):
        add(buf, ep, i)
    assert buf.size == sum(len(ep["action"]) for ep in episodes[:3])
    assert not buf.relabeled[: buf.size].any()


def test_final_sampling_state_round_trip_resumes_identical_sampling(fetch, episodes):
    a = final_buffer(fetch, capacity=40, seed=3)
    for i, ep in enumerate(episodes[:6]):
        add(a, ep, i)
    b = final_buffer(fetch, capacity=40, seed=99)
    b.load_state_dict(a.state_dict())
    for name in ("goal", "reward", "indices", "relabeled"):
        np.testing.assert_array_equal(getattr(a.sample(256), name), getattr(b.sample(256), name))


# -- the reservoir ------------------------------------------------------------------------------------------------
def reservoir(fetch, capacity: int, relabel: str = "final", seed: int = 0) -> ReservoirReplayBuffer:
    return ReservoirReplayBuffer(
        capacity, 10, 3, 4, envs.reward_fn(fetch), relabel=relabel, rng=np.random.default_rng(seed)
    )


def numbered_episode(first: int, L: int) -> dict:
    """An episode whose transition t carries the unit number ``first + t`` in obs[:, 0] (other values arbitrary)."""
    obs = np.zeros((L + 1, 10), np.float32)
    obs[:-1, 0] = first + np.arange(L)
    ag = np.linspace(0, 1, (L + 1) * 3, dtype=np.float32).reshape(L + 1, 3)
    return {"obs": obs, "ag": ag, "goal": np.full(3, 0.5, np.float32), "action": np.zeros((L, 4), np.float32)}


@pytest.mark.parametrize("relabel", ["none", "final"])
def test_reservoir_holds_each_offered_transition_with_probability_slots_over_n(fetch, relabel):
    """2,000 seeded reservoirs of 8 slots, each offered N = 60 numbered transitions (12 episodes of 5): every
    transition's inclusion count is Binomial(2000, 8/60). A chi-square goodness-of-fit test over the 60 counts
    (expected 266.7 each) must not reject at the 0.1% level; with a fixed seed the outcome is deterministic."""
    slots, L, n_eps, reps = 8, 5, 12, 2000
    unit = 2 if relabel == "final" else 1
    counts = np.zeros(L * n_eps)
    for r in range(reps):
        buf = reservoir(fetch, slots * unit, relabel, seed=r)
        for i in range(n_eps):
            add(buf, numbered_episode(i * L, L), i)
            assert buf.size <= buf.capacity
        held = buf.obs[: buf.size : unit, 0].astype(int)
        assert len(set(held.tolist())) == slots  # full, no transition twice
        counts[held] += 1
    expected = reps * slots / (L * n_eps)
    assert counts.sum() == reps * slots
    assert stats.chisquare(counts, np.full_like(counts, expected)).pvalue > 1e-3
    assert np.abs(counts - expected).max() < 5 * np.sqrt(expected * (1 - slots / (L * n_eps)))


def test_reservoir_keeps_a_transition_and_its_relabeled_copy_as_a_pair(fetch, episodes):
    buf = reservoir(fetch, capacity=40, seed=5)
    for i, ep in enumerate(episodes):
        add(buf, ep, i)
    assert buf.size == 40 and buf.n_offered == sum(len(ep["action"]) for ep in episodes)
    orig, copy_ = np.arange(0, 40, 2), np.arange(1, 40, 2)
    assert not buf.relabeled[orig].any() and buf.relabeled[copy_].all()  # relabeled share exactly 0.5
    for name in ("obs", "next_obs", "action", "desired_goal", "episode", "next_achieved_goal"):
        np.testing.assert_array_equal(getattr(buf, name)[orig], getattr(buf, name)[copy_], err_msg=name)
    e = buf.episode[copy_]
    final_ag = np.stack([episodes[j]["ag"][-1] for j in e])
    np.testing.assert_array_equal(buf.goal[copy_], final_ag)
    want = fetch.unwrapped.compute_reward(buf.next_achieved_goal[copy_], final_ag, None).astype(np.float32)
    np.testing.assert_array_equal(buf.reward[copy_], want)


def test_reservoir_matches_sequential_algorithm_r(fetch):
    """The vectorized writer equals Algorithm R applied one transition at a time with the same draws (two
    transitions of one episode drawing the same slot: the later one stays)."""
    slots, L = 3, 6
    buf = reservoir(fetch, slots * 2, seed=11)
    ref = [-1] * slots
    offered = 0
    for i in range(30):
        rng = copy.deepcopy(buf.rng)  # the draws the buffer is about to make
        idx = offered + np.arange(L)
        late = idx >= slots
        draws = iter(rng.integers(0, idx[late] + 1).tolist()) if late.any() else iter(())
        for u in idx.tolist():
            if u < slots:
                ref[u] = u
            else:
                j = next(draws)
                if j < slots:
                    ref[j] = u
        offered += L
        add(buf, numbered_episode(i * L, L), i)
        assert buf.obs[0::2, 0].astype(int).tolist() == ref


def test_reservoir_state_round_trip_resumes_identically(fetch, episodes):
    a = reservoir(fetch, capacity=30, seed=2)
    for i, ep in enumerate(episodes[:7]):
        add(a, ep, i)
    b = reservoir(fetch, capacity=30, seed=77)
    b.load_state_dict(a.state_dict())
    for i, ep in enumerate(episodes[7:]):
        add(a, ep, i)
        add(b, ep, i)
    for name, v in a.state_dict()["arrays"].items():
        np.testing.assert_array_equal(v, b.state_dict()["arrays"][name], err_msg=name)
    np.testing.assert_array_equal(a.sample(100).indices, b.sample(100).indices)


def test_reservoir_of_pairs_needs_an_even_capacity(fetch):
    with pytest.raises(ValueError, match="even capacity"):
        reservoir(fetch, capacity=41)
