"""Figures of closed loops (Matplotlib, headless Agg backend)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
matplotlib.rcParams["svg.hashsalt"] = "chmpc"  # deterministic SVG ids
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from chmpc.baselines.summary import gamma_sweep_series  # noqa: E402
from chmpc.model.constraints import Constraints  # noqa: E402
from chmpc.reports.labels import (  # noqa: E402
    COST_UNIT,
    input_labels,
    output_labels,
    state_labels,
    time_label,
)
from chmpc.simulation.result import ClosedLoopResult  # noqa: E402

__all__ = [
    "FAMILIES",
    "gamma_sweep_series",
    "plane_window",
    "plot_closed_loop",
    "plot_gamma_sweep",
    "plot_plane",
    "plot_trajectory_panels",
    "save_figure",
    "shade_unsafe",
    "trajectory_panels",
]


def _planar_barriers(cons: Constraints) -> bool:
    """Whether every barrier depends on the first two state coordinates only."""

    def planar(b) -> bool:
        if hasattr(b, "c"):  # affine barrier
            return bool(np.allclose(b.c[2:], 0.0))
        return set(getattr(b, "depends_on", (2,))) <= {0, 1}  # nonlinear barrier

    return bool(cons.barriers) and all(planar(b) for b in cons.barriers)


def shade_unsafe(
    ax,
    cons: Constraints,
    xlim: Sequence[float],
    ylim: Sequence[float],
    resolution: int = 300,
    hatch: bool = False,
) -> None:
    """Mark where some planar barrier is negative and draw each barrier's zero line.

    Parameters
    ----------
    ax : matplotlib Axes
    cons : Constraints
        Barriers that depend on the first two state coordinates only.
    xlim, ylim : (float, float)
        Plot window in those coordinates.
    resolution : int
        Grid points per axis.
    hatch : bool
        Hatch the unsafe set without filling it (for maps whose cell colours must stay
        exact); by default it is shaded red and the safe set green, translucent.
    """
    gx, gy = np.meshgrid(np.linspace(*xlim, resolution), np.linspace(*ylim, resolution))
    pts = np.zeros((gx.size, cons.barriers[0].n_x))
    pts[:, 0], pts[:, 1] = gx.ravel(), gy.ravel()
    H = cons.barrier_values(pts)
    unsafe = (H.min(axis=1) < 0).reshape(gx.shape)
    if hatch:
        if unsafe.any():
            ax.contourf(
                gx,
                gy,
                unsafe.astype(float),
                levels=[0.5, 1.5],
                colors="none",
                hatches=["////"],
            )
    else:
        ax.contourf(gx, gy, unsafe.astype(float), levels=[0.5, 1.5], colors=["#e06666"], alpha=0.35)
        ax.contourf(
            gx, gy, (~unsafe).astype(float), levels=[0.5, 1.5], colors=["#93c47d"], alpha=0.18
        )
    for j in range(H.shape[1]):
        vals = H[:, j].reshape(gx.shape)
        if vals.min() < 0 < vals.max():
            ax.contour(gx, gy, vals, levels=[0.0], colors="#990000", linewidths=1.0)


def plane_window(
    results: Sequence[ClosedLoopResult], margin: float = 0.25
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The plot window of the paths of ``results`` in the plane of the first two states."""
    allx = np.vstack([r.states[:, :2] for r in results])
    lo, hi = allx.min(axis=0), allx.max(axis=0)
    span = np.maximum(hi - lo, max(1e-3, 0.5 * float((hi - lo).max())))  # no sliver windows
    xlim = (lo[0] - margin * span[0], hi[0] + margin * span[0])
    ylim = (lo[1] - margin * span[1], hi[1] + margin * span[1])
    return xlim, ylim


def plot_plane(
    ax,
    results: Sequence[ClosedLoopResult],
    labels: Sequence[str],
    cons: Constraints,
    names: Sequence[str] = ("x1", "x2"),
    margin: float = 0.25,
    window: tuple | None = None,
) -> None:
    """Draw closed-loop paths in the plane of the first two states over the safe set.

    Starts are circles and ends crosses, as in Fig. 3 of the paper; a loop that stopped on a
    failed solve ends in a red square instead (it failed there; it did not arrive).

    Parameters
    ----------
    ax : matplotlib Axes
    results : sequence of ClosedLoopResult
    labels : sequence of str
        Legend entries, one per result.
    cons : Constraints
        For the shading of the unsafe set (planar barriers only).
    names : (str, str)
        Axis labels.
    margin : float
        Space around the paths, relative to their extent.
    window : ((float, float), (float, float)), optional
        The plot window (default: :func:`plane_window` of ``results``).
    """
    xlim, ylim = window if window is not None else plane_window(results, margin)
    if _planar_barriers(cons):
        shade_unsafe(ax, cons, xlim, ylim)
    styles = ["-", "--", ":", "-."]
    failed_drawn = False
    for i, (r, lab) in enumerate(zip(results, labels, strict=True)):
        (line,) = ax.plot(
            r.states[:, 0], r.states[:, 1], styles[i % len(styles)], lw=1.8, label=lab
        )
        ax.plot(*r.states[0, :2], "o", color=line.get_color(), mfc="none", ms=8)
        if r.failure is not None:
            ax.plot(
                *r.states[-1, :2],
                "s",
                color="red",
                mec="k",
                ms=8,
                label=None if failed_drawn else "failed solve: the loop stopped here",
            )
            failed_drawn = True
        else:
            ax.plot(*r.states[-1, :2], "x", color=line.get_color(), ms=8, mew=2)
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_aspect("equal", adjustable="box")
    ax.legend(loc="best", fontsize=8)


def plot_closed_loop(res: ClosedLoopResult, scenario=None):
    """Return a figure of one closed loop: path (or states), inputs and barrier values.

    With outputs a fourth panel shows them, with the reference dashed where there is one.
    With measurement noise the measured states ``y(k)`` are drawn as dots beside the true
    states (lines), which the cost and the barrier values are taken on.

    Parameters
    ----------
    res : ClosedLoopResult
    scenario : Scenario, optional
        Supplies state/input/output names and units and the constraints for the safe-set
        shading (without one the result's names are used).

    Returns
    -------
    matplotlib.figure.Figure
    """
    cons = scenario.problem.constraints if scenario is not None else None
    named = scenario if scenario is not None else res
    sn = state_labels(named, res.states.shape[1])
    un = input_labels(named, res.inputs.shape[1])
    dt = getattr(getattr(scenario, "system", None), "dt", None) if scenario is not None else None
    t = (lambda k: np.arange(k) * dt) if dt else np.arange
    panels = 4 if res.outputs is not None or res.reference is not None else 3
    fig, axes = plt.subplots(1, panels, figsize=(4.4 * panels, 4), layout="constrained")
    Y = res.measured_states  # with measurement noise: what the controller saw
    if Y is not None:
        Y = Y[: res.T + 1]
    if cons is not None and res.states.shape[1] >= 2:
        plot_plane(axes[0], [res], [res.controller], cons, sn[:2])
        if Y is not None:
            axes[0].plot(Y[:, 0], Y[:, 1], ".", ms=3, alpha=0.6, color="0.4", label="measured y(k)")
            axes[0].legend(loc="best", fontsize=8)
    else:
        for i in range(res.states.shape[1]):
            (line,) = axes[0].plot(t(res.T + 1), res.states[:, i], label=sn[i])
            if Y is not None:
                axes[0].plot(
                    t(Y.shape[0]),
                    Y[:, i],
                    ".",
                    ms=3,
                    alpha=0.6,
                    color=line.get_color(),
                    label=f"{sn[i]} measured",
                )
        axes[0].legend(fontsize=8)
        axes[0].set_xlabel(time_label(dt))
    if Y is not None:
        axes[0].set_title("true states (lines), measured y(k) (dots)", fontsize=9)
    for i in range(res.inputs.shape[1]):
        axes[1].step(t(res.T), res.inputs[:, i], where="post", label=un[i])
    axes[1].set_xlabel(time_label(dt))
    axes[1].set_title("inputs")
    axes[1].legend(fontsize=8)
    if res.barrier_values.shape[1]:
        for j, name in enumerate(res.barrier_names):
            axes[2].plot(t(res.T + 1), res.barrier_values[:, j], label=name)
        axes[2].axhline(0.0, color="k", lw=0.8)
        axes[2].set_title("barrier values h(x(k))")
        axes[2].legend(fontsize=8)
    else:
        axes[2].semilogy(t(res.T), np.maximum(res.stage_costs, 1e-300))
        axes[2].set_title("stage cost")
    axes[2].set_xlabel(time_label(dt))
    if panels == 4:
        _plot_tracking(axes[3], res, named, t, dt)
    J = "-" if res.J is None else f"{res.J:.6g}"
    fig.suptitle(f"{res.controller}: J = {J}, status {res.status}, T = {res.T}")
    return fig


def _plot_tracking(ax, res: ClosedLoopResult, named, t, dt) -> None:
    """Outputs (or the tracked states) at the applied steps, the reference dashed."""
    if res.outputs is not None:
        Y, labels, what = res.outputs, output_labels(named, res.outputs.shape[1]), "outputs"
    else:
        Y, labels, what = res.states[: res.T], state_labels(named, res.states.shape[1]), "states"
    for i in range(Y.shape[1]):
        (line,) = ax.plot(t(res.T), Y[:, i], label=labels[i])
        if res.reference is not None and res.reference.shape[1] == Y.shape[1]:
            ax.plot(t(res.T), res.reference[:, i], ls="--", color=line.get_color(), lw=1.0)
    title = what if res.reference is None else f"{what} (reference dashed)"
    if res.tracking_error_final is not None:
        title += f"; final |e| = {res.tracking_error_final:.3g}"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(time_label(dt))
    ax.legend(fontsize=8)


CERTIFICATE_SERIES = {
    # key suffix: (label, marker, line style, x offset, filled)
    "": ("Theorem 1, proof set (certificate)", "o", "-", 0.0, True),
    "_predicted": ("Theorem 1, predicted states (certificate; a few M)", "s", "--", -0.15, False),
    "_trajectory": ("Theorem 1, trajectory only (estimate)", "^", ":", 0.15, False),
    "_post": ("a posteriori (certificate)", "D", "-.", 0.3, True),
    "_sharp": ("Theorem 1, one bound per inequality (certificate)", "v", "-", -0.3, True),
}
"""How Fig. 2 draws each certificate: distinct markers, line styles and small x offsets, so
that series with equal values stay visible side by side."""


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=float)


#: The marker of a value above the axis: an arrow on the top edge, unlike any series' marker
#: (a triangle there read as one more legend glyph).
OFF_SCALE_MARKER = r"$\uparrow$"


def _mark_off_scale(ax, x, y, top: float, color, text: bool) -> bool:
    """Draw values above ``top`` as arrows on the top edge (with the value if ``text``).

    Returns whether there was one (the panel's legend then explains the arrow).
    """
    off = np.isfinite(y) & (y > top)
    if not off.any():
        return False
    ax.plot(
        x[off], np.full(off.sum(), top), marker=OFF_SCALE_MARKER, ls="none", color=color, ms=11,
        clip_on=False,
    )  # fmt: skip
    if text:
        for xi, yi in zip(x[off], y[off], strict=True):
            ax.annotate(
                f"{yi:.3g}",
                (xi, top),
                xytext=(0, -10),
                textcoords="offset points",
                ha="center",
                va="top",
                rotation=90,
                fontsize=6,
                color=color,
            )
    return True


def _bound_panel(ax, Ms, J, rows, suffixes, top, with_full: bool) -> None:
    """J and the bounds of the certificates ``suffixes`` (of CERTIFICATE_SERIES) on ``ax``."""
    # J on top of everything (zorder): a bound equal to J (a posteriori, alpha = 1) hid it
    ax.plot(Ms, J, "k.-", lw=1.5, zorder=5, label="closed-loop cost J (converged loops)")
    Vf = _arr([r.get("V_full") for r in rows])
    if with_full and np.isfinite(Vf).any():
        ax.plot(
            Ms, Vf, color="0.5", lw=1, ls=(0, (1, 1)), label=r"$V_N^{full}(x_0) \leq V_\infty(x_0)$"
        )
    keys = list(CERTIFICATE_SERIES)
    off_scale = False
    for suffix in suffixes:
        label, marker, ls, dx, filled = CERTIFICATE_SERIES[suffix]
        color = f"C{keys.index(suffix)}"
        b = _arr([r.get(f"bound{suffix}") for r in rows])
        if not np.isfinite(b).any():
            ax.plot([], [], marker=marker, ls="none", color=color, label=f"{label}: no bound")
            continue
        ax.plot(
            Ms + dx,
            np.where(b > top, np.nan, b),
            marker=marker,
            ls=ls,
            color=color,
            mfc=color if filled else "none",
            label=f"bound, {label}",
        )
        off_scale |= _mark_off_scale(ax, Ms + dx, b, top, color, suffix in ("", "_post", "_sharp"))
    if off_scale:
        ax.plot(
            [], [], marker=OFF_SCALE_MARKER, ls="none", color="0.3", ms=11,
            label="bound above the axis (arrow on the top edge, its value below it)",
        )  # fmt: skip
    ax.set_ylim(0.0, top)
    ax.set_xlabel("constraint horizon M")
    ax.set_ylabel("cost (dimensionless, l = x'Qx + u'Ru)")


def plot_certificate_sweep(rows: Sequence[dict], title: str = ""):
    """Fig. 2: every certificate of the closed loop against the constraint horizon M.

    Four panels, each with its legend below it: (a) J with the bounds of Theorem 1 in the
    paper's form (one beta: proof set, predicted states, trajectory estimate); (b) J with the
    bounds of the sharp certificates (one bound per inequality, a posteriori) and the lower end
    ``V_N^full(x0)`` of the bracket on the infinite-horizon optimum (bounds above the axis are
    arrows on its top edge, with their value, named in the legend; an M without a bound has no
    marker for it);
    (c) alpha of all five on a symmetric log scale, so that values from -100 to 1 can be read
    (alpha > 0 gives a bound); (d) beta with the threshold ``beta*(M')``.

    Parameters
    ----------
    rows : sequence of dict
        The rows of ``fig2_*.json`` (keys ``M``, ``J``, ``bound``, ``alpha``, ``beta``, their
        ``_predicted`` and ``_trajectory`` variants, ``bound_post``, ``alpha_post``,
        ``bound_sharp``, ``alpha_sharp``, ``V_full``, ``M_eff``).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    from chmpc.certificates.theorem1 import beta_threshold

    Ms = np.array([r["M"] for r in rows], dtype=float)
    J = _arr([r["J"] if r["status"] == "ok" else None for r in rows])
    fig, grid = plt.subplots(2, 2, figsize=(13, 10), layout="constrained")
    ax1, ax1b, ax2, ax3 = grid.ravel()
    finite_J = J[np.isfinite(J)]
    top = 1.5 * float(finite_J.max()) if finite_J.size else 1.0
    _bound_panel(ax1, Ms, J, rows, ("", "_predicted", "_trajectory"), top, with_full=False)
    ax1.set_title("(a) J and the bounds of Theorem 1 in the paper's form (one beta)")
    _bound_panel(ax1b, Ms, J, rows, ("_sharp", "_post"), top, with_full=True)
    ax1b.set_title("(b) J, the sharp bounds and the bracket's lower end")
    for i, (suffix, (label, marker, ls, dx, filled)) in enumerate(CERTIFICATE_SERIES.items()):
        a = _arr([r.get(f"alpha{suffix}") for r in rows])
        a = np.where(np.isinf(a), np.nan, a)
        color = f"C{i}"
        ax2.plot(
            Ms + dx,
            a,
            marker=marker,
            ls=ls,
            color=color,
            mfc=color if filled else "none",
            label=label,
        )
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.axhline(1.0, color="0.7", lw=0.8, ls=":")
    ax2.set_yscale("symlog", linthresh=0.1, linscale=1.0)
    ax2.set_xlabel("constraint horizon M")
    ax2.set_ylabel(r"$\alpha$ (symmetric log scale; > 0 gives a bound)")
    ax2.set_title(r"(c) $\alpha$")
    for i, suffix in enumerate(("", "_predicted", "_trajectory")):
        label, marker, ls, dx, filled = CERTIFICATE_SERIES[suffix]
        bt = _arr([r.get(f"beta{suffix}") for r in rows])
        color = f"C{i}"
        ax3.plot(
            Ms + dx,
            bt,
            marker=marker,
            ls=ls,
            color=color,
            mfc=color if filled else "none",
            label=label,
        )
    Me = [r.get("M_eff") for r in rows]
    thr = _arr([None if m is None else beta_threshold(int(m)) for m in Me])
    ax3.plot(Ms, thr, "-", color="C3", alpha=0.35, lw=3, label=r"$\beta^*(M')$: $\alpha = 0$")
    ax3.set_yscale("log")
    ax3.set_xlabel("constraint horizon M")
    ax3.set_ylabel(r"$\beta$ (log scale)")
    ax3.set_title(r"(d) $\beta$ of the paper's form (below $\beta^*$: $\alpha > 0$)")
    for ax in grid.ravel():
        ax.set_xticks(Ms)
        ax.tick_params(axis="x", labelsize=7)
        ax.legend(
            fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1, frameon=False
        )
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig, stem) -> list:
    """Save ``fig`` as ``stem.png`` and ``stem.svg`` (no timestamps, so files are reproducible)."""
    from pathlib import Path

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    png, svg = stem.with_suffix(".png"), stem.with_suffix(".svg")
    from chmpc.reports.output import open_output, save_clean

    with open_output(png, binary=True) as fh:
        save_clean(fig, fh, format="png", dpi=130, metadata={"Software": None})
    with open_output(svg, binary=True) as fh:
        save_clean(fig, fh, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    return [png, svg]


def plot_gamma_sweep(sweep: dict, title: str = "", barrier_unit: str = ""):
    """Closed-loop cost and safety margin against gamma for each controller of a sweep.

    Only loops with a value are drawn as values (see :func:`gamma_sweep_series`); a strip
    under each panel shows every loop's outcome: a dot where it converged, an open circle
    where it did not converge (no J), a red cross where a solve failed (no J, no margin).
    ``barrier_unit``: the unit of the barrier values (:func:`chmpc.reports.labels.barrier_unit`;
    ``""``: the axis says that the margin is in the barriers' own units).
    """
    fig, axes = plt.subplots(
        2,
        2,
        figsize=(11, 5.0),
        layout="constrained",
        sharex=True,
        gridspec_kw={"height_ratios": [4, 1]},
    )
    (ax1, ax2), strips = axes
    series = gamma_sweep_series(sweep)
    names = list(series)
    for i, (name, d) in enumerate(series.items()):
        arr = lambda v: np.array([np.nan if x is None else x for x in v], dtype=float)  # noqa: E731
        (line,) = ax1.plot(d["gamma"], arr(d["J"]), "o-", label=name)
        ax2.plot(d["gamma"], arr(d["margin"]), "o-", color=line.get_color(), label=name)
        ok = [g for g, o in zip(d["gamma"], d["outcome"], strict=True) if o == "ok"]
        for st in strips:
            st.plot(ok, [i] * len(ok), "o", color=line.get_color(), ms=6)
            st.plot(d["unconverged"], [i] * len(d["unconverged"]), "o", mfc="none", color="k", ms=7)
            st.plot(d["failed"], [i] * len(d["failed"]), "x", color="red", ms=8, mew=2)
    for st in strips:
        st.set_yticks(range(len(names)), names, fontsize=7)
        st.set_ylim(-0.6, len(names) - 0.4)
        st.set_xlabel(r"CBF decay rate $\gamma$")
        st.grid(axis="x", alpha=0.3)
    strips[0].set_title(
        "outcome: dot converged, open circle no convergence (no J), red cross failed solve"
        " (no J, no margin)",
        fontsize=7,
        loc="left",
    )
    ax1.set_ylabel(f"closed-loop cost J ({COST_UNIT})")
    ax1.legend(fontsize=8)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_ylabel(f"safety margin: smallest h(x(k)) ({barrier_unit or 'units of h'})")
    ax2.legend(fontsize=8)
    if title:
        fig.suptitle(f"{title}: effect of gamma")
    return fig


FAMILIES = (
    "CBF-QP filter",
    "CLF-CBF QP",
    "MPC-CBF relaxed",
    "MPC-CBF higher-order",
    "MPC-CBF",
    "MPC-DC",
)
"""The controller families of a comparison, by the start of their names (one panel each; the
first family whose name starts a controller's name takes it, so the CBF forms precede
``MPC-CBF``)."""


def trajectory_panels(
    names: Sequence[str], results: Sequence[ClosedLoopResult], atol: float = 1e-6
) -> list[dict]:
    """Group a comparison's closed loops into panels, one per controller family.

    Within a panel, loops whose state paths agree to ``atol`` at every step are merged into
    one entry (they would hide under one line), and the entry's label names every one of
    them.

    Returns
    -------
    list of dict
        Per family with at least one loop: ``family`` and ``entries``, each with ``label``,
        ``names`` (the coinciding controllers) and ``index`` (of the drawn result).
    """
    panels: dict[str, list[dict]] = {}
    for i, (name, res) in enumerate(zip(names, results, strict=True)):
        fam = next((f for f in FAMILIES if name.startswith(f)), "other")
        entries = panels.setdefault(fam, [])
        for e in entries:
            other = results[e["index"]].states
            if other.shape == res.states.shape and np.allclose(
                other, res.states, rtol=0, atol=atol
            ):
                e["names"].append(name)
                break
        else:
            entries.append({"names": [name], "index": i})
    out = []
    for fam in [*FAMILIES, "other"]:
        if fam not in panels:
            continue
        for e in panels[fam]:
            e["label"] = e["names"][0] + (
                " = " + " = ".join(e["names"][1:]) + f" (same path to {atol:g})"
                if len(e["names"]) > 1
                else ""
            )
        out.append({"family": fam, "entries": panels[fam]})
    return out


def plot_trajectory_panels(
    names: Sequence[str],
    results: Sequence[ClosedLoopResult],
    cons: Constraints,
    labels: Sequence[str] = ("x1", "x2"),
    title: str = "",
):
    """The closed loops of a comparison, one panel per controller family (same window).

    Coinciding paths are drawn once with a label that names all of them; a loop stopped by a
    failed solve ends in a red square.  See :func:`trajectory_panels`.
    """
    panels = trajectory_panels(names, results)
    n = len(panels)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(
        rows, cols, figsize=(6.4 * cols, 5.8 * rows), layout="constrained", squeeze=False
    )
    # the layout places equal-aspect axes before their aspect is applied: without a pad the
    # top row's axis labels overlapped the bottom row's titles
    fig.get_layout_engine().set(h_pad=0.15)
    window = plane_window(results)
    for ax, p in zip(axes.flat, panels, strict=False):
        runs = [results[e["index"]] for e in p["entries"]]
        tags = [
            e["label"]
            + (
                f" (failed at step {results[e['index']].failure['step']})"
                if results[e["index"]].failure is not None
                else ""
            )
            for e in p["entries"]
        ]
        plot_plane(ax, runs, tags, cons, labels, window=window)
        # below the panel: inside it the legend hid the failure squares at the barrier corner
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False)
        ax.set_title(p["family"])
    for ax in list(axes.flat)[n:]:
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return fig
