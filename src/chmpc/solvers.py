"""QP solver backends behind one interface.

A backend is set up once for an :class:`~chmpc.problem.MPCProblem` and then solves it for a
sequence of measured states ``x0``, warm-starting from the previous solve.

Backends (choose by name, see :data:`SOLVERS`):

* ``"daqp"`` (default): DAQP, a dual active-set solver, on the condensed QP.  Its workspace is
  set up once; a solve updates only the linear term and the right-hand sides, and the
  previous working set is the warm start.
* ``"qpmad"``: qpmad (Goldfarb-Idnani) on the condensed QP, reusing the Hessian's factor.
  Optional dependency ``pyqpmad``.
* ``"osqp"``: OSQP on the sparse QP (eps 1e-7, polished: the polished solution is exact when
  polishing succeeds, which ``raw_status`` reports), warm-started;
  for long horizons and cross-checks.

The default was chosen by measurement (``bench/bench_solve.py``; numbers in the README).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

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


class BackendResult(NamedTuple):
    """Raw result of a backend solve: the flat input sequence or ``None``.

    ``fval`` is ``0.5 U'HU + f'U`` of the condensed QP when the backend reports it (else None).
    """

    status: SolveStatus
    U: np.ndarray | None
    iterations: int
    raw_status: str
    fval: float | None = None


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
        nb, r = (0 if qp.lb is None else qp.n_var), qp.n_rows
        n = problem.n_x
        # One buffer [bupper; f] = K x0 + c, so that a solve needs one product and one sum:
        # K = [0 (box rows); E; F], c = [ub; w; 0].
        self._K = np.vstack([np.zeros((nb, n)), qp.E, qp.F])
        self._c = np.concatenate(
            [np.zeros(0) if qp.ub is None else np.minimum(qp.ub, _BIG), qp.w, np.zeros(qp.n_var)]
        )
        self._buf = self._c.copy()
        self._m = nb + r
        self._bl = np.concatenate(
            [np.zeros(0) if qp.lb is None else np.maximum(qp.lb, -_BIG), np.full(r, -_BIG)]
        )
        self._model = daqp.Model()
        flag = self._model.setup(
            np.ascontiguousarray(qp.H),
            np.zeros(qp.n_var),
            np.ascontiguousarray(qp.G),
            self._c[: self._m].copy(),
            self._bl.copy(),
        )
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            raise ConfigurationError(f"solver 'daqp': set-up failed with exit flag {flag}")
        settings = self._model.settings
        settings.update(self.options)
        self._model.settings = settings
        self._sense0 = np.zeros(self._m, dtype=np.int32)
        self._f_view, self._bu_view = self._buf[self._m :], self._buf[: self._m]
        # daqp.Model.update indexes bupper[0] / sense[0]: without any bound row (no input
        # box, no general rows) pass neither, only f.
        self._has_rows = self._m > 0

    _STATUS = {
        1: SolveStatus.OPTIMAL,
        2: SolveStatus.OPTIMAL,
        -1: SolveStatus.INFEASIBLE,
        -4: SolveStatus.MAX_ITER,
    }
    _TEXT = {k: f"daqp exitflag {k}" for k in range(-10, 3)}

    def solve(self, x0):
        buf = self._buf
        np.dot(self._K, x0, out=buf)
        np.add(buf, self._c, out=buf)
        if self._has_rows:
            self._model.update(f=self._f_view, bupper=self._bu_view)
        else:
            self._model.update(f=self._f_view)
        x, fval, flag, info = self._model.solve()
        flag = int(flag)
        status = self._STATUS.get(flag, SolveStatus.NUMERICAL_ERROR)
        text = self._TEXT.get(flag) or f"daqp exitflag {flag}"
        if status is SolveStatus.OPTIMAL:
            return BackendResult(status, x, info["iterations"], text, float(fval))
        return BackendResult(status, None, int(info.get("iterations", 0)), text)

    def reset(self) -> None:
        """Clear the working set: the next solve starts cold."""
        if self._has_rows:  # without any constraint there is no working set
            self._model.update(sense=self._sense0.copy())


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
        # Factor the Hessian once.  qpmad's HESSIAN_INVERTED_CHOLESKY_FACTOR is the upper
        # triangular L^{-T} of H = L L' (qpmad itself returns that factor only from solves that
        # activate a constraint, so chmpc computes it).
        L = np.linalg.cholesky(qp.H)
        inv_lt = solve_triangular(L, np.eye(qp.n_var), lower=True).T
        self._H = np.asfortranarray(np.triu(inv_lt))
        self._params.hessian_type = pyqpmad.HessianType.HESSIAN_INVERTED_CHOLESKY_FACTOR
        self._x = np.zeros(qp.n_var)
        r = qp.n_rows
        self._r = r
        self._G = np.asfortranarray(qp.G) if r else None
        self._Alb = np.full(r, -np.inf) if r else None
        self._lb = None if qp.lb is None else np.ascontiguousarray(qp.lb)
        self._ub = None if qp.ub is None else np.ascontiguousarray(qp.ub)
        # One buffer [h; Aub] = K x0 + c with K = [F; E], c = [0; w].
        self._K = np.vstack([qp.F, qp.E])
        self._c = np.concatenate([np.zeros(qp.n_var), qp.w])
        self._buf = self._c.copy()
        self._nv = qp.n_var
        self._h_view = self._buf[: qp.n_var]
        self._aub_view = self._buf[qp.n_var :] if r else None

    def solve(self, x0):
        q, buf, nv = self._q, self._buf, self._nv
        np.dot(self._K, x0, out=buf)
        np.add(buf, self._c, out=buf)
        h, Aub = self._h_view, self._aub_view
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
            self._x = np.zeros(nv)
            return BackendResult(status, None, 0, f"qpmad: {msg}")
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
        "eps_abs": 1e-7,
        "eps_rel": 1e-7,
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
        polish = {1: "polished", 0: "not polished", -1: "polish failed"}.get(
            int(getattr(res.info, "status_polish", 0)), "polish unknown"
        )
        return BackendResult(status, U, int(res.info.iter), f"osqp {res.info.status}, {polish}")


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
