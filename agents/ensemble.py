"""``S`` SAC agents (one per seed) updated in lockstep, each seed's numbers bit-identical to its agent alone.

At batch 64 one SAC update is bound by per-operator overhead, not arithmetic (about 740 small operators for 28
matrix products). :class:`LockstepSAC` stacks ``S`` seeds' weights along a leading seed axis so that every
operator serves all seeds: the actor's linear layers become ``torch.baddbmm`` over ``(S, B, in) x (S, in, out)``
(the transposed view of each seed's ``nn.Linear`` weight, so that each seed's slice is the same GEMM call as
``F.linear``, forward and backward: :class:`_SeedLinear`), the critics become ``2S`` members (``2s`` and
``2s + 1`` are seed ``s``'s twin critics, as in :class:`agents.networks.TwinCritic`), the losses are sums over
seeds of each seed's own loss (so each seed's gradient is exactly its own loss's), and one fused Adam step serves each
stacked parameter (Adam and the Polyak update are elementwise: a seed's numbers depend only on its own slices).

The agents share their network shapes and optimizer settings; the temperature's settings (:data:`PER_MEMBER`:
learned or fixed, initial alpha, target entropy) are each member's own. :class:`LockstepActor` serves acting
the same way (one call per step for every member).

It is built from ``S`` :class:`agents.sac.SAC` agents and a generator per agent holding the torch RNG state
the agent would draw its noise from, and it writes its state back into them (:meth:`LockstepSAC.write_back`),
so a seed trained in a group is the same run, bit for bit, as the seed trained alone: ``tests/test_ensemble.py``
checks this update by update, ``tests/test_group.py`` whole training runs (:mod:`study.group`). What keeps it
exact on a CPU:

- policy noise: seed ``s`` draws from its own generator, with the draws the lone agent makes from the global
  one (``randn`` of the same shape, in the same order);
- transcendental elementwise operators (``exp``, ``tanh``, ``softplus``, ``log``) may take another code path
  (vectorized or scalar) for an element when the tensor is longer; they run on the whole stack only when each
  seed's block is a multiple of 64 elements (the batch-64 update), and seed by seed otherwise (acting,
  evaluation, the temperature's ``exp``); the means of the losses and diagnostics reduce each seed's
  contiguous row of an ``(S, n)`` tensor, which gives the lone agent's 1-D mean bit for bit (checked for row
  lengths 1 to 1,000);
- the fused CPU Adam computes whole vectors in float and leftover elements in double: a parameter whose
  per-seed size is not a multiple of 16 floats keeps one tensor per seed (see :class:`_Param`); and it reads
  gradients as flat memory (torch 2.13 computes a wrong step for a non-contiguous gradient), so every
  gradient must be contiguous: :class:`_SeedLinear` computes the actor's weight gradients in their own layout
  (autograd's ``baddbmm`` backward would return them transposed, and the copy cost 5% of the update).

CPU only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import torch
from torch.nn import functional as F

from agents.networks import LOG_STD_MAX, LOG_STD_MIN, squashed_action, squashed_gaussian
from agents.sac import (
    DIAGNOSTICS,
    SAC,
    Behaviour,
    SACConfig,
    actor_loss,
    critic_loss,
    make_adam,
    polyak_update,
    soft_target,
    temperature_loss,
)
from agents.td3 import (
    TD3,
    GaussianBehaviour,
    TD3Config,
    exploration_entropy,
    noisy_action,
    smoothed_target_action,
)

_ALIGN = 64
"""Elementwise transcendental operators run on the whole stack when each seed's block is a multiple of this."""

_BLOCK = 16
"""A parameter is one stacked leaf when each seed's block is a multiple of this many floats (64 bytes)."""

_SMALL_BMM = 400
"""ATen computes a batched product whose ``rows * contraction * columns`` is below this with its own loop, not
the BLAS GEMM that ``F.linear`` calls (another summation order): such a layer runs seed by seed."""


def _seed_linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Each seed's ``F.linear``: ``x (S, B, in)``, ``w (S, out, in)``, ``b (S, 1, out)`` -> ``(S, B, out)``.

    One ``baddbmm`` over the weights' transposed view (each slice the GEMM ``F.linear`` computes), or seed by
    seed where ATen would not take the GEMM for a slice (:data:`_SMALL_BMM`, e.g. acting at batch 1 through a
    narrow layer).
    """
    if x.shape[1] * x.shape[2] * w.shape[1] < _SMALL_BMM:
        return torch.stack([F.linear(x[s], w[s], b[s, 0]) for s in range(x.shape[0])])
    return torch.baddbmm(b, x, w.transpose(1, 2))


class _SeedLinear(torch.autograd.Function):
    """``S`` seeds' ``nn.Linear`` layers, ``(S, B, in) x (S, out, in) + (S, 1, out) -> (S, B, out)``.

    Each seed's slice is the lone layer's computation, GEMM for GEMM: forward ``baddbmm`` over the weights'
    transposed view (``F.linear``'s ``addmm(b, x, W.t())``); backward as ``addmm``'s backward takes it for a
    row-major input and a transposed weight: ``dx = g @ W``, ``dW = g^T @ x`` (so the weight gradient comes out
    ``(S, out, in)`` and contiguous, as fused Adam needs it, with no copy), ``db`` the sum of ``g`` over the batch.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:  # noqa: D102
        ctx.save_for_backward(x, w)
        return _seed_linear(x, w, b)

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # noqa: D102
        x, w = ctx.saved_tensors
        dx = torch.bmm(g, w) if ctx.needs_input_grad[0] else None
        dw = torch.bmm(g.transpose(1, 2), x) if ctx.needs_input_grad[1] else None
        db = g.sum(1, keepdim=True) if ctx.needs_input_grad[2] else None
        return dx, dw, db


PER_MEMBER = ("alpha_init", "learn_alpha", "target_entropy")
"""The agent settings that may differ between the members of one lockstep group: the temperature's."""


def shared_config(cfg: SACConfig) -> SACConfig:
    """``cfg`` with the :data:`PER_MEMBER` settings at their defaults: what the members of a group must share."""
    return dataclasses.replace(cfg, **{f.name: f.default for f in dataclasses.fields(cfg) if f.name in PER_MEMBER})


def _aligned(x: torch.Tensor, act_dim: int) -> bool:
    """Whether each seed's block of an ``(S, B, act_dim)`` action tensor is a multiple of :data:`_ALIGN`."""
    return (x.shape[1] * act_dim) % _ALIGN == 0


def _actions(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    generators: list[torch.Generator],
    deterministic: bool,
    scale: torch.Tensor,
    bias: torch.Tensor,
) -> torch.Tensor:
    """Each seed's action ``(S, B, A)`` from its pre-tanh mean and log-std ``(S, B, A)``, as its agent acts alone.

    Stochastic: seed ``s``'s noise is ``randn`` from ``generators[s]`` (the draw the lone agent makes from the
    global generator), then :func:`agents.networks.squashed_action`; deterministic: ``tanh(mean)``, scaled.
    The elementwise operators run on the whole stack only when each seed's block is aligned (module docstring).
    """
    A = mean.shape[-1]
    if deterministic:
        if _aligned(mean, A):
            return torch.tanh(mean) * scale + bias
        return torch.stack([torch.tanh(m) * scale + bias for m in mean])
    eps = [torch.randn(mean.shape[1:], generator=g) for g in generators]
    if _aligned(mean, A):
        return squashed_action(mean, log_std, torch.stack(eps), scale, bias)
    return torch.stack([squashed_action(mean[s], log_std[s], e, scale, bias) for s, e in enumerate(eps)])


class LockstepActor:
    """The actors of ``S`` agents stacked for acting: one call per step serves every agent, bit for bit its own.

    A snapshot of the agents' actor weights when built (build it again after their weights change). Acting needs
    no gradient, so the layers are :func:`_seed_linear` (as :class:`_SeedLinear`'s forward), each seed's slice
    the GEMM of its ``nn.Linear``.
    """

    def __init__(self, agents: list[SAC], generators: list[torch.Generator]) -> None:
        """Stack the actors of ``agents`` (one network shape, CPU); seed ``s`` draws noise from ``generators[s]``."""
        if not agents or len(generators) != len(agents):
            raise ValueError("a lockstep actor needs at least one agent and one generator per agent")
        if len({_shape(a) for a in agents}) != 1 or any(a.device.type != "cpu" for a in agents):
            raise ValueError("a lockstep actor needs agents of one network shape on the CPU")
        first = agents[0].actor
        if any(
            not (
                torch.equal(a.actor.action_scale, first.action_scale)
                and torch.equal(a.actor.action_bias, first.action_bias)
            )
            for a in agents
        ):
            raise ValueError("a lockstep actor needs agents of one action space")
        self.generators = list(generators)
        self.act_dim = agents[0].cfg.act_dim
        self.action_scale, self.action_bias = first.action_scale, first.action_bias
        linears = [a.actor.linear_layers() for a in agents]
        with torch.no_grad():
            self.w = [torch.stack([ls[i].weight for ls in linears]) for i in range(len(linears[0]))]
            self.b = [torch.stack([ls[i].bias for ls in linears]).unsqueeze(1) for i in range(len(linears[0]))]

    @torch.inference_mode()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(S, B, act_dim)`` for inputs ``(S, B, obs_dim + goal_dim)``: each seed's :meth:`SAC.act`."""
        h = x
        for w, b in zip(self.w[:-1], self.b[:-1], strict=True):
            h = F.relu(_seed_linear(h, w, b), inplace=True)
        mean, log_std = _seed_linear(h, self.w[-1], self.b[-1]).chunk(2, dim=-1)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        return _actions(mean, log_std, self.generators, deterministic, self.action_scale, self.action_bias)

    @torch.inference_mode()
    def act_behaviour(self, x: torch.Tensor, log_scales: Sequence[float]) -> Behaviour:
        """Each seed's :meth:`SAC.act_behaviour` with its own ``log_scales[s]``: fields ``(S, B, act_dim)``."""
        h = x
        for w, b in zip(self.w[:-1], self.b[:-1], strict=True):
            h = F.relu(_seed_linear(h, w, b), inplace=True)
        mean, log_std = _seed_linear(h, self.w[-1], self.b[-1]).chunk(2, dim=-1)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        if any(c != 0.0 for c in log_scales):  # per seed, as each agent adds its own scale alone
            log_std = torch.stack([ls + c if c != 0.0 else ls for ls, c in zip(log_std, log_scales, strict=True)])
        eps = torch.stack([torch.randn(mean.shape[1:], generator=g) for g in self.generators])
        scale, bias = self.action_scale, self.action_bias
        if _aligned(mean, mean.shape[-1]):
            action = squashed_action(mean, log_std, eps, scale, bias)
        else:
            action = torch.stack([squashed_action(mean[s], log_std[s], eps[s], scale, bias) for s in range(len(eps))])
        return Behaviour(action, mean, log_std, eps)


def _twin_critics(ws: list[_Param], bs: list[_Param], x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Q-values ``(S, 2, B)`` of inputs ``(S, B, in)`` and actions ``(S, B, A)``: the ``2S`` critic members
    (``2s``, ``2s + 1`` seed ``s``'s twins), each layer one ``baddbmm`` as in :class:`agents.networks.TwinCritic`."""
    S, B = x.shape[:2]
    h = torch.cat([x, a], dim=-1)
    h = h.unsqueeze(1).expand(S, 2, B, h.shape[-1]).reshape(2 * S, B, h.shape[-1])
    for w, b in zip(ws[:-1], bs[:-1], strict=True):
        h = F.relu(torch.baddbmm(b.value(), h, w.value()), inplace=True)  # baddbmm saves its inputs only
    return torch.baddbmm(bs[-1].value(), h, ws[-1].value()).view(S, 2, B)


def _shape(agent: SAC) -> tuple[int, int, int, tuple[int, ...]]:
    """What fixes an agent's network shapes: input, goal and action sizes, hidden widths."""
    c = agent.cfg
    return (c.obs_dim, c.goal_dim, c.act_dim, tuple(c.hidden_sizes))


class _Param:
    """One parameter of every seed: a single stacked leaf, or one leaf per seed joined at each use.

    A stacked leaf serves Adam and the Polyak update in one call. It is exact only when each seed's block is a
    multiple of :data:`_BLOCK` elements: the fused CPU Adam computes whole vectors in float and the leftover
    elements in double, so a seed's elements must fall on the same side of that line as in its own tensor.
    Smaller tensors (the critics' output bias, the actor's output bias, the temperature) keep one leaf per seed.
    """

    def __init__(self, parts: list[torch.Tensor], kind: str, grad: bool = True) -> None:
        self.kind = kind  # "stack": (S, *shape); "bias": (S, 1, out) from (out,); "members": cat along dim 0
        self.split = parts[0].numel() % _BLOCK != 0
        if self.split:
            self.leaves = [p.detach().clone().requires_grad_(grad) for p in parts]
        else:
            self.leaves = [self._join([p.detach() for p in parts]).clone().requires_grad_(grad)]

    def _join(self, parts: list[torch.Tensor]) -> torch.Tensor:
        if self.kind == "members":
            return torch.cat(parts)
        t = torch.stack(parts)
        return t.unsqueeze(1) if self.kind == "bias" else t

    def value(self) -> torch.Tensor:
        """The stacked tensor (``(S, ...)`` or ``(2S, ...)`` for critic members)."""
        return self._join(self.leaves) if self.split else self.leaves[0]

    def take(self, t: torch.Tensor, s: int) -> torch.Tensor:
        """Seed ``s``'s part of a tensor laid out like :meth:`value` (one of its leaves when split)."""
        if self.split:
            return t
        if self.kind == "members":
            return t[2 * s : 2 * s + 2]
        return t[s, 0] if self.kind == "bias" else t[s]

    def leaf(self, s: int) -> torch.Tensor:
        """The leaf holding seed ``s``."""
        return self.leaves[s] if self.split else self.leaves[0]

    def join_states(self, states: list[torch.Tensor]) -> list[torch.Tensor]:
        """Per-seed optimizer tensors (one per agent) in the layout of :attr:`leaves`."""
        return [x.clone() for x in states] if self.split else [self._join(states).clone()]


class LockstepSAC:
    """``S`` seeds' SAC agents as stacked tensors; see the module docstring for why each seed stays exact."""

    def __init__(self, agents: list[SAC], generators: list[torch.Generator]) -> None:
        """Stack ``agents`` (same config, CPU); seed ``s`` draws its policy noise from ``generators[s]``.

        ``generators[s]`` holds the state torch's global generator would have for the agent alone (the caller
        keeps it: the same generator objects serve the agents when they act alone between updates).
        """
        if not agents:
            raise ValueError("a lockstep group needs at least one agent")
        if len({shared_config(a.cfg) for a in agents}) != 1 or any(a.device.type != "cpu" for a in agents):
            raise ValueError(
                "a lockstep group needs agents of one SACConfig on the CPU (they may differ only in "
                + ", ".join(PER_MEMBER)
                + ")"
            )
        if len(generators) != len(agents):
            raise ValueError("one generator per agent")
        self.agents = agents
        self.cfg = cfg = agents[0].cfg
        self.n_seeds = len(agents)
        # the temperature, member by member: learned (a log-alpha leaf each, their Adam) or fixed (at alpha_init,
        # or where SAC.fix_alpha fixed it)
        self.learned = [s for s, a in enumerate(agents) if a.alpha_optimizer is not None]
        self.alpha_leaves = [agents[s].log_alpha.detach().clone().requires_grad_(True) for s in self.learned]
        self.target_entropy = torch.tensor([[agents[s].target_entropy] for s in self.learned])  # (L, 1)
        self.generators = list(generators)
        first = agents[0].actor
        self.action_scale, self.action_bias = first.action_scale, first.action_bias
        linears = [a.actor.linear_layers() for a in agents]
        self.actor_w = [_Param([ls[i].weight for ls in linears], "stack") for i in range(len(linears[0]))]
        self.actor_b = [_Param([ls[i].bias for ls in linears], "bias") for i in range(len(linears[0]))]

        n = len(agents[0].critic.linear_layers())
        self.critic_w = [_Param([a.critic.linear_layers()[i].weight for a in agents], "members") for i in range(n)]
        self.critic_b = [_Param([a.critic.linear_layers()[i].bias for a in agents], "members") for i in range(n)]
        self.target_w = [
            _Param([a.critic_target.linear_layers()[i].weight for a in agents], "members", False) for i in range(n)
        ]
        self.target_b = [
            _Param([a.critic_target.linear_layers()[i].bias for a in agents], "members", False) for i in range(n)
        ]
        # the same parameter order as the lone agent's optimizers
        self.actor_groups = [p for pair in zip(self.actor_w, self.actor_b, strict=True) for p in pair]
        self.critic_groups = [p for pair in zip(self.critic_w, self.critic_b, strict=True) for p in pair]
        self.target_groups = [p for pair in zip(self.target_w, self.target_b, strict=True) for p in pair]
        self.actor_params = [leaf for g in self.actor_groups for leaf in g.leaves]
        self.critic_params = [leaf for g in self.critic_groups for leaf in g.leaves]
        self.target_params = [leaf for g in self.target_groups for leaf in g.leaves]
        cpu = torch.device("cpu")
        self.actor_optimizer = make_adam(self.actor_params, cfg.actor_lr, cpu)
        self.critic_optimizer = make_adam(self.critic_params, cfg.critic_lr, cpu)
        self.alpha_optimizer = make_adam(self.alpha_leaves, cfg.alpha_lr, cpu) if self.learned else None
        self._fixed_alpha = [a._fixed_alpha for a in agents]  # each 0-d, exactly its alpha_init as alone
        self._load_optimizer_states()

    # -- the agents' state in and out -----------------------------------------------------------------------
    def _pairs(self, agent: SAC) -> list[tuple[list[torch.Tensor], list[_Param], str]]:
        """(agent's parameters, the matching groups, optimizer name) per optimizer, in parameter order."""
        pairs = [(agent.actor_params, self.actor_groups, "actor_optimizer")]
        pairs.append((agent.critic_params, self.critic_groups, "critic_optimizer"))
        return pairs

    def _load_optimizer_states(self) -> None:
        """Adam moments and step counts of the agents, stacked (every agent must be at the same step)."""
        for k, (_, groups, name) in enumerate(self._pairs(self.agents[0])):
            mine = getattr(self, name)
            for j, group in enumerate(groups):
                states = [getattr(a, name).state.get(self._pairs(a)[k][0][j]) for a in self.agents]
                if all(not st for st in states):
                    continue
                if any(not st for st in states) or len({float(st["step"]) for st in states}) != 1:
                    raise ValueError("lockstep agents must have taken the same number of optimizer steps")
                moments = {key: group.join_states([st[key] for st in states]) for key in ("exp_avg", "exp_avg_sq")}
                for i, leaf in enumerate(group.leaves):
                    mine.state[leaf] = {"step": states[0]["step"].clone()} | {k2: v[i] for k2, v in moments.items()}
        states = [self.agents[s].alpha_optimizer.state.get(self.agents[s].log_alpha) for s in self.learned]
        if any(states):
            if not all(states) or len({float(st["step"]) for st in states}) != 1:
                raise ValueError("lockstep agents must have taken the same number of optimizer steps")
            for leaf, st in zip(self.alpha_leaves, states, strict=True):
                self.alpha_optimizer.state[leaf] = {k: v.clone() for k, v in st.items()}

    @torch.no_grad()
    def write_back(self) -> None:
        """Copy every seed's weights, targets, temperature and Adam state into its own :class:`SAC`."""
        for s, agent in enumerate(self.agents):
            for params, groups, name in self._pairs(agent):
                theirs, mine = getattr(agent, name), getattr(self, name)
                for p, group in zip(params, groups, strict=True):
                    leaf = group.leaf(s)
                    p.copy_(group.take(leaf, s).reshape(p.shape))
                    st = mine.state.get(leaf)
                    if st:
                        theirs.state[p] = {"step": st["step"].clone()} | {
                            key: group.take(st[key], s).reshape(p.shape).clone() for key in ("exp_avg", "exp_avg_sq")
                        }
            for p, group in zip(agent.target_params, self.target_groups, strict=True):
                p.copy_(group.take(group.leaf(s), s).reshape(p.shape))
        for s, leaf in zip(self.learned, self.alpha_leaves, strict=True):
            agent = self.agents[s]
            agent.log_alpha.copy_(leaf)
            st = self.alpha_optimizer.state.get(leaf)
            if st:
                agent.alpha_optimizer.state[agent.log_alpha] = {k: v.clone() for k, v in st.items()}

    # -- the networks ---------------------------------------------------------------------------------------
    def _actor(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh mean and log-std ``(S, B, A)`` for inputs ``(S, B, in)``."""
        h = x
        for w, b in zip(self.actor_w[:-1], self.actor_b[:-1], strict=True):
            h = F.relu(_SeedLinear.apply(h, w.value(), b.value()), inplace=True)  # _SeedLinear saves its inputs only
        head = _SeedLinear.apply(h, self.actor_w[-1].value(), self.actor_b[-1].value())
        mean, log_std = head.chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def _critic(self, ws: list[_Param], bs: list[_Param], x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Q-values ``(S, 2, B)`` of inputs ``(S, B, in)`` and actions ``(S, B, A)`` (:func:`_twin_critics`)."""
        return _twin_critics(ws, bs, x, a)

    def _aligned(self, x: torch.Tensor) -> bool:
        return _aligned(x, self.cfg.act_dim)

    def _sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized actions ``(S, B, A)`` and log-probabilities ``(S, B)``, seed ``s``'s noise its own."""
        mean, log_std = self._actor(x)
        eps = [torch.randn(mean.shape[1:], generator=g) for g in self.generators]
        if self._aligned(x):
            return squashed_gaussian(mean, log_std, torch.stack(eps), self.action_scale, self.action_bias)
        scale, bias = self.action_scale, self.action_bias
        out = [squashed_gaussian(mean[s], log_std[s], e, scale, bias) for s, e in enumerate(eps)]
        return torch.stack([a for a, _ in out]), torch.stack([lp for _, lp in out])

    @torch.inference_mode()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(S, B, act_dim)`` for inputs ``(S, B, obs_dim + goal_dim)``: one call for every seed."""
        mean, log_std = self._actor(x)
        return _actions(mean, log_std, self.generators, deterministic, self.action_scale, self.action_bias)

    # -- the update -----------------------------------------------------------------------------------------
    @property
    def alpha(self) -> torch.Tensor:
        """Each seed's temperature ``(S,)``, no gradient: ``exp(log_alpha)`` seed by seed, or its fixed value."""
        alpha = list(self._fixed_alpha)
        for s, leaf in zip(self.learned, self.alpha_leaves, strict=True):
            alpha[s] = leaf.detach().exp()
        return torch.stack(alpha)

    def update(
        self,
        x: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_x: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One :meth:`agents.sac.SAC.update` of every seed, each on its own batch.

        Args: as :meth:`SAC.update` with a leading seed axis: ``x (S, B, in)``, ``action (S, B, A)``,
        ``reward (S, B)``, ``next_x (S, B, in)``, ``weights (S, B)`` or None.

        Returns:
            ``diagnostics (S, len(DIAGNOSTICS))`` and ``td (S, 2, B)``, as the lone agents return them.
        """
        S = self.n_seeds
        alpha = self.alpha
        a = alpha[:, None]  # (S, 1): each seed's temperature against its batch
        with torch.no_grad():
            next_action, next_log_prob = self._sample(next_x)
            min_q_next = self._critic(self.target_w, self.target_b, next_x, next_action).min(1).values
            y = soft_target(reward, min_q_next, next_log_prob, a, self.cfg.gamma)

        qf = self._critic(self.critic_w, self.critic_b, x, action)  # (S, 2, B)
        qf_loss, td = critic_loss(qf, y, weights)  # (S,), (S, 2, B)
        for p in self.critic_params:
            p.grad = None
        qf_loss.sum().backward()  # the seeds' losses share no parameter: each gets its own gradient
        self.critic_optimizer.step()

        pi, log_prob = self._sample(x)
        min_q_pi = self._critic(self.critic_w, self.critic_b, x, pi).min(1).values
        pi_loss = actor_loss(a, log_prob, min_q_pi)  # (S,): each row's mean is the lone agent's 1-D mean
        grads = torch.autograd.grad(pi_loss.sum(), self.actor_params)
        for p, g in zip(self.actor_params, grads, strict=True):
            p.grad = g.contiguous()  # a no-op (see _SeedLinear), kept because fused Adam reads gradients flat
        self.actor_optimizer.step()

        log_prob = log_prob.detach()
        alpha_loss = torch.zeros(S)  # a fixed temperature has no loss, as alone
        if self.alpha_optimizer is not None:
            learned = self.learned
            exp_log_alpha = torch.stack([leaf.exp() for leaf in self.alpha_leaves])  # exp seed by seed
            # each learned seed's loss against its own target entropy ((L, 1): the same bits as its scalar)
            losses = temperature_loss(exp_log_alpha[:, None], log_prob[learned], self.target_entropy)
            for leaf in self.alpha_leaves:
                leaf.grad = None
            losses.sum().backward()
            self.alpha_optimizer.step()
            alpha_loss[learned] = losses.detach()

        polyak_update(self.target_params, self.critic_params, self.cfg.tau)
        values = {
            "critic_loss": qf_loss.detach(),
            "actor_loss": pi_loss.detach(),
            "alpha": alpha,
            "alpha_loss": alpha_loss,
            "entropy": -log_prob.mean(1),
            "mean_q": qf.detach().reshape(S, -1).mean(1),
        }
        return torch.stack([values[name] for name in DIAGNOSTICS], dim=1), td.detach()


# -- TD3 ------------------------------------------------------------------------------------------------------------
TD3_PER_MEMBER = ("exploration_std",)
"""The TD3 settings that may differ between the members of one lockstep group: the exploration noise's (each
member acts with its own std; the update never reads it except for the logged entropy)."""


def td3_shared_config(cfg: TD3Config) -> TD3Config:
    """``cfg`` with the :data:`TD3_PER_MEMBER` settings at their defaults: what TD3 members of a group must share."""
    return dataclasses.replace(cfg, **{f.name: f.default for f in dataclasses.fields(cfg) if f.name in TD3_PER_MEMBER})


def _tanh_bounds(h: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """:class:`agents.td3.DeterministicActor`'s output ``tanh(h) * scale + bias`` of head outputs ``h (S, B, A)``,
    on the whole stack when each seed's block is aligned (module docstring), seed by seed otherwise."""
    if _aligned(h, h.shape[-1]):
        return torch.tanh(h) * scale + bias
    return torch.stack([torch.tanh(x) * scale + bias for x in h])


def _same_bounds(agents: Sequence[TD3]) -> None:
    first = agents[0].actor
    for a in agents:
        for name in ("action_low", "action_high"):
            if not torch.equal(getattr(a.actor, name), getattr(first, name)):
                raise ValueError("lockstep TD3 agents need one action space")


class LockstepTD3Actor:
    """The deterministic actors of ``S`` TD3 agents stacked for acting: one call per step serves every agent, each
    seed's action bit for bit its agent's :meth:`agents.td3.TD3.act_behaviour` (its own exploration std, read from
    the agent at each call, and its own noise stream).

    A snapshot of the agents' actor weights when built (build it again after their weights change); the layers are
    :func:`_seed_linear`, each seed's slice the GEMM of its ``nn.Linear``.
    """

    def __init__(self, agents: list[TD3], generators: list[torch.Generator]) -> None:
        """Stack the actors of ``agents`` (one network shape and action space, CPU); seed ``s`` draws its noise from
        ``generators[s]``."""
        if not agents or len(generators) != len(agents):
            raise ValueError("a lockstep actor needs at least one agent and one generator per agent")
        if len({_shape(a) for a in agents}) != 1 or any(a.device.type != "cpu" for a in agents):
            raise ValueError("a lockstep actor needs agents of one network shape on the CPU")
        _same_bounds(agents)
        self.agents = list(agents)
        self.generators = list(generators)
        first = agents[0].actor
        self.action_scale, self.action_bias = first.action_scale, first.action_bias
        self.action_low, self.action_high = first.action_low, first.action_high
        linears = [a.actor.linear_layers() for a in agents]
        with torch.no_grad():
            self.w = [torch.stack([ls[i].weight for ls in linears]) for i in range(len(linears[0]))]
            self.b = [torch.stack([ls[i].bias for ls in linears]).unsqueeze(1) for i in range(len(linears[0]))]

    def _mean(self, x: torch.Tensor) -> torch.Tensor:
        """The deterministic actions mu ``(S, B, A)`` of inputs ``x (S, B, in)``."""
        h = x
        for w, b in zip(self.w[:-1], self.b[:-1], strict=True):
            h = F.relu(_seed_linear(h, w, b), inplace=True)
        return _tanh_bounds(_seed_linear(h, self.w[-1], self.b[-1]), self.action_scale, self.action_bias)

    @torch.inference_mode()
    def act(self, x: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Actions ``(S, B, act_dim)`` for inputs ``(S, B, obs_dim + goal_dim)``: each seed's :meth:`TD3.act`."""
        if deterministic:
            return self._mean(x)
        return self.act_behaviour(x, [0.0] * len(self.agents)).action

    @torch.inference_mode()
    def act_behaviour(self, x: torch.Tensor, log_scales: Sequence[float]) -> GaussianBehaviour:
        """Each seed's :meth:`TD3.act_behaviour` with its own ``log_scales[s]``: fields ``(S, B, act_dim)``."""
        mean = self._mean(x)
        actions, log_stds, draws = [], [], []
        for s, (agent, g, c) in enumerate(zip(self.agents, self.generators, log_scales, strict=True)):
            std = agent.exploration_std * math.exp(c) if c != 0.0 else agent.exploration_std
            eps = torch.randn(mean.shape[1:], generator=g)
            actions.append(noisy_action(mean[s], eps, std, self.action_scale, self.action_low, self.action_high))
            log_stds.append((self.action_scale * std).log().expand_as(mean[s]))
            draws.append(eps)
        return GaussianBehaviour(torch.stack(actions), mean, torch.stack(log_stds), torch.stack(draws))


class LockstepTD3:
    """``S`` seeds' TD3 agents as stacked tensors, each seed's update bit for bit its agent's :meth:`TD3.update`.

    The same construction as :class:`LockstepSAC` (module docstring): the actor, the target actor and the critics
    stacked along a seed axis (:class:`_Param`, :class:`_SeedLinear`, :func:`_twin_critics`), each seed's noise
    drawn from its own generator with the draws the lone agent makes (the target smoothing noise ``randn`` of the
    action's shape, once per update), the losses summed over seeds, one fused Adam step per stacked parameter and
    one Polyak update of the target critics and the target actor. The members share their network shapes and TD3's
    settings except the exploration std (:data:`TD3_PER_MEMBER`), and must be at the same update count, so that
    every member steps its actor at the same updates (the ``policy_delay``-th).
    """

    def __init__(self, agents: list[TD3], generators: list[torch.Generator]) -> None:
        """Stack ``agents`` (one :class:`TD3Config` but the exploration std, one action space, CPU, the same update
        count); seed ``s`` draws its noise from ``generators[s]`` (the state torch's global generator would have
        for the agent alone; the caller keeps it)."""
        if not agents:
            raise ValueError("a lockstep group needs at least one agent")
        if len({td3_shared_config(a.cfg) for a in agents}) != 1 or any(a.device.type != "cpu" for a in agents):
            raise ValueError(
                "a lockstep group needs TD3 agents of one TD3Config on the CPU (they may differ only in "
                + ", ".join(TD3_PER_MEMBER)
                + ")"
            )
        if len({a.updates for a in agents}) != 1:
            raise ValueError("lockstep TD3 agents must have taken the same number of updates")
        if len(generators) != len(agents):
            raise ValueError("one generator per agent")
        _same_bounds(agents)
        self.agents = agents
        self.cfg = cfg = agents[0].cfg
        self.n_seeds = len(agents)
        self.updates = agents[0].updates
        self.generators = list(generators)
        first = agents[0].actor
        self.action_scale, self.action_bias = first.action_scale, first.action_bias
        self.action_low, self.action_high = first.action_low, first.action_high

        def stacked(layers: list[list[torch.nn.Module]], grad: bool) -> tuple[list[_Param], list[_Param]]:
            n = len(layers[0])
            weights = [_Param([ls[i].weight for ls in layers], "stack", grad) for i in range(n)]
            biases = [_Param([ls[i].bias for ls in layers], "bias", grad) for i in range(n)]
            return weights, biases

        self.actor_w, self.actor_b = stacked([a.actor.linear_layers() for a in agents], True)
        self.actor_target_w, self.actor_target_b = stacked([a.actor_target.linear_layers() for a in agents], False)
        n = len(agents[0].critic.linear_layers())
        self.critic_w = [_Param([a.critic.linear_layers()[i].weight for a in agents], "members") for i in range(n)]
        self.critic_b = [_Param([a.critic.linear_layers()[i].bias for a in agents], "members") for i in range(n)]
        self.target_w = [
            _Param([a.critic_target.linear_layers()[i].weight for a in agents], "members", False) for i in range(n)
        ]
        self.target_b = [
            _Param([a.critic_target.linear_layers()[i].bias for a in agents], "members", False) for i in range(n)
        ]

        def interleave(ws: list[_Param], bs: list[_Param]) -> list[_Param]:  # the lone agent's parameter order
            return [p for pair in zip(ws, bs, strict=True) for p in pair]

        self.actor_groups = interleave(self.actor_w, self.actor_b)
        self.critic_groups = interleave(self.critic_w, self.critic_b)
        self.critic_target_groups = interleave(self.target_w, self.target_b)
        self.actor_target_groups = interleave(self.actor_target_w, self.actor_target_b)
        self.actor_params = [leaf for g in self.actor_groups for leaf in g.leaves]
        self.critic_params = [leaf for g in self.critic_groups for leaf in g.leaves]
        # the Polyak pairs as TD3 lists them: the target critics then the target actor
        self.target_params = [leaf for g in self.critic_target_groups + self.actor_target_groups for leaf in g.leaves]
        self.source_params = self.critic_params + self.actor_params
        cpu = torch.device("cpu")
        self.actor_optimizer = make_adam(self.actor_params, cfg.actor_lr, cpu)
        self.critic_optimizer = make_adam(self.critic_params, cfg.critic_lr, cpu)
        self._zeros = torch.zeros(self.n_seeds)
        self._entropies: dict[tuple[float, ...], torch.Tensor] = {}
        self._load_optimizer_states()

    # -- the agents' state in and out -----------------------------------------------------------------------
    def _pairs(self, agent: TD3) -> list[tuple[list[torch.Tensor], list[_Param], str]]:
        """(agent's parameters, the matching groups, optimizer name) per optimizer, in parameter order."""
        return [
            (agent.actor_params, self.actor_groups, "actor_optimizer"),
            (agent.critic_params, self.critic_groups, "critic_optimizer"),
        ]

    def _load_optimizer_states(self) -> None:
        """Adam moments and step counts of the agents, stacked (every agent must be at the same step)."""
        for k, (_, groups, name) in enumerate(self._pairs(self.agents[0])):
            mine = getattr(self, name)
            for j, group in enumerate(groups):
                states = [getattr(a, name).state.get(self._pairs(a)[k][0][j]) for a in self.agents]
                if all(not st for st in states):
                    continue
                if any(not st for st in states) or len({float(st["step"]) for st in states}) != 1:
                    raise ValueError("lockstep agents must have taken the same number of optimizer steps")
                moments = {key: group.join_states([st[key] for st in states]) for key in ("exp_avg", "exp_avg_sq")}
                for i, leaf in enumerate(group.leaves):
                    mine.state[leaf] = {"step": states[0]["step"].clone()} | {k2: v[i] for k2, v in moments.items()}

    @torch.no_grad()
    def write_back(self) -> None:
        """Copy every seed's weights, targets, Adam state and update count into its own :class:`TD3`."""
        for s, agent in enumerate(self.agents):
            for params, groups, name in self._pairs(agent):
                theirs, mine = getattr(agent, name), getattr(self, name)
                for p, group in zip(params, groups, strict=True):
                    leaf = group.leaf(s)
                    p.copy_(group.take(leaf, s).reshape(p.shape))
                    st = mine.state.get(leaf)
                    if st:
                        theirs.state[p] = {"step": st["step"].clone()} | {
                            key: group.take(st[key], s).reshape(p.shape).clone() for key in ("exp_avg", "exp_avg_sq")
                        }
            targets = list(agent.critic_target.parameters()) + list(agent.actor_target.parameters())
            for p, group in zip(targets, self.critic_target_groups + self.actor_target_groups, strict=True):
                p.copy_(group.take(group.leaf(s), s).reshape(p.shape))
            agent.updates = self.updates

    # -- the networks ---------------------------------------------------------------------------------------
    def _actor(self, ws: list[_Param], bs: list[_Param], x: torch.Tensor) -> torch.Tensor:
        """The deterministic actions ``(S, B, A)`` of the actor (or the target actor) ``ws, bs`` at ``x (S, B, in)``."""
        h = x
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            h = F.relu(_SeedLinear.apply(h, w.value(), b.value()), inplace=True)  # _SeedLinear saves its inputs only
        head = _SeedLinear.apply(h, ws[-1].value(), bs[-1].value())
        return _tanh_bounds(head, self.action_scale, self.action_bias)

    def _q1_loss(self, x: torch.Tensor) -> torch.Tensor:
        """Each seed's :func:`agents.td3.deterministic_actor_loss` ``-mean Q_1(s, mu(s))``: ``(S,)``."""
        q = _twin_critics(self.critic_w, self.critic_b, x, self._actor(self.actor_w, self.actor_b, x))
        return -q[:, 0].contiguous().mean(-1)  # each seed's contiguous row: the lone agent's 1-D mean

    def _entropy(self) -> torch.Tensor:
        """Each seed's exploration entropy at its current std ``(S,)`` (:func:`agents.td3.exploration_entropy`, as
        the agent's setter computes it)."""
        stds = tuple(a.exploration_std for a in self.agents)
        if stds not in self._entropies:
            scale = self.action_scale.cpu()
            self._entropies[stds] = torch.stack(
                [torch.tensor(exploration_entropy(std, self.cfg.act_dim, scale)) for std in stds]
            )
        return self._entropies[stds]

    # -- the update -----------------------------------------------------------------------------------------
    def update(
        self,
        x: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_x: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One :meth:`agents.td3.TD3.update` of every seed, each on its own batch.

        Args: as :meth:`TD3.update` with a leading seed axis: ``x (S, B, in)``, ``action (S, B, A)``,
        ``reward (S, B)``, ``next_x (S, B, in)``, ``weights (S, B)`` or None.

        Returns:
            ``diagnostics (S, len(DIAGNOSTICS))`` and ``td (S, 2, B)``, as the lone agents return them.
        """
        S, cfg = self.n_seeds, self.cfg
        self.updates += 1
        with torch.no_grad():
            eps = torch.stack([torch.randn(action.shape[1:], generator=g) for g in self.generators])
            mean_next = self._actor(self.actor_target_w, self.actor_target_b, next_x)
            scale, low, high = self.action_scale, self.action_low, self.action_high
            noise, clip = cfg.target_noise, cfg.target_noise_clip
            next_action = smoothed_target_action(mean_next, eps, noise, clip, scale, low, high)
            min_q_next = _twin_critics(self.target_w, self.target_b, next_x, next_action).min(1).values
            y = reward + cfg.gamma * min_q_next

        qf = _twin_critics(self.critic_w, self.critic_b, x, action)  # (S, 2, B)
        qf_loss, td = critic_loss(qf, y, weights)  # (S,), (S, 2, B)
        for p in self.critic_params:
            p.grad = None
        qf_loss.sum().backward()  # the seeds' losses share no parameter: each gets its own gradient
        self.critic_optimizer.step()

        if self.updates % cfg.policy_delay == 0:  # every member steps its actor here (one update count)
            pi_loss = self._q1_loss(x)
            grads = torch.autograd.grad(pi_loss.sum(), self.actor_params)
            for p, g in zip(self.actor_params, grads, strict=True):
                p.grad = g.contiguous()  # a no-op (see _SeedLinear), kept because fused Adam reads gradients flat
            self.actor_optimizer.step()
            polyak_update(self.target_params, self.source_params, cfg.tau)
            pi_loss = pi_loss.detach()
        else:
            with torch.no_grad():
                pi_loss = self._q1_loss(x)

        values = {
            "critic_loss": qf_loss.detach(),
            "actor_loss": pi_loss,
            "alpha": self._zeros,
            "alpha_loss": self._zeros,
            "entropy": self._entropy(),
            "mean_q": qf.detach().reshape(S, -1).mean(1),
        }
        return torch.stack([values[name] for name in DIAGNOSTICS], dim=1), td.detach()


def lockstep_update(agents: list[SAC] | list[TD3], generators: list[torch.Generator]) -> LockstepSAC | LockstepTD3:
    """The lockstep update of ``agents`` (all SAC or all TD3): :class:`LockstepSAC` or :class:`LockstepTD3`."""
    kinds = {type(a) for a in agents}
    if kinds == {TD3}:
        return LockstepTD3(agents, generators)  # type: ignore[arg-type]
    if TD3 in kinds:
        raise ValueError("a lockstep group cannot mix SAC and TD3 agents")
    return LockstepSAC(agents, generators)  # type: ignore[arg-type]


def lockstep_actor(
    agents: list[SAC] | list[TD3], generators: list[torch.Generator]
) -> LockstepActor | LockstepTD3Actor:
    """The lockstep actor of ``agents`` (all SAC or all TD3): :class:`LockstepActor` or :class:`LockstepTD3Actor`."""
    kinds = {type(a) for a in agents}
    if kinds == {TD3}:
        return LockstepTD3Actor(agents, generators)  # type: ignore[arg-type]
    if TD3 in kinds:
        raise ValueError("a lockstep actor cannot mix SAC and TD3 agents")
    return LockstepActor(agents, generators)  # type: ignore[arg-type]
