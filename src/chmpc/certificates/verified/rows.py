"""The rows of a verified set certificate as independent tasks: serially, on a process pool or Dask.

Each row of Assumption 1 (``("7a", Ñ')`` or ``("7b", n)``) is bounded by its own branch and
bound (:func:`~chmpc.certificates.verified.branch_bound.bound_row`) from the problem alone, so
the rows run in parallel: a :class:`RowTask` carries everything a worker needs (the problem, its
solver, the sublevel ``c`` and the domain's state constraints) and builds its tail programs there.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from chmpc.certificates.near_origin import UnconstrainedTails
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.certificates.verified.branch_bound import RowBound, bound_row
from chmpc.certificates.verified.explicit import ExplicitFailure, bound_row_explicit
from chmpc.certificates.verified.tails import TailProgram
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError

__all__ = ["ROUTES", "EXPLICIT_REGIONS", "RowTask", "Values", "bound_rows", "bound_one_row"]

#: The routes of a row's bound: the explicit MPC's critical regions (falling back to branch and
#: bound where coverage is not proved), branch and bound over simplices, or the automatic choice.
ROUTES = ("auto", "explicit", "simplices")

#: The budget of critical regions per tail of each route that tries the explicit MPC first.
EXPLICIT_REGIONS = {"explicit": 2000, "auto": 300}


class Values:
    """``V_n``, ``l(x, mu_n(x))`` and the unconstrained test of tail ``n`` at many states."""

    def __init__(self, ctrl, tails: UnconstrainedTails):
        self.ev = ValueFunctionEvaluator(ctrl)
        self.tails = tails

    def __call__(self, X: np.ndarray, ns) -> tuple[dict, dict, dict]:
        """``(V, stage, free)``, dicts ``n -> array`` over the rows of ``X`` (``V = inf``: infeasible)."""
        batch = self.ev.evaluate_many(X, ns)
        V, stage, free = {}, {}, {}
        for i, n in enumerate(ns):
            ok = np.array([s is SolveStatus.OPTIMAL for s in batch.status[i]])
            V[n] = np.where(ok, batch.V[i], np.inf)
            stage[n] = np.where(ok, batch.stage[i], np.nan)
            free[n] = ok & self.tails.feasible_many(self.ev.tail(n), X)
        return V, stage, free

    def free_region(self, ns) -> tuple[np.ndarray, np.ndarray] | None:
        """``{x : A x <= b}``: where the unconstrained optimum of every tail in ``ns`` is feasible."""
        A, b = [], []
        for n in ns:
            maps = self.tails._feasibility_maps(self.ev.tail(n))
            qp, gain, rows = maps[1], maps[2], maps[3]
            if gain is None:
                return None
            if rows is not None:
                A.append(rows)
                b.append(qp.w)
            if qp.lb is not None:
                fu, fl = np.isfinite(qp.ub), np.isfinite(qp.lb)
                A += [gain[fu], -gain[fl]]
                b += [qp.ub[fu], -qp.lb[fl]]
        if not A:
            return None
        return np.vstack(A), np.concatenate(b)


@dataclass(frozen=True)
class RowTask:
    """One row to bound: the problem, its solver, the domain and the branch and bound's settings."""

    problem: Any
    solver: str
    solver_options: dict
    kind: str
    n: int
    level: float
    state_rows: tuple[np.ndarray, np.ndarray]
    rtol: float
    max_simplices: int
    route: str = "simplices"

    def inside(self, x: np.ndarray) -> bool:
        """Whether ``x`` satisfies the domain's state constraints."""
        A, b = self.state_rows
        return bool((A @ x <= b + 1e-12 * (1 + np.abs(b))).all())


def _eig(tails: UnconstrainedTails, kind: str, n: int) -> tuple[float, np.ndarray | None]:
    """The row's supremum without active constraints (``ratio - 1``) and its direction."""
    A, B = (tails.P[n], tails.stage_matrix(n)) if kind == "7b" else (tails.P[n + 1], tails.P[n])
    try:
        w, vec = sla.eigh(A, B)
    except np.linalg.LinAlgError:
        return math.inf, None
    return float(w[-1]) - 1.0, vec[:, -1]


def _eig_point(values: Values, ns, direction: np.ndarray, task: RowTask, P: np.ndarray):
    """A state of the domain along ``direction`` near the origin where no constraint is active."""
    d = direction / np.linalg.norm(direction)
    scale = math.sqrt(task.level / max(float(d @ P @ d), 1e-300))
    for k in range(1, 40):
        x = d * scale * 0.5**k
        _, _, free = values(x[None, :], ns)
        if all(free[n][0] for n in ns) and task.inside(x):
            return x
    return None


def bound_one_row(task: RowTask) -> RowBound:
    """Bound one row (runs in a worker: builds the controller and the tail programs it needs)."""
    from chmpc.linear.controller import ConstraintHorizonMPC

    prob = task.problem
    ctrl = ConstraintHorizonMPC.from_problem(prob, task.solver, task.solver_options or None)
    tails = UnconstrainedTails(prob)
    values = Values(ctrl, tails)
    n = task.n
    ns = (n,) if task.kind == "7b" else (n, n + 1)
    programs = {k: TailProgram(prob.tail(k), task.level, task.state_rows) for k in ns}
    eig, direction = _eig(tails, task.kind, n)
    point = None
    if direction is not None and math.isfinite(eig):
        point = _eig_point(values, ns, direction, task, tails.P[n])
    why, t0 = None, time.perf_counter()
    if task.route in ("explicit", "auto"):
        try:
            return bound_row_explicit(
                task.kind, n, task.level, programs, tails.P[n], task.state_rows,
                rtol=task.rtol, max_simplices=task.max_simplices,
                max_regions=EXPLICIT_REGIONS[task.route],
            )  # fmt: skip
        except ExplicitFailure as e:
            why = str(e)
        except ArithmeticError as e:  # a convex program the solver did not finish
            why = f"a solver failed ({e})"
    row = bound_row(
        task.kind, n, task.level, programs, values, eig, point, values.free_region(ns),
        task.inside, tails.P[n], rtol=task.rtol, max_simplices=task.max_simplices,
    )  # fmt: skip
    if why is not None:
        row.notes.insert(0, f"explicit route: {why}; branch and bound over simplices instead")
        row.seconds = time.perf_counter() - t0  # the explicit try included
    return row


def bound_rows(tasks: list[RowTask], workers: int = 1, dask: str | None = None) -> list[RowBound]:
    """Bound every row, in the order given: serially, on ``workers`` processes or on Dask.

    ``dask``: a scheduler address, or ``"local"`` for a ``LocalCluster`` of ``workers``.
    """
    if dask is not None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigurationError(
                "dask: needs the distributed package (pip install 'dask[distributed]')"
            ) from None
        cluster = (
            LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, dashboard_address=None)
            if dask == "local"
            else None
        )
        with Client(cluster if cluster is not None else dask) as client:
            out = client.gather(client.map(bound_one_row, tasks, pure=False))
        if cluster is not None:
            cluster.close()
        return list(out)
    if workers > 1 and len(tasks) > 1:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
            return list(pool.map(bound_one_row, tasks))
    return [bound_one_row(t) for t in tasks]
