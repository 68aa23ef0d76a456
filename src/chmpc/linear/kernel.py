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
statuses and the typed result are formed once per loop (:meth:`LoopSteps.finish`).  A
nominal loop that shifts no plans runs instead on :mod:`chmpc.linear.deferred`, which checks
all its steps at the loop's end (the same results).

With input rates or a reference the parameter vector is longer (issue 11): the kernel
keeps ``W = [rho | 1 | x | u_prev | z]`` (``z = [U; s]``, the slacks of soft groups after
the inputs), so that the parameter vector ``[rho; 1; x; u_prev]``, the check's vector
``[1; x; u_prev; z]`` and the step product's ``[rho; 1; x; u_prev; u]`` are contiguous slices
of it; the step product then also gives the next step's data with ``u_prev = u`` and the
reference moved on one step, and the stage cost is ``w'(L w)`` of that same vector.  After
the product the step copies ``u`` into ``u_prev`` and, for a trajectory, the next preview
into ``rho`` (which holds one block more than the QP reads).  Without rates and reference
``W = [1 | x | U]`` and every product is exactly the one described above.

A plant other than the model replaces ``x+`` and then forms the data with ``K1 @ p`` as
:meth:`SolveKernel.solve_at` does (the loop's ``move``, used by
:mod:`chmpc.simulation.uncertain`).  A kernel serves one loop or solve at a time (it is a
controller's workspace).
"""

from __future__ import annotations

import time

import numpy as np

from chmpc.control.status import STATUS_OF_CODE
from chmpc.control.stepper import DIVERGED, LoopSteps, StepRecords, divergence_bound
from chmpc.linear.backends.base import _CondensedBackend
from chmpc.linear.check import CHECK_TOL
from chmpc.linear.condensed import CondensedQP
from chmpc.linear.row_buffers import MAX_ROWS, row_buffer

__all__ = ["SolveKernel"]

_NO_INFO: dict = {}
_OPTIMAL = STATUS_OF_CODE[0]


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
        self.qp, self.backend = qp, backend
        self.n_x, self.n_u, self.n_var = n, m, nv
        lay = qp.layout
        self.plain = lay.plain and nv == qp.n_inputs  # theta = [1; x], no slacks
        self.layout = lay
        # rho slot: a trajectory keeps one block more (the next step's last one)
        self._n_rho = nr = lay.n_rho + (lay.block if lay.rho_blocks > 1 else 0)
        self._n_up = lay.n_up
        np_ = nr + 1 + n + lay.n_up  # the parameter vector in W order: [rho; 1; x; u_prev]
        self._n_p = np_
        dmap = backend.data_map
        d = dmap.shape[0]
        self._W = W = np.zeros(np_ + nv)
        W[nr] = 1.0
        self.x, self.U = W[nr + 1 : nr + 1 + n], W[np_:]
        self.u_prev, self.rho = W[nr + 1 + n : np_], W[:nr]
        self._perm = self._theta_columns()
        if self.plain:
            Yrows = np.hstack([np.zeros((n, 1)), qp.Y])  # Y x
            nY, v_len = n, n + m
        else:
            Yrows = self._reorder(qp.Yp)  # Yp theta, in W order
            nY, v_len = np_, np_ + m
        self._buf = buf = np.zeros(n + v_len + d + nY)
        self._data = buf[n + v_len : n + v_len + d]
        self._Yx = buf[n + v_len + d :]
        # [data; Y x] = K1 @ [1; x]  (generally [data; Yp theta] = K1 @ [rho; 1; x; u_prev])
        K1 = np.zeros((d + nY, np_))
        K1[:d] = self._columns(dmap)
        K1[d:] = Yrows
        self._K1 = np.ascontiguousarray(K1)
        self._v_len = v_len
        self._SA = self._step_matrix(K1[:d])
        chk = backend.check
        self._check_rows(chk, K1)
        self._loop_rows = np.empty((64, W.shape[0]))  # chmpc.linear.deferred's step rows
        self._res = np.zeros(self._r)
        self._res_loop = np.zeros(self._r + 2 * n)
        self._box = (chk.has_box, chk.uniform, chk.hi, chk.lo)
        # within |z| <= this every entry is inside the box's thresholds (the deferred check)
        self._box_inner = min(float(np.min(chk.hi)), -float(np.max(chk.lo)))
        self._box_tmp = np.zeros(nv)
        self._bound = np.inf  # the divergence bound of the running loop (set by start)
        self._run = backend.bind(self._data, self.U)
        self._run_parts = backend.bind_parts(self._data, self.U)  # the same call, inline
        self._run_rows = backend.bind_rows()  # the same call over the rows of a batch
        self._check = self._make_check(self._C, self._res, loop=False)
        self._check_loop = self._make_check(self._CL, self._res_loop, loop=True)
        self.solve_at = self._make_solve_at()
        # what a closed loop starts from (set by the controller before each loop)
        self.loop_u_prev: np.ndarray | None = None
        self.loop_reference = None  # callable(start, count) -> (count, p) rows of r

    def _step_matrix(self, Kd: np.ndarray) -> np.ndarray:
        """``SA`` with ``[x+; L v; data(x+)] = SA @ [1; x; u]`` (generally ``[rho; 1; x; u_prev; u]``).

        ``Kd``: the data rows of ``K1`` (the data map over the W-order parameter vector).
        """
        prob, lay = self.qp.problem, self.layout
        n, m, nr, np_, v_len = self.n_x, self.n_u, self._n_rho, self._n_p, self._v_len
        nup, d = self._n_up, Kd.shape[0]
        A, B = prob.system.A, prob.system.B
        SA = np.zeros((n + v_len + d, np_ + m))
        xs, us = slice(nr + 1, nr + 1 + n), slice(np_, np_ + m)
        SA[:n, xs], SA[:n, us] = A, B
        if self.plain:
            Q, R, Nc = prob.weights  # the cost's Q, R themselves without output weights
            SA[n : 2 * n, xs], SA[2 * n : 2 * n + m, us] = Q, R
            if np.any(Nc):  # the cross weight C'QyD of an output weight with a feedthrough
                SA[n : 2 * n, us], SA[2 * n : 2 * n + m, xs] = Nc, Nc.T
        else:
            SA[n : n + v_len] = self._stage_matrix()
        c, K = Kd[:, nr : nr + 1], Kd[:, xs]
        out = slice(n + v_len, n + v_len + d)
        SA[out, nr : nr + 1], SA[out, xs] = c, K @ A
        SA[out, us] = K @ B
        if nup:  # the next step's u_prev is this step's u
            SA[out, us] += Kd[:, nr + 1 + n : np_]
        if nr and lay.rho_blocks == 1:  # a set-point: the same target next step
            SA[out, :nr] = Kd[:, :nr]
        elif nr:  # a trajectory: block j + 1 of this step's slot is block j of the next
            SA[out, lay.block : nr] = Kd[:, : nr - lay.block]
        return SA

    def _check_rows(self, chk, K1: np.ndarray) -> None:
        """The check's matrices, from the backend's check ``chk``.

        The scaled general rows ``_C`` over ``[1; x; u_prev; z]``, with ``2n`` divergence rows
        ``_CL`` (their bound set per loop), and the batch's product ``_K1x`` = ``[K1; F_q]``
        transposed (the fast test's part in the parameters, :attr:`CondensedCheck.F`).
        """
        n, nr, np_ = self.n_x, self._n_rho, self._n_p
        r = chk.C.shape[0]
        self._r = r
        self._C = np.ascontiguousarray(self._check_columns(chk.C))
        self._Wc = self._W if nr == 0 else self._W[nr:]  # [1; x; u_prev; z]
        nc = self._Wc.shape[0]
        # divergence rows x_i - bound <= 0 and -x_i - bound <= 0 (the bound is set per loop)
        CL = np.zeros((r + 2 * n, nc))
        CL[:r] = self._C
        CL[r : r + n, 1 : 1 + n] = np.eye(n)
        CL[r + n :, 1 : 1 + n] = -np.eye(n)
        self._CL = CL
        self._c1 = float(np.abs(self._C).sum(axis=1).max(initial=0.0))  # largest row 1-norm
        # the fast test's rows (chk.F) over the parameters, in W order
        Fc = self._check_columns(chk.F)
        Fp = np.zeros((Fc.shape[0], np_))
        Fp[:, nr:] = Fc[:, : np_ - nr]
        self._K1x = np.ascontiguousarray(np.vstack([K1, Fp]).T)

    # ------------------------------------------------------------------ parameter layout
    def _theta_columns(self) -> np.ndarray:
        """Index of each entry of the W-order parameter vector in the QP's theta."""
        lay = self.layout
        nr_qp = lay.n_rho
        rho = np.arange(lay.rho.start, lay.rho.stop)
        if self._n_rho > nr_qp:  # the trajectory slot's extra block: no theta column
            rho = np.concatenate([rho, np.full(self._n_rho - nr_qp, -1)])
        return np.concatenate(
            [
                rho,
                [0],
                np.arange(lay.x.start, lay.x.stop),
                np.arange(lay.up.start, lay.up.stop),
            ]
        ).astype(int)

    def _columns(self, M: np.ndarray) -> np.ndarray:
        """The columns of a map over theta, in W order (zeros for the extra block)."""
        perm = self._perm
        out = np.zeros((M.shape[0], perm.shape[0]))
        ok = perm >= 0
        out[:, ok] = M[:, perm[ok]]
        return out

    def _reorder(self, Yp: np.ndarray) -> np.ndarray:
        """``Yp`` over the W-order parameter vector."""
        return self._columns(self._columns(Yp).T).T

    def _check_columns(self, C: np.ndarray) -> np.ndarray:
        """The check's columns over ``[1; x; u_prev; z]`` (its rho columns are zero)."""
        lay = self.layout
        if lay.n_rho and np.any(C[:, lay.rho]):
            raise AssertionError("constraint rows depend on the reference")  # never: absolute
        keep = np.r_[0, np.arange(lay.x.start, lay.up.stop), np.arange(lay.size, C.shape[1])]
        return C[:, keep]

    def _stage_matrix(self) -> np.ndarray:
        """``L`` with ``l(x, u) = w'(L w)`` over the step vector ``w = [rho; 1; x; u_prev; u]``."""
        prob, lay = self.qp.problem, self.layout
        n, m, nr, np_ = self.n_x, self.n_u, self._n_rho, self._n_p
        Qe, Re, Ne = prob.weights
        dev = np.zeros((n + m, np_ + m))  # [x - x_t; u - u_t]
        dev[:n, nr + 1 : nr + 1 + n] = np.eye(n)
        dev[n:, np_:] = np.eye(m)
        if lay.rho_blocks == 1:
            dev[:, :nr] -= np.eye(n + m)
        elif lay.rho_blocks > 1:
            dev[:, : lay.block] -= prob.target_map  # this step's target: block 0
        W = np.block([[Qe, Ne], [Ne.T, Re]])
        L = dev.T @ W @ dev
        if prob.cost.Rdu is not None:
            du = np.zeros((m, np_ + m))
            du[:, np_:] = np.eye(m)
            du[:, nr + 1 + n : np_] = -np.eye(m)
            L += du.T @ prob.cost.Rdu @ du
        return 0.5 * (L + L.T)

    def set_params(self, u_prev: np.ndarray | None, rho: np.ndarray | None) -> None:
        """Write ``u(-1)`` and the reference part for the next :meth:`solve_at` (``None``: keep)."""
        if self._n_up and u_prev is not None:
            self.u_prev[:] = u_prev
        if self._n_rho and rho is not None:
            self.rho[: self.layout.n_rho] = rho

    # ------------------------------------------------------------------ the check
    def _make_check(self, C, res, loop: bool):
        """A closure ``() -> code`` checking ``U`` (and in a loop ``x``) after a solve.

        The common case costs one product and two or three reductions; only a row beyond the
        plain tolerance goes to :meth:`_rows_slow` (NaN, divergence, the magnitude-relative
        tolerance of :mod:`chmpc.linear.check`).
        """
        W, z, dot, tol = self._Wc, self.U, np.dot, CHECK_TOL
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
        if self._n_up:
            scale = max(scale, float(np.abs(self.u_prev).max()))
        return 0 if not r.size or float(r.max()) <= CHECK_TOL * scale else 4

    def _rows_slow_loop(self, res: np.ndarray) -> int:
        """As :meth:`_rows_slow`; in a loop a state beyond the bound is :data:`DIVERGED` first."""
        return DIVERGED if self._diverged() else self._rows_slow(res)

    def _classify(self) -> int:
        """After a failed box check: 3 (NaN), 0 (within the round-off allowance) or 4.

        The plain thresholds of the box leave out the round-off allowance of
        :mod:`chmpc.linear.check` (it grows with the state); only here, after they failed, is
        the solution checked with it.
        """
        if not np.isfinite(self.U).all():
            return 3
        return 0 if self.backend.check.violation(self._q(), self.U) <= CHECK_TOL else 4

    def _classify_loop(self) -> int:
        """As :meth:`_classify`, but a state beyond the loop's bound is :data:`DIVERGED`."""
        return DIVERGED if self._diverged() else self._classify()

    def _diverged(self) -> bool:
        return not float(np.abs(self.x).max()) <= self._bound

    # ------------------------------------------------------------------ one state
    def _make_solve_at(self):
        x, dot, K1, p = self.x, np.dot, self._K1, self._W[: self._n_p]
        out = self._buf[self.n_x + self._v_len :]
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
            if code:  # no warm start from a failed solve (see start's solve)
                self.backend.reset()
            return code, fval, iterations, text

        return solve_at

    def _violation_text(self) -> str:
        viol = self.backend.check.violation(self._q(), self.U.copy())
        return f" (solution check: scaled violation {viol:.3g} > {CHECK_TOL:g})"

    def _q(self) -> np.ndarray:
        """The check's parameters ``q = theta[1:]`` of the last solve (a copy)."""
        if self.plain:
            return self.x.copy()
        return self.theta()[1:]

    def theta(self) -> np.ndarray:
        """The QP's ``theta = [1; x; u_prev; rho]`` of the last solve (a copy)."""
        th = np.zeros(self.layout.size)
        ok = self._perm >= 0
        th[self._perm[ok]] = self._W[: self._n_p][ok]
        return th

    def params_copy(self) -> np.ndarray:
        """A copy of the last solve's parameter vector ``[rho; 1; x; u_prev]`` (W order)."""
        return self._W[: self._n_p].copy()

    def f_copy(self) -> np.ndarray:
        """A copy of the last solve's linear term ``f``."""
        return self._data[self.backend.f_slice].copy()

    def constant(self, p: np.ndarray) -> float:
        """``theta' Yp theta`` of a parameter vector ``p`` in W order (see :meth:`params_copy`)."""
        Y = self._K1[self._data.size :]
        return float(p @ (Y @ p))

    def value(self, fval: float | None) -> float:
        """``V_N`` at the last solved state, constant term included (after :meth:`solve_at`)."""
        xYx = float((self.x if self.plain else self._W[: self._n_p]).dot(self._Yx))
        if fval is not None:
            return float(fval) + xYx
        z = self.U
        return float(0.5 * z @ (self.qp.H @ z) + self._data[self.backend.f_slice].dot(z)) + xYx

    # ------------------------------------------------------------------ many states
    def solve_many(self, X: np.ndarray, U_prev: np.ndarray | None = None, timed: bool = True):
        """Solve at the rows of ``X`` (checked states), in order: warm starts follow it.

        The data of all states come from one product; per state the loop hands one data row
        to the solver (the backend's ``bind_rows``, else a copy into the bound call's buffer);
        the solutions are checked, and the values and first inputs formed, for all states at
        once.  Returns ``(codes, values, Z, iterations, times)``; ``times`` (each solver call's
        wall time) is NaN where ``timed`` is false.  With input rates or a reference every
        state has the ``u(-1)`` and reference last set by :meth:`set_params`, or with input
        rates row ``k`` of ``U_prev`` (checked, (K, m)): then state by state as
        :meth:`solve_at` (:meth:`_solve_rows`).
        """
        if U_prev is not None and self._n_up:
            return self._solve_rows(X, U_prev)
        codes, values, Z, iters, times = self.lean_many(X, timed, True)
        K = X.shape[0]
        return (
            np.zeros(K, dtype=np.int8) if codes is None else codes,
            values,
            Z,
            iters,
            np.full(K, np.nan) if times is None else times,
        )

    @property
    def splits_values(self) -> bool:
        """Whether :meth:`lean_many` can leave ``x'Y x`` to its caller (``yx_out``).

        A plain kernel (``theta = [1; x]``) whose solver reports its objective value.
        """
        return self.plain and self.backend.reports_fval

    def lean_many(
        self,
        X: np.ndarray,
        timed: bool = False,
        counts: bool = False,
        P: np.ndarray | None = None,
        quiet: bool = True,
        yx_out: np.ndarray | None = None,
    ):
        """:meth:`solve_many` without rates' rows, with what a certificate does not read left out.

        ``(codes or None, values, Z, iterations or None, times or None)``: ``codes`` is
        ``None`` where every solve passed (optimal and checked), ``iterations`` where
        ``counts`` is false and ``times`` where ``timed`` is; the numbers are those of
        :meth:`solve_many`.  ``P``: the rows ``[1; x]`` of ``X`` where the caller has them
        (a plain kernel: ``theta = [1; x]``); ``quiet=False``: the caller has silenced NumPy's
        invalid-value warnings (see :meth:`CondensedCheck.codes_from`).  ``yx_out`` (K, n), where
        :attr:`splits_values`: ``Y x`` of each row is written there and the values returned
        are the solver's objective values alone (NaN where a solve failed), for a caller that
        adds ``x'Y x`` of many batches in one pass: ``values + einsum("ki,ki->k", X, yx_out)``
        are this method's values, bit for bit.
        """
        d = self._data.size
        P, Qc = self._param_rows(X, P)
        D, views = self._data_rows(P)
        e = self._K1.shape[0]
        Dd, Rq = D[:, :d], D[:, e:]  # a row's slices are contiguous: no copy for the solver
        if self._run_rows is not None:
            codes, fvals, Z, iters, times = self._run_rows(Dd, timed, counts, views)
        else:
            codes, fvals, Z, iters, times = self._copy_rows(Dd, timed)
            codes = codes if codes.any() else None
        codes = self._checked_codes(codes, Rq, Qc, Z, quiet)
        if yx_out is not None and self.splits_values:
            yx_out[:] = D[:, d:e]
            values = fvals
        elif self.backend.reports_fval:
            values = fvals + np.einsum("ij,ij->i", X if self.plain else P, D[:, d:e])
        else:
            f = Dd[:, self.backend.f_slice]
            xYx = np.einsum("ij,ij->i", X if self.plain else P, D[:, d:e])
            values = np.einsum("ij,ij->i", 0.5 * (Z @ self.qp.H) + f, Z) + xYx
        if codes is not None:
            bad = codes != 0
            values[bad] = np.nan
            Z[bad] = np.nan
        return codes, values, Z, iters, times

    def _param_rows(self, X: np.ndarray, P: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The parameter rows ``P`` (W order) of the states ``X`` and the check's ``q`` rows.

        ``P`` given: the caller's rows ``[1; x]`` (a plain kernel).
        """
        K, n = X.shape[0], self.n_x
        if self.plain:
            if P is None:
                P = np.empty((K, 1 + n))
                P[:, 0], P[:, 1:] = 1.0, X
            return P, X
        nr = self._n_rho
        P = np.tile(self._W[: self._n_p], (K, 1))
        P[:, nr + 1 : nr + 1 + n] = X
        Qc = np.empty((K, self.layout.size - 1))  # q = theta[1:] of each state
        sel = self._perm > 0  # theta column 0 is the constant 1; -1: the extra block
        Qc[:, self._perm[sel] - 1] = P[:, sel]
        return P, Qc

    def _data_rows(self, P: np.ndarray) -> tuple[np.ndarray, tuple | None]:
        """Rows ``[data; Y x; the fast test's part in the parameters]`` of ``P``, and their views.

        A small batch goes into the kept buffer of its layout
        (:mod:`chmpc.linear.row_buffers`), whose rows' ``f`` and ``bupper`` views the solver's
        loop reads; ``None`` views otherwise.
        """
        K = P.shape[0]
        if self._run_rows is not None and K <= MAX_ROWS:
            buf = row_buffer(self._K1x.shape[1], self.backend._m, self._data.size)
            D = np.matmul(P, self._K1x, out=buf.data[:K])
            return D, (buf.f_rows[:K], buf.bupper_rows[:K])
        return P @ self._K1x, None

    def _checked_codes(self, codes, Rq, Qc, Z, quiet: bool):
        """The solver's codes with the solution check's where the solver succeeded (or ``None``)."""
        chk = self.backend.check
        if codes is None:
            return chk.codes_from(Rq, Qc, Z, quiet)
        ok = codes == 0
        if ok.any():
            part = chk.codes_from(Rq[ok], Qc[ok], Z[ok], quiet)
            if part is not None:
                codes[ok] = part
        return codes

    def _copy_rows(self, Dd: np.ndarray, timed: bool = True):
        """The batch loop of a backend without ``bind_rows``: each row copied into ``data``.

        ``times`` is ``None`` where ``timed`` is false (the clocks are cheap beside this loop's
        copies; they are dropped, so that both loops answer alike).
        """
        K = Dd.shape[0]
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
        return (
            codes,
            np.array(fvals),
            Z,
            np.array(iters, dtype=int),
            np.array(times) if timed else None,
        )

    def _solve_rows(self, X: np.ndarray, U_prev: np.ndarray):
        """:meth:`solve_many` with ``u(-1) = U_prev[k]`` at state ``k``, state by state.

        Each state is solved by :meth:`solve_at` and valued as ``Solution.value`` values a
        controller's solve (``fval`` plus :meth:`constant`): the numbers of solving the
        states one by one, without a ``Solution`` per state.
        """
        K = X.shape[0]
        Z = np.full((K, self.n_var), np.nan)
        values = np.full(K, np.nan)
        codes = np.zeros(K, dtype=np.int8)
        iters, times = np.zeros(K, dtype=int), np.zeros(K)
        up, solve_at, z, perf = self.u_prev, self.solve_at, self.U, time.perf_counter
        p, H, f = self._W[: self._n_p], self.qp.H, self._data[self.backend.f_slice]
        for k in range(K):
            up[:] = U_prev[k]
            t0 = perf()
            code, fval, iters[k], _ = solve_at(X[k])
            times[k] = perf() - t0
            if code:
                codes[k] = code
                continue
            Z[k] = z
            if fval is None:
                fval = 0.5 * z @ (H @ z) + f @ z
            values[k] = float(fval) + self.constant(p)
        return codes, values, Z, iters, times

    # ------------------------------------------------------------------ closed loops
    def _step_views(self):
        """The views a loop step reads and writes, shared by both closed-loop paths.

        ``SA`` with its input ``w1`` and output ``sa_out``, the check's vector ``v`` and its
        output ``Lv``, the next state ``xp`` and the applied input ``u``: views of the
        kernel's buffers ``_W`` and ``_buf``.
        """
        n, m, np_, vl = self.n_x, self.n_u, self._n_p, self._v_len
        W, buf = self._W, self._buf
        w1, sa_out = W[: np_ + m], buf[: n + vl + self._data.size]
        if self.plain:
            v, Lv = W[1 : 1 + n + m], buf[n : 2 * n + m]
        else:
            v, Lv = w1, buf[n : n + vl]
        return self._SA, w1, sa_out, v, Lv, buf[:n], W[np_ : np_ + m]

    def start(self, x0: np.ndarray, capacity: int, keep_plan: bool) -> LoopSteps:
        """Start a closed loop of the nominal model at ``x0`` (see :mod:`chmpc.control.stepper`).

        With input rates the loop starts from ``u(-1) = loop_u_prev``; with a reference
        trajectory its preview starts at ``r(0)`` (``loop_reference``): the controller sets both
        (:meth:`~chmpc.linear.controller.ConstraintHorizonMPC.closed_loop_stepper`).
        """
        n, m, nv, r = self.n_x, self.n_u, self.n_var, self._r
        W, buf, x, z = self._W, self._buf, self.x, self.U
        np_, vl = self._n_p, self._v_len
        self._bound = divergence_bound(x0)
        self._CL[r:, 0] = -self._bound
        x[:] = x0
        ref_flat = None if self.plain else self._loop_params(capacity)
        np.dot(self._K1, W[:np_], out=buf[n + vl :])
        run, check, dot, perf = self._run, self._check_loop, np.dot, time.perf_counter
        SA, w1, sa_out, v, Lv, xp, u = self._step_views()
        fval_kind = self.backend.reports_fval
        rec = np.empty((capacity, v.shape[0]))
        codes = np.zeros(capacity, dtype=np.int8)
        sols = None if fval_kind else np.empty((capacity, nv))
        nu = self.qp.n_inputs
        srec = np.empty((capacity, nv - nu)) if nv > nu else None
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
            # a failed solve (at a diverged state the data may be 1e199) leaves no warm start
            # behind: DAQP's working set from it gave wrong "optimal" answers at x(0) afterwards
            self.backend.reset()
            return code

        def shift(k: int) -> bool:
            pos = state["plan_pos"]
            if plan is None or pos < 0 or (pos + 1) * m > nu:
                return False
            u[:] = plan[pos * m : (pos + 1) * m]
            state["plan_pos"] = pos + 1
            return True

        if self.plain:

            def advance(k: int) -> float:
                dot(SA, w1, out=sa_out)
                lk = v.dot(Lv)
                rec[k] = v
                add_stage(lk)
                x[:] = xp
                return lk

        else:  # u(-1) follows the applied input, a trajectory's preview moves on one step
            up, rho, nup, nr, p = self.u_prev, self.rho, self._n_up, self._n_rho, self.layout.block

            def advance(k: int) -> float:
                dot(SA, w1, out=sa_out)
                lk = v.dot(Lv)
                rec[k] = v
                add_stage(lk)
                if srec is not None:
                    srec[k] = z[nu:]
                x[:] = xp
                if nup:
                    up[:] = u
                if ref_flat is not None:
                    rho[:] = ref_flat[(k + 1) * p : (k + 1) * p + nr]
                return lk

        def finish(T: int) -> StepRecords:
            return self._records(T, rec, stage, times, iters, codes, fvals, sols, srec)

        applied, move = self._moves(rec, add_stage, srec, ref_flat)
        return LoopSteps(solve, shift, advance, lambda: x.copy(), finish, applied, move)

    def _moves(self, rec: np.ndarray, add_stage, srec=None, ref_flat=None):
        """``applied`` and ``move`` of a loop on another plant or with measurement noise.

        See :class:`~chmpc.control.stepper.LoopSteps`: ``move`` records what :meth:`start`'s
        ``advance`` records (``[x; u]``, or the whole parameter vector with its input when the
        QP has input rates or a reference, and the slacks), takes the loop's stage cost, moves
        ``u(-1)`` and the reference preview on as ``advance`` does, and forms the next solve's
        data at the measured state ``y`` with the product of :meth:`solve_at` (a change of the
        parameter vector there must be made here too).
        """
        n, m = self.n_x, self.n_u
        W, x, z, dot, K1 = self._W, self.x, self.U, np.dot, self._K1
        np_, vl, nu = self._n_p, self._v_len, self.qp.n_inputs
        p, out = W[:np_], self._buf[n + vl :]
        u = W[np_ : np_ + m]
        v = W[1 : 1 + n + m] if self.plain else W[: np_ + m]
        up, nup = (self.u_prev, self._n_up) if not self.plain else (None, 0)
        rho, nr = (self.rho, self._n_rho) if not self.plain else (None, 0)
        block = self.layout.block if not self.plain else 0

        def applied() -> np.ndarray:
            return u

        def move(k: int, y: np.ndarray, lk: float) -> None:
            rec[k] = v
            add_stage(lk)
            if srec is not None:
                srec[k] = z[nu:]
            x[:] = y
            if nup:
                up[:] = u
            if ref_flat is not None:
                rho[:] = ref_flat[(k + 1) * block : (k + 1) * block + nr]
            dot(K1, p, out=out)

        return applied, move

    # ------------------------------------------------------------------ loops with parameters
    def _loop_params(self, capacity: int) -> np.ndarray | None:
        """Set ``u(-1)`` and the reference slot for a loop; the trajectory's rows, flat."""
        if self._n_up:
            self.u_prev[:] = 0.0 if self.loop_u_prev is None else self.loop_u_prev
        lay = self.layout
        if lay.rho_blocks <= 1:
            return None
        rows = self.loop_reference(0, capacity + lay.rho_blocks + 1)
        flat = np.ascontiguousarray(rows, dtype=float).reshape(-1)
        self.rho[:] = flat[: self._n_rho]
        return flat

    def _records(self, T, rec, stage, times, iters, codes, fvals, sols, srec) -> StepRecords:
        if not self.plain:
            return self._records_params(T, rec, stage, times, iters, codes, fvals, sols, srec)
        n, qp = self.n_x, self.qp
        X = np.empty((T + 1, n))
        X[:T] = rec[:T, :n]
        X[T] = self.x
        ok = codes[:T] == 0
        if sols is None:  # DAQP reports 0.5 U'HU + f'U: the values cost one pass over x'Yx
            values = _fval_values(T, ok, fvals, X[:T], qp.Y)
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
        return _step_records(T, X, rec[:T, n:], stage, values, times, iters, codes, value0)

    def _records_params(self, T, rec, stage, times, iters, codes, fvals, sols, srec):
        """:meth:`_records` of a loop whose records are ``[rho; 1; x; u_prev; u]`` per step."""
        n, m, np_, nr, qp = self.n_x, self.n_u, self._n_p, self._n_rho, self.qp
        X = np.empty((T + 1, n))
        X[:T] = rec[:T, nr + 1 : nr + 1 + n]
        X[T] = self.x
        P = rec[:T, :np_]  # the parameter vector of each step, W order
        ok = codes[:T] == 0
        d = self._data.size
        Yrows = self._K1[d:]
        if sols is None:
            values = np.full(T, np.nan)
            Ps = P[ok]
            values[ok] = np.array(fvals[:T], dtype=float)[ok] + np.einsum(
                "ij,ij->i", Ps @ Yrows.T, Ps
            )
            value0 = float(values[0]) if T and ok[0] else None
        else:
            sols, P = sols[:T].copy(), P.copy()  # read when the values are: not the loop's buffer
            Kf = self._K1[self.backend.f_slice]

            def values() -> np.ndarray:
                V = np.full(T, np.nan)
                Ps, Z = P[ok], sols[ok]
                V[ok] = np.einsum("ij,ij->i", 0.5 * (Z @ qp.H) + Ps @ Kf.T, Z) + np.einsum(
                    "ij,ij->i", Ps @ Yrows.T, Ps
                )
                return V

            value0 = None
            if T and ok[0]:
                z0, p0 = sols[0], P[0]
                value0 = float(0.5 * z0 @ qp.H @ z0 + (Kf @ p0) @ z0 + p0 @ Yrows @ p0)
        slacks = None
        if srec is not None:
            slacks = srec[:T].copy()
            slacks[~ok] = np.nan  # a shifted step made no new plan
        U = rec[:T, np_ : np_ + m]
        return _step_records(T, X, U, stage, values, times, iters, codes, value0, slacks)


def _fval_values(T: int, ok: np.ndarray, fvals: list, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``V_N`` of each step from the solver's values: ``fval + x'Yx`` (NaN where not ``ok``)."""
    values = np.full(T, np.nan)
    if not T:
        return values
    if ok.all():  # the common case: the same products without the masks
        return np.array(fvals[:T], dtype=float) + np.einsum("ij,ij->i", X @ Y, X)
    Xs = X[ok]
    values[ok] = np.array(fvals[:T], dtype=float)[ok] + np.einsum("ij,ij->i", Xs @ Y, Xs)
    return values


def _step_records(T, X, U, stage, values, times, iters, codes, value0, slacks=None):
    """The :class:`StepRecords` of ``T`` applied steps from the loop's buffers."""
    c = codes[:T]
    if np.count_nonzero(c):
        statuses = tuple(STATUS_OF_CODE[k] for k in c.tolist())
    else:  # every step solved: one status object, T times
        statuses = (_OPTIMAL,) * T
    return StepRecords(
        X,
        U.copy(),
        np.array(stage[:T], dtype=float),
        values,
        np.array(times[:T], dtype=float),
        np.array(iters[:T], dtype=int),
        statuses,
        tuple([{} for _ in range(T)]),
        value0,
        slacks,
    )
