"""The mechanism arms: the scaled behaviour meets its entropy schedule, the temperature switch, the 2.5 cm training
reward, the frozen anchor store, the success-dependent HER share; each arm resumes exactly and trains in a lockstep
group as it trains alone."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest
import torch

from agents import AnchoredReplayBuffer, ReplayBuffer
from agents.behaviour import (
    dynamic_relabel_probability,
    matching_log_scale,
    schedule_value,
    tanh_gaussian_entropy,
)
from study import checkpoint, design, entropy_schedule, envs
from study.config import ConfigError, load_config, schedule_path
from study.entropy_schedule import median_entropy, read_schedule
from study.group import check_groupable, train_group
from study.train import Trainer, train_run

ARMS = [
    "wide_collect",
    "fixed_alpha_narrow",
    "alpha_switch",
    "reward_25mm",
    "fixed_alpha_003",
    "fixed_alpha_006",
    "fixed_alpha_01",
    "target_entropy_m2",
    "target_entropy_0",
    "buffer_5k",
    "early_anchor",
    "her_dynamic",
]
TINY = {"episodes": 8, "max_episode_steps": 20, "eval_episodes": 3, "eval_interval": 4, "updates_per_episode": 4}
OUTPUTS = ("evals.csv", "train.csv", "actor.safetensors")


def tiny(variant: str, seed: int = 5, **extra) -> object:
    return load_config(variant, seed, {**TINY, **extra})


def run_episodes(trainer: Trainer, n: int) -> None:
    for _ in range(n):
        trainer.step_episode()


# -- the behaviour's entropy ---------------------------------------------------------------------------------------
def test_the_matching_scale_meets_a_reachable_target_and_saturates_at_an_unreachable_one():
    rng = np.random.default_rng(0)
    mean = rng.normal(0, 0.3, (20, 4))
    log_std = rng.normal(-1.0, 0.3, (20, 4))
    eps = np.random.default_rng(1).standard_normal((20, 80, 4))
    ones = np.ones(4)
    for target in (-6.0, -2.0, 0.0, 1.5, 2.1):  # the largest value here is 2.19, at log c = 1
        s, h = matching_log_scale(mean, log_std, target, eps, ones)
        assert abs(h - target) < 1e-6 and abs(tanh_gaussian_entropy(mean, log_std, eps, s, ones) - h) < 1e-12
        # the rising branch: a slightly smaller scale falls short of the target
        assert tanh_gaussian_entropy(mean, log_std, eps, s - 0.01, ones) < target
    # 4 log 2 is the entropy of the uniform distribution on the action box: no tanh-Gaussian reaches it
    s, h = matching_log_scale(mean, log_std, 4 * math.log(2.0), eps, ones)
    grid = np.linspace(-8, 4, 49)
    assert h == max(tanh_gaussian_entropy(mean, log_std, eps, g, ones) for g in grid) and h < 4 * math.log(2.0)


def test_the_entropy_estimate_is_the_gaussian_entropy_where_the_squash_is_negligible():
    """With a tiny std, tanh is the identity near 0: the estimate is the Gaussian's, sum(log_std) + A/2 log(2 pi e)."""
    mean, log_std = np.zeros((1, 4)), np.full((1, 4), -6.0)
    eps = np.random.default_rng(2).standard_normal((1, 200_000, 4))
    exact = float(log_std.sum()) + 2.0 * math.log(2 * math.pi * math.e)
    assert abs(tanh_gaussian_entropy(mean, log_std, eps, 0.0, np.ones(4)) - exact) < 0.01


def test_a_schedule_is_read_by_the_fraction_of_the_run():
    values = np.arange(1.0, 501.0)  # value = episode
    assert schedule_value(values, 250, 500) == 250.0
    assert schedule_value(values, 1, 4) == 125.0 and schedule_value(values, 4, 4) == 500.0
    assert schedule_value(values, 3, 1000) == 1.5 and schedule_value(values, 1, 1000) == 1.0  # held at the start


def test_a_schedule_is_the_median_entropy_of_the_run_folders_it_is_written_from(tmp_path):
    """``python -m study.entropy_schedule`` on three freshly trained tiny runs: per episode the median of their
    train.csv behaviour entropies (the unit the arms are scaled by), readable as a schedule; another column on
    request, and a run that lacks the column is refused."""
    seeds = (1, 2, 3)
    for seed in seeds:
        cfg = tiny("core", seed, batch_size=16)  # a batch from the first episode on: an entropy at every episode
        train_run(cfg, tmp_path / "results" / "runs" / "core" / f"seed-{seed}", progress=False)
    out = tmp_path / "entropy_core.csv"
    assert entropy_schedule.main(["--variant", "core", "--results", str(tmp_path / "results"), "--out", str(out)]) == 0
    runs = [pd.read_csv(tmp_path / "results" / "runs" / "core" / f"seed-{s}" / "train.csv") for s in seeds]
    expected = np.median(np.stack([r["behaviour_entropy"].to_numpy(float) for r in runs]), axis=0)
    assert len(expected) == TINY["episodes"] and np.ptp(expected) > 0
    np.testing.assert_allclose(read_schedule(out), expected, rtol=1e-8)
    np.testing.assert_allclose(
        median_entropy([tmp_path / "results" / "runs" / "core" / "seed-1"])["entropy"], runs[0]["behaviour_entropy"]
    )
    policy = median_entropy([tmp_path / "results" / "runs" / "core" / "seed-1"], column="entropy")["entropy"]
    np.testing.assert_allclose(policy, runs[0]["entropy"])
    with pytest.raises(ConfigError, match="no column 'nope'"):
        median_entropy([tmp_path / "results" / "runs" / "core" / "seed-1"], column="nope")


SCHEDULES = {"wide_collect": "fixed_alpha", "fixed_alpha_narrow": "core", "alpha_switch": "core"}
"""Each collection arm and the variant whose median behaviour entropy it collects at."""


@pytest.mark.parametrize(("arm", "source"), SCHEDULES.items())
def test_a_committed_schedule_is_the_median_behaviour_entropy_of_its_sources_committed_runs(arm, source, tmp_path):
    """The committed schedule is what ``python -m study.entropy_schedule`` writes from the committed run folders of
    the source variant (all of the design's seeds of it, complete), and the arm's variant file names those seeds
    and the command."""
    cfg = load_config(arm)
    assert cfg.behaviour_entropy_schedule == f"ablations/schedules/entropy_{source}.csv"
    d = design.FULL
    seeds = [s for v, s in d.runs() if v == source]
    folders = [d.run_dir(source, s) for s in seeds]
    assert all((f / "run.json").is_file() for f in folders), f"the committed {source} runs are the schedule's source"
    assert len(read_schedule(schedule_path(cfg))) == load_config(source).episodes
    out = tmp_path / "schedule.csv"
    assert entropy_schedule.main(["--variant", source, "--results", str(d.results_root), "--out", str(out)]) == 0
    assert out.read_bytes() == schedule_path(cfg).read_bytes()
    text = design.variant_file(arm).read_text()
    assert "training-code version 3" in text and f"--variant {source}" in text
    assert f"seeds {', '.join(map(str, seeds))})" in text


def test_the_committed_alpha_schedule_is_the_median_alpha_of_cores_committed_runs(tmp_path):
    """wide_collect_core_alpha's temperature schedule (a new file; the entropy schedules are reused byte for byte) is
    what ``python -m study.entropy_schedule --column alpha`` writes from the committed core runs (columns
    episode,alpha), and the variant file names those seeds and the command."""
    cfg = load_config("wide_collect_core_alpha")
    assert cfg.alpha_schedule == "ablations/schedules/alpha_core.csv" and not cfg.learn_alpha
    assert cfg.behaviour_entropy_schedule == load_config("wide_collect").behaviour_entropy_schedule
    d = design.FULL
    seeds = [s for v, s in d.runs() if v == "core"]
    out = tmp_path / "alpha.csv"
    argv = ["--variant", "core", "--column", "alpha", "--results", str(d.results_root), "--out", str(out)]
    assert entropy_schedule.main(argv) == 0
    assert out.read_bytes() == schedule_path(cfg, "alpha_schedule").read_bytes()
    assert out.read_text().startswith("episode,alpha\n")
    values = read_schedule(out, "alpha")
    assert len(values) == 500 and values[0] > 0.15 and values[-1] < 0.02  # learned from 0.2 toward core's late level
    text = design.variant_file("wide_collect_core_alpha").read_text()
    assert "--variant core --column alpha" in text and f"seeds {', '.join(map(str, seeds))}," in text


@pytest.mark.parametrize(("arm", "source", "std"), [("td3_wide", "fixed_alpha", 0.40), ("td3_narrow", "core", 0.10)])
def test_td3s_noise_levels_are_the_stds_whose_pre_clip_entropy_meets_the_committed_schedules(arm, source, std):
    """The std whose 4-D pre-clip Gaussian entropy equals the schedule's mean over episodes 300-500, to two decimals,
    is the arm's level (td3_wide's constant, td3_narrow's held end); the variant file states the computation."""
    from agents.td3 import exploration_entropy

    path = design.ABLATIONS_DIR / "schedules" / f"entropy_{source}.csv"
    entropy, matched = entropy_schedule.exploration_std_for(path, 300, 500)
    assert exploration_entropy(matched, 4) == pytest.approx(entropy, abs=1e-12)
    assert round(matched, 2) == std
    cfg = load_config(arm)
    assert cfg.algorithm == "td3" and cfg.exploration_std_at(cfg.episodes) == std
    text = design.variant_file(arm).read_text()
    assert f"--exploration-std ablations/schedules/entropy_{source}.csv --window 300 500" in text
    assert f"{entropy:.4f}" in text and f"{matched:.4f}" in text


def test_the_committed_schedules_start_together_and_part():
    """Both start at the untrained policy's behaviour entropy (the same initial actor); fixed_alpha's (alpha held
    at 0.2) stays above core's (temperature learned toward -4 nats) over the second half of the run."""
    core = read_schedule(design.ABLATIONS_DIR / "schedules" / "entropy_core.csv")
    fixed = read_schedule(design.ABLATIONS_DIR / "schedules" / "entropy_fixed_alpha.csv")
    assert abs(core[0] - fixed[0]) < 0.05 and core[0] < 4 * math.log(2.0)  # below the uniform box's entropy
    assert (fixed[250:] > core[250:]).all()


@pytest.mark.parametrize(("variant", "schedule"), [("wide_collect", "fixed_alpha"), ("fixed_alpha_narrow", "core")])
def test_a_collection_arm_collects_at_its_schedules_entropy(variant, schedule):
    """A seeded short run: each episode's behaviour entropy (its own draws' log-density over 100 steps) meets the
    schedule at that fraction of the run, within 0.5 nats per episode and 0.15 nats over the 10 episodes (the
    per-episode figure is a 100-draw Monte-Carlo mean, its noise about 0.15 nats)."""
    cfg = load_config(variant, 7, {"episodes": 10, "eval_interval": 10, "eval_episodes": 2, "updates_per_episode": 5})
    assert cfg.behaviour_entropy_schedule.endswith(f"entropy_{schedule}.csv")
    t = Trainer(cfg)
    run_episodes(t, 10)
    target = np.array([schedule_value(t.entropy_schedule, e, 10) for e in range(1, 11)])
    got = np.array([r["behaviour_entropy"] for r in t.train_rows])
    scale = np.array([r["behaviour_std_scale"] for r in t.train_rows])
    assert (scale != 1.0).all()
    assert np.abs(got - target).max() < 0.5, (got, target)
    assert abs((got - target).mean()) < 0.15, (got, target)
    # the objective stays the baseline's: wide_collect learns its temperature toward -4, fixed_alpha_narrow holds 0.2
    alpha = np.array([r["alpha"] for r in t.train_rows], np.float32)
    if variant == "fixed_alpha_narrow":
        assert (alpha == np.float32(0.2)).all() and t.agent.alpha_optimizer is None
    else:
        assert (alpha != np.float32(0.2)).all() and t.agent.target_entropy == -4.0


def test_choosing_the_scale_draws_nothing_from_the_training_streams():
    """wide_collect's first episode uses core's noise draws (the same torch stream); only the std differs."""
    draws = {}
    for v in ("core", "wide_collect"):
        t = Trainer(tiny(v))
        ep = t.start_episode()
        for step in range(t.cfg.max_episode_steps):
            b = t.agent.act_behaviour(t.policy_input(ep, step)[None], ep.log_scale)
            t.record_behaviour(ep, b)
            t.env_step(ep, step, b.action[0].numpy())
        draws[v] = (ep.log_scale, torch.cat([b.eps for b in ep.draws]))
    assert draws["core"][0] == 0.0 and draws["wide_collect"][0] != 0.0
    assert torch.equal(draws["core"][1], draws["wide_collect"][1])


def test_unscaled_behaviour_figures_are_the_policys():
    """Every run logs the behaviour columns; unscaled, the scale is 1 and the entropy the policy's at its draws."""
    t = Trainer(tiny("core"))
    run_episodes(t, 2)
    row = t.train_rows[-1]
    assert row["behaviour_std_scale"] == 1.0 and np.isfinite(row["behaviour_entropy"])
    assert 0 < row["action_std"] <= 1.0


# -- the temperature switch ----------------------------------------------------------------------------------------
def test_the_temperature_is_learned_until_half_the_run_and_fixed_at_0_2_after():
    t = Trainer(tiny("alpha_switch"))
    assert t.cfg.episode_at(0.5) == 4
    run_episodes(t, 4)
    assert t.agent.alpha_optimizer is not None and t.agent.alpha_fixed_at is None
    before = np.array([r["alpha"] for r in t.train_rows if "alpha" in r], np.float32)
    assert len(before) and (before != np.float32(0.2)).all()
    run_episodes(t, 4)
    assert t.agent.alpha_optimizer is None and t.agent.alpha_fixed_at == 0.2
    after = t.train_rows[4:]
    assert all(np.float32(r["alpha"]) == np.float32(0.2) and r["alpha_loss"] == 0 for r in after)
    assert float(t.agent.alpha) == pytest.approx(0.2) and t.agent.log_alpha.item() == pytest.approx(math.log(0.2))


# -- the training reward threshold ---------------------------------------------------------------------------------
def test_the_training_reward_is_the_envs_at_2_5_cm_and_evaluation_stays_at_5_cm():
    t = Trainer(tiny("reward_25mm"))
    rng = np.random.default_rng(0)
    ag = rng.uniform(1.0, 1.1, (5000, 3))
    g = ag + rng.normal(0, 0.03, (5000, 3))
    ref = envs.make_env(20).unwrapped
    ref.distance_threshold = 0.025
    want = ref.compute_reward(ag, g, None)
    assert np.array_equal(t.reward(ag, g), want)
    d = np.linalg.norm(ag - g, axis=1)
    assert np.array_equal(want, -(d > 0.025).astype(np.float32)) and 0.1 < (want == 0).mean() < 0.9
    # the stored rewards of the buffer are the 2.5 cm ones; the eval envs keep the protocol's 5 cm
    run_episodes(t, 1)
    b = t.buffer
    n = len(b)
    dist = np.linalg.norm(b.next_achieved_goal[:n] - b.goal[:n], axis=1)
    assert np.array_equal(b.reward[:n], -(dist > 0.025).astype(np.float32))
    eval_env = t.eval_envs._batch.fast.u if t.eval_envs._batch is not None else t.eval_envs.envs[0].unwrapped
    assert eval_env.distance_threshold == 0.05 and Trainer(tiny("core")).env.unwrapped.distance_threshold == 0.05


# -- the anchor ------------------------------------------------------------------------------------------------------
def _random_episode(rng, T=10):
    obs = rng.normal(size=(T + 1, 4)).astype(np.float32)
    ag = rng.normal(size=(T + 1, 3)).astype(np.float32)
    return obs, ag, rng.normal(size=3).astype(np.float32), rng.uniform(-1, 1, (T, 2)).astype(np.float32)


def _reward(a, b):
    return -(np.linalg.norm(a - b, axis=-1) > 0.5).astype(np.float32)


def test_the_anchor_holds_the_first_episodes_frozen_and_fills_its_share_of_every_batch():
    rng = np.random.default_rng(0)
    main = ReplayBuffer(60, 4, 3, 2, _reward, "final", np.random.default_rng(1))  # 3 episodes of 2 x 10 entries
    anchor = ReplayBuffer(80, 4, 3, 2, _reward, "final", np.random.default_rng(2))
    buf = AnchoredReplayBuffer(main, anchor, anchor_episodes=4, anchor_rows=13)
    ref = ReplayBuffer(80, 4, 3, 2, _reward, "final", np.random.default_rng(3))  # what the anchor must hold
    for e in range(1, 5):
        ep = _random_episode(rng)
        buf.add_episode(*ep, e)
        ref.add_episode(*ep, e)
        assert not buf.frozen and (buf.sample(64).stored_episode <= e).all()
    frozen = {k: v.copy() for k, v in anchor.state_dict()["arrays"].items()}
    for k, v in ref.state_dict()["arrays"].items():
        np.testing.assert_array_equal(frozen[k], v, err_msg=k)
    for e in range(5, 12):
        buf.add_episode(*_random_episode(rng), e)
        assert buf.frozen and len(buf) == 60
        for _ in range(20):
            batch = buf.sample(64)
            assert len(batch.obs) == 64 and batch.weights is None
            assert (batch.stored_episode[-13:] <= 4).all()  # the anchor's rows: episodes 1-4
            assert (batch.stored_episode[:-13] >= e - 2).all()  # the main buffer's: its last 3 episodes
    for k, v in anchor.state_dict()["arrays"].items():
        np.testing.assert_array_equal(frozen[k], v, err_msg=k)  # never written after episode 4


def test_early_anchor_mixes_13_of_64_rows_from_the_first_fifth_of_the_run():
    cfg = tiny("early_anchor", episodes=10, max_episode_steps=100, eval_interval=10)
    t = Trainer(cfg)
    assert isinstance(t.buffer, AnchoredReplayBuffer) and t.buffer.anchor_episodes == 2
    assert t.buffer.anchor.capacity == 2 * 100 * 2  # every entry of episodes 1-2, stored copies included
    run_episodes(t, 2)
    assert not t.buffer.frozen
    run_episodes(t, 1)
    assert t.buffer.frozen and set(np.unique(t.buffer.anchor.episode)) == {1, 2}
    batch = t.buffer.sample(64)
    assert (batch.stored_episode[-13:] <= 2).all() and t.buffer.anchor_rows == 13
    # sampled age counts the anchor's rows
    row = t.train_rows[-1]
    assert row["sample_age_mean"] > 0


# -- the success-dependent HER share ----------------------------------------------------------------------------------
def test_the_dynamic_share_follows_the_rule_on_a_constructed_success_series():
    successes = [0] * 10 + [1] * 25 + [0, 1] * 10
    for n in range(len(successes) + 1):
        window = successes[max(0, n - 20) : n]
        want = 0.8 - 0.6 * (sum(window) / len(window)) if window else 0.8
        assert dynamic_relabel_probability(successes[:n]) == pytest.approx(want, abs=1e-15)
    assert dynamic_relabel_probability([1] * 20) == pytest.approx(0.2)


def test_her_dynamic_sets_its_buffers_share_from_the_last_20_episodes_once_per_episode():
    t = Trainer(tiny("her_dynamic"))
    run_episodes(t, 4)  # the sampling-time buffer holds a batch from episode 4 on (20 entries an episode)
    series = [0.0, 1.0, 1.0, 0.0, 1.0] * 5
    t.train_rows = [{"train_success": s} for s in series]
    t.last_success = 1.0
    t.prepare_updates()
    want = 0.8 - 0.6 * np.mean((series + [1.0])[-20:])
    assert t.buffer.relabel_p == pytest.approx(want)
    shares = [t.buffer.sample(64).relabeled.mean() for _ in range(300)]
    assert abs(np.mean(shares) - want) < 0.02


# -- configuration -----------------------------------------------------------------------------------------------------
def test_arm_options_out_of_place_are_refused_with_the_fix():
    cases = [
        ("core", {"alpha_switch_fraction": 0.5, "learn_alpha": False}, "learn_alpha is false"),
        ("core", {"anchor_rows": 5}, "only applies with 'anchor_fraction'"),
        ("core", {"her_dynamic": True}, "not relabeled at sampling time"),
        ("final_k4", {"anchor_fraction": 0.2}, "uniform FIFO store"),
        ("core", {"anchor_fraction": 0.2, "anchor_rows": 64}, "must be below batch_size"),
        ("core", {"behaviour_entropy_schedule": "ablations/schedules/nope.csv"}, "python -m study.entropy_schedule"),
        ("sb3_core", {"train_reward_threshold": 0.025}, "not available with implementation = 'sb3'"),
        ("core", {"anchor_fraction": 1.5}, "a number in (0, 1)"),
    ]
    for variant, overrides, message in cases:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
            load_config(variant, 3, overrides)


def test_the_arms_keep_cores_hash_and_are_in_the_full_design():
    assert load_config("core").config_hash() == "5433674dfa8ccdc2"  # core's hash of version 2, unchanged
    assert set(ARMS) <= set(design.FULL.variants)
    assert set(ARMS) <= set(design.available_variants())
    for arm in ARMS:
        cfg = load_config(arm)
        if cfg.behaviour_entropy_schedule:
            assert schedule_path(cfg).is_file()


# -- checkpoints and groups ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ARMS)
def test_an_arm_resumed_from_a_checkpoint_continues_identically(variant):
    """Save after 3 episodes (before the switch at 4, after the anchor froze at 2), restore into a fresh trainer:
    both continue with identical numbers and actor."""
    a = Trainer(tiny(variant))
    run_episodes(a, 3)
    blob = checkpoint.to_bytes(checkpoint.trainer_state(a, 1.0, []))
    run_episodes(a, 5)
    b = Trainer(tiny(variant))  # after a is done: both use torch's global generator
    checkpoint.restore(b, checkpoint.from_storable(torch.load(io.BytesIO(blob), weights_only=True)))
    run_episodes(b, 5)
    assert a.evals_bytes() == b.evals_bytes() and a.train_bytes() == b.train_bytes()
    for (k, x), y in zip(a.agent.actor.state_dict().items(), b.agent.actor.state_dict().values(), strict=True):
        assert torch.equal(x, y), k


def test_alpha_switch_resumed_after_the_switch_keeps_its_temperature_fixed():
    a = Trainer(tiny("alpha_switch"))
    run_episodes(a, 6)
    blob = checkpoint.to_bytes(checkpoint.trainer_state(a, 1.0, []))
    run_episodes(a, 2)
    b = Trainer(tiny("alpha_switch"))
    checkpoint.restore(b, checkpoint.from_storable(torch.load(io.BytesIO(blob), weights_only=True)))
    assert b.agent.alpha_optimizer is None and b.agent.alpha_fixed_at == 0.2
    run_episodes(b, 2)
    assert a.train_bytes() == b.train_bytes()


def test_a_lockstep_group_of_the_arms_writes_what_each_writes_alone(tmp_path):
    runs = [(v, 3) for v in ARMS] + [("core", 3)]
    cfgs = [load_config(v, s, {**TINY, "episodes": 6, "eval_interval": 2}) for v, s in runs]
    check_groupable(cfgs)  # every arm shares core's group key
    grouped = [tmp_path / "group" / c.variant for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for c, g in zip(cfgs, grouped, strict=True):
        alone = tmp_path / "alone" / c.variant
        train_run(c, alone, progress=False)
        for name in OUTPUTS:
            assert (alone / name).read_bytes() == (g / name).read_bytes(), (c.variant, name)
