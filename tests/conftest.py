"""Shared fixtures and the test tiers.

Every test belongs to exactly one tier, a marker registered in pyproject.toml:

- ``unit``: one component against brute force, hand-computed values or its reference (no training run longer
  than a few episodes, no notebook, no subprocess pipeline), and under a minute in all: ``make test-fast`` runs
  this tier alone. A module of unit tests that takes tens of seconds goes to ``pipeline``.
- ``pipeline``: whole runs, notebooks, the CLI in subprocesses, executors, the committed study, the report.
- ``slow``: the long learning test, outside ``make test`` (``make test-slow``).

A test module's tier is declared in :data:`TIERS` by module name, so that the test files themselves carry no
tier marker; a test marked ``slow`` in its file stays ``slow`` only. A module missing from the mapping is
treated as ``pipeline``, so that a new file never slows down the fast tier unnoticed.
"""

from __future__ import annotations

from study import numerics

numerics.pin()  # before the test modules import numpy, torch or mujoco: the session trains as `python -m study`

import pytest  # noqa: E402

UNIT = "unit"
PIPELINE = "pipeline"
SLOW = "slow"

TIERS: dict[str, str] = {
    # data structures and numerics against brute force or their reference implementation
    "test_sumtree": UNIT,
    "test_replay": UNIT,
    "test_future": UNIT,
    "test_per": UNIT,
    "test_sac": UNIT,
    "test_mechanisms": UNIT,
    "test_fastpath": UNIT,
    "test_config": UNIT,
    "test_run_writer": UNIT,
    # statistics on synthetic data
    "test_analysis_stats": UNIT,
    "test_analysis_oscillation": UNIT,
    "test_analysis_verdicts": UNIT,
    "test_analysis_reachability": UNIT,
    "test_analysis_inference": UNIT,
    "test_analysis_markdown": UNIT,
    "test_analysis_noise": UNIT,
    "test_analysis_figures": UNIT,
    "test_analysis_findings": UNIT,
    "test_analysis_primary": UNIT,
    "test_analysis_previous": UNIT,
    "test_analysis_seed_labels": UNIT,
    "test_analysis_stages": UNIT,
    "test_analysis_abstract": UNIT,
    # the documentation's links and tables
    "test_docs": UNIT,
    # unit-level claims too costly for the fast tier: five lockstep agents checked update by update (tens of
    # seconds), and the scheduler with real process pools
    "test_ensemble": PIPELINE,
    "test_schedule": PIPELINE,
    # whole runs, notebooks, subprocesses, executors and the committed study
    "test_analysis_report": PIPELINE,
    "test_analysis_mechanism": PIPELINE,
    "test_analysis_figures_render": PIPELINE,
    "test_analysis_rendering": PIPELINE,
    "test_report_pages": PIPELINE,
    "test_bad_input": PIPELINE,
    "test_bench": PIPELINE,
    "test_committed": PIPELINE,
    "test_designs": PIPELINE,
    "test_group": PIPELINE,
    "test_instruments": PIPELINE,
    "test_pipeline": PIPELINE,
    "test_play": PIPELINE,
    "test_ray": PIPELINE,
    "test_ray_local_address": PIPELINE,
    "test_resume": PIPELINE,
    "test_stages": PIPELINE,
    "test_sb3": PIPELINE,
    "test_train": PIPELINE,
    "test_validation": PIPELINE,
    "test_variants": PIPELINE,
    # the pinned CPU numerics: short runs in subprocesses, and the cross-machine fixture retrained
    "test_numerics": PIPELINE,
}
"""Tier of each test module (file name without ``.py``)."""


def tier_of(module: str) -> str:
    """The tier of the test module ``module``: its entry in :data:`TIERS`, else ``pipeline``."""
    return TIERS.get(module, PIPELINE)


LONGEST_FIRST = (
    "test_pipeline",
    "test_ray",
    "test_ray_local_address",
    "test_resume",
    "test_overwrite",
    "test_bench",
    "test_designs",
    "test_analysis_report",
    "test_analysis_mechanism",
    "test_numerics",
    "test_group",
)
"""The modules that take longest, run first (the others keep their order): with ``pytest -n 2`` (``make test``)
the two workers then finish close together instead of one waiting on a long module started last."""
SHARED_GROUP = {"test_ray_local_address": "test_ray"}
"""Modules that run on one worker with another: both start a local Ray instance on this machine."""
SPREAD = (
    "test_numerics",
    "test_resume",
    "test_analysis_verdicts",
    "test_analysis_mechanism",
    "test_designs",
    "test_group",
    "test_overwrite",
    "test_extending",
    "test_freshness",
    "test_bench",
    "test_arms",
    "test_stages",
)
"""Long modules without a module-scoped fixture: their tests are spread over the workers one by one (each its own
``xdist_group``) instead of the whole module running on one worker, so that no worker waits on one long module."""


def pytest_report_header(config: pytest.Config) -> str:
    """The CPU and the numerics in force, at the top of every run: the pinned checks' result (strict, or an expected
    failure on a vendor not yet verified) is read against the machine that produced it."""
    return f"cpu: {numerics.cpu_description()}; pinned: {numerics.pinned_before_load()}"


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """The CPU again at the end of every run: ``make test`` runs pytest with ``-q``, which drops the header, and a
    log must say on which machine its pinned checks held or were expected failures."""
    terminalreporter.write_line(f"cpu: {numerics.cpu_description()}; pinned: {numerics.pinned_before_load()}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every collected test with its module's tier (unless it is marked ``slow`` already) and with its
    module as its ``xdist_group``, so that ``--dist loadgroup`` keeps a module on one worker (its module-scoped
    fixtures run once), except the modules of :data:`SPREAD`, whose tests are groups of their own; order the
    modules :data:`LONGEST_FIRST`."""
    for item in items:
        module = item.path.stem
        if item.get_closest_marker(SLOW) is None:
            item.add_marker(getattr(pytest.mark, tier_of(module)))
        group = f"{module}::{item.name}" if module in SPREAD else SHARED_GROUP.get(module, module)
        item.add_marker(pytest.mark.xdist_group(group))
    rank = {m: i for i, m in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))


@pytest.fixture(scope="module")
def env():
    """A FetchReach-v4 env with the protocol's 100-step time limit, one per test module.

    The buffer tests step it for at most 20 steps after each ``reset(seed=...)``, so the limit never truncates
    an episode and the transitions are those of any longer limit.
    """
    from study import envs

    e = envs.make_env()
    yield e
    e.close()
