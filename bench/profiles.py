"""Where the time goes: the profiles behind the benchmark's missed targets, as tables.

``make profile`` or ``.venv/bin/python bench/profiles.py`` (about a minute; never part of ``make test``). torch
runs with one thread, as every study job does. Three profiles:

1. the SAC update of ``--seeds`` seeds in lockstep (:class:`agents.ensemble.LockstepSAC`, as the study trains),
   by ``torch.profiler``: self CPU time per operator family, per seed and per update, next to the matmul floor
   of :func:`bench.matmul_floor` (the update's 28 matrix products alone, operands preallocated and hot);
2. one evaluation (100 test episodes x 100 steps, :class:`study.envs.EvalEnvs`) with a trained policy (the
   committed ``results/runs/core/seed-<seed>`` actor when it is there, else a fresh one), by ``cProfile``: the
   seconds inside ``mj_step``, inside the positions recomputed after the gripper is blocked
   (``mj_kinematics`` and ``mj_comPos``), in the policy, and the rest;
3. the training env step (:class:`study.fastobs.FastFetch`, random actions), split the same way.

The profilers add their own overhead to the Python side (the "rest" rows); the totals without a profiler are
printed next to them.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import ROOT, B, lockstep_agents, lockstep_batch, make_agent, matmul_floor  # noqa: E402
from study import envs  # noqa: E402
from study.fastobs import FastFetch  # noqa: E402

FAMILIES = {
    "matrix products (bmm, baddbmm)": ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm"),
    "fused Adam steps": ("aten::_fused_adam_",),
    "ReLU forward and backward": ("aten::clamp_min", "aten::threshold_backward", "aten::relu"),
    "copies (a bias into each baddbmm's output, stacking)": ("aten::copy_", "aten::_to_copy", "aten::cat"),
    "Polyak update (lerp)": ("aten::lerp_",),
}


def table(rows: list[tuple[str, ...]], header: tuple[str, ...]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def profile_update(n_seeds: int, n: int = 50) -> str:
    """Operator families of ``n`` lockstep updates of ``n_seeds`` seeds, per seed and update."""
    lock, batch = lockstep_agents(n_seeds), lockstep_batch(n_seeds)
    S = n_seeds
    for _ in range(10):
        lock.update(*batch)
    t = time.perf_counter()
    for _ in range(n):
        lock.update(*batch)
    wall = (time.perf_counter() - t) / n / S
    floor = matmul_floor()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            lock.update(*batch)
    self_us: dict[str, float] = {}
    for e in prof.key_averages():
        self_us[e.key] = self_us.get(e.key, 0.0) + e.self_cpu_time_total
    total = sum(self_us.values())
    per = lambda us: us / 1e3 / n / S  # noqa: E731  (microseconds over the profile -> ms per seed and update)
    rows, seen = [], 0.0
    for name, ops in FAMILIES.items():
        us = sum(self_us.get(op, 0.0) for op in ops)
        seen += us
        rows.append((name, f"{per(us):.3f} ms", f"{100 * us / total:.0f}%", f"{per(us) / (floor * 1e3):.2f}x"))
    rest = total - seen
    rows.append(("everything else (about 700 small operators, autograd)", f"{per(rest):.3f} ms",
                 f"{100 * rest / total:.0f}%", f"{per(rest) / (floor * 1e3):.2f}x"))  # fmt: skip
    rows.append(("total under the profiler", f"{per(total):.3f} ms", "100%", f"{per(total) / (floor * 1e3):.2f}x"))
    rows.append(("total without the profiler", f"{wall * 1e3:.3f} ms", "", f"{wall / floor:.2f}x"))
    rows.append(("the matmul floor (28 products alone, hot operands)", f"{floor * 1e3:.3f} ms", "", "1.00x"))
    head = f"SAC update, {S} seeds in lockstep, batch {B}: self CPU time per seed and update ({n} updates)"
    return head + "\n\n" + table(rows, ("operators", "per seed", "share", "x floor"))


def split(fn: Callable[[], float], policy_name: str | None) -> tuple[float, dict[str, float]]:
    """``fn``'s wall time without a profiler, and its cProfile seconds in mj_step, the positions, the policy.

    ``fn`` returns the seconds of its own that are not to be counted (the env resets between episodes); they
    are taken out of both totals, each as that run of ``fn`` measured them.
    """
    t = time.perf_counter()
    uncounted = fn()
    wall = time.perf_counter() - t - uncounted
    prof = cProfile.Profile()
    uncounted = prof.runcall(fn)
    st = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    total = max(v[3] for v in st.values()) - uncounted
    got = {"mj_step": 0.0, "positions": 0.0, "policy": 0.0}
    builtins = {"mj_step": "mj_step", "mj_forward": "positions", "mj_kinematics": "positions", "mj_comPos": "positions"}
    for (_, _, name), (_, _, tt, ct, _) in st.items():
        for fn, k in builtins.items():
            if name == f"<built-in method mujoco._functions.{fn}>":
                got[k] += tt
        if policy_name is not None and name == policy_name:
            got["policy"] += ct
    got["rest"] = total - sum(got.values())
    got["total"] = total
    return wall, got


def split_rows(wall: float, got: dict[str, float], unit: float) -> list[tuple[str, ...]]:
    names = {
        "mj_step": "mj_step x20 (the physics)",
        "positions": "mj_kinematics + mj_comPos after the gripper is blocked (the env's step callback)",
        "policy": "the batched policy (one call per step for all 100 episodes)",
        "rest": "the rest: action, mocap, observation, success (Python, numpy)",
    }
    rows = []
    for k, what in names.items():
        if k == "policy" and got[k] == 0.0:
            continue
        rows.append((what, f"{got[k] * unit:.3f}", f"{100 * got[k] / got['total']:.0f}%"))
    rows.append(("total under cProfile", f"{got['total'] * unit:.3f}", "100%"))
    rows.append(("total without a profiler", f"{wall * unit:.3f}", ""))
    return rows


def profile_eval(seed: int) -> str:
    """One evaluation of 100 test episodes with a trained actor, split by cProfile."""
    folder = ROOT / "results" / "runs" / "core" / f"seed-{seed}"
    if (folder / "actor.safetensors").exists():
        from study.play import load_actor

        actor, _, _ = load_actor(folder)
        source = f"the committed core seed {seed} actor"
    else:
        actor, source = make_agent().actor, "a fresh (untrained) actor"

    @torch.no_grad()
    def policy(x: np.ndarray) -> np.ndarray:
        return actor.deterministic(torch.from_numpy(x)).numpy()

    ev = envs.EvalEnvs(envs.test_seeds(seed, 100), 100)
    ev.run(policy)  # warm-up

    def evaluate() -> float:
        ev.run(policy)
        return 0.0

    wall, got = split(evaluate, "policy")
    rows = split_rows(wall, got, 1.0)
    head = f"Evaluation, 100 episodes x 100 steps, {source}: seconds (10,000 env steps)"
    return head + "\n\n" + table(rows, ("where", "seconds", "share"))


def profile_env_step(n: int = 2000) -> str:
    """``n`` training env steps (FastFetch, random actions, resets every 100 steps), split by cProfile."""
    env = envs.make_env(100)
    fast = FastFetch(env)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n, 4))

    def steps() -> float:
        """The steps; returns the seconds of the resets (not steps)."""
        resets = 0.0
        for i in range(n):
            if i % 100 == 0:
                t = time.perf_counter()
                fast.reset(seed=i)
                resets += time.perf_counter() - t
            fast.step(actions[i])
        return resets

    steps()
    wall, got = split(steps, None)
    rows = split_rows(wall, got, 1e3 / n)
    return "Training env step (FastFetch), milliseconds per step\n\n" + table(rows, ("where", "ms per step", "share"))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5, help="seeds in the lockstep update (the study's groups: 5)")
    p.add_argument("--seed", type=int, default=3, help="the committed core run whose actor is evaluated")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(profile_update(args.seeds), end="\n\n")
    print(profile_eval(args.seed), end="\n\n")
    print(profile_env_step())


if __name__ == "__main__":
    main()
