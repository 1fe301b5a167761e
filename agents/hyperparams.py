"""The agent's hyperparameters as a plain dataclass (no torch), so that configs can be read without it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class SACHyperparams:
    """The agent's hyperparameters, declared once: the run config embeds them field for field."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log(alpha)."""
    alpha_init: float = 0.2
    """Initial temperature (the fixed value when learn_alpha=false)."""
    learn_alpha: bool = True
    """Automatic temperature (minimising -alpha * (log pi + target_entropy)); false keeps alpha at alpha_init."""
    target_entropy: float | None = None
    """Entropy target of the automatic temperature in nats; None: -act_dim (Haarnoja et al.'s heuristic)."""


HYPERPARAMS = tuple(f.name for f in dataclasses.fields(SACHyperparams))
"""Names of the agent's hyperparameters (the fields a run config passes to :class:`agents.sac.SACConfig`)."""
