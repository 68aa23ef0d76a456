"""Feasibility, cost and margin maps over a grid of initial states, run as a sweep."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chmpc._validation import Summary, finite_or_none, short_number
from chmpc.errors import ConfigurationError
from chmpc.studies.plan import plan_sweep
from chmpc.studies.records import PointResult
from chmpc.studies.run import run_sweep
from chmpc.studies.sampling import grid_states, resolve_coordinates
from chmpc.studies.scenario_ref import ScenarioRef, resolve_scenario
from chmpc.studies.spec import ComputeOptions, SweepSpec
from chmpc.studies.summary import map_table

__all__ = ["STATUS_CODES", "DEFAULT_WINDOW", "MAX_POINTS", "FeasibilityMap", "feasibility_map"]

STATUS_CODES = {"infeasible at start": 0, "infeasible": 1, "max_steps": 2, "ok": 3}
DEFAULT_WINDOW = (-1.5, 1.5)
MAX_POINTS = 1_000_000
"""The most closed loops one map runs (grid points times ``(N, M)`` settings): about two
hours on two cores for the paper's scenario; split a larger study into several maps."""


def _ref(scenario: str | Path | ScenarioRef) -> ScenarioRef:
    return scenario if isinstance(scenario, ScenarioRef) else resolve_scenario(scenario)


def _seq(v, default) -> tuple:
    if v is None:
        return (default,)
    return tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else (v,)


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
    state_units : tuple of str
        The scenario's units of the states (empty: none given), for axis labels.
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
    state_units: tuple[str, ...] = ()

    def __repr__(self) -> str:
        """One line: the grid, the settings and the share of feasible starts of each."""
        share = ", ".join(
            f"({N}, {M}): {short_number(self.fraction_feasible(N, M))}" for N, M in self.settings
        )
        return (
            f"FeasibilityMap(scenario={self.scenario!r}, grid={self.xs.size}x{self.ys.size} over"
            f" {self.names[0]}, {self.names[1]}, feasible share per (N, M)={{{share}}})"
        )

    def summary(self) -> Summary:
        """The table ``chmpc map`` prints (:func:`chmpc.studies.summary.map_table`)."""
        return Summary(map_table(self))

    def fraction_feasible(self, N: int, M: int) -> float:
        """Share of the grid from which the closed loop stays feasible."""
        return float(self.feasible[(N, M)].mean())

    def plot(self, quantity: str = "status", scenario: Any = None) -> Any:
        """Heat maps of ``quantity`` (``"status"``, ``"J"``, ``"min_barrier"``) per ``(N, M)``.

        See :func:`chmpc.reports.plotting.plot_feasibility_map`.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_feasibility_map

        return plot_feasibility_map(self, quantity, scenario)

    def to_pandas(self) -> Any:
        """One row per grid point and ``(N, M)``.

        See :func:`chmpc.reports.frames.map_frame` (needs pandas).
        """
        from chmpc.reports.frames import map_frame

        return map_frame(self)

    to_dataframe = to_pandas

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
                            "J": finite_or_none(self.J[(N, M)][j, i]),
                            "min_barrier": finite_or_none(self.min_barrier[(N, M)][j, i]),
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
                    "J_min": finite_or_none(np.nanmin(J)) if np.isfinite(J).any() else None,
                    "J_max": finite_or_none(np.nanmax(J)) if np.isfinite(J).any() else None,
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
        Passed to :func:`~chmpc.studies.run_sweep` (``workers``, ``dask``, ``chunk``,
        ``progress``).

    Returns
    -------
    FeasibilityMap
    """
    ref = _ref(scenario)
    sc = ref.scenario
    names = sc.state_names or tuple(f"x{i + 1}" for i in range(sc.problem.n_x))
    c, gx, gy, b = _map_grid(sc, names, N, M, nx, ny, xlim, ylim, xs, ys, coords, base)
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
    settings = [(Nv, Mv) for Nv, Mv, _ in spec.settings()]
    status, feas, Jm, hm = _map_tables(rep, plan, settings, X.shape[0], (gx.size, gy.size))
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
        tuple(getattr(sc, "state_units", ())),
    )


def _map_grid(sc, names, N, M, nx, ny, xlim, ylim, xs, ys, coords, base):
    """The gridded coordinates, the two axes and the base state, checked (and the size)."""
    n = sc.problem.n_x
    c = resolve_coordinates(list(coords), names, "coords")
    if len(c) != 2:
        raise ConfigurationError(f"coords: a map needs two coordinates, got {len(c)}")
    gx = np.asarray(xs, dtype=float) if xs is not None else _axis(xlim, nx, "xlim", "nx")
    gy = (
        np.asarray(ys, dtype=float)
        if ys is not None
        else _axis(ylim, nx if ny is None else ny, "ylim", "ny")
    )
    Ms = _seq(M, sc.problem.M)
    n_set = max(1, sum(1 for a in _seq(N, sc.problem.N) for b in Ms if b <= a))
    if gx.size * gy.size * n_set > MAX_POINTS:
        raise ConfigurationError(
            f"grid: {gx.size} x {gy.size} starts for {n_set} (N, M) setting(s) is"
            f" {gx.size * gy.size * n_set:.3g} closed loops, more than the {MAX_POINTS} one map"
            " runs; use a coarser grid or fewer settings"
        )
    b = np.zeros(n) if base is None else np.asarray(base, dtype=float)
    if b.shape != (n,):
        raise ConfigurationError(f"base: expected {n} numbers, got {len(b)}")
    return c, gx, gy, b


def _map_tables(rep, plan, settings, K: int, shape: tuple[int, int]):
    """Per ``(N, M)``: the status, feasibility, J and smallest-barrier arrays over the grid."""
    by_key = {r.key: r for r in rep.results}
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
        status[(Nv, Mv)] = st.reshape(shape).T.astype(str)
        feas[(Nv, Mv)] = np.isin(status[(Nv, Mv)], ("ok", "max_steps"))
        Jm[(Nv, Mv)] = J.reshape(shape).T
        hm[(Nv, Mv)] = h.reshape(shape).T
    return status, feas, Jm, hm


def _axis(lim: Sequence[float], num: int, key: str, nkey: str) -> np.ndarray:
    if len(lim) != 2 or not np.isfinite(lim).all() or not lim[0] < lim[1]:
        raise ConfigurationError(f"{key}: expected finite LO HI with LO < HI, got {list(lim)}")
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise ConfigurationError(f"{nkey}: expected a positive integer, got {num!r}")
    if num > MAX_POINTS:
        raise ConfigurationError(f"{nkey}: {num} grid points per axis; at most {MAX_POINTS}")
    return np.linspace(float(lim[0]), float(lim[1]), num)
