"""The figures that the results' ``plot()`` methods draw (each returns a Matplotlib Figure).

The closed loop, the comparison, the maps and the set certificates draw the figures that the
command line writes (:mod:`chmpc.reports.figures`, :mod:`chmpc.reports.map_figures`); the
certificate, its per-step ratios and the sweep summary have their figures here.  A value that
was not computed, or a loop that failed, is never drawn as a value: it is left out, and the
legend or the title says so.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.model.constraints import Constraints
from chmpc.reports.figures import plot_closed_loop, plot_gamma_sweep, plot_trajectory_panels, plt
from chmpc.reports.frames import column_largest
from chmpc.reports.labels import state_labels
from chmpc.reports.map_figures import plot_beta_vs_K, plot_map, plot_set_samples

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from chmpc.baselines.compare import Comparison
    from chmpc.certificates.a_posteriori import APosterioriBound
    from chmpc.certificates.analysis import Certificate
    from chmpc.certificates.per_inequality import PerInequality
    from chmpc.certificates.sets import SetCertificate
    from chmpc.studies.maps import FeasibilityMap
    from chmpc.studies.store import StoreSummary

__all__ = [
    "COST_LABEL",
    "SWEEP_QUANTITIES",
    "plot_certificate",
    "plot_closed_loop",
    "plot_comparison",
    "plot_feasibility_map",
    "plot_set_certificate",
    "plot_step_ratios",
    "plot_sweep_summary",
]

COST_LABEL = "cost (dimensionless, l = x'Qx + u'Ru)"
"""The y label of every cost axis (the stage cost of chmpc's examples has no unit)."""

STEP_LABEL = "closed-loop step k"
RATIO_LABEL = "ratio (dimensionless)"


def _figure(ax, figsize: tuple[float, float]):
    """``(fig, ax)``: the given axes and their figure, or a new one-panel figure."""
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
        return fig, ax
    return ax.figure, ax


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def plot_step_ratios(bound: APosterioriBound | PerInequality, ax=None) -> Figure:
    """The per-step ratio of an a-posteriori bound, or the per-step alpha of the sharp form.

    ``APosterioriBound``: ``(V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k))`` per step (its minimum is
    ``alpha_post``; steps with ``l = 0`` have none).  ``PerInequality``: ``alpha_k`` per step
    (its minimum is ``alpha``).  A bound that does not apply says why in the title.

    Parameters
    ----------
    bound : APosterioriBound or PerInequality
    ax : matplotlib Axes, optional
        Draw into these axes (default: a new figure).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ConfigurationError
        For a ``PerInequality`` over states (``form="per row"``): it has no steps.
    """
    post = type(bound).__name__ == "APosterioriBound"
    if not post and bound.form != "per step":
        raise ConfigurationError(
            f"plot: the {bound.form} form (a certificate over states) has no per-step alpha"
        )
    values = np.asarray(bound.decrease if post else bound.step_alpha, dtype=float)
    fig, ax = _figure(ax, (6.4, 4.0))
    name = "a posteriori" if post else "one bound per inequality"
    what = r"$(V_N(x(k)) - V_N(x(k+1)))\,/\,l(x(k), u(k))$" if post else r"$\alpha_k$"
    k = np.arange(values.size)
    ax.plot(k, np.where(np.isfinite(values), values, np.nan), "o-", ms=3, color="C0", label=what)
    if bound.alpha is not None and np.isfinite(bound.alpha):
        ax.axhline(
            bound.alpha, color="C3", ls="--", lw=1, label=rf"$\alpha$ = min = {bound.alpha:.4g}"
        )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(STEP_LABEL)
    ax.set_ylabel(RATIO_LABEL)
    tail = (
        f"J <= {bound.bound:.6g}"
        if bound.applies and bound.bound is not None
        else (f"no bound: {bound.reason}" if bound.reason else "no bound")
    )
    ax.set_title(f"{name}: {tail}", fontsize=9)
    if values.size:
        ax.legend(fontsize=8)
    return fig


def _entries_panel(ax, cert: Certificate) -> None:
    """The largest beta-matrix entry of each column, beta and the threshold beta*(M')."""
    from chmpc.certificates.theorem1 import beta_threshold

    largest = column_largest(cert.beta_matrix)
    col = np.arange(largest.size)
    finite = np.isfinite(largest)
    ax.plot(
        col[finite], largest[finite], "o-", ms=3, color="C0", label="largest entry of the column"
    )
    failed = np.isinf(largest)
    if failed.any():
        top = float(largest[finite].max()) if finite.any() else 1.0
        ax.plot(
            col[failed],
            np.full(failed.sum(), top),
            "x",
            color="red",
            ms=8,
            mew=2,
            label="a solve failed (infinite entry)",
        )
    if cert.beta is not None and np.isfinite(cert.beta):
        ax.axhline(cert.beta, color="C0", ls=":", lw=1, label=rf"$\beta$ = {cert.beta:.4g}")
    if cert.M_eff is not None:
        ax.axhline(
            beta_threshold(cert.M_eff),
            color="C3",
            ls="--",
            lw=1,
            label=rf"$\beta^*(M'={cert.M_eff})$: $\alpha > 0$ below",
        )
    uncovered = int(np.isnan(np.asarray(cert.beta_matrix, dtype=float)).sum())
    ax.set_xlabel(STEP_LABEL if cert.samples in ("proof", "trajectory") else "state (sample)")
    ax.set_ylabel(r"$\beta$-matrix entry (dimensionless)")
    kind = "certificate" if cert.is_certificate else "estimate"
    ax.set_title(
        f"(a) beta over the {cert.samples} samples ({kind}); {uncovered} entries not checked",
        fontsize=9,
    )
    ax.legend(fontsize=8)


def _ratios_panel(ax, cert: Certificate) -> None:
    """The a-posteriori ratio and the sharp form's alpha_k per step, with the paper's alpha."""
    T = np.asarray(cert.beta_matrix).shape[1]
    k = np.arange(T)
    low = 0.0
    for obj, label, color, style in (
        (cert.a_posteriori, r"a posteriori $(V_N(x(k)) - V_N(x(k+1)))/l$", "C1", "o-"),
        (cert.per_inequality, r"one bound per inequality: $\alpha_k$", "C2", "s--"),
    ):
        vals = getattr(obj, "decrease", getattr(obj, "step_alpha", None))
        if vals is not None and len(vals) == T:
            vals = np.where(np.isfinite(vals), vals, np.nan)
            ax.plot(k, vals, style, ms=4, mfc="none", color=color, label=label)
            low = min(low, float(np.nanmin(vals))) if np.isfinite(vals).any() else low
    if cert.alpha is not None and np.isfinite(cert.alpha):
        ax.axhline(
            cert.alpha,
            color="C0",
            ls="--",
            lw=1,
            label=rf"$\alpha$, paper's form = {cert.alpha:.4g}",
        )
        low = min(low, cert.alpha)
    ax.axhline(0.0, color="k", lw=0.8)
    if low < -1.0:  # a very negative alpha would flatten the ratios near 1
        ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel(STEP_LABEL)
    ax.set_ylabel(RATIO_LABEL + (", symmetric log scale" if low < -1.0 else ""))
    ax.set_title("(b) the decrease of V_N per step against alpha l", fontsize=9)
    ax.legend(fontsize=8)


def _bounds_panel(ax, cert: Certificate) -> None:
    """J, V_N(x0) and every certificate's bound as bars (no bar where there is no bound)."""
    post, sharp, brk = cert.a_posteriori, cert.per_inequality, cert.bracket
    bars = [
        ("V_N(x0)", cert.V_N0, "0.6"),
        ("Theorem 1,\npaper's form", cert.bound, "C0"),
        ("one bound per\ninequality", None if sharp is None else sharp.bound, "C2"),
        ("a posteriori", None if post is None else post.bound, "C1"),
        ("V_N^full(x0)\n(<= V_inf(x0))", None if brk is None else brk.V_full, "0.4"),
    ]
    finite = [v for _, v, _ in bars if v is not None and np.isfinite(v)]
    if cert.J is not None:
        finite.append(cert.J)
    top = 1.15 * max(finite) if finite else 1.0
    for i, (_, v, color) in enumerate(bars):
        if v is not None and np.isfinite(v):
            ax.bar(i, v, color=color, alpha=0.8)
            ax.annotate(f"{v:.4g}", (i, v), ha="center", va="bottom", fontsize=7)
        else:
            ax.annotate(
                "no bound" if i else "n/a",
                (i, 0.02 * top),
                ha="center",
                fontsize=7,
                color="0.3",
                rotation=90,
            )
    if cert.J is not None:
        ax.axhline(cert.J, color="k", lw=1.5, label=f"closed-loop cost J = {cert.J:.4g}")
        ax.legend(fontsize=8, loc="lower right")
    ax.set_xticks(range(len(bars)), [b[0] for b in bars], fontsize=7)
    ax.set_ylim(0.0, top)
    ax.set_ylabel(COST_LABEL)
    ax.set_title("(c) J and the bounds (upper bounds on J; the bracket's lower end)", fontsize=9)


def plot_certificate(cert: Certificate) -> Figure:
    """The certificate's figure: beta's entries, the per-step decrease and the bounds.

    (a) The largest beta-matrix entry of each column against beta and the threshold
    ``beta*(M')`` (``alpha > 0`` below it).  Along a closed loop also (b) the a-posteriori
    decrease ratio and the per-inequality ``alpha_k`` per step against the paper's alpha, and
    (c) J, ``V_N(x0)`` and each certificate's bound (a bound that does not exist has no bar).

    Parameters
    ----------
    cert : Certificate

    Returns
    -------
    matplotlib.figure.Figure
    """
    loop = cert.samples == "proof" and (cert.a_posteriori is not None or cert.per_inequality)
    panels = 3 if loop else 1
    fig, axes = plt.subplots(
        1, panels, figsize=(5.2 * panels, 4.4), layout="constrained", squeeze=False
    )
    _entries_panel(axes[0, 0], cert)
    if loop:
        _ratios_panel(axes[0, 1], cert)
        _bounds_panel(axes[0, 2], cert)
    fig.suptitle(
        f"Certificate: N={cert.N}, M={cert.M}, M'={cert.M_eff}, alpha = {_fmt(cert.alpha)},"
        f" bound = {_fmt(cert.bound)}"
    )
    return fig


def plot_comparison(cmp: Comparison, kind: str = "trajectories", scenario=None) -> Figure:
    """The figures of ``chmpc compare``: the closed loops per controller family, or the gamma sweep.

    Parameters
    ----------
    cmp : Comparison
    kind : {"trajectories", "gamma"}
    scenario : Scenario, optional
        The scenario compared: its state names and units label the axes and its barriers
        shade the unsafe set (without it: no shading, the results' names).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ConfigurationError
        For an unknown ``kind``, a comparison without closed loops, or ``"gamma"`` without a
        gamma sweep.
    """
    if kind == "gamma":
        if cmp.gamma_sweep is None:
            raise ConfigurationError("kind='gamma': this comparison has no gamma sweep")
        return plot_gamma_sweep(cmp.gamma_sweep, cmp.scenario)
    if kind != "trajectories":
        raise ConfigurationError(f"kind: expected 'trajectories' or 'gamma', got {kind!r}")
    if not cmp.results:
        raise ConfigurationError("kind='trajectories': this comparison kept no closed loops")
    cons = scenario.problem.constraints if scenario is not None else Constraints()
    names = state_labels(scenario if scenario is not None else cmp.results[0], 2)[:2]
    return plot_trajectory_panels(
        [r["name"] for r in cmp.rows],
        cmp.results,
        cons,
        names,
        title=f"{cmp.scenario}: closed loops (circle start, cross end; red: unsafe)",
    )


SWEEP_QUANTITIES: dict[str, str] = {
    "J_mean": "mean J, converged starts (dimensionless)",
    "J_mean_run": "mean J, loops not stopped (dimensionless)",
    "converged_fraction": "fraction of the starts that converged",
    "safe_fraction": "fraction of safe loops",
    "min_barrier": "smallest barrier value",
    "cert_beta_max": r"largest certificate $\beta$ (dimensionless)",
}
"""What :func:`plot_sweep_summary` can draw against ``M``, with its axis label."""


def _sweep_value(s: dict[str, Any], quantity: str) -> float:
    v = (
        s["ok"] / s["points"]
        if quantity == "converged_fraction" and s["points"]
        else s.get(quantity)
    )
    return np.nan if v is None else float(v)


def plot_sweep_summary(summary: StoreSummary, quantity: str = "J_mean", ax=None) -> Figure:
    """One quantity of a sweep against the constraint horizon M: one line per N (and gamma).

    A setting without a value (no converged start for a mean J) has no point.  For the mean
    costs a filled marker means every start converged; an open one that the mean is over the
    converged starts only (so the means of two settings can be over different starts).

    Parameters
    ----------
    summary : StoreSummary
    quantity : str
        A key of :data:`SWEEP_QUANTITIES`.
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ConfigurationError
        For an unknown ``quantity`` or a summary without settings.
    """
    if quantity not in SWEEP_QUANTITIES:
        raise ConfigurationError(
            f"quantity: expected one of {', '.join(SWEEP_QUANTITIES)}, got {quantity!r}"
        )
    if not summary.settings:
        raise ConfigurationError("plot: the sweep store has no results yet")
    fig, ax = _figure(ax, (6.4, 4.2))
    series: dict[tuple, list[dict]] = {}
    for s in summary.settings:
        series.setdefault((s["N"], s["gamma"]), []).append(s)
    for i, ((N, g), rows) in enumerate(
        sorted(series.items(), key=lambda kv: (kv[0][0], kv[0][1] or -1))
    ):
        rows = sorted(rows, key=lambda s: s["M"])
        M = np.array([s["M"] for s in rows], dtype=float)
        y = np.array([_sweep_value(s, quantity) for s in rows])
        label = f"N={N}" + ("" if g is None else f", gamma={g:g}")
        (line,) = ax.plot(M, y, "-", color=f"C{i % 10}", label=label)
        full = np.array([s["ok"] == s["points"] for s in rows])
        if not quantity.startswith("J_mean"):
            full[:] = True
        ax.plot(M[full], y[full], "o", color=line.get_color())
        ax.plot(M[~full], y[~full], "o", mfc="none", color=line.get_color())
    ax.set_xticks(sorted({s["M"] for s in summary.settings}))
    ax.set_xlabel("constraint horizon M")
    ax.set_ylabel(SWEEP_QUANTITIES[quantity])
    name = summary.meta.get("name", "sweep")
    ax.set_title(
        f"{name}: {summary.points_done} points"
        + ("; open marker: not every start converged" if quantity.startswith("J_mean") else ""),
        fontsize=9,
    )
    ax.legend(fontsize=8)
    return fig


def plot_feasibility_map(fmap: FeasibilityMap, quantity: str = "status", scenario=None) -> Figure:
    """The heat maps of ``chmpc map`` (:func:`chmpc.reports.map_figures.plot_map`).

    Parameters
    ----------
    fmap : FeasibilityMap
    quantity : {"status", "J", "min_barrier"}
    scenario : Scenario, optional
        Its barriers are drawn (and the unsafe set hatched).

    Returns
    -------
    matplotlib.figure.Figure
    """
    return plot_map(fmap, quantity, None if scenario is None else scenario.problem.constraints)


def plot_set_certificate(
    cert: SetCertificate, kind: str = "beta_vs_K", scenario=None, ax=None
) -> Figure:
    """The figures of ``chmpc certify-set``: beta against the number of samples, or the samples.

    Parameters
    ----------
    cert : SetCertificate
    kind : {"beta_vs_K", "samples"}
    scenario : Scenario, optional
        For ``"samples"``: the unsafe set is shaded.
    ax : matplotlib Axes, optional
        For ``"beta_vs_K"`` (one panel).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ConfigurationError
        For an unknown ``kind``.
    """
    if kind == "beta_vs_K":
        return plot_beta_vs_K(cert, ax=ax)
    if kind != "samples":
        raise ConfigurationError(f"kind: expected 'beta_vs_K' or 'samples', got {kind!r}")
    return plot_set_samples(cert, None if scenario is None else scenario.problem.constraints)
