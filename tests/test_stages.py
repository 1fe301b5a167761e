"""The pipeline stages the report reads: the manifest of usable runs, fresh goals, rollouts, reachability.

Each is incremental like the runs (an entry is recomputed only when its run's config hash or training-code
version changed) and never trains."""

from __future__ import annotations

import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study import envs, schedule, stages
from study.analysis.load import current_manifest, load_stage_outputs, load_study
from study.config import TRAINING_CODE_VERSION


@pytest.fixture
def study(tmp_path, monkeypatch):
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(tmp_path, variants=("core", "large_buffer"), seeds=(3, 10))
    sy.write_study(d)
    for v, s in d.runs():
        (d.run_dir(v, s) / "actor.safetensors").write_bytes(b"not read: fresh_goal_row is replaced")
    return d


def test_fresh_goals_are_not_the_fixed_test_goals():
    fresh = stages.fresh_seeds(42, 200)
    assert len(fresh) == 200 and not set(fresh) & set(envs.test_seeds(42, 200))
    assert fresh == stages.fresh_seeds(42, 200) and fresh != stages.fresh_seeds(3, 200)


def test_fresh_goal_stage_is_incremental(study, monkeypatch):
    calls = []

    def fake(run, factor=stages.FRESH_FACTOR):
        calls.append((run.variant, run.seed))
        return {
            "variant": run.variant,
            "seed": run.seed,
            "config_hash": run.config_hash,
            "code_version": run.code_version,
            "fresh_episodes": 10,
            "fresh_successes": 9,
            "fresh_success_rate": 0.9,
            "fresh_mean_final_distance": 0.02,
        }

    monkeypatch.setattr(stages, "fresh_goal_row", fake)
    quiet = lambda msg: None  # noqa: E731
    table = stages.run_fresh_goals(study, log=quiet)
    assert len(calls) == 4 and len(table) == 4
    assert list(zip(table["variant"], table["seed"], strict=True)) == study.runs()  # design order
    stages.run_fresh_goals(study, log=quiet)
    assert len(calls) == 4  # nothing changed: nothing recomputed
    path = stages.fresh_goals_path(study)
    df = pd.read_csv(path, dtype={"config_hash": str})
    df.loc[0, "config_hash"] = "0000000000000000"  # the run it came from was another config: stale
    df.drop(index=3).to_csv(path, index=False)  # and one row missing
    stages.run_fresh_goals(study, log=quiet)
    assert calls[4:] == [study.runs()[0], study.runs()[3]]


def test_fresh_goals_in_parallel_give_the_table_of_one_process(tmp_path):
    """Two worker processes play two tiny runs' actors: the rows are what one process writes."""
    from study.train import train_run

    tiny = {"episodes": 1, "eval_episodes": 2, "eval_interval": 1, "max_episode_steps": 10}
    d = sy.synthetic_design(tmp_path, variants=("core",), seeds=(3, 10), overrides=tiny)
    for seed in d.seeds:
        train_run(schedule.run_config(d, "core", seed), d.run_dir("core", seed), progress=False)
    quiet = lambda msg: None  # noqa: E731
    parallel = stages.run_fresh_goals(d, factor=3, log=quiet, jobs=2)
    stages.fresh_goals_path(d).unlink()
    alone = stages.run_fresh_goals(d, factor=3, log=quiet, jobs=1)
    assert len(parallel) == 2 and (parallel["fresh_episodes"] == 6).all()
    pd.testing.assert_frame_equal(parallel, alone)


def test_stage_rows_of_other_runs_are_not_read(study, monkeypatch):
    stages.run_manifest(study, log=lambda m: None)
    data = load_study(study)
    rows = pd.DataFrame(
        [
            {c: 0 for c in stages.FRESH_COLUMNS}
            | {
                "variant": "core",
                "seed": 3,
                "config_hash": data.runs["config_hash"].iloc[0],
                "code_version": TRAINING_CODE_VERSION,
            },
            {c: 0 for c in stages.FRESH_COLUMNS}
            | {"variant": "core", "seed": 10, "config_hash": "stale", "code_version": TRAINING_CODE_VERSION},
        ]
    )
    rows.to_csv(stages.fresh_goals_path(study), index=False)
    got = load_stage_outputs(study, data).fresh
    assert list(zip(got["variant"], got["seed"], strict=True)) == [("core", 3)]


def test_manifest_lets_the_report_read_files_only(study):
    assert current_manifest(study) is None  # not written yet: load_study validates the runs itself
    m = stages.run_manifest(study, log=lambda m: None)
    assert (m["status"] == "usable").all()
    assert current_manifest(study) is not None
    folder = study.run_dir("core", 3)
    ev = pd.read_csv(folder / "evals.csv")
    ev.iloc[:-1].to_csv(folder / "evals.csv", index=False)  # a damaged run after the manifest was written
    assert current_manifest(study) is None
    data = load_study(study, allow_partial=True)  # validated again, in process
    assert [(p.variant, p.seed, p.status) for p in data.problems] == [("core", 3, "rejected")]
    m = stages.run_manifest(study, log=lambda m: None).set_index(["variant", "seed"])
    assert m.loc[("core", 3), "status"] == "rejected" and "evaluations" in m.loc[("core", 3), "reasons"]
    assert [(p.variant, p.seed) for p in load_study(study, allow_partial=True).problems] == [("core", 3)]


def test_rollouts_without_a_shipped_policy_compute_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(tmp_path, variants=("core",), seeds=(3,), rollout_seed=3)
    sy.write_study(d)  # synthetic runs ship no actor
    assert stages.run_rollouts(d, log=lambda m: None).empty


def test_unknown_stage_is_refused(study):
    from study.config import ConfigError

    with pytest.raises(ConfigError, match="unknown stage"):
        stages.run_stages(study, only=("reachability", "nope"))


def test_reachability_on_a_few_goals_and_its_reuse(study, monkeypatch):
    goals = stages.reachability(n_goals=4, steps=50)
    assert list(goals.columns) == list(stages.REACH_COLUMNS)
    assert (goals.groupby("config").size() == 4).all()
    v4 = goals[~goals["config"].str.startswith("v3_reset")]  # v3's own slide leaves most goals out of reach
    assert v4["reached"].all() and (v4["min_distance"] < 0.05).all()
    assert goals.loc[goals["config"] == "v3_reset_paper_slide", "reached"].all()
    stock, slide = goals[goals.config == "stock"], goals[goals.config == "paper_slide"]
    assert (stock["goal_x"].to_numpy() != slide["goal_x"].to_numpy()).all()  # the slide moved the robot
    monkeypatch.setattr(stages, "reachability", lambda n, steps: goals.assign(goal_x=-1.0))
    first = stages.run_reachability(study, n_goals=4, steps=50, log=lambda m: None)
    assert (first["goal_x"] == -1.0).all()
    monkeypatch.setattr(stages, "reachability", lambda n, steps: pytest.fail("recomputed an unchanged table"))
    assert (stages.run_reachability(study, n_goals=4, steps=50, log=lambda m: None)["goal_x"] == -1.0).all()


def test_a_shipped_policy_on_fresh_goals(tmp_path):
    """A freshly trained tiny core run's shipped actor played on ten fresh goals (the stage plays 1,000 per run)."""
    from study.config import load_config
    from study.play import play
    from study.train import train_run

    folder = tmp_path / "core" / "seed-42"
    cfg = load_config("core", 42, {"episodes": 4, "eval_interval": 2, "eval_episodes": 3, "updates_per_episode": 2})
    train_run(cfg, folder, progress=False)
    assert (folder / "actor.safetensors").exists(), f"{folder} has no shipped policy"
    res = play(folder, seeds=stages.fresh_seeds(42, 10))
    assert len(res.seeds) == 10 and 0 <= res.success_rate <= 1
    assert res.seeds != envs.test_seeds(42, 10)


def test_v3_reset_rebuilt_on_v4_leaves_the_base_at_the_origin_and_the_goals_where_v4_samples_them():
    """v3's described state (gymnasium-robotics issue 251, Gymnasium issue 1262): after reset the base slides are 0
    while the goal distribution is v4's; the paper's slide moves the goals, not the base after reset."""
    v4 = stages.reach_goals(6, None, steps=30)
    v3 = stages.reach_goals(6, None, steps=30, v3_reset=True)
    fix = stages.reach_goals(6, envs.PAPER_SLIDE, steps=30, v3_reset=True)
    assert v4["base_x"].to_numpy() == pytest.approx([0.4049] * 6, abs=1e-3)
    assert v4["base_y"].to_numpy() == pytest.approx([0.48] * 6, abs=1e-3)
    assert (v3[["base_x", "base_y", "base_z"]].abs().to_numpy() < 1e-9).all()
    assert (fix[["base_x", "base_y", "base_z"]].abs().to_numpy() < 1e-9).all()
    # the same seeded goal draws: v3 samples its goals around v4's initial gripper position
    for c in ("goal_x", "goal_y", "goal_z"):
        assert v3[c].to_numpy() == pytest.approx(v4[c].to_numpy())
    # the paper's slide (-0.2, 0.2) puts the setup's gripper, and so the goals, 0.605 m nearer in x, 0.28 m in y
    shift = (v4[["goal_x", "goal_y"]].to_numpy() - fix[["goal_x", "goal_y"]].to_numpy()).mean(axis=0)
    assert list(shift) == pytest.approx([0.6049, 0.28], abs=0.01)
    # from the origin most of v4's goals are out of the arm's reach within 30 steps; with the slide they are not
    assert v3["reached"].mean() < 0.5 and fix["reached"].all() and v4["reached"].all()
