"""The tanh-Gaussian actor, the twin critics, the temperature and the Polyak update."""

import numpy as np
import pytest
import torch
from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

from agents import DIAGNOSTICS, SAC, SACConfig, polyak_update
from agents.networks import Actor


def make_sac(**kw) -> SAC:
    torch.manual_seed(0)
    cfg = SACConfig(obs_dim=10, goal_dim=3, act_dim=4, hidden_sizes=(32, 32), **kw)
    return SAC(cfg, action_low=[-1.0] * 4, action_high=[1.0] * 4)


def batch(n: int = 64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 13, generator=g)
    a = torch.rand(n, 4, generator=g) * 2 - 1
    r = -(torch.rand(n, generator=g) > 0.5).float()
    nx = torch.randn(n, 13, generator=g)
    return x, a, r, nx


@pytest.mark.parametrize("low,high", [([-1.0] * 4, [1.0] * 4), ([-2.0, 0.0, -0.5, 1.0], [2.0, 1.0, 0.5, 3.0])])
def test_log_prob_matches_torch_distributions_with_tanh_jacobian(low, high):
    torch.manual_seed(1)
    actor = Actor(13, 4, (32, 32), low, high).double()
    x = torch.randn(256, 13, dtype=torch.float64)
    torch.manual_seed(2)
    action, log_prob = actor.sample(x)
    mean, log_std = actor(x)
    scale, bias = actor.action_scale.double(), actor.action_bias.double()
    ref = TransformedDistribution(
        Normal(mean, log_std.exp()), [TanhTransform(), AffineTransform(loc=bias, scale=scale)]
    )
    # the same action through the reference distribution (clamped away from the tanh edges)
    inner = ((action - bias) / scale).clamp(-1 + 1e-12, 1 - 1e-12)
    a_ref = inner * scale + bias
    expected = ref.log_prob(a_ref).sum(-1)
    ok = inner.abs().max(-1).values < 1 - 1e-6  # atanh is ill-conditioned at the edges
    assert ok.sum() > 200
    torch.testing.assert_close(log_prob[ok], expected[ok], rtol=1e-6, atol=1e-6)
    assert torch.all(action >= torch.tensor(low, dtype=torch.float64)) and torch.all(
        action <= torch.tensor(high, dtype=torch.float64)
    )


def test_deterministic_action_is_tanh_of_mean():
    actor = Actor(13, 4, (16,), [-1.0] * 4, [1.0] * 4)
    x = torch.randn(5, 13)
    mean, _ = actor(x)
    torch.testing.assert_close(actor.deterministic(x), torch.tanh(mean))


def test_twin_critics_are_independent_and_batched():
    sac = make_sac()
    x, a, _, _ = batch(8)
    q = sac.critic(x, a)
    assert q.shape == (2, 8)
    assert not torch.allclose(q[0], q[1])  # two differently initialised critics


def test_polyak_update_math():
    target = [torch.zeros(3), torch.ones(2)]
    source = [torch.ones(3) * 2, torch.zeros(2)]
    polyak_update(target, source, 0.1)
    torch.testing.assert_close(target[0], torch.full((3,), 0.2))
    torch.testing.assert_close(target[1], torch.full((2,), 0.9))


def test_target_critics_move_by_tau_after_update():
    sac = make_sac(tau=0.25)
    before_t = [p.clone() for p in sac.target_params]
    sac.update(*batch())
    after_s = sac.critic_params
    for t0, t1, s in zip(before_t, sac.target_params, after_s, strict=True):
        torch.testing.assert_close(t1, 0.75 * t0 + 0.25 * s)


def test_update_returns_named_finite_diagnostics_and_td():
    sac = make_sac()
    d, td = sac.update(*batch())
    assert d.shape == (len(DIAGNOSTICS),)
    assert torch.isfinite(d).all()
    assert td.shape == (2, 64)
    assert d[DIAGNOSTICS.index("alpha")].item() == pytest.approx(0.2, rel=1e-2)


def _entropy_pushed(sac: SAC, log_std_value: float) -> float:
    """Set the actor's log-std and return alpha after a few updates."""
    with torch.no_grad():
        sac.actor.head.weight[4:].zero_()
        sac.actor.head.bias[4:].fill_(log_std_value)
    for i in range(5):
        sac.update(*batch(seed=i))
    return sac.alpha.item()


def test_temperature_moves_towards_target_entropy():
    # std 1 before the tanh: entropy about +2 nats, above the target -4, so alpha must fall
    # (a much larger std would pile the squashed actions up at +-1 and *lower* the entropy)
    assert _entropy_pushed(make_sac(), 0.0) < 0.2
    # a very narrow policy: entropy below the target, alpha must rise
    assert _entropy_pushed(make_sac(), -6.0) > 0.2


def test_fixed_alpha_is_the_same_code_path_without_optimizer():
    sac = make_sac(learn_alpha=False)
    assert sac.alpha_optimizer is None
    for i in range(10):
        d, _ = sac.update(*batch(seed=i))
    assert sac.alpha.item() == np.float32(0.2)  # exactly the float32 nearest 0.2, never exp(log(0.2))
    assert d[DIAGNOSTICS.index("alpha")].item() == np.float32(0.2)
    assert d[DIAGNOSTICS.index("alpha_loss")].item() == 0.0
    assert not sac.log_alpha.requires_grad


def test_critic_loss_uses_importance_weights():
    a, b = make_sac(), make_sac()
    data = batch()
    w = torch.zeros(64)
    w[:8] = 1.0
    da, _ = a.update(*data)
    db, _ = b.update(*data, weights=w)
    assert db[0] < da[0]  # zero weights remove most of the squared error
