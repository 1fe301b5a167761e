"""The vocabulary of the run files: every column of ``evals.csv``, ``train.csv`` and ``eval_goals.csv``, once.

Each column is a :class:`Column`: its name, unit and meaning, the training-code version from which a run's file
must hold it (``since``), what the figures and the text call it, and the roles it plays in the analysis. A
:class:`RunFile` lists the columns of one file in the order they are written. Everything else reads this module:
the writers (:mod:`study.train`, :mod:`study.sb3`) write every registered column in order (a column the running
code does not fill is an empty cell), :func:`study.runs.validate_run` accepts a file that holds, in this order,
every column its run's training-code version requires and only registered ones, and the figures, the
event-aligned analysis, the manipulation checks and the data dictionary take their lists from the roles.

Adding a diagnostic to train.csv is one :class:`Column` in :data:`TRAIN` (with ``since`` = the training-code
version from which every run has it, so that older runs stay valid) and the line that computes it: a per-update
value of the agent is a name in ``agents.sac.DIAGNOSTICS`` and one entry in each agent's update; a per-episode
value is one entry of the row built in :mod:`study.train`. The roles are numbered: a role's list is its columns
in the order of their numbers (ties in file order); a new column takes the next number.

The module imports nothing of the study, so that the agents' trainers, the run folders and the analysis can all
read it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Literal

Scale = Literal["linear", "log"]
ROLES = ("late", "event", "train_panel", "notebook_panel")
"""The numbered roles of a column (its place in each list; None: not in it):

- ``late``: averaged over each run's last training episodes (the late-diagnostics table); a comparison's
  ``moved`` and ``held`` diagnostics (the manipulation checks) must be late columns;
- ``event``: a panel of the event-aligned figure and a row of the event-aligned table;
- ``train_panel``: a panel of the report's training-diagnostics figure;
- ``notebook_panel``: a panel of the train and ablation notebooks' diagnostics figure."""


@dataclass(frozen=True)
class Column:
    """One column of a run file.

    ``reduce`` says how a per-update value of the agent becomes the episode's row: the mean over the episode's
    updates or the value of its last update.
    """

    name: str
    unit: str
    meaning: str
    since: int = 1
    """The training-code version from which a run's file must hold this column."""
    title: str = ""
    """Capitalized, short: a figure's panel title (the event-aligned figure)."""
    panel_title: str = ""
    """The training-diagnostics figure's panel title (defaults to ``title``)."""
    phrase: str = ""
    """Lower case, for sentences, table headers and the notebooks' panels."""
    scale: Scale = "linear"
    late: int | None = None
    event: int | None = None
    train_panel: int | None = None
    notebook_panel: int | None = None
    finite_when_updating: bool = False
    """Must be finite in every episode that ran gradient updates (the losses); the divergence guard's list."""
    counter: bool = False
    """Holds whole numbers in every row."""
    weak: str = ""
    """Why this diagnostic's manipulation check is a weak stand-in for the quantity a hypothesis names."""
    reduce: Literal["mean", "last"] = "mean"

    def __post_init__(self) -> None:
        if self.scale not in ("linear", "log"):
            raise ValueError(f"column {self.name!r}: scale must be 'linear' or 'log', not {self.scale!r}")
        if self.reduce not in ("mean", "last"):
            raise ValueError(f"column {self.name!r}: reduce must be 'mean' or 'last', not {self.reduce!r}")

    @property
    def label(self) -> str:
        """The title of the training-diagnostics panel."""
        return self.panel_title or self.title


@dataclass(frozen=True)
class RunFile:
    """The columns of one run file, in the order they are written."""

    name: str
    columns: tuple[Column, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.columns]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{self.name}: columns {dup} are registered twice")

    def __iter__(self) -> Iterator[Column]:
        return iter(self.columns)

    def __contains__(self, name: object) -> bool:
        return any(c.name == name for c in self.columns)

    @property
    def names(self) -> tuple[str, ...]:
        """Every registered column, in file order: the header the current code writes."""
        return tuple(c.name for c in self.columns)

    def column(self, name: str) -> Column:
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(f"{name!r} is not a registered column of {self.name} (known: {', '.join(self.names)})")

    def required(self, version: int) -> tuple[str, ...]:
        """The columns a run of training-code ``version`` must hold, in file order."""
        return tuple(c.name for c in self.columns if c.since <= version)

    def since(self, version: int) -> tuple[str, ...]:
        """The columns first required from training-code ``version`` on (optional in older runs)."""
        return tuple(c.name for c in self.columns if c.since > version)

    def role(self, role: str) -> tuple[str, ...]:
        """The columns of one of :data:`ROLES`, in the order of their numbers (ties in file order)."""
        if role not in ROLES:
            raise KeyError(f"unknown role {role!r} (known: {', '.join(ROLES)})")
        ranked = [(getattr(c, role), i, c.name) for i, c in enumerate(self.columns) if getattr(c, role) is not None]
        return tuple(name for _, _, name in sorted(ranked))

    def flagged(self, flag: str) -> tuple[str, ...]:
        """The columns with a true ``flag`` (``finite_when_updating``, ``counter``), in file order."""
        return tuple(c.name for c in self.columns if getattr(c, flag))

    def plus(self, *columns: Column) -> RunFile:
        """This file with ``columns`` appended (a temporary registry, e.g. in a test)."""
        return replace(self, columns=(*self.columns, *columns))


# -- evals.csv: one row per evaluation --------------------------------------------------------------------------
EVALS = RunFile(
    "evals.csv",
    (
        Column(
            "episode",
            "episodes",
            "training episodes completed when the evaluation ran (0 = untrained)",
            counter=True,
        ),
        Column("env_steps", "steps", "environment steps of training so far", counter=True),
        Column(
            "success_rate",
            "fraction",
            "share of the fixed test episodes that succeed at their final step",
            phrase="success rate",
        ),
        Column(
            "mean_final_distance",
            "m",
            "mean distance between gripper and goal at the final step of the test episodes",
            phrase="mean final distance to goal (m)",
        ),
        Column(
            "initial_q",
            "-",
            "the critics' mean Q (both twin critics averaged, as mean_q) of the deterministic policy's action at "
            "the first state of each test episode, averaged over the test episodes",
            since=3,
            title="Initial Q",
            phrase="initial Q of the evaluated policy",
        ),
    ),
)

# -- train.csv: one row per training episode --------------------------------------------------------------------
TRAIN = RunFile(
    "train.csv",
    (
        Column("episode", "episodes", "training episode (1 = the first)", counter=True),
        Column("env_steps", "steps", "environment steps of training so far", counter=True),
        Column("updates", "updates", "gradient updates so far", counter=True),
        Column(
            "train_success",
            "bool",
            "the collected episode succeeded at its final step (1) or not (0)",
            phrase="training success",
            notebook_panel=6,
        ),
        Column("episode_return", "reward", "sum of the collected episode's rewards (0 = success, -1 = failure)"),
        Column(
            "critic_loss",
            "-",
            "mean over the episode's updates of the twin critics' summed mean squared TD errors",
            title="Critic loss",
            panel_title="Critic loss (log scale)",
            phrase="critic loss",
            scale="log",
            event=3,
            train_panel=3,
            notebook_panel=1,
            finite_when_updating=True,
        ),
        Column(
            "actor_loss",
            "-",
            "mean over the episode's updates of the actor loss (alpha log pi - min Q)",
            title="Actor loss",
            panel_title="Actor (policy) loss",
            phrase="actor loss",
            train_panel=4,
            notebook_panel=2,
            finite_when_updating=True,
        ),
        Column(
            "alpha",
            "-",
            "temperature alpha",
            title="Temperature alpha",
            panel_title="Temperature alpha (log scale)",
            phrase="temperature alpha",
            scale="log",
            late=1,
            event=1,
            train_panel=1,
            notebook_panel=3,
            finite_when_updating=True,
            reduce="last",
        ),
        Column(
            "alpha_loss",
            "-",
            "mean over the episode's updates of the temperature loss",
            title="Temperature loss",
            phrase="temperature loss",
            finite_when_updating=True,
        ),
        Column(
            "entropy",
            "nats",
            "policy entropy estimate",
            title="Policy entropy",
            panel_title="Policy entropy estimate (nats)",
            phrase="policy entropy (nats)",
            late=2,
            event=2,
            train_panel=2,
            notebook_panel=4,
            finite_when_updating=True,
        ),
        Column(
            "mean_q",
            "-",
            "mean over the episode's updates of the critics' Q at the batch's actions",
            title="Mean Q",
            phrase="mean Q",
            event=4,
            train_panel=5,
            notebook_panel=5,
            finite_when_updating=True,
        ),
        Column(
            "buffer_fill",
            "entries",
            "entries in the replay buffer after the episode",
            phrase="buffer fill (entries)",
            counter=True,
        ),
        Column(
            "sample_age_mean",
            "episodes",
            "mean age of the sampled buffer entries",
            title="Mean sampled age",
            panel_title="Mean sampled age (episodes, log)",
            phrase="mean sampled age (episodes)",
            scale="log",
            late=3,
            event=5,
            train_panel=6,
        ),
        Column(
            "sample_age_p90",
            "episodes",
            "90th percentile of the sampled entries' age",
            phrase="90th percentile of sampled age (episodes)",
            late=4,
        ),
        Column(
            "relabeled_frac",
            "fraction",
            "share of sampled transitions that carry a relabeled goal",
            phrase="relabeled share of sampled batches",
            late=5,
        ),
        Column(
            "relabeled_reward0_frac",
            "fraction",
            "share of relabeled samples with reward 0 (success)",
            phrase="relabeled samples with reward 0",
            late=7,
        ),
        Column(
            "relabel_goal_dist",
            "m",
            "mean distance between the relabeled goal and the episode's original goal",
            title="Relabeled-goal distance",
            phrase="relabeled-goal distance to the original goal (m)",
            late=6,
            event=6,
            weak=(
                "weak: the relabeled goal's distance to the original goal is about 3 cm under both 'final' and "
                "'future' once the arm holds the goal; what H2 names, the distance between the relabeled goals and "
                "the env's goal distribution, is not logged by these runs"
            ),
        ),
        Column(
            "per_weight_mean",
            "-",
            "mean importance-sampling weight of the last batch (prioritized replay; empty otherwise)",
        ),
        Column("per_weight_max", "-", "largest importance-sampling weight of the last batch (prioritized replay)"),
        Column("per_beta", "-", "importance-sampling exponent beta of the last batch (prioritized replay)"),
        # -- required from training-code version 3 on --------------------------------------------------------
        Column(
            "behaviour_entropy",
            "nats",
            "-mean over the episode's collected steps of log pi_behaviour(a_t | s_t), for the distribution "
            "actually sampled (empty when a step's action was random)",
            since=3,
            late=8,
            title="Behaviour entropy",
            phrase="behaviour entropy (nats)",
        ),
        Column(
            "action_std",
            "action units",
            "std over the episode's steps of the collected actions per position dimension, averaged over the three",
            since=3,
            late=9,
            title="Action std",
            phrase="std of the collected actions",
        ),
        Column(
            "behaviour_std_scale",
            "factor",
            "the pre-tanh std multiplier of the episode's behaviour (1 where the variant does not scale it)",
            since=3,
            title="Behaviour std scale",
            phrase="behaviour std scale",
        ),
        Column(
            "original_reward0_frac",
            "fraction",
            "in the episode's last batch, the share of reward-0 rows among the rows that keep their original goal",
            since=3,
            late=10,
            title="Original-goal reward-0 share",
            phrase="original-goal samples with reward 0",
        ),
        Column(
            "boundary_frac",
            "fraction",
            "in the episode's last batch, the share of rows whose achieved goal at t+1 (the one the reward is "
            "computed from) lies 3-7 cm (both ends included) from the goal the row is trained on (original or "
            "relabeled)",
            since=3,
            late=11,
            title="Boundary share",
            phrase="share of sampled rows 3-7 cm from their goal",
        ),
        Column(
            "goal_energy_distance",
            "m",
            "energy distance 2E|X-Y| - E|X-X'| - E|Y-Y'| (V-statistic) between the last batch's relabeled goals and "
            "1,000 goals of the env's own goal distribution drawn once per run (study/instruments.py); empty when "
            "no row is relabeled",
            since=3,
            late=12,
            title="Goal energy distance",
            phrase="energy distance of the relabeled goals to the env's goals (m)",
        ),
    ),
)

# -- eval_goals.csv: one row per (evaluation, test goal) ----------------------------------------------------------
EVAL_GOALS = RunFile(
    "eval_goals.csv",
    (
        Column("episode", "episodes", "the evaluation's training episode (as in evals.csv)", since=3, counter=True),
        Column("goal", "-", "test episode index (0 .. eval_episodes - 1)", since=3, counter=True),
        Column("final_distance", "m", "gripper-goal distance at the test episode's final step", since=3),
        Column(
            "min_distance",
            "m",
            "minimum gripper-goal distance over the states after each of the test episode's steps (the final one "
            "included, the reset state not)",
            since=3,
        ),
    ),
)

FILES: dict[str, RunFile] = {f.name: f for f in (EVALS, TRAIN, EVAL_GOALS)}
"""Every run file's registry by file name. Readers look a file up here at call time (``FILES["train.csv"]``),
so that a registry extended for a test (``monkeypatch.setitem(FILES, "train.csv", TRAIN.plus(...))``) reaches
every writer, validator, figure and table."""


def run_file(name: str) -> RunFile:
    """The registry of run file ``name`` (``evals.csv``, ``train.csv``, ``eval_goals.csv``)."""
    try:
        return FILES[name]
    except KeyError:
        raise KeyError(f"{name!r} is not a registered run file (known: {', '.join(FILES)})") from None


def train() -> RunFile:
    """The registry of train.csv now in force."""
    return FILES["train.csv"]


def evals() -> RunFile:
    """The registry of evals.csv now in force."""
    return FILES["evals.csv"]


def eval_goals() -> RunFile:
    """The registry of eval_goals.csv now in force."""
    return FILES["eval_goals.csv"]


def unregistered(names: tuple[str, ...] | list[str], file: str = "train.csv") -> list[str]:
    """The names among ``names`` that are not registered columns of ``file`` (e.g. an agent's diagnostics)."""
    registry = run_file(file)
    return [n for n in names if n not in registry]


def manipulation_diagnostics() -> tuple[str, ...]:
    """The train.csv columns a comparison may name as ``moved`` or ``held``: the late-mean columns."""
    return train().role("late")


def diagnostic_names() -> dict[str, str]:
    """Every train.csv column with a phrase -> that phrase (the text's name for a diagnostic)."""
    return {c.name: c.phrase for c in train() if c.phrase}


def weak_diagnostics() -> dict[str, str]:
    """The train.csv columns whose manipulation check is a weak stand-in -> why."""
    return {c.name: c.weak for c in train() if c.weak}


# -- output tables of the report ------------------------------------------------------------------------------
# The report's output tables (report/data/*.csv: columns with unit, meaning and format) are registered below.
