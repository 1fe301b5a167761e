"""Config loading and validation."""

import dataclasses
import tomllib

import pytest

from study import design
from study.config import ConfigError, RunConfig, load_config, parse_override


def test_core_toml_states_the_protocol_defaults():
    with design.variant_file("core").open("rb") as f:
        core = tomllib.load(f)
    defaults = RunConfig()
    for key, value in core.items():
        if key == "description":
            continue
        expected = getattr(defaults, key)
        assert (list(expected) if isinstance(expected, tuple) else expected) == value, key
    cfg = load_config("core", 42)
    assert cfg.config_hash() == dataclasses.replace(defaults, variant="core").config_hash()
    assert (cfg.episodes, cfg.batch_size, cfg.buffer_size, cfg.her) == (500, 64, 10_000, "final")
    assert cfg.n_evaluations == 26


def test_overrides_apply_and_change_the_hash():
    a = load_config("core", 42)
    b = load_config("core", 42, {"batch_size": 128})
    assert b.batch_size == 128 and a.config_hash() != b.config_hash()
    assert load_config("core", 3).config_hash() != a.config_hash()  # the seed is part of the run's identity


def test_description_is_not_hashed():
    a = load_config("core", 42)
    assert dataclasses.replace(a, description="edited").config_hash() == a.config_hash()


@pytest.mark.parametrize(
    "overrides,needle",
    [
        ({"batch_sise": 64}, "unknown key 'batch_sise'. did you mean 'batch_size'?"),
        ({"batch_size": -64}, "'batch_size' must be an integer >= 1, got -64"),
        ({"batch_size": 6.4}, "'batch_size' must be an integer"),
        ({"gamma": "high"}, "'gamma' must be a number"),
        ({"her": "sometimes"}, "'her' must be one of ['none', 'final', 'future']"),
        ({"learn_alpha": 1}, "'learn_alpha' must be true or false"),
        ({"per_alpha": 0.5}, "only applies to a prioritized buffer"),
        ({"her_k": 8}, "only applies where goals are relabeled at sampling time"),
        ({"episodes": 5}, "below one evaluation interval"),
    ],
)
def test_bad_values_fail_with_a_message_naming_the_key(overrides, needle):
    with pytest.raises(ConfigError) as e:
        load_config("core", 42, overrides)
    assert needle in str(e.value)


def test_unknown_variant_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown variant 'nope'.*Known variants: core"):
        load_config("nope", 42)


def test_misspelled_key_in_a_variant_file_names_the_file(tmp_path, monkeypatch):
    (tmp_path / "core.toml").write_text(design.variant_file("core").read_text())
    (tmp_path / "oops.toml").write_text('description = "x"\nbuffer_sizee = 5\n')
    monkeypatch.setattr(design, "ABLATIONS_DIR", tmp_path)
    with pytest.raises(ConfigError, match=r"oops\.toml: unknown key 'buffer_sizee'. did you mean 'buffer_size'"):
        load_config("oops", 1)


def test_bad_seed():
    with pytest.raises(ConfigError, match="seed must be an integer"):
        load_config("core", "42")  # type: ignore[arg-type]


def test_parse_override_uses_toml_values():
    assert parse_override("batch_size=128") == ("batch_size", 128)
    assert parse_override("learn_alpha=false") == ("learn_alpha", False)
    assert parse_override("her=future") == ("her", "future")
    assert parse_override("hidden_sizes=[64, 64]") == ("hidden_sizes", [64, 64])
    with pytest.raises(ConfigError, match="key=value"):
        parse_override("batch_size")


def test_training_identity_follows_the_training_code_and_nothing_else(tmp_path, monkeypatch):
    """The identity changes with a byte of agents/ or the lock file, not with the README or the report."""
    import shutil

    from study import design
    from study.runs import training_identity

    for rel in (*design.TRAINING_SOURCES, "README.md"):
        src, dst = design.REPO_ROOT / rel, tmp_path / rel
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        elif src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    monkeypatch.setattr(design, "REPO_ROOT", tmp_path)
    first = training_identity()
    assert first == training_identity()
    (tmp_path / "README.md").write_text("edited")
    assert training_identity() == first
    (tmp_path / "agents" / "sac.py").write_text((tmp_path / "agents" / "sac.py").read_text() + "\n# edited\n")
    second = training_identity()
    assert second != first
    (tmp_path / "requirements.lock").write_text((tmp_path / "requirements.lock").read_text() + "\n")
    assert training_identity() not in (first, second)


def test_the_hash_covers_the_contents_of_the_behaviour_entropy_schedule(tmp_path, monkeypatch):
    """Editing a schedule file makes its runs stale: the hash holds the file's sha256, not only its path."""
    from study import design

    (tmp_path / "s.csv").write_text("episode_fraction,entropy\n0,1.0\n1,2.0\n")
    monkeypatch.setattr(design, "REPO_ROOT", tmp_path)
    cfg = dataclasses.replace(load_config("core"), behaviour_entropy_schedule="s.csv")
    before = cfg.config_hash()
    (tmp_path / "s.csv").write_text("episode_fraction,entropy\n0,1.0\n1,2.5\n")
    assert cfg.config_hash() != before
    assert load_config("core").config_hash() == dataclasses.replace(cfg, behaviour_entropy_schedule="").config_hash()


def test_the_hash_covers_the_contents_of_the_alpha_schedule(tmp_path, monkeypatch):
    """A replayed temperature's file is hashed by its bytes, like the behaviour schedule; unset, it hashes as absent."""
    from study import design

    cfg = load_config("wide_collect_core_alpha")
    before = cfg.config_hash()
    for name in ("alpha_core.csv", "entropy_fixed_alpha.csv"):
        (tmp_path / "ablations" / "schedules").mkdir(parents=True, exist_ok=True)
        src = design.REPO_ROOT / "ablations" / "schedules" / name
        (tmp_path / "ablations" / "schedules" / name).write_bytes(src.read_bytes())
    monkeypatch.setattr(design, "REPO_ROOT", tmp_path)
    assert cfg.config_hash() == before
    path = tmp_path / cfg.alpha_schedule
    path.write_text(path.read_text().replace("0.194170438", "0.2"))
    assert cfg.config_hash() != before


def test_the_td3_anneal_and_the_threshold_curriculum_follow_their_episodes():
    """td3_narrow: 0.40 at episode 0, linear to 0.10 by episode 200 of 500, held; reward_curriculum: 5 cm until
    episode 100, linear to 3 cm by 250, held; both by the fraction of a shorter run."""
    narrow = load_config("td3_narrow")
    assert [narrow.exploration_std_at(e) for e in (1, 100, 200, 201, 500)] == pytest.approx(
        [0.3985, 0.25, 0.1, 0.1, 0.1], abs=1e-15
    )
    assert load_config("td3_wide").exploration_std_at(300) == 0.4
    assert load_config("td3_narrow", overrides={"episodes": 300}).exploration_std_at(120) == pytest.approx(0.1)
    cur = load_config("reward_curriculum")
    assert [cur.train_reward_threshold_at(e) for e in (1, 100, 175, 250, 500)] == pytest.approx(
        [0.05, 0.05, 0.04, 0.03, 0.03], abs=1e-15
    )
    assert load_config("reward_40mm").train_reward_threshold_at(7) == 0.04
    assert load_config("core").train_reward_threshold_at(7) is None and load_config("core").exploration_std_at(1) == 0.1
