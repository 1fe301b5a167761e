"""The run-file schema: one registry of every column, read by the writers, the validation, the figures, the
event-aligned analysis, the comparisons and the data dictionary; a column added to it leaves older runs valid."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from agents import DIAGNOSTICS
from study import config, design, schema
from study.analysis import comparisons as cmp
from study.analysis import datadict, figures, load
from study.analysis import events as ev
from study.analysis import stats as st
from study.config import TRAINING_CODE_VERSION, load_config
from study.runs import RunFolder, check_target, validate_run
from study.train import train_run

COMMITTED = ("core", 42)
TINY = {"episodes": 3, "eval_episodes": 4, "eval_interval": 1, "max_episode_steps": 15, "updates_per_episode": 10}
NEW = schema.Column(
    "batch_reward_mean",
    "reward",
    "mean reward of the episode's last sampled batch",
    since=TRAINING_CODE_VERSION + 1,
    title="Batch reward",
    phrase="mean reward of the sampled batch",
    late=13,
    event=7,
    train_panel=7,
    notebook_panel=7,
)
"""A diagnostic the runs of this code do not have, required from the next training-code version on."""


RUN_JSON_KEYS = (
    "variant", "seed", "config", "config_hash", "code_version", "training_identity", "commit", "packages", "machine",
    "numerics", "device", "subnormals_flushed", "status", "wall_s", "timings", "episodes_done", "complete",
)  # fmt: skip
"""The keys of a run.json of our trainer (:func:`study.runs.run_meta`; an sb3 run adds its own two)."""


@pytest.fixture(scope="module")
def current(tmp_path_factory) -> tuple[Path, load.ExpectedRun]:
    """A short core run of :data:`COMMITTED`'s seed trained by this code (before any test extends the schema), and
    what its validation expects."""
    cfg = load_config(*COMMITTED, TINY)
    folder = tmp_path_factory.mktemp("current") / "run"
    train_run(cfg, folder, progress=False)
    return folder, load.ExpectedRun(*COMMITTED, cfg.config_hash(), cfg.n_evaluations)


def as_version_2(src: Path, dest: Path) -> Path:
    """A copy of the run folder ``src`` in version 2's files: only the columns version 2 requires, no per-goal
    file; run.json still says the current version."""
    shutil.copytree(src, dest)
    for registry in (schema.evals(), schema.train()):
        path = dest / registry.name
        pd.read_csv(path)[list(registry.required(2))].to_csv(path, index=False)
    (dest / "eval_goals.csv").unlink()
    return dest


def tidy(folder: Path, variant: str, seed: int, registry: schema.RunFile) -> pd.DataFrame:
    t = load.read_run_csv(folder / registry.name, registry)
    t.insert(0, "seed", seed)
    t.insert(0, "variant", variant)
    return t


@pytest.fixture
def extended(monkeypatch):
    """The schema with :data:`NEW` registered in train.csv, and the trainer computing it (one line)."""
    from study import train as train_mod

    monkeypatch.setitem(schema.FILES, "train.csv", schema.TRAIN.plus(NEW))
    batch_diagnostics = train_mod.batch_diagnostics

    def with_new(batch, episode):
        return batch_diagnostics(batch, episode) | {NEW.name: float(batch.reward.mean())}

    monkeypatch.setattr(train_mod, "batch_diagnostics", with_new)
    return NEW


# -- the registry reproduces the lists the report was built from ------------------------------------------------
def test_the_roles_are_the_lists_the_report_was_built_with():
    t = schema.train()
    assert t.required(2) == (
        "episode", "env_steps", "updates", "train_success", "episode_return", "critic_loss", "actor_loss", "alpha",
        "alpha_loss", "entropy", "mean_q", "buffer_fill", "sample_age_mean", "sample_age_p90", "relabeled_frac",
        "relabeled_reward0_frac", "relabel_goal_dist", "per_weight_mean", "per_weight_max", "per_beta",
    )  # fmt: skip
    assert schema.evals().required(2) == ("episode", "env_steps", "success_rate", "mean_final_distance")
    assert t.role("late") == (
        "alpha", "entropy", "sample_age_mean", "sample_age_p90", "relabeled_frac", "relabel_goal_dist",
        "relabeled_reward0_frac",  # the version-2 runs' late diagnostics, then the instruments'
        "behaviour_entropy", "action_std", "original_reward0_frac", "boundary_frac", "goal_energy_distance",
    )  # fmt: skip
    assert t.role("event") == ("alpha", "entropy", "critic_loss", "mean_q", "sample_age_mean", "relabel_goal_dist")
    assert figures.train_panels() == {
        "alpha": ("Temperature alpha (log scale)", "log"),
        "entropy": ("Policy entropy estimate (nats)", "linear"),
        "critic_loss": ("Critic loss (log scale)", "log"),
        "actor_loss": ("Actor (policy) loss", "linear"),
        "mean_q": ("Mean Q", "linear"),
        "sample_age_mean": ("Mean sampled age (episodes, log)", "log"),
    }
    assert figures.event_titles() == {
        "alpha": "Temperature alpha",
        "entropy": "Policy entropy",
        "critic_loss": "Critic loss",
        "mean_q": "Mean Q",
        "sample_age_mean": "Mean sampled age",
        "relabel_goal_dist": "Relabeled-goal distance",
    }
    assert figures.diagnostic_panels() == (
        ("critic_loss", "critic loss"),
        ("actor_loss", "actor loss"),
        ("alpha", "temperature alpha"),
        ("entropy", "policy entropy (nats)"),
        ("mean_q", "mean Q"),
        ("train_success", "training success"),
    )
    assert t.flagged("finite_when_updating") == (
        "critic_loss",
        "actor_loss",
        "alpha",
        "alpha_loss",
        "entropy",
        "mean_q",
    )
    assert t.flagged("counter") == ("episode", "env_steps", "updates", "buffer_fill")
    names = schema.diagnostic_names()
    assert names["alpha"] == "temperature alpha" and names["buffer_fill"] == "buffer fill (entries)"
    assert names["relabel_goal_dist"] == "relabeled-goal distance to the original goal (m)"
    assert list(schema.weak_diagnostics()) == ["relabel_goal_dist"]


def test_every_diagnostic_the_agents_emit_is_a_registered_train_column():
    assert schema.unregistered(DIAGNOSTICS) == []
    assert schema.unregistered(("critic_loss", "no_such_thing")) == ["no_such_thing"]
    # the temperature is the last update's, the others the mean over the episode's updates
    assert [schema.train().column(n).reduce for n in DIAGNOSTICS].count("last") == 1
    assert schema.train().column("alpha").reduce == "last"


def test_the_new_instruments_are_registered_from_version_3():
    new_train = (
        "behaviour_entropy",
        "action_std",
        "behaviour_std_scale",
        "original_reward0_frac",
        "boundary_frac",
        "goal_energy_distance",
    )
    assert schema.train().since(2) == new_train and schema.train().names[-6:] == new_train
    assert schema.evals().since(2) == ("initial_q",)
    assert schema.eval_goals().names == ("episode", "goal", "final_distance", "min_distance")
    assert schema.eval_goals().required(2) == () and schema.eval_goals().required(3) == schema.eval_goals().names


def test_a_registry_refuses_a_column_twice_and_an_unknown_role():
    with pytest.raises(ValueError, match="registered twice"):
        schema.TRAIN.plus(schema.Column("alpha", "-", "again"))
    with pytest.raises(KeyError, match="unknown role"):
        schema.TRAIN.role("lately")
    with pytest.raises(KeyError, match="not a registered column of train.csv"):
        schema.TRAIN.column("alpah")
    with pytest.raises(ValueError, match="scale must be"):
        schema.Column("x", "-", "x", scale="sqrt")


# -- a committed run stays valid and up to date when the vocabulary grows -----------------------------------------
def test_a_run_lacking_a_newer_column_stays_valid_and_up_to_date(current, extended):
    folder, exp = current
    assert extended.name not in pd.read_csv(folder / "train.csv", nrows=0).columns
    assert validate_run(folder, exp.config_hash, exp.n_evaluations) == []
    meta = RunFolder(folder).read_meta()
    assert RunFolder(folder).is_up_to_date(meta["config_hash"], TRAINING_CODE_VERSION)
    assert check_target(folder, meta["config_hash"], TRAINING_CODE_VERSION) is False  # nothing to train


def test_a_column_required_by_the_runs_version_must_be_there(current, tmp_path):
    """The run in version 2's files, recorded as version 3, lacks what version 3 requires."""
    assert TRAINING_CODE_VERSION >= 3
    folder = as_version_2(current[0], tmp_path / "run")
    meta = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps(meta | {"code_version": 3}))
    problems = validate_run(folder, meta["config_hash"], None)
    assert any(p.startswith("evals.csv lacks columns ['initial_q']") for p in problems), problems
    assert any("train.csv lacks columns ['behaviour_entropy', 'action_std'" in p for p in problems), problems
    assert "eval_goals.csv is missing" in problems


def edit_header(folder: Path, fn) -> None:
    lines = (folder / "train.csv").read_text().splitlines()
    rows = [fn(line.split(","), i) for i, line in enumerate(lines)]
    (folder / "train.csv").write_text("".join(",".join(r) + "\n" for r in rows))


def test_an_unregistered_or_misplaced_column_is_refused(current, monkeypatch, tmp_path):
    """On a run of version 2 (validated as version 2): an unknown column is refused; a column registered from a
    later version is accepted at its place and refused elsewhere."""
    folder, exp = as_version_2(current[0], tmp_path / "run"), current[1]
    meta = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps(meta | {"code_version": 2}))
    monkeypatch.setattr(config, "TRAINING_CODE_VERSION", 2)
    assert validate_run(folder, exp.config_hash, exp.n_evaluations) == []
    kept = (folder / "train.csv").read_text()
    edit_header(folder, lambda cells, i: [*cells, "surprise" if i == 0 else "1"])
    (problem,) = validate_run(folder, exp.config_hash, exp.n_evaluations)
    assert "train.csv has unexpected columns ['surprise']" in problem and "study/schema.py" in problem
    # a registered optional column is accepted at its place, refused elsewhere
    (folder / "train.csv").write_text(kept)
    edit_header(folder, lambda cells, i: [*cells, "boundary_frac" if i == 0 else ""])
    assert validate_run(folder, exp.config_hash, exp.n_evaluations) == []
    edit_header(folder, lambda cells, i: [cells[-1], *cells[:-1]])
    (problem,) = validate_run(folder, exp.config_hash, exp.n_evaluations)
    assert "train.csv has its columns in another order" in problem


# -- an analysis that needs the newer column skips, and names, the runs without it ---------------------------------
def test_a_new_diagnostic_is_written_validated_skipped_where_missing_and_drawn(current, extended, tmp_path):
    cfg = load_config("core", 3, TINY)
    out = tmp_path / "new"
    train_run(cfg, out, progress=False)
    header = tuple(pd.read_csv(out / "train.csv", nrows=0).columns)
    assert header == schema.train().names and header[-1] == extended.name  # written, last, in schema order
    train_new = pd.read_csv(out / "train.csv")
    updated = train_new["updates"].diff().fillna(train_new["updates"]) > 0
    assert train_new.loc[updated, extended.name].notna().all() and updated.any()
    assert train_new.loc[~updated, extended.name].isna().all()  # no batch, no value: an empty cell
    assert validate_run(out, cfg.config_hash(), cfg.n_evaluations) == []
    assert list(json.loads((out / "run.json").read_text())) == sorted(RUN_JSON_KEYS)  # written with sorted keys

    folder = current[0]  # trained before the schema grew: it lacks the new column
    frames = [tidy(folder, *COMMITTED, schema.train()), tidy(out, "core", 3, schema.train())]
    train = load.stack_runs(frames, schema.train())
    assert list(train.columns) == ["variant", "seed", *schema.train().names]
    assert load.runs_lacking(train, extended.name) == [COMMITTED]
    kept, skipped = load.with_column(train, extended.name, "the batch-reward analysis")
    assert set(zip(kept["variant"], kept["seed"], strict=True)) == {("core", 3)}
    assert skipped.runs == (COMMITTED,)
    assert str(skipped) == (
        "the batch-reward analysis needs the column 'batch_reward_mean', which 1 runs lack: core seed 42"
    )
    assert load.with_column(kept, extended.name, "x") == (kept, None)

    # the analysis lists take it up: late means, event windows, figure panels, the data dictionary
    assert extended.name in cmp.late_means(train, schema.train().role("late")).columns
    assert figures.train_panels()[extended.name] == ("Batch reward", "linear")
    series = st.training_series(train, schema.train().role("train_panel"), 1)
    fig = figures.fig_training(series, ["core"], {"core": "#000000"}, 1)
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert len(titles) == 7 and titles[-1] == "Batch reward" and len(fig.axes) == 9  # three rows of three
    plt.close(fig)
    axes = figures.plot_diagnostics(train_new)
    assert [ax.get_title() for ax in np.ravel(axes) if ax.get_title()][-1] == "mean reward of the sampled batch"
    plt.close("all")
    with pytest.raises(ValueError, match="draws 7 panels but was given 6 axes"):
        figures.plot_diagnostics(train_new, plt.subplots(2, 3)[1])
    plt.close("all")
    late_docs = datadict.file_columns("late_diagnostics.csv")
    assert late_docs[extended.name] == ("reward", "mean reward of the episode's last sampled batch")
    datadict.check_documented("late_diagnostics.csv", cmp.late_means(train, schema.train().role("late")))
    assert cmp.DIAGNOSTIC_NAMES.get("alpha") == "temperature alpha"
    assert schema.diagnostic_names()[extended.name] == "mean reward of the sampled batch"
    assert schema.manipulation_diagnostics()[-1] == extended.name


def test_the_data_dictionary_documents_the_run_columns_a_report_csv_holds(tmp_path):
    evaluations = pd.DataFrame(columns=["variant", "seed", "episode", "env_steps", "success_rate"])
    datadict.write_readme(tmp_path / "README.md", ["evaluations.csv"], {"evaluations.csv": list(evaluations.columns)})
    text = (tmp_path / "README.md").read_text()
    assert "`success_rate`" in text and "`initial_q`" not in text and "`mean_final_distance`" not in text
    held = {"evaluations.csv": list(evaluations.assign(initial_q=1.0).columns)}
    datadict.write_readme(tmp_path / "README.md", ["evaluations.csv"], held)
    assert "`initial_q`" in (tmp_path / "README.md").read_text()


# -- the comparisons file may name only registered manipulation diagnostics ----------------------------------------
def test_a_comparison_naming_an_unregistered_diagnostic_is_refused(tmp_path, monkeypatch):
    path = tmp_path / "comparisons.toml"
    text = (design.DESIGNS_DIR / "comparisons.toml").read_text()
    path.write_text(text.replace('moved = ["entropy"]', 'moved = ["entropy", "batch_reward_mean"]', 1))
    with pytest.raises(design.DesignError) as err:
        design.read_comparisons(path)
    msg = str(err.value)
    assert str(path) in msg and "(auto_alpha_high vs core)" in msg
    assert "moved diagnostic 'batch_reward_mean'" in msg and "known: alpha, entropy, sample_age_mean" in msg
    # registered as a late-mean column, the same file reads
    monkeypatch.setitem(schema.FILES, "train.csv", schema.TRAIN.plus(NEW))
    declared, _, _ = design.read_comparisons(path)
    assert ("entropy", "batch_reward_mean") in {c.moved for c in declared}


def test_a_held_tolerance_of_an_unregistered_diagnostic_is_refused(tmp_path):
    path = tmp_path / "comparisons.toml"
    text = (design.DESIGNS_DIR / "comparisons.toml").read_text()
    path.write_text(text.replace("entropy = 0.5 ", "entropyy = 0.5 ", 1))
    with pytest.raises(design.DesignError, match=r"held_tolerance diagnostic 'entropyy' \(did you mean 'entropy'"):
        design.read_comparisons(path)


# -- event-aligned windows on a constructed run ---------------------------------------------------------------------
def test_event_windows_align_the_diagnostics_on_each_evaluation_of_the_window():
    eps = np.arange(0, 201, 20)
    x = np.array([0.0, 0.5, 0.95, 0.95, 0.95, 0.95, 0.8, 0.95, 0.95, 0.95, 0.95])  # a drop of 0.15 at episode 120
    late = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 0.95, 0.95, 0.6, 0.95, 0.95, 0.95])  # reaches 0.9 after the window opens
    evals = pd.concat(
        [
            pd.DataFrame({"variant": "a", "seed": 1, "episode": eps, "success_rate": x}),
            pd.DataFrame({"variant": "a", "seed": 2, "episode": eps, "success_rate": late}),
        ]
    )
    episode = np.arange(1, 201)
    train = pd.concat(
        [
            pd.DataFrame({"variant": "a", "seed": s, "episode": episode, "alpha": episode * 1.0}).assign(
                entropy=np.where(episode % 2 == 0, 1.0, -1.0)
            )
            for s in (1, 2)
        ]
    )
    w = ev.event_windows(evals, train, (60, 200))
    assert set(w["seed"]) == {1}  # the run not converged by the window's start has no events
    assert set(w["diagnostic"]) == {"alpha", "entropy"}  # the schema's event columns that train has
    assert sorted(w["eval_episode"].unique()) == [80, 100, 120, 140, 160, 180, 200]  # from the window's second on
    drops = w[w["is_drop"]]
    assert set(drops["eval_episode"]) == {120} and np.allclose(drops["drop_size"], 0.15)
    a = w[(w["diagnostic"] == "alpha") & (w["eval_episode"] == 120)].sort_values("lag")
    assert a["lag"].tolist() == list(range(-ev.BEFORE, ev.AFTER + 1))
    assert np.array_equal(a["value"].to_numpy(), 120.0 + a["lag"].to_numpy())
    ref = np.arange(41, 201, dtype=float)  # the window's training episodes: after 60 - one interval, up to 200
    assert np.allclose(a["z"], (a["value"] - ref.mean()) / ref.std(ddof=1))
    end = w[(w["diagnostic"] == "alpha") & (w["eval_episode"] == 200)]
    assert end.loc[end["lag"] > 0, "value"].isna().all() and end.loc[end["lag"] <= 0, "value"].notna().all()
    only = ev.event_windows(evals, train, (60, 200), columns=("entropy", "not_logged"))
    assert set(only["diagnostic"]) == {"entropy"}
    e = only[only["eval_episode"] == 100].set_index("lag")["z"]
    assert np.isclose(e[0], 1.0 / np.std(np.where(ref % 2 == 0, 1.0, -1.0), ddof=1))
