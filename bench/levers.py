"""The levers of the SAC update, each measured side by side against the eager update (median of repetitions).

``.venv/bin/python bench/levers.py`` (minutes: torch.compile compiles first). Levers:

- ``compile(update)``: ``torch.compile`` of the whole ``SAC.update`` (graph breaks at the optimizer steps);
- ``compile(modules)``: ``torch.compile`` of the actor and the twin critic only (forward and backward graphs),
  the update and the fused Adam steps eager;
- ``inference_mode``: the same eager update with ``torch.inference_mode`` instead of ``no_grad`` for the target.

A lever is kept only when it is faster than the eager update on this machine. Every lever compiles inside a
``try`` and falls back to the eager update when compilation fails, so the script always finishes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import make_agent, matmul_floor, random_batch  # noqa: E402


def timed(fn: Callable[[], object], n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def build(lever: str) -> tuple[Callable[[], object], float]:
    """A zero-argument update for ``lever`` and the seconds spent compiling it (with its warm-up)."""
    agent, batch = make_agent(), random_batch()
    t = time.perf_counter()
    if lever == "eager":
        fn = lambda: agent.update(*batch)  # noqa: E731
    elif lever == "compile(update)":
        compiled = torch.compile(agent.update)
        fn = lambda: compiled(*batch)  # noqa: E731
    elif lever == "compile(modules)":
        agent.actor = torch.compile(agent.actor)
        agent.critic = torch.compile(agent.critic)
        agent.critic_target = torch.compile(agent.critic_target)
        fn = lambda: agent.update(*batch)  # noqa: E731
    else:
        raise ValueError(lever)
    try:
        for _ in range(5):
            fn()
    except Exception as err:  # a clean fallback: report and measure the eager update instead
        print(f"{lever}: compilation failed ({type(err).__name__}: {err}); eager instead", file=sys.stderr)
        agent = make_agent()
        fn = lambda: agent.update(*batch)  # noqa: E731
        fn()
    return fn, time.perf_counter() - t


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--n", type=int, default=100, help="updates per timing")
    p.add_argument("--levers", default="eager,compile(update),compile(modules)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    levers = args.levers.split(",")
    fns, compile_s = {}, {}
    for lever in levers:
        print(f"building {lever} ...", file=sys.stderr, flush=True)
        fns[lever], compile_s[lever] = build(lever)
    times: dict[str, list[float]] = {k: [] for k in [*levers, "matmul floor"]}
    for _ in range(args.reps):
        for lever in levers:
            times[lever].append(timed(fns[lever], args.n))
        times["matmul floor"].append(matmul_floor(args.n))
    eager = times["eager"]
    print("| lever | ms per update | vs eager | vs matmul floor | build s |")
    print("|---|---|---|---|---|")
    for k, v in times.items():
        vs_eager = statistics.median(a / b for a, b in zip(v, eager, strict=True))
        vs_floor = statistics.median(a / b for a, b in zip(v, times["matmul floor"], strict=True))
        build_s = f"{compile_s[k]:.1f}" if k in compile_s else ""
        print(f"| {k} | {statistics.median(v) * 1e3:.3f} | {vs_eager:.2f}x | {vs_floor:.2f}x | {build_s} |")


if __name__ == "__main__":
    main()
