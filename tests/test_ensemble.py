"""The lockstep seed group: each seed's numbers, update by update, equal its SAC agent's alone, bit for bit."""

from __future__ import annotations

import pytest
import torch

from agents.ensemble import LockstepActor, LockstepSAC
from agents.sac import SAC, SACConfig

LOW, HIGH = [-1.0] * 4, [1.0] * 4
SEEDS = [11, 22, 33, 44, 55]


# the temperature settings of the study's variants: core, fixed_alpha, fixed_alpha_low, auto_alpha_high
TEMPERATURES = [{}, {"learn_alpha": False}, {"learn_alpha": False, "alpha_init": 0.01}, {"target_entropy": 1.9}]


def _agent(seed: int, learn_alpha: bool = True, **settings) -> tuple[SAC, torch.Tensor]:
    """An agent built as the Trainer builds it, and the global RNG state it then draws noise from."""
    torch.manual_seed(seed)
    agent = SAC(SACConfig(obs_dim=10, goal_dim=3, act_dim=4, learn_alpha=learn_alpha, **settings), LOW, HIGH)
    return agent, torch.get_rng_state()


def _equal(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize(
    ("temperatures", "weighted"),
    [
        ([{}], False),
        ([{}], True),
        ([{"learn_alpha": False}], False),
        (TEMPERATURES, True),  # every temperature setting of the study in one group, members' settings their own
    ],
)
def test_each_seed_in_lockstep_equals_its_agent_alone(temperatures, weighted):
    """Acting (batch 1), evaluating (batch 100) and 40 updates (batch 64); then the agents' full state."""
    settings = [temperatures[i % len(temperatures)] for i in range(len(SEEDS))]
    alone, states = zip(*(_agent(s, **t) for s, t in zip(SEEDS, settings, strict=True)), strict=True)
    states = list(states)
    twins, twin_states = zip(*(_agent(s, **t) for s, t in zip(SEEDS, settings, strict=True)), strict=True)
    gens = []
    for st in twin_states:
        g = torch.Generator()
        g.set_state(st)
        gens.append(g)
    lock = LockstepSAC(list(twins), gens)
    data = torch.Generator().manual_seed(0)
    S, B = len(SEEDS), 64
    for it in range(40):
        x = torch.randn(S, B, 13, generator=data)
        act = torch.rand(S, B, 4, generator=data) * 2 - 1
        rew = -(torch.rand(S, B, generator=data) > 0.5).float()
        nx = torch.randn(S, B, 13, generator=data)
        w = torch.rand(S, B, generator=data) if weighted else None
        x1, x100 = torch.randn(S, 1, 13, generator=data), torch.randn(S, 100, 13, generator=data)
        expected = []
        for i, agent in enumerate(alone):
            torch.set_rng_state(states[i])
            a1, a100 = agent.act(x1[i]), agent.act(x100[i], deterministic=True)
            d, td = agent.update(x[i], act[i], rew[i], nx[i], None if w is None else w[i])
            states[i] = torch.get_rng_state()
            expected.append((a1, a100, d, td))
        a1, a100 = lock.act(x1), lock.act(x100, deterministic=True)
        d, td = lock.update(x, act, rew, nx, w)
        for i, (e1, e100, ed, etd) in enumerate(expected):
            assert torch.equal(a1[i], e1), (it, i, "act")
            assert torch.equal(a100[i], e100), (it, i, "deterministic act")
            assert torch.equal(d[i], ed), (it, i, "diagnostics", d[i] - ed)
            assert torch.equal(td[i], etd), (it, i, "td")
    lock.write_back()
    for i, (agent, twin) in enumerate(zip(alone, twins, strict=True)):
        mine, theirs = agent.state_dict(), twin.state_dict()
        for key in mine:
            assert _equal(mine[key], theirs[key]), (i, key)
        assert torch.equal(gens[i].get_state(), states[i]), (i, "noise stream")


def test_a_group_can_start_from_trained_agents():
    """Agents with Adam state (a resumed run) stack their moments and go on exactly."""
    a, sa = _agent(1, True)
    b, sb = _agent(1, True)
    x = torch.randn(64, 13)
    for agent, st in ((a, sa), (b, sb)):
        torch.set_rng_state(st)
        agent.update(x, torch.zeros(64, 4), torch.zeros(64), x)
    ga = torch.get_rng_state()
    g = torch.Generator()
    g.set_state(ga)
    lock = LockstepSAC([b], [g])
    torch.set_rng_state(ga)
    d_alone, _ = a.update(x, torch.zeros(64, 4), torch.zeros(64), x)
    d_lock, _ = lock.update(x[None], torch.zeros(1, 64, 4), torch.zeros(1, 64), x[None])
    assert torch.equal(d_lock[0], d_alone)


def test_agents_at_other_steps_or_configs_are_refused():
    a, sa = _agent(1, True)
    b, sb = _agent(2, True, hidden_sizes=(64, 64))
    g = [torch.Generator(), torch.Generator()]
    with pytest.raises(ValueError, match="SACConfig"):
        LockstepSAC([a, b], g)
    with pytest.raises(ValueError, match="network shape"):
        LockstepActor([a, b], g)
    LockstepSAC([a, _agent(2, False, alpha_init=0.01)[0]], g)  # the temperature's settings may differ
    c, _ = _agent(3, True)
    x = torch.randn(64, 13)
    c.update(x, torch.zeros(64, 4), torch.zeros(64), x)
    with pytest.raises(ValueError, match="same number of optimizer steps"):
        LockstepSAC([a, c], g)


def test_acting_draws_the_action_of_sample_without_its_log_prob():
    """``act`` (action only, inference mode) gives ``Actor.sample``'s action and leaves the stream where it does."""
    agent, state = _agent(5, True)
    x = torch.Generator().manual_seed(1)
    for _ in range(200):
        for batch in (1, 100):
            inputs = torch.randn(batch, 13, generator=x) * 3
            torch.set_rng_state(state)
            with torch.no_grad():
                expected = agent.actor.sample(inputs)[0]
            after = torch.get_rng_state()
            torch.set_rng_state(state)
            assert torch.equal(agent.act(inputs), expected)
            assert torch.equal(torch.get_rng_state(), after)
            state = after


@pytest.mark.parametrize(("batch", "hidden"), [(1, (256, 256)), (16, (256, 256)), (100, (256, 256)), (1, (32, 32))])
def test_a_lockstep_actor_acts_as_each_agent_alone(batch, hidden):
    """One call for every member: each member's stochastic and deterministic actions and noise stream its own
    (at batch 1 through a 32-wide layer, a product ATen would compute by its own loop: seed by seed)."""
    # learned and fixed alpha mixed
    agents, states = zip(*(_agent(s, s % 2 == 0, hidden_sizes=hidden) for s in SEEDS), strict=True)
    states = list(states)
    gens = []
    for st in states:
        g = torch.Generator()
        g.set_state(st)
        gens.append(g)
    actor = LockstepActor(list(agents), gens)
    data = torch.Generator().manual_seed(2)
    for it in range(30):
        x = torch.randn(len(SEEDS), batch, 13, generator=data) * 2
        stochastic, deterministic = actor.act(x), actor.act(x, deterministic=True)
        for i, agent in enumerate(agents):
            torch.set_rng_state(states[i])
            assert torch.equal(stochastic[i], agent.act(x[i])), (it, i)
            assert torch.equal(deterministic[i], agent.act(x[i], deterministic=True)), (it, i)
            states[i] = torch.get_rng_state()
            assert torch.equal(gens[i].get_state(), states[i]), (it, i, "noise stream")


def test_a_mixed_temperature_group_can_start_from_trained_agents():
    """Learned and fixed temperatures after two updates alone (a resumed group): stacked, they go on exactly."""
    data = torch.Generator().manual_seed(7)
    batches = [
        (torch.randn(64, 13, generator=data), torch.rand(64, 4, generator=data), -torch.rand(64, generator=data))
        for _ in range(4)
    ]
    pairs = [(_agent(s, **t), _agent(s, **t)) for s, t in zip(SEEDS, TEMPERATURES, strict=False)]
    expected, gens, twins = [], [], []
    for (agent, state), (twin, twin_state) in pairs:
        outs = []
        for k, (x, a, r) in enumerate(batches):
            for who, st in ((agent, state), (twin, twin_state)) if k < 2 else ((agent, state),):
                torch.set_rng_state(st)
                out = who.update(x, a, r, x.flip(0))
                if who is agent:
                    state = torch.get_rng_state()
                    outs.append(out)
                else:
                    twin_state = torch.get_rng_state()
        expected.append(outs[2:])
        g = torch.Generator()
        g.set_state(twin_state)
        gens.append(g)
        twins.append(twin)
    lock = LockstepSAC(twins, gens)
    for k in (2, 3):
        x, a, r = (torch.stack([t] * len(twins)) for t in batches[k])
        d, td = lock.update(x, a, r, x.flip(1))
        for i, outs in enumerate(expected):
            assert torch.equal(d[i], outs[k - 2][0]) and torch.equal(td[i], outs[k - 2][1]), (k, i)
    lock.write_back()
    for ((agent, _), _), twin in zip(pairs, twins, strict=True):
        assert _equal(agent.state_dict(), twin.state_dict())


# -- TD3 ------------------------------------------------------------------------------------------------------------
def _td3(seed: int, std: float = 0.1, **settings):
    """A TD3 agent built as the Trainer builds it, and the global RNG state it then draws noise from."""
    from agents.td3 import TD3, TD3Config

    torch.manual_seed(seed)
    agent = TD3(TD3Config(obs_dim=10, goal_dim=3, act_dim=4, exploration_std=std, **settings), LOW, HIGH)
    return agent, torch.get_rng_state()


@pytest.mark.parametrize(("batch", "weighted"), [(64, False), (64, True), (10, False)])
def test_each_td3_seed_in_lockstep_equals_its_agent_alone(batch, weighted):
    """Acting (batch 1, each member's own exploration std, one changed midway), 9 updates (the actor and the targets
    move at every second one) at an aligned and an unaligned batch; then the agents' full state."""
    from agents.ensemble import LockstepTD3, LockstepTD3Actor

    stds = [0.4, 0.1, 0.25]
    seeds = SEEDS[: len(stds)]
    alone, states = map(list, zip(*(_td3(s, std) for s, std in zip(seeds, stds, strict=True)), strict=True))
    twins, twin_states = zip(*(_td3(s, std) for s, std in zip(seeds, stds, strict=True)), strict=True)
    gens = []
    for st in twin_states:
        g = torch.Generator()
        g.set_state(st)
        gens.append(g)
    lock = LockstepTD3(list(twins), gens)
    data = torch.Generator().manual_seed(0)
    S = len(seeds)
    for it in range(9):
        if it == 4:  # an annealed std: each agent's, read at every call
            for agent in (*alone, *twins):
                agent.exploration_std = agent.exploration_std / 2
        x = torch.randn(S, batch, 13, generator=data)
        act = torch.rand(S, batch, 4, generator=data) * 2 - 1
        rew = -(torch.rand(S, batch, generator=data) > 0.5).float()
        nx = torch.randn(S, batch, 13, generator=data)
        w = torch.rand(S, batch, generator=data) if weighted else None
        x1 = torch.randn(S, 1, 13, generator=data)
        expected = []
        for i, agent in enumerate(alone):
            torch.set_rng_state(states[i])
            b1 = agent.act_behaviour(x1[i])
            d, td = agent.update(x[i], act[i], rew[i], nx[i], None if w is None else w[i])
            states[i] = torch.get_rng_state()
            expected.append((b1, d, td))
        b1 = LockstepTD3Actor(list(twins), gens).act_behaviour(x1, [0.0] * S)
        d, td = lock.update(x, act, rew, nx, w)
        lock.write_back()  # the actor acts on the agents' weights
        for i, (eb, ed, etd) in enumerate(expected):
            for field, mine, theirs in zip(eb._fields, (f[i] for f in b1), eb, strict=True):
                assert torch.equal(mine, theirs), (it, i, field)
            assert torch.equal(d[i], ed), (it, i, "diagnostics", d[i] - ed)
            assert torch.equal(td[i], etd), (it, i, "td")
    for i, (agent, twin) in enumerate(zip(alone, twins, strict=True)):
        mine, theirs = agent.state_dict(), twin.state_dict()
        for key in mine:
            assert _equal(mine[key], theirs[key]), (i, key)
        assert torch.equal(gens[i].get_state(), states[i]), (i, "noise stream")


def test_td3_agents_of_other_settings_or_update_counts_are_refused_and_sac_and_td3_do_not_mix():
    from agents.ensemble import LockstepTD3, lockstep_actor, lockstep_update

    g = [torch.Generator(), torch.Generator()]
    a, _ = _td3(1, 0.4)
    LockstepTD3([a, _td3(2, 0.1)[0]], g)  # the exploration std is each member's own
    with pytest.raises(ValueError, match="TD3Config"):
        LockstepTD3([a, _td3(2, policy_delay=3)[0]], g)
    c, _ = _td3(3)
    x = torch.randn(64, 13)
    c.update(x, torch.zeros(64, 4), torch.zeros(64), x)
    with pytest.raises(ValueError, match="same number of updates"):
        LockstepTD3([a, c], g)
    sac, _ = _agent(4)
    with pytest.raises(ValueError, match="mix SAC and TD3"):
        lockstep_update([a, sac], g)
    with pytest.raises(ValueError, match="mix SAC and TD3"):
        lockstep_actor([a, sac], g)
    assert isinstance(lockstep_update([sac], g[:1]), LockstepSAC)
