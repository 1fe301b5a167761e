"""Runs trained in a group (lockstep updates) write the same files, byte for byte, as the runs trained alone (SAC
and TD3)."""

from __future__ import annotations

import json

import pytest
import torch

from study import checkpoint
from study.config import load_config
from study.group import GroupError, check_groupable, train_group
from study.train import train_run

TINY = {"episodes": 4, "eval_episodes": 4, "eval_interval": 2, "max_episode_steps": 30, "updates_per_episode": 6}
OUTPUTS = ("evals.csv", "train.csv", "eval_goals.csv", "actor.safetensors")
# uniform and prioritized replay, HER final and future, no HER, a larger buffer, and two seeds of one variant
MIXED = [("core", 3), ("per", 3), ("future_k4", 3), ("no_her", 3), ("large_buffer", 3), ("core", 10)]
# the mechanism variants that share core's agent: sampling-time final and future, a larger and a reservoir buffer
MECHANISMS = [("final_k1", 3), ("final_k4", 3), ("future_k1", 3), ("buffer_20k", 3), ("reservoir", 3), ("core", 3)]


def _cfgs(runs, **extra):
    return [load_config(v, s, TINY | extra) for v, s in runs]


def _alone(tmp_path, cfgs):
    outs = []
    for c in cfgs:
        out = tmp_path / "alone" / c.variant / str(c.seed)
        train_run(c, out, progress=False)
        outs.append(out)
    return outs


def _same_files(a, b):
    for name in OUTPUTS:
        assert (a / name).read_bytes() == (b / name).read_bytes(), (a, name)


def test_a_mixed_group_writes_what_each_run_writes_alone(tmp_path):
    cfgs = _cfgs(MIXED)
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant / str(c.seed) for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)
        meta = json.loads((g / "run.json").read_text())
        assert meta["complete"] and meta["group"] == [f"{v}/seed-{s}" for v, s in MIXED]
    # the lockstep path really ran: updates happened in every run
    assert all(json.loads((g / "run.json").read_text())["timings"]["update_s"] > 0 for g in grouped)


def test_a_group_of_the_mechanism_variants_writes_what_each_writes_alone(tmp_path):
    cfgs = _cfgs(MECHANISMS, buffer_size=100)  # 100 entries: the reservoir and the FIFO buffers both overwrite
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant / str(c.seed) for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)


def test_a_group_of_the_default_size_mixing_every_variant_writes_what_each_writes_alone(tmp_path):
    """GROUP_SIZE runs: every variant of our agent (temperatures learned and fixed, each its own, and every
    replay), with more seeds of two of them, in one group."""
    from study import design, schedule

    ours = [v for v in design.FULL.variants if load_config(v, 3).implementation == "ours"]
    runs = [(v, 3) for v in ours] + [("fixed_alpha_low", 42), ("core", 10), ("auto_alpha_high", 42)]
    runs = runs[: schedule.GROUP_SIZE]
    assert len(runs) == schedule.GROUP_SIZE and {"fixed_alpha", "auto_alpha_high", "per", "reservoir"} <= set(ours)
    cfgs = _cfgs(runs)
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant / str(c.seed) for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)


# the new SAC arms: a threshold and a threshold curriculum, half the episodes scaled, a replayed temperature
V4_SAC = [("reward_40mm", 3), ("reward_curriculum", 3), ("side_collect", 3), ("wide_collect_core_alpha", 3)]


def test_a_group_of_the_new_sac_arms_writes_what_each_writes_alone(tmp_path):
    """With core: the replayed temperature changes every episode (its lockstep update is rebuilt each time)."""
    cfgs = _cfgs([*V4_SAC, ("core", 3)])
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant / str(c.seed) for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)


# TD3: the constant, annealed and reservoir arms, two seeds of one, and prioritized replay (weights in the update)
TD3_RUNS = [("td3_wide", 3), ("td3_narrow", 3), ("td3_narrow_reservoir", 3), ("td3_wide", 10)]


def test_a_td3_group_writes_what_each_run_writes_alone(tmp_path):
    """5 updates an episode, so the actor steps (every second update) fall across episode boundaries; the annealed
    std changes between episodes (4 episodes: 0.40 to 0.10 by episode 2); 100 entries: every buffer overwrites."""
    cfgs = _cfgs(TD3_RUNS, updates_per_episode=5, buffer_size=100)
    cfgs.append(load_config("td3_wide", 42, TINY | {"updates_per_episode": 5, "buffer_size": 100, "prioritized": True}))
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant / str(c.seed) for c in cfgs]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)
    train = (grouped[1] / "train.csv").read_text().splitlines()
    assert len({row.split(",")[0] for row in train[1:]}) == 4  # the four episodes were trained


def test_a_td3_run_resumed_from_its_checkpoint_writes_what_it_writes_uninterrupted(tmp_path):
    """td3_narrow stopped after its checkpoint at episode 2 (an odd update count: the next actor step is in the
    resumed part), then resumed alone and in a group with a fresh member."""
    cfgs = _cfgs([("td3_narrow", 3), ("td3_wide", 10)], episodes=6, checkpoint_every=2, updates_per_episode=5)
    alone = _alone(tmp_path, cfgs)

    class Stop(Exception):
        pass

    real = checkpoint.save

    def save_then_stop(trainer, path, wall_s, resumed_from=None):
        real(trainer, path, wall_s, resumed_from)
        if trainer.episode == 2:
            raise Stop

    for out in (tmp_path / "resumed", tmp_path / "group" / "td3_narrow"):
        checkpoint.save = save_then_stop
        try:
            with pytest.raises(Stop):
                train_run(cfgs[0], out, progress=False)
        finally:
            checkpoint.save = real
    train_run(cfgs[0], tmp_path / "resumed", progress=False)
    _same_files(alone[0], tmp_path / "resumed")
    grouped = [tmp_path / "group" / "td3_narrow", tmp_path / "group" / "td3_wide"]
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)
    assert json.loads((grouped[0] / "run.json").read_text()).get("resumed_from") == [2]


def test_runs_that_cannot_share_a_group_are_refused_with_the_reason():
    core = load_config("core", 3, TINY)
    with pytest.raises(GroupError, match="hidden_sizes"):
        check_groupable([core, load_config("core", 10, TINY | {"hidden_sizes": [64, 64]})])
    with pytest.raises(GroupError, match="updates_per_episode"):
        check_groupable([core, load_config("no_her", 10, TINY | {"updates_per_episode": 3})])
    with pytest.raises(GroupError, match="twice"):
        check_groupable(_cfgs([("core", 3), ("core", 3)]))
    with pytest.raises(GroupError, match="no lockstep update"):
        check_groupable(_cfgs([("core", 3), ("sb3_core", 3)]))
    with pytest.raises(GroupError, match="algorithm"):  # SAC and TD3 never share an update
        check_groupable(_cfgs([("core", 3), ("td3_wide", 3)]))
    with pytest.raises(GroupError, match="policy_delay"):
        check_groupable([load_config("td3_wide", 3, TINY), load_config("td3_wide", 10, TINY | {"policy_delay": 3})])
    check_groupable(_cfgs([("td3_wide", 3), ("td3_narrow", 3), ("td3_narrow_reservoir", 3)]))  # the std is each's
    # the temperature is each member's own: every temperature variant joins core's group
    check_groupable(_cfgs([("core", 3), ("fixed_alpha", 3), ("fixed_alpha_low", 3), ("auto_alpha_high", 3)]))


def test_a_group_resumes_from_checkpoints_at_different_episodes(tmp_path):
    """One member checkpointed at episode 2, one at 4, one fresh: they catch up alone, then go on in lockstep."""
    runs = [("core", 3), ("per", 10), ("no_her", 42)]
    cfgs = _cfgs(runs, episodes=6, checkpoint_every=2)
    alone = _alone(tmp_path, cfgs)
    grouped = [tmp_path / "group" / c.variant for c in cfgs]
    # partial runs: stop each one after the checkpoint it should resume from, as a kill would
    for c, out, stop in zip(cfgs, grouped, (2, 4, 0), strict=True):
        if stop:

            class Stop(Exception):
                pass

            real = checkpoint.save

            def save_then_stop(trainer, path, wall_s, resumed_from=None, stop=stop, real=real):
                real(trainer, path, wall_s, resumed_from)
                if trainer.episode == stop:
                    raise Stop

            checkpoint.save = save_then_stop
            try:
                with pytest.raises(Stop):
                    train_run(c, out, progress=False)
            finally:
                checkpoint.save = real
    train_group(cfgs, grouped, progress=False)
    for a, g in zip(alone, grouped, strict=True):
        _same_files(a, g)
    resumed = [json.loads((g / "run.json").read_text()).get("resumed_from") for g in grouped]
    assert resumed == [[2], [4], None]


def test_a_diverging_member_fails_alone_and_the_others_finish(tmp_path, monkeypatch):
    """Seed 10 gets NaN rewards from episode 3 on: its run is marked failed, the other two finish unchanged."""
    from study.train import Trainer

    cfgs = _cfgs([("core", 3), ("core", 10), ("core", 42)])
    alone = _alone(tmp_path, [cfgs[0], cfgs[2]])
    real = Trainer.batch_tensors

    def poisoned(self, batch):
        x, a, r, nx, w = real(self, batch)
        if self.cfg.seed == 10 and self.episode >= 3:
            r = torch.full_like(r, float("nan"))
        return x, a, r, nx, w

    monkeypatch.setattr(Trainer, "batch_tensors", poisoned)
    grouped = [tmp_path / "group" / str(c.seed) for c in cfgs]
    with pytest.raises(GroupError, match="core/seed-10"):
        train_group(cfgs, grouped, progress=False)
    meta = json.loads((grouped[1] / "run.json").read_text())
    assert meta["status"] == "failed" and not meta["complete"] and "non-finite" in meta["reason"]
    assert "episode 3" in meta["reason"]
    for a, g in zip(alone, [grouped[0], grouped[2]], strict=True):
        _same_files(a, g)


MEMORY_SCRIPT = """
import json, sys, tempfile
from pathlib import Path
import numpy as np
from agents import configure_cpu
from study import checkpoint
from study.config import load_config
from study.train import Trainer

def status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024

configure_cpu(1)
tmp = Path(tempfile.mkdtemp())
keep, out = [], {}
for k, v in enumerate(["core", "core", "per", "future_k4", "large_buffer"]):  # the first pays the one-time costs
    before = status("VmRSS")
    t = Trainer(load_config(v, k))
    t.eval_envs.reset()
    t.collect_episode()
    buf = t.buffer
    for a in vars(buf).values():
        if isinstance(a, np.ndarray):
            a.fill(a.flat[0] if a.size else 0)  # every page written: the buffer as if full
    buf.size = buf.capacity
    member = status("VmRSS") - before
    Path("/proc/self/clear_refs").write_text("5")  # the peak from here on
    at = status("VmRSS")
    checkpoint.save(t, tmp / "ck.pt", 0.0)
    out[f"{v}-{k}"] = {"member": member, "checkpoint": status("VmHWM") - at, "buffer": buf.nbytes}
    keep.append(t)
print(json.dumps(out))
"""


def test_memory_of_each_kind_of_member_and_of_its_checkpoint():
    """A group's peak memory is its process plus, per member, its trainer with a full buffer, plus the largest
    member's checkpoint while it is written (members write theirs one after another). Measured in a fresh process:
    a member of core's buffer size (core, per, future_k4) stays under 100 MiB, a large_buffer member under its
    138 MiB buffer + 100 MiB, and writing a checkpoint takes at most twice the buffer + 32 MiB on top."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT], capture_output=True, text=True, check=True)
    m = json.loads(res.stdout.strip().splitlines()[-1])
    mib = 2**20
    for name, row in m.items():
        print(f"{name}: member {row['member'] / mib:.0f} MiB, checkpoint +{row['checkpoint'] / mib:.0f} MiB")
    for name in ("core-1", "per-2", "future_k4-3"):
        assert m[name]["member"] < 100 * mib, name
    large = m["large_buffer-4"]
    assert 0.9 * large["buffer"] < large["member"] < large["buffer"] + 100 * mib
    assert large["checkpoint"] > large["buffer"]  # the measurement sees the checkpoint's bytes
    for name, row in m.items():
        assert row["checkpoint"] < 2 * row["buffer"] + 32 * mib, name
