"""The TD3 agent: its losses and steps against Stable-Baselines3's TD3, the delayed actor and target updates, the
noise (target smoothing clip, exploration std, action bounds), determinism, and the exploration entropy."""

from __future__ import annotations

import dataclasses
import io
import math

import numpy as np
import pytest
import torch
from torch import nn
from torch.distributions import Normal

from agents import DIAGNOSTICS, TD3, SACHyperparams, TD3Config, exploration_entropy, exploration_std_from_entropy
from agents.td3 import SHARED_HYPERPARAMS, smoothed_target_action

OBS, GOAL, ACT = 10, 3, 4
IN = OBS + GOAL
HIDDEN = (32, 32)
B = 64
WIDE_LOW, WIDE_HIGH = [-2.0, 0.0, -0.5, 1.0], [2.0, 1.0, 0.5, 3.0]
NEEDS_SB3 = "needs the bench extra (stable-baselines3)"


def make_td3(seed: int = 0, low=None, high=None, **kw) -> TD3:
    torch.manual_seed(seed)
    cfg = TD3Config(obs_dim=OBS, goal_dim=GOAL, act_dim=ACT, hidden_sizes=HIDDEN, **kw)
    return TD3(cfg, action_low=low or [-1.0] * ACT, action_high=high or [1.0] * ACT)


def batch(n: int = B, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, IN, generator=g)
    a = torch.rand(n, ACT, generator=g) * 2 - 1
    r = -(torch.rand(n, generator=g) > 0.5).float()
    nx = torch.randn(n, IN, generator=g)
    return x, a, r, nx


def snapshot(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# -- against Stable-Baselines3 ------------------------------------------------------------------------------------
def _box_env():
    import gymnasium
    from gymnasium import spaces

    class BoxEnv(gymnasium.Env):
        observation_space = spaces.Box(-np.inf, np.inf, (IN,), np.float32)
        action_space = spaces.Box(-1.0, 1.0, (ACT,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(IN, np.float32), {}

        def step(self, action):
            return np.zeros(IN, np.float32), 0.0, False, False, {}

    return BoxEnv()


def _linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def _pairs(ours: TD3, policy) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(SB3 tensor, ours in SB3's layout) for every weight and bias of actor, critics and their targets."""
    out = []
    for src, dst in ((ours.actor, policy.actor), (ours.actor_target, policy.actor_target)):
        for a, b in zip(src.linear_layers(), _linears(dst.mu), strict=True):
            out += [(b.weight, a.weight), (b.bias, a.bias)]
    for src, dst in ((ours.critic, policy.critic), (ours.critic_target, policy.critic_target)):
        assert len(dst.q_networks) == 2
        for i, q in enumerate(dst.q_networks):
            for a, b in zip(src.linear_layers(), _linears(q), strict=True):  # EnsembleLinear: (n, in, out)
                out += [(b.weight, a.weight[i].T), (b.bias, a.bias[i, 0])]
    return out


def test_losses_and_updated_parameters_match_stable_baselines3_td3():
    sb3 = pytest.importorskip("stable_baselines3", reason=NEEDS_SB3)
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    ours = make_td3()
    cfg = ours.cfg
    assert cfg.actor_lr == cfg.critic_lr  # SB3 has one learning rate for both
    model = sb3.TD3(
        "MlpPolicy",
        _box_env(),
        learning_rate=cfg.critic_lr,
        buffer_size=16,
        learning_starts=0,
        batch_size=B,
        tau=cfg.tau,
        gamma=cfg.gamma,
        policy_delay=cfg.policy_delay,
        target_policy_noise=cfg.target_noise,
        target_noise_clip=cfg.target_noise_clip,
        policy_kwargs={"net_arch": list(HIDDEN)},
        device="cpu",
        seed=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    policy = model.policy
    with torch.no_grad():
        for theirs, mine in _pairs(ours, policy):
            theirs.copy_(mine)
    initial = {name: snapshot(getattr(ours, name)) for name in ("actor", "actor_target", "critic", "critic_target")}

    x, a, _, _ = batch(seed=99)
    with torch.no_grad():
        torch.testing.assert_close(ours.actor(x), policy.actor(x), rtol=0, atol=1e-6)
        torch.testing.assert_close(ours.critic(x, a), torch.cat(policy.critic(x, a), dim=1).T, rtol=0, atol=1e-6)

    critic_loss, actor_loss = DIAGNOSTICS.index("critic_loss"), DIAGNOSTICS.index("actor_loss")
    for k in range(1, 5):  # critic steps 1..4; the actor and the targets move at 2 and 4 in both
        x, a, r, nx = data = batch(seed=k)
        samples = ReplayBufferSamples(x.clone(), a.clone(), nx.clone(), torch.zeros(B, 1), r.clone()[:, None])
        model.replay_buffer.sample = lambda batch_size, env=None, s=samples: s
        torch.manual_seed(100 + k)  # the same target smoothing noise tensor: both draw it first, (B, ACT) normals
        d, _ = ours.update(*data)
        torch.manual_seed(100 + k)
        model.train(gradient_steps=1, batch_size=B)
        logged = model.logger.name_to_value
        assert d[critic_loss].item() == pytest.approx(logged["train/critic_loss"], rel=0, abs=1e-6)
        if k % 2 == 0:
            assert d[actor_loss].item() == pytest.approx(logged["train/actor_loss"], rel=0, abs=1e-6)
        elif k == 1:
            assert "train/actor_loss" not in logged
        for theirs, mine in _pairs(ours, policy):
            torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-6)
        if k == 1:  # one critic step: every critic tensor moved (by about Adam's lr, >> 1e-6), nothing else did
            critic = zip(initial["critic"], ours.critic.parameters(), strict=True)
            assert all(not torch.equal(p0, p) for p0, p in critic)
            assert all(same(snapshot(getattr(ours, n)), initial[n]) for n in ("actor", "actor_target", "critic_target"))
    assert model._n_updates == ours.updates == 4


# -- delayed updates and the Polyak average ----------------------------------------------------------------------
@pytest.mark.parametrize("delay", [2, 3])
def test_actor_and_targets_move_only_every_policy_delay_updates_by_the_polyak_average(delay):
    tau = 0.25
    agent = make_td3(tau=tau, policy_delay=delay)
    assert same(snapshot(agent.actor_target), snapshot(agent.actor))
    assert same(snapshot(agent.critic_target), snapshot(agent.critic))
    for k in range(1, 3 * delay + 1):
        actor0, critic0 = snapshot(agent.actor), snapshot(agent.critic)
        actor_t0, critic_t0 = snapshot(agent.actor_target), snapshot(agent.critic_target)
        agent.update(*batch(seed=k))
        assert not same(snapshot(agent.critic), critic0)  # the critics step at every update
        assert agent.actor_stepped == (k % delay == 0)
        if k % delay:
            assert same(snapshot(agent.actor), actor0)
            assert same(snapshot(agent.actor_target), actor_t0)
            assert same(snapshot(agent.critic_target), critic_t0)
            continue
        assert not same(snapshot(agent.actor), actor0)
        for target0, target, source in (
            (actor_t0, agent.actor_target, agent.actor),
            (critic_t0, agent.critic_target, agent.critic),
        ):
            for t0, t1, s in zip(target0, target.parameters(), source.parameters(), strict=True):
                t0, s = t0.double().numpy(), s.detach().double().numpy()
                brute = np.empty_like(t0)
                for i in np.ndindex(t0.shape):  # element by element: (1 - tau) * old target + tau * new source
                    brute[i] = (1.0 - tau) * t0[i] + tau * s[i]
                np.testing.assert_allclose(t1.detach().double().numpy(), brute, rtol=0, atol=1e-7)
                assert not np.array_equal(t1.detach().numpy(), t0.astype(np.float32))


# -- noise and bounds ---------------------------------------------------------------------------------------------
def test_target_smoothing_noise_is_clipped_at_half_and_target_actions_stay_in_bounds():
    agent = make_td3(low=WIDE_LOW, high=WIDE_HIGH)
    low, high, scale = (torch.tensor(v) for v in (WIDE_LOW, WIDE_HIGH, agent.actor.action_scale.tolist()))
    g = torch.Generator().manual_seed(7)
    nx = torch.randn(4096, IN, generator=g)
    eps = torch.randn(4096, ACT, generator=g) * 5  # 0.2 * eps beyond +-0.5 for a third of the draws
    mu = agent.actor_target(nx).detach()
    target = agent.target_action(nx, eps)
    assert torch.all(target >= low) and torch.all(target <= high)
    free = (mu + 0.5 * scale <= high) & (mu - 0.5 * scale >= low)  # rows no bound can clip
    noise = (target - mu) / scale
    assert noise[free].abs().max() <= 0.5 + 1e-6
    big = free & ((0.2 * eps).abs() > 0.5)
    assert big.sum() > 1000
    torch.testing.assert_close(noise[big].abs(), torch.full_like(noise[big], 0.5), rtol=0, atol=1e-6)
    small = free & ((0.2 * eps).abs() < 0.5)
    torch.testing.assert_close(noise[small], 0.2 * eps[small], rtol=0, atol=1e-5)
    # the function itself, exactly: clipped noise on a zero action in [-1, 1]
    ones = torch.ones(ACT)
    e = torch.tensor([[-100.0, -2.6, 2.4, 100.0]])
    out = smoothed_target_action(torch.zeros(1, ACT), e, 0.2, 0.5, ones, -ones, ones)
    torch.testing.assert_close(out, torch.tensor([[-0.5, -0.5, 0.48, 0.5]]), rtol=0, atol=1e-7)
    near = smoothed_target_action(torch.full((1, ACT), 0.9), e, 0.2, 0.5, ones, -ones, ones)
    torch.testing.assert_close(near, torch.tensor([[0.4, 0.4, 1.0, 1.0]]), rtol=0, atol=1e-6)


def test_exploration_noise_has_the_requested_std_in_half_range_units_and_is_settable():
    agent = make_td3(low=WIDE_LOW, high=WIDE_HIGH, exploration_std=0.1)
    scale = agent.actor.action_scale
    g = torch.Generator().manual_seed(3)
    x = torch.randn(200, IN, generator=g).repeat(500, 1)  # 100_000 inputs
    mu = agent.act(x, deterministic=True)
    assert ((mu - agent.actor.action_bias).abs() / scale).max() < 0.5  # the noise (0.1, 0.3) rarely reaches a bound
    for std in (0.1, 0.3):
        agent.exploration_std = std  # e.g. an annealed schedule, set per episode
        torch.manual_seed(11)  # a fixed generator: the check is deterministic, its margin about 9 standard errors
        noise = (agent.act(x) - mu) / scale
        np.testing.assert_allclose(noise.std(0).numpy(), std, rtol=0.02)
        np.testing.assert_allclose(noise.mean(0).numpy(), 0.0, atol=0.02 * std)
    with pytest.raises(ValueError):
        agent.exploration_std = -0.1


def test_exploration_actions_stay_within_the_bounds_and_act_behaviour_is_act():
    agent = make_td3(low=WIDE_LOW, high=WIDE_HIGH, exploration_std=10.0)
    low, high = torch.tensor(WIDE_LOW), torch.tensor(WIDE_HIGH)
    x = torch.randn(5000, IN, generator=torch.Generator().manual_seed(5))
    torch.manual_seed(1)
    a = agent.act(x)
    assert torch.all(a >= low) and torch.all(a <= high)
    assert ((a == low) | (a == high)).float().mean() > 0.8  # std 10 half-ranges: mostly clipped onto the bounds
    torch.manual_seed(1)
    b = agent.act_behaviour(x)
    assert torch.equal(b.action, a)
    torch.testing.assert_close(b.log_std, (agent.actor.action_scale * 10.0).log().expand_as(a))
    agent.exploration_std = 0.1
    torch.manual_seed(2)
    wide = agent.act_behaviour(x, log_scale=math.log(2.0))  # the std doubled
    expected = torch.clamp(wide.mean + wide.eps * 0.2 * agent.actor.action_scale, low, high)
    torch.testing.assert_close(wide.action, expected, rtol=0, atol=1e-6)
    assert torch.equal(agent.act(x, deterministic=True), wide.mean)


# -- determinism and checkpoints ----------------------------------------------------------------------------------
def state_bytes(state: object) -> bytes:
    """Every tensor's dtype, shape and bytes and every other value's repr, in the state's order."""
    out = io.BytesIO()

    def walk(v: object) -> None:
        if isinstance(v, torch.Tensor):
            out.write(f"{v.dtype}{tuple(v.shape)}".encode())
            out.write(v.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(v, dict):
            for key, item in v.items():
                out.write(repr(key).encode())
                walk(item)
        elif isinstance(v, list | tuple):
            for item in v:
                walk(item)
        else:
            out.write(repr(v).encode())

    walk(state)
    return out.getvalue()


def _train(agent: TD3, updates: int, start: int = 1) -> None:
    for k in range(start, start + updates):
        torch.manual_seed(1000 + k)
        agent.update(*batch(seed=k))


def test_same_seed_same_batches_give_identical_state_bytes_and_a_checkpoint_resumes_exactly():
    a, b = make_td3(seed=4), make_td3(seed=4)
    _train(a, 5)
    _train(b, 5)
    assert state_bytes(a.state_dict()) == state_bytes(b.state_dict())
    assert a.updates == 5 and set(a.state_dict()["actor_optimizer"]["state"])  # Adam moments are in the bytes
    assert state_bytes(make_td3(seed=5).state_dict()) != state_bytes(make_td3(seed=4).state_dict())
    # resume: a fresh agent (other weights, other std) loaded from a's checkpoint file continues as a does (through
    # bytes, as a checkpoint is: torch's Optimizer.load_state_dict keeps the very tensors of an in-memory state)
    checkpoint = io.BytesIO()
    torch.save(a.state_dict(), checkpoint)
    checkpoint.seek(0)
    c = make_td3(seed=9, exploration_std=0.3)
    c.load_state_dict(torch.load(checkpoint, weights_only=True))
    assert c.exploration_std == a.exploration_std and c.updates == 5
    _train(a, 3, start=6)
    _train(c, 3, start=6)
    assert state_bytes(a.state_dict()) == state_bytes(c.state_dict())


# -- the entropy of the exploration noise, and the config ---------------------------------------------------------
@pytest.mark.parametrize("scale", [None, [2.0, 0.5, 0.5, 1.0]])
def test_exploration_entropy_and_its_inverse_match_torch_normal(scale):
    s = torch.ones(ACT, dtype=torch.float64) if scale is None else torch.tensor(scale, dtype=torch.float64)
    for std in (1e-3, 0.05, 0.1, 0.3, 1.0, 2.5):
        h = exploration_entropy(std, ACT, scale)
        assert h == pytest.approx(float(Normal(torch.zeros(ACT, dtype=torch.float64), std * s).entropy().sum()))
        assert exploration_std_from_entropy(h, ACT, scale) == pytest.approx(std, rel=1e-12)
    for h in (-12.0, -4.0, 0.0, 1.9, 5.0):
        assert exploration_entropy(exploration_std_from_entropy(h, ACT, scale), ACT, scale) == pytest.approx(h)
    assert exploration_entropy(0.0, ACT, scale) == -math.inf and exploration_std_from_entropy(-math.inf, ACT) == 0.0


def test_update_diagnostics_are_named_and_report_the_exploration_entropy():
    agent = make_td3(low=WIDE_LOW, high=WIDE_HIGH, exploration_std=0.2)
    d, td = agent.update(*batch())
    assert d.shape == (len(DIAGNOSTICS),) and torch.isfinite(d).all() and td.shape == (2, B)
    named = dict(zip(DIAGNOSTICS, d.tolist(), strict=True))
    assert named["alpha"] == 0.0 and named["alpha_loss"] == 0.0
    expected = exploration_entropy(0.2, ACT, agent.actor.action_scale)
    assert named["entropy"] == pytest.approx(expected, abs=1e-5)
    w = torch.zeros(B)
    w[:8] = 1.0
    weighted, _ = make_td3(low=WIDE_LOW, high=WIDE_HIGH).update(*batch(), weights=w)
    assert weighted[0] < d[0]  # zero weights remove most of the squared error


def test_the_shared_hyperparameters_default_to_sac_core_and_td3_to_the_published_values():
    cfg = TD3Config(obs_dim=OBS, goal_dim=GOAL, act_dim=ACT)
    core = SACHyperparams()
    assert {n: getattr(cfg, n) for n in SHARED_HYPERPARAMS} == {n: getattr(core, n) for n in SHARED_HYPERPARAMS}
    assert (cfg.target_noise, cfg.target_noise_clip, cfg.policy_delay) == (0.2, 0.5, 2)
    changed = dataclasses.replace(core, critic_lr=1e-3, hidden_sizes=(64,), alpha_init=0.5)
    got = TD3Config.from_hyperparams(changed, obs_dim=OBS, goal_dim=GOAL, act_dim=ACT, exploration_std=0.3)
    assert (got.critic_lr, got.hidden_sizes, got.exploration_std, got.actor_lr) == (1e-3, (64,), 0.3, core.actor_lr)
    with pytest.raises(ValueError):
        TD3Config(obs_dim=OBS, goal_dim=GOAL, act_dim=ACT, policy_delay=0)
