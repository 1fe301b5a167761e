"""Twin Delayed DDPG (TD3, Fujimoto et al. 2018) for goal-conditioned inputs, beside :mod:`agents.sac`.

The update reads like the paper (its Algorithm 1, with the published defaults): the twin critics regress on
``r + gamma * min_i Q_target_i(s', a~')`` with the smoothed target action
``a~' = clip(mu_target(s') + clip(sigma~ * eps, -c, c), low, high)`` (``sigma~ = 0.2``, ``c = 0.5``; no terminal
mask: FetchReach episodes end only by the time limit); every ``policy_delay = 2`` critic updates the deterministic
tanh actor then minimises ``-mean Q_1(s, mu(s))`` (the first critic alone, as in the paper; no action-magnitude
penalty) and the target actor and target critics move by Polyak averaging. Collection adds Gaussian noise
``exploration_std * eps`` to the deterministic action and clips it to the action bounds.

Noise scales (``exploration_std``, ``target_noise``, ``target_noise_clip``) are in units of the action half-range
``(high - low) / 2`` (the paper's "times max_action"): on FetchReach's ``[-1, 1]`` bounds they are action units, and
the update is Stable-Baselines3's ``TD3.train`` on its normalised actions. Random numbers come from torch's global
generator, as in :class:`agents.sac.SAC`.

The agent takes arrays (tensors) and knows nothing about files, configs or FetchReach. Its public interface mirrors
:class:`agents.sac.SAC` (constructor from a config of hyperparameters, :meth:`TD3.act`, :meth:`TD3.act_behaviour`,
:meth:`TD3.update` on a replay batch with the diagnostics :data:`agents.sac.DIAGNOSTICS`, ``state_dict`` and
``load_state_dict``); the networks are built by :func:`agents.networks.mlp` and :class:`agents.networks.TwinCritic`
with their default initialisation, and the hyperparameters TD3 shares with SAC default to SAC core's
(:data:`SHARED_HYPERPARAMS`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from agents.hyperparams import SACHyperparams
from agents.networks import TwinCritic, mlp
from agents.sac import DIAGNOSTICS, critic_loss, make_adam, polyak_update

_SAC_CORE = SACHyperparams()
_HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)

SHARED_HYPERPARAMS = ("hidden_sizes", "gamma", "tau", "actor_lr", "critic_lr")
"""The :class:`agents.hyperparams.SACHyperparams` fields TD3 has too; :class:`TD3Config` defaults them to SAC core's.
(The batch size, the other shared one, is the caller's: it is the size of the batch passed to :meth:`TD3.update`,
the run config's ``batch_size`` as for SAC.)"""


@dataclass(frozen=True, kw_only=True)
class TD3Config:
    """Input and action sizes, the hyperparameters shared with SAC (SAC core's by default) and TD3's own (the
    published defaults of Fujimoto et al. 2018, noise in units of the action half-range)."""

    obs_dim: int
    goal_dim: int
    act_dim: int
    hidden_sizes: tuple[int, ...] = _SAC_CORE.hidden_sizes
    """Hidden layer widths of actor and critics."""
    gamma: float = _SAC_CORE.gamma
    """Discount factor."""
    tau: float = _SAC_CORE.tau
    """Polyak rate of the target actor and target critics (applied at each delayed actor update)."""
    actor_lr: float = _SAC_CORE.actor_lr
    """Adam learning rate of the actor."""
    critic_lr: float = _SAC_CORE.critic_lr
    """Adam learning rate of the twin critics."""
    exploration_std: float = 0.1
    """Initial std of the Gaussian exploration noise (the agent's :attr:`TD3.exploration_std` is settable)."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    target_noise_clip: float = 0.5
    """The target smoothing noise is clipped to ``[-target_noise_clip, target_noise_clip]``."""
    policy_delay: int = 2
    """The actor and the targets are updated at every ``policy_delay``-th critic update (the 2nd, 4th, ...)."""

    def __post_init__(self) -> None:
        _check_std("exploration_std", self.exploration_std)
        _check_std("target_noise", self.target_noise)
        _check_std("target_noise_clip", self.target_noise_clip)
        if int(self.policy_delay) != self.policy_delay or self.policy_delay < 1:
            raise ValueError(f"policy_delay must be an integer >= 1, got {self.policy_delay!r}")

    @classmethod
    def from_hyperparams(
        cls,
        hyperparams: SACHyperparams | Mapping[str, Any],
        *,
        obs_dim: int,
        goal_dim: int,
        act_dim: int,
        **td3: Any,
    ) -> TD3Config:
        """A config whose :data:`SHARED_HYPERPARAMS` are those of ``hyperparams`` (a :class:`SACHyperparams` or a
        mapping with those names, e.g. a run config's ``agent_hyperparams()``; SAC's other fields are ignored),
        with TD3's own fields from ``td3`` (their defaults otherwise)."""
        if isinstance(hyperparams, SACHyperparams):
            hyperparams = dataclasses.asdict(hyperparams)
        shared = {name: hyperparams[name] for name in SHARED_HYPERPARAMS if name in hyperparams}
        if "hidden_sizes" in shared:
            shared["hidden_sizes"] = tuple(shared["hidden_sizes"])
        return cls(obs_dim=obs_dim, goal_dim=goal_dim, act_dim=act_dim, **shared, **td3)


def _check_std(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


# -- the entropy of the exploration noise -------------------------------------------------------------------------
def _log_scale_sum(act_dim: int, action_scale: Sequence[float] | torch.Tensor | None) -> float:
    if action_scale is None:
        return 0.0
    scale = torch.as_tensor(action_scale, dtype=torch.float64).reshape(-1)
    if scale.numel() != act_dim:
        raise ValueError(f"action_scale has {scale.numel()} entries for act_dim {act_dim}")
    return float(scale.log().sum())


def exploration_entropy(std: float, act_dim: int, action_scale: Sequence[float] | torch.Tensor | None = None) -> float:
    """Differential entropy (nats, summed over the ``act_dim`` action dimensions) of the *pre-clip* Gaussian
    exploration noise: ``N(mu(s), diag((std * action_scale)^2))``, i.e.
    ``sum_i [0.5 * log(2 pi e) + log(std * action_scale_i)]``.

    ``std``: the noise std in units of the action half-range (:attr:`TD3.exploration_std`); ``action_scale``:
    ``(act_dim,)`` the half-range ``(high - low) / 2`` (None: ones, as on FetchReach's ``[-1, 1]`` bounds), so that
    the entropy is in action units. It does not depend on the state. ``std = 0`` gives ``-inf``.

    This is the entropy of the Gaussian *before* the clip to the action bounds: the clipped behaviour puts point
    masses on the bounds and has no density there, so its differential entropy is not defined; the two agree while
    the noise rarely reaches a bound. How it relates to SAC's ``behaviour_entropy`` (train.csv, from
    :func:`agents.behaviour.tanh_gaussian_entropy`): that is ``-mean_t log pi_c(a_t | s_t)`` at the behaviour's own
    draws, a Monte Carlo estimate of the differential entropy of the *squashed* tanh-Gaussian in the same action
    coordinates (its log-density includes the tanh and ``action_scale`` Jacobians, so it is bounded above by the
    action box's volume and falls as the squash saturates). Both are nats of an action-space density summed over the
    action dimensions, so they are on the same scale and a TD3 std can be matched to a SAC entropy with
    :func:`exploration_std_from_entropy`; but this one is exact, state-independent and pre-clip, that one is
    estimated, state-dependent and post-squash (an unsquashed Gaussian of the same pre-tanh std has more entropy
    than its squashed version wherever tanh compresses it).
    """
    _check_std("std", std)
    if std == 0.0:
        return -math.inf
    return act_dim * (_HALF_LOG_2PI_E + math.log(std)) + _log_scale_sum(act_dim, action_scale)


def exploration_std_from_entropy(
    entropy: float, act_dim: int, action_scale: Sequence[float] | torch.Tensor | None = None
) -> float:
    """The inverse of :func:`exploration_entropy`: the std (units of the action half-range) whose pre-clip Gaussian
    exploration noise has differential entropy ``entropy`` (nats, summed over the ``act_dim`` dimensions):
    ``exp((entropy - sum_i log action_scale_i) / act_dim - 0.5 * log(2 pi e))``; ``-inf`` gives 0.

    ``action_scale``: ``(act_dim,)`` or None, as in :func:`exploration_entropy` (the docstring there says how this
    pre-clip Gaussian's entropy relates to SAC's ``behaviour_entropy``).
    """
    if entropy == -math.inf:
        return 0.0
    if not math.isfinite(entropy):
        raise ValueError(f"the entropy must be a finite number or -inf, got {entropy!r}")
    return math.exp((entropy - _log_scale_sum(act_dim, action_scale)) / act_dim - _HALF_LOG_2PI_E)


# -- the networks and the noisy actions --------------------------------------------------------------------------
class DeterministicActor(nn.Module):
    """mu(s, g) = ``tanh(head(relu(trunk(x)))) * action_scale + action_bias``: SAC's actor trunk
    (:func:`agents.networks.mlp`, default ``nn.Linear`` initialisation) with a head of ``act_dim`` outputs."""

    def __init__(
        self,
        in_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        action_low: torch.Tensor | Sequence[float],
        action_high: torch.Tensor | Sequence[float],
    ) -> None:
        super().__init__()
        self.trunk = mlp(in_dim, hidden[:-1], hidden[-1])
        self.head = nn.Linear(hidden[-1], act_dim)
        self.act_dim = act_dim
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        if low.shape != (act_dim,) or high.shape != (act_dim,) or not bool((high > low).all()):
            raise ValueError(f"action bounds must be ({act_dim},) each with high > low, got {low}, {high}")
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def linear_layers(self) -> list[nn.Linear]:
        """The actor's linear layers in forward order (trunk, then head)."""
        return [m for m in self.modules() if isinstance(m, nn.Linear)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The deterministic action ``(B, act_dim)`` for inputs ``x (B, obs_dim + goal_dim)``."""
        return torch.tanh(self.head(F.relu(self.trunk(x)))) * self.action_scale + self.action_bias

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        """The evaluation action, :meth:`forward`'s ``(B, act_dim)`` (the name SAC's actor has for it)."""
        return self(x)


def noisy_action(
    mean: torch.Tensor,
    eps: torch.Tensor,
    std: float,
    action_scale: torch.Tensor,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
) -> torch.Tensor:
    """``clip(mean + std * eps * action_scale, low, high)``: the exploration action, ``(B, A)``.

    ``mean``: ``(B, A)`` deterministic actions; ``eps``: ``(B, A)`` standard normal draws; ``std``: in units of the
    half-range; ``action_scale``, ``action_low``, ``action_high``: ``(A,)``.
    """
    return torch.clamp(mean + (eps * std) * action_scale, action_low, action_high)


def smoothed_target_action(
    mean: torch.Tensor,
    eps: torch.Tensor,
    noise_std: float,
    noise_clip: float,
    action_scale: torch.Tensor,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
) -> torch.Tensor:
    """Target policy smoothing: ``clip(mean + clip(noise_std * eps, -noise_clip, noise_clip) * action_scale, low,
    high)``, ``(B, A)``.

    ``mean``: ``(B, A)`` the target actor's actions at s'; ``eps``: ``(B, A)`` standard normal draws; the noise std
    and clip are in units of the half-range (on ``[-1, 1]`` bounds this is Stable-Baselines3's ``TD3.train``
    arithmetic, operator for operator); ``action_scale``, ``action_low``, ``action_high``: ``(A,)``.
    """
    noise = (eps * noise_std).clamp(-noise_clip, noise_clip) * action_scale
    return torch.clamp(mean + noise, action_low, action_high)


def deterministic_actor_loss(q1_pi: torch.Tensor) -> torch.Tensor:
    """``-mean Q_1(s, mu(s))`` over the batch: ``(B,)`` -> ``()`` (no action-magnitude penalty)."""
    return -q1_pi.mean()


class GaussianBehaviour(NamedTuple):
    """One collection step's draw, each field ``(B, act_dim)``; the field names are :class:`agents.sac.Behaviour`'s,
    the meanings TD3's (its entropy is :func:`exploration_entropy`'s, not the tanh-Gaussian's)."""

    action: torch.Tensor
    """``clip(mean + exp(log_std) * eps, low, high)``."""
    mean: torch.Tensor
    """The deterministic action mu(s) (in action units, after the tanh)."""
    log_std: torch.Tensor
    """The log of the pre-clip noise std in action units, ``log(std * action_scale)`` (``-inf`` at std 0)."""
    eps: torch.Tensor
    """The standard normal noise drawn."""


class TD3:
    """Deterministic actor, twin critics, their targets and their optimizers."""

    def __init__(
        self,
        cfg: TD3Config,
        action_low: list[float] | torch.Tensor,
        action_high: list[float] | torch.Tensor,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = cfg
        self.device = torch.device(device)
        in_dim = cfg.obs_dim + cfg.goal_dim
        self.actor = DeterministicActor(in_dim, cfg.act_dim, cfg.hidden_sizes, action_low, action_high).to(self.device)
        self.critic = TwinCritic(in_dim, cfg.act_dim, cfg.hidden_sizes).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters()) + list(self.actor_target.parameters())
        """The targets' parameters, critics then actor, paired with :attr:`source_params` for the Polyak update."""
        self.source_params = self.critic_params + self.actor_params
        self.actor_optimizer = make_adam(self.actor_params, cfg.actor_lr, self.device)
        self.critic_optimizer = make_adam(self.critic_params, cfg.critic_lr, self.device)
        self._zero = torch.zeros((), device=self.device)
        self.updates = 0
        """Critic updates done; the actor and the targets moved at those that are multiples of ``policy_delay``."""
        self.exploration_std = cfg.exploration_std

    @property
    def exploration_std(self) -> float:
        """The std of the Gaussian exploration noise (units of the action half-range): settable, e.g. per episode
        for an annealed schedule; checkpointed with the agent."""
        return self._exploration_std

    @exploration_std.setter
    def exploration_std(self, value: float) -> None:
        value = float(value)
        _check_std("exploration_std", value)
        self._exploration_std = value
        entropy = exploration_entropy(value, self.cfg.act_dim, self.actor.action_scale.cpu())
        self._entropy = torch.tensor(entropy, device=self.device)

    @property
    def actor_stepped(self) -> bool:
        """Whether the last :meth:`update` also stepped the actor and moved the targets."""
        return self.updates > 0 and self.updates % self.cfg.policy_delay == 0

    @torch.inference_mode()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(B, act_dim)`` for inputs ``(B, obs_dim + goal_dim)`` (inference tensors: no autograd).

        Deterministic: mu(x). Otherwise mu(x) plus Gaussian noise of std :attr:`exploration_std` (times the
        half-range), clipped to the action bounds: :meth:`act_behaviour`'s action at ``log_scale = 0``, bit for bit.
        """
        mean = self.actor(x)
        if deterministic:
            return mean
        a = self.actor
        return noisy_action(
            mean, torch.randn_like(mean), self.exploration_std, a.action_scale, a.action_low, a.action_high
        )

    @torch.inference_mode()
    def act_behaviour(self, x: torch.Tensor, log_scale: float = 0.0) -> GaussianBehaviour:
        """An exploration action for inputs ``x (B, obs_dim + goal_dim)`` with the noise std scaled by
        ``exp(log_scale)``, and what it was drawn from (:class:`GaussianBehaviour`, each ``(B, act_dim)``).

        At ``log_scale = 0`` the action is :meth:`act`'s, bit for bit: the same noise draw and operators.
        """
        a = self.actor
        mean = a(x)
        std = self.exploration_std * math.exp(log_scale) if log_scale != 0.0 else self.exploration_std
        eps = torch.randn_like(mean)
        action = noisy_action(mean, eps, std, a.action_scale, a.action_low, a.action_high)
        log_std = (a.action_scale * std).log().expand_as(mean)
        return GaussianBehaviour(action, mean, log_std, eps)

    @torch.no_grad()
    def target_action(self, next_x: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """The smoothed target action ``(B, act_dim)`` at ``next_x (B, obs_dim + goal_dim)`` for standard normal
        draws ``eps (B, act_dim)`` (:func:`smoothed_target_action` of the target actor)."""
        a = self.actor_target
        return smoothed_target_action(
            a(next_x),
            eps,
            self.cfg.target_noise,
            self.cfg.target_noise_clip,
            a.action_scale,
            a.action_low,
            a.action_high,
        )

    def update(
        self,
        x: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_x: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One gradient step of the critics; at every ``policy_delay``-th call also one of the actor, then the
        Polyak update of the target actor and target critics.

        Args:
            x: ``(B, obs_dim + goal_dim)`` observation and goal at t.
            action: ``(B, act_dim)``.
            reward: ``(B,)``.
            next_x: ``(B, obs_dim + goal_dim)`` observation at t+1 with the same goal.
            weights: optional ``(B,)`` importance weights applied to the critic loss (prioritized replay).

        Returns:
            ``diagnostics``: a ``(len(DIAGNOSTICS),)`` tensor (no host sync) in :data:`agents.sac.DIAGNOSTICS`'
            order: ``critic_loss`` (the sum of the two critics' mean squared TD errors); ``actor_loss``
            ``-mean Q_1(s, mu(s))`` on this batch after the critic step (the loss the actor stepped on when it
            did, else the same quantity computed without a step); ``alpha`` and ``alpha_loss`` 0 (TD3 has no
            temperature); ``entropy`` :func:`exploration_entropy` at the current :attr:`exploration_std`;
            ``mean_q``. And ``td``: the ``(2, B)`` TD errors ``Q_i(s, a) - y`` of both critics, detached.
        """
        self.updates += 1
        with torch.no_grad():
            next_action = self.target_action(next_x, torch.randn_like(action))
            min_q_next = self.critic_target(next_x, next_action).min(0).values
            y = reward + self.cfg.gamma * min_q_next

        qf = self.critic(x, action)  # (2, B)
        qf_loss, td = critic_loss(qf, y, weights)
        self.critic_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.critic_optimizer.step()

        if self.actor_stepped:
            pi_loss = deterministic_actor_loss(self.critic(x, self.actor(x))[0])
            # gradients for the actor only: the critics' weight gradients are never computed here
            grads = torch.autograd.grad(pi_loss, self.actor_params)
            for p, g in zip(self.actor_params, grads, strict=True):
                p.grad = g
            self.actor_optimizer.step()
            polyak_update(self.target_params, self.source_params, self.cfg.tau)
            pi_loss = pi_loss.detach()
        else:
            with torch.no_grad():
                pi_loss = deterministic_actor_loss(self.critic(x, self.actor(x))[0])

        values = {
            "critic_loss": qf_loss.detach(),
            "actor_loss": pi_loss,
            "alpha": self._zero,
            "alpha_loss": self._zero,
            "entropy": self._entropy,
            "mean_q": qf.detach().mean(),
        }
        return torch.stack([values[name] for name in DIAGNOSTICS]), td.detach()

    # -- state for checkpoints and shipped policies -------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """Everything needed to resume training exactly (tensors and plain containers only)."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "updates": self.updates,
            "exploration_std": self.exploration_std,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore a :meth:`state_dict` (the exploration std and the update counter included)."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.updates = int(state["updates"])  # type: ignore[arg-type]
        self.exploration_std = float(state["exploration_std"])  # type: ignore[arg-type]
