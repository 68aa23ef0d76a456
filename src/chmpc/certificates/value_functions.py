"""The value functions ``V_0 .. V_N`` of the tail problems (paper, eqs. 4-6).

``V_n`` is the optimal cost of the ``n``-step problem with input constraints at every step and
each state group on its first ``max(0, n - (N - M_g))`` successor states (conventions note).

:class:`ValueFunctionEvaluator` builds each tail problem once and evaluates any set of
``(n, state)`` requests: :meth:`~ValueFunctionEvaluator.evaluate_many` solves tail by tail
over the states in the order given (so each tail's warm start follows the states, e.g. along
a closed loop), with the data of all states from one product and the solutions checked and
valued in one pass (the controllers' ``solve_many``).  :meth:`~ValueFunctionEvaluator.evaluate`
is the one-state form; when its state is a row of a larger array (``states[k]``, as callers
that walk a trajectory pass it) it reads ahead: the next rows are solved in the same pass and
served from the read-ahead while the caller's rows are unchanged, so that walking an array
state by state costs what :meth:`~ValueFunctionEvaluator.evaluate_many` costs.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

from chmpc._validation import as_float_array
from chmpc.certificates.kept import kept_set, tail_slot
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.linear.lean_group import LeanGroup
from chmpc.linear.row_buffers import MAX_ROWS
from chmpc.model.cost import QuadraticCost, StageCost
from chmpc.model.problem import MPCProblem
from chmpc.model.systems import MAX_STATE_MAGNITUDE

__all__ = [
    "ValueFunctions",
    "ValueFunctionBatch",
    "ValueFunctionEvaluator",
    "stage_cost_of",
    "value_functions",
]

#: :meth:`ValueFunctionEvaluator.evaluate` reads ahead 16 rows of a larger array at first, then
#: twice as many each time the caller walks on past the rows read (at most READ_AHEAD), so that
#: the rows solved in vain stay fewer than those the caller asked for.
READ_AHEAD = 1024
_FIRST_READ = 16

_OPT = SolveStatus.OPTIMAL
_UNSET = object()


def stage_cost_of(problem):
    """The stage cost ``l`` the certificates use: ``problem.stage_cost`` where the problem has one.

    For a linear problem with a set-point, output or rate weights that is
    :class:`~chmpc.model.cost.StageCost` (about the set-point's target, output weights folded
    in); otherwise the problem's cost (``x'Qx + u'Ru`` for a plain quadratic cost).
    """
    cost = problem.cost
    plain = (
        getattr(problem, "target", None) is None
        and getattr(cost, "Qy", None) is None
        and getattr(cost, "Rdu", None) is None
    )
    if not plain and getattr(type(problem), "stage_cost", None) is not None:
        return problem.stage_cost
    return cost


def _check_evaluable(problem) -> None:
    """Value functions ``V_n(x)`` need a problem whose solves depend on ``x`` alone."""
    if getattr(problem, "has_rates", False):
        raise ConfigurationError(
            "problem: with input rates V_n depends on (x, u(-1)); chmpc evaluates V_n(x) of"
            " problems without input rates"
        )
    if getattr(problem, "time_varying", False):
        raise ConfigurationError(
            "problem: with a reference trajectory V_n depends on the step k; chmpc evaluates"
            " V_n(x) of time-invariant problems"
        )


def _row_of(x) -> tuple[np.ndarray | None, int]:
    """``(array, k)`` when ``x`` is row ``k`` of a 2-D float64 array, else ``(None, -1)``."""
    b = getattr(x, "base", None)
    if (
        type(x) is not np.ndarray
        or not isinstance(b, np.ndarray)
        or b.ndim != 2
        or x.ndim != 1
        or b.dtype != np.float64
        or x.dtype != np.float64
        or x.shape[0] != b.shape[1]
        or x.strides[0] != b.strides[1]
        or b.strides[0] <= 0
    ):
        return None, -1
    offset = x.__array_interface__["data"][0] - b.__array_interface__["data"][0]
    k, rem = divmod(offset, b.strides[0])
    if rem or not 0 <= k < b.shape[0]:
        return None, -1
    return b, k


@dataclass(frozen=True)
class ValueFunctions:
    """``V_n(x)`` for the requested ``n`` at one state (``V_0`` is the terminal cost, 0 by default).

    Attributes
    ----------
    x : ndarray (n_x,)
    ns : tuple of int
        The horizons evaluated (``0`` gives ``V_0 = 0`` without a solve).
    V : dict int -> float
        ``V_n(x)`` (``nan`` where the solve failed, see ``status``).
    mu : dict int -> ndarray or None
        ``mu_n(x)``, the first input of the optimal ``n``-step solution (``None`` for ``n = 0``).
    stage : dict int -> float
        ``l(x, mu_n(x))``.
    status : dict int -> SolveStatus
    """

    x: np.ndarray
    ns: tuple[int, ...]
    V: dict[int, float]
    mu: dict[int, np.ndarray | None]
    stage: dict[int, float]
    status: dict[int, SolveStatus]

    @property
    def ok(self) -> bool:
        """Whether every solve succeeded."""
        return all(s is SolveStatus.OPTIMAL for s in self.status.values())

    def as_array(self) -> np.ndarray:
        """``V_n`` in the order of ``ns``."""
        return np.array([self.V[n] for n in self.ns])


@dataclass(frozen=True)
class ValueFunctionBatch:
    """``V_n`` at many states: row ``i`` of each array is ``ns[i]``, column ``k`` is ``states[k]``.

    Attributes
    ----------
    states : ndarray (K, n_x)
    ns : tuple of int
    V : ndarray (len(ns), K)
        ``V_n(x_k)``; NaN where the solve failed.
    mu : ndarray (len(ns), K, n_u)
        ``mu_n(x_k)``; NaN where the solve failed and for ``n = 0``.
    stage : ndarray (len(ns), K)
        ``l(x_k, mu_n(x_k))`` (0 for ``n = 0``, NaN where the solve failed).
    status : tuple of tuple of SolveStatus
        ``status[i][k]``.
    solves : int
        Number of QP (or NLP) solves spent (``n = 0`` needs none).
    """

    states: np.ndarray
    ns: tuple[int, ...]
    V: np.ndarray
    mu: np.ndarray
    stage: np.ndarray
    status: tuple[tuple[SolveStatus, ...], ...]
    solves: int

    @property
    def ok(self) -> bool:
        """Whether every solve succeeded."""
        return all(s is SolveStatus.OPTIMAL for row in self.status for s in row)

    def row(self, n: int) -> int:
        """The row of horizon ``n``."""
        return self.ns.index(n)

    def at(self, k: int) -> ValueFunctions:
        """The values at state ``k`` as a :class:`ValueFunctions` (what :meth:`evaluate` returns)."""
        V, mu, stage, status = {}, {}, {}, {}
        for i, n in enumerate(self.ns):
            st = self.status[i][k]
            status[n] = st
            ok = st is SolveStatus.OPTIMAL
            V[n] = float(self.V[i, k]) if ok else math.nan
            stage[n] = float(self.stage[i, k]) if ok else math.nan
            mu[n] = self.mu[i, k].copy() if ok and n > 0 else None
        return ValueFunctions(self.states[k].copy(), self.ns, V, mu, stage, status)


class ValueFunctionEvaluator:
    """Evaluates ``V_n`` of one MPC problem at many states.

    Each tail problem (``n = 1 .. N``) is built once, on first use, and reused for every
    state, so evaluating ``k`` horizons at ``T`` states costs ``k T`` solves.  Ask for many
    states at once with :meth:`evaluate_many`: each tail then solves the states in the order
    given, warm-started from the previous one, on the controllers' lean path.

    Parameters
    ----------
    problem : MPCProblem or ConstraintHorizonMPC
        The MPC problem (a controller's problem, solver and options are taken over).
    solver : str, optional
    solver_options : dict, optional
    """

    def __init__(
        self,
        problem: MPCProblem | ConstraintHorizonMPC,
        solver: str | None = None,
        solver_options: dict | None = None,
    ):
        self._tails: dict[int, Any] = {}
        self._kept: Any = _UNSET  # the controller's kept set, on first use of a tail
        # read-ahead of evaluate(): the array, its rows [start, start + len(rows)) as lists
        # (to see whether the caller changed them), and per n the values of those rows
        self._ahead: tuple[Any, int, list, dict] | None = None
        if isinstance(problem, MPCProblem):
            problem = ConstraintHorizonMPC.from_problem(problem, solver, solver_options)
        elif type(problem).__name__ == "NonlinearProblem":  # avoid importing casadi eagerly
            from chmpc.nonlinear.controller import NonlinearMPC

            problem = NonlinearMPC.from_problem(problem, solver or "ipopt", solver_options)
        elif not hasattr(problem, "tail_controller"):
            raise ConfigurationError(
                f"problem: expected MPCProblem or a controller with tail_controller(n), got {type(problem).__name__}"
            )
        elif solver is not None or solver_options is not None:
            problem = problem.with_solver(solver or problem.solver, solver_options)
        self.controller = problem
        self.problem = problem.problem
        self.solver = getattr(problem, "solver", "")
        self.solver_options = dict(getattr(problem, "solver_options", {}) or {})

    def tail(self, n: int):
        """The controller of the ``n``-step tail problem (built once, on first use).

        Tail controllers are kept in the controller's kept set (:mod:`chmpc.certificates.kept`:
        shared by every equal controller of this thread, or kept on the controller itself), so
        that another evaluator (the next certificate of a sweep, of a fresh controller of the
        same problem) does not build them again.  On a miss there, a tail of equal *tail
        problem* kept for another controller (``(20, 3)`` and ``(19, 2)`` have the same
        15-step tail) is taken (:func:`~chmpc.certificates.kept.tail_slot`), and a tail built
        here is kept for such controllers too.  This evaluator resets a kept one on first
        use, so that its solves start cold, exactly as with a freshly built controller, and
        holds it while it lives: an evaluator that asks for a tail another live evaluator holds
        builds its own, so that neither moves the other's warm starts.
        """
        tail = self._tails.get(n)
        if tail is None:
            tail = self._tails[n] = self._kept_tail(n)
        return tail

    def tail_readonly(self, n: int):
        """The tail ``n`` to read its problem and QP from, not to solve with.

        The evaluator's own tail where it has one, else the kept set's where no other live
        evaluator holds it, taken without holding it and without the reset that precedes its
        solves (:meth:`tail` does both when it is solved with); else :meth:`tail`.
        """
        tail = self._tails.get(n)
        if tail is not None:
            return tail
        cache = self.kept()
        if cache is not None:
            tail = cache.get(n)
            if tail is not None and _free_for(tail, self):
                return tail
        return self.tail(n)

    def kept(self) -> Any:
        """The controller's kept set (:func:`kept_controllers`), looked up once per evaluator."""
        if self._kept is _UNSET:
            self._kept = kept_controllers(self.controller)
        return self._kept

    def lean_group(self, ns: tuple[int, ...], K: int) -> LeanGroup | None:
        """The tails ``ns`` (each ``n >= 1``) as one :class:`~chmpc.linear.lean_group.LeanGroup`.

        For batches of ``K`` rows, one per tail: ``None`` where ``K`` exceeds
        :data:`~chmpc.linear.row_buffers.MAX_ROWS` or a tail has no lean batch that splits its
        values (:meth:`LeanGroup.of`).  The group is kept in the controller's kept set with the
        tails it was built for; an evaluator whose tails are others (its own, while another
        evaluator holds the kept ones) gets a group of its own.
        """
        if K > MAX_ROWS or not ns:
            return None
        kernels = []
        for n in ns:
            tail = self.tail(n)
            if not isinstance(tail, ConstraintHorizonMPC) or tail._params:
                return None
            kernels.append(tail._kernel)
        group = self.kept_value(("lean group", ns), lambda: LeanGroup.of(kernels) or False)
        if group is False:
            return None
        if any(a is not b for a, b in zip(group.kernels, kernels, strict=True)):
            group = LeanGroup.of(kernels)
        return group

    def kept_value(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """``build()`` kept in the controller's set (:meth:`kept`) under ``key``.

        For what depends on the controller's problem alone (its admissible horizons, the scope
        of its certificates); where nothing can be kept, ``build()`` each time.
        """
        cache = self.kept()
        if cache is None:
            return build()
        out = cache.get(key)
        if out is None:
            out = cache[key] = build()
        return out

    def _kept_tail(self, n: int):
        """The tail ``n`` from the kept set, from the tails by content, or built (then kept)."""
        cache = self.kept()
        if cache is None:
            return self.controller.tail_controller(n)
        tail = cache.get(n)
        if tail is not None:
            if not _take(tail, self):  # in use by a live evaluator: our own, not kept
                return self.controller.tail_controller(n)
            _reset(tail)
            return tail
        slot = tail_slot(self.controller, n)
        if slot is not None and slot.tail is not None and _take(slot.tail, self):
            tail = slot.tail  # the same tail problem, kept for another controller
            _reset(tail)
        elif slot is not None:  # none kept, or held by a live evaluator: build one
            tail = slot.build()
            if slot.tail is None:
                slot.keep(tail)
            _take(tail, self)
        else:
            tail = self.controller.tail_controller(n)
            _take(tail, self)
        cache[n] = tail
        return tail

    def _ns(self, ns) -> tuple[int, ...]:
        N = self.problem.N
        ns = tuple(range(N + 1)) if ns is None else tuple(map(int, ns))
        if ns and (min(ns) < 0 or max(ns) > N):
            bad = next(n for n in ns if not 0 <= n <= N)
            raise ConfigurationError(f"ns: horizons must lie in 0..N = {N}, got {bad}")
        return ns

    def evaluate(self, x, ns=None) -> ValueFunctions:
        """Evaluate ``V_n(x)`` for ``n`` in ``ns`` (default ``0 .. N``).

        When ``x`` is row ``k`` of a 2-D array, the next rows are solved in the same pass per
        tail (see the module docstring and :data:`READ_AHEAD`); the values are those of
        solving the rows one by one in that order.
        """
        ns = self._ns(ns)
        base, k = _row_of(x)
        x = self.problem.system.check_state(x, "x")
        if base is None:
            return self._table(x[None, :], ns).at(0)
        ahead = self._ahead
        xs = x.tolist()
        if (
            ahead is None
            or ahead[0] is not base
            or not 0 <= k - ahead[1] < len(ahead[2])
            or ahead[2][k - ahead[1]] != xs
        ):
            size = _FIRST_READ
            if ahead is not None and ahead[0] is base and k == ahead[1] + len(ahead[2]):
                size = min(2 * len(ahead[2]), READ_AHEAD)  # the caller walks on: read more
            rows = base[k : k + size]
            if not np.isfinite(rows).all() or float(np.abs(rows).max()) > MAX_STATE_MAGNITUDE:
                rows = x[None, :]  # a later row is invalid: no read-ahead from here
            ahead = self._ahead = (base, k, np.array(rows).tolist(), {})
        _, start, rows, columns = ahead
        i = k - start
        V, mu, stage, status = {}, {}, {}, {}
        for n in ns:
            col = columns.get(n)
            if col is None:  # V, stage, status, mu of horizon n over the read-ahead rows
                tab = self._table(np.array(rows), (n,))  # NaN where a solve failed
                col = columns[n] = (
                    tab.V[0].tolist(),
                    tab.stage[0].tolist(),
                    *tab.status,
                    tab.mu[0],
                )
            st = col[2][i]
            status[n], V[n], stage[n] = st, col[0][i], col[1][i]
            mu[n] = col[3][i].copy() if st is _OPT and n else None
        return ValueFunctions(x, ns, V, mu, stage, status)

    def evaluate_many(self, states, ns=None) -> ValueFunctionBatch:
        """Evaluate ``V_n`` at every row of ``states`` (K, n_x) for ``n`` in ``ns`` (default all).

        Each tail problem solves the states in the order given, warm-started from the
        previous state (order them along a trajectory to keep the warm starts useful).

        Returns
        -------
        ValueFunctionBatch
        """
        X = as_float_array("states", states, "array")
        n_x = self.problem.n_x
        if X.ndim != 2 or X.shape[1] != n_x:
            raise ConfigurationError(
                f"states: expected an array of shape (K, {n_x}), got {np.shape(states)}"
            )
        if not np.isfinite(X).all():
            raise ConfigurationError("states: contains NaN or inf")
        if X.size and float(np.abs(X).max()) > MAX_STATE_MAGNITUDE:
            raise ConfigurationError(f"states: an entry is beyond {MAX_STATE_MAGNITUDE:g}")
        return self._table(np.ascontiguousarray(X), self._ns(ns))

    def _grouped(self, X: np.ndarray, ns: tuple[int, ...]) -> dict | None:
        """``{n: (statuses, V_n, mu_n)}`` at the rows of ``X`` from one :meth:`lean_group` run.

        The numbers of each tail's ``solve_many`` (its lean batch, bit for bit); ``None``
        where the tails are not one group (fewer than two, or :meth:`lean_group` declines).
        """
        if len(ns) < 2 or len(set(ns)) != len(ns):
            return None
        K = X.shape[0]
        group = self.lean_group(ns, K)
        if group is None:
            return None
        J, n_x = len(ns), X.shape[1]
        P = np.empty((J, K, 1 + n_x))
        P[:, :, 0], P[:, :, 1:] = 1.0, X
        Xs = np.broadcast_to(X, (J, K, n_x))
        YX, fv, U0 = np.empty((J, K, n_x)), np.empty((J, K)), np.empty((J, K, self.problem.n_u))
        with np.errstate(invalid="ignore"):
            codes = group.run(P, Xs, YX, fv, U0)
            fv += np.einsum("tki,tki->tk", Xs, YX)
        return {n: (_statuses_of(codes[j], K), fv[j], U0[j]) for j, n in enumerate(ns)}

    def _table(self, X: np.ndarray, ns: tuple[int, ...]) -> ValueFunctionBatch:
        _check_evaluable(self.problem)
        K, m = X.shape[0], self.problem.n_u
        cost = stage_cost_of(self.problem)
        V = np.full((len(ns), K), np.nan)
        mu = np.full((len(ns), K, m), np.nan)
        stage = np.full((len(ns), K), np.nan)
        status: list[tuple[SolveStatus, ...]] = []
        quadratic = isinstance(cost, QuadraticCost)
        xQx = np.einsum("ij,ij->i", X @ cost.Q, X) if quadratic else None
        solves = 0
        grouped = self._grouped(X, tuple(n for n in ns if n))
        for i, n in enumerate(ns):
            if n == 0:  # no step left: only a terminal weight (none by default, as in the paper)
                V[i] = [cost.terminal(x) for x in X]
                stage[i] = 0.0
                status.append((SolveStatus.OPTIMAL,) * K)
                continue
            tail = self.tail(n)
            solve_many = getattr(tail, "solve_many", None)
            if grouped is not None:  # the tails' batches as one group: solve_many's numbers
                st, V[i], mu[i] = grouped[n]
            elif solve_many is not None:
                batch = solve_many(X)
                st, V[i], mu[i] = batch.status, batch.value, batch.u
            else:  # any controller with solve(x) -> Solution
                st = []
                for k in range(K):
                    sol = tail.solve(X[k])
                    st.append(sol.status)
                    if sol.ok:
                        V[i, k], mu[i, k] = sol.value, sol.u
                st = tuple(st)
            solves += K
            status.append(st)
            if quadratic:
                stage[i] = xQx + np.einsum("ij,ij->i", mu[i] @ cost.R, mu[i])
            elif isinstance(cost, StageCost):
                ok = np.isfinite(mu[i]).all(axis=1)
                stage[i] = np.nan
                if ok.any():
                    stage[i, ok] = cost.stage_many(X[ok], mu[i][ok])
            else:
                ok = [s is SolveStatus.OPTIMAL for s in st]
                stage[i] = [cost.stage(X[k], mu[i, k]) if ok[k] else np.nan for k in range(K)]
        return ValueFunctionBatch(X, ns, V, mu, stage, tuple(status), solves)


def _statuses_of(codes, K: int) -> tuple:
    if codes is None:
        return (_OPT,) * K
    return tuple(STATUS_OF_CODE[c] for c in codes.tolist())


def value_functions(problem: MPCProblem | ConstraintHorizonMPC, x, ns=None) -> ValueFunctions:
    """Return ``V_0(x) .. V_N(x)`` with ``mu_n(x)`` and ``l(x, mu_n(x))``.

    ``V_n`` is the optimal cost of the ``n``-step problem with input constraints at every
    step and each state group on its first ``max(0, n - (N - M_g))`` successor states; so
    ``V_n`` is only input-constrained for ``n <= N - M``, and ``V_N`` is the MPC value.

    Parameters
    ----------
    problem : MPCProblem or ConstraintHorizonMPC
    x : array_like (n_x,)
    ns : iterable of int, optional
        Which ``n`` to evaluate (default all ``0 .. N``).

    Returns
    -------
    ValueFunctions

    Notes
    -----
    For many states build one :class:`ValueFunctionEvaluator` and call ``evaluate_many``:
    it builds each tail problem once and solves each tail along the states.
    """
    return ValueFunctionEvaluator(problem).evaluate(x, ns)


def kept_controllers(controller) -> dict | None:
    """The kept set of ``controller`` (:func:`chmpc.certificates.kept.kept_set`).

    A dict of what the certificates keep between calls (tail controllers by horizon, the
    Riccati maps, the bracket's problem), shared by every controller of equal content in this
    thread; ``None`` where nothing can be kept.
    """
    return kept_set(controller)


def _reset(tail) -> None:
    """Give a kept tail the cold start of a new controller."""
    reset = getattr(tail, "reset", None)
    if reset is not None:
        reset()


def _free_for(tail, evaluator) -> bool:
    """Whether no live evaluator but ``evaluator`` holds the kept ``tail`` (see :func:`_take`)."""
    ref = getattr(tail, "__dict__", {}).get("_held_by")
    holder = None if ref is None else ref()
    return holder is None or holder is evaluator


def _take(tail, evaluator) -> bool:
    """Let ``evaluator`` hold the kept ``tail``; False while another live evaluator holds it."""
    try:
        d = tail.__dict__
    except AttributeError:  # no instance dict: cannot be marked, so never shared
        return False
    if not _free_for(tail, evaluator):
        return False
    d["_held_by"] = weakref.ref(evaluator)
    return True
