"""The lean solve path of a condensed-QP controller: solves at the solver's speed.

:class:`SolveKernel` owns preallocated buffers and the solver's bound call
(:meth:`~chmpc.linear.backends.base._CondensedBackend.bind`) and does every per-solve step
with a fixed, small number of NumPy calls and no per-solve objects:

``W = [1; x; U]``
    The parameter vector ``p = [1; x]`` followed by the solver's solution ``U`` (qpmad writes
    it there in place; DAQP's result is copied once).
``buf = [x+ | L v | data | Y x]``
    ``data`` is what the solver reads (its linear term and right-hand sides); ``x+``,
    ``L v = [Q x; R u]`` and the next ``data`` are written by one product per closed-loop
    step, ``[data; Y x]`` by one product per solve at a given state.

Per solve at a given state (:meth:`SolveKernel.solve_at`): one product for the data, the
solver call, one product and two reductions for the solution check
(:mod:`chmpc.linear.check`).  Per closed-loop step (:meth:`SolveKernel.start`): the solver
call, the check (its product also tests the state against the loop's divergence bound), and
one product ``[x+; L v; data(x+)] = SA @ [1; x; u]`` that advances the nominal model, gives
the stage cost ``v'(L v)`` and the next step's data; one row of records is copied.  Values,
statuses and the typed result are formed once per loop (:meth:`LoopSteps.finish`).

Extending the parameter vector (e.g. ``[1; x; u_prev; r]`` for input rates and tracking)
means more columns in ``data_map`` and in the step product; a plant other than the model
replaces ``x+`` and then forms the data with ``K1 @ p`` as :meth:`SolveKernel.solve_at`
does (the loop's ``move``, used by :mod:`chmpc.simulation.uncertain`).  A kernel serves one
loop or solve at a time (it is a controller's workspace).
"""

from __future__ import annotations

import time

import numpy as np

from chmpc.control.status import STATUS_OF_CODE
from chmpc.control.stepper import DIVERGED, LoopSteps, StepRecords, divergence_bound
from chmpc.linear.backends.base import _CondensedBackend
from chmpc.linear.check import CHECK_TOL
from chmpc.linear.condensed import CondensedQP

__all__ = ["SolveKernel"]

_NO_INFO: dict = {}


class SolveKernel:
    """The buffers and bound calls of one condensed-QP controller (see the module docstring).

    Parameters
    ----------
    qp : CondensedQP
    backend : a condensed backend (``daqp`` or ``qpmad``), set up for ``qp``

    Attributes
    ----------
    x, U : ndarray views
        The state of the last solve and the solution buffer (valid after a solve returned 0).
    """

    def __init__(self, qp: CondensedQP, backend: _CondensedBackend):
        prob = qp.problem
        n, m, nv = prob.n_x, prob.n_u, qp.n_var
        A, B = prob.system.A, prob.system.B
        Q, R = prob.cost.Q, prob.cost.R
        self.qp, self.backend = qp, backend
        self.n_x, self.n_u, self.n_var = n, m, nv
        dmap = backend.data_map
        d = dmap.shape[0]
        self._W = W = np.zeros(1 + n + nv)
        W[0] = 1.0
        self.x, self.U = W[1 : 1 + n], W[1 + n :]
        self._buf = buf = np.zeros(2 * n + m + d + n)
        self._data = buf[2 * n + m : 2 * n + m + d]
        self._Yx = buf[2 * n + m + d :]
        # [data; Y x] = K1 @ [1; x]
        Yrows = np.hstack([np.zeros((n, 1)), qp.Y])
        self._K1 = np.ascontiguousarray(np.vstack([dmap, Yrows]))
        # [x+; L v; data(x+)] = SA @ [1; x; u]
        c, K = dmap[:, :1], dmap[:, 1:]
        SA = np.zeros((2 * n + m + d, 1 + n + m))
        SA[:n, 1 : 1 + n], SA[:n, 1 + n :] = A, B
        SA[n : 2 * n, 1 : 1 + n], SA[2 * n : 2 * n + m, 1 + n :] = Q, R
        SA[2 * n + m :, :1], SA[2 * n + m :, 1 : 1 + n] = c, K @ A
        SA[2 * n + m :, 1 + n :] = K @ B
        self._SA = SA
        # the check: scaled general rows, then 2n divergence rows (coefficients set per loop)
        chk = backend.check
        r = chk.C.shape[0]
        self._r = r
        self._C = np.ascontiguousarray(chk.C)
        # divergence rows x_i - bound <= 0 and -x_i - bound <= 0 (the bound is set per loop)
        CL = np.zeros((r + 2 * n, 1 + n + nv))
        CL[:r] = chk.C
        CL[r : r + n, 1 : 1 + n] = np.eye(n)
        CL[r + n :, 1 : 1 + n] = -np.eye(n)
        self._CL = CL
        self._res = np.zeros(r)
        self._res_loop = np.zeros(r + 2 * n)
        self._box = (chk.has_box, chk.uniform, chk.hi, chk.lo)
        self._box_tmp = np.zeros(nv)
        self._bound = np.inf  # the divergence bound of the running loop (set by start)
        self._run = backend.bind(self._data, self.U)
        self._check = self._make_check(self._C, self._res, loop=False)
        self._check_loop = self._make_check(self._CL, self._res_loop, loop=True)
        self.solve_at = self._make_solve_at()

    # ------------------------------------------------------------------ the check
    def _make_check(self, C, res, loop: bool):
        """A closure ``() -> code`` checking ``U`` (and in a loop ``x``) after a solve.

        The common case costs one product and two or three reductions; only a row beyond the
        plain tolerance goes to :meth:`_rows_slow` (NaN, divergence, the magnitude-relative
        tolerance of :mod:`chmpc.linear.check`).
        """
        W, z, dot, tol = self._W, self.U, np.dot, CHECK_TOL
        has_box, uniform, hi, lo = self._box
        rows = C.shape[0] > 0
        classify = self._classify_loop if loop else self._classify
        slow = self._rows_slow_loop if loop else self._rows_slow

        if has_box and not uniform:
            tmp, sub = self._box_tmp, np.subtract

            def box_ok():
                sub(z, hi, out=tmp)
                i = tmp.argmax()
                if not tmp[i] <= 0.0:
                    return False
                sub(lo, z, out=tmp)
                i = tmp.argmax()
                return tmp[i] <= 0.0

        elif has_box:

            def box_ok():
                a, b = z.argmax(), z.argmin()  # NaN is the result of both when there is one
                return z[a] <= hi and z[b] >= lo

        else:

            def box_ok():
                a = z.argmax()
                return z[a] == z[a]  # not NaN

        if rows and has_box and uniform:  # the common case, inlined

            def check():
                dot(C, W, out=res)
                i = res.argmax()
                if not res[i] <= tol:
                    code = slow(res)
                    if code:
                        return code
                a, b = z.argmax(), z.argmin()
                if not (z[a] <= hi and z[b] >= lo):
                    return classify()
                return 0

        elif rows:

            def check():
                dot(C, W, out=res)
                i = res.argmax()
                if not res[i] <= tol:
                    code = slow(res)
                    if code:
                        return code
                return 0 if box_ok() else classify()

        else:

            def check():
                return 0 if box_ok() else classify()

        return check

    def _rows_slow(self, res: np.ndarray) -> int:
        """A general row beyond ``CHECK_TOL``: 0 when within the magnitude-relative tolerance."""
        if not np.isfinite(self.U).all():
            return 3
        r = res[: self._r]
        scale = max(1.0, float(np.abs(self.x).max()), float(np.abs(self.U).max()))
        return 0 if not r.size or float(r.max()) <= CHECK_TOL * scale else 4

    def _rows_slow_loop(self, res: np.ndarray) -> int:
        """As :meth:`_rows_slow`; in a loop a state beyond the bound is :data:`DIVERGED` first."""
        return DIVERGED if self._diverged() else self._rows_slow(res)

    def _classify(self) -> int:
        """After a failed check: 3 (NaN, a numerical error) or 4 (constraint violation)."""
        return 3 if not np.isfinite(self.U).all() else 4

    def _classify_loop(self) -> int:
        """As :meth:`_classify`, but a state beyond the loop's bound is :data:`DIVERGED`."""
        return DIVERGED if self._diverged() else self._classify()

    def _diverged(self) -> bool:
        return not float(np.abs(self.x).max()) <= self._bound

    # ------------------------------------------------------------------ one state
    def _make_solve_at(self):
        x, dot, K1, p = self.x, np.dot, self._K1, self._W[: 1 + self.n_x]
        out = self._buf[2 * self.n_x + self.n_u :]
        run, check = self._run, self._check

        def solve_at(state: np.ndarray) -> tuple[int, float | None, int, str]:
            """Solve at ``state`` (a checked state vector); ``(code, fval, iterations, text)``."""
            x[:] = state
            dot(K1, p, out=out)
            code, fval, iterations, text = run()
            if code == 0:
                code = check()
                if code:
                    text += self._violation_text()
            return code, fval, iterations, text

        return solve_at

    def _violation_text(self) -> str:
        viol = self.backend.check.violation(self.x.copy(), self.U.copy())
        return f" (solution check: scaled violation {viol:.3g} > {CHECK_TOL:g})"

    def value(self, fval: float | None) -> float:
        """``V_N`` at the last solved state, constant term included (after :meth:`solve_at`)."""
        xYx = float(self.x.dot(self._Yx))
        if fval is not None:
            return float(fval) + xYx
        z = self.U
        return float(0.5 * z @ (self.qp.H @ z) + self._data[self.backend.f_slice].dot(z)) + xYx

    # ------------------------------------------------------------------ many states
    def solve_many(self, X: np.ndarray):
        """Solve at the rows of ``X`` (checked states), in order: warm starts follow it.

        The data of all states come from one product; per state the loop copies one data
        row and calls the solver; the solutions are checked, and the values and first inputs
        formed, for all states at once.  Returns ``(codes, values, Z, iterations, times)``.
        """
        K, n, d = X.shape[0], self.n_x, self._data.size
        P = np.empty((K, 1 + n))
        P[:, 0], P[:, 1:] = 1.0, X
        D = P @ self._K1.T  # rows [data; Y x]
        Dd = np.ascontiguousarray(D[:, :d])
        Z = np.zeros((K, self.n_var))
        codes = np.zeros(K, dtype=np.int8)
        fvals, iters, times = [], [], []
        add_fval, add_iter, add_time = fvals.append, iters.append, times.append
        run, data, z, perf = self._run, self._data, self.U, time.perf_counter
        for k, row in enumerate(Dd):
            data[:] = row
            t0 = perf()
            code, fval, it, _ = run()
            add_time(perf() - t0)
            add_iter(it)
            if code:
                codes[k] = code
                add_fval(0.0)
            else:
                Z[k] = z
                add_fval(0.0 if fval is None else fval)
        fvals, iters, times = np.array(fvals), np.array(iters, dtype=int), np.array(times)
        ok = codes == 0
        if ok.any():
            codes[ok] = self.backend.check.codes(X[ok], Z[ok])
        ok = codes == 0
        xYx = np.einsum("ij,ij->i", X, D[:, d:])
        if self.backend.reports_fval:
            values = fvals + xYx
        else:
            f = Dd[:, self.backend.f_slice]
            values = np.einsum("ij,ij->i", 0.5 * (Z @ self.qp.H) + f, Z) + xYx
        values[~ok] = np.nan
        Z[~ok] = np.nan
        return codes, values, Z, iters, times

    # ------------------------------------------------------------------ closed loops
    def start(self, x0: np.ndarray, capacity: int, keep_plan: bool) -> LoopSteps:
        """Start a closed loop of the nominal model at ``x0`` (see :mod:`chmpc.control.stepper`)."""
        n, m, nv, r = self.n_x, self.n_u, self.n_var, self._r
        W, buf, x, z = self._W, self._buf, self.x, self.U
        self._bound = divergence_bound(x0)
        self._CL[r:, 0] = -self._bound
        x[:] = x0
        np.dot(self._K1, W[: 1 + n], out=buf[2 * n + m :])
        run, check, dot, perf = self._run, self._check_loop, np.dot, time.perf_counter
        SA, w1, sa_out = self._SA, W[: 1 + n + m], buf[: 2 * n + m + self._data.size]
        v, Lv, xp, u = W[1 : 1 + n + m], buf[n : 2 * n + m], buf[:n], W[1 + n : 1 + n + m]
        fval_kind = self.backend.reports_fval
        rec = np.empty((capacity, n + m))
        codes = np.zeros(capacity, dtype=np.int8)
        sols = None if fval_kind else np.empty((capacity, nv))
        stage, times, iters, fvals = [], [], [], []  # appends are cheaper than array stores
        add_stage, add_time, add_iter, add_fval = (
            stage.append,
            times.append,
            iters.append,
            fvals.append,
        )
        plan = np.empty(nv) if keep_plan else None
        state = {"plan_pos": -1}  # -1: no plan yet
        diverged = self._diverged

        def solve(k: int) -> int:
            t0 = perf()
            code, fval, it, _ = run()
            add_time(perf() - t0)
            add_iter(it)
            if code == 0:
                code = check()
                if code == 0:
                    if fval_kind:
                        add_fval(fval)
                    else:
                        sols[k] = z
                    if keep_plan:
                        plan[:] = z
                        state["plan_pos"] = 1
                    return 0
            elif diverged():
                code = DIVERGED
            if fval_kind:
                add_fval(0.0)
            codes[k] = code
            return code

        def shift(k: int) -> bool:
            pos = state["plan_pos"]
            if plan is None or pos < 0 or pos * m >= nv:
                return False
            u[:] = plan[pos * m : (pos + 1) * m]
            state["plan_pos"] = pos + 1
            return True

        def advance(k: int) -> float:
            dot(SA, w1, out=sa_out)
            lk = v.dot(Lv)
            rec[k] = v
            add_stage(lk)
            x[:] = xp
            return lk

        def finish(T: int) -> StepRecords:
            return self._records(T, rec, stage, times, iters, codes, fvals, sols)

        applied, move = self._moves(rec, add_stage)
        return LoopSteps(solve, shift, advance, lambda: x.copy(), finish, applied, move)

    def _moves(self, rec: np.ndarray, add_stage):
        """``applied`` and ``move`` of a loop on another plant or with measurement noise.

        See :class:`~chmpc.control.stepper.LoopSteps`: ``move`` records ``[x; u]`` (the state
        the step was solved at and its input) and the loop's stage cost, then forms the next
        solve's data at the measured state ``y`` with the product of :meth:`solve_at` (a
        change of the parameter vector there must be made here too).
        """
        n, m = self.n_x, self.n_u
        W, x, dot, K1 = self._W, self.x, np.dot, self._K1
        p, out = W[: 1 + n], self._buf[2 * n + m :]
        v, u = W[1 : 1 + n + m], W[1 + n : 1 + n + m]

        def applied() -> np.ndarray:
            return u

        def move(k: int, y: np.ndarray, lk: float) -> None:
            rec[k] = v
            add_stage(lk)
            x[:] = y
            dot(K1, p, out=out)

        return applied, move

    def _records(self, T, rec, stage, times, iters, codes, fvals, sols) -> StepRecords:
        n, qp = self.n_x, self.qp
        X = np.empty((T + 1, n))
        X[:T] = rec[:T, :n]
        X[T] = self.x
        ok = codes[:T] == 0
        if sols is None:  # DAQP reports 0.5 U'HU + f'U: the values cost one pass over x'Yx
            Xs = X[:T][ok]
            values = np.full(T, np.nan)
            values[ok] = np.array(fvals[:T], dtype=float)[ok] + np.einsum("ij,ij->i", Xs @ qp.Y, Xs)
            value0 = float(values[0]) if T and ok[0] else None
        else:  # an Nm x Nm product per step: computed when read (most studies never do)
            sols = sols[:T].copy()

            def values() -> np.ndarray:
                V = np.full(T, np.nan)
                Xs, Z = X[:T][ok], sols[ok]
                V[ok] = np.einsum("ij,ij->i", 0.5 * (Z @ qp.H) + Xs @ qp.F.T, Z) + np.einsum(
                    "ij,ij->i", Xs @ qp.Y, Xs
                )
                return V

            value0 = qp.value(X[0], sols[0]) if T and ok[0] else None
        statuses = tuple(STATUS_OF_CODE[c] for c in codes[:T].tolist())
        return StepRecords(
            X,
            rec[:T, n:].copy(),
            np.array(stage[:T], dtype=float),
            values,
            np.array(times[:T], dtype=float),
            np.array(iters[:T], dtype=int),
            statuses,
            tuple({} for _ in range(T)),
            value0,
        )
