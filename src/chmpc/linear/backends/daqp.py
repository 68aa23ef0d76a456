"""DAQP (dual active-set) on the condensed QP: the default backend.

Its workspace is set up once; a solve updates only the linear term and the right-hand sides,
and the previous working set is the warm start.
"""

from __future__ import annotations

import time

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import _BIG, _CondensedBackend, _integer, _real

__all__ = ["DAQPBackend"]

# DAQP's exit flags -> status codes (chmpc.control.status.STATUS_OF_CODE); others: numerical
_CODE = {1: 0, 2: 0, -1: 1, -4: 2}
_SETUP_ERRORS = {
    -1: "the constraints contradict each other before any state is given (an empty input set?)",
    -5: "the Hessian is not positive definite in floating point (check the scale of Q and R)",
}


class DAQPBackend(_CondensedBackend):
    """DAQP on the condensed QP (see module docstring).

    Data vector ``[bupper; f]``: the upper bounds of the box rows and of the general rows
    (``ub`` and ``Ep theta``), then the linear term ``Fp theta``.
    """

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
    reports_fval = True

    def __init__(self, problem, options=None, qp=None):
        super().__init__(problem, options, qp)
        import daqp

        qp = self.qp
        # DAQP's objective value is off by up to ~1e-6 with the slacks' small quadratic weight
        # (its proximal regularisation): values are then formed from the solution instead
        self.reports_fval = qp.n_var == qp.n_inputs
        nb, r = (0 if qp.lb is None else qp.n_var), qp.n_rows
        nt = qp.layout.size
        self._m = nb + r
        # data = data_map @ theta with data_map = [[ub, 0]; Ep; Fp] (theta = [1; x0] plainly:
        # [[ub, 0]; [w, E]; [0, F]])
        ub = np.zeros(0) if qp.ub is None else np.minimum(qp.ub, _BIG)
        self.data_map = np.vstack([np.hstack([ub[:, None], np.zeros((nb, nt - 1))]), qp.Ep, qp.Fp])
        self.f_slice = slice(self._m, self._m + qp.n_var)
        bl = np.concatenate(
            [np.zeros(0) if qp.lb is None else np.maximum(qp.lb, -_BIG), np.full(r, -_BIG)]
        )
        # General rows that do not depend on U (e.g. a CBF with c B = 0 at step 0) decide
        # feasibility by themselves; DAQP drops all-zero rows, so they are checked per solve
        # (their index in the data vector, offset by the box rows), and left open at set-up,
        # where their constant part alone (theta = [1; 0]) may be negative
        zero = np.all(qp.G == 0.0, axis=1) if r else np.zeros(0, bool)
        self._zero_rows = nb + np.flatnonzero(zero)
        bu0 = self.data_map[: self._m, 0].copy()
        bu0[self._zero_rows] = _BIG
        self._model = daqp.Model()
        flag = self._model.setup(
            np.ascontiguousarray(qp.H), np.zeros(qp.n_var), np.ascontiguousarray(qp.G), bu0, bl
        )
        flag = flag[0] if isinstance(flag, tuple) else flag
        if flag < 0:
            why = _SETUP_ERRORS.get(int(flag), "DAQP could not set the problem up")
            raise ConfigurationError(f"solver 'daqp': {why} (DAQP set-up exit flag {flag})")
        settings = self._model.settings
        settings.update(self.options)
        self._model.settings = settings
        self._sense0 = np.zeros(self._m, dtype=np.int32)

    def bind(self, data, z):
        """DAQP's update + solve over ``data`` (``[bupper; f]``), solution copied into ``z``."""
        if not self.reports_fval:
            run_fval = self._bind_plain(data, z)

            def run_no_fval():
                code, _, it, text = run_fval()
                return code, None, it, text

            return run_no_fval
        return self._bind_plain(data, z)

    def bind_parts(self, data, z):
        """The bound call in parts, for a loop that makes the call inline (or ``None``).

        ``(update, args, solve, other)``: ``update(*args)``, then
        ``x, fval, flag, info = solve()``; with ``flag == 1`` the solution is ``x`` (the caller
        copies it into ``z``) and the iterations ``info["iterations"]``; any other flag goes to
        ``other(x, fval, flag, info)``, which returns ``(code, fval, iterations, text)`` as
        :meth:`bind`'s call does (and copies a solution into ``z``).  ``None`` where the bound
        call does more than this (rows independent of the inputs, values formed from the
        solution).
        """
        return self._parts(data, z) if self._inline else None

    @property
    def _inline(self) -> bool:
        """Whether the bound call is only DAQP's update and solve.

        No rows independent of the inputs to test first, and DAQP's objective value used as
        it is.
        """
        return not self._zero_rows.size and self.reports_fval

    def bind_rows(self):
        """The batch loop over rows of data (see :meth:`_CondensedBackend.bind_rows`), or ``None``.

        Each row's ``bupper`` and ``f`` are handed to DAQP's ``update`` as views of the row
        (DAQP copies them into its own representation), so no row is copied first; the
        solutions are collected and stacked once.  ``None`` where :meth:`bind_parts` is.
        """
        if not self._inline:
            return None
        upd, slv, m = self._model.update, self._model.solve, self._m
        code_of, n_var = _CODE.get, self.qp.n_var

        def loop(D: np.ndarray, timed: bool = True, counts: bool = True, views=None):
            """Solve at each row of ``D``: ``(codes or None, fvals, Z, iterations or None, times or None)``.

            ``views``: ``(f rows, bupper rows)`` of ``D`` made before (a kept buffer's,
            :mod:`chmpc.linear.row_buffers`), else they are made here.
            """
            if views is not None:
                F, BU = views
            else:
                F = D[:, m:]
                BU = D[:, :m] if m else [None] * D.shape[0]  # without rows: no bupper
            out: list = []
            add = out.append
            if timed:
                times: list | None = []
                add_time, perf = times.append, time.perf_counter
                for f, bu in zip(F, BU, strict=True):
                    t0 = perf()
                    upd(None, f, None, bu)
                    add(slv())
                    add_time(perf() - t0)
            else:
                times = None
                for f, bu in zip(F, BU, strict=True):
                    upd(None, f, None, bu)
                    add(slv())
            K = len(out)
            if not K:
                z0 = np.zeros((0, n_var))
                it0 = np.zeros(0, int) if counts else None
                return None, np.zeros(0), z0, it0, np.zeros(0) if timed else None
            xs, fv, flags, infos = zip(*out, strict=True)
            Z = np.concatenate(xs).reshape(K, n_var)  # faster than np.array of the rows
            fvals = np.fromiter(fv, float, K)
            iters = (
                np.fromiter((info.get("iterations", 0) for info in infos), int, K)
                if counts
                else None
            )
            codes = None
            if flags.count(1) != K:  # exit flags other than 1: their codes, no solution
                codes = np.zeros(K, dtype=np.int8)
                for k, flag in enumerate(flags):
                    if flag != 1:
                        codes[k] = code_of(int(flag), 3)
                bad = codes != 0
                Z[bad], fvals[bad] = 0.0, 0.0
            return codes, fvals, Z, iters, None if times is None else np.array(times)

        return loop

    def _parts(self, data, z):
        f_view, bu_view = data[self._m :], data[: self._m]
        code_of = _CODE.get

        def other(x, fval, flag, info):
            flag = int(flag)
            code = code_of(flag, 3)
            if code == 0:
                z[:] = x
                return 0, float(fval), info["iterations"], f"daqp exitflag {flag}"
            return code, None, int(info.get("iterations", 0)), f"daqp exitflag {flag}"

        # update(H, f, A, bupper): without rows pass only f (update indexes bupper[0])
        args = (None, f_view, None, bu_view) if self._m else (None, f_view)
        return self._model.update, args, self._model.solve, other

    def _bind_plain(self, data, z):
        """The bound solve, returning DAQP's objective value."""
        upd, args, slv, other = self._parts(data, z)
        bu_view = data[: self._m]

        def run():
            upd(*args)
            x, fval, flag, info = slv()
            if flag == 1:  # the common case first
                z[:] = x
                return 0, fval, info["iterations"], "daqp exitflag 1"
            return other(x, fval, flag, info)

        if not self._zero_rows.size:
            return run
        zero_rows, neg_tol = self._zero_rows, -float(self.options["primal_tol"])
        text = "a constraint independent of the inputs is violated"

        def run_checked():
            if (bu_view[zero_rows] < neg_tol).any():
                return 1, None, 0, text
            return run()

        return run_checked

    def reset(self) -> None:
        """Clear the working set: the next solve starts cold."""
        if self._m:  # without any constraint there is no working set
            self._model.update(sense=self._sense0.copy())
