"""The nominal closed loop of a :class:`~chmpc.linear.kernel.SolveKernel`, its checks deferred.

:meth:`SolveKernel.start <chmpc.linear.kernel.SolveKernel.start>` checks every solution before
the step applies it (one product and three reductions a step).  A nominal loop that does not
shift a plan after a failure (``on_infeasible`` ``"stop"`` or ``"raise"``) can check them all
after the fact, because the check never changes what the loop computes: only *whether* it goes
on.  :func:`run_nominal` therefore runs the loop with the solver's own failures as the only stop
(besides convergence and ``max_steps``), records the whole kernel vector ``W`` of every step,
and then checks all steps at once:

* one product ``R = W_rows @ C'`` for the check's rows; the round-off of a row's sum in any
  order is at most ``gamma_n |w|_inf |a|_1`` (``gamma_n = n eps / (1 - n eps)``, Higham,
  *Accuracy and Stability of Numerical Algorithms*, 2nd ed., eq. 3.5), so a step whose
  residuals plus twice that bound (four times, for the rounding of the test itself) are within
  the tolerance passes the per-step check for certain, whatever order the per-step product
  sums in;
* the loop's divergence rows ``+-x_i - bound`` have two nonzero terms: one rounding in any
  order, so ``|x|_inf - bound`` is exactly the largest of them;
* the input box compared entry by entry (exact, as per step; at once for all steps when the
  largest ``|z|`` lies inside the box);
* every other step, in order, goes through the per-step check itself on its recorded ``W``
  (:meth:`SolveKernel._make_check`), so that the decision is that check's, bit for bit.

At the first step that fails, the loop is cut back there: ``T`` is that step, the kernel's
vector and buffer are those the per-step loop would have left, and the solver is reset (no
warm start from a failed solve), as after the per-step loop's failure.  Before that step the
two loops did the same arithmetic in the same order, so states, inputs, stage costs, values and
iterations are identical (``tests/test_batch.py`` checks it against the per-step loop).

A loop that runs away without a failed check (a stage cost beyond :data:`GUARD`: a state far
beyond anything the divergence rows let through, or NaN) stops the deferred run; its steps so
far are checked as above, and when they all pass the loop goes on with a check per step.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from chmpc.control.stepper import DIVERGED, StepRecords, divergence_bound
from chmpc.linear.check import CHECK_TOL
from chmpc.linear.kernel import SolveKernel

__all__ = ["GUARD", "NominalRun", "run_nominal"]

#: The most rows of step records a kernel keeps for its next loop (a longer loop's go with it).
KEEP_ROWS = 4096

#: A stage cost beyond this (or NaN) ends the deferred part of a loop (see the module docstring).
GUARD = 1e150

_EPS = float(np.finfo(float).eps)


class LoopRow(NamedTuple):
    """What a table of many loops keeps of one (:func:`~chmpc.simulation.simulate_many`).

    The same numbers as the loop's :class:`~chmpc.control.stepper.StepRecords` (``states``,
    ``inputs``, ``stage_costs``, ``value0``) and the sums of its iterations and solve times,
    without the per-step objects.
    """

    states: np.ndarray
    inputs: np.ndarray
    stage_costs: np.ndarray
    value0: float | None
    iterations: int
    solve_seconds: float


class NominalRun(NamedTuple):
    """One nominal closed loop: its records, ``T`` applied steps, and how it ended.

    ``code`` is 0 unless a solve failed (then at step ``T``, a code of
    :data:`~chmpc.control.status.STATUS_OF_CODE` or :data:`~chmpc.control.stepper.DIVERGED`);
    ``state`` is the state of the failed solve (``None`` without one).  ``records`` is a
    :class:`LoopRow` when :func:`run_nominal` was asked for ``row=True``.
    """

    records: StepRecords | LoopRow
    T: int
    converged: bool
    code: int
    state: np.ndarray | None


def run_nominal(
    kern: SolveKernel, x0: np.ndarray, capacity: int, tol: float, row: bool = False
) -> NominalRun:
    """Run the nominal closed loop of ``kern`` from ``x0`` (see the module docstring).

    Parameters
    ----------
    kern : SolveKernel
        A controller's kernel (:meth:`~chmpc.linear.controller.ConstraintHorizonMPC.closed_loop_stepper`).
    x0 : ndarray (n,)
        The checked start.
    capacity : int
        ``max_steps``.
    tol : float
        Convergence tolerance on the stage cost.
    row : bool
        Return a :class:`LoopRow` instead of the :class:`StepRecords`.

    Returns
    -------
    NominalRun
        What :meth:`SolveKernel.start`'s loop with its check per step gives, to the bit.
    """
    loop = _Loop(kern, x0, capacity)
    code = loop.first_solve()
    if code:  # infeasible at once (about half the starts of a map): nothing more to set up
        return loop.result(0, False, code, row)
    k0, check_each, solved = 0, False, True
    while True:
        end, converged, code = loop.steps(k0, tol, check_each, solved)
        solved = False
        if not check_each:
            k_bad, bad_code = loop.first_failed_check(end)
            if k_bad is not None:
                loop.cut_back(k_bad, bad_code)
                return loop.result(k_bad, False, bad_code, row)
        if code is None:  # the guard stopped the deferred run: go on, checked per step
            k0, check_each = end, True
            continue
        return loop.result(end, converged, code, row)


class _Loop:
    """The buffers of one loop and its steps (one object per loop, no closures per step)."""

    def __init__(self, kern, x0: np.ndarray, capacity: int):
        self.kern = kern
        n, np_, vl = kern.n_x, kern._n_p, kern._v_len
        W, buf = kern._W, kern._buf
        bound = divergence_bound(x0)
        kern._bound = bound
        kern._CL[kern._r :, 0] = -bound
        kern.x[:] = x0
        self.ref_flat = None if kern.plain else kern._loop_params(capacity)
        np.dot(kern._K1, W[:np_], out=buf[n + vl :])
        # W of every step after its solve: the kernel's rows, kept across loops (a fresh array
        # of a loop's capacity costs an mmap and its page faults each loop)
        self.wrec = kern._loop_rows
        self.stage: list = []
        self.times: list = []
        self.iters: list = []
        self.fvals: list = []
        self.capacity = capacity

    # ------------------------------------------------------------------ the steps
    def first_solve(self) -> int:
        """The solve at ``x(0)`` (step 0 of :meth:`steps`, on its own); its code."""
        kern = self.kern
        t0 = time.perf_counter()
        code, fval, it, _ = kern._run()
        self.times.append(time.perf_counter() - t0)
        self.iters.append(it)
        if code:
            if kern._diverged():
                code = DIVERGED
            fval = 0.0
            kern.backend.reset()  # no warm start from a failed solve
        self.fvals.append(fval)
        return code

    def steps(
        self, k0: int, tol: float, check_each: bool, solved: bool = False
    ) -> tuple[int, bool, int | None]:
        """Steps from ``k0``: ``(end, converged, code)``.

        ``solved``: step ``k0``'s solve is done (:meth:`first_solve`).  ``end`` is the number
        of applied steps; ``code`` is 0 (converged or ``max_steps``), the failure code of the
        solve at step ``end``, or ``None`` when the guard stopped the run.
        """
        kern = self.kern
        W, x = kern._W, kern.x
        run, diverged = kern._run, kern._diverged
        parts = kern._run_parts  # the bound call inline (DAQP): one Python call less a step
        if check_each:
            run, parts = _checked(run, kern._check_loop), None
        inline = parts is not None
        if inline:
            upd, args, slv, other = parts
        z = kern.U
        dot, perf = np.dot, time.perf_counter
        SA, w1, sa_out, v, Lv, xp, u = kern._step_views()
        up, nup, rho, nr = kern.u_prev, kern._n_up, kern.rho, kern._n_rho
        ref_flat, block = self.ref_flat, kern.layout.block
        moves = not kern.plain
        wrec = self.wrec
        add_stage, add_time = self.stage.append, self.times.append
        add_iter, add_fval = self.iters.append, self.fvals.append
        guard = np.inf if check_each else GUARD  # checked per step: only a NaN stops a pass
        first, cap = k0, self.capacity
        while True:
            stop = min(cap, wrec.shape[0])
            for k in range(first, stop):
                if solved:
                    solved = False
                else:
                    if inline:
                        t0 = perf()
                        upd(*args)
                        xs, fval, flag, info = slv()
                        if flag == 1:
                            z[:] = xs
                            add_time(perf() - t0)
                            code, it = 0, info["iterations"]
                        else:
                            code, fval, it, _ = other(xs, fval, flag, info)
                            add_time(perf() - t0)
                    else:
                        t0 = perf()
                        code, fval, it, _ = run()
                        add_time(perf() - t0)
                    add_iter(it)
                    if code:
                        # a failed check at a state beyond the bound is DIVERGED too (its rows)
                        if diverged():
                            code = DIVERGED
                        add_fval(0.0)
                        kern.backend.reset()  # no warm start from a failed solve
                        return k, False, code
                    add_fval(fval)  # None where the solver reports no value (not read then)
                dot(SA, w1, out=sa_out)
                lk = v.dot(Lv)
                wrec[k] = W
                add_stage(lk)
                x[:] = xp
                if moves:
                    if nup:
                        up[:] = u
                    if ref_flat is not None:
                        rho[:] = ref_flat[(k + 1) * block : (k + 1) * block + nr]
                if lk <= tol:
                    return k + 1, True, 0
                if not lk <= guard:  # the caller checks, then goes on from k + 1
                    return k + 1, False, None
            if stop >= cap:
                return cap, False, 0
            wrec = self._grow(stop)
            first = stop

    def _grow(self, rows: int) -> np.ndarray:
        """Twice the rows (at most the capacity), the first ``rows`` copied; kept up to KEEP_ROWS."""
        old = self.wrec
        new = np.empty((min(2 * old.shape[0], self.capacity), old.shape[1]))
        new[:rows] = old[:rows]
        if new.shape[0] <= KEEP_ROWS:
            self.kern._loop_rows = new
        self.wrec = new
        return new

    # ------------------------------------------------------------------ the deferred check
    def first_failed_check(self, end: int) -> tuple[int | None, int]:
        """The first of the steps ``0 .. end - 1`` whose solution fails the check, and its code."""
        if not end:
            return None, 0
        kern = self.kern
        nr, np_ = kern._n_rho, kern._n_p
        rows = self.wrec[:end]
        Wc = rows[:, nr:]  # the check's vector [1; x; u_prev; z] of each step
        with np.errstate(over="ignore", invalid="ignore"):
            sure = _sure_passes(kern, Wc, rows[:, np_:])
        if sure is None:  # every step
            return None, 0
        undecided = np.flatnonzero(~sure)
        if not undecided.size:
            return None, 0
        W, check = kern._W, kern._check_loop
        keep = W.copy()
        for k in undecided.tolist():
            W[:] = rows[k]
            code = check()
            if code:
                return k, code
        W[:] = keep
        return None, 0

    def cut_back(self, k: int, code: int) -> None:
        """Leave the kernel as the per-step loop leaves it after a failed check at step ``k``."""
        kern = self.kern
        n, m, np_, vl = kern.n_x, kern.n_u, kern._n_p, kern._v_len
        W, buf = kern._W, kern._buf
        if k:  # the buffer of the last applied step: x(k), its stage terms, the data at x(k)
            np.dot(kern._SA, self.wrec[k - 1, : np_ + m], out=buf[: n + vl + kern._data.size])
        W[:] = self.wrec[k]
        del self.stage[k:], self.times[k + 1 :], self.iters[k + 1 :], self.fvals[k:]
        self.fvals.append(0.0)
        kern.backend.reset()

    def result(self, T: int, converged: bool, code: int, row: bool = False) -> NominalRun:
        kern = self.kern
        state = kern.x.copy() if code else None
        if row and kern.plain and kern.backend.reports_fval:
            return NominalRun(self._row(T), T, converged, code, state)
        np_, nu, nv = kern._n_p, kern.qp.n_inputs, kern.n_var
        wrec = self.wrec
        rec = wrec[:, 1 : 1 + kern.n_x + kern.n_u] if kern.plain else wrec[:, : np_ + kern.n_u]
        sols = None if kern.backend.reports_fval else wrec[:, np_:]
        srec = wrec[:, np_ + nu :] if nv > nu else None
        codes = np.zeros(T, dtype=np.int8)  # every applied step solved (no shifted steps)
        records = kern._records(
            T, rec, self.stage, self.times, self.iters, codes, self.fvals, sols, srec
        )
        if row:
            records = LoopRow(
                records.states,
                records.inputs,
                records.stage_costs,
                records.value0,
                sum(self.iters[:T]),
                sum(self.times[:T]),
            )
        return NominalRun(records, T, converged, code, state)

    def _row(self, T: int) -> LoopRow:
        """The :class:`LoopRow` of a plain loop on a solver that reports its objective.

        ``value0`` is the first entry of the values :meth:`SolveKernel._records` forms (the
        same products: the value of one step is not formed on its own, which might round
        differently).
        """
        kern = self.kern
        n, m = kern.n_x, kern.n_u
        if not T:  # infeasible at once (about half the starts of a map)
            return LoopRow(kern.x[None, :].copy(), np.empty((0, m)), np.empty(0), None, 0, 0.0)
        X = np.empty((T + 1, n))
        X[:T] = self.wrec[:T, 1 : 1 + n]
        X[T] = kern.x
        # entry 0 of _fval_values (every applied step solved: its branch without masks), whose
        # sum is per entry; the products over all T rows as there (one row alone might round
        # differently)
        Xs = X[:T]
        value0 = float(self.fvals[0]) + float(np.einsum("ij,ij->i", Xs @ kern.qp.Y, Xs)[0])
        return LoopRow(
            X,
            self.wrec[:T, 1 + n : 1 + n + m].copy(),
            np.array(self.stage[:T], dtype=float),
            value0,
            sum(self.iters[:T]),
            sum(self.times[:T]),
        )


def _checked(run, check):
    """``run`` followed by the per-step check of its solution (the loop's ``solve`` of before)."""

    def run_checked():
        code, fval, it, text = run()
        if code == 0:
            code = check()
        return code, fval, it, text

    return run_checked


def _sure_passes(kern, Wc: np.ndarray, Z: np.ndarray) -> np.ndarray | None:
    """Per step (row of ``Wc``, its solution ``Z``): the per-step check passes for certain.

    ``False`` leaves the decision to the per-step check; ``None``: every step passes.  The
    common case (every step passes with room to spare) costs one product and three reductions
    over whole arrays; only when a test on those fails are the rows looked at one by one.
    """
    n, r = kern.n_x, kern._r
    A = np.abs(Wc)
    w_all = float(A.max())
    if not w_all < np.inf:  # a NaN or an infinity somewhere: per step
        sure = A.max(axis=1) < np.inf
        if sure.any():  # the finite steps on their own (the others are left to the check)
            finite = _sure_passes(kern, np.where(sure[:, None], Wc, 0.0), Z)
            if finite is not None:
                sure &= finite
        return sure
    # the divergence rows +-x_i - bound: two nonzero terms, one rounding in any order, so their
    # largest is fl(|x|_inf - bound), at most fl(w_all - bound) (rounding is monotone)
    div = None
    if not w_all - kern._bound <= CHECK_TOL:
        div = A[:, 1 : 1 + n].max(axis=1) - kern._bound <= CHECK_TOL
    rows = None
    if r:
        # |a'w computed in any order - a'w| <= gamma_n |w|_inf |a|_1 (Higham, eq. 3.5); first
        # with the largest |w|_inf of all steps, then with each step's own
        m_terms = Wc.shape[1] + 2
        per_w = 4.0 * m_terms * _EPS / (1.0 - m_terms * _EPS) * kern._c1
        R = Wc @ kern._C.T
        if not float(R.max()) + (per_w * w_all + 1e-300) <= CHECK_TOL:
            rows = R.max(axis=1) + (per_w * A.max(axis=1) + 1e-300) <= CHECK_TOL
    box = None
    has_box, uniform, hi, lo = kern._box
    inner = kern._box_inner  # |z| within it: inside the box
    if has_box and not w_all <= inner:
        z0 = Wc.shape[1] - Z.shape[1]  # Z's columns in Wc
        if not (Z.size == 0 or float(A[:, z0:].max()) <= inner):
            if uniform:
                box = (Z <= hi).all(axis=1) & (Z >= lo).all(axis=1)
            else:
                box = ((Z - hi) <= 0.0).all(axis=1) & ((lo - Z) <= 0.0).all(axis=1)
    parts = [p for p in (div, rows, box) if p is not None]
    if not parts:
        return None
    sure = parts[0]
    for p in parts[1:]:
        sure = sure & p
    return sure
