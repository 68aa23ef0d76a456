"""DAQP (dual active-set) on the condensed QP: the default backend.

Its workspace is set up once; a solve updates only the linear term and the right-hand sides,
and the previous working set is the warm start.
"""

from __future__ import annotations

import numpy as np

from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import _BIG, BackendResult, _CondensedBackend, _integer, _real

__all__ = ["DAQPBackend"]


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
        """Solve at the measured state ``x0`` (warm-started); see :meth:`Backend.solve`."""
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
