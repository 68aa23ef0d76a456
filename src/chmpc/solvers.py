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
  polishing succeeds, which ``raw_status`` reports), warm-started; after ``max_iter`` or an
  inaccurate status it retries once with OSQP's own rho estimate and accepts that result only
  if it verifies on the sparse QP (see :class:`OSQPBackend`); for long horizons and
  cross-checks.

The default was chosen by measurement (``bench/bench_solve.py``; numbers in the README).
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from ._validation import as_int, as_scalar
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


OptionSpec = Callable[[str, Any], Any]
"""Checks one solver option: ``spec(key, value)`` returns the value converted, or raises a
:class:`ConfigurationError` whose message starts with ``key``."""


def _real(lower: float | None = None, upper: float | None = None, *, strict: bool = False):
    """Spec of a finite real option, ``>= lower`` (``> lower`` if strict) and ``< upper``."""

    def check(key: str, value: Any) -> float:
        v = as_scalar(key, value)
        if lower is not None and (v <= lower if strict else v < lower):
            raise ConfigurationError(f"{key}: must be {'>' if strict else '>='} {lower}, got {v}")
        if upper is not None and v >= upper:
            raise ConfigurationError(f"{key}: must be < {upper}, got {v}")
        return v

    return check


def _integer(minimum: int | None = None, maximum: int | None = None, *, bools: bool = False):
    """Spec of an integer option in ``[minimum, maximum]`` (booleans only if ``bools``)."""

    def check(key: str, value: Any) -> int:
        if bools and isinstance(value, (bool, np.bool_)):
            return int(value)
        v = as_int(key, value, minimum)
        if maximum is not None and v > maximum:
            raise ConfigurationError(f"{key}: must be <= {maximum}, got {v}")
        return v

    return check


def _flag(key: str, value: Any) -> bool:
    """Spec of an on/off option: a boolean (or the integer 0 or 1)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ConfigurationError(f"{key}: expected a boolean, got {value!r}")


class Backend(ABC):
    """A QP solver set up for one MPC problem.

    Subclasses implement :meth:`solve`; ``options`` are solver settings checked against
    :attr:`option_specs` (name -> check of type and range), so that a misspelt option or a
    value of the wrong type is an error that names the option, not a silent no-op or an
    error from inside the solver library.  :attr:`option_names` is the set of spec names.
    """

    name: str = ""
    option_specs: dict[str, OptionSpec] = {}
    option_names: frozenset[str] = frozenset()
    defaults: dict[str, Any] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.option_names = frozenset(cls.option_specs)

    def __init__(self, problem: MPCProblem, options: dict[str, Any] | None = None):
        options = dict(options or {})
        unknown = sorted(set(options) - self.option_names)
        if unknown:
            raise ConfigurationError(
                f"solver_options: unknown option(s) {', '.join(unknown)} for solver '{self.name}'"
                f" (known: {', '.join(sorted(self.option_names))})"
            )
        options = self.check_options(options)
        self.problem = problem
        self.options = {**self.defaults, **options}

    @classmethod
    def check_options(cls, options: dict[str, Any], where: str = "solver_options") -> dict:
        """Return ``options`` with each value checked and converted by its spec.

        Every name must be in :attr:`option_names`; a bad value raises
        :class:`ConfigurationError` naming ``"{where}.{name}"``.
        """
        return {k: cls.option_specs[k](f"{where}.{k}", v) for k, v in options.items()}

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
    option_specs = {
        "primal_tol": _real(0.0),
        "dual_tol": _real(0.0),
        "zero_tol": _real(0.0),
        "pivot_tol": _real(0.0),
        "progress_tol": _real(0.0),
        "cycle_tol": _integer(0),
        "iter_limit": _integer(1),
        "fval_bound": _real(),
        "eps_prox": _real(),  # daqp's own defaults are negative ("automatic")
        "eta_prox": _real(),
        "time_limit": _real(0.0),  # 0: no limit
    }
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
        # General rows that do not depend on U (e.g. a CBF with c B = 0 at step 0) decide
        # feasibility by themselves; DAQP drops all-zero rows, so they are checked here (their
        # index in the [bupper] buffer, offset by the box rows).
        self._zero_rows = (
            nb + np.flatnonzero(np.all(qp.G == 0.0, axis=1)) if r else np.zeros(0, int)
        )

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
        if self._zero_rows.size and (buf[self._zero_rows] < -self.options["primal_tol"]).any():
            return BackendResult(
                SolveStatus.INFEASIBLE,
                None,
                0,
                "a constraint independent of the inputs is violated",
            )
        if self._has_rows:
            self._model.update(f=self._f_view, bupper=self._bu_view)
        else:
            self._model.update(f=self._f_view)
        x, fval, flag, info = self._model.solve()
        if flag == 1:  # the common case first
            return BackendResult(
                SolveStatus.OPTIMAL, x, info["iterations"], "daqp exitflag 1", fval
            )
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
    option_specs = {"tolerance": _real(0.0, strict=True), "max_iter": _integer(-1)}  # -1: none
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
    """OSQP on the sparse QP, at tight tolerance, polished and warm-started.

    Defaults: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``, ``polish_refine_iter = 10``,
    ``max_iter = 100000``; every other setting is OSQP's own.

    ADMM converges only linearly, and slowly on some well-posed problems of the paper
    scenario (CBF rows with large multipliers; OSQP's adaptive rho then stays a factor 4 off
    its own estimate, inside its 5x update tolerance).  So when a solve stops at
    ``max_iter`` or with an inaccurate status, the backend retries once: it continues from
    the last iterate with rho set to OSQP's estimate (cold when that iterate is not finite),
    with the same settings otherwise.  The retry's solution is accepted only if it verifies
    on the unscaled sparse QP (primal residual, dual residual and duality gap within
    ``eps_abs + eps_rel * scale``, multipliers of the right sign); else the status of the
    retry is reported.  ``iterations`` counts both attempts and ``raw_status`` says that a
    retry was made.  :meth:`reset` restores the initial rho and a cold start.
    """

    name = "osqp"
    option_specs = {
        "eps_abs": _real(0.0),
        "eps_rel": _real(0.0),
        "eps_prim_inf": _real(0.0),
        "eps_dual_inf": _real(0.0),
        "max_iter": _integer(1),
        "polishing": _flag,
        "polish_refine_iter": _integer(0),
        "rho": _real(0.0, strict=True),
        "sigma": _real(0.0, strict=True),
        "alpha": _real(0.0, 2.0, strict=True),
        "adaptive_rho": _integer(0, 3, bools=True),  # 0/False: off, 1/True: OSQP's default
        "scaling": _integer(0),
        "time_limit": _real(0.0, strict=True),
        "check_termination": _integer(0),
    }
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
        self._rho0 = float(self._prob.settings.rho)
        S = osqp.SolverStatus
        self._retry_on = frozenset(
            {
                S.OSQP_MAX_ITER_REACHED,
                S.OSQP_SOLVED_INACCURATE,
                S.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
                S.OSQP_DUAL_INFEASIBLE_INACCURATE,
            }
        )

    def solve(self, x0):
        lo, hi = self.qp.bounds(x0)
        self._prob.update(l=lo, u=hi)
        res = self._prob.solve()
        if res.info.status_val in self._retry_on:
            return self._retry(res, lo, hi)
        status, U = self._status(res)
        return BackendResult(status, U, int(res.info.iter), self._text(res))

    def _status(self, res) -> tuple[SolveStatus, np.ndarray | None]:
        """OSQP's status as a :class:`SolveStatus`, and the inputs when it is optimal."""
        sv = res.info.status_val
        S = self._osqp.SolverStatus
        if sv == S.OSQP_SOLVED:
            if res.x is not None and np.isfinite(res.x).all():
                return SolveStatus.OPTIMAL, np.array(self.qp.inputs_of(res.x), dtype=float)
            return SolveStatus.NUMERICAL_ERROR, None
        if sv in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            return SolveStatus.INFEASIBLE, None
        if sv == S.OSQP_MAX_ITER_REACHED:
            return SolveStatus.MAX_ITER, None
        return SolveStatus.NUMERICAL_ERROR, None

    def _retry(self, res, lo: np.ndarray, hi: np.ndarray) -> BackendResult:
        """Second attempt after ``res`` stopped early (see the class docstring)."""
        first, iterations = res.info.status, int(res.info.iter)
        rho = float(res.info.rho_estimate)
        if math.isfinite(rho) and rho > 0:  # OSQP clips it to [1e-6, 1e6]
            self._prob.update_settings(rho=rho)
        if not (_finite(res.x) and _finite(res.y)):
            self._prob.warm_start(x=np.zeros(self.qp.n_var), y=np.zeros(self.qp.A.shape[0]))
        res = self._prob.solve()
        iterations += int(res.info.iter)
        text = f"{self._text(res)} (retried after {first})"
        if _finite(res.x) and _finite(res.y) and self._verifies(res.x, res.y, lo, hi):
            U = np.array(self.qp.inputs_of(res.x), dtype=float)
            return BackendResult(SolveStatus.OPTIMAL, U, iterations, text + ", verified")
        status, _ = self._status(res)
        if status is SolveStatus.OPTIMAL:  # OSQP says solved, but the check fails
            status, text = SolveStatus.NUMERICAL_ERROR, text + ", not verified"
        return BackendResult(status, None, iterations, text)

    def _verifies(self, z: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Whether ``(z, y)`` solves the sparse QP to ``eps_abs + eps_rel * scale``.

        Primal residual (bounds of ``A z``), dual residual ``P z + q + A'y`` and duality gap,
        on the unscaled problem.  A multiplier whose sign asks for an infinite bound is
        dropped, so that it shows in the dual residual instead of making the gap infinite.
        """
        qp = self.qp
        eps_abs, eps_rel = float(self.options["eps_abs"]), float(self.options["eps_rel"])
        Az = qp.A @ z
        prim = max(0.0, float(np.max(lo - Az)), float(np.max(Az - hi)))
        if prim > eps_abs + eps_rel * float(np.abs(Az).max(initial=0.0)):
            return False
        y = np.where(((y > 0) & np.isinf(hi)) | ((y < 0) & np.isinf(lo)), 0.0, y)
        Pz, Aty = qp.P @ z, qp.A.T @ y
        dual = float(np.abs(Pz + qp.q + Aty).max(initial=0.0))
        scale = max(float(np.abs(v).max(initial=0.0)) for v in (Pz, Aty, qp.q))
        if dual > eps_abs + eps_rel * scale:
            return False
        up, dn = y > 0, y < 0
        support = float(hi[up] @ y[up] + lo[dn] @ y[dn])
        quad, lin = float(z @ Pz), float(qp.q @ z)
        gap = quad + lin + support  # primal objective minus dual objective
        return abs(gap) <= eps_abs + eps_rel * max(abs(quad), abs(lin), abs(support))

    def _text(self, res) -> str:
        """``raw_status``: OSQP's status and whether the solution is polished."""
        # OSQP polishes only a solved problem; after another status status_polish is stale
        polish = "not polished"
        if res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED:
            polish = {1: "polished", 0: "not polished", -1: "polish failed"}.get(
                int(getattr(res.info, "status_polish", 0)), "polish unknown"
            )
        return f"osqp {res.info.status}, {polish}"

    def reset(self) -> None:
        """Cold start: the next solve starts from zero with the initial rho."""
        self._prob.update_settings(rho=self._rho0)
        self._prob.warm_start(x=np.zeros(self.qp.n_var), y=np.zeros(self.qp.A.shape[0]))


def _finite(v) -> bool:
    return v is not None and bool(np.isfinite(v).all())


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
    if not isinstance(name, str) or name not in SOLVERS:  # str first: [..] is unhashable
        raise ConfigurationError(
            f"solver: unknown solver {name!r} (choose from {', '.join(sorted(SOLVERS))})"
        )
    return SOLVERS[name](problem, options)
