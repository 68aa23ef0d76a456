"""Analyses over sets of initial states, run as sweeps, and their figures.

* :func:`feasibility_map` -- for a grid of initial positions (or any two coordinates) and
  every ``(N, M)``: whether the closed loop stays feasible, its cost J and its smallest
  barrier value; :func:`plot_map` draws them as heat maps.
* :func:`certify_set` -- Theorem 1's beta over ``K`` seeded samples of the safe set, the
  ``alpha`` and the bounds it gives, beta against ``K`` and which samples attain it;
  :func:`plot_beta_vs_K` and :func:`plot_set_samples` draw them.

Both build a :class:`~chmpc.sweeps.SweepSpec` and run it with :func:`~chmpc.sweeps.run_sweep`,
so they run on a process pool or a Dask cluster and can keep (and resume from) a store.
Figures use Matplotlib's Agg backend (via :mod:`chmpc.plotting`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import alpha_from_beta, beta_threshold, stability_constraint_horizon
from .errors import ConfigurationError
from .plotting import plt, save_figure, shade_unsafe
from .sampling import SafeSet, grid_states, resolve_coordinates
from .store import PointResult
from .sweeps import ComputeOptions, ScenarioRef, SweepSpec, plan_sweep, resolve_scenario, run_sweep

__all__ = [
    "FeasibilityMap",
    "feasibility_map",
    "plot_map",
    "write_map",
    "SetCertificate",
    "certify_set",
    "plot_beta_vs_K",
    "plot_set_samples",
    "write_set_certificate",
    "STATUS_CODES",
    "DEFAULT_WINDOW",
]

STATUS_CODES = {"infeasible at start": 0, "infeasible": 1, "max_steps": 2, "ok": 3}
"""Numeric codes of the map's status categories (for the heat map)."""
DEFAULT_WINDOW = (-1.5, 1.5)
_STATUS_COLORS = ["#cc0000", "#f6b26b", "#ffd966", "#6aa84f"]


def _ref(scenario: str | Path | ScenarioRef) -> ScenarioRef:
    return scenario if isinstance(scenario, ScenarioRef) else resolve_scenario(scenario)


def _seq(v, default) -> tuple:
    if v is None:
        return (default,)
    return tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else (v,)


# ------------------------------------------------------------------------------------------
# feasibility and performance maps
# ------------------------------------------------------------------------------------------


@dataclass
class FeasibilityMap:
    """Closed-loop outcome over a grid of initial states, per ``(N, M)``.

    Arrays are indexed ``[j, i]`` for the grid point ``(ys[j], xs[i])``.

    Attributes
    ----------
    scenario : str
    coords : (int, int)
        The two state coordinates of the grid.
    names : (str, str)
    xs, ys : ndarray
        Grid values.
    base : ndarray (n,)
        The other coordinates of every start.
    gamma : float or None
    settings : list of (int, int)
        ``(N, M)`` in order.
    status : dict (N, M) -> ndarray of str
        ``"ok"``, ``"max_steps"``, ``"infeasible"`` (a later solve failed) or
        ``"infeasible at start"``.
    feasible : dict (N, M) -> ndarray of bool
        The closed loop never met a failed solve (``ok`` or ``max_steps``).
    J : dict (N, M) -> ndarray
        Closed-loop cost where converged (NaN elsewhere).
    min_barrier : dict (N, M) -> ndarray
        Smallest barrier value along the closed loop (NaN where the start is infeasible).
    x0 : ndarray or None
        The scenario's initial state (marked on the figures).
    report : SweepReport
        The run that computed the map.
    state_names : tuple of str
    """

    scenario: str
    coords: tuple[int, int]
    names: tuple[str, str]
    xs: np.ndarray
    ys: np.ndarray
    base: np.ndarray
    gamma: float | None
    settings: list[tuple[int, int]]
    status: dict[tuple[int, int], np.ndarray]
    feasible: dict[tuple[int, int], np.ndarray]
    J: dict[tuple[int, int], np.ndarray]
    min_barrier: dict[tuple[int, int], np.ndarray]
    x0: np.ndarray | None = None
    report: Any = None
    state_names: tuple[str, ...] = ()

    def fraction_feasible(self, N: int, M: int) -> float:
        """Share of the grid from which the closed loop stays feasible."""
        return float(self.feasible[(N, M)].mean())

    def rows(self) -> list[dict[str, Any]]:
        """One dict per grid point and setting (the CSV rows)."""
        out = []
        for N, M in self.settings:
            for j, y in enumerate(self.ys):
                for i, x in enumerate(self.xs):
                    out.append(
                        {
                            "N": N,
                            "M": M,
                            self.names[0]: float(x),
                            self.names[1]: float(y),
                            "status": str(self.status[(N, M)][j, i]),
                            "feasible": bool(self.feasible[(N, M)][j, i]),
                            "J": _none(self.J[(N, M)][j, i]),
                            "min_barrier": _none(self.min_barrier[(N, M)][j, i]),
                        }
                    )
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (per setting: share feasible, converged, J range)."""
        per = []
        for N, M in self.settings:
            st = self.status[(N, M)]
            J = self.J[(N, M)]
            per.append(
                {
                    "N": N,
                    "M": M,
                    "points": int(st.size),
                    "feasible": int(self.feasible[(N, M)].sum()),
                    "converged": int((st == "ok").sum()),
                    "infeasible_at_start": int((st == "infeasible at start").sum()),
                    "J_min": _none(np.nanmin(J)) if np.isfinite(J).any() else None,
                    "J_max": _none(np.nanmax(J)) if np.isfinite(J).any() else None,
                }
            )
        return {
            "scenario": self.scenario,
            "coordinates": list(self.names),
            "xs": [float(v) for v in self.xs],
            "ys": [float(v) for v in self.ys],
            "base": [float(v) for v in self.base],
            "gamma": self.gamma,
            "settings": per,
        }


def _none(v) -> float | None:
    v = float(v)
    return None if not math.isfinite(v) else v


def feasibility_map(
    scenario: str | Path | ScenarioRef,
    N: Sequence[int] | int | None = None,
    M: Sequence[int] | int | None = None,
    *,
    nx: int = 21,
    ny: int | None = None,
    xlim: Sequence[float] = DEFAULT_WINDOW,
    ylim: Sequence[float] = DEFAULT_WINDOW,
    xs: Sequence[float] | None = None,
    ys: Sequence[float] | None = None,
    coords: Sequence[int | str] = (0, 1),
    base: Sequence[float] | None = None,
    gamma: float | None = None,
    max_steps: int | None = None,
    db: str | Path | None = None,
    **run_kwargs: Any,
) -> FeasibilityMap:
    """Run the closed loop from every point of a grid, for every ``(N, M)``.

    Parameters
    ----------
    scenario : str, Path or ScenarioRef
    N, M : int or sequence of int, optional
        Default: the scenario's (pairs with ``M > N`` are skipped).
    nx, ny : int
        Grid points per axis over ``xlim`` x ``ylim`` (``ny`` defaults to ``nx``).
    xlim, ylim : (float, float)
        Window (default ``(-1.5, 1.5)`` each).
    xs, ys : sequence of float, optional
        Explicit grid values instead of ``nx``/``xlim`` (``ny``/``ylim``).
    coords : two names or indices
        The gridded coordinates (default the first two: the positions of the paper).
    base : sequence of float, optional
        The other coordinates of every start (default zeros: e.g. zero velocity).
    gamma : float, optional
        CBF decay rate of every barrier (default: the scenario's).
    max_steps : int, optional
        Step limit (default: the scenario's).
    db : str or Path, optional
        Keep the results in this store (and resume from it).
    **run_kwargs
        Passed to :func:`~chmpc.sweeps.run_sweep` (``workers``, ``dask``, ``chunk``,
        ``progress``).

    Returns
    -------
    FeasibilityMap
    """
    ref = _ref(scenario)
    sc = ref.scenario
    n = sc.problem.n_x
    names = sc.state_names or tuple(f"x{i + 1}" for i in range(n))
    c = resolve_coordinates(list(coords), names, "coords")
    if len(c) != 2:
        raise ConfigurationError(f"coords: a map needs two coordinates, got {len(c)}")
    gx = np.asarray(xs, dtype=float) if xs is not None else _axis(xlim, nx, "xlim", "nx")
    gy = (
        np.asarray(ys, dtype=float)
        if ys is not None
        else _axis(ylim, nx if ny is None else ny, "ylim", "ny")
    )
    b = np.zeros(n) if base is None else np.asarray(base, dtype=float)
    if b.shape != (n,):
        raise ConfigurationError(f"base: expected {n} numbers, got {len(b)}")
    X = grid_states(b, c, [gx, gy])  # gx slowest
    spec = SweepSpec.build(
        ref,
        N,
        M,
        X,
        gamma=None if gamma is None else [gamma],
        compute=ComputeOptions(max_steps=max_steps),
        name=f"map {sc.name}",
    )
    plan = plan_sweep(spec)
    rep = run_sweep(plan, db, keep_results=True, **run_kwargs)
    by_key = {r.key: r for r in rep.results}
    K = X.shape[0]
    settings = [(Nv, Mv) for Nv, Mv, _ in spec.settings()]
    status, feas, Jm, hm = {}, {}, {}, {}
    for s, (Nv, Mv) in enumerate(settings):
        st = np.empty(K, dtype=object)
        J = np.full(K, np.nan)
        h = np.full(K, np.nan)
        for k in range(K):
            r: PointResult = by_key[plan.points[s * K + k].key]
            label = r.status or "error"
            if label == "infeasible" and r.failure_step == 0:
                label = "infeasible at start"
            st[k] = label
            if r.status == "ok" and r.J is not None:
                J[k] = r.J
            if r.min_barrier is not None and r.failure_step != 0:
                h[k] = r.min_barrier
        shape = (gx.size, gy.size)
        status[(Nv, Mv)] = st.reshape(shape).T.astype(str)
        feas[(Nv, Mv)] = np.isin(status[(Nv, Mv)], ("ok", "max_steps"))
        Jm[(Nv, Mv)] = J.reshape(shape).T
        hm[(Nv, Mv)] = h.reshape(shape).T
    return FeasibilityMap(
        sc.name,
        (c[0], c[1]),
        (names[c[0]], names[c[1]]),
        gx,
        gy,
        b,
        gamma,
        settings,
        status,
        feas,
        Jm,
        hm,
        None if sc.x0 is None else sc.x0.copy(),
        rep,
        tuple(names),
    )


def _axis(lim: Sequence[float], num: int, key: str, nkey: str) -> np.ndarray:
    if len(lim) != 2 or not lim[0] < lim[1]:
        raise ConfigurationError(f"{key}: expected LO HI with LO < HI, got {list(lim)}")
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise ConfigurationError(f"{nkey}: expected a positive integer, got {num!r}")
    return np.linspace(float(lim[0]), float(lim[1]), num)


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
        coordinates, shades the unsafe set with :func:`chmpc.plotting.shade_unsafe`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm, TwoSlopeNorm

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
    ex, ey = _edges(fmap.xs), _edges(fmap.ys)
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
    cmap = cmap.with_extremes(bad="#dddddd")
    mesh = None
    planar = (
        constraints is not None
        and fmap.coords == (0, 1)
        and bool(constraints.barriers)
        and all(np.allclose(b.c[2:], 0.0) for b in constraints.barriers)
    )
    for r, Nv in enumerate(Ns):
        for col, Mv in enumerate(Ms):
            ax = axes[r, col]
            if (Nv, Mv) not in fmap.status:
                ax.set_axis_off()
                ax.set_title(f"N={Nv}, M={Mv}: M > N")
                continue
            if quantity == "status":
                data = np.vectorize(lambda s: STATUS_CODES.get(s, np.nan), otypes=[float])(
                    fmap.status[(Nv, Mv)]
                )
                title = f"N={Nv}, M={Mv}: {100 * fmap.fraction_feasible(Nv, Mv):.0f}% feasible"
            else:
                data = getattr(fmap, quantity)[(Nv, Mv)]
                title = f"N={Nv}, M={Mv}"
            mesh = ax.pcolormesh(
                ex, ey, np.ma.masked_invalid(data), cmap=cmap, norm=norm, shading="flat"
            )
            if constraints is not None:
                if quantity == "status" and planar:
                    shade_unsafe(ax, constraints, (ex[0], ex[-1]), (ey[0], ey[-1]), resolution=150)
                else:
                    _barrier_lines(ax, constraints, fmap)
            if fmap.x0 is not None:
                px, py = fmap.x0[fmap.coords[0]], fmap.x0[fmap.coords[1]]
                if ex[0] <= px <= ex[-1] and ey[0] <= py <= ey[-1]:
                    ax.plot(px, py, "*", color="k", ms=10, mfc="w", label="scenario x0")
            ax.set_xlim(ex[0], ex[-1])
            ax.set_ylim(ey[0], ey[-1])
            ax.set_title(title, fontsize=9)
            ax.set_xlabel(fmap.names[0])
            ax.set_ylabel(fmap.names[1])
    if mesh is not None:
        cb = fig.colorbar(mesh, ax=axes, shrink=0.8)
        if quantity == "status":
            cb.set_ticks(list(STATUS_CODES.values()))
            cb.set_ticklabels(list(STATUS_CODES))
        else:
            cb.set_label("closed-loop cost J" if quantity == "J" else "smallest barrier value")
    others = ", ".join(
        f"{i}={fmap.base[k]:g}" for k, i in enumerate(_names_of(fmap)) if k not in fmap.coords
    )
    what = {
        "status": "closed-loop outcome",
        "J": "closed-loop cost J",
        "min_barrier": "smallest barrier value",
    }
    fig.suptitle(f"{fmap.scenario}: {what[quantity]}" + (f" ({others})" if others else ""))
    return fig


def _names_of(fmap: FeasibilityMap) -> list[str]:
    n = fmap.base.size
    if len(fmap.state_names) == n:
        return list(fmap.state_names)
    names = [f"x{i + 1}" for i in range(n)]
    names[fmap.coords[0]], names[fmap.coords[1]] = fmap.names
    return names


def write_map(fmap: FeasibilityMap, out: str | Path, constraints=None) -> list[Path]:
    """Write ``map.csv``, ``map.json`` and the three heat maps (PNG and SVG) to ``out``."""
    from .io import write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = fmap.rows()
    header = list(rows[0]) if rows else []
    files = [write_csv(out / "map.csv", header, [[r[h] for h in header] for r in rows])]
    p = out / "map.json"
    p.write_text(json.dumps(fmap.to_dict(), indent=2, allow_nan=False) + "\n")
    files.append(p)
    for q in ("status", "J", "min_barrier"):
        files += save_figure(plot_map(fmap, q, constraints), out / f"map_{q}")
    return files


# ------------------------------------------------------------------------------------------
# certificate over a set
# ------------------------------------------------------------------------------------------


@dataclass
class SetCertificate:
    """Theorem 1's certificate with beta taken over ``K`` samples of the safe set.

    Attributes
    ----------
    scenario : str
    N, M : int
    K : int
    seed : int
    method : str
    coords : tuple of int
        The sampled coordinates (the others fixed at ``base``).
    samples : ndarray (K, n)
        The states, in sample order.
    state_beta : ndarray (K,)
        The largest beta-matrix entry at each sample alone (NaN: no usable entry, e.g. an
        infeasible sample).
    state_beta_row : list of (int or None)
        The condition (row) where it is attained.
    state_VN : ndarray (K,)
        ``V_N`` at each sample (NaN where infeasible).
    feasible : ndarray of bool (K,)
        Every value-function solve at the sample succeeded.
    beta : float or None
        The largest ``state_beta``: the beta over the samples.
    argmax : int or None
        The sample that attains it.
    beta_vs_K : ndarray (K,)
        Beta over the first ``k`` samples, ``k = 1 .. K`` (non-decreasing; NaN until a sample
        is usable).
    records : list of int
        Samples at which ``beta_vs_K`` increases (the last one is ``argmax``).
    alpha : float or None
        ``1 - beta**(M+1) / (beta+1)**(M-1)``.
    beta_threshold : float
        ``beta*(M)``: ``alpha > 0`` iff ``beta < beta*(M)``.
    stability_constraint_horizon : int or None
    theorem_applies : bool
        ``N >= 2``, ``1 <= M <= N-1``, a usable beta and ``alpha > 0``.
    bounds : ndarray (K,)
        ``V_N(x) / alpha`` at every sample (NaN without a bound).
    x0, x0_J, x0_VN, x0_bound : optional
        The scenario's start, its closed-loop cost, ``V_N(x0)`` and ``V_N(x0) / alpha``.
    x0_in_set : bool or None
        Whether the scenario's start lies in the sampled set.
    report : SweepReport
    """

    scenario: str
    N: int
    M: int
    K: int
    seed: int
    method: str
    coords: tuple[int, ...]
    names: tuple[str, ...]
    samples: np.ndarray
    state_beta: np.ndarray
    state_beta_row: list[int | None]
    state_VN: np.ndarray
    feasible: np.ndarray
    beta: float | None
    argmax: int | None
    beta_vs_K: np.ndarray
    records: list[int]
    alpha: float | None
    beta_threshold: float | None
    stability_constraint_horizon: int | None
    theorem_applies: bool
    bound_reason: str
    bounds: np.ndarray
    x0: np.ndarray | None = None
    x0_in_set: bool | None = None
    x0_J: float | None = None
    x0_VN: float | None = None
    x0_bound: float | None = None
    report: Any = None
    extras: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (per-sample values in ``samples.csv``)."""
        return {
            "scenario": self.scenario,
            "N": self.N,
            "M": self.M,
            "K": self.K,
            "seed": self.seed,
            "method": self.method,
            "coordinates": [self.names[i] for i in self.coords],
            "feasible_samples": int(self.feasible.sum()),
            "beta": self.beta,
            "argmax": self.argmax,
            "argmax_state": None if self.argmax is None else self.samples[self.argmax].tolist(),
            "argmax_row": None if self.argmax is None else self.state_beta_row[self.argmax],
            "records": self.records,
            "alpha": _none(self.alpha) if self.alpha is not None else None,
            "beta_threshold": self.beta_threshold,
            "stability_constraint_horizon": self.stability_constraint_horizon,
            "theorem_applies": self.theorem_applies,
            "bound_reason": self.bound_reason,
            "beta_vs_K": [_none(v) for v in self.beta_vs_K],
            "x0": None if self.x0 is None else self.x0.tolist(),
            "x0_in_set": self.x0_in_set,
            "x0_J": self.x0_J,
            "x0_V_N": self.x0_VN,
            "x0_bound": self.x0_bound,
        }

    def format(self) -> str:
        """Human-readable summary."""

        def f(v, spec=".6g"):
            return "n/a" if v is None else format(v, spec)

        lines = [
            f"scenario {self.scenario}: N={self.N} M={self.M}; {self.K} samples ({self.method}, seed"
            f" {self.seed}) over {', '.join(self.names[i] for i in self.coords)};"
            f" {int(self.feasible.sum())} feasible",
            f"  beta over the samples = {f(self.beta)} (sample {self.argmax}"
            + (
                f", row {self.state_beta_row[self.argmax]}, x = "
                f"{np.array2string(self.samples[self.argmax], precision=4, separator=', ')})"
                if self.argmax is not None
                else ")"
            ),
            f"  alpha = {f(self.alpha)}  (beta*(M={self.M}) = {f(self.beta_threshold, '.5g')});"
            f" stability constraint horizon floor(r)+1 = {f(self.stability_constraint_horizon, 'd')}",
        ]
        if self.theorem_applies:
            fin = self.bounds[np.isfinite(self.bounds)]
            lines.append(
                f"  bound J(x) <= V_N(x)/alpha = {1 / self.alpha:.6g} V_N(x) for every sampled start"
                + (f" (largest {fin.max():.6g})" if fin.size else "")
            )
        else:
            lines.append(f"  no bound: {self.bound_reason}")
        if self.x0 is not None:
            lines.append(
                f"  scenario x0 (in the set: {self.x0_in_set}): J = {f(self.x0_J)},"
                f" V_N(x0) = {f(self.x0_VN)}, bound V_N(x0)/alpha = {f(self.x0_bound)}"
            )
        return "\n".join(lines) + "\n"


def certify_set(
    scenario: str | Path | ScenarioRef,
    N: int | None = None,
    M: int | None = None,
    K: int = 200,
    seed: int = 0,
    *,
    method: str = "hit-and-run",
    coords: Sequence[int | str] | None = None,
    base: Sequence[float] | None = None,
    lower=None,
    upper=None,
    margin: float = 0.0,
    default_bound: float | None = DEFAULT_WINDOW[1],
    db: str | Path | None = None,
    **run_kwargs: Any,
) -> SetCertificate:
    """Beta, alpha and the bound of Theorem 1 over ``K`` seeded samples of the safe set.

    Each sample's beta-matrix column is computed as a sweep point
    (``ComputeOptions(closed_loop=False, state_certificate=True)``), so the samples are
    spread over the workers; the beta over the first ``k`` samples is the running maximum
    (the samples have the prefix property, see :mod:`chmpc.sampling`).

    Parameters
    ----------
    scenario : str, Path or ScenarioRef
    N, M : int, optional
        Default: the scenario's.
    K : int
        Number of samples.
    seed : int
    method : {"hit-and-run", "rejection"}
    coords : names or indices, optional
        The sampled coordinates (default all); the others are fixed at ``base``.
    base : sequence of float, optional
        Default zeros.
    lower, upper : float or sequence, optional
        A box on the sampled coordinates.
    margin : float
        Sample ``c.x + d >= margin``.
    default_bound : float or None
        Bound used where the set is unbounded and no ``lower``/``upper`` is given (default
        1.5: the position wedge of the paper's example is unbounded).
    db : str or Path, optional
        Keep (and resume from) a store.
    **run_kwargs
        For :func:`~chmpc.sweeps.run_sweep`.

    Returns
    -------
    SetCertificate
    """
    ref = _ref(scenario)
    sc = ref.scenario
    Nv = sc.problem.N if N is None else int(N)
    Mv = (sc.problem.M if N is None else min(sc.problem.M, Nv)) if M is None else int(M)
    ss = SafeSet.from_scenario(sc, coords, base, lower, upper, margin, default_bound)
    X = ss.sample(K, seed, method)
    spec = SweepSpec.build(
        ref,
        Nv,
        Mv,
        X,
        compute=ComputeOptions(closed_loop=False, state_certificate=True),
        name=f"certify-set {sc.name}",
        seed=seed,
    )
    plan = plan_sweep(spec)
    rep = run_sweep(plan, db, keep_results=True, **run_kwargs)
    by_key = {r.key: r for r in rep.results}
    res = [by_key[p.key] for p in plan.points]
    sb = np.array([np.nan if r.state_beta is None else r.state_beta for r in res])
    rows = [r.state_beta_row for r in res]
    VN = np.array([np.nan if r.state_VN is None else r.state_VN for r in res])
    feas = np.array([bool(r.state_values_computed) for r in res], dtype=bool)
    run = np.full(len(res), np.nan)
    records: list[int] = []
    best = -np.inf
    for k, v in enumerate(sb):
        if np.isfinite(v) and v > best:
            best = v
            records.append(k)
        run[k] = best if np.isfinite(best) else np.nan
    beta = float(best) if records else None
    argmax = records[-1] if records else None
    alpha = hor = None
    thr = beta_threshold(Mv) if Mv >= 1 else None
    if beta is not None and Mv >= 1:
        alpha = alpha_from_beta(beta, Mv)
        hor = stability_constraint_horizon(beta)[0]
    reason = ""
    if not (Nv >= 2 and 1 <= Mv <= Nv - 1):
        reason = f"Theorem 1 needs N >= 2 and 1 <= M <= N-1 (N = {Nv}, M = {Mv})"
    elif beta is None:
        reason = "no usable sample (all infeasible or excluded)"
    elif not alpha > 0:
        reason = (
            f"alpha = {alpha:.4g} <= 0: beta = {beta:.4g} is not below beta*(M={Mv}) = {thr:.4g}"
        )
    applies = not reason
    bounds = VN / alpha if applies else np.full(len(res), np.nan)
    cert = SetCertificate(
        sc.name,
        Nv,
        Mv,
        int(K),
        int(seed),
        method,
        ss.coords,
        tuple(ss.state_names),
        X,
        sb,
        rows,
        VN,
        feas,
        beta,
        argmax,
        run,
        records,
        alpha,
        thr,
        hor,
        applies,
        reason,
        bounds,
        report=rep,
    )
    if sc.x0 is not None:
        from .closed_loop import simulate

        ctrl = sc.controller(Nv, Mv)
        cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol, "stop")
        cert.x0 = sc.x0.copy()
        cert.x0_in_set = bool(ss.contains(sc.x0[None, :])[0])
        cert.x0_J = cl.J if cl.status == "ok" else None
        cert.x0_VN = cl.open_loop_value
        if applies and cl.open_loop_value is not None:
            cert.x0_bound = cl.open_loop_value / alpha
    return cert


def plot_beta_vs_K(cert: SetCertificate):
    """Beta over the first ``k`` samples against ``k``, the samples' own betas and ``beta*(M)``."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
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
            label=rf"$\beta^*(M={cert.M})$: $\alpha > 0$ below",
        )
    ax.set_xscale("log")
    ax.set_xlabel("number of samples k")
    ax.set_ylabel(r"$\beta$")
    ax.set_title(
        f"{cert.scenario}: N={cert.N}, M={cert.M}, beta over samples of the safe set", fontsize=9
    )
    ax.legend(fontsize=8)
    return fig


def plot_set_samples(cert: SetCertificate, constraints=None):
    """The samples in the plane of the first two sampled coordinates, coloured by their beta.

    The sample that attains beta is a star; infeasible samples are grey crosses.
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
    ok = np.isfinite(cert.state_beta)
    sc = ax.scatter(P[ok, 0], P[ok, 1], c=cert.state_beta[ok], s=14, cmap="viridis")
    if (~ok).any():
        ax.plot(P[~ok, 0], P[~ok, 1], "x", color="0.5", ms=4, label="no usable beta (infeasible)")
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
    ax.set_xlabel(cert.names[i])
    ax.set_ylabel(cert.names[j])
    ax.set_title(f"{cert.scenario}: {cert.K} samples (N={cert.N}, M={cert.M})", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    return fig


def write_set_certificate(cert: SetCertificate, out: str | Path, constraints=None) -> list[Path]:
    """Write ``certify_set.json``, ``samples.csv`` and the two figures to ``out``."""
    from .io import write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p = out / "certify_set.json"
    p.write_text(json.dumps(cert.to_dict(), indent=2, allow_nan=False) + "\n")
    files = [p]
    header = ["k", *cert.names, "beta", "beta_row", "V_N", "bound", "beta_first_k"]
    rows = [
        [
            k,
            *cert.samples[k],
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
    files += save_figure(plot_set_samples(cert, constraints), out / "samples")
    return files
