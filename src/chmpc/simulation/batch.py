"""Closed loops from many starts in one call (:func:`simulate_many`).

Each loop is the one :func:`~chmpc.simulation.simulate` runs from that start on a reset
controller (``controller.reset()`` before every start: no warm start carries over from one
loop to the next, so the order of the starts changes nothing).  The nominal loops of a
controller with a lean stepper (:class:`~chmpc.linear.controller.ConstraintHorizonMPC` on
DAQP or qpmad) run on the same loop code as ``simulate`` but skip the typed per-loop result:
what a study reads of a loop (status, ``J``, safety, steps, ``V_N(x0)``) is formed for all
loops at once, the barrier values of all states in one product.  Loops with a plant,
disturbances or measurement noise (Monte Carlo runs: one seed per start) and controllers
without a lean stepper go through ``simulate`` per start; the table is the same.

A failed start never stops the others: the default policy is ``"stop"``, and that loop's row
says ``infeasible`` (``failure_step`` 0 for an infeasible start).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.deferred import LoopRow
from chmpc.simulation.closed_loop import (
    DEFAULT_TOL,
    InfeasiblePolicy,
    NominalLoop,
    as_policy,
    check_controller,
    check_limits,
    defers_checks,
    loop_status,
    loop_stepper,
    nominal_loop,
    nominal_run,
    simulate,
)
from chmpc.simulation.result import SAFETY_TOL, ClosedLoopResult

__all__ = ["ClosedLoopBatch", "simulate_many"]


@dataclass
class ClosedLoopBatch:
    """The closed loops from ``K`` starts: one row per start, trajectories stacked.

    Per-start arrays (length ``K``, in the order of the starts):

    Attributes
    ----------
    x0 : ndarray (K, n)
    status : ndarray of str
        As :attr:`ClosedLoopResult.status`: ``ok`` (converged), ``max_steps``, ``infeasible``,
        ``solver_failed`` or ``diverged``.
    converged, safe : ndarray of bool
        :attr:`ClosedLoopResult.converged` and :attr:`ClosedLoopResult.safe`.
    J : ndarray
        Closed-loop cost (of the steps applied, whatever the status).
    T : ndarray of int
        Applied steps.
    V_N0 : ndarray
        ``V_N(x0)`` (NaN where the first solve failed).
    min_barrier, max_state_violation : ndarray
        Over the loop's states (NaN where the problem has no barrier / no state polytope).
    failure_step : ndarray of int
        Step of the failed solve (-1: none; 0: an infeasible start).
    solves, iterations : ndarray of int
        Solver calls (applied steps plus a failed solve) and their iterations.
    solve_seconds : ndarray
        The loop's time in the solver (the sum of :attr:`ClosedLoopResult.solve_times`).
    states : ndarray (sum(T + 1), n) or None
        The loops' states, one after another (``None`` with ``trajectories=False``); loop
        ``i`` is ``states_of(i)``.
    inputs, stage_costs : ndarray (sum(T), m) and (sum(T),), or None
        The applied inputs and stage costs, stacked the same way (``inputs_of(i)``).
    controller, solver : str
    N, M : int or None
    tol : float
    """

    x0: np.ndarray
    status: np.ndarray
    converged: np.ndarray
    safe: np.ndarray
    J: np.ndarray
    T: np.ndarray
    V_N0: np.ndarray
    min_barrier: np.ndarray
    max_state_violation: np.ndarray
    failure_step: np.ndarray
    solves: np.ndarray
    iterations: np.ndarray
    solve_seconds: np.ndarray
    states: np.ndarray | None = None
    inputs: np.ndarray | None = None
    stage_costs: np.ndarray | None = None
    controller: str = ""
    solver: str = ""
    N: int | None = None
    M: int | None = None
    tol: float = DEFAULT_TOL
    _offsets: np.ndarray = field(default=None, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self._offsets = np.concatenate([[0], np.cumsum(self.T)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.T.shape[0])

    def _trajectories(self) -> None:
        if self.states is None:
            raise ConfigurationError(
                "trajectories: this batch kept none (simulate_many(..., trajectories=True))"
            )

    def states_of(self, i: int) -> np.ndarray:
        """The states ``x(0) .. x(T)`` of loop ``i`` (a view, shape ``(T + 1, n)``)."""
        self._trajectories()
        a, b = self._offsets[i], self._offsets[i + 1]
        return self.states[a + i : b + i + 1]

    def inputs_of(self, i: int) -> np.ndarray:
        """The applied inputs ``u(0) .. u(T-1)`` of loop ``i`` (a view, shape ``(T, m)``)."""
        self._trajectories()
        return self.inputs[self._offsets[i] : self._offsets[i + 1]]

    def stage_costs_of(self, i: int) -> np.ndarray:
        """The stage costs of loop ``i`` (a view, shape ``(T,)``)."""
        self._trajectories()
        return self.stage_costs[self._offsets[i] : self._offsets[i + 1]]

    @property
    def feasible(self) -> np.ndarray:
        """The loop never met a failed solve (``ok`` or ``max_steps``)."""
        return np.isin(self.status, ("ok", "max_steps"))

    def __repr__(self) -> str:
        counts = ", ".join(
            f"{s}: {int(c)}"
            for s, c in zip(*np.unique(self.status, return_counts=True), strict=True)
        )
        return (
            f"ClosedLoopBatch(K={len(self)}, {{{counts}}}, safe={int(self.safe.sum())},"
            f" steps={int(self.T.sum())}, controller={self.controller!r})"
        )


def simulate_many(
    controller,
    x0s,
    max_steps: int = 200,
    tol: float = DEFAULT_TOL,
    on_infeasible: str | InfeasiblePolicy = InfeasiblePolicy.STOP,
    *,
    trajectories: bool = True,
    plant=None,
    disturbance=None,
    measurement_noise=None,
    seeds: Sequence[int] | None = None,
) -> ClosedLoopBatch:
    """Run the closed loop of ``controller`` from every row of ``x0s`` (see the module docstring).

    Parameters
    ----------
    controller : Controller
    x0s : array_like, shape (K, n)
        The starts, one per row (``K >= 1``).
    max_steps, tol
        As for :func:`~chmpc.simulation.simulate`, the same for every start.
    on_infeasible : {"stop", "shifted", "raise"}
        Default ``"stop"``: a failed solve ends that loop only.  ``"raise"`` raises at the
        first failed solve of any loop, as ``simulate`` does.
    trajectories : bool
        Keep the stacked states, inputs and stage costs (default); ``False`` keeps the table
        only (a map of a million starts).
    plant, disturbance, measurement_noise
        As for ``simulate``, the same for every start.
    seeds : sequence of int, optional
        One seed per start for the random draws (a Monte Carlo run: the same start repeated,
        one seed each).

    Returns
    -------
    ClosedLoopBatch

    Raises
    ------
    ConfigurationError
        On a bad controller, ``x0s`` (the message names the row), ``max_steps``, ``tol``,
        policy, ``seeds`` or uncertainty argument.
    InfeasibleError
        With ``on_infeasible="raise"``.
    """
    policy = as_policy(on_infeasible)
    check_controller(controller)
    X0 = _starts(controller, x0s)
    max_steps, tol = check_limits(controller, max_steps, tol)
    K = X0.shape[0]
    if seeds is not None:
        seeds = list(seeds)
        if len(seeds) != K:
            raise ConfigurationError(f"seeds: expected one seed per start ({K}), got {len(seeds)}")
    reset = getattr(controller, "reset", None)
    uncertain = plant is not None or disturbance is not None or measurement_noise is not None
    if uncertain or seeds is not None:
        return _by_simulate(
            controller, X0, max_steps, tol, policy, trajectories,
            dict(plant=plant, disturbance=disturbance, measurement_noise=measurement_noise),
            seeds, reset,
        )  # fmt: skip
    loops = []
    cold = False  # the last loop failed on the kernel: it reset the solver, nothing ran since
    for x in X0:
        if callable(reset) and not cold:
            reset()
        stepper = loop_stepper(controller)  # as simulate: u(-1), reference and clock from 0
        if defers_checks(stepper, policy):
            loops.append(nominal_run(controller, stepper, x, max_steps, tol, policy, row=True))
            cold = loops[-1].failure is not None
        else:
            rec, T, conv, failure = nominal_loop(controller, stepper, x, max_steps, tol, policy)
            row = LoopRow(
                rec.states,
                rec.inputs,
                rec.stage_costs,
                rec.value0 if T and rec.statuses[0] is SolveStatus.OPTIMAL else None,
                int(rec.iterations.sum()),
                float(rec.solve_times.sum()),
            )
            loops.append(NominalLoop(row, T, conv, failure))
    return _table(controller, X0, loops, tol, trajectories)


def _starts(controller, x0s) -> np.ndarray:
    """``x0s`` as a checked (K, n) array (each row as ``simulate`` checks ``x0``)."""
    n = controller.system.n_x
    try:
        X = np.array(x0s, dtype=float)
    except (TypeError, ValueError):
        raise ConfigurationError(f"x0s: expected a (K, {n}) array of numbers") from None
    if X.ndim != 2 or X.shape[1] != n or X.shape[0] < 1:
        raise ConfigurationError(f"x0s: expected a (K, {n}) array with K >= 1, got shape {X.shape}")
    return np.array([controller.system.check_state(x, f"x0s[{i}]") for i, x in enumerate(X)])


def _table(controller, X0, loops: list[NominalLoop], tol, trajectories) -> ClosedLoopBatch:
    """The batch of nominal loops (each with a :class:`LoopRow` as its records)."""
    T = np.array([lp.T for lp in loops], dtype=np.int64)
    conv = np.array([lp.converged for lp in loops], dtype=bool)
    fail = np.array(
        [-1 if lp.failure is None else int(lp.failure["step"]) for lp in loops], np.int64
    )
    status = np.array([loop_status(lp.converged, lp.failure) for lp in loops])
    rows = [lp.records for lp in loops]
    V0 = np.array([np.nan if r.value0 is None else r.value0 for r in rows], dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged loop has huge states
        J = np.array(
            [float(np.sum(r.stage_costs)) if t else 0.0 for r, t in zip(rows, T, strict=True)]
        )
        X = np.concatenate([r.states for r in rows])
        hmin, viol = _safety_stats(controller.constraints, X, T + 1)
    safe = _safe(hmin, viol, T, status)
    iters = np.array([r.iterations for r in rows], dtype=np.int64)
    secs = np.array([r.solve_seconds for r in rows], dtype=float)
    out = ClosedLoopBatch(
        X0, status, conv, safe, J, T, V0, hmin, viol, fail, T + (fail >= 0), iters, secs,
        controller=controller.name, solver=getattr(controller, "solver", ""),
        N=getattr(controller, "N", None), M=getattr(controller, "M", None), tol=tol,
    )  # fmt: skip
    if trajectories:
        out.states = X
        out.inputs = np.concatenate([r.inputs for r in rows])
        out.stage_costs = np.concatenate([r.stage_costs for r in rows])
    return out


def _safety_stats(cons, X: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest barrier value and largest state violation over each run of ``lengths`` rows."""
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    K = lengths.shape[0]
    hmin = np.full(K, np.nan)
    viol = np.full(K, np.nan)
    if cons.barriers:
        hmin = np.minimum.reduceat(cons.barrier_values(X).min(axis=1), starts)
    if cons.state_polytopes:
        viol = np.maximum.reduceat(cons.state_violation(X), starts)
    return hmin, viol


def _safe(hmin, viol, T, status) -> np.ndarray:
    """:attr:`ClosedLoopResult.safe` per loop (NaN: no such constraint)."""
    ok = np.isnan(hmin) | (hmin >= -SAFETY_TOL)
    ok &= np.isnan(viol) | (viol <= SAFETY_TOL)
    return ok & ~((T == 0) & (status != "ok"))


def _by_simulate(controller, X0, max_steps, tol, policy, trajectories, unc, seeds, reset):
    """The batch by one :func:`simulate` per start (loops with uncertainty)."""
    res: list[ClosedLoopResult] = []
    for i, x in enumerate(X0):
        if callable(reset):
            reset()
        seed = None if seeds is None else seeds[i]
        res.append(simulate(controller, x, max_steps, tol, policy, **unc, seed=seed))

    def arr(get, dtype=float):
        return np.array([get(r) for r in res], dtype=dtype)

    T = arr(lambda r: r.T, np.int64)
    fail = arr(lambda r: -1 if r.failure is None else int(r.failure["step"]), np.int64)
    out = ClosedLoopBatch(
        X0, arr(lambda r: r.status, str), arr(lambda r: r.converged, bool),
        arr(lambda r: r.safe, bool), arr(lambda r: r.J), T,
        arr(lambda r: np.nan if r.open_loop_value is None else r.open_loop_value),
        arr(lambda r: np.nan if r.min_barrier is None else r.min_barrier),
        arr(lambda r: np.nan if r.max_state_violation is None else r.max_state_violation),
        fail, T + (fail >= 0), arr(lambda r: int(r.iterations.sum()), np.int64),
        arr(lambda r: float(r.solve_times.sum())),
        controller=controller.name, solver=getattr(controller, "solver", ""),
        N=getattr(controller, "N", None), M=getattr(controller, "M", None), tol=tol,
    )  # fmt: skip
    if trajectories:
        out.states = np.concatenate([r.states for r in res])
        out.inputs = np.concatenate([r.inputs for r in res])
        out.stage_costs = np.concatenate([r.stage_costs for r in res])
    return out
