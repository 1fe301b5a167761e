"""Divergence guard: stop a run at the first episode whose losses or parameters are not finite.

Checked once per episode, never per update: the episode's stacked ``(updates, len(DIAGNOSTICS))`` diagnostics
are on the host anyway for the train.csv row, and every parameter tensor (actor, critics, target critics, SAC's
``log_alpha`` or TD3's target actor) is reduced to one flag with a single host sync. A NaN that appears in one update
reaches every later loss, so the first non-finite row of the episode names the update where it started.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from agents import DIAGNOSTICS, SAC, TD3
from study import schema


class NonFiniteError(RuntimeError):
    """Training produced a non-finite loss or parameter; the message names episode, update and diagnostics."""


def _fmt(row: np.ndarray) -> str:
    return ", ".join(f"{name}={float(v):.6g}" for name, v in zip(DIAGNOSTICS, row, strict=True))


FIX = (
    "The run is marked failed in run.json. Lower the learning rates (actor_lr, critic_lr, alpha_lr) or check the "
    "variant's config, then rerun"
)


def _named_parameters(agent: SAC | TD3) -> list[tuple[str, torch.Tensor]]:
    """The agent's parameters by name: actor, critics and target critics, then SAC's ``log_alpha`` or TD3's target
    actor."""
    out: list[tuple[str, torch.Tensor]] = []
    modules = [("actor", agent.actor), ("critic", agent.critic), ("critic_target", agent.critic_target)]
    if isinstance(agent, TD3):
        modules.append(("actor_target", agent.actor_target))
    for prefix, module in modules:
        out.extend((f"{prefix}.{n}", p) for n, p in module.named_parameters())
    if not isinstance(agent, TD3):
        out.append(("log_alpha", agent.log_alpha))
    return out


def check_episode(agent: SAC | TD3, values: np.ndarray, episode: int, updates_done: int) -> None:
    """Raise :class:`NonFiniteError` if the episode's diagnostics or the agent's parameters are not finite.

    Args:
        agent: the agent after the episode's updates.
        values: ``(n, len(DIAGNOSTICS))`` diagnostics of the episode's ``n`` updates, in order; those whose
            train.csv column is ``finite_when_updating`` (:mod:`study.schema`) must be finite.
        episode: the training episode (1-based, as in train.csv).
        updates_done: the run's update counter after the episode (the last row is update ``updates_done``).
    """
    first_update = updates_done - len(values) + 1
    checked = set(schema.train().flagged("finite_when_updating"))
    cols = [j for j, n in enumerate(DIAGNOSTICS) if n in checked]
    bad = ~np.isfinite(values[:, cols]).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        names = [n for n, v in zip(DIAGNOSTICS, values[i], strict=True) if n in checked and not math.isfinite(float(v))]
        before = f"; the update before: {_fmt(values[i - 1])}" if i > 0 else ""
        raise NonFiniteError(
            f"non-finite {', '.join(names)} at episode {episode}, update {first_update + i} of the run "
            f"(update {i + 1} of the episode). Diagnostics of that update: {_fmt(values[i])}{before}. {FIX}"
        )
    params = _named_parameters(agent)
    with torch.no_grad():
        ok = bool(torch.cat([p.detach().reshape(-1) for _, p in params]).isfinite().all())
    if not ok:
        names = [n for n, p in params if not bool(p.detach().isfinite().all())]
        last = f" Last diagnostics: {_fmt(values[-1])}." if len(values) else ""
        raise NonFiniteError(
            f"non-finite parameters ({', '.join(names[:4])}{' ...' if len(names) > 4 else ''}) after episode "
            f"{episode}, update {updates_done} of the run.{last} {FIX}"
        )
