"""The plotting module draws from computed tables: every ax-level function returns its axes, and the figures
that the committed study cannot show yet (the dose-response) draw from constructed tables. The colours: the palette
has no grey, no black and no two near-identical colours, each variant keeps one colour (core near black) that no
other variant of its factor shares, a panel greys the variants it does not name; the screen's verdicts each have
their own style, looked up from the screen table."""

import inspect

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from study.analysis import figures, mechanism_figures, plotkit  # noqa: E402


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


def _lab(colour) -> np.ndarray:
    """CIELAB (D65) of a matplotlib colour."""
    rgb = np.array(matplotlib.colors.to_rgb(colour))
    lin = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_the_palette_holds_no_grey_or_black_and_no_two_near_identical_colours():
    assert not any(plotkit.is_grey(c) for c in plotkit.PALETTE)
    assert plotkit.is_grey(plotkit.BASE_COLOR) and plotkit.is_grey(plotkit.CONTEXT_COLOR)
    for i, a in enumerate(plotkit.PALETTE):
        for b in plotkit.PALETTE[i + 1 :]:
            assert np.linalg.norm(_lab(a) - _lab(b)) >= 20, (a, b)


def test_variant_colours_are_fixed_core_black_and_distinct_within_every_group():
    names = ["core", *(f"v{i}" for i in range(30))]
    plain = figures.variant_colors(names)
    assert plain["core"] == plotkit.BASE_COLOR and plain["v0"] == plotkit.PALETTE[0]
    assert plain["v0"] == plain["v14"]  # more variants than colours: the palette repeats ...
    grouped = figures.variant_colors(names, [["core", "v0", "v14", "v28"], ["v3", "v17"]])
    assert len({grouped[v] for v in ("core", "v0", "v14", "v28")}) == 4  # ... but never within a group
    assert grouped["v3"] != grouped["v17"]
    assert figures.variant_colors(names, [["v3", "v17"]]) == figures.variant_colors(names, [["v3", "v17"]])


def test_a_panel_greys_the_variants_it_does_not_name_and_never_repeats_a_colour():
    colors = {"core": "#222222", "a": "#332288", "b": "#332288", "c": "#117733", "d": "#999999"}
    pc = plotkit.panel_colors(["core", "a", "b", "c", "d"], colors, named=["a", "b", "d"], base="core")
    assert pc["core"] == plotkit.BASE_COLOR and pc["c"] == plotkit.CONTEXT_COLOR
    named = [pc[v] for v in ("a", "b", "d")]
    assert pc["a"] == "#332288" and len(set(named)) == 3 and not any(plotkit.is_grey(c) for c in named)


def test_the_screen_verdicts_have_distinct_styles_and_are_looked_up_not_computed():
    styles = list(figures.SCREEN_STYLES.values()) + [figures.BASELINE_STYLE]
    assert len({c.lower() for c, _, _ in styles}) == len(styles)
    assert len({m for _, m, _ in styles}) == len(styles)
    from study.analysis import judge

    assert set(figures.SCREEN_STYLES) == {
        judge.REMOVES,
        judge.REDUCES,
        judge.WORSENS,
        judge.NO_DIFFERENCE,
        judge.NOT_AFTER_CORRECTION,
        judge.NOT_MEASURED,
    }
    screen = pd.DataFrame(
        {
            "segment": ["window", "window", "window_all"],
            "variant": ["a", "b", "a"],
            "verdict": ["removes", "worsens", "no significant difference"],
        }
    )
    verdicts = figures.screen_verdicts(screen)
    assert verdicts == {"a": "removes", "b": "worsens"}
    colors, markers = figures.verdict_styles(["core", "a", "b", "c"], verdicts)
    assert colors["core"] == figures.BASELINE_STYLE[0] and markers["a"] == figures.SCREEN_STYLES["removes"][1]
    assert colors["c"] == figures.SCREEN_STYLES["not measured"][0]  # no row: not measured
    labels = [h.get_label() for h in figures.verdict_handles(["core", "a", "b"], verdicts)]
    assert labels == [
        figures.BASELINE_STYLE[2],
        figures.SCREEN_STYLES["removes"][2],
        figures.SCREEN_STYLES["worsens"][2],
    ]
    agg = pd.DataFrame({"variant": ["core", "core"], "segment": ["post", "window"], "value": [0.4, 0.3]})
    assert figures.table_value(agg, variant="core", segment="window") == 0.3
    assert np.isnan(figures.table_value(agg, variant="per", segment="window"))


def test_a_dose_family_is_drawn_on_a_log_axis_only_where_its_doses_are_positive_and_span_a_range():
    assert mechanism_figures.dose_scale(np.array([0.01, 0.03, 0.2])) == "log"
    assert mechanism_figures.dose_scale(np.array([-4.0, -2.0, 0.0, 1.9])) == "linear"
    assert mechanism_figures.dose_scale(np.array([40.0, 50.0, 60.0])) == "linear"


def test_the_mechanism_figures_name_the_primary_familys_arms():
    primary = pd.DataFrame(
        {
            "test": ["contrast", "contrast", "interaction"],
            "variant": ["wide_collect", "fixed_alpha_narrow", "core + fixed_alpha"],
            "baseline": ["core", "fixed_alpha", "fixed_alpha_narrow + wide_collect"],
        }
    )
    arms = mechanism_figures.named_arms({"primary": primary}, "core")
    assert arms == ["core", "wide_collect", "fixed_alpha", "fixed_alpha_narrow"]
    assert mechanism_figures.named_arms({}, "core") == ["core"]
