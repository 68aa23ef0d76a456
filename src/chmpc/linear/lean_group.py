"""Lean batches of several plain kernels: one data product and one solution check for all.

A certificate's proof set solves the same states' successors with one tail controller per
horizon (:func:`chmpc.certificates.proof_set._numerators_plain`): nine batches of 33 rows on
``paper-certificate``; a value table solves one state with every tail
(:meth:`chmpc.certificates.value_functions.ValueFunctionEvaluator.evaluate`).  Each batch alone
(:meth:`~chmpc.linear.kernel.SolveKernel.lean_many`) pays its own data product and its own
solution check, whose product and reductions cost about as much as a tenth of its solves.  A
:class:`LeanGroup` forms the data of every batch with one stacked product (the kernels' data
maps padded with zeros to one width: the same numbers, each a dot product of the same
length), hands each row to its kernel's solver loop as before, and checks every solution of
all batches with one stacked product ``Zs @ Fs`` (the checks' fast-test blocks,
:attr:`~chmpc.linear.check.CondensedCheck.F`, padded with zeros to one shape) and
whole-array reductions; only where that fast test fails does a batch get its own exact check
(:meth:`~chmpc.linear.kernel.SolveKernel._checked_codes`), so that a failed row's code is the
one the batch alone would give.

The group is built once for a tuple of kernels and kept by the caller
(:meth:`chmpc.certificates.value_functions.ValueFunctionEvaluator.lean_group`); it holds the
stacked blocks and its buffers, grown to the largest batch it ran.  Like a kernel, it serves
one call at a time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from chmpc.linear.row_buffers import MAX_ROWS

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
        # the data products of all batches in one: row j of batch k is
        # [data_j (d_j) | 0 .. | Y x (n) at Wd | the check's part in q (r_j) at Wd + n | 0 ..]
        self._d = [k._data.size for k in self.kernels]
        self._m = [k.backend._m for k in self.kernels]
        self._Wd = Wd = max(self._d)
        self._K1s = np.zeros((J, 1 + n, Wd + n + r))
        for j, k in enumerate(self.kernels):
            d, e = self._d[j], k._K1.shape[0]
            self._K1s[j, :, :d] = k._K1x[:, :d]
            self._K1s[j, :, Wd : Wd + n] = k._K1x[:, d:e]
            self._K1s[j, :, Wd + n : Wd + n + self._r[j]] = k._K1x[:, e:]
        self._rows = 0  # the buffers' rows, grown to the largest batch run so far
        self._buffers(1)

    def _buffers(self, K: int) -> tuple[np.ndarray, np.ndarray]:
        """The stacked solutions and residuals for ``K`` rows per batch (grown where needed).

        The data buffer and the views of its rows' ``f`` and ``bupper`` (the solver's loop
        reads them) are made with them.  Padded entries of the solutions keep a value inside
        the box, so that they pass the fast test.
        """
        if K > self._rows:
            J, nv, r = self._Fs.shape
            rows = min(MAX_ROWS, max(K, 2 * self._rows))
            self._Zs = np.full((J, rows, nv), self._fill)
            self._R = np.empty((J, rows, r))
            self._D = np.empty((J, rows, self._K1s.shape[2]))
            self._views = [  # the solver's f and bupper of each row, made once
                (
                    list(self._D[j, :, m : self._d[j]]),
                    list(self._D[j, :, :m]) if m else [None] * rows,
                )
                for j, m in enumerate(self._m)
            ]
            self._rows = rows
        return self._Zs[:, :K], self._R[:, :K]

    @classmethod
    def of(cls, kernels: Sequence) -> LeanGroup | None:
        """A group of ``kernels``, or ``None`` where one has no lean batch that splits its values.

        Every kernel must be plain (``theta = [1; x]``) over the same state, with a solver
        loop over rows of data (:meth:`~chmpc.linear.backends.daqp.DAQPBackend.bind_rows`).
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
        Zs, R = self._buffers(K)
        solver_codes: list = []
        n, Wd = X.shape[2], self._Wd
        D = np.matmul(P, self._K1s, out=self._D[:, :K])  # every batch's data product at once
        for j, kern in enumerate(self.kernels):
            F, BU = self._views[j]
            codes, fvals[j], Z, _, _ = kern._run_rows(None, False, False, (F[:K], BU[:K]))
            solver_codes.append(codes)
            Zs[j, :, : self._nv[j]] = Z
            if U0 is not None:
                U0[j] = Z[:, : U0.shape[2]]
        YX[:] = D[:, :, Wd : Wd + n]
        Rq = D[:, :, Wd + n :]  # padded columns: 0 (finite states)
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
