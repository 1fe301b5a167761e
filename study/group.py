"""Several runs trained in one process, their SAC (or TD3) updates in lockstep.

At batch 64 a SAC update is bound by per-operator overhead, so ``S`` runs whose updates share every operator
(:class:`agents.ensemble.LockstepSAC`, or :class:`agents.ensemble.LockstepTD3` for ``algorithm = "td3"``) cost far
less than ``S`` runs updating alone. Everything else stays the
run's own: each run keeps its :class:`study.train.RunSession` (trainer, train env, replay buffer, evaluation
envs, logs, checkpoint, run folder) and evaluates with its own :class:`agents.sac.SAC`, with torch's global
generator set to the run's own noise stream while it draws; the members collect together, acting in one call
per step (:class:`agents.ensemble.LockstepActor`, each member's noise drawn from its own stream). The lockstep
update is bit-identical per run to the run's agent updating alone and writes its weights back into every agent
at each episode's end, so a run trained in a group writes the same evals.csv, train.csv and actor.safetensors,
byte for byte, as the run trained alone (``tests/test_group.py``): grouping is how runs are scheduled, not what
they compute, and it needs no ``TRAINING_CODE_VERSION`` bump. run.json records the group a run was trained in.

Runs may share a group when :func:`group_key` agrees: the network shapes, the optimizers' settings, the batch
size and the episode schedule. The temperature is each member's own (learned or fixed, its initial value and
target entropy: :data:`agents.ensemble.PER_MEMBER`), and so is replay (HER mode, prioritized or not, buffer
size): a uniform-replay run's loss is weighted by ones when it shares an update with a prioritized one, which
changes no bit. CPU only.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.ensemble import PER_MEMBER, lockstep_actor, lockstep_update
from agents.hyperparams import HYPERPARAMS
from study import design, guard
from study.config import RunConfig
from study.runs import RunResult, progress_bar, run_lock
from study.train import RunSession

SCHEDULE_FIELDS = (
    "episodes",
    "max_episode_steps",
    "updates_per_episode",
    "batch_size",
    "eval_interval",
    "torch_threads",
    "implementation",
)
"""The run config's fields that fix when updates happen and on what (besides the agent's hyperparameters)."""
ALGORITHM_FIELDS = ("algorithm", "target_noise", "target_noise_clip", "policy_delay")
"""The run config's fields that fix which agent updates and, for TD3, its update (the exploration std is each
member's own: :data:`agents.ensemble.TD3_PER_MEMBER`)."""
GROUP_FIELDS = (*(h for h in HYPERPARAMS if h not in PER_MEMBER), *SCHEDULE_FIELDS, *ALGORITHM_FIELDS)
"""Config fields that must agree between the runs of one group: the agent's hyperparameters
(:data:`agents.hyperparams.HYPERPARAMS`, so a new one joins the key by being declared) except the temperature's
settings, which each member keeps (:data:`agents.ensemble.PER_MEMBER`), the episode schedule and the algorithm
with TD3's update settings."""


class GroupError(RuntimeError):
    """Runs that cannot share a group, or runs of a group that failed; the message names them."""


def group_key(cfg: RunConfig) -> tuple[Any, ...]:
    """Runs with equal keys can be trained in one group."""
    return tuple(getattr(cfg, f) for f in GROUP_FIELDS)


def run_name(cfg: RunConfig) -> str:
    return f"{cfg.variant}/seed-{cfg.seed}"


def check_groupable(cfgs: Sequence[RunConfig]) -> None:
    """Raise :class:`GroupError` unless ``cfgs`` can be trained as one group (names the first disagreement)."""
    if not cfgs:
        raise GroupError("a group needs at least one run")
    names = [run_name(c) for c in cfgs]
    if len(set(names)) != len(names):
        raise GroupError(f"a run appears twice in the group {names}")
    for c in cfgs:
        if c.implementation != "ours":
            raise GroupError(
                f"{run_name(c)} is trained by {c.implementation!r}, which has no lockstep update; train it alone"
            )
    first = cfgs[0]
    for c in cfgs[1:]:
        for f in GROUP_FIELDS:
            if getattr(c, f) != getattr(first, f):
                raise GroupError(
                    f"{run_name(c)} and {run_name(first)} differ in {f} ({getattr(c, f)!r} vs {getattr(first, f)!r}) "
                    "and cannot share a group; train them in separate groups"
                )


class _Group:
    """The sessions of a group and the lockstep agents of those still training.

    Members update in lockstep with the members at the same optimizer step: usually all of them, but a
    member whose buffer holds its first batch an episode later (HER "future" stores one row per step, "final"
    two) stays that many updates behind, so the members are partitioned by their update count.
    """

    def __init__(self, sessions: list[RunSession], generators: list[torch.Generator]) -> None:
        self.sessions = sessions
        self.generators = generators  # member i's noise stream, whether it acts alone or in lockstep
        self.active = [i for i, s in enumerate(sessions) if not s.done]
        self.failed: dict[int, Exception] = {}
        self.parts: list[tuple[list[int], Any]] = []  # (members, their LockstepSAC or LockstepTD3)

    @contextlib.contextmanager
    def own_rng(self, i: int) -> Iterator[None]:
        """Torch's global generator is member ``i``'s stream for the block (then saved back)."""
        torch.set_rng_state(self.generators[i].get_state())
        try:
            yield
        finally:
            self.generators[i].set_state(torch.get_rng_state())

    def write_back(self) -> None:
        for _, lock in self.parts:
            lock.write_back()

    def rebuild(self, members: list[int]) -> None:
        """Lockstep agents of ``members`` by update count, from their agents (current weights written back first)."""
        self.write_back()
        by_updates: dict[int, list[int]] = {}
        for i in members:
            by_updates.setdefault(self.sessions[i].trainer.updates, []).append(i)
        self.parts = [
            (ms, lockstep_update([self.sessions[i].trainer.agent for i in ms], [self.generators[i] for i in ms]))
            for ms in by_updates.values()
        ]

    def members(self) -> list[int]:
        return [i for ms, _ in self.parts for i in ms]

    def drop(self, i: int, error: Exception) -> None:
        """Member ``i`` failed: mark its run failed and go on with the others."""
        if i in self.members():
            self.rebuild([j for j in self.members() if j != i])
        self.sessions[i].fail(error)
        self.failed[i] = error
        self.active = [j for j in self.active if j != i]

    def catch_up(self) -> None:
        """Members behind the furthest one (resumed from older checkpoints) train alone until all are level."""
        target = max((self.sessions[i].trainer.episode for i in self.active), default=0)
        for i in list(self.active):
            session = self.sessions[i]
            while session.trainer.episode < target:
                try:
                    with self.own_rng(i):
                        session.trainer.step_episode()
                        session.after_episode()
                except Exception as e:
                    self.drop(i, e)
                    break

    def collect(self) -> dict[int, dict[str, Any]]:
        """One episode of every active member, acting in one call per step (:func:`agents.ensemble.lockstep_actor`).

        Member ``i``'s actions are its agent's, drawn from its own stream ``generators[i]``; its env, episode
        and buffer are its own. Returns each member's collection row.
        """
        members = list(self.active)
        trainers = [self.sessions[i].trainer for i in members]
        actor = lockstep_actor([t.agent for t in trainers], [self.generators[i] for i in members])
        episodes = [t.start_episode() for t in trainers]
        log_scales = [e.log_scale for e in episodes]  # each member's behaviour std scale (0: its policy's own)
        for step in range(trainers[0].cfg.max_episode_steps):
            x = torch.stack([t.policy_input(e, step) for t, e in zip(trainers, episodes, strict=True)])
            b = actor.act_behaviour(x[:, None], log_scales)  # fields (S, 1, act_dim)
            actions = b.action.numpy()
            for j, (t, e) in enumerate(zip(trainers, episodes, strict=True)):
                t.record_behaviour(e, type(b)(*(f[j] for f in b)))  # SAC's Behaviour or TD3's GaussianBehaviour
                t.env_step(e, step, actions[j, 0])
        return {i: t.end_collect(e) for i, t, e in zip(members, trainers, episodes, strict=True)}

    def step(self) -> None:
        """One episode of every active member: collect and update in lockstep, log and evaluate alone."""
        t0 = time.perf_counter()
        rows = self.collect()
        collect_s = dict.fromkeys(rows, (time.perf_counter() - t0) / max(1, len(rows)))
        t1 = time.perf_counter()
        summaries = self._updates()
        update_s = (time.perf_counter() - t1) / max(1, len(self.active))
        for i in list(self.active):
            try:
                self.sessions[i].trainer.end_episode(rows[i] | summaries.get(i, {}), collect_s[i], update_s)
                with self.own_rng(i):  # a checkpoint records the member's own stream
                    self.sessions[i].after_episode()
            except Exception as e:
                self.drop(i, e)

    def _updates(self) -> dict[int, dict[str, float]]:
        """The episode's updates of every ready member in lockstep; their train.csv figures by member."""
        trainers = {i: self.sessions[i].trainer for i in self.active}
        ready = [i for i in self.active if trainers[i].ready_to_update()]
        if not ready:
            return {}
        if [i for i in ready if trainers[i].prepare_updates()]:  # a temperature became fixed: new lockstep agents
            self.parts = []  # the agents hold every member's state (written back after the last updates)
        if sorted(ready) != sorted(self.members()):
            self.rebuild(ready)
        cfg = trainers[ready[0]].cfg
        diags: dict[int, list[torch.Tensor]] = {i: [] for i in ready}
        batches: dict[int, Any] = {}
        failing: dict[int, Exception] = {}  # dropped after the loop; until then their slices run on, unread
        for _ in range(cfg.updates_per_episode):
            for members, lock in self.parts:
                for i in members:
                    batches[i] = trainers[i].buffer.sample(cfg.batch_size)
                parts = [trainers[i].batch_tensors(batches[i]) for i in members]
                x, a, r, nx = (torch.stack([p[k] for p in parts]) for k in range(4))
                weights = None
                if any(p[4] is not None for p in parts):  # ones for uniform replay: multiplying by 1 is exact
                    weights = torch.stack([p[4] if p[4] is not None else torch.ones(cfg.batch_size) for p in parts])
                d, td = lock.update(x, a, r, nx, weights)
                for j, i in enumerate(members):
                    if i in failing:
                        continue
                    diags[i].append(d[j])
                    try:
                        trainers[i].after_update(batches[i], td[j])
                    except ValueError as refused:  # the sum-tree refuses a NaN priority: is it a divergence?
                        failing[i] = refused
                        lock.write_back()
                        values = torch.stack(diags[i]).numpy()
                        try:
                            guard.check_episode(trainers[i].agent, values, trainers[i].episode, trainers[i].updates + 1)
                        except guard.NonFiniteError as diverged:
                            failing[i] = diverged
                        continue
                    trainers[i].updates += 1
        for i, e in failing.items():
            self.drop(i, e)
        self.write_back()
        out = {}
        for i in [j for j in ready if j in self.active]:
            try:
                out[i] = trainers[i].episode_summary(torch.stack(diags[i]).numpy(), batches[i])
            except Exception as e:
                self.drop(i, e)
        return out


def train_group(
    cfgs: Sequence[RunConfig],
    out_dirs: Sequence[Path | None] | None = None,
    progress: bool = True,
    resume: bool = True,
    lock: bool = True,
    instruments: bool = True,
) -> list[RunResult | None]:
    """Train the runs ``cfgs`` in one process with lockstep updates; each writes its run folder in ``out_dirs``.

    Each run resumes from its own checkpoint when it has a usable one (members that resumed from older
    checkpoints first train alone until all are level). A member that fails is marked failed in its run.json
    and the others go on; then :class:`GroupError` names the failed runs. Returns each run's result
    (None for a failed one). With ``lock`` (the default) every run folder is locked while the group trains
    (a caller that holds the locks passes ``lock=False``). ``instruments`` is each run's
    (:class:`study.train.Trainer`).
    """
    cfgs = list(cfgs)
    check_groupable(cfgs)
    dirs = list(out_dirs) if out_dirs is not None else [None] * len(cfgs)
    if len(dirs) != len(cfgs):
        raise GroupError("one output folder per run")
    names = [run_name(c) for c in cfgs]
    with contextlib.ExitStack() as stack:
        for out in dirs:
            if out is not None and lock:
                stack.enter_context(run_lock(Path(out), design.lock_dir(Path(out))))
        sessions, generators = [], []
        for cfg, out in zip(cfgs, dirs, strict=True):
            sessions.append(RunSession(cfg, out, resume, extra={"group": names}, instruments=instruments))
            device = sessions[-1].trainer.device
            if device.type != "cpu":
                raise GroupError(f"runs are grouped on the CPU only ({run_name(cfg)} is on {device}); use --group 1")
            g = torch.Generator()
            g.set_state(torch.get_rng_state())  # what the run draws next (after its init, or its checkpoint)
            generators.append(g)
        group = _Group(sessions, generators)
        try:
            group.catch_up()
            first = cfgs[0]
            start = min((sessions[i].trainer.episode for i in group.active), default=first.episodes)
            with progress_bar(f"{first.variant} and {len(cfgs) - 1} more", start, first.episodes, progress) as bar:
                while group.active:
                    group.step()
                    bar.update(1)
                    ev = [sessions[i].trainer.evals[-1]["success_rate"] for i in group.active]
                    bar.set_postfix(success=f"{np.mean(ev):.2f}" if ev else "-", refresh=False)
                    if all(sessions[i].done for i in group.active):
                        break
        except Exception as e:  # not a member's own failure (those are dropped): every active run failed
            for i in group.active:
                sessions[i].fail(e)
            raise
        results: list[RunResult | None] = [
            None if i in group.failed else sessions[i].finish() for i in range(len(sessions))
        ]
    if group.failed:
        raise GroupError(
            "runs of the group failed (marked failed in their run.json; the others finished): "
            + "; ".join(f"{names[i]}: {e}" for i, e in group.failed.items())
        )
    return results
