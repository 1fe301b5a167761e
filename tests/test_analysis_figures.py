"""The plotting module draws from computed tables: every ax-level function returns its axes, and the figures
that the committed study cannot show yet (the dose-response) draw from constructed tables."""

import inspect

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from study.analysis import figures  # noqa: E402


def test_the_module_selects_no_backend_and_every_plot_function_takes_an_ax():
    source = inspect.getsource(figures)
    assert "matplotlib.use(" not in source
    for name, fn in vars(figures).items():
        if name.endswith("_ax") and callable(fn):
            assert next(iter(inspect.signature(fn).parameters)) == "ax", name


def test_dose_response_figure_from_constructed_tables(tmp_path):
    per = pd.DataFrame(
        {
            "variant": np.repeat(["core", "buffer_20k", "large_buffer"], 3),
            "dose": np.repeat([50.0, 100.0, 500.0], 3),
            "sample_age_mean": np.repeat([25.0, 50.0, 225.0], 3),
            "value": [0.2, 0.25, 0.22, 0.1, 0.12, 0.08, 0.0, 0.01, 0.02],
        }
    )
    agg = per.groupby("variant", sort=False).mean(numeric_only=True).reset_index()
    agg["ci_low"], agg["ci_high"] = agg["value"] - 0.02, agg["value"] + 0.02
    fig = figures.fig_dose_response(per, agg, "episodes of history held", "short-term risk")
    assert len(fig.axes) == 2 and fig.axes[0].get_xscale() == "log"
    assert figures.save(fig, tmp_path, "dose").stat().st_size > 1000 and (tmp_path / "dose.pdf").exists()


def test_comparisons_figure_shows_the_predicted_sign_and_the_verdict_colour():
    rows = pd.DataFrame(
        {
            "difference": [-0.2, 0.05],
            "ci_low": [-0.25, -0.05],
            "ci_high": [-0.15, 0.15],
            "mde": [0.07, 0.25],
            "predicted": ["higher", "two-sided"],
            "verdict": ["reversed", "untested"],
        }
    )
    fig, ax = plt.subplots()
    figures.comparisons_ax(ax, rows)
    texts = [t.get_text() for t in ax.texts]
    assert any("> 0" in t for t in texts) and any("\u2260 0" in t for t in texts)
    colours = {matplotlib.colors.to_hex(line.get_color()) for line in ax.get_lines()}
    assert figures.VERDICT_COLORS["reversed"].lower() in colours
    plt.close(fig)


def test_variant_colours_are_distinct_for_every_variant_of_the_study():
    names = [f"v{i}" for i in range(14)]
    assert len(set(figures.variant_colors(names).values())) == 14
