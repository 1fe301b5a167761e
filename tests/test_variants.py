"""Every variant file in ablations/: a smoke run, its config checks, and the mechanisms it switches on."""

import json
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pandas as pd
import pytest
import torch
from rollouts import random_episode

from agents import (
    SAC,
    FinalSampleReplayBuffer,
    FutureReplayBuffer,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    ReservoirReplayBuffer,
    SACConfig,
)
from agents.behaviour import schedule_value
from agents.td3 import exploration_entropy
from study import design, envs
from study.config import ConfigError, load_config, schedule_path
from study.entropy_schedule import read_schedule
from study.runs import EVAL_COLUMNS, TRAIN_COLUMNS
from study.train import Trainer, train_run

VARIANT_FILES = sorted(design.ABLATIONS_DIR.glob("*.toml"))
TINY = {
    "episodes": 4,
    "max_episode_steps": 10,
    "eval_episodes": 3,
    "eval_interval": 2,
    "updates_per_episode": 5,
    "batch_size": 16,
}
PER_COLUMNS = ["per_weight_mean", "per_weight_max", "per_beta"]
RUN_JSON_KEYS = {
    "variant",
    "seed",
    "config",
    "config_hash",
    "code_version",
    "commit",
    "packages",
    "machine",
    "device",
    "status",
    "wall_s",
    "timings",
    "episodes_done",
    "complete",
}


def read_toml(path):
    with path.open("rb") as f:
        return tomllib.load(f)


@pytest.mark.parametrize("path", VARIANT_FILES, ids=[p.stem for p in VARIANT_FILES])
def test_variant_smoke_run(path, tmp_path):
    cfg = load_config(path.stem, 3, TINY)
    out = tmp_path / path.stem
    train_run(cfg, out, progress=False)
    for name in ("evals.csv", "train.csv", "run.json"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "run.json").read_text())
    assert RUN_JSON_KEYS <= set(meta)
    assert meta["complete"] is True and meta["status"] == "complete"
    assert (meta["variant"], meta["seed"], meta["episodes_done"]) == (path.stem, 3, 4)
    assert meta["config"] == cfg.to_dict() and meta["config_hash"] == cfg.config_hash()
    evals = pd.read_csv(out / "evals.csv")
    train = pd.read_csv(out / "train.csv")
    assert tuple(evals.columns) == EVAL_COLUMNS and tuple(train.columns) == TRAIN_COLUMNS
    assert evals["episode"].tolist() == [0, 2, 4] and evals["success_rate"].between(0, 1).all()
    assert train["episode"].tolist() == [1, 2, 3, 4]
    trained = train[train["updates"] > 0]
    assert len(trained) >= 3
    if cfg.prioritized:
        assert trained[PER_COLUMNS].notna().all().all()
        assert trained["per_beta"].is_monotonic_increasing and trained["per_beta"].between(0.4, 1.0).all()
    else:  # columns that do not apply are empty, not zero
        assert train[PER_COLUMNS].isna().all().all()
    if cfg.her == "none":
        assert (trained["relabeled_frac"] == 0).all() and trained["relabeled_reward0_frac"].isna().all()
    elif cfg.implementation == "sb3":  # SB3 does not say which stored rows it sampled: no ages, no goal distance
        assert (trained["relabeled_frac"] > 0).all()
        assert trained[["sample_age_mean", "relabel_goal_dist"]].isna().all().all()
    else:
        assert (trained["relabeled_frac"] > 0).all() and trained["relabel_goal_dist"].notna().all()
    if cfg.algorithm == "td3":  # no temperature: alpha and its loss logged 0, entropy the exploration noise's
        assert (trained["alpha"] == 0).all() and (trained["alpha_loss"] == 0).all()
        stds = [cfg.exploration_std_at(e) for e in train["episode"]]
        expected = [exploration_entropy(s, 4) for s in stds]
        np.testing.assert_allclose(train["behaviour_entropy"], expected, rtol=1e-8)  # CSV: 9 digits
        np.testing.assert_allclose(trained["entropy"], np.float32(expected)[train["updates"] > 0], rtol=1e-6)
    elif cfg.alpha_schedule:  # replayed: each episode's alpha is the schedule's, fixed (no temperature loss)
        values = read_schedule(schedule_path(cfg, "alpha_schedule"), "alpha")
        replayed = [np.float32(schedule_value(values, e, cfg.episodes)) for e in trained["episode"]]
        assert (trained["alpha"].astype(np.float32).to_numpy() == replayed).all() and (trained["alpha_loss"] == 0).all()
    elif not cfg.learn_alpha:
        fixed = np.float32(cfg.alpha_init)
        assert (trained["alpha"].astype(np.float32) == fixed).all() and (trained["alpha_loss"] == 0).all()
    elif cfg.alpha_switch_fraction is not None:  # learned until the switch, then fixed
        late = trained["episode"] > cfg.episode_at(cfg.alpha_switch_fraction)
        assert late.any() and (~late).any()
        assert (trained.loc[~late, "alpha"].astype(np.float32) != np.float32(cfg.alpha_init)).all()
        fixed = np.float32(cfg.alpha_switch_value)
        assert (trained.loc[late, "alpha"].astype(np.float32) == fixed).all() and (
            trained.loc[late, "alpha_loss"] == 0
        ).all()
    else:
        assert (trained["alpha"].astype(np.float32) != np.float32(cfg.alpha_init)).all()
    if cfg.implementation == "ours":  # every run of our agent logs its behaviour
        assert train[["behaviour_entropy", "action_std", "behaviour_std_scale"]].notna().all().all()
        assert (train["behaviour_std_scale"] == 1.0).all() == (not cfg.behaviour_entropy_schedule)
        if cfg.behaviour_schedule_every > 1:  # only every behaviour_schedule_every-th episode is scaled
            scaled = train["episode"] % cfg.behaviour_schedule_every == 0
            assert (train.loc[~scaled, "behaviour_std_scale"] == 1.0).all()
            assert (train.loc[scaled, "behaviour_std_scale"] != 1.0).all()
    if cfg.samples_relabels:  # relabeled at sampling time: about k/(k+1) of each batch of 8
        assert trained["relabeled_frac"].between(0, 1).all() and trained["relabeled_frac"].mean() > 0.2


def test_variant_files_state_only_what_differs_and_describe_themselves():
    core = read_toml(design.variant_file("core"))
    assert set(design.FULL.variants) <= {p.stem for p in VARIANT_FILES}
    for path in VARIANT_FILES:
        values = read_toml(path)
        assert isinstance(values.get("description"), str) and values["description"].strip(), path
        assert load_config(path.stem).description == values["description"]  # its own, core's included
        if path.stem == "core":
            continue
        own = {k: v for k, v in values.items() if k != "description"}
        assert own, f"{path.name} changes nothing"
        restated = [k for k, v in own.items() if k in core and core[k] == v]
        assert not restated, f"{path.name} restates core.toml's {restated}"
        cfg = load_config(path.stem)
        for k, v in own.items():
            assert getattr(cfg, k) == (tuple(v) if isinstance(v, list) else v)


def test_variants_command_lists_every_file_with_its_description():
    res = subprocess.run(
        [sys.executable, "-m", "study", "variants"], capture_output=True, text=True, check=True, cwd=design.REPO_ROOT
    )
    lines = res.stdout.strip().splitlines()
    names = [line for line in lines if not line.startswith(" ")]
    assert len(names) == len(VARIANT_FILES) >= 13
    for path, line in zip(sorted(VARIANT_FILES, key=lambda p: (p.stem != "core", p.stem)), names, strict=True):
        name, desc = line.split(maxsplit=1)
        assert name == path.stem and desc == read_toml(path)["description"]
        if name != "core":  # then the keys it changes, as in its file
            changes = lines[lines.index(line) + 1].split("changes: ", 1)[1]
            own = [k for k in read_toml(path) if k != "description"]
            assert [c.split(" = ")[0] for c in changes.split(", ")] == own


@pytest.mark.parametrize(
    ("variant", "buffer_type", "relabel"),
    [
        ("core", ReplayBuffer, "final"),
        ("no_her", ReplayBuffer, "none"),
        ("future_k4", FutureReplayBuffer, "future"),
        ("per", PrioritizedReplayBuffer, "final"),
        ("large_buffer", ReplayBuffer, "final"),
        ("final_k1", FinalSampleReplayBuffer, "final_sampled"),
        ("final_k4", FinalSampleReplayBuffer, "final_sampled"),
        ("future_k1", FutureReplayBuffer, "future"),
        ("buffer_20k", ReplayBuffer, "final"),
        ("reservoir", ReservoirReplayBuffer, "final"),
        ("fixed_alpha_low", ReplayBuffer, "final"),
        ("auto_alpha_high", ReplayBuffer, "final"),
    ],
)
def test_trainer_builds_the_variants_buffer(variant, buffer_type, relabel):
    cfg = load_config(variant, 3, {"eval_episodes": 1})
    trainer = Trainer(cfg)
    assert type(trainer.buffer) is buffer_type and trainer.buffer.relabel == relabel
    assert trainer.buffer.capacity == cfg.buffer_size
    if variant in ("future_k4", "final_k4", "final_k1", "future_k1"):
        k = int(variant[-1])
        assert trainer.buffer.k == k and trainer.buffer.relabel_p == pytest.approx(k / (k + 1))
    if variant == "fixed_alpha_low":
        assert trainer.agent.alpha_optimizer is None and float(trainer.agent.alpha) == pytest.approx(0.01)
    if variant == "auto_alpha_high":
        assert trainer.agent.target_entropy == pytest.approx(1.9) and trainer.agent.alpha_optimizer is not None
    elif variant != "fixed_alpha_low":
        assert trainer.agent.target_entropy == -4.0  # -dim(A)
    if variant == "per":
        assert (trainer.buffer.alpha, trainer.buffer.beta_start, trainer.buffer.beta_end) == (0.6, 0.4, 1.0)
        assert trainer.buffer.eps == 1e-6 and trainer.buffer.total_updates == 500 * 100
    trainer.eval_envs.close()


# -- config checks: messages name the file, the key and the fix ----------------------------------------------
@pytest.fixture
def ablations(tmp_path, monkeypatch):
    """A private ablations/ folder holding the real core.toml (the shared one is never written)."""
    shutil.copy(design.variant_file("core"), tmp_path / "core.toml")
    monkeypatch.setattr(design, "ABLATIONS_DIR", tmp_path)

    def write(name: str, text: str) -> str:
        (tmp_path / f"{name}.toml").write_text(f'description = "test"\n{text}\n')
        return name

    return write


@pytest.mark.parametrize(
    ("text", "key", "fix"),
    [
        ("per_alpha = 0.5", "'per_alpha'", "set prioritized = true"),
        ("per_beta_end = 0.9\nprioritized = false", "'per_beta_end'", "set prioritized = true"),
        ('her = "future"\nprioritized = true', "'prioritized'", "Set prioritized = false, or relabel by stored"),
        ("her_sampling = true\nprioritized = true", "'prioritized'", "Set prioritized = false, or relabel by stored"),
        ("her_k = 8", "'her_k'", 'set her = "future" or her_sampling = true'),
        ('her = "none"\nher_sampling = true', "'her_sampling'", 'set her = "final"'),
        ('her = "future"\nher_sampling = true', "'her_sampling'", 'set her = "final"'),
        ("learn_alpha = false\nalpha_lr = 1e-3", "'alpha_lr'", "set learn_alpha = true"),
        ("learn_alpha = false\ntarget_entropy = 1.0", "'target_entropy'", "set learn_alpha = true"),
        ('buffer_policy = "reservoir"\nprioritized = true', "'buffer_policy'", 'buffer_policy = "fifo"'),
        ('buffer_policy = "reservoir"\nher_sampling = true', "'buffer_policy'", 'buffer_policy = "fifo"'),
        ('buffer_policy = "reservoir"\nher = "future"', "'buffer_policy'", 'buffer_policy = "fifo"'),
        ('buffer_policy = "reservoir"\nbuffer_size = 10001', "'buffer_size'", "Use an even buffer_size"),
        ('buffer_policy = "lifo"', "'buffer_policy'", "one of ['fifo', 'reservoir']"),
        ("her_sampling = true\nbuffer_size = 50", "'buffer_size'", "Raise buffer_size to at least 100"),
        ("buffer_size = 150", "'buffer_size'", "Raise buffer_size to at least 200"),
        ('her = "none"\nbuffer_size = 50', "'buffer_size'", "Raise buffer_size to at least 100"),
        ("batch_size = 20000", "'batch_size'", "lower batch_size or raise buffer_size"),
        ("her_kk = 4", "'her_kk'", "did you mean 'her_k'?"),
        ('her = "futur"', "'her'", "one of ['none', 'final', 'future']"),
        ('algorithm = "tdd3"', "'algorithm'", "one of ['sac', 'td3']"),
        ("exploration_std = 0.3", "'exploration_std'", 'set algorithm = "td3"'),
        ('algorithm = "td3"\nlearn_alpha = false', "'learn_alpha'", "which TD3 does not have"),
        ('algorithm = "td3"\nexploration_std_end = 0.1', "'exploration_anneal_fraction'", "Set the other one"),
        ('algorithm = "td3"\nimplementation = "sb3"\nher_sampling = true\nher_k = 1', "'algorithm'", "ours"),
        ("behaviour_schedule_every = 2", "'behaviour_schedule_every'", "name a schedule"),
        ('alpha_schedule = "ablations/schedules/alpha_core.csv"', "'alpha_schedule'", "set learn_alpha = false"),
        ('alpha_schedule = "nope.csv"\nlearn_alpha = false', "'alpha_schedule'", "--column alpha"),
        ("train_reward_threshold_end = 0.03", "train_reward_ramp_start", "Set them"),
        (
            "train_reward_threshold = 0.05\ntrain_reward_threshold_end = 0.03\ntrain_reward_ramp_start = 0.5\n"
            "train_reward_ramp_end = 0.2",
            "'train_reward_ramp_start'",
            "must be below",
        ),
    ],
)
def test_nonsense_variant_files_are_rejected_with_file_key_and_fix(ablations, text, key, fix):
    name = ablations("bad", text)
    with pytest.raises(ConfigError) as err:
        load_config(name)
    msg = str(err.value)
    assert "bad.toml" in msg and key in msg and fix in msg, msg


def test_keys_inherited_from_core_are_not_the_variants_choice(ablations):
    """fixed_alpha inherits core.toml's alpha_lr: that is not an error, but stating it in the variant is."""
    assert load_config(ablations("fixed", "learn_alpha = false")).learn_alpha is False
    with pytest.raises(ConfigError, match="alpha_lr"):
        load_config(ablations("fixed2", "learn_alpha = false\nalpha_lr = 3e-4"))


def test_prioritized_future_from_the_command_line_is_rejected():
    with pytest.raises(ConfigError, match="command-line override: key 'prioritized' = true is not supported"):
        load_config("future_k4", overrides={"prioritized": True})


# -- the mechanisms ------------------------------------------------------------------------------------------
def rollout(env, T: int, seed: int):
    """A T-step random-action episode: obs (T+1, 10), achieved (T+1, 3), goal (3,), actions (T, 4)."""
    return random_episode(env, T, seed)[:4]


def test_no_her_never_stores_a_relabeled_entry(env):
    buf = ReplayBuffer(35, 10, 3, 4, envs.reward_fn(env), relabel="none", rng=np.random.default_rng(0))
    for i in range(8):  # wraps the circular buffer twice
        buf.add_episode(*rollout(env, 10, i), episode=i)
        assert not buf.relabeled.any()
        np.testing.assert_array_equal(buf.goal[: buf.size], buf.desired_goal[: buf.size])
        batch = buf.sample(256)
        assert not batch.relabeled.any()
        np.testing.assert_array_equal(batch.goal, batch.desired_goal)
    assert buf.size == 35


def test_fixed_alpha_stays_exactly_at_its_initial_value_and_has_no_optimizer(env):
    torch.manual_seed(0)
    buf = ReplayBuffer(200, 10, 3, 4, envs.reward_fn(env), rng=np.random.default_rng(0))
    for i in range(3):
        buf.add_episode(*rollout(env, 10, i), episode=i)
    cfg = SACConfig(obs_dim=10, goal_dim=3, act_dim=4, hidden_sizes=(32, 32), learn_alpha=False, alpha_init=0.2)
    agent = SAC(cfg, env.action_space.low, env.action_space.high)
    learned = SAC(SACConfig(obs_dim=10, goal_dim=3, act_dim=4, hidden_sizes=(32, 32)), [-1] * 4, [1] * 4)
    assert agent.alpha_optimizer is None and "alpha_optimizer" not in agent.state_dict()
    assert not agent.log_alpha.requires_grad
    for _ in range(30):
        b = buf.sample(32)
        args = [torch.as_tensor(a, dtype=torch.float32) for a in (b.obs, b.goal, b.action, b.reward, b.next_obs)]
        x, nx = torch.cat([args[0], args[1]], 1), torch.cat([args[4], args[1]], 1)
        d, _ = agent.update(x, args[2], args[3], nx)
        learned.update(x, args[2], args[3], nx)
        assert agent.alpha.item() == np.float32(0.2)  # exactly float32(0.2), bit for bit, at every update
        assert d[2].item() == np.float32(0.2) and d[3].item() == 0.0  # logged alpha and alpha_loss
    assert learned.alpha.item() != np.float32(0.2)  # the learned temperature does move


MEMORY_SCRIPT = """
import numpy as np, psutil
from agents import ReplayBuffer
proc = psutil.Process()
before = proc.memory_info().rss
buf = ReplayBuffer(1_000_000, 10, 3, 4, lambda ag, g: np.zeros(len(ag), np.float32), relabel="final")
rng = np.random.default_rng(0)
obs, ag, act = rng.random((101, 10), np.float32), rng.random((101, 3), np.float32), rng.random((100, 4))
for i in range(5000):  # 5000 episodes of 100 steps, each stored twice: every entry written
    buf.add_episode(obs, ag, ag[0], act, episode=i)
assert buf.size == buf.capacity
assert all(a.dtype.itemsize <= 4 for a in (buf.obs, buf.next_obs, buf.action, buf.goal, buf.reward))
print(buf.nbytes, proc.memory_info().rss - before)
"""


def test_large_buffer_stays_under_1_gib_resident():
    """A full 1,000,000-entry core buffer, filled through add_episode, measured in a fresh process."""
    res = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT], capture_output=True, text=True, check=True)
    nbytes, rss = map(int, res.stdout.split())
    print(f"1M-entry buffer: {nbytes / 2**20:.1f} MiB allocated, {rss / 2**20:.1f} MiB resident when full")
    assert nbytes < 2**30 and rss < 2**30
    assert rss > 0.9 * nbytes  # the measurement does see the filled arrays
