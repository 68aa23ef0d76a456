"""Figures and files of feasibility maps and set certificates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from chmpc.certificates.sets import SetCertificate
from chmpc.errors import ConfigurationError
from chmpc.reports.figures import plt, save_figure, shade_unsafe
from chmpc.reports.labels import COST_UNIT, axis_label, barrier_unit
from chmpc.studies.maps import STATUS_CODES, FeasibilityMap

__all__ = ["plot_map", "write_map", "plot_beta_vs_K", "plot_set_samples", "write_set_certificate"]

_STATUS_COLORS = ["#cc0000", "#f6b26b", "#ffd966", "#6aa84f"]


def _edges(v: np.ndarray) -> np.ndarray:
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _barrier_lines(ax, cons, fmap: FeasibilityMap) -> None:
    """Zero lines of the barriers in the map's plane (the other coordinates from ``base``)."""
    if not cons.barriers:
        return
    gx, gy = np.meshgrid(
        np.linspace(fmap.xs.min(), fmap.xs.max(), 200),
        np.linspace(fmap.ys.min(), fmap.ys.max(), 200),
    )
    pts = np.tile(fmap.base, (gx.size, 1))
    pts[:, fmap.coords[0]], pts[:, fmap.coords[1]] = gx.ravel(), gy.ravel()
    H = cons.barrier_values(pts)
    for j in range(H.shape[1]):
        vals = H[:, j].reshape(gx.shape)
        if vals.min() < 0 < vals.max():
            ax.contour(gx, gy, vals, levels=[0.0], colors="k", linewidths=1.0)


def plot_map(fmap: FeasibilityMap, quantity: str = "status", constraints=None):
    """Heat maps of one quantity: one panel per ``(N, M)`` (rows N, columns M).

    Parameters
    ----------
    fmap : FeasibilityMap
    quantity : {"status", "J", "min_barrier"}
    constraints : Constraints, optional
        Draws the barriers' zero lines (and, for ``"status"`` over the first two
        coordinates, hatches the unsafe set with :func:`chmpc.reports.figures.shade_unsafe`,
        so that every cell keeps the exact colour of its status on the colour bar).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if quantity not in ("status", "J", "min_barrier"):
        raise ConfigurationError(f"quantity: expected status, J or min_barrier, got {quantity!r}")
    Ns = sorted({n for n, _ in fmap.settings})
    Ms = sorted({m for _, m in fmap.settings})
    fig, axes = plt.subplots(
        len(Ns),
        len(Ms),
        figsize=(3.2 * len(Ms) + 1.4, 3.0 * len(Ns) + 0.6),
        layout="constrained",
        squeeze=False,
    )
    cmap, norm = _color_scale(fmap, quantity)
    mesh = None
    for r, Nv in enumerate(Ns):
        for col, Mv in enumerate(Ms):
            ax = axes[r, col]
            if (Nv, Mv) not in fmap.status:
                ax.set_axis_off()
                ax.set_title(f"N={Nv}, M={Mv}: M > N")
                continue
            mesh = _panel(ax, fmap, quantity, (Nv, Mv), cmap, norm, constraints)
    if mesh is not None:
        _colorbar(fig.colorbar(mesh, ax=axes, shrink=0.8), fmap, quantity, constraints)
    units = _units_of(fmap) or [""] * fmap.base.size
    others = ", ".join(
        f"{i}={fmap.base[k]:g}{' ' + units[k] if units[k] else ''}"
        for k, i in enumerate(_names_of(fmap))
        if k not in fmap.coords
    )
    what = {
        "status": "closed-loop outcome",
        "J": "closed-loop cost J",
        "min_barrier": "smallest barrier value",
    }
    fig.suptitle(f"{fmap.scenario}: {what[quantity]}" + (f" ({others})" if others else ""))
    return fig


def _color_scale(fmap: FeasibilityMap, quantity: str):
    """The colour map and norm of one quantity, shared by every panel (grey: no value)."""
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, TwoSlopeNorm

    vals_all = [
        v
        for k in fmap.settings
        for v in np.ravel(getattr(fmap, quantity)[k])
        if quantity != "status"
    ]
    finite = np.array([v for v in vals_all if np.isfinite(v)]) if vals_all else np.zeros(0)
    if quantity == "status":
        cmap = ListedColormap(_STATUS_COLORS)
        norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 3.5], cmap.N)
    elif quantity == "J":
        cmap = plt.get_cmap("viridis").copy()
        pos = finite[finite > 0]
        norm = LogNorm(pos.min(), pos.max()) if pos.size and pos.min() < pos.max() else None
    else:
        cmap = plt.get_cmap("RdBu").copy()
        lo = float(finite.min()) if finite.size else -1.0
        hi = float(finite.max()) if finite.size else 1.0
        lo, hi = min(lo, -1e-9), max(hi, 1e-9)
        norm = TwoSlopeNorm(0.0, lo, hi)
    return cmap.with_extremes(bad="#dddddd"), norm


def _panel(ax, fmap: FeasibilityMap, quantity: str, setting, cmap, norm, constraints):
    """One ``(N, M)`` panel: the cells, the barriers (or the hatched unsafe set), x0."""
    Nv, Mv = setting
    ex, ey = _edges(fmap.xs), _edges(fmap.ys)
    labels = _axis_labels(fmap)
    planar = (
        constraints is not None
        and fmap.coords == (0, 1)
        and bool(constraints.barriers)
        and all(np.allclose(b.c[2:], 0.0) for b in constraints.barriers)
    )
    if quantity == "status":
        data = np.vectorize(lambda s: STATUS_CODES.get(s, np.nan), otypes=[float])(
            fmap.status[(Nv, Mv)]
        )
        title = f"N={Nv}, M={Mv}: {100 * fmap.fraction_feasible(Nv, Mv):.0f}% feasible"
    else:
        data = getattr(fmap, quantity)[(Nv, Mv)]
        title = f"N={Nv}, M={Mv}"
    mesh = ax.pcolormesh(
        ex,
        ey,
        np.ma.masked_invalid(data),
        cmap=cmap,
        norm=norm,
        shading="flat",
        edgecolors="none",
        antialiased=False,  # exact cell colours, no blend at the cell borders
    )
    if constraints is not None:
        if quantity == "status" and planar:
            shade_unsafe(
                ax, constraints, (ex[0], ex[-1]), (ey[0], ey[-1]), resolution=150, hatch=True
            )
        else:
            _barrier_lines(ax, constraints, fmap)
    if fmap.x0 is not None:
        px, py = fmap.x0[fmap.coords[0]], fmap.x0[fmap.coords[1]]
        if ex[0] <= px <= ex[-1] and ey[0] <= py <= ey[-1]:
            ax.plot(px, py, "*", color="k", ms=10, mfc="w", label="scenario x0")
    ax.set_xlim(ex[0], ex[-1])
    ax.set_ylim(ey[0], ey[-1])
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    return mesh


def _colorbar(cb, fmap: FeasibilityMap, quantity: str, constraints) -> None:
    """The colour bar's ticks (status) or its label with the unit."""
    if quantity == "status":
        cb.set_ticks(list(STATUS_CODES.values()))
        cb.set_ticklabels(list(STATUS_CODES))
    else:
        unit = barrier_unit(constraints, _units_of(fmap)) or "units of h"
        cb.set_label(
            f"closed-loop cost J ({COST_UNIT})"
            if quantity == "J"
            else f"smallest barrier value h ({unit})"
        )


def _units_of(fmap: FeasibilityMap) -> list[str]:
    """The state units of the map's scenario (empty where it gives none)."""
    return list(fmap.state_units) if len(fmap.state_units) == fmap.base.size else []


def _axis_labels(fmap: FeasibilityMap) -> tuple[str, str]:
    units = _units_of(fmap)
    i, j = fmap.coords
    return (
        axis_label(fmap.names[0], units[i] if units else ""),
        axis_label(fmap.names[1], units[j] if units else ""),
    )


def _names_of(fmap: FeasibilityMap) -> list[str]:
    n = fmap.base.size
    if len(fmap.state_names) == n:
        return list(fmap.state_names)
    names = [f"x{i + 1}" for i in range(n)]
    names[fmap.coords[0]], names[fmap.coords[1]] = fmap.names
    return names


def write_map(fmap: FeasibilityMap, out: str | Path, constraints=None) -> list[Path]:
    """Write ``map.csv``, ``map.json`` and the three heat maps (PNG and SVG) to ``out``."""
    from chmpc.reports.files import write_csv, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = fmap.rows()
    header = list(rows[0]) if rows else []
    files = [write_csv(out / "map.csv", header, [[r[h] for h in header] for r in rows])]
    p = out / "map.json"
    write_text(p, json.dumps(fmap.to_dict(), indent=2, allow_nan=False) + "\n")
    files.append(p)
    for q in ("status", "J", "min_barrier"):
        files += save_figure(plot_map(fmap, q, constraints), out / f"map_{q}")
    return files


def plot_beta_vs_K(cert: SetCertificate, ax=None):
    """Beta over the first ``k`` samples against ``k``, the samples' own betas and ``beta*(M)``.

    ``ax``: draw into these axes (default: a new figure); the figure is returned.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    else:
        fig = ax.figure
    k = np.arange(1, cert.K + 1)
    ax.plot(k, cert.state_beta, ".", color="C0", alpha=0.35, ms=4, label="beta at each sample")
    ax.step(
        k, cert.beta_vs_K, where="post", color="C3", lw=2, label="beta over the first k samples"
    )
    if cert.records:
        rec = np.array(cert.records)
        ax.plot(
            rec + 1,
            cert.state_beta[rec],
            "o",
            color="C3",
            mfc="none",
            ms=7,
            label="samples that raise it",
        )
    if cert.beta_threshold is not None:
        ax.axhline(
            cert.beta_threshold,
            color="k",
            ls="--",
            lw=1,
            label=rf"$\beta^*(M'={cert.M_eff})$: $\alpha > 0$ below",
        )
    ax.set_xscale("log")
    ax.set_xlabel("number of samples k")
    ax.set_ylabel(r"$\beta$")
    # two lines (a figure title and the axes' title): on one it ran past the figure's edge
    fig.suptitle(
        f"{cert.scenario}: N={cert.N}, M={cert.M}: beta over samples of the safe set", fontsize=10
    )
    ax.set_title("an estimate for the set, not a guarantee", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def plot_set_samples(cert: SetCertificate, constraints=None, units=()):
    """The samples in the plane of the first two sampled coordinates, coloured by their beta.

    The sample that attains beta is a star; infeasible samples are grey crosses.  ``units``:
    the scenario's state units, for the axis labels (empty: none).
    """
    i, j = (cert.coords + cert.coords)[:2] if len(cert.coords) == 1 else cert.coords[:2]
    fig, ax = plt.subplots(figsize=(6.0, 5.0), layout="constrained")
    P = cert.samples[:, [i, j]]
    lo, hi = P.min(axis=0), P.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    xlim = (lo[0] - 0.1 * span[0], hi[0] + 0.1 * span[0])
    ylim = (lo[1] - 0.1 * span[1], hi[1] + 0.1 * span[1])
    if (
        constraints is not None
        and (i, j) == (0, 1)
        and constraints.barriers
        and all(np.allclose(b.c[2:], 0.0) for b in constraints.barriers)
    ):
        shade_unsafe(ax, constraints, xlim, ylim, resolution=200)
    ok = np.isfinite(cert.state_beta) & cert.feasible
    sc = ax.scatter(P[ok, 0], P[ok, 1], c=cert.state_beta[ok], s=14, cmap="viridis")
    if (~ok).any():
        ax.plot(
            P[~ok, 0], P[~ok, 1], "x", color="C3", ms=5, label="infeasible: no estimate for the set"
        )
    if cert.argmax is not None:
        ax.plot(
            *P[cert.argmax],
            "*",
            color="C3",
            ms=16,
            mec="k",
            label=f"attains beta = {cert.beta:.4g}",
        )
    fig.colorbar(sc, ax=ax, label=r"$\beta$ at the sample")
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    units = list(units) if len(units or ()) == len(cert.names) else [""] * len(cert.names)
    ax.set_xlabel(axis_label(cert.names[i], units[i]))
    ax.set_ylabel(axis_label(cert.names[j], units[j]))
    ax.set_title(f"{cert.scenario}: {cert.K} samples (N={cert.N}, M={cert.M})", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    return fig


def write_set_certificate(
    cert: SetCertificate, out: str | Path, constraints=None, units=()
) -> list[Path]:
    """Write ``certify_set.json``, ``samples.csv`` and the two figures to ``out``.

    ``units``: the scenario's state units (axis labels of the samples' figure).
    """
    from chmpc.reports.files import write_csv, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p = out / "certify_set.json"
    write_text(p, json.dumps(cert.to_dict(), indent=2, allow_nan=False) + "\n")
    files = [p]
    header = [
        "k",
        *cert.names,
        "feasible",
        "beta",
        "beta_row",
        "V_N",
        "bound_estimate",
        "beta_first_k",
    ]
    rows = [
        [
            k,
            *cert.samples[k],
            int(cert.feasible[k]),
            "" if not np.isfinite(cert.state_beta[k]) else cert.state_beta[k],
            "" if cert.state_beta_row[k] is None else cert.state_beta_row[k],
            "" if not np.isfinite(cert.state_VN[k]) else cert.state_VN[k],
            "" if not np.isfinite(cert.bounds[k]) else cert.bounds[k],
            "" if not np.isfinite(cert.beta_vs_K[k]) else cert.beta_vs_K[k],
        ]
        for k in range(cert.K)
    ]
    files.append(write_csv(out / "samples.csv", header, rows))
    files += save_figure(plot_beta_vs_K(cert), out / "beta_vs_K")
    files += save_figure(plot_set_samples(cert, constraints, units), out / "samples")
    return files
