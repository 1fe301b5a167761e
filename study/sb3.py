"""The protocol trained by Stable-Baselines3 (SB3 SAC + HerReplayBuffer) instead of ``agents/``: the sb3 variants.

A config with ``implementation = "sb3"`` is trained here (:func:`train_run`, reached through
:func:`study.train.train_run`). SB3 collects the episodes and makes the updates with its own code, configured to
the protocol (:func:`sb3_kwargs`): 100 gradient steps after every episode from the first one on, batch 64,
10,000 transitions, learning rate 3e-4, tau 0.005, gamma 0.99, automatic entropy coefficient from 0.2 with
target entropy -4, hidden layers (256, 256), HER "final" with ``n_sampled_goal = her_k``, one torch thread.
Everything the study reads is this project's own: the evaluation is :class:`study.envs.EvalEnvs` on the run's
fixed test goals with the deterministic action of SB3's actor, and the run folder has the files, columns and
run.json keys of every other run (:mod:`study.runs`).

train.csv: the columns that have a meaning for SB3 are filled with this project's definitions, read from the
values SB3 computes in its own update: ``critic_loss`` is twice SB3's logged ``train/critic_loss`` (SB3 logs
half the sum of the two critics' mean squared errors, ours is the sum), ``actor_loss`` is SB3's logged
``train/actor_loss`` (the same definition); ``entropy`` (-log pi of the actor's sample at the batch states),
``alpha`` (the coefficient the episode's last update used), ``alpha_loss`` (``-alpha (log pi + target)``, ours;
SB3's own loss is on ``log alpha``) and ``mean_q`` (both critics at the batch's actions) come from wrappers that
read SB3's tensors without changing them. ``relabeled_frac`` is the share of the last batch that SB3 relabels
(``int(her_ratio * batch) / batch``, exactly 0.5 for k = 1) and ``relabeled_reward0_frac`` the share of those rows
with reward 0. Of the instruments (:mod:`study.instruments`), SB3's last batch gives all three batch figures
(its relabeled rows are its last ``int(her_ratio * batch)``; the achieved goal at t+1 is its next observation's),
and the evaluation gives ``initial_q`` (SB3's two critics at the deterministic action) and eval_goals.csv. SB3
does not expose which stored transitions it sampled, so ``sample_age_*`` and ``relabel_goal_dist`` stay empty,
and so do the PER columns (no prioritized replay).

Stable-Baselines3 is an optional extra (``requirements-bench.lock``). This module imports it only when a run
is trained; without it :func:`require_sb3` raises :class:`SB3MissingError` with the install command. An sb3 run
writes no checkpoint: interrupted, it starts again from episode 0.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from study import schema
from study.config import TRAINING_CODE_VERSION, RunConfig, check_sb3_config
from study.runs import RunLog, RunResult, RunWriter, package_versions, progress_bar, run_lock

if TYPE_CHECKING:
    import torch

INSTALL = "pip install -c requirements.lock -r requirements-bench.lock"
"""The command that installs the bench extra (Stable-Baselines3 at its pinned version); ``make bench`` runs it."""
OBS_KEYS = ("achieved_goal", "desired_goal", "observation")
"""The order in which SB3's ``MultiInputPolicy`` concatenates FetchReach's dict observation (the Dict space
sorts its keys): the actor's input is ``(achieved_goal (3), desired_goal (3), observation (10))``, 16 values."""


class SB3MissingError(ImportError):
    """An sb3 run was asked for, but Stable-Baselines3 is not installed; the message gives the install command."""


def sb3_available() -> bool:
    """Whether Stable-Baselines3 can be imported (without importing it)."""
    return importlib.util.find_spec("stable_baselines3") is not None


def require_sb3() -> Any:
    """The ``stable_baselines3`` module; :class:`SB3MissingError` naming the install command when it is missing."""
    try:
        import stable_baselines3
    except ImportError as e:
        raise SB3MissingError(
            f'this run has implementation = "sb3" and needs Stable-Baselines3, the bench extra, which is not '
            f"installed ({e}). Install it with: {INSTALL} (or make bench)"
        ) from e
    return stable_baselines3


def her_settings(cfg: RunConfig) -> dict[str, Any] | None:
    """SB3's ``replay_buffer_kwargs`` for ``cfg.her`` (strategy and n_sampled_goal), or None without HER."""
    if cfg.her == "none":
        return None
    strategy = "future" if cfg.her == "future" else "final"
    return {"goal_selection_strategy": strategy, "n_sampled_goal": cfg.her_k}


def sb3_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """The keyword arguments of SB3's ``SAC`` for ``cfg`` (all but the policy, env, replay class and device).

    ``learning_starts = 0``: SB3 then acts with its policy from the first step (no uniform warm-up, like ours)
    and trains after every episode from the first on (``num_timesteps > learning_starts``).
    """
    check_sb3_config(cfg)
    ent_coef: str | float = f"auto_{cfg.alpha_init!r}" if cfg.learn_alpha else float(cfg.alpha_init)
    kwargs: dict[str, Any] = {
        "learning_rate": cfg.actor_lr,
        "buffer_size": cfg.buffer_size,
        "learning_starts": 0,
        "batch_size": cfg.batch_size,
        "tau": cfg.tau,
        "gamma": cfg.gamma,
        "train_freq": (1, "episode"),
        "gradient_steps": cfg.updates_per_episode,
        "ent_coef": ent_coef,
        "target_entropy": "auto" if cfg.target_entropy is None else float(cfg.target_entropy),
        "policy_kwargs": {"net_arch": list(cfg.hidden_sizes)},
        "seed": cfg.seed,
        "verbose": 0,
    }
    her = her_settings(cfg)
    if her is not None:
        kwargs["replay_buffer_kwargs"] = her
    return kwargs


# -- inputs and the shipped actor --------------------------------------------------------------------------------
def sb3_inputs(x: np.ndarray, in_dim: int) -> np.ndarray:
    """The SB3 actor's input ``(n, in_dim)`` from the project's ``x (n, obs_dim + goal_dim)``.

    ``x`` is ``(observation, desired_goal)``; SB3's actor reads ``(achieved_goal, desired_goal, observation)``
    (:data:`OBS_KEYS`), ``in_dim = obs_dim + 2 goal_dim``. FetchReach's achieved goal is the gripper position,
    the first ``goal_dim`` entries of the observation, so it is taken from there (the same values, bit for bit).
    """
    goal_dim = in_dim - x.shape[1]
    obs_dim = x.shape[1] - goal_dim
    return np.concatenate([x[:, :goal_dim], x[:, obs_dim:], x[:, :obs_dim]], axis=1)


def obs_dict(x: torch.Tensor, goal_dim: int) -> dict[str, torch.Tensor]:
    """SB3's dict observation from the project's ``x (n, obs_dim + goal_dim)``: each value ``(n, dim)``."""
    obs_dim = x.shape[1] - goal_dim
    return {"achieved_goal": x[:, :goal_dim], "desired_goal": x[:, obs_dim:], "observation": x[:, :obs_dim]}


def actor_weights(model: Any) -> dict[str, torch.Tensor]:
    """SB3's actor as an :class:`agents.networks.Actor` state dict (its input: :func:`sb3_inputs`).

    SB3's ``latent_pi`` Linear layers are the trunk's (same indices, ReLU between them and after the last);
    its ``mu`` and ``log_std`` heads are stacked into the one ``head`` (mean rows first, as ``Actor.forward``
    splits them); the clamp of log-std to [-20, 2] and the deterministic action ``tanh(mu)`` are the same in
    both, and ``action_scale``/``action_bias`` come from the action space (1 and 0 for FetchReach).
    """
    import torch

    sd = model.actor.state_dict()
    out = {k.replace("latent_pi.", "trunk.", 1): v for k, v in sd.items() if k.startswith("latent_pi.")}
    out["head.weight"] = torch.cat([sd["mu.weight"], sd["log_std.weight"]])
    out["head.bias"] = torch.cat([sd["mu.bias"], sd["log_std.bias"]])
    space = model.action_space
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    out["action_scale"] = (high - low) / 2.0
    out["action_bias"] = (high + low) / 2.0
    return {k: v.detach().cpu().contiguous().clone() for k, v in out.items()}


# -- the run ----------------------------------------------------------------------------------------------------
class _Probe:
    """Reads the per-update values of SB3's ``SAC.train`` that its logger does not keep, changing nothing.

    ``actor.action_log_prob`` with gradients enabled is the first call of every gradient step (the sample at
    the batch states that the temperature and actor losses use): it records the batch mean of log pi and that
    step's coefficient. A forward hook on the critic records both critics' mean Q at the batch's own actions (the call
    whose actions need no gradient). ``replay_buffer.sample`` keeps the last batch.
    """

    def __init__(self, model: Any, reference: Any = None) -> None:
        import torch

        self.model = model
        self.reference = reference
        """The run's :class:`study.instruments.GoalReference`, or None without the instruments."""
        self.steps: list[torch.Tensor] = []
        self.q: list[torch.Tensor] = []
        self.batch: Any = None
        action_log_prob = model.actor.action_log_prob
        sample = model.replay_buffer.sample

        def recorded_action_log_prob(obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
            action, log_prob = action_log_prob(obs)
            if torch.is_grad_enabled():
                self.steps.append(torch.stack([log_prob.detach().mean(), self.coefficient().reshape(())]))
            return action, log_prob

        def recorded_sample(*args: Any, **kwargs: Any) -> Any:
            self.batch = sample(*args, **kwargs)
            return self.batch

        def critic_hook(_module: Any, args: tuple[Any, ...], out: tuple[torch.Tensor, ...]) -> None:
            if torch.is_grad_enabled() and not args[1].requires_grad:
                self.q.append(torch.cat(out, dim=1).detach().mean())

        model.actor.action_log_prob = recorded_action_log_prob
        model.replay_buffer.sample = recorded_sample
        model.critic.register_forward_hook(critic_hook)

    def coefficient(self) -> torch.Tensor:
        """The entropy coefficient SB3 uses right now (before this step's temperature update)."""
        import torch

        if self.model.log_ent_coef is not None:
            return torch.exp(self.model.log_ent_coef.detach())
        return self.model.ent_coef_tensor

    def episode_figures(self, n_updates: int, target_entropy: float) -> dict[str, float]:
        """The train.csv figures of the episode's ``n_updates`` gradient steps; empties the records."""
        import torch

        if len(self.steps) != n_updates or len(self.q) != n_updates:
            raise RuntimeError(
                f"the SB3 probe saw {len(self.steps)} actor samples and {len(self.q)} critic evaluations for "
                f"{n_updates} gradient steps: this Stable-Baselines3 version's SAC.train differs from the one "
                "study/sb3.py was written against (2.9.2)"
            )
        steps = torch.stack(self.steps).cpu().numpy().astype(np.float64)  # (n_updates, 2): mean log pi, alpha
        log_pi, alpha = steps[:, 0], steps[:, 1]
        logged = self.model.logger.name_to_value
        learned = self.model.log_ent_coef is not None
        out = {
            "critic_loss": 2.0 * float(logged["train/critic_loss"]),
            "actor_loss": float(logged["train/actor_loss"]),
            "alpha": float(alpha[-1]),
            "alpha_loss": float(np.mean(-alpha * (log_pi + target_entropy))) if learned else 0.0,
            "entropy": float(np.mean(-log_pi)),
            "mean_q": float(torch.stack(self.q).mean()),
        }
        out.update(self.batch_figures())
        self.steps.clear()
        self.q.clear()
        return out

    def batch_figures(self) -> dict[str, float]:
        """Relabeled share and its reward-0 share in the last batch (SB3 puts its relabeled rows last); with the
        instruments, their batch figures (:func:`study.instruments.batch_instruments`)."""
        from study import instruments

        buffer = self.model.replay_buffer
        rewards = self.batch.rewards.detach().cpu().numpy().reshape(-1)
        n = len(rewards)
        n_virtual = int(buffer.her_ratio * n) if hasattr(buffer, "her_ratio") else 0
        out = {"relabeled_frac": n_virtual / n, "relabeled_reward0_frac": math.nan}
        if n_virtual:
            out["relabeled_reward0_frac"] = float((rewards[n - n_virtual :] == 0).mean())
        if self.reference is not None:
            goal = self.batch.observations["desired_goal"].detach().cpu().numpy()
            ag = self.batch.next_observations["achieved_goal"].detach().cpu().numpy()
            relabeled = np.arange(n) >= n - n_virtual
            out.update(instruments.row_instruments(rewards, relabeled, goal, ag, self.reference))
        return out


class SB3Trainer(RunLog):
    """One sb3 run: SB3's SAC on the train env, the run's evaluation envs, and the logs the run folder gets
    (:class:`study.runs.RunLog`)."""

    def __init__(self, cfg: RunConfig, instruments: bool = True) -> None:

        from agents import configure_cpu, pick_device
        from study import envs, numerics
        from study.instruments import GoalReference

        numerics.require(TRAINING_CODE_VERSION)  # a pinned version trains only where the libraries loaded pinned
        sb3 = require_sb3()
        from stable_baselines3 import SAC, HerReplayBuffer
        from stable_baselines3.common.buffers import DictReplayBuffer

        self.cfg = cfg
        self.sb3_version = sb3.__version__
        configure_cpu(cfg.torch_threads)
        self.device = pick_device(cfg.device)
        self.eval_envs = envs.EvalEnvs(envs.test_seeds(cfg.seed, cfg.eval_episodes), cfg.max_episode_steps)
        env = envs.make_env(cfg.max_episode_steps)
        self.goal_dim = env.observation_space["desired_goal"].shape[0]
        self.settings = sb3_kwargs(cfg)
        buffer_class = HerReplayBuffer if her_settings(cfg) is not None else DictReplayBuffer
        self.model = SAC("MultiInputPolicy", env, replay_buffer_class=buffer_class, device=self.device, **self.settings)
        self.settings["replay_buffer_class"] = buffer_class.__name__
        self.target_entropy = float(self.model.target_entropy)
        super().__init__(instruments)  # the logs: episode count, rows, timings
        self.probe = _Probe(self.model, GoalReference.for_run(cfg.seed, env=env) if instruments else None)
        self._return = 0.0
        self._finished: dict[str, float] | None = None
        self._updates = 0
        self._t = time.perf_counter()

    # -- what SB3's learn loop calls (through the callback) -----------------------------------------------
    def rollout_start(self) -> None:
        """Before each episode: the previous episode's row (after its updates), then its evaluation if due."""
        if self._finished is not None:
            self.timings["update_s"] += time.perf_counter() - self._t
            self.end_episode()
        self._t = time.perf_counter()

    def step(self, rewards: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """After each env step (``rewards (1,)``, ``dones (1,)``, one info per env): return and final success."""
        self._return += float(rewards[0])
        if dones[0]:
            self._finished = {"train_success": float(infos[0]["is_success"]), "episode_return": self._return}
            self._return = 0.0

    def rollout_end(self) -> None:
        self.timings["collect_s"] += time.perf_counter() - self._t
        self._t = time.perf_counter()

    # -- rows and evaluations -----------------------------------------------------------------------------
    def end_episode(self) -> None:
        """Append the finished episode's train.csv row; evaluate when the schedule says so."""
        model = self.model
        row: dict[str, Any] = dict(self._finished or {})
        self._finished = None
        self.episode += 1
        updates = int(model._n_updates)
        if updates > self._updates:
            row.update(self.probe.episode_figures(updates - self._updates, self.target_entropy))
            self.check_finite(row)
        self._updates = updates
        row.update(
            episode=self.episode,
            env_steps=int(model.num_timesteps),
            updates=updates,
            buffer_fill=int(model.replay_buffer.size()),
        )
        self.train_rows.append(row)
        if self.episode % self.cfg.eval_interval == 0:
            self.timed_evaluate()

    def check_finite(self, row: dict[str, Any]) -> None:
        """Raise :class:`study.guard.NonFiniteError` when the episode's losses or SB3's weights are not finite."""
        import torch

        from study.guard import FIX, NonFiniteError

        names = schema.train().flagged("finite_when_updating")
        bad = [n for n in names if not math.isfinite(row.get(n, math.nan))]
        params = [p.detach().reshape(-1) for p in self.model.policy.parameters()]
        if self.model.log_ent_coef is not None:
            params.append(self.model.log_ent_coef.detach().reshape(-1))
        if bad or not bool(torch.cat(params).isfinite().all()):
            what = f"non-finite {', '.join(bad)}" if bad else "non-finite SB3 weights"
            raise NonFiniteError(f"{what} at episode {self.episode} (update {self.model._n_updates} of the run). {FIX}")

    def evaluate(self) -> dict[str, Any]:
        """The project's evaluation: the run's fixed test goals, SB3's actor's deterministic action ``tanh(mu)``;
        with the instruments, ``initial_q`` (both critics' mean, as :meth:`study.train.Trainer.evaluate`) and the
        evaluation's eval_goals.csv rows."""
        import torch

        from study import instruments

        actor, device, goal_dim = self.model.actor, self.model.device, self.goal_dim

        def policy(x: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return actor(obs_dict(torch.from_numpy(x).to(device), goal_dim), deterministic=True).cpu().numpy()

        res = self.eval_envs.run(policy)
        row = {
            "episode": self.episode,
            "env_steps": int(self.model.num_timesteps),
            "success_rate": res.success_rate,
            "mean_final_distance": res.mean_final_distance,
        }
        if self.instruments:
            with torch.no_grad():  # the probe's critic hook records only the updates' calls, with gradients
                obs = obs_dict(torch.from_numpy(res.first_inputs).to(device), goal_dim)
                q = self.model.critic(obs, actor(obs, deterministic=True))
                row["initial_q"] = float(torch.cat(q, dim=1).mean())
            self.eval_goal_rows += instruments.eval_goal_rows(self.episode, res.final_distances, res.min_distances)
        self.evals.append(row)
        return row

    def learn(self, on_episode: Callable[[SB3Trainer], None] | None = None) -> None:
        """The episode-0 evaluation, SB3's ``learn`` for ``cfg.episodes`` episodes, then the last episode's row.

        ``on_episode(trainer)`` is called after every episode's row (and evaluation). ``log_interval=None``
        keeps SB3 from dumping its logger, so the values its ``train`` recorded are there at the next rollout.
        """
        self.timed_evaluate()
        steps = self.cfg.episodes * self.cfg.max_episode_steps
        self._t = time.perf_counter()
        self.model.learn(total_timesteps=steps, callback=_callback(self, on_episode), log_interval=None)
        if self._finished is not None:
            self.timings["update_s"] += time.perf_counter() - self._t
            self.end_episode()
            if on_episode is not None:
                on_episode(self)

    def actor_state(self) -> dict[str, torch.Tensor]:
        """SB3's actor as ours (:func:`actor_weights`), for ``actor.safetensors``."""
        return actor_weights(self.model)

    def run_json_keys(self) -> dict[str, Any]:
        """run.json of an sb3 run: the package versions with SB3's, ``implementation`` and SB3's settings."""
        return {
            "packages": package_versions() | {"stable-baselines3": self.sb3_version},
            "implementation": self.cfg.implementation,
            "sb3_settings": {k: list(v) if isinstance(v, tuple) else v for k, v in self.settings.items()},
        }


def _callback(trainer: SB3Trainer, on_episode: Callable[[SB3Trainer], None] | None) -> Any:
    """An SB3 callback that hands the learn loop's rollout starts, steps and rollout ends to ``trainer``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeEnds(BaseCallback):
        def _on_rollout_start(self) -> None:
            done = trainer.episode
            trainer.rollout_start()
            if on_episode is not None and trainer.episode > done:
                on_episode(trainer)

        def _on_step(self) -> bool:
            trainer.step(self.locals["rewards"], self.locals["dones"], self.locals["infos"])
            return True

        def _on_rollout_end(self) -> None:
            trainer.rollout_end()

    return EpisodeEnds()


def train_run(
    cfg: RunConfig,
    out_dir: Path | None = None,
    progress: bool = True,
    resume: bool = True,
    lock: bool = True,
    instruments: bool = True,
) -> RunResult:
    """Train the sb3 run ``cfg``; with ``out_dir``, write its run folder there (as :func:`study.train.train_run`).

    The run folder is written by :class:`study.runs.RunWriter`, as every run's: the CSVs are rewritten at every
    evaluation after the first and run.json says ``complete: false`` until the last write; the final actor is
    written as :func:`actor_weights`. ``resume`` is accepted for the caller's signature, but an
    sb3 run has no checkpoint and always starts from episode 0. A run that raises is marked ``failed``.
    ``instruments`` as in :class:`SB3Trainer`.
    """
    from study import design

    if out_dir is not None and lock:
        with run_lock(Path(out_dir), design.lock_dir(Path(out_dir))):
            return train_run(cfg, out_dir, progress, resume, lock=False, instruments=instruments)
    check_sb3_config(cfg)
    start = time.perf_counter()
    trainer = SB3Trainer(cfg, instruments)
    writer = RunWriter(out_dir, trainer, start=start)
    writer.running()
    try:
        with progress_bar(f"{cfg.variant} seed {cfg.seed}", 0, cfg.episodes, progress) as bar:

            def advance(t: SB3Trainer) -> None:
                writer.after_episode()
                bar.update(1)
                last = t.train_rows[-1]
                alpha = last.get("alpha", math.nan)
                bar.set_postfix(success=f"{t.evals[-1]['success_rate']:.2f}", alpha=f"{alpha:.3g}", refresh=False)

            trainer.learn(advance)
    except Exception as e:
        writer.failed(e)  # nothing more can be written after a RunWriteError; earlier files stay as they were
        trainer.eval_envs.close()
        raise
    result = writer.complete()
    trainer.eval_envs.close()
    return result
