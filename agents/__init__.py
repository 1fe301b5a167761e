"""SAC agent and goal-conditioned replay buffers. Knows nothing about files, configs or FetchReach.

Names are imported on first use, so that ``agents.hyperparams`` (a plain dataclass) can be read without torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "AnchoredReplayBuffer": "agents.replay",
    "Batch": "agents.replay",
    "FinalSampleReplayBuffer": "agents.replay",
    "FutureReplayBuffer": "agents.replay",
    "PrioritizedReplayBuffer": "agents.replay",
    "ReplayBuffer": "agents.replay",
    "ReservoirReplayBuffer": "agents.replay",
    "linear_beta": "agents.replay",
    "Behaviour": "agents.sac",
    "DIAGNOSTICS": "agents.sac",
    "SAC": "agents.sac",
    "SACConfig": "agents.sac",
    "configure_cpu": "agents.sac",
    "pick_device": "agents.sac",
    "polyak_update": "agents.sac",
    "subnormals_flushed": "agents.sac",
    "TD3": "agents.td3",
    "TD3Config": "agents.td3",
    "exploration_entropy": "agents.td3",
    "exploration_std_from_entropy": "agents.td3",
    "HYPERPARAMS": "agents.hyperparams",
    "SACHyperparams": "agents.hyperparams",
    "SumTree": "agents.sumtree",
    "dynamic_relabel_probability": "agents.behaviour",
    "matching_log_scale": "agents.behaviour",
    "schedule_value": "agents.behaviour",
    "tanh_gaussian_entropy": "agents.behaviour",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'agents' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)
