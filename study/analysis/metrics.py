"""The oscillation metrics of the study, declared once: name, unit, the direction in which a run is steadier, how
each is computed from a segment of a run's success curve, and the label the report gives it. The comparisons test
:data:`TESTED` (the primary first), the data dictionary documents their columns from here, and the report labels
them from here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    """One oscillation metric of a segment of a run's success curve ``x (n_points,)``."""

    name: str
    unit: str
    steadier: str
    """'lower': a lower value is a steadier run."""
    how: str
    """How it is computed (the data dictionary's words)."""
    label: str
    """What the report calls it."""


REGISTRY: tuple[Metric, ...] = (
    Metric(
        "short_term_risk",
        "fraction",
        "lower",
        "CVaR of the drops -diff(x): mean of the worst 20% (at least one); positive = a fall",
        "short-term risk",
    ),
    Metric(
        "drop_rate",
        "per interval",
        "lower",
        "falls of >= 10 points between consecutive evaluations / (n_points - 1)",
        "drop rate",
    ),
    Metric(
        "long_term_risk",
        "fraction",
        "lower",
        "CVaR of the drawdown (running peak - value): mean of its largest 20%",
        "long-term risk",
    ),
    Metric("std", "fraction", "lower", "standard deviation of the success rates (ddof = 1)", "standard deviation"),
)
"""The metrics every comparison tests, the primary first."""
BY_NAME = {m.name: m for m in REGISTRY}
TESTED = tuple(m.name for m in REGISTRY)
"""The names of :data:`REGISTRY`, in its order: the metrics tested for every comparison."""
PRIMARY = TESTED[0]
"""The oscillation metric on which every verdict rests."""
LABELS = {m.name: m.label for m in REGISTRY}
"""name -> the report's label."""


def column_doc(name: str) -> tuple[str, str]:
    """``(unit, how)`` of the metric ``name``: its entry in a table's column registry."""
    m = BY_NAME[name]
    return m.unit, m.how
