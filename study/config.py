"""The run config: one dataclass whose defaults are the protocol's (docs/protocol.md), loaded from ``ablations/*.toml``.

A variant file states only what differs from ``ablations/core.toml``. Resolution order (later wins):
dataclass defaults -> ``core.toml`` -> ``<variant>.toml`` -> design overrides -> command-line overrides.
Every step is validated: unknown keys, wrong types, values out of range and key combinations that make no
sense raise :class:`ConfigError` with a message that names the source, the key and the fix.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.hyperparams import HYPERPARAMS, SACHyperparams
from study import design
from study.errors import ConfigError

TRAINING_CODE_VERSION = 3
"""Bump when a change alters what training computes: finished runs with another version become stale."""

HER_MODES = ("none", "final", "future")
BUFFER_POLICIES = ("fifo", "reservoir")
IMPLEMENTATIONS = ("ours", "sb3")
ALGORITHMS = ("sac", "td3")
DEVICES = ("auto", "cpu", "cuda")


def ramp(episode: int, first: int, last: int, start: float, end: float) -> float:
    """A value held at ``start`` up to episode ``first``, linear in the episode to ``end`` at episode ``last``, then
    held at ``end``: ``start + (end - start) * (episode - first) / (last - first)`` in between (float64)."""
    if episode <= first:
        return float(start)
    if episode >= last:
        return float(end)
    return float(start + (end - start) * (episode - first) / (last - first))


@dataclass(frozen=True, kw_only=True)
class RunConfig(SACHyperparams):
    """Everything that decides what one training run computes. Defaults are the protocol's ``core``.

    The agent's hyperparameters (hidden_sizes, gamma, tau, the learning rates, the temperature) are the
    fields of :class:`agents.sac.SACHyperparams`, inherited; the others are the run's own.
    """

    variant: str = "core"
    """Name of the variant file in ``ablations/`` this config was loaded from."""
    description: str = ""
    """One line on what the variant changes (not hashed: editing it never retrains)."""
    seed: int = 42
    """Run seed; torch, numpy, environment and action-space seeds all derive from it."""
    episodes: int = 500
    """Training episodes."""
    max_episode_steps: int = 100
    """Steps per episode (the paper's 100; the env default is 50)."""
    updates_per_episode: int = 100
    """Gradient updates after each episode, once the buffer holds one batch."""
    batch_size: int = 64
    """Transitions per gradient update."""
    buffer_size: int = 10_000
    """Replay capacity in entries; relabeled copies count against it."""
    her: str = "final"
    """Hindsight relabeling: 'none', 'final' (the paper's: store a copy with the final achieved goal) or
    'future' (relabel at sampling time with a later achieved goal of the same episode)."""
    her_k: int = 4
    """A sampled transition is relabeled with probability k/(k+1). Only where relabeling happens at sampling
    time: her='future', or her='final' with her_sampling=true."""
    her_sampling: bool = False
    """With her='final': store each transition once and relabel at sampling time (with probability
    k/(k+1), the goal achieved at the episode's final step) instead of storing a relabeled copy."""
    buffer_policy: str = "fifo"
    """Which entry a full buffer replaces: 'fifo' (the oldest) or 'reservoir' (Vitter's Algorithm R over
    every entry offered: the i-th replaces a uniformly chosen slot with probability capacity/i)."""
    prioritized: bool = False
    """Prioritized replay (Schaul et al. 2016) over the buffer's entries."""
    per_alpha: float = 0.6
    """PER priority exponent. Only with prioritized=true."""
    per_beta_start: float = 0.4
    """PER importance-sampling exponent at the first update, annealed linearly. Only with prioritized=true."""
    per_beta_end: float = 1.0
    """PER importance-sampling exponent at the last update. Only with prioritized=true."""
    per_eps: float = 1e-6
    """Added to abs(TD error) so that no entry has zero priority. Only with prioritized=true."""
    eval_interval: int = 20
    """Evaluate at episode 0 and every this many episodes."""
    eval_episodes: int = 100
    """Test episodes per evaluation (a fixed set of goals per run)."""
    checkpoint_every: int = 50
    """Write a resumable checkpoint every this many episodes (0: never)."""
    torch_threads: int = 1
    """torch intra-op threads (1 keeps runs byte-reproducible and lets runs share the cores)."""
    device: str = "auto"
    """'auto' (CUDA when available), 'cpu' or 'cuda'."""
    implementation: str = "ours"
    """Which code trains the run: 'ours' (agents/ and study/train.py) or 'sb3' (Stable-Baselines3)."""
    behaviour_entropy_schedule: str = ""
    """A CSV (columns episode,entropy; a path relative to the repository root, written by ``python -m
    study.entropy_schedule``) that the behaviour's entropy follows: each episode the collecting policy's pre-tanh
    std is scaled so that its entropy estimate meets the schedule at the same fraction of the run
    (:func:`agents.behaviour.matching_log_scale`). The update is unchanged. Empty: the policy collects unscaled."""
    alpha_switch_fraction: float | None = None
    """With learn_alpha = true: the temperature is learned for this fraction of the episodes (0.5: episodes
    1-250 of 500) and fixed at alpha_switch_value from the next episode's updates on. None: no switch."""
    alpha_switch_value: float = 0.2
    """The temperature fixed at the switch. Only with alpha_switch_fraction."""
    train_reward_threshold: float | None = None
    """Success threshold (m) of the training env's reward, success and HER relabeling (the env's own
    compute_reward with its distance_threshold set); evaluation keeps the protocol's 0.05. None: the env's 0.05."""
    anchor_fraction: float | None = None
    """Every entry of this fraction of the episodes (0.2: episodes 1-100 of 500) is kept in a frozen store, from
    which anchor_rows of every batch are drawn from the next episode on (:class:`agents.AnchoredReplayBuffer`).
    None: no anchor."""
    anchor_rows: int = 13
    """Rows of every batch drawn from the anchor. Only with anchor_fraction."""
    her_dynamic: bool = False
    """With relabeling at sampling time: each sampled row is relabeled with probability 0.8 - 0.6 x the mean
    train_success of the last (up to) 20 episodes, the current one included, fixed within an episode's updates
    (:func:`agents.behaviour.dynamic_relabel_probability`), instead of her_k/(her_k+1)."""
    behaviour_schedule_every: int = 1
    """With behaviour_entropy_schedule: the schedule applies to the episodes whose number is a multiple of this (1:
    every episode; 2: episodes 2, 4, 6, ..., the others collected by the policy's own spread, unscaled)."""
    alpha_schedule: str = ""
    """A CSV (columns episode,alpha; a path relative to the repository root, written by ``python -m
    study.entropy_schedule --column alpha``) that the temperature replays: with learn_alpha = false, each episode's
    updates use the schedule's alpha at the same fraction of the run (:func:`agents.behaviour.schedule_value`).
    Empty: alpha as learn_alpha and alpha_init say."""
    train_reward_threshold_end: float | None = None
    """A threshold curriculum: train_reward_threshold until the episode that ends train_reward_ramp_start of the
    run, then linearly to this threshold (m) by the episode that ends train_reward_ramp_end, then held. Evaluation
    keeps the protocol's 0.05. None: the threshold stays train_reward_threshold."""
    train_reward_ramp_start: float | None = None
    """The fraction of the run after which the curriculum's threshold starts to move. Only with
    train_reward_threshold_end."""
    train_reward_ramp_end: float | None = None
    """The fraction of the run by which the curriculum's threshold reaches train_reward_threshold_end. Only with
    train_reward_threshold_end."""
    algorithm: str = "sac"
    """Which agent of agents/ trains: 'sac' (:class:`agents.sac.SAC`) or 'td3' (:class:`agents.td3.TD3`, its
    hyperparameters shared with SAC (hidden_sizes, gamma, tau, actor_lr, critic_lr) from this config, the
    temperature's unused). Only with implementation = 'ours'."""
    exploration_std: float = 0.1
    """TD3: std of the Gaussian exploration noise in units of the action half-range (Fujimoto et al.'s 0.1), from
    the first episode on. Only with algorithm = 'td3'."""
    exploration_std_end: float | None = None
    """TD3: the exploration std falls linearly from exploration_std (at episode 0) to this by the episode that
    ends exploration_anneal_fraction of the run, then is held. None: exploration_std throughout."""
    exploration_anneal_fraction: float | None = None
    """TD3: the fraction of the run by which the exploration std reaches exploration_std_end (0.4: episode 200
    of 500). Only with exploration_std_end."""
    target_noise: float = 0.2
    """TD3: std of the target policy smoothing noise (units of the half-range). Only with algorithm = 'td3'."""
    target_noise_clip: float = 0.5
    """TD3: the target smoothing noise is clipped to +-this. Only with algorithm = 'td3'."""
    policy_delay: int = 2
    """TD3: the actor and the targets are updated at every policy_delay-th critic update. Only with algorithm =
    'td3'."""

    def episode_at(self, fraction: float) -> int:
        """The episode that ends ``fraction`` of the run (at least 1): 100 for 0.2 of 500, 1 for 0.2 of 4."""
        return max(1, math.floor(fraction * self.episodes + 0.5))

    def exploration_std_at(self, episode: int) -> float:
        """TD3's exploration std in training episode ``episode`` (1-based): exploration_std, or with
        exploration_std_end the linear anneal (:func:`ramp`) from exploration_std at episode 0 to
        exploration_std_end at :meth:`episode_at` (exploration_anneal_fraction), held after."""
        if self.exploration_std_end is None or self.exploration_anneal_fraction is None:
            return self.exploration_std
        last = self.episode_at(self.exploration_anneal_fraction)
        return ramp(episode, 0, last, self.exploration_std, self.exploration_std_end)

    def train_reward_threshold_at(self, episode: int) -> float | None:
        """The training env's success threshold (m) in training episode ``episode`` (1-based): None (the env's
        0.05) or train_reward_threshold; with train_reward_threshold_end the curriculum (:func:`ramp`) from
        train_reward_threshold until :meth:`episode_at` (train_reward_ramp_start) to train_reward_threshold_end at
        :meth:`episode_at` (train_reward_ramp_end), held after."""
        start, end = self.train_reward_threshold, self.train_reward_threshold_end
        if start is None or end is None or self.train_reward_ramp_start is None or self.train_reward_ramp_end is None:
            return start
        first, last = self.episode_at(self.train_reward_ramp_start), self.episode_at(self.train_reward_ramp_end)
        return ramp(episode, first, last, start, end)

    @property
    def samples_relabels(self) -> bool:
        """Goals are relabeled at sampling time (her='future', or 'final' with her_sampling)."""
        return self.her == "future" or (self.her == "final" and self.her_sampling)

    @property
    def entries_per_transition(self) -> int:
        """Buffer entries one collected transition takes: 2 with stored 'final' copies, else 1."""
        return 2 if self.her == "final" and not self.her_sampling else 1

    @property
    def total_updates(self) -> int:
        """Planned gradient updates of the whole run (the PER beta schedule spans them)."""
        return self.episodes * self.updates_per_episode

    @property
    def n_evaluations(self) -> int:
        """Evaluations of a complete run: episode 0 and every ``eval_interval`` episodes."""
        return self.episodes // self.eval_interval + 1

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    def agent_hyperparams(self) -> dict[str, Any]:
        """The :class:`agents.sac.SACHyperparams` fields of this config, by name."""
        return {name: getattr(self, name) for name in HYPERPARAMS}

    def config_hash(self) -> str:
        """Short sha256 of everything that changes what training computes (not the description).

        A field of :data:`HASHED_UNLESS_DEFAULT` enters the hash only when it is set away from its default, so
        adding an option leaves the hash (and the freshness) of every run that does not use it unchanged.
        """
        d = self.to_dict()
        d.pop("description")
        for key, default in HASHED_UNLESS_DEFAULT.items():
            if d[key] == default:
                del d[key]
        for key in ("behaviour_entropy_schedule", "alpha_schedule"):  # a schedule's contents, so that editing
            if getattr(self, key):  # the file retrains its runs
                path = design.REPO_ROOT / getattr(self, key)
                d[f"{key}_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


HASHED_UNLESS_DEFAULT: dict[str, Any] = {
    "her_sampling": False,
    "buffer_policy": "fifo",
    "target_entropy": None,
    "implementation": "ours",
    "behaviour_entropy_schedule": "",
    "alpha_switch_fraction": None,
    "alpha_switch_value": 0.2,
    "train_reward_threshold": None,
    "anchor_fraction": None,
    "anchor_rows": 13,
    "her_dynamic": False,
    "behaviour_schedule_every": 1,
    "alpha_schedule": "",
    "train_reward_threshold_end": None,
    "train_reward_ramp_start": None,
    "train_reward_ramp_end": None,
    "algorithm": "sac",
    "exploration_std": 0.1,
    "exploration_std_end": None,
    "exploration_anneal_fraction": None,
    "target_noise": 0.2,
    "target_noise_clip": 0.5,
    "policy_delay": 2,
}
"""Options that enter the config hash only when set away from the default given here: a run that leaves them at
their default hashes as a config without them, so a new option goes here and keeps every existing run current."""

FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
_HINTS = typing.get_type_hints(RunConfig)
PER_KEYS = ("per_alpha", "per_beta_start", "per_beta_end", "per_eps")

_RANGES: dict[str, tuple[str, typing.Callable[[Any], bool]]] = {
    "episodes": ("an integer >= 1", lambda v: v >= 1),
    "max_episode_steps": ("an integer >= 2", lambda v: v >= 2),
    "updates_per_episode": ("an integer >= 0", lambda v: v >= 0),
    "batch_size": ("an integer >= 1", lambda v: v >= 1),
    "buffer_size": ("an integer >= 2", lambda v: v >= 2),
    "her_k": ("an integer >= 1", lambda v: v >= 1),
    "per_alpha": ("a number >= 0", lambda v: v >= 0),
    "per_beta_start": ("a number in [0, 1]", lambda v: 0 <= v <= 1),
    "per_beta_end": ("a number in [0, 1]", lambda v: 0 <= v <= 1),
    "per_eps": ("a number > 0", lambda v: v > 0),
    "gamma": ("a number in [0, 1]", lambda v: 0 <= v <= 1),
    "tau": ("a number in (0, 1]", lambda v: 0 < v <= 1),
    "actor_lr": ("a number > 0", lambda v: v > 0),
    "critic_lr": ("a number > 0", lambda v: v > 0),
    "alpha_lr": ("a number > 0", lambda v: v > 0),
    "alpha_init": ("a number > 0", lambda v: v > 0),
    "hidden_sizes": ("a non-empty list of integers >= 1", lambda v: len(v) > 0 and min(v) >= 1),
    "eval_interval": ("an integer >= 1", lambda v: v >= 1),
    "eval_episodes": ("an integer >= 1", lambda v: v >= 1),
    "checkpoint_every": ("an integer >= 0", lambda v: v >= 0),
    "torch_threads": ("an integer >= 1", lambda v: v >= 1),
    "her": (f"one of {list(HER_MODES)}", lambda v: v in HER_MODES),
    "device": (f"one of {list(DEVICES)}", lambda v: v in DEVICES),
    "buffer_policy": (f"one of {list(BUFFER_POLICIES)}", lambda v: v in BUFFER_POLICIES),
    "implementation": (f"one of {list(IMPLEMENTATIONS)}", lambda v: v in IMPLEMENTATIONS),
    "alpha_switch_fraction": ("a number in (0, 1)", lambda v: 0 < v < 1),
    "alpha_switch_value": ("a number > 0", lambda v: v > 0),
    "train_reward_threshold": ("a number > 0 (metres)", lambda v: v > 0),
    "anchor_fraction": ("a number in (0, 1)", lambda v: 0 < v < 1),
    "anchor_rows": ("an integer >= 1", lambda v: v >= 1),
    "behaviour_schedule_every": ("an integer >= 1", lambda v: v >= 1),
    "train_reward_threshold_end": ("a number > 0 (metres)", lambda v: v > 0),
    "train_reward_ramp_start": ("a number in [0, 1)", lambda v: 0 <= v < 1),
    "train_reward_ramp_end": ("a number in (0, 1]", lambda v: 0 < v <= 1),
    "algorithm": (f"one of {list(ALGORITHMS)}", lambda v: v in ALGORITHMS),
    "exploration_std": ("a finite number >= 0", lambda v: 0 <= v < math.inf),
    "exploration_std_end": ("a finite number >= 0", lambda v: 0 <= v < math.inf),
    "exploration_anneal_fraction": ("a number in (0, 1]", lambda v: 0 < v <= 1),
    "target_noise": ("a finite number >= 0", lambda v: 0 <= v < math.inf),
    "target_noise_clip": ("a finite number >= 0", lambda v: 0 <= v < math.inf),
    "policy_delay": ("an integer >= 1", lambda v: v >= 1),
}
TD3_KEYS = (
    "exploration_std",
    "exploration_std_end",
    "exploration_anneal_fraction",
    "target_noise",
    "target_noise_clip",
    "policy_delay",
)
"""TD3's own options (``algorithm = "td3"`` only)."""
TEMPERATURE_KEYS = (
    "learn_alpha",
    "alpha_init",
    "alpha_lr",
    "target_entropy",
    "alpha_switch_fraction",
    "alpha_switch_value",
    "alpha_schedule",
)
"""SAC's temperature options (TD3 has no temperature: ``algorithm = "sac"`` only)."""
ARM_DEFAULTS = {
    k: HASHED_UNLESS_DEFAULT[k]
    for k in (
        "behaviour_entropy_schedule",
        "alpha_switch_fraction",
        "train_reward_threshold",
        "anchor_fraction",
        "her_dynamic",
        "behaviour_schedule_every",
        "alpha_schedule",
        "train_reward_threshold_end",
        "algorithm",
    )
}
"""The collection, temperature, reward and replay arms' switches (each off at its default)."""


def _type_name(tp: Any) -> str:
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float or tp == float | None:
        return "a number"
    if tp is str:
        return "a string"
    return "a list of integers"


def _coerce(key: str, value: Any, source: str) -> Any:
    """Check ``value`` against the type of field ``key``; return it in the field's type."""
    tp = _HINTS[key]
    ok: bool
    if value is None and tp == float | None:  # unset (a run.json writes null; TOML has no null)
        return None
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float or tp == float | None:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif tp is str:
        ok = isinstance(value, str)
    else:  # tuple[int, ...]
        ok = isinstance(value, list | tuple) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        value = tuple(value) if ok else value
    if not ok:
        raise ConfigError(f"{source}: key {key!r} must be {_type_name(tp)}, got {value!r} ({type(value).__name__})")
    if key in _RANGES:
        allowed, check = _RANGES[key]
        if not check(value):
            raise ConfigError(f"{source}: key {key!r} must be {allowed}, got {value!r}")
    return value


NAMED_ELSEWHERE = {
    "seed": "a run's seed comes from --seed (python -m study train --seed {value}) or a design's seeds list",
    "variant": "the variant comes from --variant (python -m study train --variant {value}), i.e. a file name in "
    "ablations/",
}
"""Run fields that no variant file, design override or ``--set`` may set, and where each comes from instead."""


def _check_keys(values: dict[str, Any], source: str) -> None:
    keys = sorted(k for k in FIELDS if k not in NAMED_ELSEWHERE)
    for key, value in values.items():
        if key in NAMED_ELSEWHERE:
            where = NAMED_ELSEWHERE[key].format(value=value)
            raise ConfigError(f"{source}: {key!r} cannot be set as a config key: {where}")
        if key not in FIELDS:
            close = difflib.get_close_matches(key, keys, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(f"{source}: unknown key {key!r}. {hint}Allowed keys: {', '.join(keys)}")


def read_variant_file(path: Path) -> dict[str, Any]:
    """The validated key/value pairs of one variant file (types checked, nothing merged yet)."""
    if not path.exists():
        names = design.available_variants()
        raise ConfigError(
            f"unknown variant {path.stem!r}{design.did_you_mean(path.stem, names)}: no file {path}. "
            f"Known variants: {', '.join(names)}"
        )
    try:
        with path.open("rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e}); fix the syntax of that file") from None
    _check_keys(raw, str(path))
    return {k: _coerce(k, v, str(path)) for k, v in raw.items()}


def check_sb3_config(cfg: RunConfig) -> None:
    """Raise :class:`ConfigError` naming the keys when ``cfg`` (implementation sb3) asks for what SB3 cannot do.

    SB3 relabels at sampling time only (HerReplayBuffer), keeps a FIFO buffer without priorities and trains
    actor, critics and entropy coefficient with one learning rate.
    """
    where = f'variant {cfg.variant!r} (implementation = "sb3")'
    if cfg.prioritized:
        raise ConfigError(
            f"{where}: key 'prioritized' = true is not available: SB3's HerReplayBuffer samples uniformly. "
            "Set prioritized = false"
        )
    if cfg.buffer_policy != "fifo":
        raise ConfigError(
            f"{where}: key 'buffer_policy' = {cfg.buffer_policy!r} is not available: SB3's buffer replaces its "
            'oldest episode. Set buffer_policy = "fifo"'
        )
    if cfg.her == "final" and not cfg.her_sampling:
        raise ConfigError(
            f'{where}: keys her = "final" with her_sampling = false ask for stored relabeled copies, which SB3 '
            "does not have: its HerReplayBuffer relabels at sampling time. Set her_sampling = true (with her_k: "
            "SB3's n_sampled_goal)"
        )
    lrs = {"actor_lr": cfg.actor_lr, "critic_lr": cfg.critic_lr}
    if cfg.learn_alpha:
        lrs["alpha_lr"] = cfg.alpha_lr
    if len(set(lrs.values())) > 1:
        raise ConfigError(
            f"{where}: keys {', '.join(f'{k} = {v!r}' for k, v in lrs.items())} differ, but SB3 trains actor, "
            "critics and entropy coefficient with one learning_rate. Set them to one value"
        )


def schedule_path(cfg: RunConfig, key: str = "behaviour_entropy_schedule") -> Path:
    """A schedule's file: ``behaviour_entropy_schedule`` (or another schedule key such as ``alpha_schedule``)
    under the repository root."""
    return design.REPO_ROOT / getattr(cfg, key)


def _check_arms(cfg: RunConfig, explicit: dict[str, str]) -> None:
    """Reject arm options that the config cannot use (ConfigError naming the key and the fix)."""

    def src(*keys: str) -> str:
        return next((explicit[k] for k in keys if k in explicit), "config")

    if cfg.implementation != "ours":
        on = [k for k, default in ARM_DEFAULTS.items() if getattr(cfg, k) != default]
        if on:
            raise ConfigError(
                f"{src(*on)}: keys {on} are not available with implementation = {cfg.implementation!r} (only our "
                'agent has them). Remove them, or set implementation = "ours"'
            )
    if cfg.behaviour_entropy_schedule and not schedule_path(cfg).is_file():
        raise ConfigError(
            f"{src('behaviour_entropy_schedule')}: key 'behaviour_entropy_schedule' names "
            f"{cfg.behaviour_entropy_schedule!r}, which is not a file under the repository root. Write it with "
            "`python -m study.entropy_schedule --variant <variant> --out <path>` or fix the path"
        )
    if cfg.alpha_switch_fraction is not None and not cfg.learn_alpha:
        raise ConfigError(
            f"{src('alpha_switch_fraction', 'learn_alpha')}: key 'alpha_switch_fraction' switches a learned "
            "temperature to a fixed one, but learn_alpha is false. Remove 'alpha_switch_fraction', or set "
            "learn_alpha = true"
        )
    for key, needs in (("alpha_switch_value", "alpha_switch_fraction"), ("anchor_rows", "anchor_fraction")):
        if key in explicit and getattr(cfg, needs) is None:
            raise ConfigError(f"{explicit[key]}: key {key!r} only applies with {needs!r}. Remove it, or set {needs!r}")
    if cfg.anchor_fraction is not None:
        where = src("anchor_fraction")
        if cfg.samples_relabels or cfg.prioritized or cfg.buffer_policy != "fifo":
            raise ConfigError(
                f"{where}: key 'anchor_fraction' needs the uniform FIFO store (her = \"final\" with stored copies "
                'or her = "none", not prioritized, buffer_policy = "fifo"). Remove \'anchor_fraction\' or '
                "those keys"
            )
        if cfg.anchor_rows >= cfg.batch_size:
            raise ConfigError(
                f"{src('anchor_rows', 'batch_size')}: key 'anchor_rows' ({cfg.anchor_rows}) must be below "
                f"batch_size ({cfg.batch_size}). Lower anchor_rows"
            )
    _check_schedules(cfg, explicit, src)
    _check_algorithm(cfg, explicit, src)
    if cfg.her_dynamic and not cfg.samples_relabels:
        raise ConfigError(
            f"{src('her_dynamic')}: key 'her_dynamic' sets the relabel share at sampling time, but goals are not "
            'relabeled at sampling time. Set her = "future", or her = "final" with her_sampling = true'
        )


def _check_schedules(cfg: RunConfig, explicit: dict[str, str], src: typing.Callable[..., str]) -> None:
    """Reject the side collection, the replayed temperature and the threshold curriculum where they cannot apply."""
    if cfg.behaviour_schedule_every != 1 and not cfg.behaviour_entropy_schedule:
        raise ConfigError(
            f"{src('behaviour_schedule_every')}: key 'behaviour_schedule_every' picks the episodes that follow the "
            "behaviour entropy schedule, but behaviour_entropy_schedule is empty. Remove it, or name a schedule"
        )
    if cfg.alpha_schedule:
        where = src("alpha_schedule")
        if not schedule_path(cfg, "alpha_schedule").is_file():
            raise ConfigError(
                f"{where}: key 'alpha_schedule' names {cfg.alpha_schedule!r}, which is not a file under the "
                "repository root. Write it with `python -m study.entropy_schedule --variant <variant> --column alpha "
                "--out <path>` or fix the path"
            )
        if cfg.learn_alpha:
            raise ConfigError(
                f"{where}: key 'alpha_schedule' replays the temperature, so it is not learned: set learn_alpha = false"
            )
        if cfg.alpha_switch_fraction is not None:
            raise ConfigError(
                f"{src('alpha_switch_fraction')}: keys 'alpha_switch_fraction' and 'alpha_schedule' both set the "
                "temperature; keep one of them"
            )
        if "alpha_init" in explicit:
            raise ConfigError(
                f"{explicit['alpha_init']}: key 'alpha_init' has no effect with 'alpha_schedule' (the schedule gives "
                "every episode's alpha). Remove 'alpha_init'"
            )
    ramp_keys = ("train_reward_threshold_end", "train_reward_ramp_start", "train_reward_ramp_end")
    given = [k for k in ramp_keys if getattr(cfg, k) is not None]
    if given and len(given) < len(ramp_keys):
        missing = [k for k in ramp_keys if k not in given]
        raise ConfigError(
            f"{src(*given)}: a threshold curriculum needs all of {list(ramp_keys)}; {missing} not set. Set them, or "
            f"remove {given}"
        )
    if given:
        if cfg.train_reward_threshold is None:
            raise ConfigError(
                f"{src(*given)}: a threshold curriculum starts at train_reward_threshold, which is not set. Set "
                "train_reward_threshold (e.g. 0.05, the env's own)"
            )
        if not cfg.train_reward_ramp_start < cfg.train_reward_ramp_end:  # type: ignore[operator]
            raise ConfigError(
                f"{src('train_reward_ramp_start', 'train_reward_ramp_end')}: key 'train_reward_ramp_start' "
                f"({cfg.train_reward_ramp_start}) must be below 'train_reward_ramp_end' ({cfg.train_reward_ramp_end})"
            )


def _check_algorithm(cfg: RunConfig, explicit: dict[str, str], src: typing.Callable[..., str]) -> None:
    """Reject TD3's options on SAC, SAC's temperature options on TD3, and a half-stated exploration anneal."""
    if cfg.algorithm == "td3":
        if cfg.implementation != "ours":
            raise ConfigError(
                f'{src("algorithm", "implementation")}: algorithm = "td3" is our agent (agents/td3.py); it is '
                'not available with implementation = "sb3". Set implementation = "ours"'
            )
        sac_only = [k for k in TEMPERATURE_KEYS if k in explicit]
        if cfg.alpha_schedule or cfg.alpha_switch_fraction is not None:
            sac_only += [k for k in ("alpha_schedule", "alpha_switch_fraction") if k not in sac_only]
        if sac_only:
            raise ConfigError(
                f"{src(*sac_only)}: keys {sac_only} set SAC's temperature, which TD3 does not have "
                '(algorithm = "td3"). Remove them'
            )
    else:
        td3_only = [k for k in TD3_KEYS if k in explicit]
        if td3_only:
            raise ConfigError(
                f'{src(*td3_only)}: keys {td3_only} only apply with algorithm = "td3", but algorithm is '
                f'{cfg.algorithm!r}. Remove them, or set algorithm = "td3"'
            )
    if (cfg.exploration_std_end is None) != (cfg.exploration_anneal_fraction is None):
        raise ConfigError(
            f"{src('exploration_std_end', 'exploration_anneal_fraction')}: an exploration anneal needs both "
            "'exploration_std_end' and 'exploration_anneal_fraction'. Set the other one, or remove it"
        )
    if cfg.algorithm == "td3" and cfg.behaviour_entropy_schedule and cfg.exploration_std == 0.0:
        raise ConfigError(
            f"{src('exploration_std', 'behaviour_entropy_schedule')}: a behaviour entropy schedule scales TD3's "
            "exploration noise, which exploration_std = 0 does not have. Set exploration_std > 0"
        )


def _check_combinations(cfg: RunConfig, explicit: dict[str, str]) -> None:
    """Reject keys set explicitly (``explicit`` maps key -> source) that the config does not use."""
    if cfg.implementation == "sb3":
        check_sb3_config(cfg)
    _check_arms(cfg, explicit)
    if not cfg.prioritized:
        for key in PER_KEYS:
            if key in explicit:
                raise ConfigError(
                    f"{explicit[key]}: key {key!r} only applies to a prioritized buffer, but prioritized is "
                    f"false. Remove {key!r}, or set prioritized = true"
                )
    if "her_k" in explicit and not cfg.samples_relabels:
        raise ConfigError(
            f"{explicit['her_k']}: key 'her_k' only applies where goals are relabeled at sampling time "
            f'(her = "future", or her = "final" with her_sampling = true), but her is {cfg.her!r} with '
            f"her_sampling = {str(cfg.her_sampling).lower()}. Remove 'her_k', or set her = \"future\" or "
            "her_sampling = true"
        )
    if "her_sampling" in explicit and cfg.her != "final":
        raise ConfigError(
            f'{explicit["her_sampling"]}: key \'her_sampling\' only applies to her = "final" (her = "future" '
            f'always relabels at sampling time, her = "none" never relabels), but her is {cfg.her!r}. '
            "Remove 'her_sampling', or set her = \"final\""
        )
    if cfg.learn_alpha is False:
        for key in ("alpha_lr", "target_entropy"):
            if key in explicit:
                raise ConfigError(
                    f"{explicit[key]}: key {key!r} has no effect with learn_alpha = false (the temperature has "
                    f"no optimizer). Remove {key!r}, or set learn_alpha = true"
                )
    if cfg.prioritized and cfg.samples_relabels:
        key, setting = ("her", 'her = "future"') if cfg.her == "future" else ("her_sampling", "her_sampling = true")
        src = explicit.get("prioritized") or explicit.get(key) or "config"
        raise ConfigError(
            f"{src}: key 'prioritized' = true is not supported with {setting}: priorities belong to stored "
            "entries, but a goal relabeled at sampling time is drawn anew at every sampling, so an entry's TD "
            "error depends on the goal it happens to get. Set prioritized = false, or relabel by stored copies "
            '(her = "final" with her_sampling = false)'
        )
    if cfg.buffer_policy == "reservoir":
        src = explicit.get("buffer_policy") or "config"
        if cfg.prioritized:
            raise ConfigError(
                f"{src}: keys 'buffer_policy' = \"reservoir\" and 'prioritized' = true cannot be combined: the "
                "reservoir decides which entries stay by chance and prioritized replay decides how often each is "
                'drawn, and no variant of the study needs both. Set one of them back (buffer_policy = "fifo" '
                "or prioritized = false)"
            )
        if cfg.samples_relabels:
            keys = 'her = "future"' if cfg.her == "future" else "her_sampling = true"
            raise ConfigError(
                f"{src}: key 'buffer_policy' = \"reservoir\" cannot be combined with {keys}: relabeling at "
                "sampling time needs whole episodes in the buffer, and a reservoir keeps single transitions. Use "
                'buffer_policy = "fifo", or her = "final" with stored copies (her_sampling = false)'
            )
        if cfg.buffer_size % cfg.entries_per_transition:
            raise ConfigError(
                f"{explicit.get('buffer_size') or src}: key 'buffer_size' ({cfg.buffer_size}) must be even with "
                'buffer_policy = "reservoir" and her = "final": the reservoir keeps a transition and its '
                "relabeled copy as one pair of entries. Use an even buffer_size"
            )
    entries_per_episode = cfg.max_episode_steps * cfg.entries_per_transition
    if cfg.buffer_size < entries_per_episode:
        src = explicit.get("buffer_size") or explicit.get("max_episode_steps") or "config"
        raise ConfigError(
            f"{src}: key 'buffer_size' ({cfg.buffer_size}) cannot hold one episode ({entries_per_episode} "
            f"entries with max_episode_steps = {cfg.max_episode_steps} and her = {cfg.her!r}). "
            f"Raise buffer_size to at least {entries_per_episode} or lower max_episode_steps"
        )
    if cfg.batch_size > cfg.buffer_size:
        src = explicit.get("batch_size") or explicit.get("buffer_size") or "config"
        raise ConfigError(
            f"{src}: key 'batch_size' ({cfg.batch_size}) is larger than buffer_size ({cfg.buffer_size}); "
            "lower batch_size or raise buffer_size"
        )
    if cfg.episodes < cfg.eval_interval:
        src = explicit.get("episodes") or explicit.get("eval_interval") or "config"
        raise ConfigError(
            f"{src}: key 'episodes' ({cfg.episodes}) is below one evaluation interval ({cfg.eval_interval}): the run "
            f"would evaluate only the untrained policy. Use episodes >= {cfg.eval_interval} "
            "or lower eval_interval"
        )


def parse_override(text: str) -> tuple[str, Any]:
    """Parse a command-line ``key=value`` (the value in TOML syntax: 3, 0.1, true, "final", [64, 64])."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key=value, e.g. batch_size=128")
    key, _, raw = text.partition("=")
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word such as her=future is a string
    return key, value


def load_config(
    variant: str = design.BASE_VARIANT,
    seed: int = 42,
    overrides: dict[str, Any] | None = None,
    design_overrides: dict[str, Any] | None = None,
) -> RunConfig:
    """Resolve the config of one run: core.toml, the variant's file, then design and CLI overrides."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"seed must be an integer, got {seed!r}")
    if seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed}")
    values: dict[str, Any] = {}
    explicit: dict[str, str] = {}
    files = [design.variant_file(design.BASE_VARIANT)]
    if variant != design.BASE_VARIANT:
        files.append(design.variant_file(variant))
    for i, path in enumerate(files):
        layer = read_variant_file(path)
        if i < len(files) - 1:  # a variant's description is its own, never core's
            layer.pop("description", None)
        values.update(layer)
        if i == len(files) - 1:  # keys a variant inherits from core.toml are not its own choice
            explicit.update({k: str(path) for k in layer})
    for source, layer in (("design override", design_overrides), ("command-line override", overrides)):
        layer = dict(layer or {})
        _check_keys(layer, source)
        layer = {k: _coerce(k, v, source) for k, v in layer.items()}
        values.update(layer)
        explicit.update({k: source for k in layer})
    cfg = RunConfig(variant=variant, seed=seed, **values)
    _check_combinations(cfg, explicit)
    return cfg


def config_from_dict(d: dict[str, Any]) -> RunConfig:
    """Rebuild a :class:`RunConfig` from ``RunConfig.to_dict()`` (e.g. a run.json), validating types."""
    _check_keys({k: v for k, v in d.items() if k not in ("variant", "seed")}, "run.json config")
    vals = {k: _coerce(k, v, "run.json config") for k, v in d.items() if k not in ("variant", "seed")}
    return RunConfig(variant=d["variant"], seed=d["seed"], **vals)
