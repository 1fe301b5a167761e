"""SAC agent and goal-conditioned replay buffers. Knows nothing about files, configs or FetchReach."""

from agents.replay import Batch, FutureReplayBuffer, PrioritizedReplayBuffer, ReplayBuffer, linear_beta
from agents.sac import DIAGNOSTICS, SAC, SACConfig, pick_device, polyak_update
from agents.sumtree import SumTree

__all__ = [
    "Batch",
    "DIAGNOSTICS",
    "FutureReplayBuffer",
    "PrioritizedReplayBuffer",
    "ReplayBuffer",
    "SumTree",
    "linear_beta",
    "SAC",
    "SACConfig",
    "pick_device",
    "polyak_update",
]
