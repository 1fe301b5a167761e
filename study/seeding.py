"""The seeds of a run's fixed test goals: derived from the run seed alone (never from the training streams), so the
evaluation and the analysis that reads its per-goal files agree on which goal each test episode is.

numpy only: the analysis imports it without gymnasium, MuJoCo or torch.
"""

from __future__ import annotations

import numpy as np

TEST_SEED_TAG = 0xE7A1
"""The tag mixed into the run seed for the test goals' stream."""


def test_seeds(run_seed: int, n: int) -> list[int]:
    """The reset seeds ``(n,)`` of a run's ``n`` fixed test episodes, derived from the run seed (not the train
    env's stream)."""
    return [int(s) for s in np.random.SeedSequence([run_seed, TEST_SEED_TAG]).generate_state(n)]
