"""Lean batches of several plain kernels, one after the other, with one solution check for all.

A certificate's proof set solves the same states' successors with one tail controller per
horizon (:func:`chmpc.certificates.proof_set._numerators_plain`): nine batches of 33 rows on
``paper-certificate``.  Each batch alone (:meth:`~chmpc.linear.kernel.SolveKernel.lean_many`)
pays its own solution check, whose product and reductions cost about as much as a tenth of its
solves.  A :class:`LeanGroup` runs the batches of its kernels with the same data products and
the same solver calls, and checks every solution of all of them with one stacked product
``Zs @ Fs`` (the checks' fast-test blocks padded with zeros to one shape,
:attr:`~chmpc.linear.check.CondensedCheck.F`) and whole-array reductions; only where that fast
test fails does a batch get its own exact check
(:meth:`~chmpc.linear.kernel.SolveKernel._checked_codes`), so that a failed row's code is the
one the batch alone would give.

The group is built once for a tuple of kernels (kept by the caller, see
:meth:`chmpc.certificates.value_functions.ValueFunctionEvaluator.kept_value`); it holds the
stacked blocks and its buffers.  Like a kernel, it serves one call at a time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from chmpc.linear.row_buffers import MAX_ROWS, row_buffer

__all__ = ["WASTE_PER_BATCH", "LeanGroup"]

#: The multiply-adds of padding a batch may bring into the stacked product (over
#: ``MAX_ROWS`` rows): about what the calls of its own check cost (15-25 us on a 2-core EPYC).
#: Horizons of very different sizes (long tails beside short ones) are checked batch by batch.
WASTE_PER_BATCH = 100_000


class LeanGroup:
    """The lean batches of ``kernels`` with one stacked solution check (see the module docstring).

    Build it with :meth:`of`, which answers ``None`` where a kernel has no lean batch that
    splits its values (:attr:`~chmpc.linear.kernel.SolveKernel.splits_values`) or the padding
    would cost more than it saves (:data:`WASTE_PER_BATCH`).
    """

    def __init__(self, kernels: Sequence) -> None:
        self.kernels = tuple(kernels)
        checks = [k.backend.check for k in self.kernels]
        n = self.kernels[0].n_x
        parts = [c._parts(n) for c in checks]  # Fz (nv, r) of each check
        J = len(parts)
        nv = max(p[0].shape[0] for p in parts)
        r = max(p[0].shape[1] for p in parts)
        self._nv = [p[0].shape[0] for p in parts]
        self._r = [p[0].shape[1] for p in parts]
        self._Fs = np.zeros((J, nv, r))
        for j, p in enumerate(parts):
            self._Fs[j, : self._nv[j], : self._r[j]] = p[0]
        # the box's thresholds where every check has the same uniform box (or none): padded
        # entries hold a value inside it, so that they pass; otherwise no stacked box test
        boxes = {(c.has_box, c.uniform, float(np.min(c.hi)), float(np.max(c.lo))) for c in checks}
        self._box: tuple[float, float] | None = None
        self._stacked_box = len(boxes) == 1 and all(c.uniform for c in checks)
        fill = 0.0
        if self._stacked_box and checks[0].has_box:
            self._box = (checks[0].hi, checks[0].lo)
            hi, lo = self._box
            fill = min(max(0.0, lo), hi)
        self._fill = fill
        self._rows = 0  # the buffers' rows, grown to the largest batch run so far
        self._buffers(1)

    def _buffers(self, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stacked solutions, check parts in ``q`` and residuals for ``K`` rows per batch.

        Padded entries keep their values (solutions: a value inside the box; parts in ``q``:
        0), so that they pass the fast test.
        """
        if K > self._rows:
            J, nv, r = self._Fs.shape
            rows = min(MAX_ROWS, max(K, 2 * self._rows))
            self._Zs = np.full((J, rows, nv), self._fill)
            self._Rq = np.zeros((J, rows, r))
            self._R = np.empty((J, rows, r))
            self._rows = rows
        return self._Zs[:, :K], self._Rq[:, :K], self._R[:, :K]

    @classmethod
    def of(cls, kernels: Sequence) -> LeanGroup | None:
        """A group of ``kernels``, or ``None`` where one has no lean batch that splits its values.

        Every kernel must be plain (``theta = [1; x]``) over the same state, with a solver
        loop over kept row buffers (:meth:`~chmpc.linear.backends.daqp.DAQPBackend.bind_rows`).
        """
        if not kernels or any(k is None or not k.splits_values for k in kernels):
            return None
        if any(k._run_rows is None for k in kernels):
            return None
        if len({k.n_x for k in kernels}) != 1 or not all(k.n_var for k in kernels):
            return None
        shapes = [k.backend.check._parts(k.n_x)[0].shape for k in kernels]
        padded = len(shapes) * max(a for a, _ in shapes) * max(b for _, b in shapes)
        if MAX_ROWS * (padded - sum(a * b for a, b in shapes)) > WASTE_PER_BATCH * len(shapes):
            return None  # the padded product would cost more than the calls it saves
        return cls(kernels)

    def run(
        self,
        P: np.ndarray,
        X: np.ndarray,
        YX: np.ndarray,
        fvals: np.ndarray,
        U0: np.ndarray | None = None,
    ) -> list:
        """Solve batch ``j`` with kernel ``j`` at the rows ``P[j] = [1; X[j]]``; check all at once.

        ``P`` (J, K, 1 + n), ``X`` (J, K, n) with ``K <= MAX_ROWS``; ``Y x`` of each row goes to
        ``YX`` (J, K, n) and the solver's objective values to ``fvals`` (J, K) (NaN where a solve
        failed or its solution failed the check), as
        :meth:`~chmpc.linear.kernel.SolveKernel.lean_many` with ``yx_out`` gives them, bit for
        bit; ``U0`` (J, K, m), where given, gets each solution's first input (NaN where it
        failed).  Returns the codes of each batch (``None`` where all of it passed).  NumPy's
        invalid-value warnings silenced by the caller.
        """
        J, K = P.shape[0], P.shape[1]
        if J != len(self.kernels) or K > MAX_ROWS:
            raise ValueError(
                f"LeanGroup.run: one batch per kernel ({len(self.kernels)}) of at most"
                f" {MAX_ROWS} rows, got {J} of {K}"
            )
        Zs, Rq, R = self._buffers(K)
        solver_codes: list = []
        for j, kern in enumerate(self.kernels):
            d, e = kern._data.size, kern._K1.shape[0]
            buf = row_buffer(kern._K1x.shape[1], kern.backend._m, d)
            D = np.matmul(P[j], kern._K1x, out=buf.data[:K])
            codes, fvals[j], Z, _, _ = kern._run_rows(
                D[:, :d], False, False, (buf.f_rows[:K], buf.bupper_rows[:K])
            )
            solver_codes.append(codes)
            Zs[j, :, : self._nv[j]] = Z
            if U0 is not None:
                U0[j] = Z[:, : U0.shape[2]]
            Rq[j, :, : self._r[j]] = D[:, e:]
            YX[j] = D[:, d:e]
        if all(c is None for c in solver_codes):  # every solve optimal: the stacked fast test
            np.matmul(Zs, self._Fs, out=R)
            R += Rq
            if R.max() <= 0.0 and self._box_holds(Zs):
                return solver_codes  # every solution within the check
        out = []
        for j, kern in enumerate(self.kernels):  # the batch's own check, as lean_many's
            Z = Zs[j, :, : self._nv[j]]
            Rqj = Rq[j, :, : self._r[j]]
            codes = kern._checked_codes(solver_codes[j], Rqj, X[j], Z, False)
            if codes is not None:
                bad = codes != 0
                fvals[j, bad] = np.nan
                if U0 is not None:
                    U0[j, bad] = np.nan
            out.append(codes)
        return out

    def _box_holds(self, Zs: np.ndarray) -> bool:
        """Whether every entry of ``Zs`` is within the common box's thresholds (NaN: not)."""
        if not self._stacked_box:
            return False
        if self._box is None:
            return True
        hi, lo = self._box
        return bool(Zs.max() <= hi and Zs.min() >= lo)
