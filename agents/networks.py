"""Goal-conditioned networks: a tanh-squashed Gaussian actor and twin critics as one batched module.

Inputs are ``x = concat(observation, goal)`` of shape ``(B, obs_dim + goal_dim)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def squashed_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Action ``tanh(mean + exp(log_std) * eps) * scale + bias`` (``(..., A)``) and its log-probability ``(...)``.

    ``log pi(a) = log N(u; mu, sigma) - sum_i log(scale_i * (1 - tanh(u_i)^2))`` with the stable identity
    ``log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u))``. Shared by the single agent and the seed ensemble.
    """
    u = mean + log_std.exp() * eps
    log_prob = (-0.5 * eps.pow(2) - log_std - _HALF_LOG_2PI).sum(-1)
    log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
    log_prob = log_prob - scale.log().sum()
    return torch.tanh(u) * scale + bias, log_prob


def squashed_action(
    mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor
) -> torch.Tensor:
    """The action of :func:`squashed_gaussian` alone (``(..., A)``), by the same operators, without its log-prob."""
    return torch.tanh(mean + log_std.exp() * eps) * scale + bias


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """ReLU MLP ``in_dim -> hidden... -> out_dim``."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """pi(a | s, g): a Gaussian in pre-tanh space, squashed by tanh and mapped to the action bounds.

    ``a = tanh(mu + sigma * eps) * action_scale + action_bias`` with ``eps ~ N(0, I)`` (reparameterized).
    """

    def __init__(
        self,
        in_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        action_low: torch.Tensor | list[float],
        action_high: torch.Tensor | list[float],
    ) -> None:
        super().__init__()
        self.trunk = mlp(in_dim, hidden[:-1], hidden[-1])
        self.head = nn.Linear(hidden[-1], 2 * act_dim)
        self.act_dim = act_dim
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def linear_layers(self) -> list[nn.Linear]:
        """The actor's linear layers in forward order (trunk, then head)."""
        return [m for m in self.modules() if isinstance(m, nn.Linear)]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh mean and log-std, each ``(B, act_dim)``."""
        h = F.relu(self.trunk(x))
        mean, log_std = self.head(h).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterized action ``(B, act_dim)`` and its log-probability ``(B,)``.

        ``log pi(a) = log N(u; mu, sigma) - sum_i log(scale_i * (1 - tanh(u_i)^2))`` with the stable identity
        ``log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u))``.
        """
        mean, log_std = self(x)
        return squashed_gaussian(mean, log_std, torch.randn_like(mean), self.action_scale, self.action_bias)

    def sample_action(self, x: torch.Tensor) -> torch.Tensor:
        """The action of :meth:`sample` (``(B, act_dim)``, the same noise draw) without its log-probability."""
        mean, log_std = self(x)
        return squashed_action(mean, log_std, torch.randn_like(mean), self.action_scale, self.action_bias)

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        """The evaluation action ``tanh(mu) * scale + bias``, ``(B, act_dim)``."""
        mean, _ = self(x)
        return torch.tanh(mean) * self.action_scale + self.action_bias


class EnsembleLinear(nn.Module):
    """``E`` independent linear layers applied in one batched matmul: ``(E, B, in) -> (E, B, out)``."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)  # the default init of nn.Linear, per member
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinCritic(nn.Module):
    """Q_1 and Q_2 (s, a, g) as one module: every layer is one batched matmul for the pair."""

    def __init__(self, in_dim: int, act_dim: int, hidden: tuple[int, ...], n: int = 2) -> None:
        super().__init__()
        dims = (in_dim + act_dim, *hidden)
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.out = EnsembleLinear(n, dims[-1], 1)
        self.n = n

    def linear_layers(self) -> list[nn.Module]:
        """The critic's :class:`EnsembleLinear` layers in forward order (hidden layers, then the output)."""
        return [*self.layers, self.out]

    def forward(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q-values ``(n, B)`` for inputs ``x (B, in_dim)`` and actions ``(B, act_dim)``."""
        h = torch.cat([x, action], dim=-1).unsqueeze(0).expand(self.n, -1, -1)
        for layer in self.layers:
            h = F.relu(layer(h))
        return self.out(h).squeeze(-1)
