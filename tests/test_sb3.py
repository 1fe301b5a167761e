"""The sb3 variants: Stable-Baselines3's SAC + HER under this protocol, written as a run folder like any other.

Tests that train need the bench extra and are skipped without it; the config, input-order and scheduling tests
run everywhere.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pandas as pd
import pytest

from study import design, sb3, schedule, schema
from study.config import TRAINING_CODE_VERSION, ConfigError, load_config
from study.runs import EVAL_COLUMNS, TRAIN_COLUMNS, validate_run

NEEDS_SB3 = f"needs the bench extra: {sb3.INSTALL}"
TINY = {
    "episodes": 4,
    "max_episode_steps": 20,
    "updates_per_episode": 3,
    "eval_interval": 2,
    "eval_episodes": 5,
}
"""A short sb3_core run: 4 episodes of 20 steps, 3 updates each, 5 test episodes at episodes 0, 2 and 4."""


def tiny_cfg(seed: int = 10, **overrides):
    return load_config("sb3_core", seed, {**TINY, **overrides})


# -- config --------------------------------------------------------------------------------------------------------
def test_sb3_core_is_final_k1_trained_by_sb3_with_the_protocol_settings():
    cfg = load_config("sb3_core", 42)
    other = load_config("final_k1", 42)
    assert cfg.implementation == "sb3"
    assert dataclasses.replace(cfg, implementation="ours", variant="final_k1", description="") == dataclasses.replace(
        other, description=""
    )
    kw = sb3.sb3_kwargs(cfg)
    assert kw == {
        "learning_rate": 3e-4,
        "buffer_size": 10_000,
        "learning_starts": 0,
        "batch_size": 64,
        "tau": 0.005,
        "gamma": 0.99,
        "train_freq": (1, "episode"),
        "gradient_steps": 100,
        "ent_coef": "auto_0.2",
        "target_entropy": "auto",
        "policy_kwargs": {"net_arch": [256, 256]},
        "seed": 42,
        "verbose": 0,
        "replay_buffer_kwargs": {"goal_selection_strategy": "final", "n_sampled_goal": 1},
    }
    assert cfg.config_hash() != other.config_hash()


def as_sb3(variant: str, **overrides):
    """The config of ``variant`` (seed 3) as if it asked for implementation = "sb3"."""
    return dataclasses.replace(load_config(variant, 3, overrides or None), implementation="sb3")


@pytest.mark.parametrize(
    ("cfg", "keys"),
    [
        (lambda: as_sb3("core"), 'her = "final" with her_sampling = false'),
        (lambda: as_sb3("per"), "'prioritized'"),
        (lambda: as_sb3("reservoir"), "'buffer_policy'"),
        (lambda: as_sb3("sb3_core", actor_lr=1e-3), "actor_lr = 0.001, critic_lr = 0.0003, alpha_lr = 0.0003"),
        (lambda: as_sb3("sb3_core", alpha_lr=1e-3), "alpha_lr = 0.001"),
    ],
    ids=["stored-copies", "prioritized", "reservoir", "actor_lr", "alpha_lr"],
)
def test_sb3_configs_that_sb3_cannot_train_are_refused_with_the_keys(cfg, keys):
    with pytest.raises(ConfigError) as e:
        sb3.check_sb3_config(cfg())
    assert keys in str(e.value) and 'implementation = "sb3"' in str(e.value)


def test_a_fixed_temperature_is_a_fixed_ent_coef():
    cfg = as_sb3("sb3_core", learn_alpha=False)
    assert sb3.sb3_kwargs(cfg)["ent_coef"] == 0.2
    sb3.check_sb3_config(dataclasses.replace(cfg, alpha_lr=1.0))  # no temperature optimizer: its rate is unused


def test_future_maps_to_sb3_future():
    cfg = dataclasses.replace(load_config("future_k4", 3), implementation="sb3")
    assert sb3.her_settings(cfg) == {"goal_selection_strategy": "future", "n_sampled_goal": 4}


def test_without_the_extra_the_error_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import then raises ImportError
    with pytest.raises(sb3.SB3MissingError, match="pip install -c requirements.lock -r requirements-bench.lock"):
        sb3.require_sb3()


def test_an_sb3_run_without_the_extra_fails_before_writing_anything(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(sb3.SB3MissingError, match="requirements-bench.lock"):
        sb3.train_run(tiny_cfg(), tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []


# -- inputs ------------------------------------------------------------------------------------------------------
def test_sb3_inputs_put_achieved_goal_desired_goal_observation_in_that_order():
    obs = np.arange(10, dtype=np.float32)[None] + 100  # (1, 10): the gripper position is obs[:3]
    goal = np.array([[7.0, 8.0, 9.0]], np.float32)
    x = np.concatenate([obs, goal], axis=1)
    got = sb3.sb3_inputs(x, 16)
    assert got.shape == (1, 16)
    np.testing.assert_array_equal(got[0], [100, 101, 102, 7, 8, 9, *range(100, 110)])


def test_fetchreach_achieved_goal_is_the_first_three_observation_entries(env):
    o, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert np.array_equal(o["achieved_goal"], o["observation"][:3])
        o, *_ = env.step(rng.uniform(-1, 1, 4))


# -- scheduling ----------------------------------------------------------------------------------------------------
def sb3_design(tmp_path):
    return design.Design(
        name="sb3-test",
        variants=("core", "sb3_core"),
        seeds=(3, 10),
        results_root=tmp_path,
        report_dir=tmp_path / "report",
        overrides=TINY,
    )


def test_sb3_runs_train_alone_and_are_listed_without_the_extra(tmp_path, monkeypatch):
    d = sb3_design(tmp_path)
    states = schedule.plan(d)
    groups = schedule.plan_groups(d, states)
    assert sorted(len(g) for g in groups) == [1, 1, 2]  # the two core seeds together, each sb3 run alone
    assert all(g[0].variant == "sb3_core" for g in groups if len(g) == 1)
    monkeypatch.setattr(sb3, "sb3_available", lambda: False)
    assert [s.key for s in schedule.needs_extra(d, states)] == ["sb3_core/seed-3", "sb3_core/seed-10"]
    monkeypatch.setattr(sb3, "sb3_available", lambda: True)
    assert schedule.needs_extra(d, states) == []


def test_a_study_without_the_extra_skips_the_sb3_runs_and_does_not_fail(tmp_path, monkeypatch, capsys):
    d = dataclasses.replace(sb3_design(tmp_path), variants=("sb3_core",))
    monkeypatch.setattr(sb3, "sb3_available", lambda: False)
    result = schedule.run_study(d, jobs=1, progress=False)
    err = capsys.readouterr().err
    assert result.exit_code == 0 and result.trained == [] and result.report is None
    for seed in d.seeds:
        assert f"sb3_core/seed-{seed}: needs the bench extra: {sb3.INSTALL}" in err
    assert "report: skipped because 2 runs need the bench extra" in err


# -- runs (need Stable-Baselines3) -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """Two tiny sb3_core runs with seed 10 through study.train.train_run, and their config."""
    pytest.importorskip("stable_baselines3", reason=NEEDS_SB3)
    from study.train import train_run

    cfg = tiny_cfg()
    folders = [tmp_path_factory.mktemp(f"sb3-{i}") for i in range(2)]
    results = [train_run(cfg, f, progress=False) for f in folders]
    return cfg, folders, results


def test_two_runs_with_the_same_seed_write_byte_identical_csvs(tiny_runs):
    _, (a, b), _ = tiny_runs
    for name in ("evals.csv", "train.csv", "actor.safetensors"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_another_seed_gives_other_numbers(tiny_runs, tmp_path):
    from study.train import train_run

    cfg, (a, _), _ = tiny_runs
    train_run(dataclasses.replace(cfg, seed=11), tmp_path, progress=False)
    assert (tmp_path / "train.csv").read_bytes() != (a / "train.csv").read_bytes()


def test_the_run_folder_has_the_schema_of_every_run_and_validates(tiny_runs):
    cfg, (folder, _), _ = tiny_runs
    assert tuple(pd.read_csv(folder / "evals.csv").columns) == EVAL_COLUMNS
    assert tuple(pd.read_csv(folder / "train.csv").columns) == TRAIN_COLUMNS
    assert validate_run(folder, cfg.config_hash(), cfg.n_evaluations) == []
    evals = pd.read_csv(folder / "evals.csv")
    assert evals["episode"].tolist() == [0, 2, 4] and evals["env_steps"].tolist() == [0, 40, 80]
    train = pd.read_csv(folder / "train.csv")
    assert train["updates"].tolist() == [3, 6, 9, 12]  # updates after every episode, from the first on
    assert train["buffer_fill"].tolist() == [20, 40, 60, 80]  # one entry per transition
    assert (train["relabeled_frac"] == 0.5).all()  # SB3 relabels exactly half of each batch
    empty = ["sample_age_mean", "sample_age_p90", "relabel_goal_dist", "per_weight_mean", "per_weight_max", "per_beta"]
    empty += ["behaviour_entropy", "action_std", "behaviour_std_scale"]  # SB3 collects without our behaviour's probe
    assert train[empty].isna().all().all()
    filled = [c for c in schema.train().required(TRAINING_CODE_VERSION) if c not in empty]
    assert train[filled].notna().all().all()


def test_the_instruments_change_nothing_sb3_computes_and_eval_goals_agree_with_evals(tiny_runs, tmp_path):
    from study.instruments import EVAL_FIGURES, TRAIN_FIGURES
    from study.train import train_run

    cfg, (folder, _), _ = tiny_runs
    train_run(cfg, tmp_path, progress=False, instruments=False)
    for name, new in (("train.csv", TRAIN_FIGURES), ("evals.csv", EVAL_FIGURES)):
        on, off = pd.read_csv(folder / name), pd.read_csv(tmp_path / name)
        old = [c for c in on.columns if c not in new]
        assert on[old].equals(off[old]) and off[list(new)].isna().all().all() and on[list(new)].notna().all().all()
    assert (folder / "actor.safetensors").read_bytes() == (tmp_path / "actor.safetensors").read_bytes()
    assert not (tmp_path / "eval_goals.csv").exists()
    goals = pd.read_csv(folder / "eval_goals.csv").groupby("episode")
    evals = pd.read_csv(folder / "evals.csv")
    assert goals.ngroups == len(evals) and (goals.size() == cfg.eval_episodes).all()
    np.testing.assert_allclose(goals["final_distance"].mean(), evals["mean_final_distance"], rtol=1e-8)
    success = goals["final_distance"].apply(lambda d: (d < 0.05).mean()).to_numpy()
    np.testing.assert_array_equal(success, evals["success_rate"].to_numpy())


def test_run_json_records_the_implementation_and_the_sb3_version(tiny_runs):
    from importlib import metadata

    cfg, (folder, _), _ = tiny_runs
    meta = json.loads((folder / "run.json").read_text())
    assert meta["complete"] is True and meta["status"] == "complete"
    assert meta["implementation"] == "sb3" == meta["config"]["implementation"]
    assert meta["config_hash"] == cfg.config_hash()
    assert meta["packages"]["stable-baselines3"] == metadata.version("stable-baselines3")
    assert meta["sb3_settings"]["learning_starts"] == 0
    assert meta["sb3_settings"]["replay_buffer_class"] == "HerReplayBuffer"
    assert len(meta["timings"]["eval_wall_s"]) == cfg.n_evaluations


def test_play_reproduces_the_last_evaluation_exactly(tiny_runs):
    from study.play import play

    _, (folder, _), _ = tiny_runs
    last = pd.read_csv(folder / "evals.csv").iloc[-1]
    res = play(folder)
    assert res.success_rate == last["success_rate"]
    text = f"{float(res.final_distances.mean()):.9g}"
    header, *_, row = (folder / "evals.csv").read_text().splitlines()
    assert text == row.split(",")[header.split(",").index("mean_final_distance")]


def test_the_shipped_actor_is_sb3s_actor_bit_for_bit():
    pytest.importorskip("stable_baselines3", reason=NEEDS_SB3)
    import torch

    from agents.networks import Actor

    trainer = sb3.SB3Trainer(tiny_cfg())
    model = trainer.model
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # weights unlike a fresh init's, so that a swapped layer would show
        for p in model.actor.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.3)
    act = model.action_space
    actor = Actor(16, 4, (256, 256), act.low.tolist(), act.high.tolist())
    actor.load_state_dict(sb3.actor_weights(model), strict=True)
    for n in (1, 5, 100):
        x = torch.randn(n, 13, generator=g)
        with torch.no_grad():
            theirs = model.actor(sb3.obs_dict(x, 3), deterministic=True)
            ours = actor.deterministic(torch.from_numpy(sb3.sb3_inputs(x.numpy(), 16)))
        assert torch.equal(theirs, ours)
    trainer.eval_envs.close()


def test_the_probe_reads_what_sb3_logs():
    """The per-update alpha and log pi the probe records give back SB3's own logged means."""
    pytest.importorskip("stable_baselines3", reason=NEEDS_SB3)
    trainer = sb3.SB3Trainer(tiny_cfg(episodes=2, eval_interval=2))
    probe, checked = trainer.probe, []
    figures = probe.episode_figures

    def checking(n_updates, target_entropy):
        steps = np.array([s.numpy() for s in probe.steps], np.float64)
        logged = trainer.model.logger.name_to_value
        log_pi, alpha = steps[:, 0], steps[:, 1]
        assert np.mean(alpha) == pytest.approx(logged["train/ent_coef"], rel=1e-6)
        loss = np.mean(-np.log(alpha) * (log_pi + target_entropy))
        assert loss == pytest.approx(logged["train/ent_coef_loss"], rel=1e-5)
        checked.append(n_updates)
        return figures(n_updates, target_entropy)

    probe.episode_figures = checking
    trainer.learn()
    trainer.eval_envs.close()
    assert checked == [3, 3]
