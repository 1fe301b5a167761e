"""Resumable checkpoints of a training run: everything that decides what the rest of the run computes.

A checkpoint is written at an episode boundary (after the episode's updates, evaluation and CSV writes), every
``cfg.checkpoint_every`` episodes, atomically (:func:`study.runs.atomic_write_bytes`), to
``design.checkpoint_dir(out_dir) / "checkpoint.pt"`` under ``.cache/`` (never under ``results/``). It is removed
when the run completes. It holds:

- the agent (actor, critics, target critics, ``log_alpha``, the three Adam optimizers) from ``SAC.state_dict``;
- the replay buffer from its own ``state_dict()`` (any buffer class: arrays, counters, sampler RNG state);
  arrays whose first axis is the capacity are stored only up to the fill level while the buffer is not full
  (the rest is still the constructor's content, restored from a fresh buffer);
- the counters (episode, updates, env steps), the evals, train and eval_goals log rows so far, whether the run
  records its instruments, timings and elapsed wall time, and the last episode's policy inputs (from which a
  scaled behaviour chooses its std scale);
- the random states: torch's CPU generator (and CUDA's on a CUDA device), the training env's ``np_random`` and
  its action space's RNG. The training env is seeded only at its first reset and every later reset draws its
  goal from ``np_random`` (``_reset_sim`` calls ``mj_resetData``, so no MuJoCo state survives an episode
  boundary). The evaluation envs need no state: each evaluation resets them with the run's fixed test seeds.

Format: ``torch.save`` of a dict of tensors and plain containers (dict, list, tuple, str, int, float, bool,
None; numpy arrays become tensors), read back with ``torch.load(weights_only=True)``, which refuses anything
that would need unpickling arbitrary code. A checkpoint whose format version, config hash, training-code
version, device or instruments setting differs from the run's (a checkpoint of code before the instruments has
none) is ignored (with a note on stderr) and replaced at the next checkpoint; so is one that cannot be read.
"""

from __future__ import annotations

import io
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from study import design
from study.config import TRAINING_CODE_VERSION
from study.runs import atomic_write_bytes


class Resumable(Protocol):
    """What a checkpoint saves and restores of a training run (:class:`study.train.Trainer` is one)."""

    cfg: Any
    device: torch.device
    agent: Any
    buffer: Any
    env: Any
    env_seeded: bool
    episode: int
    updates: int
    env_steps: int
    evals: list[dict[str, Any]]
    train_rows: list[dict[str, Any]]
    eval_goal_rows: list[dict[str, Any]]
    instruments: bool
    eval_wall_s: list[float]
    timings: dict[str, float]


FORMAT_VERSION = 1
FILE_NAME = "checkpoint.pt"
_ND = "__ndarray__"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used for this run; the message says why."""


@dataclass
class Resumed:
    """What :func:`resume` restored besides the trainer's state."""

    episode: int
    wall_s: float
    resumed_from: list[int] = field(default_factory=list)
    """Episodes at which this run was resumed so far (this resume included)."""


def path_for(out_dir: Path) -> Path:
    """The checkpoint file of the run folder ``out_dir`` (see :func:`study.design.checkpoint_dir`)."""
    return design.checkpoint_dir(out_dir) / FILE_NAME


# -- plain containers <-> storable ----------------------------------------------------------------------------
def to_storable(obj: Any) -> Any:
    """``obj`` with numpy arrays as tensors and numpy scalars as Python numbers (for ``weights_only`` loads)."""
    if isinstance(obj, np.ndarray):
        return {_ND: torch.from_numpy(np.array(obj, copy=True))}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, dict):
        return {k: to_storable(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(to_storable(v) for v in obj)
    if isinstance(obj, list):
        return [to_storable(v) for v in obj]
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    raise TypeError(f"cannot store a {type(obj).__name__} in a checkpoint (only arrays and plain containers)")


def from_storable(obj: Any) -> Any:
    """Inverse of :func:`to_storable`: tensors marked as arrays come back as numpy arrays."""
    if isinstance(obj, dict):
        if set(obj) == {_ND}:
            return obj[_ND].numpy()
        return {k: from_storable(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(from_storable(v) for v in obj)
    if isinstance(obj, list):
        return [from_storable(v) for v in obj]
    return obj


# -- the replay buffer ---------------------------------------------------------------------------------------
def _capacity_and_size(buffer: Any) -> tuple[int | None, int | None]:
    cap, size = getattr(buffer, "capacity", None), getattr(buffer, "size", None)
    return (cap, size) if isinstance(cap, int) and isinstance(size, int) else (None, None)


def buffer_state(buffer: Any) -> dict[str, Any]:
    """``buffer.state_dict()``, with capacity-length arrays cut to the filled rows while the buffer is not full."""
    state = buffer.state_dict()
    cap, size = _capacity_and_size(buffer)
    trimmed: list[str] = []
    linear = getattr(buffer, "pos", size) == size  # not wrapped yet: rows [size, cap) were never written
    if cap is not None and size is not None and size < cap and linear and isinstance(state.get("arrays"), dict):
        arrays = dict(state["arrays"])
        for name, a in arrays.items():
            if isinstance(a, np.ndarray) and a.ndim >= 1 and a.shape[0] == cap:
                arrays[name] = a[:size]
                trimmed.append(name)
        state = {**state, "arrays": arrays}
    return {"state": state, "trimmed": trimmed, "size": size}


def load_buffer_state(buffer: Any, packed: dict[str, Any]) -> None:
    """Restore ``buffer`` (freshly constructed, still empty) from :func:`buffer_state`."""
    state = packed["state"]
    if packed["trimmed"]:
        fresh = buffer.state_dict()["arrays"]
        arrays = dict(state["arrays"])
        for name in packed["trimmed"]:
            full = np.array(fresh[name], copy=True)
            full[: packed["size"]] = arrays[name]
            arrays[name] = full
        state = {**state, "arrays": arrays}
    buffer.load_state_dict(state)


# -- environments ------------------------------------------------------------------------------------------
def env_state(env: Any) -> dict[str, Any]:
    """The RNG states of a gymnasium env and its action space."""
    return {
        "np_random": env.unwrapped.np_random.bit_generator.state,
        "action_space": env.action_space.np_random.bit_generator.state,
    }


def load_env_state(env: Any, state: dict[str, Any]) -> None:
    env.unwrapped.np_random.bit_generator.state = state["np_random"]
    env.action_space.np_random.bit_generator.state = state["action_space"]


# -- the trainer ---------------------------------------------------------------------------------------------
def _rng_state(device: torch.device) -> dict[str, Any]:
    out: dict[str, Any] = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def trainer_state(trainer: Resumable, wall_s: float, resumed_from: list[int]) -> dict[str, Any]:
    """Everything :func:`restore` needs to continue ``trainer`` exactly where it stands (an episode boundary)."""
    cfg = trainer.cfg
    return {
        "format": FORMAT_VERSION,
        "config_hash": cfg.config_hash(),
        "code_version": TRAINING_CODE_VERSION,
        "device": str(trainer.device),
        "episode": trainer.episode,
        "updates": trainer.updates,
        "env_steps": trainer.env_steps,
        "evals": trainer.evals,
        "train_rows": trainer.train_rows,
        "eval_goal_rows": trainer.eval_goal_rows,
        "instruments": trainer.instruments,
        "eval_wall_s": trainer.eval_wall_s,
        "timings": trainer.timings,
        "wall_s": wall_s,
        "resumed_from": resumed_from,
        "agent": trainer.agent.state_dict(),
        "buffer": buffer_state(trainer.buffer),
        "env": env_state(trainer.env),
        "rng": _rng_state(trainer.device),
        "recent_inputs": getattr(trainer, "recent_inputs", None),
    }


def to_bytes(state: dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    torch.save(to_storable(state), buf)
    return buf.getvalue()


def save(trainer: Resumable, path: Path, wall_s: float, resumed_from: list[int] | None = None) -> None:
    """Write the checkpoint of ``trainer`` to ``path`` atomically (old or new file, never half of one)."""
    atomic_write_bytes(path, to_bytes(trainer_state(trainer, wall_s, list(resumed_from or []))))


def read(path: Path) -> dict[str, Any]:
    """The contents of a checkpoint file, loaded without unpickling code. Raises :class:`CheckpointError`."""
    try:
        raw = torch.load(io.BytesIO(Path(path).read_bytes()), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure to read means: not usable
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has an unknown format (expected version {FORMAT_VERSION})")
    return from_storable(raw)


def check_matches(state: dict[str, Any], trainer: Resumable, path: Path) -> None:
    """Raise :class:`CheckpointError` unless ``state`` was written by a run of the same config and device."""
    cfg = trainer.cfg
    expected = {
        "config_hash": cfg.config_hash(),
        "code_version": TRAINING_CODE_VERSION,
        "device": str(trainer.device),
        "instruments": trainer.instruments,  # a checkpoint of older code has no eval_goals rows to carry on
    }
    for key, want in expected.items():
        if state.get(key) != want:
            raise CheckpointError(f"checkpoint {path} was written with {key} {state.get(key)!r}, this run has {want!r}")
    if not 0 < state["episode"] < cfg.episodes:
        raise CheckpointError(f"checkpoint {path} is at episode {state['episode']}, outside 1..{cfg.episodes - 1}")


def restore(trainer: Resumable, state: dict[str, Any]) -> None:
    """Put a freshly constructed ``trainer`` (same config) into the checkpointed state."""
    trainer.agent.load_state_dict(state["agent"])
    load_buffer_state(trainer.buffer, state["buffer"])
    load_env_state(trainer.env, state["env"])
    trainer.env_seeded = True  # the env was seeded at episode 1; its RNG state carries on from here
    trainer.episode = int(state["episode"])
    trainer.updates = int(state["updates"])
    trainer.env_steps = int(state["env_steps"])
    trainer.evals = list(state["evals"])
    trainer.train_rows = list(state["train_rows"])
    trainer.eval_goal_rows = list(state["eval_goal_rows"])
    trainer.eval_wall_s = list(state["eval_wall_s"])
    trainer.timings = dict(state["timings"])
    if hasattr(trainer, "recent_inputs"):  # the last episode's policy inputs (a scaled behaviour reads them)
        trainer.recent_inputs = state.get("recent_inputs")
    torch.set_rng_state(state["rng"]["torch"])
    if "cuda" in state["rng"]:
        torch.cuda.set_rng_state(state["rng"]["cuda"], trainer.device)


def resume(trainer: Resumable, path: Path) -> Resumed | None:
    """Restore ``trainer`` from the checkpoint at ``path`` when there is a usable one; None otherwise.

    An unusable checkpoint (unreadable, another config, code version or device) is reported on stderr and left
    in place: the run starts from episode 0 and its first checkpoint replaces it.
    """
    if not Path(path).exists():
        return None
    try:
        state = read(path)
        check_matches(state, trainer, path)
    except CheckpointError as e:
        print(f"note: {e}; starting this run from episode 0", file=sys.stderr)
        return None
    restore(trainer, state)
    episode = trainer.episode
    print(f"note: resuming from the checkpoint at episode {episode} ({path})", file=sys.stderr)
    return Resumed(episode, float(state["wall_s"]), [*state["resumed_from"], episode])


def remove_partial_files(*folders: Path) -> list[Path]:
    """Delete the temporary files (``.<name>.*.tmp``) that a killed atomic write left in ``folders``.

    Only call this for folders no other process is writing to (one run's folder and checkpoint folder).
    """
    removed = []
    for folder in folders:
        for p in Path(folder).glob(".*.tmp"):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def remove(path: Path) -> None:
    """Delete a checkpoint and its folder when empty (after the run completed)."""
    path = Path(path)
    path.unlink(missing_ok=True)
    try:
        path.parent.rmdir()
    except OSError:
        pass
