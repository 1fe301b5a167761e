"""SAC for ``S`` independent seeds at once: a leading seed dimension on every weight (issue 9's batched ensemble).

At batch 64 one SAC update is bound by per-operator overhead, not arithmetic (about 150 small operators for 28
matrix products). Stacking ``S`` seeds' weights makes every operator serve all seeds: the matmuls become
``torch.baddbmm`` over ``(S, B, in) x (S, in, out)`` (critics: ``2S`` members, ``2s`` and ``2s + 1`` are seed
``s``'s twin critics), the losses are sums over seeds of each seed's own loss (so each seed's gradients are
exactly its own loss's), and one fused Adam serves each group of parameters (Adam is elementwise: a seed's
update depends only on its own slices). The maths per seed is :class:`agents.sac.SAC`'s.

Not used by the study's training yet (each run still trains its seed alone with :class:`agents.sac.SAC`); the
benchmark measures it, and ``tests/test_fastpath.py`` checks whether a seed's numbers are the same alone and
inside a batch.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F

from agents.networks import LOG_STD_MAX, LOG_STD_MIN, EnsembleLinear, squashed_gaussian
from agents.sac import SACConfig, _adam, polyak_update


def _init_members(layer: EnsembleLinear, generators: list[torch.Generator], per: int) -> None:
    """Member ``m`` of ``layer`` drawn from ``generators[m // per]`` (nn.Linear's default init bounds)."""
    bound = 1.0 / math.sqrt(layer.weight.shape[1])
    with torch.no_grad():
        for m in range(layer.weight.shape[0]):
            g = generators[m // per]
            layer.weight[m].uniform_(-bound, bound, generator=g)
            layer.bias[m].uniform_(-bound, bound, generator=g)


class EnsembleActor(nn.Module):
    """``S`` tanh-squashed Gaussian actors: inputs ``(S, B, in)``, actions ``(S, B, act_dim)``."""

    def __init__(self, n: int, in_dim: int, act_dim: int, hidden: tuple[int, ...], low, high) -> None:
        super().__init__()
        dims = (in_dim, *hidden)
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.head = EnsembleLinear(n, dims[-1], 2 * act_dim)
        low = torch.as_tensor(low, dtype=torch.float32)
        high = torch.as_tensor(high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = x
        for layer in self.layers:
            h = F.relu(layer(h))
        mean, log_std = self.head(h).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(
        self, x: torch.Tensor, generators: list[torch.Generator] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized actions ``(S, B, A)`` and log-probabilities ``(S, B)`` (as ``Actor.sample``).

        With ``generators`` (one per seed) seed ``s``'s noise comes from its own stream, so that it does not
        depend on which other seeds share the batch.
        """
        mean, log_std = self(x)
        if generators is None:
            eps = torch.randn_like(mean)
        else:
            eps = torch.stack([torch.randn(mean.shape[1:], generator=g) for g in generators])
        return squashed_gaussian(mean, log_std, eps, self.action_scale, self.action_bias)

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        mean, _ = self(x)
        return torch.tanh(mean) * self.action_scale + self.action_bias


class EnsembleCritic(nn.Module):
    """Twin critics of ``S`` seeds as ``2S`` batched members: Q-values ``(S, 2, B)``."""

    def __init__(self, n_seeds: int, in_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        dims = (in_dim + act_dim, *hidden)
        m = 2 * n_seeds
        self.layers = nn.ModuleList(EnsembleLinear(m, a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.out = EnsembleLinear(m, dims[-1], 1)
        self.n_seeds = n_seeds

    def forward(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        S, B = x.shape[:2]
        h = torch.cat([x, action], dim=-1)
        h = h.unsqueeze(1).expand(S, 2, B, h.shape[-1]).reshape(2 * S, B, h.shape[-1])
        for layer in self.layers:
            h = F.relu(layer(h))
        return self.out(h).view(S, 2, B)


class EnsembleSAC:
    """``S`` SAC agents (one per seed) trained in lockstep; every tensor has a leading seed dimension."""

    def __init__(self, cfg: SACConfig, seeds: list[int], action_low, action_high) -> None:
        self.cfg = cfg
        S = self.n_seeds = len(seeds)
        in_dim = cfg.obs_dim + cfg.goal_dim
        self.actor = EnsembleActor(S, in_dim, cfg.act_dim, cfg.hidden_sizes, action_low, action_high)
        self.critic = EnsembleCritic(S, in_dim, cfg.act_dim, cfg.hidden_sizes)
        gens = [torch.Generator().manual_seed(int(s)) for s in seeds]  # each seed's weights from its own stream
        for layer in [*self.actor.layers, self.actor.head]:
            _init_members(layer, gens, 1)
        for layer in [*self.critic.layers, self.critic.out]:
            _init_members(layer, gens, 2)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.target_entropy = -float(cfg.act_dim)
        self.log_alpha = torch.full((S,), math.log(cfg.alpha_init), requires_grad=cfg.learn_alpha)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters())
        cpu = torch.device("cpu")
        self.actor_optimizer = _adam(self.actor_params, cfg.actor_lr, cpu)
        self.critic_optimizer = _adam(self.critic_params, cfg.critic_lr, cpu)
        self.alpha_optimizer = _adam([self.log_alpha], cfg.alpha_lr, cpu) if cfg.learn_alpha else None
        # each seed's policy noise from its own stream (offset from the init stream)
        self.generators = [torch.Generator().manual_seed(int(s) + 0x5EED) for s in seeds]

    @torch.no_grad()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(S, B, act_dim)`` for inputs ``(S, B, in)``: one call for every seed's environments."""
        return self.actor.deterministic(x) if deterministic else self.actor.sample(x, self.generators)[0]

    def update(self, x: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_x: torch.Tensor) -> None:
        """One SAC update of every seed; inputs ``(S, B, ...)``, each seed's batch from its own buffer."""
        alpha = self.log_alpha.detach().exp()[:, None]  # (S, 1)
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_x, self.generators)
            min_qf_next_target = self.critic_target(next_x, next_action).min(1).values  # (S, B)
            next_q_value = reward + self.cfg.gamma * (min_qf_next_target - alpha * next_log_prob)

        qf = self.critic(x, action)  # (S, 2, B)
        qf_loss = (qf - next_q_value[:, None]).pow(2).mean(2).sum()  # each seed's loss, summed over seeds
        self.critic_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.critic_optimizer.step()

        pi, log_prob = self.actor.sample(x, self.generators)
        min_qf_pi = self.critic(x, pi).min(1).values
        actor_loss = (alpha * log_prob - min_qf_pi).mean(1).sum()
        grads = torch.autograd.grad(actor_loss, self.actor_params)
        for p, g in zip(self.actor_params, grads, strict=True):
            p.grad = g
        self.actor_optimizer.step()

        if self.alpha_optimizer is not None:
            alpha_loss = (-self.log_alpha.exp()[:, None] * (log_prob.detach() + self.target_entropy)).mean(1).sum()
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_optimizer.step()
        polyak_update(self.target_params, self.critic_params, self.cfg.tau)

    def seed_slice(self, s: int) -> dict[str, torch.Tensor]:
        """Seed ``s``'s weights (actor and critics), for comparing a seed alone and inside a batch."""
        out = {}
        for name, p in self.actor.named_parameters():
            out[f"actor.{name}"] = p.detach()[s]
        for name, p in self.critic.named_parameters():
            out[f"critic.{name}"] = p.detach()[2 * s : 2 * s + 2]
        out["log_alpha"] = self.log_alpha.detach()[s]
        return out
