"""Figures of closed loops (Matplotlib, headless Agg backend)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
matplotlib.rcParams["svg.hashsalt"] = "chmpc"  # deterministic SVG ids
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from chmpc.model.constraints import Constraints  # noqa: E402
from chmpc.simulation.result import ClosedLoopResult  # noqa: E402

__all__ = ["plot_closed_loop", "plot_plane", "shade_unsafe"]


def _planar_barriers(cons: Constraints) -> bool:
    """Whether every barrier depends on the first two state coordinates only."""

    def planar(b) -> bool:
        if hasattr(b, "c"):  # affine barrier
            return bool(np.allclose(b.c[2:], 0.0))
        return set(getattr(b, "depends_on", (2,))) <= {0, 1}  # nonlinear barrier

    return bool(cons.barriers) and all(planar(b) for b in cons.barriers)


def shade_unsafe(
    ax, cons: Constraints, xlim: Sequence[float], ylim: Sequence[float], resolution: int = 300
) -> None:
    """Shade where some planar barrier is negative and draw each barrier's zero line.

    Parameters
    ----------
    ax : matplotlib Axes
    cons : Constraints
        Barriers that depend on the first two state coordinates only.
    xlim, ylim : (float, float)
        Plot window in those coordinates.
    resolution : int
        Grid points per axis.
    """
    gx, gy = np.meshgrid(np.linspace(*xlim, resolution), np.linspace(*ylim, resolution))
    pts = np.zeros((gx.size, cons.barriers[0].n_x))
    pts[:, 0], pts[:, 1] = gx.ravel(), gy.ravel()
    H = cons.barrier_values(pts)
    unsafe = (H.min(axis=1) < 0).reshape(gx.shape)
    ax.contourf(gx, gy, unsafe.astype(float), levels=[0.5, 1.5], colors=["#e06666"], alpha=0.35)
    ax.contourf(gx, gy, (~unsafe).astype(float), levels=[0.5, 1.5], colors=["#93c47d"], alpha=0.18)
    for j, b in enumerate(cons.barriers):
        ax.contour(
            gx, gy, H[:, j].reshape(gx.shape), levels=[0.0], colors="#990000", linewidths=1.0
        )
        _ = b


def plot_plane(
    ax,
    results: Sequence[ClosedLoopResult],
    labels: Sequence[str],
    cons: Constraints,
    names: Sequence[str] = ("x1", "x2"),
    margin: float = 0.25,
) -> None:
    """Draw closed-loop paths in the plane of the first two states over the safe set.

    Starts are circles and ends crosses, as in Fig. 3 of the paper.
    """
    allx = np.vstack([r.states[:, :2] for r in results])
    lo, hi = allx.min(axis=0), allx.max(axis=0)
    span = np.maximum(hi - lo, max(1e-3, 0.5 * float((hi - lo).max())))  # no sliver windows
    xlim = (lo[0] - margin * span[0], hi[0] + margin * span[0])
    ylim = (lo[1] - margin * span[1], hi[1] + margin * span[1])
    if _planar_barriers(cons):
        shade_unsafe(ax, cons, xlim, ylim)
    styles = ["-", "--", ":", "-."]
    for i, (r, lab) in enumerate(zip(results, labels, strict=True)):
        (line,) = ax.plot(
            r.states[:, 0], r.states[:, 1], styles[i % len(styles)], lw=1.8, label=lab
        )
        ax.plot(*r.states[0, :2], "o", color=line.get_color(), mfc="none", ms=8)
        ax.plot(*r.states[-1, :2], "x", color=line.get_color(), ms=8, mew=2)
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_aspect("equal", adjustable="box")
    ax.legend(loc="best", fontsize=8)


def plot_closed_loop(res: ClosedLoopResult, scenario=None):
    """Return a figure of one closed loop: path (or states), inputs and barrier values.

    Parameters
    ----------
    res : ClosedLoopResult
    scenario : Scenario, optional
        Supplies state/input names and the constraints for the safe-set shading.

    Returns
    -------
    matplotlib.figure.Figure
    """
    cons = scenario.problem.constraints if scenario is not None else None
    sn = (
        scenario.state_names
        if scenario is not None
        else tuple(f"x{i + 1}" for i in range(res.states.shape[1]))
    )
    un = (
        scenario.input_names
        if scenario is not None
        else tuple(f"u{i + 1}" for i in range(res.inputs.shape[1]))
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), layout="constrained")
    if cons is not None and res.states.shape[1] >= 2:
        plot_plane(axes[0], [res], [res.controller], cons, sn[:2])
    else:
        for i in range(res.states.shape[1]):
            axes[0].plot(res.states[:, i], label=sn[i])
        axes[0].legend(fontsize=8)
        axes[0].set_xlabel("step k")
    for i in range(res.inputs.shape[1]):
        axes[1].step(np.arange(res.T), res.inputs[:, i], where="post", label=un[i])
    axes[1].set_xlabel("step k")
    axes[1].set_title("inputs")
    axes[1].legend(fontsize=8)
    if res.barrier_values.shape[1]:
        for j, name in enumerate(res.barrier_names):
            axes[2].plot(res.barrier_values[:, j], label=name)
        axes[2].axhline(0.0, color="k", lw=0.8)
        axes[2].set_title("barrier values h(x(k))")
        axes[2].legend(fontsize=8)
    else:
        axes[2].semilogy(np.maximum(res.stage_costs, 1e-300))
        axes[2].set_title("stage cost")
    axes[2].set_xlabel("step k")
    fig.suptitle(f"{res.controller}: J = {res.J:.6g}, status {res.status}, T = {res.T}")
    return fig


def plot_certificate_sweep(
    Ms: Sequence[int],
    J: Sequence[float],
    bound: Sequence[float | None],
    alpha: Sequence[float | None],
    beta: Sequence[float | None],
    title: str = "",
    estimate: dict | None = None,
):
    """Fig. 2 of the paper: J beside the bound ``V_N(x0)/alpha``, and alpha, beta against M.

    ``bound``, ``alpha``, ``beta`` are the certificate's; ``estimate`` may give the same three
    lists for beta over the closed-loop states alone (the paper's estimate), drawn dotted.
    Entries without a bound (``alpha <= 0``) are marked with red crosses on the J curve.

    Returns
    -------
    matplotlib.figure.Figure
    """

    def arr(v):
        return np.array([np.nan if x is None else x for x in v], dtype=float)

    Ms = np.asarray(Ms)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    ax1.plot(Ms, J, "o-", label="closed-loop cost J")
    b = arr(bound)
    if np.isfinite(b).any():
        ax1.plot(Ms, b, "s--", label=r"bound $V_N(x_0)/\alpha$ (certificate)")
    if estimate is not None and np.isfinite(arr(estimate["bound"])).any():
        ax1.plot(
            Ms,
            arr(estimate["bound"]),
            "^:",
            color="C1",
            alpha=0.7,
            label="bound, beta on the trajectory only",
        )
    none = ~np.isfinite(b)
    if none.any():
        ax1.plot(
            Ms[none],
            np.asarray(J, dtype=float)[none],
            "x",
            color="red",
            ms=9,
            mew=2,
            label=r"no bound ($\alpha \leq 0$)",
        )
    fin = b[np.isfinite(b)]
    if fin.size:  # keep the interesting range visible when early bounds are huge
        top = max(float(np.nanmax(J)), float(np.min(fin))) * 1.6
        ax1.set_ylim(0.0, max(top, float(np.nanmax(J)) * 1.2))
    ax1.set_xlabel("constraint horizon M")
    ax1.set_ylabel("cost")
    ax1.set_xticks(Ms)
    ax1.legend(fontsize=8)
    a = arr(alpha)
    ax2.plot(Ms, np.clip(a, -1.0, 1.0), "o-", color="C2", label=r"$\alpha$ (clipped at -1)")
    if estimate is not None:
        ax2.plot(
            Ms,
            np.clip(arr(estimate["alpha"]), -1.0, 1.0),
            "^:",
            color="C2",
            alpha=0.6,
            label=r"$\alpha$, trajectory only",
        )
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xlabel("constraint horizon M")
    ax2.set_ylabel(r"$\alpha$")
    ax2.set_xticks(Ms)
    ax3 = ax2.twinx()
    ax3.plot(Ms, arr(beta), "d-", color="C3", ms=4, label=r"$\beta$")
    if estimate is not None:
        ax3.plot(
            Ms,
            arr(estimate["beta"]),
            "d:",
            color="C3",
            ms=4,
            alpha=0.6,
            label=r"$\beta$, trajectory only",
        )
    from chmpc.certificates.theorem1 import beta_threshold

    ax3.plot(
        Ms,
        [beta_threshold(int(m)) for m in Ms],
        "-",
        color="C3",
        alpha=0.35,
        lw=3,
        label=r"$\beta^*(M)$ ($\alpha = 0$)",
    )
    ax3.set_ylabel(r"$\beta$")
    h1, l1 = ax2.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax2.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig, stem) -> list:
    """Save ``fig`` as ``stem.png`` and ``stem.svg`` (no timestamps, so files are reproducible)."""
    from pathlib import Path

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    png, svg = stem.with_suffix(".png"), stem.with_suffix(".svg")
    fig.savefig(png, dpi=130, metadata={"Software": None})
    fig.savefig(svg, metadata={"Date": None, "Creator": None})
    plt.close(fig)
    return [png, svg]


def plot_gamma_sweep(sweep: dict, title: str = ""):
    """Closed-loop cost and safety margin against gamma for each controller of a sweep."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    g = np.asarray(sweep["gamma"])
    for name, d in sweep["controllers"].items():
        J = np.array([j if s == "ok" else np.nan for j, s in zip(d["J"], d["status"], strict=True)])
        ax1.plot(g, J, "o-", label=name)
        ax2.plot(g, [np.nan if v is None else v for v in d["min_barrier"]], "o-", label=name)
    ax1.set_xlabel(r"CBF decay rate $\gamma$")
    ax1.set_ylabel("closed-loop cost J")
    ax1.legend(fontsize=8)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xlabel(r"CBF decay rate $\gamma$")
    ax2.set_ylabel("smallest barrier value (safety margin)")
    ax2.legend(fontsize=8)
    if title:
        fig.suptitle(f"{title}: effect of gamma")
    return fig
