"""SAC agent and goal-conditioned replay buffers. Knows nothing about files, configs or FetchReach."""

from agents.replay import Batch, ReplayBuffer
from agents.sac import DIAGNOSTICS, SAC, SACConfig, pick_device, polyak_update

__all__ = ["Batch", "DIAGNOSTICS", "ReplayBuffer", "SAC", "SACConfig", "pick_device", "polyak_update"]
