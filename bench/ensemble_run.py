"""A protocol run of ``S`` seeds of one variant in one process with :class:`agents.ensemble.EnsembleSAC`.

Benchmark only: it measures what the batched seed ensemble would give the study (issue 9's largest lever);
the study itself still trains each (variant, seed) alone with :class:`study.train.Trainer`. Each seed keeps its
own train env (seeded like the Trainer's), replay buffer and sampling stream, test goals, weights init and
policy-noise stream; one policy call per step serves all seeds' envs, one update all seeds' batches, one
policy call per evaluation step all seeds' 100 test episodes. The numbers differ from the Trainer's (another
init scheme and noise stream, batched matmuls), so adopting it would bump ``TRAINING_CODE_VERSION``.
Uniform replay only (``core``, ``no_her``, ``future_k4``, ``fixed_alpha``, ``large_buffer``; not ``per``).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from agents import SACConfig
from agents.ensemble import EnsembleSAC
from study import envs, fastobs
from study.config import RunConfig
from study.train import derive_seeds, make_buffer


class EnsembleRun:
    def __init__(self, cfgs: list[RunConfig]) -> None:
        if len({c.variant for c in cfgs}) != 1:
            raise ValueError("one variant per ensemble")
        c = self.cfg = cfgs[0]
        if c.prioritized:
            raise ValueError("the ensemble run supports uniform replay only")
        torch.set_num_threads(c.torch_threads)
        self.S = len(cfgs)
        self.seeds = [derive_seeds(x.seed) for x in cfgs]
        self.envs = [envs.make_env(c.max_episode_steps) for _ in cfgs]
        for env, sd in zip(self.envs, self.seeds, strict=True):
            env.action_space.seed(sd["action_space"])
        self.steppers = [fastobs.stepper(env) for env in self.envs]
        reward = envs.reward_fn(self.envs[0])
        self.buffers = [
            make_buffer(x, 10, 3, 4, reward, np.random.default_rng(sd["buffer"]))
            for x, sd in zip(cfgs, self.seeds, strict=True)
        ]
        self.eval_envs = [envs.EvalEnvs(envs.test_seeds(x.seed, x.eval_episodes), x.max_episode_steps) for x in cfgs]
        sac_cfg = SACConfig(
            obs_dim=10,
            goal_dim=3,
            act_dim=4,
            hidden_sizes=c.hidden_sizes,
            gamma=c.gamma,
            tau=c.tau,
            actor_lr=c.actor_lr,
            critic_lr=c.critic_lr,
            alpha_lr=c.alpha_lr,
            alpha_init=c.alpha_init,
            learn_alpha=c.learn_alpha,
        )
        self.agent = EnsembleSAC(sac_cfg, [sd["torch"] for sd in self.seeds], [-1.0] * 4, [1.0] * 4)
        self.episode = 0
        self.evals: list[list[float]] = []
        self.timings = {"collect_s": 0.0, "update_s": 0.0, "eval_s": 0.0}

    def collect(self) -> None:
        T, S = self.cfg.max_episode_steps, self.S
        obs = np.empty((S, T + 1, 10), np.float32)
        ag = np.empty((S, T + 1, 3), np.float32)
        act = np.empty((S, T, 4), np.float32)
        goal = np.empty((S, 3), np.float32)
        for i, (env, sd) in enumerate(zip(self.envs, self.seeds, strict=True)):
            o, _ = env.reset(seed=sd["env"]) if self.episode == 0 else env.reset()
            obs[i, 0], ag[i, 0], goal[i] = o["observation"], o["achieved_goal"], o["desired_goal"]
        for t in range(T):
            x = torch.from_numpy(np.concatenate([obs[:, t], goal], axis=1))[:, None]  # (S, 1, 13)
            a = self.agent.act(x)[:, 0].numpy()
            for i, step in enumerate(self.steppers):
                obs[i, t + 1], ag[i, t + 1], _, _ = step(a[i])
            act[:, t] = a
        self.episode += 1
        for i, buf in enumerate(self.buffers):
            buf.add_episode(obs[i], ag[i], goal[i], act[i], self.episode)

    def train(self) -> None:
        c = self.cfg
        if len(self.buffers[0]) < c.batch_size:
            return
        for _ in range(c.updates_per_episode):
            bs = [b.sample(c.batch_size) for b in self.buffers]
            x = torch.from_numpy(np.stack([np.concatenate([b.obs, b.goal], axis=1) for b in bs]))
            nx = torch.from_numpy(np.stack([np.concatenate([b.next_obs, b.goal], axis=1) for b in bs]))
            a = torch.from_numpy(np.stack([b.action for b in bs]))
            r = torch.from_numpy(np.stack([b.reward for b in bs]))
            self.agent.update(x, a, r, nx)

    def evaluate(self) -> list[float]:
        t0 = time.perf_counter()
        batches = [ev._batch for ev in self.eval_envs]
        if any(b is None for b in batches):
            raise ValueError("the ensemble evaluation needs the fast batched path")
        state = [b.reset(ev.seeds) for b, ev in zip(batches, self.eval_envs, strict=True)]
        obs = [s[0] for s in state]
        desired = [s[2] for s in state]
        for _ in range(self.cfg.max_episode_steps):
            x = np.stack([np.concatenate([o, d], axis=1) for o, d in zip(obs, desired, strict=True)])
            acts = self.agent.act(torch.from_numpy(x.astype(np.float32)), deterministic=True).numpy()
            out = [b.step(acts[i]) for i, b in enumerate(batches)]
            obs = [o[0] for o in out]
        rates = [float(o[2].astype(bool).mean()) for o in out]
        self.evals.append(rates)
        self.timings["eval_s"] += time.perf_counter() - t0
        return rates

    def run(self, episodes: int) -> list[float]:
        """Train every seed for ``episodes`` episodes on the protocol's cadence; the last evaluation per seed."""
        self.evaluate()
        while self.episode < episodes:
            t0 = time.perf_counter()
            self.collect()
            t1 = time.perf_counter()
            self.train()
            self.timings["collect_s"] += t1 - t0
            self.timings["update_s"] += time.perf_counter() - t1
            if self.episode % self.cfg.eval_interval == 0:
                self.evaluate()
        return self.evals[-1]
