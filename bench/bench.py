"""The performance benchmark: one table of ratios, each side measured in the same invocation.

Run ``make bench`` (installs the ``bench`` extra, Stable-Baselines3) or ``.venv/bin/python bench/bench.py``.
The machine is shared and noisy: every micro-benchmark interleaves its sides and reports the median of
``--reps`` repetitions; the protocol runs are single runs (each takes minutes). torch runs as every study job
does: one thread (``torch_threads = 1``, two jobs on two cores), subnormal floats flushed
(:func:`agents.configure_cpu`). ``--out DIR`` keeps the table (``table.md``, with the date and the machine) and
every measurement (``bench.json``); ``make bench`` writes them to ``bench/output/``.

Rows:
1. env step: our training step (:class:`study.fastobs.FastFetch`) and the stock ``env.step`` vs the physics
   floor, ``mujoco.mj_step(model, data, nstep=n_substeps)`` on the same model and data.
2. SAC update at batch 64 vs the floor of its matrix products: the 28 matmuls of the update's forward and
   backward passes (shapes listed in :func:`matmul_shapes`), each preallocated and timed alone in a loop;
   alone, and per seed of 5 seeds in lockstep (:class:`agents.ensemble.LockstepSAC`, as the study trains);
   and at a real training state, per seed in lockstep and alone, and alone trained without flushing subnormal
   floats (:func:`bench_trained_update`); and per seed in lockstep groups of 5, 10 and 25 seeds, side by side
   with the floor (:func:`bench_group_sizes`).
3. evaluation of 100 test episodes x 100 steps: :class:`study.envs.EvalEnvs` (one batched policy call per step,
   the fast step) vs a plain loop, one env and one policy call at a time, through ``env.step``.
4. a scaled protocol run of core (``--episodes``, same cadence) vs the study's Stable-Baselines3 run
   (``sb3_core``, :mod:`study.sb3`), extrapolated to 500; alone, and per seed of a group as large as the
   study's groups
   (:func:`study.group.train_group`, as ``make study`` trains).
5. peak resident memory (``VmHWM``, the process's own high-water mark) of a core and a large_buffer run, each
   in its own subprocess.
6. the study floor: every run of the full design at (physics floor + update floor), over the cores, vs the
   extrapolated time, alone and in groups (the SB3 runs at SB3's time).
7. the cost of pinned CPU numerics (:mod:`study.numerics`): the SAC update and one acting call with the pinned
   settings vs without, each side in fresh subprocesses, alternately (:func:`bench_pinning`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from study import numerics

numerics.pin()  # before numpy, torch and mujoco load, as `python -m study` (study.numerics)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from agents import SAC, SACConfig, configure_cpu  # noqa: E402
from study import design, envs, fastobs  # noqa: E402
from study.analysis.compute import run_floor_s  # noqa: E402
from study.config import load_config  # noqa: E402
from study.schedule import GROUP_SIZE  # noqa: E402
from study.train import Trainer, train_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ROWS = ("env", "update", "group_sizes", "trained_update", "eval", "protocol", "group_run", "memory", "pinning")
"""The rows ``--skip`` and ``--only`` name, in the order they are measured."""
B, OBS, GOAL, ACT, H, E = 64, 10, 3, 4, 256, 2
PROTOCOL_EPISODES = 500
N_CORES = 2


def median_ratio(fn_a: Callable[[], float], fn_b: Callable[[], float], reps: int) -> tuple[float, float, float]:
    """Interleave ``reps`` timings of a and b; return (median a, median b, median of the per-rep ratios a/b)."""
    a, b = [], []
    for _ in range(reps):
        a.append(fn_a())
        b.append(fn_b())
    return statistics.median(a), statistics.median(b), statistics.median(x / y for x, y in zip(a, b, strict=True))


# -- 1. environment step -----------------------------------------------------------------------------------
def bench_env_step(reps: int, n: int = 1000) -> dict[str, float]:
    env = envs.make_env(100)
    env.reset(seed=0)
    fast = fastobs.FastFetch(env, 100)
    stock = envs.make_env(100)
    stock.reset(seed=0)
    u = env.unwrapped
    actions = np.random.default_rng(0).uniform(-1, 1, (n, ACT)).astype(np.float32)

    def ours() -> float:
        fast.reset(seed=1)
        t = time.perf_counter()
        for i in range(n):
            fast.step(actions[i])
            if i % 100 == 99:
                t_reset = time.perf_counter()
                fast.reset()
                t += time.perf_counter() - t_reset  # resets are not steps
        return (time.perf_counter() - t) / n

    def gym_step() -> float:
        stock.reset(seed=1)
        t = time.perf_counter()
        for i in range(n):
            stock.step(actions[i])
            if i % 100 == 99:
                t_reset = time.perf_counter()
                stock.reset()
                t += time.perf_counter() - t_reset
        return (time.perf_counter() - t) / n

    def floor() -> float:
        """mj_step alone, on exactly the states of ``ours`` (the rest of each step is done but not timed)."""
        fast.reset(seed=1)
        m, d, k = u.model, u.data, u.n_substeps
        total = 0.0
        for i in range(n):
            fast._set_action(np.clip(actions[i], fast.low, fast.high), d)
            t = time.perf_counter()
            mujoco.mj_step(m, d, nstep=k)
            total += time.perf_counter() - t
            for adr in fast.finger_qpos:
                d.qpos[adr] = 0.0
            mujoco.mj_forward(m, d)
            if i % 100 == 99:
                fast.reset()
        return total / n

    stock_s, ours_s, floor_s = [], [], []
    for _ in range(reps):
        stock_s.append(gym_step())
        ours_s.append(ours())
        floor_s.append(floor())
    o, s, f = (statistics.median(x) for x in (ours_s, stock_s, floor_s))
    ratio = statistics.median(a / b for a, b in zip(ours_s, floor_s, strict=True))
    stock_ratio = statistics.median(a / b for a, b in zip(stock_s, floor_s, strict=True))
    return {"ours_s": o, "stock_s": s, "floor_s": f, "ratio": ratio, "stock_ratio": stock_ratio}


# -- 2. SAC update vs its matmul floor -----------------------------------------------------------------------
def matmul_shapes() -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """The (a, b) operand shapes of every matrix product of one core update at batch 64.

    Actor: 13 -> 256 -> 256 -> 8 (mean and log-std); critics: both at once, (2, B, 17) -> 256 -> 256 -> 1.
    """
    inx, cin = OBS + GOAL, OBS + GOAL + ACT
    actor_fwd = [((B, inx), (inx, H)), ((B, H), (H, H)), ((B, H), (H, 2 * ACT))]
    critic_fwd = [((E, B, cin), (E, cin, H)), ((E, B, H), (E, H, H)), ((E, B, H), (E, H, 1))]
    # critic loss backward: input and weight gradients, no input gradient at the first layer
    critic_bwd_w = [
        ((E, B, 1), (E, 1, H)),
        ((E, H, B), (E, B, 1)),
        ((E, B, H), (E, H, H)),
        ((E, H, B), (E, B, H)),
        ((E, cin, B), (E, B, H)),
    ]
    # actor loss backward through the critics: input gradients only (down to the action)
    critic_bwd_x = [((E, B, 1), (E, 1, H)), ((E, B, H), (E, H, H)), ((E, B, H), (E, H, cin))]
    actor_bwd = [
        ((B, 2 * ACT), (2 * ACT, H)),
        ((H, B), (B, 2 * ACT)),
        ((B, H), (H, H)),
        ((H, B), (B, H)),
        ((inx, B), (B, H)),
    ]
    target = actor_fwd + critic_fwd  # next action and target critics, no grad
    critic_loss = critic_fwd + critic_bwd_w
    actor_loss = actor_fwd + critic_fwd + critic_bwd_x + actor_bwd
    return target + critic_loss + actor_loss


def matmul_floor(n: int = 200) -> float:
    """Seconds per update of the update's matmuls alone (preallocated operands and outputs)."""
    ops = []
    for sa, sb in matmul_shapes():
        a, b = torch.randn(sa), torch.randn(sb)
        out = torch.empty((*sa[:-1], sb[-1]))
        ops.append((torch.bmm if len(sa) == 3 else torch.mm, a, b, out))
    for f, a, b, out in ops:  # warm-up
        f(a, b, out=out)
    t = time.perf_counter()
    for _ in range(n):
        for f, a, b, out in ops:
            f(a, b, out=out)
    return (time.perf_counter() - t) / n


def make_agent() -> SAC:
    torch.manual_seed(0)
    return SAC(SACConfig(obs_dim=OBS, goal_dim=GOAL, act_dim=ACT), [-1.0] * ACT, [1.0] * ACT)


def random_batch(seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    x, nx = torch.randn(B, OBS + GOAL, generator=g), torch.randn(B, OBS + GOAL, generator=g)
    a = torch.rand(B, ACT, generator=g) * 2 - 1
    r = -(torch.rand(B, generator=g) > 0.5).float()
    return x, a, r, nx


def time_update(agent: SAC, batch: tuple[torch.Tensor, ...], n: int = 200) -> float:
    for _ in range(5):
        agent.update(*batch)
    t = time.perf_counter()
    for _ in range(n):
        agent.update(*batch)
    return (time.perf_counter() - t) / n


def time_train_step(reps_updates: int = 100) -> float:
    """Seconds per update of ``Trainer.train_episode`` (buffer sampling, tensors, update) on a filled buffer."""
    trainer = Trainer(load_config("core", 1, {"eval_episodes": 1, "updates_per_episode": reps_updates}))
    for _ in range(3):
        trainer.collect_episode()
    trainer.train_episode()  # warm-up
    t = time.perf_counter()
    trainer.train_episode()
    return (time.perf_counter() - t) / reps_updates


def bench_update(reps: int) -> dict[str, float]:
    agent, batch = make_agent(), random_batch()
    ours, floor, ratio = median_ratio(lambda: time_update(agent, batch), matmul_floor, reps)
    step = statistics.median(time_train_step() for _ in range(max(1, reps // 2)))
    return {"ours_s": ours, "floor_s": floor, "ratio": ratio, "updates_per_s": 1.0 / ours, "train_step_s": step}


def lockstep_agents(n_seeds: int):
    """``n_seeds`` agents built as the Trainer builds them, in one :class:`agents.ensemble.LockstepSAC`."""
    from agents.ensemble import LockstepSAC

    agents, gens = [], []
    for seed in range(n_seeds):
        torch.manual_seed(seed)
        agents.append(SAC(SACConfig(obs_dim=OBS, goal_dim=GOAL, act_dim=ACT), [-1.0] * ACT, [1.0] * ACT))
        g = torch.Generator()
        g.set_state(torch.get_rng_state())
        gens.append(g)
    return LockstepSAC(agents, gens)


def lockstep_batch(n_seeds: int) -> tuple[torch.Tensor, ...]:
    """A random batch per seed: ``x (S, B, in)``, ``action (S, B, A)``, ``reward (S, B)``, ``next_x (S, B, in)``."""
    g = torch.Generator().manual_seed(0)
    S = n_seeds
    return (
        torch.randn(S, B, OBS + GOAL, generator=g),
        torch.rand(S, B, ACT, generator=g) * 2 - 1,
        -(torch.rand(S, B, generator=g) > 0.5).float(),
        torch.randn(S, B, OBS + GOAL, generator=g),
    )


def bench_lockstep(reps: int, n_seeds: int = 5, n: int = 100) -> dict[str, float]:
    """Per-seed time of one update of ``n_seeds`` seeds in lockstep (what a group of the study computes)."""
    lock, batch = lockstep_agents(n_seeds), lockstep_batch(n_seeds)
    S = n_seeds
    for _ in range(5):
        lock.update(*batch)

    def per_seed() -> float:
        t = time.perf_counter()
        for _ in range(n):
            lock.update(*batch)
        return (time.perf_counter() - t) / n / S

    ours, floor, ratio = median_ratio(per_seed, matmul_floor, reps)
    return {"per_seed_s": ours, "floor_s": floor, "ratio": ratio, "n_seeds": S}


GROUP_SIZES = (5, 10, 25)
"""The lockstep group sizes of the group-size rows."""


def bench_group_sizes(reps: int, sizes: tuple[int, ...] = GROUP_SIZES, n: int = 40) -> dict[str, object]:
    """Per-seed time of one lockstep update in groups of each of ``sizes`` seeds, and the matmul floor, all
    interleaved in every repetition (so that the load hits every size alike); medians over ``reps``."""
    locks = {S: (lockstep_agents(S), lockstep_batch(S)) for S in sizes}
    for lock, batch in locks.values():
        for _ in range(3):
            lock.update(*batch)

    def per_seed(S: int) -> float:
        lock, batch = locks[S]
        t = time.perf_counter()
        for _ in range(n):
            lock.update(*batch)
        return (time.perf_counter() - t) / n / S

    times: dict[int, list[float]] = {S: [] for S in sizes}
    floors: list[float] = []
    for _ in range(reps):
        for S in sizes:
            times[S].append(per_seed(S))
        floors.append(matmul_floor())
    rows = {
        str(S): {
            "per_seed_s": statistics.median(ts),
            "ratio": statistics.median(t / f for t, f in zip(ts, floors, strict=True)),
        }
        for S, ts in times.items()
    }
    return {"sizes": rows, "floor_s": statistics.median(floors)}


def trained_trainers(seeds: list[int], episodes: int, flush: bool = True) -> list[Trainer]:
    """Core runs of ``seeds`` trained ``episodes`` episodes each (alone: the same state a group reaches), with
    subnormal floats flushed as the study trains, or (``flush=False``) as training did before it flushed them."""
    out = []
    try:
        for seed in seeds:
            cfg = load_config("core", seed, {"episodes": episodes, "eval_interval": episodes, "eval_episodes": 5})
            trainer = Trainer(cfg)  # sets the study's arithmetic (agents.configure_cpu)
            torch.set_flush_denormal(flush)
            for _ in range(episodes):
                trainer.step_episode()
            out.append(trainer)
    finally:
        torch.set_flush_denormal(True)
    return out


def count_subnormal(agent: SAC) -> tuple[int, int]:
    """Subnormal floats among the agent's weights and Adam moments, and the number of those floats."""
    tiny = torch.finfo(torch.float32).tiny
    tensors = list(agent.actor_params + agent.critic_params)
    tensors += [st[k] for opt in (agent.actor_optimizer, agent.critic_optimizer) for st in opt.state.values()
                for k in ("exp_avg", "exp_avg_sq")]  # fmt: skip
    return sum(int(((t != 0) & (t.abs() < tiny)).sum()) for t in tensors), sum(t.numel() for t in tensors)


def bench_trained_update(reps: int, n_seeds: int = 5, episodes: int = 20, n: int = 100) -> dict[str, float]:
    """The update at a real training state: per seed in lockstep and alone, as the study trains (subnormal
    floats flushed), and alone trained and updated without flushing them.

    A fresh agent (the rows above) holds no subnormal floats; a run trained without flushing them soon does
    (Adam's second moments of weights whose gradients vanish, dead ReLU units), and x86 arithmetic on subnormals
    is many times slower. Here ``n_seeds`` core seeds train ``episodes`` episodes, and ``n`` updates on their own
    replay batches are timed from that state: the ``n_seeds`` in one :class:`agents.ensemble.LockstepSAC` (what a
    group of the study computes, per seed), the first seed alone, and seed 3 trained unflushed, each interleaved
    with the matmul floor.
    """
    import copy

    from agents.ensemble import LockstepSAC

    seeds = list(design.FULL.seeds[:n_seeds])
    trainers = trained_trainers(seeds, episodes)
    batches = [t.batch_tensors(t.buffer.sample(B))[:4] for t in trainers]
    lock = LockstepSAC([t.agent for t in trainers], [torch.Generator().manual_seed(s) for s in seeds])
    stacked = tuple(torch.stack(parts) for parts in zip(*batches, strict=True))

    def lockstep_per_seed() -> float:
        t = time.perf_counter()
        for _ in range(n):
            lock.update(*stacked)
        return (time.perf_counter() - t) / n / len(seeds)

    def alone(agent: SAC, batch: tuple[torch.Tensor, ...], flush: bool) -> Callable[[], float]:
        state = copy.deepcopy(agent.state_dict())

        def run() -> float:
            agent.load_state_dict(copy.deepcopy(state))
            torch.set_flush_denormal(flush)
            try:
                t = time.perf_counter()
                for _ in range(n):
                    agent.update(*batch)
                return (time.perf_counter() - t) / n
            finally:
                torch.set_flush_denormal(True)

        return run

    unflushed = trained_trainers([3], episodes, flush=False)[0]
    subnormal, floats = count_subnormal(unflushed.agent)
    lock_s, floor, lock_ratio = median_ratio(lockstep_per_seed, matmul_floor, reps)
    alone_s, _, alone_ratio = median_ratio(alone(trainers[0].agent, batches[0], True), matmul_floor, reps)
    batch = unflushed.batch_tensors(unflushed.buffer.sample(B))[:4]
    unflushed_s, _, unflushed_ratio = median_ratio(alone(unflushed.agent, batch, False), matmul_floor, reps)
    return {"lockstep_per_seed_s": lock_s, "lockstep_ratio": lock_ratio, "alone_s": alone_s,
            "alone_ratio": alone_ratio, "unflushed_s": unflushed_s, "unflushed_ratio": unflushed_ratio,
            "floor_s": floor, "n_seeds": len(seeds), "episodes": episodes, "subnormal": subnormal,
            "subnormal_flushed_run": count_subnormal(trainers[0].agent)[0], "floats": floats}  # fmt: skip


# -- 3. evaluation --------------------------------------------------------------------------------------------
def bench_eval(reps: int, n_episodes: int = 100, steps: int = 100) -> dict[str, float]:
    agent = make_agent()
    seeds = envs.test_seeds(42, n_episodes)
    batched = envs.EvalEnvs(seeds, steps)
    plain_envs = [envs.make_env(steps)]  # one env, reset to each test seed in turn

    def policy(x: np.ndarray) -> np.ndarray:
        return agent.act(torch.from_numpy(x), deterministic=True).numpy()

    res = {}

    def ours() -> float:
        t = time.perf_counter()
        res["ours"] = batched.run(policy)
        return time.perf_counter() - t

    def plain() -> float:
        env = plain_envs[0]
        t = time.perf_counter()
        succ = np.zeros(n_episodes, bool)
        for i, s in enumerate(seeds):
            o, _ = env.reset(seed=s)
            for _ in range(steps):
                x = np.concatenate([o["observation"], o["desired_goal"]]).astype(np.float32)[None]
                o, _, _, _, info = env.step(policy(x)[0])
            succ[i] = bool(info["is_success"])
        res["plain"] = succ
        return time.perf_counter() - t

    o, p, ratio = median_ratio(ours, plain, reps)
    same = bool(np.array_equal(res["ours"].successes, res["plain"]))
    return {"ours_s": o, "plain_s": p, "ratio": ratio, "same_successes": same}


# -- 4. one scaled protocol run vs Stable-Baselines3 -------------------------------------------------------------
def run_ours(episodes: int, seed: int, interval: int = 20) -> dict[str, float]:
    cfg = load_config("core", seed, {"episodes": episodes, "eval_interval": interval})
    t = time.perf_counter()
    res = train_run(cfg, None, progress=False)
    wall = time.perf_counter() - t
    n_evals = len(res.evals)
    eval_s = res.timings["eval_s"]
    per_episode = (wall - eval_s) / episodes
    return {
        "wall_s": wall,
        "success": res.evals[-1]["success_rate"],
        "extrapolated_s": per_episode * PROTOCOL_EPISODES + eval_s / n_evals * (PROTOCOL_EPISODES // interval + 1),
        "n_evals": n_evals,
        "eval_s_each": eval_s / n_evals,
        "update_s": res.timings["update_s"],
        "collect_s": res.timings["collect_s"],
    }


def run_sb3(episodes: int, seed: int, interval: int = 20) -> dict[str, float]:
    """The study's Stable-Baselines3 run (``sb3_core``: :mod:`study.sb3`, SB3's SAC and HER buffer configured as
    the protocol, evaluated on the same 100 fixed test goals), scaled to ``episodes``."""
    from study import sb3

    cfg = load_config("sb3_core", seed, {"episodes": episodes, "eval_interval": interval})
    sb3.require_sb3()
    t = time.perf_counter()
    res = sb3.train_run(cfg, None, progress=False)
    wall = time.perf_counter() - t
    n_evals = len(res.evals)
    eval_s = res.timings["eval_s"]
    return {
        "wall_s": wall,
        "success": res.evals[-1]["success_rate"],
        "extrapolated_s": (wall - eval_s) / episodes * PROTOCOL_EPISODES
        + eval_s / n_evals * (PROTOCOL_EPISODES // interval + 1),
        "eval_s_each": eval_s / n_evals,
        "n_evals": n_evals,
    }


def group_seeds(n_seeds: int) -> list[int]:
    """``n_seeds`` distinct seeds for a benchmark group of core: core's seeds in the design (its five, then its extra
    seeds), then the smallest integers not among them (the design has fewer than a group of the study's size)."""
    seeds = list(design.FULL.seeds_of("core"))
    k = 0
    while len(seeds) < n_seeds:
        k += 1
        if k not in seeds:
            seeds.append(k)
    return seeds[:n_seeds]


def run_group(episodes: int, n_seeds: int, interval: int = 20) -> dict[str, float]:
    """The same scaled protocol for ``n_seeds`` seeds of core trained as one group (:func:`study.group.train_group`)."""
    from study.group import train_group

    seeds = group_seeds(n_seeds)
    cfgs = [load_config("core", s, {"episodes": episodes, "eval_interval": interval}) for s in seeds]
    t = time.perf_counter()
    results = train_group(cfgs, progress=False)
    wall = time.perf_counter() - t
    n_evals = len(results[0].evals)
    eval_s = sum(r.timings["eval_s"] for r in results)  # the members evaluate one after another
    extrapolated = (wall - eval_s) / episodes * PROTOCOL_EPISODES + eval_s / n_evals * (
        PROTOCOL_EPISODES // interval + 1
    )
    last = [r.evals[-1]["success_rate"] for r in results]
    return {
        "n_seeds": len(results),
        "episodes": episodes,
        "wall_s": wall,
        "per_seed_s": wall / len(results),
        "extrapolated_per_seed_s": extrapolated / len(results),
        "success_mean": float(np.mean(last)),
        "success": last,
        "update_s": sum(r.timings["update_s"] for r in results),
        "eval_s": eval_s,
    }


# -- 5. peak memory ----------------------------------------------------------------------------------------------
def peak_rss_kib() -> int:
    """This process's peak resident set in KiB.

    Linux's ``VmHWM`` belongs to the process's own memory map. ``ru_maxrss`` is not enough for a subprocess:
    Linux carries the parent's resident size at the fork across the exec into it, so a child of a large
    benchmark process would report at least that.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def memory_child(variant: str, episodes: int) -> None:
    """In a fresh process: a short run of ``variant``, then every buffer page touched (a full buffer).

    ``<variant>:stock`` evaluates on 100 separate envs (fast path off), the layout before BatchFetch.
    """
    configure_cpu(1)  # as every study job: one thread, subnormals flushed
    variant, _, stock = variant.partition(":")
    fastobs.ENABLED = not stock
    trainer = Trainer(load_config(variant, 1, {"episodes": episodes, "eval_interval": episodes}))
    trainer.timed_evaluate()
    for _ in range(episodes):
        trainer.step_episode()
    run_kib = peak_rss_kib()
    for a in vars(trainer.buffer).values():
        if isinstance(a, np.ndarray):
            a.fill(a.flat[0] if a.size else 0)  # write every page: the buffer as if full
    full_kib = peak_rss_kib()
    print(json.dumps({"run_kib": run_kib, "full_kib": full_kib, "buffer_bytes": trainer.buffer.nbytes}))


def bench_memory(variant: str, episodes: int) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, str(Path(__file__)), "--memory-child", variant, "--episodes", str(episodes)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- 7. pinned numerics -----------------------------------------------------------------------------------------
def pinning_child(reps: int, n: int) -> None:
    """In a fresh process, its environment set by :func:`bench_pinning`: the medians over ``reps`` timings of ``n``
    SAC updates (batch 64) and of ``n`` acting calls (batch 1), and the numerics in force, as one JSON line."""
    configure_cpu(1)  # as every study job: one thread, subnormals flushed
    agent, batch = make_agent(), random_batch()
    x = batch[0][:1]

    def act() -> float:
        t = time.perf_counter()
        for _ in range(n):
            agent.act(x)
        return (time.perf_counter() - t) / n

    update_s = statistics.median(time_update(agent, batch, n) for _ in range(reps))
    act_s = statistics.median(act() for _ in range(reps))
    f = numerics.in_force()
    print(json.dumps({"update_s": update_s, "act_s": act_s, "pinned": f["pinned"], "mkl_cnr": f["mkl_cnr"]}))


def bench_pinning(reps: int, n: int = 200, rounds: int = 2) -> dict[str, Any]:
    """The SAC update and one acting call, pinned (:data:`study.numerics.SETTINGS`, ``STUDY_PIN_NUMERICS=1``) vs
    unpinned (``STUDY_PIN_NUMERICS=0``, none of the settings): ``rounds`` subprocesses of each side, alternately,
    each the median of ``reps`` timings; medians over the rounds, ratios pinned / unpinned."""
    base = {k: v for k, v in os.environ.items() if k not in numerics.SETTINGS}
    sides = {"unpinned": base | {numerics.FORCE_ENV: "0"}, "pinned": base | {numerics.FORCE_ENV: "1"}}
    got: dict[str, list[dict[str, Any]]] = {side: [] for side in sides}
    for _ in range(rounds):
        for side, env in sides.items():
            cmd = [sys.executable, str(Path(__file__)), "--pin-child", str(reps), "--episodes", str(n)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            got[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
    r: dict[str, Any] = {"rounds": rounds, "reps": reps, "n": n}
    for side, rows in got.items():
        r[f"{side}_update_s"] = statistics.median(row["update_s"] for row in rows)
        r[f"{side}_act_s"] = statistics.median(row["act_s"] for row in rows)
        r[f"{side}_in_force"] = {"pinned": rows[0]["pinned"], "mkl_cnr": rows[0]["mkl_cnr"]}
    r["update_ratio"] = r["pinned_update_s"] / r["unpinned_update_s"]
    r["act_ratio"] = r["pinned_act_s"] / r["unpinned_act_s"]
    return r


# -- the table ---------------------------------------------------------------------------------------------------
def machine() -> str:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    return (
        f"{os.cpu_count()} cores ({model}), no GPU used, torch {torch.__version__} (1 thread), "
        f"Python {platform.python_version()}; load average at the end {load}"
    )


def write_floor(path: Path, reps: int) -> None:
    """The two floors of the study (env step, update) as JSON, for the report's compute section."""
    configure_cpu(1)  # as every study job: one thread, subnormals flushed
    load_before = os.getloadavg()[0]
    env, upd = bench_env_step(reps), bench_update(reps)
    floor = {
        "env_step_floor_s": env["floor_s"],
        "update_floor_s": upd["floor_s"],
        "env_step_ours_s": env["ours_s"],
        "update_ours_s": upd["ours_s"],
        "cores": os.cpu_count(),
        "machine": machine(),
        "load_average_before": load_before,
        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "reps": reps,
    }
    path.write_text(json.dumps(floor, indent=2) + "\n")
    print(json.dumps(floor, indent=2))


def ms(s: float) -> str:
    return f"{s * 1e3:.3f} ms" if s < 1.0 else f"{s:.1f} s"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=5, help="repetitions of each micro-benchmark (median)")
    p.add_argument("--eval-reps", type=int, default=3, help="repetitions of the evaluation benchmark")
    p.add_argument("--episodes", type=int, default=40, help="episodes of the scaled protocol runs (ours, SB3)")
    p.add_argument("--group-episodes", type=int, default=25, help="episodes of the scaled group run")
    p.add_argument("--eval-interval", type=int, default=20, help="evaluation cadence of the protocol runs")
    p.add_argument("--seed", type=int, default=42)
    p.add_argument(
        "--group-seeds", type=int, default=GROUP_SIZE, help=f"seeds of the lockstep group (the study's: {GROUP_SIZE})"
    )
    p.add_argument("--skip", default="", help=f"comma-separated rows to skip: {','.join(ROWS)}")
    p.add_argument("--only", default="", help="comma-separated rows to measure, the others skipped (a quick run)")
    p.add_argument("--json", type=Path, help="also write the measurements here")
    p.add_argument("--out", type=Path, help="keep the table (table.md) and the measurements (bench.json) in DIR")
    p.add_argument("--memory-child", help=argparse.SUPPRESS)
    p.add_argument("--pin-child", type=int, help=argparse.SUPPRESS)
    p.add_argument("--table-from", type=Path, help="print the table of a --json file instead of measuring")
    p.add_argument(
        "--floor",
        type=Path,
        metavar="JSON",
        help="measure only the physics and matmul floors into JSON (the report reads results/bench_floor.json)",
    )
    args = p.parse_args(argv)
    if args.floor:
        write_floor(args.floor, args.reps)
        return
    if args.memory_child:
        memory_child(args.memory_child, args.episodes)
        return
    if args.pin_child:
        pinning_child(args.pin_child, args.episodes)
        return
    if args.table_from:
        r = json.loads(args.table_from.read_text())
        args.episodes = r.get("args", {}).get("episodes", args.episodes)
        print(table(r, args))
        return
    configure_cpu(1)  # as every study job: one thread, subnormals flushed
    skip = set(filter(None, args.skip.split(",")))
    only = set(filter(None, args.only.split(",")))
    unknown = sorted((skip | only) - set(ROWS))
    if unknown:
        p.error(f"unknown row(s) {', '.join(unknown)}: the rows are {', '.join(ROWS)}")
    if only:
        skip |= set(ROWS) - only
    r: dict[str, dict] = {"args": {"episodes": args.episodes, "reps": args.reps, "seed": args.seed}}
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731

    def save() -> None:  # after every row, so that a long run that fails keeps what it measured
        if args.json:
            args.json.write_text(json.dumps(r, indent=2, default=str))

    if "env" not in skip:
        log("env step ...")
        r["env"] = bench_env_step(args.reps)
        save()
    if "update" not in skip:
        log("update ...")
        r["update"] = bench_update(args.reps)
        save()
        r["lockstep"] = bench_lockstep(args.reps, args.group_seeds)
        save()
    if "group_sizes" not in skip:
        log(f"update in lockstep groups of {', '.join(map(str, GROUP_SIZES))} seeds ...")
        r["group_sizes"] = bench_group_sizes(args.reps)
        save()
    if "trained_update" not in skip:
        log("update at a trained state ...")
        r["trained_update"] = bench_trained_update(args.reps)
        save()
    if "eval" not in skip:
        log("evaluation ...")
        r["eval"] = bench_eval(args.eval_reps)
        save()
    if "protocol" not in skip:
        log(f"protocol run, {args.episodes} episodes: ours ...")
        r["ours"] = run_ours(args.episodes, args.seed, args.eval_interval)
        save()
        log("protocol run: Stable-Baselines3 ...")
        try:
            r["sb3"] = run_sb3(args.episodes, args.seed, args.eval_interval)
            save()
        except ImportError as e:  # study.sb3.SB3MissingError names the install command
            log(str(e))
    if "group_run" not in skip:
        log(f"protocol run, {args.group_episodes} episodes: a group of {args.group_seeds} seeds in lockstep ...")
        r["group_run"] = run_group(args.group_episodes, args.group_seeds, args.eval_interval)
        save()
    if "memory" not in skip:
        log("memory ...")
        r["mem_core"] = bench_memory("core", 5)
        r["mem_large"] = bench_memory("large_buffer", 5)
        r["mem_stock"] = bench_memory("core:stock", 5)
        save()
    if "pinning" not in skip:
        log("pinned numerics vs unpinned ...")
        r["pinning"] = bench_pinning(args.reps)
        save()
    r["machine"] = machine()
    save()
    text = table(r, args)
    print(text)
    if args.out:
        write_output(args.out, r, text, argv if argv is not None else sys.argv[1:])


def write_output(out: Path, r: dict[str, dict], text: str, argv: list[str]) -> None:
    """``out/bench.json`` (every measurement) and ``out/table.md`` (the table, with the date and the command)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(r, indent=2, default=str) + "\n")
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    cmd = " ".join(["bench/bench.py", *argv])
    (out / "table.md").write_text(f"# The benchmark table, {stamp}\n\n`{cmd}`\n\n{text}\n")


def table(r: dict[str, dict], args: argparse.Namespace) -> str:
    rows = [("what", "ours", "reference", "ratio", "target")]
    add = rows.append
    if "env" in r:
        e = r["env"]
        add(("env step (FastFetch) vs mj_step x20", ms(e["ours_s"]), ms(e["floor_s"]), f"{e['ratio']:.2f}x", "<= 1.3x"))
        add(("  stock gym env.step vs mj_step x20", ms(e["stock_s"]), ms(e["floor_s"]), f"{e['stock_ratio']:.2f}x", ""))
    if "update" in r:
        u = r["update"]
        what = f"SAC update, batch 64 ({u['updates_per_s']:.0f} updates/s) vs its 28 matmuls"
        add((what, ms(u["ours_s"]), ms(u["floor_s"]), f"{u['ratio']:.2f}x", "<= 2x"))
        ratio = f"{u['train_step_s'] / u['floor_s']:.2f}x"
        add(("  training step incl. replay sampling", ms(u["train_step_s"]), ms(u["floor_s"]), ratio, ""))
    if "lockstep" in r:
        en = r["lockstep"]
        what = f"  in lockstep, {en['n_seeds']} seeds (as the study trains), per seed"
        add((what, ms(en["per_seed_s"]), ms(en["floor_s"]), f"{en['ratio']:.2f}x", "<= 2x"))
    if "group_sizes" in r:
        gs = r["group_sizes"]
        for k, (size, row) in enumerate(gs["sizes"].items()):
            what = f"{'  ' if k else ''}SAC update in lockstep, group of {size} seeds (side by side), per seed"
            add((what, ms(row["per_seed_s"]), ms(gs["floor_s"]), f"{row['ratio']:.2f}x", "<= 2x" if k else ""))
    if "trained_update" in r:
        tu = r["trained_update"]
        what = f"at a trained state (core, {tu['episodes']} episodes): in lockstep, {tu['n_seeds']} seeds, per seed"
        add((what, ms(tu["lockstep_per_seed_s"]), ms(tu["floor_s"]), f"{tu['lockstep_ratio']:.2f}x", "<= 2x"))
        add(("  alone", ms(tu["alone_s"]), ms(tu["floor_s"]), f"{tu['alone_ratio']:.2f}x", ""))
        what = f"  alone, trained and updated without flushing subnormals ({tu['subnormal']:,} of them)"
        add((what, ms(tu["unflushed_s"]), ms(tu["floor_s"]), f"{tu['unflushed_ratio']:.2f}x", ""))
    if "eval" in r:
        v = r["eval"]
        same = "same successes" if v["same_successes"] else "successes differ"
        what = f"evaluation 100 x 100 steps vs plain loop ({same})"
        add((what, ms(v["ours_s"]), ms(v["plain_s"]), f"{v['ratio']:.2f}x", ""))
        if "env" in r:
            fl = 100 * 100 * r["env"]["floor_s"]
            add(("  evaluation vs its physics floor", ms(v["ours_s"]), ms(fl), f"{v['ours_s'] / fl:.2f}x", ""))
    if "ours" in r and "sb3" in r:
        o, s = r["ours"], r["sb3"]
        n = args.episodes
        add(
            (
                f"protocol run, {n} episodes vs SB3 SAC+HER",
                ms(o["wall_s"]),
                ms(s["wall_s"]),
                f"{o['wall_s'] / s['wall_s']:.2f}x",
                "<= 0.4x",
            )
        )
        ratio = f"{o['extrapolated_s'] / s['extrapolated_s']:.2f}x"
        add(
            (
                f"  extrapolated to {PROTOCOL_EPISODES} episodes",
                ms(o["extrapolated_s"]),
                ms(s["extrapolated_s"]),
                ratio,
                "",
            )
        )
        add(
            (
                f"  success at the last evaluation (episode {n})",
                f"{o['success']:.2f}",
                f"{s['success']:.2f}",
                "",
                ">= SB3",
            )
        )
        ratio = f"{o['eval_s_each'] / s['eval_s_each']:.2f}x"
        add(("  one evaluation (100 episodes)", ms(o["eval_s_each"]), ms(s["eval_s_each"]), ratio, ""))
    if "group_run" in r and "sb3" in r:
        en, s = r["group_run"], r["sb3"]
        episodes = en.get("episodes", args.episodes)
        what = f"  a group of {en['n_seeds']} seeds in one process, {episodes} episodes: per seed, extrapolated"
        ratio = f"{en['extrapolated_per_seed_s'] / s['extrapolated_s']:.2f}x"
        add((what, ms(en["extrapolated_per_seed_s"]), ms(s["extrapolated_s"]), ratio, "<= 0.4x"))
        add(
            (
                "    mean success of its seeds at the last evaluation",
                f"{en['success_mean']:.2f}",
                f"{s['success']:.2f}",
                "",
                "",
            )
        )
    if "ours" in r and "sb3" not in r:
        add((f"protocol run, {args.episodes} episodes (SB3 not installed)", ms(r["ours"]["wall_s"]), "", "", ""))
    stock = r.get("mem_stock")
    for key, name in (("mem_core", "core"), ("mem_large", "large_buffer")):
        if key in r:
            m = r[key]
            what = f"peak RSS, {name} run, buffer full ({m['buffer_bytes'] / 2**20:.0f} MiB)"
            ref = f"{stock['full_kib'] / 2**20:.2f} GiB (core, 100 eval envs)" if stock else ""
            ratio = f"{m['full_kib'] / stock['full_kib']:.2f}x" if stock else ""
            add((what, f"{m['full_kib'] / 2**20:.2f} GiB", ref, ratio, "< 1 GiB" if name == "large_buffer" else ""))
    if "env" in r and "update" in r and "ours" in r:
        runs = design.FULL.runs()
        cfgs = {v: load_config(v, args.seed) for v in dict.fromkeys(v for v, _ in runs)}
        sb3_runs = sum(cfgs[v].implementation == "sb3" for v, _ in runs)
        floor = sum(run_floor_s(cfgs[v], r["env"]["floor_s"], r["update"]["floor_s"]) for v, _ in runs) / N_CORES
        sb3_s = r["sb3"]["extrapolated_s"] if "sb3" in r else r["ours"]["extrapolated_s"]
        study = ((len(runs) - sb3_runs) * r["ours"]["extrapolated_s"] + sb3_runs * sb3_s) / N_CORES
        what = f"study: {len(runs)} runs on {N_CORES} jobs, alone (extrapolated) vs floor"
        add((what, ms(study), ms(floor), f"{study / floor:.2f}x", ""))
        if "group_run" in r:
            per_seed = r["group_run"]["extrapolated_per_seed_s"]
            study_e = ((len(runs) - sb3_runs) * per_seed + sb3_runs * sb3_s) / N_CORES
            what = (
                f"  in groups of {r['group_run']['n_seeds']} runs, {sb3_runs} SB3 runs alone (as `make study` trains)"
            )
            add((what, ms(study_e), ms(floor), f"{study_e / floor:.2f}x", "<= 1.3x"))
    if "pinning" in r:
        pn = r["pinning"]
        cnr = f"MKL CNR {pn['pinned_in_force']['mkl_cnr']} vs {pn['unpinned_in_force']['mkl_cnr']}"
        what = f"SAC update, pinned CPU numerics vs unpinned ({cnr}; the cost of pinning)"
        add((what, ms(pn["pinned_update_s"]), ms(pn["unpinned_update_s"]), f"{pn['update_ratio']:.2f}x", ""))
        what = "  one acting call (batch 1), pinned vs unpinned"
        add((what, ms(pn["pinned_act_s"]), ms(pn["unpinned_act_s"]), f"{pn['act_ratio']:.2f}x", ""))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |" for row in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return f"Machine: {r.get('machine') or machine()}\n\n" + "\n".join(lines)


if __name__ == "__main__":
    main()
