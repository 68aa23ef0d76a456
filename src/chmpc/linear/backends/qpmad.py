"""qpmad (Goldfarb-Idnani) on the condensed QP, reusing the Hessian's factor.

Optional dependency ``pyqpmad`` (``pip install 'chmpc[qpmad]'``).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import _CondensedBackend, _integer, _real

__all__ = ["QPMADBackend"]


class QPMADBackend(_CondensedBackend):
    """qpmad on the condensed QP, reusing the inverted Cholesky factor of the Hessian.

    Data vector ``[h; Aub]``: the linear term ``Fp theta``, then the upper bounds ``Ep theta``
    of the general rows.  qpmad writes its solution into the buffer it is given (and does not
    read it: it has no primal warm start).
    """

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
        r = qp.n_rows
        self._r = r
        self._G = np.asfortranarray(qp.G) if r else None
        self._Alb = np.full(r, -np.inf) if r else None
        self._lb = None if qp.lb is None else np.ascontiguousarray(qp.lb)
        self._ub = None if qp.ub is None else np.ascontiguousarray(qp.ub)
        # data = data_map @ theta = [h; Aub] with h = Fp theta, Aub = Ep theta
        self.data_map = np.vstack([qp.Fp, qp.Ep])
        self.f_slice = slice(0, qp.n_var)
        self._nv = qp.n_var

    def bind(self, data, z):
        """The solve of qpmad over ``data`` (``[h; Aub]``), writing the solution into ``z``."""
        q, nv = self._q, self._nv
        h, aub = data[:nv], (data[nv:] if self._r else None)
        H, lb, ub, G, alb, params = self._H, self._lb, self._ub, self._G, self._Alb, self._params
        qsolve, n_iter = self._solver.solve, self._solver.get_num_iterations
        ok, max_iter = q.ReturnStatus.OK, q.ReturnStatus.MAXIMAL_NUMBER_OF_ITERATIONS

        def run():
            try:
                ret = qsolve(z, H, h, lb, ub, G, alb, aub, params)
            except RuntimeError as exc:
                msg = str(exc)
                code = 1 if "nfeasib" in msg or "nconsistent" in msg else 3
                z[:] = 0.0
                return code, None, 0, f"qpmad: {msg}"
            if ret == ok:
                return 0, None, n_iter(), "qpmad OK"
            return (2 if ret == max_iter else 3), None, n_iter(), f"qpmad {ret}"

        return run
