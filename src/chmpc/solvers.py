"""QP solver backends behind one interface.

A backend is set up once for an :class:`~chmpc.problem.MPCProblem` and then solves it for a
sequence of measured states ``x0``, warm-starting from the previous solve.

Backends (choose by name, see :data:`SOLVERS`):

* ``"daqp"`` (default): DAQP, a dual active-set solver, on the condensed QP.  Its workspace is
  set up once; a solve updates only the linear term and the right-hand sides, and the
  previous working set is the warm start.
* ``"qpmad"``: qpmad (Goldfarb-Idnani) on the condensed QP, reusing the Hessian's factor.
  Optional dependency ``pyqpmad``.
* ``"osqp"``: OSQP on the sparse QP at tight tolerance (eps 1e-9, polished), warm-started;
  for long horizons and cross-checks.

The default was chosen by measurement (``bench/bench_solve.py``; numbers in the README).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ConfigurationError
from .problem import MPCProblem
from .qp import CondensedQP, SparseQP

__all__ = ["SolveStatus", "BackendResult", "Backend", "SOLVERS", "make_backend", "DEFAULT_SOLVER"]

DEFAULT_SOLVER = "daqp"
_BIG = 1e30  # DAQP's notion of an infinite bound


class SolveStatus(enum.StrEnum):
    """Outcome of one QP solve."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL_ERROR = "numerical_error"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class BackendResult:
    """Raw result of a backend solve: the flat input sequence or ``None``."""

    status: SolveStatus
    U: np.ndarray | None
    iterations: int
    raw_status: str


class Backend(ABC):
    """A QP solver set up for one MPC problem.

    Subclasses implement :meth:`solve`; ``options`` are solver settings validated against
    :attr:`option_names` so that a misspelt option is an error, not a silent no-op.
    """

    name: str = ""
    option_names: frozenset[str] = frozenset()
    defaults: dict[str, Any] = {}

    def __init__(self, problem: MPCProblem, options: dict[str, Any] | None = None):
        options = dict(options or {})
        unknown = sorted(set(options) - self.option_names)
        if unknown:
            raise ConfigurationError(
                f"solver_options: unknown option(s) {', '.join(unknown)} for solver '{self.name}'"
                f" (known: {', '.join(sorted(self.option_names))})"
            )
        self.problem = problem
        self.options = {**self.defaults, **options}

    @abstractmethod
    def solve(self, x0: np.ndarray) -> BackendResult:
        """Solve the problem at measured state ``x0``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any warm-start information."""


class _CondensedBackend(Backend):
    """Shared set-up of the backends that solve the condensed QP."""

    def __init__(self, problem: MPCProblem, options=None, qp: CondensedQP | None = None):
        super().__init__(problem, options)
        self.qp = qp if qp is not None and qp.problem is problem else CondensedQP(problem)


class DAQPBackend(_CondensedBackend):
    """DAQP on the condensed QP (see module docstring)."""

    name = "daqp"
    option_names = frozenset(
        {
            "primal_tol",
            "dual_tol",
            "zero_tol",
            "pivot_tol",
            "progress_tol",
            "cycle_tol",
            "iter_limit",
            "fval_bound",
            "eps_prox",
            "eta_prox",
            "time_limit",
        }
    )
    defaults = {"primal_tol": 1e-9}

    def __init__(self, problem, options=None, qp=None):
        super().__init__(problem, options, qp)
        import daqp

        qp = self.qp
        self._nb = 0 if qp.lb is None else qp.n_var
        lo = [] if qp.lb is None else [np.maximum(qp.lb, -_BIG)]
        hi = [] if qp.ub is None else [np.minimum(qp.ub, _BIG)]
        self._bu = np.concatenate(hi + [qp.w]) if (hi or qp.n_rows) else np.zeros(0)
        self._bl = (
            np.concatenate(lo + [np.full(qp.n_rows, -_BIG)]) if (lo or qp.n_rows) else np.zeros(0)
        )
        self._model = daqp.Model()
        flag = self._model.setup(
            np.ascontiguousarray(qp.H),
            np.zeros(qp.n_var),
            np.ascontiguousarray(qp.G),
            self._bu.copy(),
            self._bl.copy(),
        )
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise ConfigurationError(f"solver 'daqp': set-up failed with exit flag {flag}")
        settings = self._model.settings
        settings.update(self.options)
        self._model.settings = settings
        self._E, self._w, self._F = qp.E, qp.w, qp.F

    _STATUS = {
        1: SolveStatus.OPTIMAL,
        2: SolveStatus.OPTIMAL,
        -1: SolveStatus.INFEASIBLE,
        -4: SolveStatus.MAX_ITER,
    }

    def solve(self, x0):
        bu = self._bu
        if self._E.shape[0]:
            bu[self._nb :] = self._w + self._E @ x0
        self._model.update(f=self._F @ x0, bupper=bu)
        x, _fval, flag, info = self._model.solve()
        status = self._STATUS.get(int(flag), SolveStatus.NUMERICAL_ERROR)
        U = np.array(x, dtype=float) if status is SolveStatus.OPTIMAL else None
        return BackendResult(status, U, int(info.get("iterations", 0)), f"daqp exitflag {flag}")


class QPMADBackend(_CondensedBackend):
    """qpmad on the condensed QP, reusing the inverted Cholesky factor of the Hessian."""

    name = "qpmad"
    option_names = frozenset({"tolerance", "max_iter"})
    defaults = {"tolerance": 1e-12, "max_iter": -1}

    def __init__(self, problem, options=None, qp=None):
        super().__init__(problem, options, qp)
        try:
            import pyqpmad
        except ImportError:  # pragma: no cover - depends on the environment
            raise ConfigurationError(
                "solver 'qpmad': the package pyqpmad is not installed (pip install 'chmpc[qpmad]')"
            ) from None
        self._q = pyqpmad
        qp = self.qp
        self._solver = pyqpmad.Solver()
        self._params = pyqpmad.SolverParameters()
        self._params.tolerance = float(self.options["tolerance"])
        self._params.max_iter = int(self.options["max_iter"])
        self._H = np.asfortranarray(qp.H.copy())
        self._factored = False
        self._G = np.asfortranarray(qp.G) if qp.n_rows else None
        self._Alb = np.full(qp.n_rows, -np.inf) if qp.n_rows else None
        self._lb = None if qp.lb is None else np.ascontiguousarray(qp.lb)
        self._ub = None if qp.ub is None else np.ascontiguousarray(qp.ub)
        self._x = np.zeros(qp.n_var)

    def solve(self, x0):
        qp, q = self.qp, self._q
        h = qp.F @ x0
        Aub = (qp.w + qp.E @ x0) if qp.n_rows else None
        if not self._factored:
            self._params.return_inverted_cholesky_factor = True
        try:
            ret = self._solver.solve(
                self._x, self._H, h, self._lb, self._ub, self._G, self._Alb, Aub, self._params
            )
        except RuntimeError as exc:
            msg = str(exc)
            status = (
                SolveStatus.INFEASIBLE
                if "nfeasib" in msg or "nconsistent" in msg
                else SolveStatus.NUMERICAL_ERROR
            )
            self._x = np.zeros(qp.n_var)
            return BackendResult(status, None, 0, f"qpmad: {msg}")
        finally:
            if not self._factored:
                self._factored = True
                self._params.return_inverted_cholesky_factor = False
                self._params.hessian_type = q.HessianType.HESSIAN_INVERTED_CHOLESKY_FACTOR
        it = self._solver.get_num_iterations()
        if ret == q.ReturnStatus.OK:
            return BackendResult(SolveStatus.OPTIMAL, self._x.copy(), it, "qpmad OK")
        status = (
            SolveStatus.MAX_ITER
            if ret == q.ReturnStatus.MAXIMAL_NUMBER_OF_ITERATIONS
            else SolveStatus.NUMERICAL_ERROR
        )
        return BackendResult(status, None, it, f"qpmad {ret}")


class OSQPBackend(Backend):
    """OSQP on the sparse QP, at tight tolerance, polished and warm-started."""

    name = "osqp"
    option_names = frozenset(
        {
            "eps_abs",
            "eps_rel",
            "eps_prim_inf",
            "eps_dual_inf",
            "max_iter",
            "polishing",
            "polish_refine_iter",
            "rho",
            "sigma",
            "alpha",
            "adaptive_rho",
            "scaling",
            "time_limit",
            "check_termination",
        }
    )
    defaults = {
        "eps_abs": 1e-9,
        "eps_rel": 1e-9,
        "polishing": True,
        "max_iter": 100000,
        "polish_refine_iter": 10,
    }

    def __init__(self, problem, options=None, qp: SparseQP | None = None):
        super().__init__(problem, options)
        import osqp

        self._osqp = osqp
        self.qp = qp if qp is not None and qp.problem is problem else SparseQP(problem)
        qp = self.qp
        lo, hi = qp.bounds(np.zeros(problem.n_x))
        self._prob = osqp.OSQP()
        self._prob.setup(qp.P, qp.q, qp.A, lo, hi, verbose=False, **self.options)

    def solve(self, x0):
        osqp, qp = self._osqp, self.qp
        lo, hi = qp.bounds(x0)
        self._prob.update(l=lo, u=hi)
        res = self._prob.solve()
        sv = res.info.status_val
        S = osqp.SolverStatus
        if sv == S.OSQP_SOLVED:
            status = SolveStatus.OPTIMAL
        elif sv in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = SolveStatus.INFEASIBLE
        elif sv == S.OSQP_MAX_ITER_REACHED:
            status = SolveStatus.MAX_ITER
        else:
            status = SolveStatus.NUMERICAL_ERROR
        U = None
        if status is SolveStatus.OPTIMAL and res.x is not None and np.isfinite(res.x).all():
            U = np.array(qp.inputs_of(res.x), dtype=float)
        elif status is SolveStatus.OPTIMAL:
            status = SolveStatus.NUMERICAL_ERROR
        return BackendResult(status, U, int(res.info.iter), f"osqp {res.info.status}")


SOLVERS: dict[str, type[Backend]] = {
    "daqp": DAQPBackend,
    "qpmad": QPMADBackend,
    "osqp": OSQPBackend,
}


def make_backend(name: str, problem: MPCProblem, options: dict[str, Any] | None = None) -> Backend:
    """Return a backend by name, set up for ``problem``.

    Parameters
    ----------
    name : str
        One of :data:`SOLVERS` (``"daqp"``, ``"qpmad"``, ``"osqp"``).
    problem : MPCProblem
    options : dict, optional
        Solver settings; unknown keys raise :class:`ConfigurationError`.

    Returns
    -------
    Backend
    """
    try:
        cls = SOLVERS[name]
    except (KeyError, TypeError):
        raise ConfigurationError(
            f"solver: unknown solver {name!r} (choose from {', '.join(sorted(SOLVERS))})"
        ) from None
    return cls(problem, options)
