"""Shipped policies: load a run's final actor, evaluate it on the run's test goals, render rollouts.

Every finished run folder ships ``actor.safetensors`` (the final actor's weights, nothing executable).
:func:`play` rebuilds the actor from the run's resolved config, runs the deterministic policy on the run's own
fixed test goals (:func:`study.envs.test_seeds`) in the same batched evaluation the training loop uses, and so
reproduces the run's last evaluation exactly (same goals, same batch, same float32 forward pass), provided it
runs on the device the run was trained on (``run.json`` ``device``; CPU for the committed study).

With ``render_episodes > 0`` the first episodes are also rendered offscreen (``MUJOCO_GL=egl`` unless the
caller set another backend; it works without a GPU) and :func:`write_gif` / :func:`frame_strip` turn the
frames into a GIF or a strip of stills.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from study.config import ConfigError, RunConfig, config_from_dict
from study.runs import RunFolder

GIF_FPS = 12
"""Frames per second of the rollout GIFs (a 100-step episode rendered every 2nd step lasts about 4 s)."""


@dataclass
class PlayResult:
    """One evaluation of a shipped policy, and the rendered frames of its first episodes."""

    folder: Path
    """The run folder."""
    cfg: RunConfig
    """The run's resolved config (from its run.json)."""
    meta: dict[str, Any]
    """The run's run.json."""
    seeds: list[int]
    """(n,) reset seeds of the test episodes."""
    success_rate: float
    """Fraction of the n episodes successful at their final step."""
    successes: np.ndarray
    """(n,) bool per-episode success."""
    final_distances: np.ndarray
    """(n,) final distance (m) between achieved and desired goal."""
    frames: np.ndarray | None
    """(k, t, H, W, 3) uint8 rendered frames of the first k episodes, or None."""
    frame_steps: list[int]
    """(t,) steps completed at each frame: 0 (after the reset), stride, 2 stride, ..., and the final step."""

    @property
    def last_eval(self) -> dict[str, Any] | None:
        """The run's last evaluation row (episode, success_rate, ...) from evals.csv."""
        import pandas as pd

        path = RunFolder(self.folder).evals_csv
        if not path.exists():
            return None
        return pd.read_csv(path).iloc[-1].to_dict()


def shipped_seeds(results_root: Path, variant: str) -> list[int]:
    """The seeds of ``variant`` under ``results_root`` whose run folder ships a policy (a complete run.json and
    ``actor.safetensors``), ascending."""
    from study import design

    parent = design.run_dir(results_root, variant, 0).parent
    seeds = []
    for p in parent.glob("seed-*") if parent.is_dir() else []:
        run, seed = RunFolder(p), p.name.removeprefix("seed-")
        if seed.isdigit() and run.is_complete() and run.actor_file.exists():
            seeds.append(int(seed))
    return sorted(seeds)


def locate_run(results_root: Path, variant: str, seed: int) -> RunFolder:
    """The run folder of (``variant``, ``seed``) under ``results_root``, with a message that names what is missing
    (the results root, the variant's file, or that seed: then the seeds that ship a policy) and the fix."""
    from study import design

    root = Path(results_root)
    names = design.available_variants()
    if variant not in names:
        raise ConfigError(
            f"unknown variant {variant!r}{design.did_you_mean(variant, names)}; known variants: {', '.join(names)}"
        )
    if not root.is_dir():
        raise ConfigError(
            f"results root {root} does not exist: --results names a folder holding runs/<variant>/seed-<seed>/ "
            f"(default: {design.rel_path(design.FULL.results_root)}/)"
        )
    folder = RunFolder(design.run_dir(root, variant, seed))
    if folder.run_json.exists():
        return folder  # play says what is wrong with it, if anything
    seeds = shipped_seeds(root, variant)
    where = design.rel_path(folder.path.parent)
    if seeds:
        raise ConfigError(
            f"{variant} has no run with seed {seed} in {where}/; the seeds that ship a policy there: "
            f"{', '.join(map(str, seeds))} (e.g. --seed {seeds[0]})"
        )
    raise ConfigError(
        f"{variant} has no shipped run in {where}/ (no seed-<seed> folder with a finished run); train one: "
        f"python -m study train --variant {variant} --seed {seed} (or make study)"
    )


def _require_policy(folder: RunFolder) -> dict[str, Any]:
    meta = folder.read_meta()
    seed = folder.path.name.removeprefix("seed-")
    if folder.path.name.startswith("seed-") and seed.isdigit():  # a folder of a design: name the command
        variant = folder.path.parent.name
        hint = f"train it first: python -m study train --variant {variant} --seed {seed} (or make study)"
    else:
        hint = "train it first: python -m study train --variant <variant> --seed <seed> --out <folder>"
    if meta is None:
        raise ConfigError(f"{folder.path} is not a run folder (no readable run.json); {hint}")
    if meta.get("complete") is not True:
        raise ConfigError(f"{folder.path} is not a finished run (status {meta.get('status')!r}); {hint}")
    if not folder.actor_file.exists():
        raise ConfigError(f"{folder.path} has no shipped policy ({folder.actor_file.name} is missing); {hint}")
    return meta


def load_actor(folder: RunFolder | Path, device: str = "cpu"):
    """The final actor of a finished run (an :class:`agents.networks.Actor`, or for ``algorithm = "td3"`` an
    :class:`agents.td3.DeterministicActor`, in eval mode) and its config.

    The weights are read with safetensors (tensors only, no code) into an actor built from the run's resolved
    config and the env's action bounds; missing or unexpected keys are an error.
    """
    import torch
    from safetensors.torch import load_file

    from agents.networks import Actor
    from agents.td3 import DeterministicActor
    from study import envs

    folder = folder if isinstance(folder, RunFolder) else RunFolder(Path(folder))
    meta = _require_policy(folder)
    cfg = config_from_dict(meta["config"])
    env = envs.make_env(cfg.max_episode_steps)
    spaces, act = env.observation_space, env.action_space
    in_dim = spaces["observation"].shape[0] + spaces["desired_goal"].shape[0]
    if cfg.implementation == "sb3":  # SB3's actor also reads the achieved goal (study.sb3.sb3_inputs)
        in_dim += spaces["achieved_goal"].shape[0]
    kind = DeterministicActor if cfg.algorithm == "td3" else Actor
    actor = kind(in_dim, act.shape[0], tuple(cfg.hidden_sizes), act.low.tolist(), act.high.tolist())
    env.close()
    try:
        actor.load_state_dict(load_file(folder.actor_file, device=device), strict=True)
    except (RuntimeError, OSError) as e:
        raise ConfigError(
            f"{folder.actor_file} does not hold this run's actor ({e}); retrain the run (delete its folder and "
            "run make study)"
        ) from e
    actor.to(torch.device(device)).eval()
    return actor, cfg, meta


def play(
    folder: RunFolder | Path,
    episodes: int | None = None,
    render_episodes: int = 0,
    stride: int = 2,
    size: int = 240,
    device: str = "cpu",
    seeds: Sequence[int] | None = None,
) -> PlayResult:
    """Evaluate a run's shipped policy on its first ``episodes`` test goals (default: the run's eval_episodes).

    With the default ``episodes`` the success rate equals the run's last evaluation exactly. ``seeds``: reset
    seeds of other goals to play instead of the run's test goals (then ``episodes`` is ``len(seeds)``). The first
    ``render_episodes`` episodes are rendered (``size`` x ``size`` pixels) after the reset and every ``stride``
    steps, and at the final step.
    """
    import torch

    from agents import configure_cpu
    from study import envs

    folder = folder if isinstance(folder, RunFolder) else RunFolder(Path(folder))
    actor, cfg, meta = load_actor(folder, device)
    n = len(seeds) if seeds is not None else cfg.eval_episodes if episodes is None else episodes
    if n < 1:
        raise ConfigError(f"episodes must be at least 1, got {n}")
    k = min(render_episodes, n)
    configure_cpu(cfg.torch_threads)  # the same arithmetic as the training process's evaluations
    seeds = envs.test_seeds(cfg.seed, n) if seeds is None else [int(s) for s in seeds]
    if k:
        os.environ.setdefault("MUJOCO_GL", "egl")
    eval_envs = envs.EvalEnvs(seeds, cfg.max_episode_steps, render_size=size if k else None)

    from study.sb3 import sb3_inputs

    sb3_in_dim = actor.trunk[0].in_features if cfg.implementation == "sb3" else None

    def policy(x: np.ndarray) -> np.ndarray:
        if sb3_in_dim is not None:  # (observation, goal) -> SB3's (achieved_goal, desired_goal, observation)
            x = sb3_inputs(x, sb3_in_dim)
        with torch.no_grad():
            return actor.deterministic(torch.as_tensor(x, device=device)).cpu().numpy()

    frames: list[list[np.ndarray]] = [[] for _ in range(k)]
    frame_steps: list[int] = []

    def grab(t: int, env_list) -> None:
        if t == -1 or (t + 1) % stride == 0 or t == cfg.max_episode_steps - 1:
            frame_steps.append(t + 1)
            for i in range(k):
                frames[i].append(env_list[i].render())

    try:
        res = eval_envs.run(policy, frames=grab if k else None)
    finally:
        eval_envs.close()
    stacked = np.stack([np.stack(f) for f in frames]) if k else None
    return PlayResult(
        folder.path, cfg, meta, seeds, res.success_rate, res.successes, res.final_distances, stacked, frame_steps
    )


SUCCESS_RGB = (26, 152, 80)
FAILURE_RGB = (215, 48, 39)


def _tile(frames: np.ndarray, successes: np.ndarray, border: int, mark: bool) -> np.ndarray:
    """(k, H, W, 3) -> (H + 2b, k (W + 2b), 3): episodes side by side, framed green/red once ``mark``."""
    k, h, w, _ = frames.shape
    out = np.full((h + 2 * border, k * (w + 2 * border), 3), 255, np.uint8)
    for i in range(k):
        x0 = i * (w + 2 * border)
        if mark:
            out[:, x0 : x0 + w + 2 * border] = SUCCESS_RGB if successes[i] else FAILURE_RGB
        out[border : border + h, x0 + border : x0 + border + w] = frames[i]
    return out


def write_gif(result: PlayResult, path: Path, fps: int = GIF_FPS, hold_s: float = 1.5) -> Path:
    """The rendered episodes side by side as a looping GIF; the last frame, held ``hold_s`` seconds, is framed
    green where the episode succeeded and red where it failed."""
    from PIL import Image

    if result.frames is None:
        raise ValueError("no frames: call play(..., render_episodes=k) with k >= 1")
    k, t = result.frames.shape[:2]
    succ = result.successes[:k]
    tiles = [_tile(result.frames[:, j], succ, 4, mark=False) for j in range(t)]
    tiles += [_tile(result.frames[:, -1], succ, 4, mark=True)] * max(1, round(hold_s * fps))
    images = [Image.fromarray(a) for a in tiles]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    os.replace(tmp, path)
    return path
