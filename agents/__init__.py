"""SAC agent and goal-conditioned replay buffers. Knows nothing about files, configs or FetchReach."""

from agents.replay import (
    Batch,
    FinalSampleReplayBuffer,
    FutureReplayBuffer,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    ReservoirReplayBuffer,
    linear_beta,
)
from agents.sac import DIAGNOSTICS, HYPERPARAMS, SAC, SACConfig, SACHyperparams, pick_device, polyak_update
from agents.sumtree import SumTree

__all__ = [
    "Batch",
    "DIAGNOSTICS",
    "FinalSampleReplayBuffer",
    "FutureReplayBuffer",
    "HYPERPARAMS",
    "PrioritizedReplayBuffer",
    "ReplayBuffer",
    "ReservoirReplayBuffer",
    "SumTree",
    "linear_beta",
    "SAC",
    "SACConfig",
    "SACHyperparams",
    "pick_device",
    "polyak_update",
]
