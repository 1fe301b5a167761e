"""The fast FetchReach step is bit-identical to the env's own step and observation."""

from __future__ import annotations

import numpy as np
import pytest

from study.envs import PAPER_SLIDE, make_env
from study.fastobs import FastFetch, supports


def _lockstep(slide=None, episodes: int = 6, steps: int = 100, dtype=np.float32, seed: int = 0) -> int:
    """Step a stock env and a fast env side by side with the same actions; return the steps compared."""
    ref, env = make_env(steps, slide), make_env(steps, slide)
    fast = FastFetch(env, steps)
    rng = np.random.default_rng(seed)
    compared = 0
    for ep in range(episodes):
        o, _ = ref.reset(seed=1000 + ep)
        fo, fag, fdg = fast.reset(seed=1000 + ep)
        assert np.array_equal(o["observation"], fo)
        assert np.array_equal(o["achieved_goal"], fag)
        assert np.array_equal(o["desired_goal"], fdg)
        for t in range(steps):
            # actions beyond the bounds too, so that the clip is exercised
            a = rng.uniform(-1.3, 1.3, 4).astype(dtype)
            o, r, term, trunc, info = ref.step(a)
            fo, fag, fr, fs = fast.step(a)
            assert np.array_equal(o["observation"], fo), (ep, t)
            assert np.array_equal(o["achieved_goal"], fag), (ep, t)
            assert fo.dtype == o["observation"].dtype and fag.dtype == o["achieved_goal"].dtype
            assert r == fr and type(r) is type(fr)
            assert info["is_success"] == fs
            assert trunc == fast.truncated and not term
            # the env's own observation function agrees on the fast env's state
            own = env.unwrapped._get_obs()
            assert np.array_equal(own["observation"], fo)
            compared += 1
        # the simulator states themselves agree, not just what the observation shows
        assert np.array_equal(ref.unwrapped.data.qpos, env.unwrapped.data.qpos)
        assert np.array_equal(ref.unwrapped.data.qvel, env.unwrapped.data.qvel)
        assert np.array_equal(ref.unwrapped.data.mocap_pos, env.unwrapped.data.mocap_pos)
        assert np.array_equal(ref.unwrapped.data.qacc_warmstart, env.unwrapped.data.qacc_warmstart)
    return compared


def test_fast_step_is_bit_identical_over_steps_and_resets():
    assert _lockstep(episodes=8) == 800


def test_fast_step_with_float64_actions():
    _lockstep(episodes=2, dtype=np.float64, seed=1)


def test_fast_step_on_the_paper_slide_env():
    _lockstep(PAPER_SLIDE, episodes=2, seed=2)


def test_fast_step_rejects_wrong_action_shape():
    fast = FastFetch(make_env(10), 10)
    fast.reset(seed=0)
    with pytest.raises(ValueError):
        fast.step(np.zeros(3, np.float32))


def test_supports_only_what_it_reproduces():
    import gymnasium as gym

    assert supports(make_env(10))
    push = gym.make("FetchPush-v4")
    assert not supports(push)
    with pytest.raises(ValueError):
        FastFetch(push)


def test_training_and_evaluation_identical_with_and_without_the_fast_path(tmp_path, monkeypatch):
    from study import fastobs
    from study.config import load_config
    from study.train import train_run

    tiny = {"episodes": 3, "eval_episodes": 4, "eval_interval": 1, "max_episode_steps": 30, "updates_per_episode": 5}
    outs = {}
    for enabled in (True, False):
        monkeypatch.setattr(fastobs, "ENABLED", enabled)
        outs[enabled] = tmp_path / str(enabled)
        train_run(load_config("core", 5, tiny), outs[enabled], progress=False)
    for name in ("evals.csv", "train.csv", "actor.safetensors"):
        assert (outs[True] / name).read_bytes() == (outs[False] / name).read_bytes(), name


def test_batched_evaluation_identical_to_separate_envs(monkeypatch):
    """BatchFetch (one model, one MjData per episode, resets restored from the first) sees exactly what 12 stock
    envs stepped by env.step see, evaluation after evaluation, down to the simulator state at the last step."""
    from study import fastobs
    from study.envs import EvalEnvs, test_seeds

    w = np.random.default_rng(3).normal(size=(13, 4))

    def recording_policy(log, evaluation):
        def policy(x):
            log.append(x.copy())
            return np.tanh(x @ w * (3.0 + evaluation)).astype(np.float32)  # varied actions, saturating at times

        return policy

    seen, results, states = {}, {}, {}
    for enabled in (True, False):
        monkeypatch.setattr(fastobs, "ENABLED", enabled)
        ev = EvalEnvs(test_seeds(9, 12), max_episode_steps=100)
        assert (ev._batch is not None) == enabled
        seen[enabled], results[enabled], states[enabled] = [], [], []
        for k in range(3):  # three evaluations: the later resets restore the first one's states
            results[enabled].append(ev.run(recording_policy(seen[enabled], k)))
            datas = ev._batch.datas if enabled else [env.unwrapped.data for env in ev.envs]
            states[enabled].append([(d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy()) for d in datas])
        ev.close()
    assert len(seen[True]) == len(seen[False]) == 300
    for a, b in zip(seen[True], seen[False], strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(results[True], results[False], strict=True):
        assert np.array_equal(a.successes, b.successes)
        assert np.array_equal(a.final_distances, b.final_distances)
    for fast_eval, stock_eval in zip(states[True], states[False], strict=True):
        for fast_state, stock_state in zip(fast_eval, stock_eval, strict=True):
            assert all(np.array_equal(x, y) for x, y in zip(fast_state, stock_state, strict=True))
    assert not np.array_equal(results[True][0].final_distances, results[True][1].final_distances)


def test_batched_resets_are_the_env_resets(monkeypatch):
    """A restored reset is the env's reset: the same observation, and the same state mj_step reads."""
    import mujoco

    from study.envs import test_seeds
    from study.fastobs import BatchFetch

    seeds = test_seeds(4, 5)
    batch = BatchFetch(make_env(100), len(seeds))
    first = batch.reset(seeds)
    batch.step(np.ones((len(seeds), 4), np.float32))  # the episodes move away from their resets
    again = batch.reset(seeds)
    ref = FastFetch(make_env(100))
    size = mujoco.mj_stateSize(ref.model, BatchFetch.STATE)
    for i, s in enumerate(seeds):
        o = ref.reset(seed=s)
        for k in range(3):
            assert np.array_equal(first[k][i], o[k]) and np.array_equal(again[k][i], o[k])
        want, got = np.empty(size), np.empty(size)
        mujoco.mj_getState(ref.model, ref.data, want, BatchFetch.STATE)
        mujoco.mj_getState(ref.model, batch.datas[i], got, BatchFetch.STATE)
        assert np.array_equal(want, got)
        assert np.array_equal(ref.data.site_xpos, batch.datas[i].site_xpos)
    with pytest.raises(ValueError, match="one seed per episode"):
        batch.reset(seeds[:2])
