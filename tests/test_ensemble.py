"""The batched seed ensemble: a seed's numbers alone and inside a batch of seeds."""

from __future__ import annotations

import torch

from agents.ensemble import EnsembleSAC
from agents.sac import SACConfig

CFG = SACConfig(obs_dim=10, goal_dim=3, act_dim=4, hidden_sizes=(64, 64))
LOW, HIGH = [-1.0] * 4, [1.0] * 4


def _batches(n_seeds: int, k: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(k):
        yield (
            torch.randn(n_seeds, 32, 13, generator=g),
            torch.rand(n_seeds, 32, 4, generator=g) * 2 - 1,
            -(torch.rand(n_seeds, 32, generator=g) > 0.5).float(),
            torch.randn(n_seeds, 32, 13, generator=g),
        )


def test_a_seed_alone_and_inside_a_batch_are_byte_identical():
    """Each seed keeps its own init and noise streams; on this CPU build the batched matmuls give the same bits.

    If this ever fails on another machine or torch build, the study must always group seeds the same way
    (README, Performance) so that reruns stay byte-identical.
    """
    seeds = [3, 10, 42, 800, 1000]
    batch = EnsembleSAC(CFG, seeds, LOW, HIGH)
    alone = [EnsembleSAC(CFG, [s], LOW, HIGH) for s in seeds]
    for x, a, r, nx in _batches(len(seeds), 8):
        batch.update(x, a, r, nx)
        for i, agent in enumerate(alone):
            agent.update(x[i : i + 1], a[i : i + 1], r[i : i + 1], nx[i : i + 1])
    for i, agent in enumerate(alone):
        inside, single = batch.seed_slice(i), agent.seed_slice(0)
        for name in inside:
            assert torch.equal(inside[name], single[name]), (seeds[i], name)


def test_seeds_differ_and_learning_moves_every_seed():
    ens = EnsembleSAC(CFG, [1, 2], LOW, HIGH)
    before = {k: v.clone() for k, v in ens.seed_slice(0).items()}
    assert not torch.equal(ens.seed_slice(0)["actor.head.weight"], ens.seed_slice(1)["actor.head.weight"])
    for b in _batches(2, 3):
        ens.update(*b)
    after = ens.seed_slice(0)
    assert all(not torch.equal(before[k], after[k]) for k in before)
    acts = ens.act(torch.zeros(2, 5, 13))
    assert acts.shape == (2, 5, 4) and bool((acts.abs() <= 1).all())
