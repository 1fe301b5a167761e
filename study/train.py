"""The paper's Algorithm 1 for one (variant, seed) run, writing a run folder.

Per episode: collect 100 steps with the stochastic policy, store the episode in the buffer (HER as the
variant says), then ``updates_per_episode`` updates of the agent (SAC, or TD3 with ``algorithm = "td3"``) once the
buffer holds one batch. Evaluation at episode 0 and every ``eval_interval`` episodes: ``eval_episodes``
deterministic test episodes on the run's fixed test goals, stepped together with one batched policy call per step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents import (
    DIAGNOSTICS,
    SAC,
    TD3,
    AnchoredReplayBuffer,
    Behaviour,
    FinalSampleReplayBuffer,
    FutureReplayBuffer,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    ReservoirReplayBuffer,
    SACConfig,
    TD3Config,
    configure_cpu,
    dynamic_relabel_probability,
    exploration_entropy,
    exploration_std_from_entropy,
    matching_log_scale,
    pick_device,
    schedule_value,
    tanh_gaussian_entropy,
)
from study import design, envs, fastobs, guard, instruments, numerics, schema
from study.config import TRAINING_CODE_VERSION, RunConfig, schedule_path
from study.runs import RunLog, RunResult, RunWriter, progress_bar, run_lock


def derive_seeds(seed: int) -> dict[str, int]:
    """Independent seeds for torch, the buffer sampler, the train env and its action space."""
    names = ("torch", "buffer", "env", "action_space")
    states = np.random.SeedSequence(seed).generate_state(len(names))
    return {n: int(s) for n, s in zip(names, states, strict=True)}


def make_buffer(cfg: RunConfig, obs_dim: int, goal_dim: int, act_dim: int, reward, rng) -> ReplayBuffer:
    """The replay buffer the variant asks for.

    Relabeling at sampling time (HER 'future', or 'final' with ``her_sampling``), prioritized replay, a
    reservoir, or the uniform first-in-first-out store of the originals and (``final``) their relabeled copies.
    """
    sizes = (cfg.buffer_size, obs_dim, goal_dim, act_dim, reward)
    if cfg.her == "future":
        return FutureReplayBuffer(*sizes, k=cfg.her_k, rng=rng)
    if cfg.samples_relabels:
        return FinalSampleReplayBuffer(*sizes, k=cfg.her_k, rng=rng)
    if cfg.prioritized:
        return PrioritizedReplayBuffer(
            *sizes,
            relabel=cfg.her,
            rng=rng,
            alpha=cfg.per_alpha,
            beta_start=cfg.per_beta_start,
            beta_end=cfg.per_beta_end,
            eps=cfg.per_eps,
            total_updates=cfg.total_updates,
        )
    if cfg.buffer_policy == "reservoir":
        return ReservoirReplayBuffer(*sizes, relabel=cfg.her, rng=rng)
    if cfg.anchor_fraction is not None:
        n = cfg.episode_at(cfg.anchor_fraction)
        anchor_sizes = (n * cfg.max_episode_steps * cfg.entries_per_transition, *sizes[1:])
        anchor = ReplayBuffer(*anchor_sizes, relabel=cfg.her, rng=np.random.default_rng(arm_seed(cfg.seed, ANCHOR)))
        return AnchoredReplayBuffer(ReplayBuffer(*sizes, relabel=cfg.her, rng=rng), anchor, n, cfg.anchor_rows)
    return ReplayBuffer(*sizes, relabel=cfg.her, rng=rng)


def make_agent(
    cfg: RunConfig, obs_dim: int, goal_dim: int, low: list[float], high: list[float], device: torch.device
) -> SAC | TD3:
    """The run's agent: :class:`agents.sac.SAC` with the config's hyperparameters, or with ``algorithm = "td3"``
    :class:`agents.td3.TD3` with the hyperparameters it shares with SAC from the same config
    (:meth:`agents.td3.TD3Config.from_hyperparams`) and its own options; ``low``, ``high``: the action bounds
    ``(act_dim,)``."""
    sizes = {"obs_dim": obs_dim, "goal_dim": goal_dim, "act_dim": len(low)}
    if cfg.algorithm == "td3":
        td3 = TD3Config.from_hyperparams(
            cfg.agent_hyperparams(),
            **sizes,
            exploration_std=cfg.exploration_std_at(1),
            target_noise=cfg.target_noise,
            target_noise_clip=cfg.target_noise_clip,
            policy_delay=cfg.policy_delay,
        )
        return TD3(td3, action_low=low, action_high=high, device=device)
    return SAC(SACConfig(**sizes, **cfg.agent_hyperparams()), action_low=low, action_high=high, device=device)


ANCHOR, BEHAVIOUR = 0xA4C0, 0xBE4A
"""Tags of the arms' own random streams (:func:`arm_seed`)."""
MC_DRAWS = 1600
"""Monte-Carlo draws (states x draws per state) of the entropy estimate that chooses a behaviour's std scale."""


def arm_seed(seed: int, tag: int, *more: int) -> np.random.SeedSequence:
    """A seed for an arm's own generator, from the run seed, the arm's tag and ``more`` (never a training stream)."""
    return np.random.SeedSequence([seed, tag, *more])


def batch_diagnostics(batch, episode: int) -> dict[str, float]:
    """Replay-composition (H1) and relabeling (H2) figures of one sampled batch.

    Ages are in episodes: ``episode - stored_episode`` (0 = collected in the current episode).
    Relabel figures are NaN when the batch holds no relabeled row.
    """
    age = episode - batch.stored_episode
    rel = batch.relabeled
    out = {
        "sample_age_mean": float(age.mean()),
        "sample_age_p90": float(np.percentile(age, 90)),
        "relabeled_frac": float(rel.mean()),
        "relabeled_reward0_frac": math.nan,
        "relabel_goal_dist": math.nan,
    }
    if rel.any():
        out["relabeled_reward0_frac"] = float((batch.reward[rel] == 0).mean())
        out["relabel_goal_dist"] = float(np.linalg.norm(batch.goal[rel] - batch.desired_goal[rel], axis=1).mean())
    if batch.weights is not None:
        out["per_weight_mean"] = float(batch.weights.mean())
        out["per_weight_max"] = float(batch.weights.max())
    return out


@dataclass
class Episode:
    """The arrays of one episode being collected: ``obs (T + 1, obs_dim)``, ``ag (T + 1, goal_dim)``,
    ``actions (T, act_dim)`` (float32), its ``goal (goal_dim,)``, the env's step function, return and success,
    and the behaviour's std scale and draws."""

    obs: np.ndarray
    ag: np.ndarray
    actions: np.ndarray
    goal: np.ndarray
    step: fastobs.StepFn
    ret: float = 0.0
    success: Any = 0.0
    log_scale: float = 0.0
    """log of the behaviour's pre-tanh std scale this episode (0: the policy's own)."""
    draws: list[Behaviour] | None = None
    """The behaviour's draw at each step so far (mean, log-std and noise, each ``(1, act_dim)``)."""


class Trainer(RunLog):
    """State and steps of one training run (env, eval envs, agent, buffer, counters; the logs of its run folder:
    :class:`study.runs.RunLog`).

    With ``instruments`` (the default) the run also records the figures of :mod:`study.instruments` (their
    train.csv and evals.csv columns, eval_goals.csv); without, those columns stay empty and eval_goals.csv has
    no rows. Either way the run computes the same numbers: the instruments draw from no training stream.
    """

    def __init__(self, cfg: RunConfig, device: torch.device | None = None, instruments: bool = True) -> None:
        numerics.require(TRAINING_CODE_VERSION)  # a pinned version trains only where the libraries loaded pinned
        self.cfg = cfg
        self.seeds = derive_seeds(cfg.seed)
        configure_cpu(cfg.torch_threads)
        torch.manual_seed(self.seeds["torch"])
        self.device = device if device is not None else pick_device(cfg.device)
        self.env = envs.make_env(cfg.max_episode_steps)
        self.env.action_space.seed(self.seeds["action_space"])
        if cfg.train_reward_threshold is not None:  # the training env's reward, success and relabeling; not eval's
            self.env.unwrapped.distance_threshold = cfg.train_reward_threshold
        self.reward = envs.reward_fn(self.env)
        spaces = self.env.observation_space
        self.obs_dim = spaces["observation"].shape[0]
        self.goal_dim = spaces["desired_goal"].shape[0]
        act = self.env.action_space
        self.act_dim = act.shape[0]
        self.agent = make_agent(cfg, self.obs_dim, self.goal_dim, act.low.tolist(), act.high.tolist(), self.device)
        rng = np.random.default_rng(self.seeds["buffer"])
        self.buffer = make_buffer(cfg, self.obs_dim, self.goal_dim, self.act_dim, self.reward, rng)
        self.eval_envs = envs.EvalEnvs(envs.test_seeds(cfg.seed, cfg.eval_episodes), cfg.max_episode_steps)
        super().__init__(instruments)  # the logs: episode count, rows, timings
        self.goal_reference = _goal_reference(cfg.seed, self.env) if instruments else None
        self.updates = 0
        self.env_steps = 0
        self.env_seeded = False
        self.entropy_schedule = None
        if cfg.behaviour_entropy_schedule:
            from study.entropy_schedule import read_schedule

            self.entropy_schedule = read_schedule(schedule_path(cfg))
        self.alpha_schedule = None
        if cfg.alpha_schedule:
            from study.entropy_schedule import read_schedule

            self.alpha_schedule = read_schedule(schedule_path(cfg, "alpha_schedule"), "alpha")
        self.recent_inputs: np.ndarray | None = None
        """The policy inputs ``(T, obs_dim + goal_dim)`` of the last collected episode (checkpointed)."""
        self.last_success = 0.0

    # -- the three steps of Algorithm 1 -------------------------------------------------------------------
    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).to(self.device)

    def collect_episode(self) -> dict[str, float]:
        """One episode with the stochastic policy, stored in the buffer; returns success and return."""
        episode = self.start_episode()
        for t in range(self.cfg.max_episode_steps):
            b = self.agent.act_behaviour(self.policy_input(episode, t)[None], episode.log_scale)
            self.record_behaviour(episode, b)
            self.env_step(episode, t, b.action[0].cpu().numpy())
        return self.end_collect(episode)

    # -- collect_episode in steps, so that a group's members can act in one call per step ----------------
    def start_episode(self) -> Episode:
        """Reset the train env (seeded at the first episode) and the arrays of the episode to collect.

        Before the reset, what the arms set per episode: the curriculum's training threshold
        (:meth:`study.config.RunConfig.train_reward_threshold_at`) and TD3's exploration std
        (:meth:`study.config.RunConfig.exploration_std_at`); after it, the behaviour's std scale where the episode
        follows the behaviour entropy schedule (every ``behaviour_schedule_every``-th episode).
        """
        cfg = self.cfg
        T = cfg.max_episode_steps
        coming = self.episode + 1
        if cfg.train_reward_threshold_end is not None:
            self.env.unwrapped.distance_threshold = cfg.train_reward_threshold_at(coming)
        if isinstance(self.agent, TD3):
            self.agent.exploration_std = cfg.exploration_std_at(coming)
        if self.env_seeded:
            o, _ = self.env.reset()
        else:
            o, _ = self.env.reset(seed=self.seeds["env"])
            self.env_seeded = True
        ep = Episode(
            obs=np.empty((T + 1, self.obs_dim), np.float32),
            ag=np.empty((T + 1, self.goal_dim), np.float32),
            actions=np.empty((T, self.act_dim), np.float32),
            goal=o["desired_goal"].astype(np.float32),
            step=fastobs.stepper(self.env),  # env.step's numbers without its per-step name look-ups
        )
        ep.obs[0], ep.ag[0] = o["observation"], o["achieved_goal"]
        ep.draws = []
        if self.entropy_schedule is not None and coming % cfg.behaviour_schedule_every == 0:
            ep.log_scale = self.behaviour_log_scale(np.concatenate([ep.obs[0], ep.goal]))
        return ep

    def behaviour_log_scale(self, start_input: np.ndarray) -> float:
        """log of the pre-tanh std scale of the coming episode's behaviour: the one whose entropy estimate meets
        the schedule at this fraction of the run.

        The estimate (:func:`agents.behaviour.matching_log_scale`, its method stated there) is taken over the
        episode's start input ``(obs_dim + goal_dim,)`` and the last episode's inputs under the current policy,
        with :data:`MC_DRAWS` noise draws from the episode's own generator (:func:`arm_seed`: run seed, tag,
        episode): it draws nothing from a training stream, and its one state, the last episode's inputs, is in
        the checkpoint.

        TD3's behaviour is the pre-clip Gaussian ``N(mu(s), (c * exploration_std * action_scale)^2)``, whose entropy
        (:func:`agents.td3.exploration_entropy`) is exact and state-independent: ``log c`` is
        ``log(exploration_std_from_entropy(target) / exploration_std)``, no estimate and no draws.
        """
        episode = self.episode + 1
        target = schedule_value(self.entropy_schedule, episode, self.cfg.episodes)
        if isinstance(self.agent, TD3):
            scale = self.agent.actor.action_scale.cpu()
            std = exploration_std_from_entropy(target, self.act_dim, scale)
            return math.log(std) - math.log(self.agent.exploration_std)
        ref = start_input[None]
        if self.recent_inputs is not None:
            ref = np.concatenate([ref, self.recent_inputs])
        with torch.inference_mode():
            mean, log_std = (t.cpu().numpy() for t in self.agent.actor(self._tensor(ref)))
        rng = np.random.default_rng(arm_seed(self.cfg.seed, BEHAVIOUR, episode))
        eps = rng.standard_normal((len(ref), max(1, MC_DRAWS // len(ref)), self.act_dim))
        scale = self.agent.actor.action_scale.cpu().numpy()
        log_scale, _ = matching_log_scale(mean, log_std, target, eps, scale)
        return log_scale

    def record_behaviour(self, episode: Episode, b: Behaviour) -> None:
        """Keep a step's draw (fields ``(1, act_dim)``) for the episode's behaviour figures."""
        episode.draws.append(b)

    def behaviour_figures(self, episode: Episode) -> dict[str, float]:
        """train.csv's behaviour columns of a collected episode.

        ``behaviour_entropy``: ``-mean_t log pi_c(a_t | s_t)`` over the episode's steps, the behaviour's own
        log-density at its own draws (:func:`agents.behaviour.tanh_gaussian_entropy`, float64);
        ``action_std``: the std (ddof 0) over the steps of each of the first three action dimensions, averaged;
        ``behaviour_std_scale``: ``exp(log_scale)``.

        TD3's ``behaviour_entropy`` is the differential entropy of its pre-clip Gaussian exploration noise at the
        episode's std (:func:`agents.td3.exploration_entropy` of ``exploration_std * exp(log_scale)``, exact and
        state-independent; the clipped draws have no density at the bounds).
        """
        out = {"behaviour_entropy": math.nan}
        if isinstance(self.agent, TD3):
            std = self.agent.exploration_std
            std = std * math.exp(episode.log_scale) if episode.log_scale != 0.0 else std
            out["behaviour_entropy"] = exploration_entropy(std, self.act_dim, self.agent.actor.action_scale.cpu())
        elif episode.draws:
            mean, log_std, eps = (
                torch.cat([getattr(b, f) for b in episode.draws]).cpu().numpy() for f in ("mean", "log_std", "eps")
            )
            scale = self.agent.actor.action_scale.cpu().numpy()
            out["behaviour_entropy"] = tanh_gaussian_entropy(mean, log_std, eps[:, None, :], 0.0, scale)
        out["action_std"] = float(episode.actions[:, :3].astype(np.float64).std(axis=0).mean())
        out["behaviour_std_scale"] = math.exp(episode.log_scale)
        return out

    def policy_input(self, episode: Episode, t: int) -> torch.Tensor:
        """The policy's input at step ``t``: observation and goal, ``(obs_dim + goal_dim,)`` float32."""
        return self._tensor(np.concatenate([episode.obs[t], episode.goal]))

    def env_step(self, episode: Episode, t: int, action: np.ndarray) -> None:
        """Step the train env with ``action (act_dim,)`` float32 and record step ``t``."""
        episode.obs[t + 1], episode.ag[t + 1], r, episode.success = episode.step(action)
        episode.actions[t] = action
        episode.ret += float(r)

    def end_collect(self, episode: Episode) -> dict[str, float]:
        """Count the episode and store it in the buffer; returns success and return."""
        self.episode += 1
        self.env_steps += self.cfg.max_episode_steps
        self.buffer.add_episode(episode.obs, episode.ag, episode.goal, episode.actions, self.episode)
        self.recent_inputs = np.concatenate(
            [episode.obs[:-1], np.broadcast_to(episode.goal, (len(episode.actions), self.goal_dim))], axis=1
        )
        self.last_success = float(episode.success)
        row = {"train_success": float(episode.success), "episode_return": episode.ret}
        return row | self.behaviour_figures(episode)

    def ready_to_update(self) -> bool:
        """Whether this episode has updates: the buffer holds one batch and the config asks for updates."""
        return len(self.buffer) >= self.cfg.batch_size and self.cfg.updates_per_episode > 0

    def batch_tensors(self, batch) -> tuple[torch.Tensor, ...]:
        """``x (B, in)``, ``action (B, A)``, ``reward (B,)``, ``next_x (B, in)`` and the weights ``(B,)`` or None."""
        x = self._tensor(np.concatenate([batch.obs, batch.goal], axis=1))
        nx = self._tensor(np.concatenate([batch.next_obs, batch.goal], axis=1))
        w = None if batch.weights is None else self._tensor(batch.weights)
        return x, self._tensor(batch.action), self._tensor(batch.reward), nx, w

    def train_episode(self) -> dict[str, float]:
        """``updates_per_episode`` agent updates (none until the buffer holds one batch).

        Diagnostics stay tensors during the loop and reach the host once: means over the episode's updates
        (alpha: its value after the last update); replay figures from the last batch.
        """
        if not self.ready_to_update():
            return {}
        self.prepare_updates()
        diags = []
        batch = None
        for _ in range(self.cfg.updates_per_episode):
            batch = self.buffer.sample(self.cfg.batch_size)
            d, td = self.agent.update(*self.batch_tensors(batch))
            diags.append(d)
            self.after_update_checked(batch, td, diags)
        return self.episode_summary(torch.stack(diags).cpu().numpy(), batch)

    def prepare_updates(self) -> bool:
        """Set what the arms change before an episode's updates; True when the agent's temperature became fixed.

        The temperature switch (``alpha_switch_fraction``) fixes alpha from the first episode after that fraction
        of the run; a replayed temperature (``alpha_schedule``) fixes alpha at the schedule's value for this
        episode (:func:`agents.behaviour.schedule_value`, True when it differs from the last one); the dynamic HER
        share (``her_dynamic``) sets the buffer's relabel probability from the last 20 episodes' successes, this
        one's included. A TD3 agent has no temperature (its config has neither switch).
        """
        cfg = self.cfg
        switched = False
        if cfg.alpha_switch_fraction is not None and self.agent.alpha_fixed_at is None:
            if self.episode > cfg.episode_at(cfg.alpha_switch_fraction):
                self.agent.fix_alpha(cfg.alpha_switch_value)
                switched = True
        if self.alpha_schedule is not None:
            value = schedule_value(self.alpha_schedule, self.episode, cfg.episodes)
            if self.agent.alpha_fixed_at != value:
                self.agent.fix_alpha(value)
                switched = True
        if cfg.her_dynamic:
            successes = [r["train_success"] for r in self.train_rows] + [self.last_success]
            self.buffer.relabel_p = dynamic_relabel_probability(successes)
        return switched

    def after_update_checked(self, batch, td: torch.Tensor, diags: list[torch.Tensor]) -> None:
        """:meth:`after_update`, then count the update; a refused priority is reported as the divergence it is."""
        try:
            self.after_update(batch, td)
        except ValueError:  # e.g. the sum-tree refuses a NaN priority: name the divergence, not the symptom
            guard.check_episode(self.agent, torch.stack(diags).cpu().numpy(), self.episode, self.updates + 1)
            raise
        self.updates += 1

    def episode_summary(self, values: np.ndarray, batch) -> dict[str, float]:
        """The train.csv figures of an episode's updates: ``values (updates, len(DIAGNOSTICS))``, its last batch.

        Each of the agent's diagnostics is reduced over the updates as its train.csv column says (the mean, or the
        last update's value: :attr:`study.schema.Column.reduce`). Runs the divergence guard first (the agent must
        hold the weights after the episode's updates).
        """
        guard.check_episode(self.agent, values, self.episode, self.updates)  # once per episode, one host sync
        registry = schema.train()
        means = values.mean(0).tolist()
        out = {
            name: float(values[-1, i]) if registry.column(name).reduce == "last" else means[i]
            for i, name in enumerate(DIAGNOSTICS)
        }
        out.update(batch_diagnostics(batch, self.episode))
        if self.goal_reference is not None:  # the instruments' figures of the same batch
            out.update(instruments.batch_instruments(batch, self.goal_reference))
        if isinstance(self.buffer, PrioritizedReplayBuffer):
            out["per_beta"] = self.buffer.beta  # the beta of the last batch
        return out

    def after_update(self, batch, td: torch.Tensor) -> None:
        """Hook after each update: prioritized replay refreshes the batch's priorities from ``td (2, B)``."""
        if isinstance(self.buffer, PrioritizedReplayBuffer):
            self.buffer.update_priorities(batch.indices, td.cpu().numpy())  # one host transfer per update

    def evaluate(self) -> dict[str, Any]:
        """Deterministic evaluation on the run's fixed test goals; appends and returns the evals row.

        With the instruments, also ``initial_q``: both critics' Q of the deterministic action at each test
        episode's first state, averaged over the two critics and the test episodes; and the evaluation's
        eval_goals.csv rows.
        """
        agent = self.agent

        def policy(x: np.ndarray) -> np.ndarray:
            return agent.act(self._tensor(x), deterministic=True).cpu().numpy()

        res = self.eval_envs.run(policy)
        row = {
            "episode": self.episode,
            "env_steps": self.env_steps,
            "success_rate": res.success_rate,
            "mean_final_distance": res.mean_final_distance,
        }
        if self.instruments:
            with torch.inference_mode():
                x0 = self._tensor(res.first_inputs)
                row["initial_q"] = float(agent.critic(x0, agent.act(x0, deterministic=True)).mean())
            self.eval_goal_rows += instruments.eval_goal_rows(self.episode, res.final_distances, res.min_distances)
        self.evals.append(row)
        return row

    # -- the loop -----------------------------------------------------------------------------------------
    def step_episode(self) -> None:
        """Collect one episode, update, and evaluate when the schedule says so."""
        t0 = time.perf_counter()
        row: dict[str, Any] = self.collect_episode()
        t1 = time.perf_counter()
        row.update(self.train_episode())
        self.end_episode(row, t1 - t0, time.perf_counter() - t1)

    def end_episode(self, row: dict[str, Any], collect_s: float, update_s: float) -> None:
        """Log the episode's train.csv row and timings, and evaluate when the schedule says so."""
        row.update(episode=self.episode, env_steps=self.env_steps, updates=self.updates, buffer_fill=len(self.buffer))
        self.train_rows.append(row)
        self.timings["collect_s"] += collect_s
        self.timings["update_s"] += update_s
        if self.episode % self.cfg.eval_interval == 0:
            self.timed_evaluate()

    def actor_state(self) -> dict[str, torch.Tensor]:
        """The actor's weights for ``actor.safetensors`` (contiguous CPU tensors)."""
        return {k: v.contiguous().cpu() for k, v in self.agent.actor.state_dict().items()}


_GOAL_REFERENCES: dict[int, instruments.GoalReference] = {}


def _goal_reference(seed: int, env: Any) -> instruments.GoalReference:
    """The run's reference goals (:class:`study.instruments.GoalReference`, drawn with the train ``env``'s
    ``_sample_goal`` from their own generator), built once per seed and process."""
    if seed not in _GOAL_REFERENCES:
        _GOAL_REFERENCES[seed] = instruments.GoalReference.for_run(seed, env=env)
    return _GOAL_REFERENCES[seed]


class RunSession:
    """One run's trainer and its run folder's writer (:class:`study.runs.RunWriter`): resume, progress writes,
    checkpoints, then the complete or failed state.

    Shared by :func:`train_run` (one run) and :func:`study.group.train_group` (several runs whose updates go
    in lockstep). Without ``out_dir`` nothing is written. ``extra`` goes into every run.json written.
    """

    def __init__(
        self,
        cfg: RunConfig,
        out_dir: Path | None,
        resume: bool = True,
        extra: dict[str, Any] | None = None,
        instruments: bool = True,
    ) -> None:
        self.cfg = cfg
        start = time.perf_counter()
        self.trainer = trainer = Trainer(cfg, instruments=instruments)
        self.writer = RunWriter(out_dir, trainer, start=start, checkpoints=True, extra=extra)
        resumed = self.writer.resume() if resume else None
        self.writer.running()
        if resumed is None:
            trainer.timed_evaluate()

    @property
    def done(self) -> bool:
        return self.trainer.episode >= self.cfg.episodes

    def after_episode(self) -> None:
        """The CSVs at every evaluation, a checkpoint every ``checkpoint_every`` episodes (reads torch's RNG)."""
        self.writer.after_episode()

    def fail(self, error: Exception) -> None:
        """Mark the run failed with ``error`` as the reason (unless nothing can be written any more)."""
        self.writer.failed(error)

    def finish(self) -> RunResult:
        """Write the final CSVs, the actor and the complete run.json; remove the checkpoint."""
        result = self.writer.complete()
        self.trainer.eval_envs.close()
        return result


def train_run(
    cfg: RunConfig,
    out_dir: Path | None = None,
    progress: bool = True,
    resume: bool = True,
    lock: bool = True,
    instruments: bool = True,
) -> RunResult:
    """Train one run of ``cfg``; when ``out_dir`` is given, write its run folder there (atomically).

    evals.csv, train.csv and eval_goals.csv are rewritten at every evaluation so that progress is visible; run.json says
    ``complete: false`` until the last write. With ``out_dir``, a checkpoint is written every
    ``cfg.checkpoint_every`` episodes (:mod:`study.checkpoint`) and removed when the run completes; with
    ``resume`` (the default) a checkpoint of the same config is picked up, so a run killed at any point and
    started again ends with the same evals.csv and train.csv, byte for byte, as an uninterrupted one.
    A run that raises (e.g. :class:`study.guard.NonFiniteError`) is marked ``failed`` with the reason in run.json.
    With ``lock`` (the default) the run folder is locked while it trains (:func:`study.runs.run_lock`; a
    caller that already holds the lock passes ``lock=False``). A config with ``implementation = "sb3"`` is
    trained by Stable-Baselines3 instead (:func:`study.sb3.train_run`, the same run folder). ``instruments``
    (the default) records :mod:`study.instruments`' figures (see :class:`Trainer`).
    """
    if cfg.implementation == "sb3":
        from study import sb3

        return sb3.train_run(cfg, out_dir, progress, resume, lock, instruments)
    if out_dir is not None and lock:
        with run_lock(Path(out_dir), design.lock_dir(Path(out_dir))):
            return train_run(cfg, out_dir, progress, resume, lock=False, instruments=instruments)
    session = RunSession(cfg, out_dir, resume, instruments=instruments)
    trainer = session.trainer
    try:
        with progress_bar(f"{cfg.variant} seed {cfg.seed}", trainer.episode, cfg.episodes, progress) as bar:
            while not session.done:
                trainer.step_episode()
                last = trainer.train_rows[-1]
                bar.update(1)
                bar.set_postfix(
                    success=f"{trainer.evals[-1]['success_rate']:.2f}",
                    alpha=f"{last.get('alpha', float('nan')):.3g}",
                    refresh=False,
                )
                session.after_episode()
    except Exception as e:
        session.fail(e)  # nothing more can be written after a RunWriteError; earlier files stay as they were
        raise
    return session.finish()
