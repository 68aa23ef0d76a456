"""Figures people can read (issue 20, item 5): no overlapping labels, units, legends that
explain every mark.  Ground truth: the drawn artists themselves (their window extents after a
draw at the saved resolution, labels, z-orders), not the pixels.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from chmpc.scenarios.loader import load_scenario  # noqa: E402


def _drawn(fig):
    """Draw ``fig`` at the resolution :func:`chmpc.reports.figures.save_figure` saves (130 dpi).

    Returns the renderer of that draw: extents measured with it are where the saved file has
    them (a renderer fetched after ``savefig`` measures at the figure's own dpi instead).
    """
    fig.set_dpi(130)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def test_trajectory_panels_labels_clear_the_titles_below():
    from chmpc.baselines.compare import compare
    from chmpc.reports.figures import plot_trajectory_panels
    from chmpc.reports.labels import state_labels

    sc = load_scenario("paper")
    cmp = compare(sc, 20, [1, 3, 5])  # the comparison of chmpc reproduce (0.4 s)
    fig = plot_trajectory_panels(
        [r["name"] for r in cmp.rows], cmp.results, sc.problem.constraints,
        state_labels(sc)[:2], title="paper: closed loops (circle start, cross end; red: unsafe)",
    )  # fmt: skip
    r = _drawn(fig)
    axes = np.array(fig.axes).reshape(2, 2)
    for col in range(2):
        top, bottom = axes[0, col], axes[1, col]
        xlabel = top.xaxis.label.get_window_extent(r)
        ticks = top.xaxis.get_tightbbox(r)
        title = bottom.title.get_window_extent(r)
        legend = top.get_legend().get_window_extent(r)  # below the panel, above the next title
        assert min(xlabel.y0, ticks.y0) > legend.y1 - 1 and legend.y0 > title.y1, (legend, title)
        # the failure squares are not under a legend any more: it is outside the panel
        assert legend.y1 <= top.get_window_extent(r).y0 + 1
    sup = fig._suptitle.get_window_extent(r)
    assert all(sup.y0 > ax.title.get_window_extent(r).y1 for ax in axes[0])
    plt.close(fig)


def test_gamma_sweep_axes_have_units():
    from chmpc.baselines.compare import gamma_sweep
    from chmpc.reports.figures import plot_gamma_sweep
    from chmpc.reports.labels import barrier_unit

    sc = load_scenario("paper")
    gs = gamma_sweep(sc, 3, 1, gammas=(0.8, 1.0), max_steps=25)
    unit = barrier_unit(sc.problem.constraints, sc.state_units)
    assert unit == "m"  # h1 = 5/9 px + py + 0.5/9, h2 = px - py + 1.6: metres
    fig = plot_gamma_sweep(gs, "paper", barrier_unit=unit)
    ax1, ax2 = fig.axes[:2]
    assert ax1.get_ylabel().endswith("(no unit)")
    assert ax2.get_ylabel().endswith("(m)")
    plt.close(fig)


def test_barrier_unit_is_empty_where_units_are_mixed_or_missing():
    from chmpc.model.constraints import AffineCBF, Constraints
    from chmpc.reports.labels import barrier_unit

    mixed = Constraints(barriers=(AffineCBF(name="h", c=[1.0, 0.0, 1.0, 0.0], d=0.1, gamma=0.5),))
    assert barrier_unit(mixed, ["m", "m", "m/s", "m/s"]) == ""
    assert barrier_unit(mixed, []) == ""
    pos = Constraints(barriers=(AffineCBF(name="h", c=[0.0, 2.0, 0.0, 0.0], d=0.1, gamma=0.5),))
    assert barrier_unit(pos, ["m", "m", "m/s", "m/s"]) == "m"


def _fig2_rows(offscale: bool):
    rows = []
    for M, bound in ((4, 80.0), (8, 70.0), (19, 60.0)):
        rows.append({
            "M": M, "J": 58.0, "status": "ok", "V_full": 58.0, "M_eff": M,
            "bound": 900.0 if (offscale and M == 4) else bound, "alpha": 0.8, "beta": 1.2,
            "bound_post": 58.0, "alpha_post": 1.0, "bound_sharp": 58.0, "alpha_sharp": 1.0,
        })  # fmt: skip
    return rows


def test_fig2_off_scale_bounds_are_arrows_named_in_the_legend():
    from chmpc.reports.figures import CERTIFICATE_SERIES, OFF_SCALE_MARKER, plot_certificate_sweep

    fig = plot_certificate_sweep(_fig2_rows(offscale=True), "t")
    ax = fig.axes[0]
    arrows = [ln for ln in ax.get_lines() if ln.get_marker() == OFF_SCALE_MARKER and len(ln.get_xdata())]
    assert len(arrows) == 1 and arrows[0].get_ydata()[0] == pytest.approx(ax.get_ylim()[1])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("above the axis" in t for t in labels)
    assert OFF_SCALE_MARKER not in {m for _, m, *_ in CERTIFICATE_SERIES.values()}
    plt.close(fig)
    fig = plot_certificate_sweep(_fig2_rows(offscale=False), "t")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not any("above the axis" in t for t in labels)  # said only where there is one
    plt.close(fig)


def test_fig2_draws_j_above_the_bounds_equal_to_it():
    from chmpc.reports.figures import plot_certificate_sweep

    fig = plot_certificate_sweep(_fig2_rows(offscale=False), "t")
    ax = fig.axes[1]  # (b): the a-posteriori and per-inequality bounds equal J here
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    J = lines["closed-loop cost J (converged loops)"]
    others = [ln for lbl, ln in lines.items() if lbl.startswith("bound")]
    assert others and all(J.get_zorder() > ln.get_zorder() for ln in others)
    plt.close(fig)


def test_certify_set_figures_keep_their_title_inside_and_have_units():
    from chmpc.reports.map_figures import plot_beta_vs_K, plot_set_samples
    from chmpc.studies.set_certificate import certify_set

    sc = load_scenario("paper-certificate")
    cert = certify_set("paper-certificate", 3, 1, 5, 0, coords=["px", "py"], workers=1,
                       progress=False)  # fmt: skip
    fig = plot_beta_vs_K(cert)
    r = _drawn(fig)
    box = fig.bbox
    for t in (fig._suptitle, fig.axes[0].title):
        e = t.get_window_extent(r)
        assert box.x0 <= e.x0 and e.x1 <= box.x1, t.get_text()
    plt.close(fig)
    fig = plot_set_samples(cert, sc.problem.constraints, sc.state_units)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("px (m)", "py (m)")
    plt.close(fig)


def test_map_colour_bars_and_title_have_units(tmp_path):
    from chmpc.reports.map_figures import plot_map
    from chmpc.studies.maps import feasibility_map

    sc = load_scenario("paper")
    fmap = feasibility_map("paper", [3], [1], nx=3, ny=3, workers=1, progress=False)
    fig = plot_map(fmap, "min_barrier", sc.problem.constraints)
    assert fig.axes[-1].get_ylabel() == "smallest barrier value h (m)"
    assert "vx=0 m/s" in fig._suptitle.get_text()
    plt.close(fig)
    fig = plot_map(fmap, "J", sc.problem.constraints)
    assert fig.axes[-1].get_ylabel() == "closed-loop cost J (no unit)"
    plt.close(fig)
