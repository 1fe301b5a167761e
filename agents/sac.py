"""Soft Actor-Critic (Haarnoja et al. 2018) for goal-conditioned inputs, with an importable update.

The update reads like the paper: critics regress on ``r + gamma * (min_i Q_target_i(s', a') - alpha * log pi(a'|s'))``
(no terminal mask: FetchReach episodes end only by the time limit), the actor minimises
``alpha * log pi(a|s) - min_i Q_i(s, a)``, the temperature minimises ``-alpha * (log pi + target_entropy)``,
then the target critics move by Polyak averaging. A fixed temperature is the same code path with
``learn_alpha=False``: ``log_alpha`` is then a constant and no temperature optimizer exists.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from agents.hyperparams import SACHyperparams
from agents.networks import Actor, TwinCritic, squashed_action

DIAGNOSTICS = ("critic_loss", "actor_loss", "alpha", "alpha_loss", "entropy", "mean_q")
"""Names of the per-update diagnostics returned by :meth:`SAC.update`, in order (and by the ensemble's update).

A new one is a name here and its value in each agent's update; the trainer writes it to the train.csv column of
that name, which the study's run-file schema must register."""


@dataclass(frozen=True, kw_only=True)
class SACConfig(SACHyperparams):
    """Input and action sizes plus :class:`SACHyperparams` (the protocol's ``core`` by default)."""

    obs_dim: int
    goal_dim: int
    act_dim: int


def make_adam(params: list[torch.nn.Parameter], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam in fused mode where the device supports it, foreach otherwise (same maths, fewer kernels)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, ValueError, TypeError):  # pragma: no cover - depends on the torch build
        return torch.optim.Adam(params, lr=lr, foreach=True)


def polyak_update(target: list[torch.Tensor], source: list[torch.Tensor], tau: float) -> None:
    """In place: ``target <- tau * source + (1 - tau) * target`` for every tensor pair."""
    with torch.no_grad():
        torch._foreach_lerp_(target, source, tau)


# -- the losses, written once: a leading seed axis (...) is broadcast through, as the lockstep ensemble uses them --
def soft_target(
    reward: torch.Tensor, min_q_next: torch.Tensor, next_log_prob: torch.Tensor, alpha: torch.Tensor, gamma: float
) -> torch.Tensor:
    """The critics' regression target ``r + gamma * (min_i Q_target_i(s', a') - alpha * log pi(a'|s'))``.

    ``reward``, ``min_q_next``, ``next_log_prob``: ``(..., B)``; ``alpha`` broadcastable to them (0-d, or
    ``(S, 1)`` for ``S`` seeds). No terminal mask: FetchReach episodes end only by the time limit.
    """
    return reward + gamma * (min_q_next - alpha * next_log_prob)


def critic_loss(
    q: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The sum of the two critics' (importance-weighted) mean squared TD errors, and the TD errors.

    ``q``: ``(..., 2, B)`` both critics at (s, a); ``target``: ``(..., B)``; ``weights``: ``(..., B)`` or None.
    Returns the loss ``(...)`` and ``td = q - target`` ``(..., 2, B)``.
    """
    td = q - target[..., None, :]
    sq = td.pow(2)
    if weights is not None:
        sq = sq * weights[..., None, :]
    return sq.mean(-1).sum(-1), td


def actor_loss(alpha: torch.Tensor, log_prob: torch.Tensor, min_q_pi: torch.Tensor) -> torch.Tensor:
    """``mean(alpha * log pi(a|s) - min_i Q_i(s, a))`` over the batch: ``(..., B)`` -> ``(...)``."""
    return (alpha * log_prob - min_q_pi).mean(-1)


def temperature_loss(alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """``mean(-alpha * (log pi(a|s) + target_entropy))`` over the batch, ``alpha = exp(log_alpha)`` carrying
    the gradient; ``log_prob`` ``(..., B)`` detached -> ``(...)``."""
    return (-alpha * (log_prob + target_entropy)).mean(-1)


def configure_cpu(threads: int) -> None:
    """Set the calling thread's CPU arithmetic for training and evaluation, the same in every process.

    ``threads`` intra-op threads, and subnormal floats flushed to zero (``torch.set_flush_denormal``: the FTZ and
    DAZ bits of this thread's floating-point control register, so numpy and MuJoCo in the same thread get them
    too). A trained agent holds tens of thousands of subnormals in its weights and Adam moments, and x86
    arithmetic on them is many times slower; flushing them changes what training computes.
    """
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


def subnormals_flushed() -> bool:
    """Whether the calling thread flushes subnormal floats to zero (a float32 subnormal times one is zero)."""
    return bool((torch.tensor([1e-40], dtype=torch.float32) * 1.0).item() == 0.0)


def pick_device(requested: str = "auto") -> torch.device:
    """CUDA when it is available (or asked for), the CPU otherwise."""
    if requested == "cuda" or (requested == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise RuntimeError("device 'cuda' was requested but torch sees no CUDA device; use device=auto")
        return torch.device("cuda")
    return torch.device("cpu")


class Behaviour(NamedTuple):
    """One collection step's draw: the action and what its log-probability is computed from, each ``(..., A)``."""

    action: torch.Tensor
    """``tanh(mean + exp(log_std) * eps) * scale + bias``."""
    mean: torch.Tensor
    """The policy's pre-tanh mean."""
    log_std: torch.Tensor
    """The behaviour's pre-tanh log-std: the policy's plus ``log c`` (the std scale's log)."""
    eps: torch.Tensor
    """The standard normal noise drawn."""


class SAC:
    """Actor, twin critics, target critics, temperature and their optimizers."""

    def __init__(
        self,
        cfg: SACConfig,
        action_low: list[float] | torch.Tensor,
        action_high: list[float] | torch.Tensor,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = cfg
        self.device = torch.device(device)
        in_dim = cfg.obs_dim + cfg.goal_dim
        self.actor = Actor(in_dim, cfg.act_dim, cfg.hidden_sizes, action_low, action_high).to(self.device)
        self.critic = TwinCritic(in_dim, cfg.act_dim, cfg.hidden_sizes).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.target_entropy = -float(cfg.act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        self.log_alpha = torch.tensor(math.log(cfg.alpha_init), device=self.device, requires_grad=cfg.learn_alpha)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters())
        self.actor_optimizer = make_adam(self.actor_params, cfg.actor_lr, self.device)
        self.critic_optimizer = make_adam(self.critic_params, cfg.critic_lr, self.device)
        self.alpha_optimizer = make_adam([self.log_alpha], cfg.alpha_lr, self.device) if cfg.learn_alpha else None
        self._fixed_alpha = torch.tensor(cfg.alpha_init, device=self.device)
        self.alpha_fixed_at: float | None = None
        """The value :meth:`fix_alpha` fixed a learned temperature at (None while it is learned or never was)."""

    @property
    def alpha(self) -> torch.Tensor:
        """The current temperature (0-d tensor, no gradient); exactly ``alpha_init`` when it is not learned."""
        if self.alpha_optimizer is None:
            return self._fixed_alpha
        return self.log_alpha.detach().exp()

    @torch.inference_mode()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(B, act_dim)`` for inputs ``(B, obs_dim + goal_dim)`` (inference tensors: no autograd).

        The stochastic action is :meth:`Actor.sample`'s, the same noise draw and operators, without computing
        the log-probability that acting discards.
        """
        if deterministic:
            return self.actor.deterministic(x)
        return self.actor.sample_action(x)

    @torch.inference_mode()
    def act_behaviour(self, x: torch.Tensor, log_scale: float = 0.0) -> Behaviour:
        """A stochastic action for inputs ``x (B, obs_dim + goal_dim)`` with the pre-tanh std scaled by
        ``exp(log_scale)``, and what its log-probability needs (:class:`Behaviour`, each ``(B, act_dim)``).

        At ``log_scale = 0`` the action is :meth:`act`'s, bit for bit: the same noise draw and operators.
        """
        mean, log_std = self.actor(x)
        if log_scale != 0.0:
            log_std = log_std + log_scale
        eps = torch.randn_like(mean)
        action = squashed_action(mean, log_std, eps, self.actor.action_scale, self.actor.action_bias)
        return Behaviour(action, mean, log_std, eps)

    def fix_alpha(self, value: float) -> None:
        """From now on the temperature is ``value``, fixed: the temperature optimizer is dropped, so no update
        changes it (the state a ``learn_alpha=False`` agent with ``alpha_init=value`` is in)."""
        self.alpha_optimizer = None
        self._fixed_alpha = torch.tensor(value, device=self.device)
        with torch.no_grad():
            self.log_alpha.fill_(math.log(value))
        self.alpha_fixed_at = float(value)

    def update(
        self,
        x: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_x: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One gradient step of critics, actor and temperature, then the target update.

        Args:
            x: ``(B, obs_dim + goal_dim)`` observation and goal at t.
            action: ``(B, act_dim)``.
            reward: ``(B,)``.
            next_x: ``(B, obs_dim + goal_dim)`` observation at t+1 with the same goal.
            weights: optional ``(B,)`` importance weights applied to the critic loss (prioritized replay).

        Returns:
            ``diagnostics``: a ``(len(DIAGNOSTICS),)`` tensor (no host sync), and ``td``: the ``(2, B)``
            TD errors ``Q_i(s, a) - y`` of both critics, detached.
        """
        alpha = self.alpha
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_x)
            min_q_next = self.critic_target(next_x, next_action).min(0).values
            y = soft_target(reward, min_q_next, next_log_prob, alpha, self.cfg.gamma)

        qf = self.critic(x, action)  # (2, B)
        qf_loss, td = critic_loss(qf, y, weights)
        self.critic_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.critic_optimizer.step()

        pi, log_prob = self.actor.sample(x)
        pi_loss = actor_loss(alpha, log_prob, self.critic(x, pi).min(0).values)
        # gradients for the actor only: the critics' weight gradients are never computed here
        grads = torch.autograd.grad(pi_loss, self.actor_params)
        for p, g in zip(self.actor_params, grads, strict=True):
            p.grad = g
        self.actor_optimizer.step()

        log_prob = log_prob.detach()
        if self.alpha_optimizer is not None:
            alpha_loss = temperature_loss(self.log_alpha.exp(), log_prob, self.target_entropy)
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_optimizer.step()
            alpha_loss = alpha_loss.detach()
        else:
            alpha_loss = torch.zeros((), device=self.device)

        polyak_update(self.target_params, self.critic_params, self.cfg.tau)
        values = {
            "critic_loss": qf_loss.detach(),
            "actor_loss": pi_loss.detach(),
            "alpha": alpha,
            "alpha_loss": alpha_loss,
            "entropy": -log_prob.mean(),
            "mean_q": qf.detach().mean(),
        }
        return torch.stack([values[name] for name in DIAGNOSTICS]), td.detach()

    # -- state for checkpoints and shipped policies -------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """Everything needed to resume training exactly (tensors and plain containers only)."""
        state: dict[str, object] = {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }
        if self.alpha_optimizer is not None:
            state["alpha_optimizer"] = self.alpha_optimizer.state_dict()
        if self.alpha_fixed_at is not None:
            state["alpha_fixed_at"] = self.alpha_fixed_at
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        if state.get("alpha_fixed_at") is not None:  # a learned temperature that was fixed during training
            self.fix_alpha(float(state["alpha_fixed_at"]))  # type: ignore[arg-type]
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
