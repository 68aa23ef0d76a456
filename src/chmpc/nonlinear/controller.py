"""The constraint-horizon NMPC: one NLP built once, solved by IPOPT through CasADi.

Multiple shooting (states as variables, ``x(0)`` a parameter), warm-started from the shifted
previous solution; IPOPT's statuses are mapped as described in :class:`NonlinearMPC`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from chmpc.control.controller import MPCControllerBase
from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost, StageCost
from chmpc.model.outputs import OutputModel
from chmpc.model.problem import MPCProblem
from chmpc.model.rates import as_u_prev
from chmpc.model.reference import Reference
from chmpc.model.systems import LinearSystem
from chmpc.nonlinear._casadi import _casadi, _casadi_error, _eval_time, _first_line, _iterations
from chmpc.nonlinear.constraints import NonlinearConstraints
from chmpc.nonlinear.cost import NonlinearCost
from chmpc.nonlinear.problem import NonlinearProblem
from chmpc.nonlinear.system import NonlinearSystem
from chmpc.nonlinear.transcription import Transcription

__all__ = ["IPOPT_DEFAULTS", "NLPInfo", "NonlinearMPC"]

IPOPT_DEFAULTS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "acceptable_constr_viol_tol": 1e-6,
    "honor_original_bounds": "yes",
    "max_iter": 1000,
    "linear_solver": "mumps",
}


_WARM_STARTS = ("shift", "previous", "cold")


@dataclass(frozen=True)
class NLPInfo:
    """Size and build cost of the NLP of a :class:`NonlinearMPC`.

    Attributes
    ----------
    n_variables : int
        ``N (n_u + n_x)`` (inputs and the predicted states ``x(1) .. x(N)``), plus the slacks of
        soft groups.
    n_constraints : int
        Rows of ``g``: the dynamics, the state polytopes and CBFs on their horizons, and the
        input polytopes.
    n_parameters : int
        ``n_x`` (the measured state), plus ``n_u`` with input rates (``u(-1)``) and ``n_x + n_u``
        with a set-point (its target pair).
    build_time : float
        Seconds spent building the expressions and the IPOPT instance(s) (derivatives
        included).
    symbolic : str
        ``"SX"`` or ``"MX"``.
    warm_build_time : float or None
        Of ``build_time``, the seconds spent on the second IPOPT instance
        (``warm_start_init_point="yes"``) that warm-started solves use (``None`` without).
    """

    n_variables: int
    n_constraints: int
    n_parameters: int
    build_time: float
    symbolic: str
    warm_build_time: float | None = None


class NonlinearMPC(MPCControllerBase):
    """Constraint-horizon NMPC: prediction horizon ``N``, constraint horizon ``M``, IPOPT.

    The NLP is built once (multiple shooting: variables ``u(0), x(1), u(1), .., x(N)``, the
    measured state a parameter; constraints ordered step by step so that the KKT matrix is
    banded) and each :meth:`solve` only calls the solver.  The initial guess is the previous
    solution shifted by ``s`` steps, where ``s`` is the index of the previously predicted state
    nearest to the new ``x`` (``s = 1`` in a nominal closed loop, ``s = 0`` for a repeated
    state); the input ``u(N-1)`` is repeated and the prediction extended by ``f``.  The
    multipliers are shifted alike, and a warm-started solve goes to a second IPOPT instance
    with ``warm_start_init_point="yes"`` (built with the first, so that no solve in a loop
    pays for it), so that IPOPT starts from the shifted primal-dual point; in the examples'
    closed loops this about halves the median number of IPOPT iterations.
    The first solve, and every solve after a failed one, starts from the zero-input rollout
    of ``f`` (the zero input projected on the input box).  A solve that fails from a warm
    start is retried once from that cold start (a warm start can lead IPOPT to a point of
    local infeasibility of a feasible problem); ``info["retried_cold"]`` says so.

    Parameters
    ----------
    system : NonlinearSystem or LinearSystem
    cost : QuadraticCost or NonlinearCost
    constraints : NonlinearConstraints or Constraints, optional
    N : int
        Prediction horizon, ``N >= 1``.
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (default ``N``).
    solver : str
        ``"ipopt"`` (the only NLP solver).
    solver_options : dict, optional
        IPOPT options by their IPOPT names (``"tol"``, ``"max_iter"``, ``"linear_solver"``,
        ...; an ``"ipopt."`` prefix is accepted), over :data:`IPOPT_DEFAULTS`; unknown or
        invalid ones raise :class:`ConfigurationError`.  chmpc's own keys:
        ``accept_acceptable`` (bool, default True: ``Solved_To_Acceptable_Level`` counts as
        optimal), ``warm_start`` (``"shift"`` default, ``"previous"``: the unshifted previous
        solution, ``"cold"``: always the zero-input rollout), ``warm_start_duals`` (bool,
        default True: warm-started solves use the multipliers, see above; False, or setting
        IPOPT's ``warm_start_init_point`` yourself, uses one IPOPT instance for every solve),
        ``retry_cold`` (bool, default True) and ``nlpsol`` (a dict of further CasADi
        ``nlpsol`` options, e.g. ``{"jit": True}``).  A ``linear_solver`` that is not installed
        shows at the first solve, as ``NUMERICAL_ERROR`` with ``raw_status`` ``Invalid_Option``.

    Examples
    --------
    >>> import casadi as ca
    >>> from chmpc import QuadraticCost
    >>> from chmpc.nonlinear import NonlinearMPC, NonlinearSystem
    >>> sys = NonlinearSystem(lambda x, u: x + 0.1 * ca.sin(x) + 0.1 * u, n_x=1, n_u=1)
    >>> mpc = NonlinearMPC(sys, QuadraticCost([1.0], [0.1]), N=10)
    >>> sol = mpc.solve([1.0])
    >>> sol.ok
    True
    """

    STATUS_MAP: dict[str, SolveStatus] = {
        "Solve_Succeeded": SolveStatus.OPTIMAL,
        "Solved_To_Acceptable_Level": SolveStatus.OPTIMAL,
        "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
        "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
        "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITER,
        "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITER,
    }
    """IPOPT return status -> :class:`SolveStatus` (anything else: ``NUMERICAL_ERROR``)."""

    def __init__(
        self,
        system: NonlinearSystem | LinearSystem,
        cost: QuadraticCost | NonlinearCost,
        constraints: NonlinearConstraints | Constraints | None = None,
        N: int = 10,
        M: int | None = None,
        solver: str = "ipopt",
        solver_options: dict[str, Any] | None = None,
        *,
        outputs: OutputModel | None = None,
        reference: Reference | None = None,
        u_prev=None,
    ):
        problem = NonlinearProblem(
            system, cost, constraints, N, M, outputs=outputs, reference=reference
        )
        self._init(problem, solver, solver_options, u_prev)

    @classmethod
    def from_problem(
        cls,
        problem: NonlinearProblem | MPCProblem,
        solver: str = "ipopt",
        solver_options: dict[str, Any] | None = None,
        u_prev=None,
    ) -> NonlinearMPC:
        """Build a controller for an existing problem (a core ``MPCProblem`` is converted)."""
        if isinstance(problem, MPCProblem):
            problem = NonlinearProblem.from_linear(problem)
        if not isinstance(problem, NonlinearProblem):
            raise ConfigurationError(
                f"problem: expected NonlinearProblem, got {type(problem).__name__}"
            )
        self = cls.__new__(cls)
        self._init(problem, solver, solver_options, u_prev)
        return self

    # -- set-up ------------------------------------------------------------------------------

    def _init(self, problem: NonlinearProblem, solver: str, solver_options, u_prev=None) -> None:
        if solver != "ipopt":
            raise ConfigurationError(
                f"solver: unknown NLP solver {solver!r} (NonlinearMPC supports 'ipopt')"
            )
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ConfigurationError(
                f"solver_options: expected a dict, got {type(solver_options).__name__}"
            )
        self.problem = problem
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        opts = dict(self.solver_options)
        accept = opts.pop("accept_acceptable", True)
        if not isinstance(accept, bool):
            raise ConfigurationError(
                f"solver_options.accept_acceptable: expected a boolean, got {accept!r}"
            )
        warm = opts.pop("warm_start", "shift")
        if warm not in _WARM_STARTS:
            raise ConfigurationError(
                f"solver_options.warm_start: expected one of {', '.join(_WARM_STARTS)}, got {warm!r}"
            )
        warm_duals = opts.pop("warm_start_duals", True)
        if not isinstance(warm_duals, bool):
            raise ConfigurationError(
                f"solver_options.warm_start_duals: expected a boolean, got {warm_duals!r}"
            )
        retry = opts.pop("retry_cold", True)
        if not isinstance(retry, bool):
            raise ConfigurationError(
                f"solver_options.retry_cold: expected a boolean, got {retry!r}"
            )
        extra = opts.pop("nlpsol", {}) or {}
        if not isinstance(extra, dict):
            raise ConfigurationError(
                f"solver_options.nlpsol: expected a dict of CasADi options, got {type(extra).__name__}"
            )
        ipopt = dict(IPOPT_DEFAULTS)
        for k, v in opts.items():
            if not isinstance(k, str):
                raise ConfigurationError(f"solver_options: option names must be strings, got {k!r}")
            ipopt[k.removeprefix("ipopt.")] = v
        self._accept_acceptable = accept
        self._retry_cold = retry
        # a user who sets IPOPT's warm_start_init_point decides for every solve
        self._warm_duals = warm_duals and "warm_start_init_point" not in ipopt
        self._warm = warm
        self._ipopt_options = ipopt
        self._nlpsol_extra = dict(extra)
        m = problem.n_u
        if u_prev is not None:
            self.u_prev0 = as_u_prev(u_prev, m)
        elif problem.target is not None:
            self.u_prev0 = np.array(problem.target.u_s, dtype=float)
        else:
            self.u_prev0 = np.zeros(m)
        self.u_prev = self.u_prev0.copy()
        self.clock = 0
        self._build()
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._shift_maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.last_stats: dict[str, Any] = {}

    def _build(self) -> None:
        ca = _casadi()
        t0 = time.perf_counter()
        prob = self.problem
        n, m, N = prob.n_x, prob.n_u, prob.N
        tr = Transcription(prob)
        sym, w, g, lbg, ubg = tr.sym, tr.w, tr.g, tr.lbg, tr.ubg
        self._n_p = int(tr.p.shape[0])
        self._slack_index = tr.slack_index
        self._omega_index = tr.omega_index
        self._omega_pos = np.array([i for v in self._omega_index.values() for i in v], np.intp)
        var_keys, row_keys = tr.var_keys, tr.row_keys
        cons = prob.constraints
        wv = ca.vertcat(*w)
        gv = ca.vertcat(*g) if g else sym(0, 1)
        nlp = {"x": wv, "p": tr.p, "f": tr.obj, "g": gv}
        opts: dict[str, Any] = {
            "ipopt": dict(self._ipopt_options),
            "print_time": False,
            "record_time": True,
            "error_on_fail": False,
        }
        if sym is ca.MX:
            opts["expand"] = True
        opts.update(self._nlpsol_extra)
        self._nlp, self._nlpsol_opts = nlp, opts
        self._solver = self._make_solver(opts)
        t_cold = time.perf_counter()
        self._warm_solver = None
        if self._warm_duals:  # built now, so that no solve in a loop pays for it
            wopts = dict(opts)
            wopts["ipopt"] = {**opts["ipopt"], "warm_start_init_point": "yes"}
            self._warm_solver = self._make_solver(wopts)
        t_warm = time.perf_counter() - t_cold if self._warm_duals else None
        nv = int(wv.shape[0])
        self._nv = nv
        self._ng = int(gv.shape[0])
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
        ns, n_om = tr.n_slack, tr.n_omega
        if ns:
            lbx[nv - ns - n_om : nv - n_om] = 0.0  # s >= 0
        if n_om:
            lbx[nv - n_om :] = 0.0  # omega >= 0
        self._n_slack = ns
        stride = n + m
        self._idx_u = (np.arange(N)[:, None] * stride + np.arange(m)[None, :]).astype(np.intp)
        self._idx_x = (np.arange(N)[:, None] * stride + m + np.arange(n)[None, :]).astype(np.intp)
        box = cons.inputs
        if box is not None:
            lbx[self._idx_u] = box.lower
            ubx[self._idx_u] = box.upper
            self._u_cold = np.clip(np.zeros(m), box.lower, box.upper)
        else:
            self._u_cold = np.zeros(m)
        self._lbx, self._ubx = lbx, ubx
        # the constant bounds as DM once: CasADi converts every NumPy argument on every call
        self._bounds_dm = {
            "lbx": ca.DM(lbx),
            "ubx": ca.DM(ubx),
            "lbg": ca.DM(self._lbg),
            "ubg": ca.DM(self._ubg),
        }
        self._var_keys = var_keys
        self._row_keys = row_keys
        self.nlp_info = NLPInfo(
            nv,
            self._ng,
            self._n_p,
            time.perf_counter() - t0,
            "SX" if sym is ca.SX else "MX",
            t_warm,
        )

    def _make_solver(self, opts: dict):
        ca = _casadi()
        try:
            return ca.nlpsol("chmpc_nmpc", "ipopt", self._nlp, opts)
        except RuntimeError as exc:
            given = ", ".join(f"{k}={v!r}" for k, v in self.solver_options.items()) or "none"
            raise ConfigurationError(
                f"solver_options: IPOPT / CasADi rejected the options ({_casadi_error(exc)};"
                f" options given: {given})"
            ) from None

    def _solver_for(self, warm: bool):
        """The IPOPT instance for a cold or a warm-started solve."""
        return self._warm_solver if warm and self._warm_solver is not None else self._solver

    # -- accessors ---------------------------------------------------------------------------

    @property
    def name(self) -> str:
        """Short label, e.g. ``"NMPC-CBF N=20 M=5"``."""
        return f"NMPC-CBF N={self.N} M={self.M}"

    # -- warm start --------------------------------------------------------------------------

    def _shift_map(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps ``new -> old`` of the variables and rows for a shift by ``s`` steps (-1: none)."""
        if s not in self._shift_maps:
            vpos = {k: i for i, k in enumerate(self._var_keys)}
            rpos = {k: i for i, k in enumerate(self._row_keys)}

            def moved(key: tuple) -> tuple:
                kind = key[0]
                if kind in ("u", "x", "dyn"):
                    return (kind, key[1] + s, *key[2:])
                return (kind, key[1], key[2] + s, *key[3:])

            vm = np.array([vpos.get(moved(k), -1) for k in self._var_keys], dtype=np.intp)
            rm = np.array([rpos.get(moved(k), -1) for k in self._row_keys], dtype=np.intp)
            self._shift_maps[s] = (vm, rm)
        return self._shift_maps[s]

    def _rollout(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.empty((U.shape[0] + 1, x.shape[0]))
        X[0] = x
        step = self.system.step
        for i in range(U.shape[0]):
            X[i + 1] = step(X[i], U[i])
        return X

    def _initial_guess(
        self, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, str]:
        N = self.N
        prev = self._prev
        w0 = np.zeros(self._nv)  # slacks start at zero, decay-rate variables at one
        w0[self._omega_pos] = 1.0
        if prev is None or self._warm == "cold":
            U = np.tile(self._u_cold, (N, 1))
            X = self._rollout(x, U)
            if not np.isfinite(X).all():
                X = np.tile(x, (N + 1, 1))
            w0[self._idx_u], w0[self._idx_x] = U, X[1:]
            return w0, None, None, "cold"
        w_prev, lx_prev, lg_prev, X_prev, U_prev = prev
        if self._warm == "previous":
            s = 0
        else:
            d = X_prev - x
            s = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        if s == 0:
            return w_prev.copy(), lx_prev, lg_prev, "previous"
        U = np.empty_like(U_prev)
        X = np.empty_like(X_prev)
        keep = N - s  # inputs/states that move forward
        U[:keep] = U_prev[s:]
        U[keep:] = U_prev[-1]
        X[: keep + 1] = X_prev[s:]
        step = self.system.step
        for i in range(keep, N):
            X[i + 1] = step(X[i], U[i])
        if not np.isfinite(X).all():
            X[keep + 1 :] = X[keep]
        w0[self._idx_u], w0[self._idx_x] = U, X[1:]
        vm, rm = self._shift_map(s)
        lx = np.where(vm >= 0, lx_prev[np.maximum(vm, 0)], 0.0)
        lg = np.where(rm >= 0, lg_prev[np.maximum(rm, 0)], 0.0)
        return w0, lx, lg, f"shift {s}"

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the zero-input rollout).

        ``u_prev`` returns to :attr:`u_prev0` and :attr:`clock` to 0.
        """
        self._prev = None
        self.u_prev = self.u_prev0.copy()
        self.clock = 0

    @property
    def has_parameters(self) -> bool:
        """Whether a solve depends on ``u_prev`` (input rates)."""
        return self.problem.has_rates

    def _params(self, x: np.ndarray, u_prev) -> np.ndarray:
        """The NLP's parameter vector ``[x0; u_prev; x_s; u_s]`` (the parts the problem has)."""
        parts = [x]
        if self.problem.has_rates:
            up = self.u_prev if u_prev is None else as_u_prev(u_prev, self.problem.n_u)
            parts.append(up)
        t = self.problem.target
        if t is not None:
            parts += [t.x_s, t.u_s]
        return np.concatenate(parts) if len(parts) > 1 else x

    def stage_cost(self, x, u, u_prev=None, k: int = 0) -> float:
        """``l(x, u)`` (about the set-point's target; with the rate term, ``u_prev``)."""
        sc = self.problem.stage_cost
        if isinstance(sc, StageCost):
            if sc.S is not None and u_prev is None:
                u_prev = self.u_prev0
            return sc.stage(x, u, u_prev)
        return sc.stage(x, u)

    def set_reference(self, reference: Reference) -> None:
        """Track another set-point (same kind and size) without rebuilding the NLP."""
        prob = self.problem
        if prob.target is None or not isinstance(reference, Reference):
            raise ConfigurationError(
                "reference: set_reference changes a set-point of a controller built with one"
            )
        self.problem = replace(prob, reference=reference, target=None)
        self._prev = None

    # -- solve -------------------------------------------------------------------------------

    def solve(self, x, *, u_prev=None, k: int | None = None) -> Solution:
        """Solve the NMPC problem at state ``x``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state (finite).
        u_prev : array_like (m,), optional
            ``u(-1)`` with input rates; default the controller's memory :attr:`u_prev` (the
            last input it returned, :attr:`u_prev0` after :meth:`reset`).
        k : int, optional
            The step index (kept for the controllers' common interface: the NLP path has
            no reference trajectories); the clock advances by one per solve.

        Returns
        -------
        Solution
            ``status`` from IPOPT's return status (see :attr:`STATUS_MAP`); when optimal the
            first input, the inputs, the predicted states ``x(0) .. x(N)`` and ``V_N(x)``
            (the true cost ``sum l(x(i), u(i))`` plus the terminal cost, if any).  ``info`` has
            ``ipopt_status``, ``ipopt_iterations``, ``t_ipopt`` (CasADi's ``t_wall_total``:
            time inside the solver, function evaluations included), ``t_eval`` (of which in
            CasADi's function evaluations), ``t_call`` (the whole ``nlpsol`` call, argument
            conversion and IPOPT's per-call set-up included), ``warm_start`` (``"cold"``, ``"previous"`` or
            ``"shift s"``), ``retried_cold`` and ``acceptable``.  ``solve_time`` is the wall
            time of the whole call.
        """
        x = self.system.check_state(x, "x")
        p = self._params(x, u_prev)
        self.clock = (self.clock if k is None else int(k)) + 1
        t0 = time.perf_counter()
        w0, lx0, lg0, how = self._initial_guess(x)
        t_call = time.perf_counter()
        res, raw, stats = self._call(p, w0, lx0, lg0)
        t_call = time.perf_counter() - t_call
        iters = _iterations(stats)
        t_ipopt = float(stats.get("t_wall_total", 0.0) or 0.0)
        t_eval = _eval_time(stats)
        retried = False
        if self._retry_cold and how != "cold" and self._status_of(raw) is not SolveStatus.OPTIMAL:
            # a warm start can lead IPOPT to a point of local infeasibility; retry once cold
            self._prev = None
            w0, lx0, lg0, _ = self._initial_guess(x)
            t1 = time.perf_counter()
            res, raw2, stats = self._call(p, w0, lx0, lg0)
            t_call += time.perf_counter() - t1
            raw = f"{raw2} (retried cold after {raw})"
            iters += _iterations(stats)
            t_ipopt += float(stats.get("t_wall_total", 0.0) or 0.0)
            t_eval += _eval_time(stats)
            retried = True
            status_raw = raw2
        else:
            status_raw = raw
        self.last_stats = stats
        info = {
            "ipopt_status": status_raw,
            "ipopt_iterations": iters,
            "t_ipopt": t_ipopt,
            "t_eval": t_eval,
            "t_call": t_call,
            "warm_start": how,
            "retried_cold": retried,
            "acceptable": status_raw == "Solved_To_Acceptable_Level",
        }
        status = self._status_of(status_raw)
        if status is SolveStatus.OPTIMAL:
            wopt = np.asarray(res["x"], dtype=float).reshape(-1)
            fval = float(res["f"])
            if not (math.isfinite(fval) and np.isfinite(wopt).all()):
                status, raw = SolveStatus.NUMERICAL_ERROR, raw + " (non-finite solution)"
        if status is not SolveStatus.OPTIMAL:
            self._prev = None
            elapsed = time.perf_counter() - t0
            return Solution(status, None, None, None, None, iters, elapsed, self.solver, raw, info)
        U = wopt[self._idx_u]
        X = np.empty((self.N + 1, self.problem.n_x))
        X[0] = x
        X[1:] = wopt[self._idx_x]
        lam_x = np.asarray(res["lam_x"], dtype=float).reshape(-1)
        lam_g = np.asarray(res["lam_g"], dtype=float).reshape(-1)
        if not (np.isfinite(lam_x).all() and np.isfinite(lam_g).all()):
            lam_x, lam_g = np.zeros_like(lam_x), np.zeros_like(lam_g)
        self._prev = (wopt, lam_x, lam_g, X, U)
        if self._omega_index:  # the decay-rate variables of the relaxed CBFs
            info["omega"] = {k: wopt[np.array(v)] for k, v in self._omega_index.items()}
        if self._slack_index:
            slack = {
                name: np.array([wopt[ix] for ix in parts])
                for name, parts in self._slack_index.items()
            }
            info["slack"] = slack
            info["max_slack"] = max(float(v.max()) for v in slack.values())
        if self.problem.has_rates:
            self.u_prev = U[0].copy()
        elapsed = time.perf_counter() - t0
        return Solution(
            SolveStatus.OPTIMAL, U[0].copy(), U, X, fval, iters, elapsed, self.solver, raw, info
        )

    def _status_of(self, raw: str) -> SolveStatus:
        status = self.STATUS_MAP.get(raw, SolveStatus.NUMERICAL_ERROR)
        if raw == "Solved_To_Acceptable_Level" and not self._accept_acceptable:
            return SolveStatus.NUMERICAL_ERROR
        return status

    def _call(self, p, w0, lx0, lg0) -> tuple[dict | None, str, dict]:
        """One IPOPT call at the parameters ``p``; returns ``(result or None, status, stats)``.

        With multipliers (a warm start) the call goes to the warm-start IPOPT instance.
        """
        solver = self._solver_for(lx0 is not None)
        args: dict[str, Any] = {"x0": w0, "p": p, **self._bounds_dm}
        if lx0 is not None:
            args["lam_x0"] = lx0
            args["lam_g0"] = lg0
        try:
            res = solver.call(args)
        except Exception as exc:  # CasADi raises RuntimeError; never let a solve crash the loop
            return None, f"{type(exc).__name__}: {_first_line(exc)}", {}
        stats = solver.stats()
        return res, str(stats.get("return_status", "unknown")), stats

    # -- analysis hooks ----------------------------------------------------------------------

    def tail_controller(self, n: int) -> NonlinearMPC:
        """A new controller for the ``n``-step tail problem that defines ``V_n`` (same solver settings)."""
        return NonlinearMPC.from_problem(
            self.problem.tail(n), self.solver, self.solver_options, self.u_prev0
        )

    def with_solver(
        self, solver: str = "ipopt", solver_options: dict[str, Any] | None = None
    ) -> NonlinearMPC:
        """The same problem with other solver settings."""
        return NonlinearMPC.from_problem(self.problem, solver, solver_options, self.u_prev0)

    def with_horizons(self, N: int | None = None, M: int | None = None) -> NonlinearMPC:
        """The same controller settings for another ``N`` and/or ``M``."""
        return NonlinearMPC.from_problem(
            self.problem.with_horizons(N, M), self.solver, self.solver_options, self.u_prev0
        )

    def __repr__(self) -> str:
        return f"NonlinearMPC(N={self.N}, M={self.M}, solver={self.solver!r}, {self.system!r})"
