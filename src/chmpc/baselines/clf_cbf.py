"""The CLF-CBF programs, hard and relaxed, solved as SOCPs with Clarabel."""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp

from chmpc._validation import as_scalar
from chmpc.baselines.cbf_filter import _one_step_rows, lqr_gain
from chmpc.control.solution import Solution
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = ["CLFCBFQP"]


class CLFCBFQP:
    """Discrete-time CLF-CBF program (hard or relaxed), solved by Clarabel.

    ``min u'Ru (+ slack_weight * delta)`` subject to
    ``V(Ax + Bu) <= (1 - lam) V(x) (+ delta)``, ``delta >= 0``, every CBF condition on ``x+``,
    the input limits and (by default) the state polytopes on ``x+``.

    Parameters
    ----------
    system, cost, constraints
        As for the MPC; ``V(x) = x'Px`` solves the DARE of ``(A, B, Q, R)``.
    lam : float
        CLF decrease rate, ``0 < lam <= 1`` (default 0.1).
    relaxed : bool
        Add the slack ``delta`` (default False: the hard form, infeasible when the CLF and CBF
        conditions are incompatible).
    slack_weight : float
        Weight of the linear slack penalty ``slack_weight * delta`` in the relaxed form
        (default 1e3). A linear (exact) penalty scales like ``u'Ru`` near the origin, so the
        slack stays zero wherever the hard form is feasible and the weight is large enough; a
        quadratic penalty would let the slack take over near the origin and stall the loop.
    include_state_constraints : bool
        Impose the state polytopes on the successor state (default True).
    """

    solver = "clarabel"

    def __init__(
        self,
        system: LinearSystem,
        cost: QuadraticCost,
        constraints: Constraints | None = None,
        lam: float = 0.1,
        relaxed: bool = False,
        slack_weight: float = 1e3,
        include_state_constraints: bool = True,
    ):
        self.system, self.cost = system, cost
        self.constraints = constraints if constraints is not None else Constraints()
        self.constraints.check_dimensions(system.n_x, system.n_u)
        lam = as_scalar("lam", lam)
        if not 0.0 < lam <= 1.0:
            raise ConfigurationError(
                f"lam: the CLF decrease rate must satisfy 0 < lam <= 1, got {lam}"
            )
        slack_weight = as_scalar("slack_weight", slack_weight)
        if slack_weight <= 0:
            raise ConfigurationError(f"slack_weight: must be positive, got {slack_weight}")
        self.lam, self.relaxed, self.slack_weight = lam, bool(relaxed), slack_weight
        self.name = "CLF-CBF QP (relaxed)" if relaxed else "CLF-CBF QP (hard)"
        self.N = 1
        self.M = 1
        _, self.P = lqr_gain(system, cost)
        self._L = np.linalg.cholesky(self.P + 1e-14 * np.eye(system.n_x))  # P = L L'
        self._G, self._w, self._E = _one_step_rows(
            system, self.constraints, include_state_constraints
        )
        n, m = system.n_x, system.n_u
        self._nv = m + (1 if relaxed else 0)
        Pobj = np.zeros((self._nv, self._nv))
        Pobj[:m, :m] = 2.0 * cost.R
        self._Pobj = sp.csc_matrix(Pobj)
        self._q = np.zeros(self._nv)
        if relaxed:  # exact (linear) penalty: delta = 0 whenever the hard form is feasible and
            self._q[m] = slack_weight  # the weight exceeds the CLF condition's multiplier
        # Non-negative rows: G u <= w + E x ; input box ; -delta <= 0
        lin_A, lin_b0, lin_E = [], [], []
        if self._G.shape[0]:
            lin_A.append(np.hstack([self._G, np.zeros((self._G.shape[0], self._nv - m))]))
            lin_b0.append(self._w)
            lin_E.append(self._E)
        box = self.constraints.inputs
        if box is not None:
            for sign, bound in ((1.0, box.upper), (-1.0, -box.lower)):
                fin = np.isfinite(bound)
                rows = np.zeros((int(fin.sum()), self._nv))
                rows[np.arange(fin.sum()), np.flatnonzero(fin)] = sign
                lin_A.append(rows)
                lin_b0.append(bound[fin])
                lin_E.append(np.zeros((rows.shape[0], n)))
        if relaxed:
            row = np.zeros((1, self._nv))
            row[0, m] = -1.0
            lin_A.append(row)
            lin_b0.append(np.zeros(1))
            lin_E.append(np.zeros((1, n)))
        self._linA = np.vstack(lin_A) if lin_A else np.zeros((0, self._nv))
        self._linb0 = np.concatenate(lin_b0) if lin_b0 else np.zeros(0)
        self._linE = np.vstack(lin_E) if lin_E else np.zeros((0, n))
        # Second-order cone: s = [(tau+1)/2, L'(Ax+Bu), (tau-1)/2], tau = (1-lam)V(x) + delta
        LtB = self._L.T @ system.B
        soc = np.zeros((n + 2, self._nv))
        soc[1 : n + 1, :m] = -LtB
        if relaxed:
            soc[0, m] = -0.5
            soc[n + 1, m] = -0.5
        self._socA = soc
        self._A = sp.csc_matrix(np.vstack([self._linA, soc]))
        import clarabel

        self._clarabel = clarabel
        self._cones = (
            [clarabel.NonnegativeConeT(self._linA.shape[0])] if self._linA.shape[0] else []
        ) + [clarabel.SecondOrderConeT(n + 2)]
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.tol_gap_abs = self._settings.tol_gap_rel = 1e-9
        self._settings.tol_feas = 1e-9

    def clf(self, x) -> float:
        """The CLF value ``V(x) = x'Px``."""
        x = np.asarray(x, dtype=float)
        return float(x @ self.P @ x)

    def _violation(self, z: np.ndarray, b: np.ndarray) -> float:
        """Largest violation of the program's constraints by ``z`` (<= 0 when feasible)."""
        if not np.isfinite(z).all():
            return np.inf
        s = b - self._A @ z
        k = self._linA.shape[0]
        lin = float(-s[:k].min()) if k else -np.inf
        cone = float(np.linalg.norm(s[k + 1 :]) - s[k])
        return max(lin, cone)

    def solve(self, x) -> Solution:
        """Solve the CLF-CBF program at state ``x``."""
        x = self.system.check_state(x, "x")
        t0 = time.perf_counter()
        m = self.system.n_u
        Vx = self.clf(x)
        # The program is homogeneous: with x = s xs, u = s us, delta = s^2 ds (s = sqrt(V(x)))
        # every constraint and the objective scale exactly, so solve at V(xs) = 1, where
        # Clarabel's absolute tolerances mean the same thing at every distance from the origin.
        scale = math.sqrt(Vx) if Vx > 1e-300 else 1.0
        xs = x / scale
        tau0 = (1.0 - self.lam) * (Vx / scale**2)
        b = np.concatenate(
            [
                self._linb0 / scale + self._linE @ xs,
                [(tau0 + 1.0) / 2.0],
                self._L.T @ self.system.A @ xs,
                [(tau0 - 1.0) / 2.0],
            ]
        )
        res = self._clarabel.DefaultSolver(
            self._Pobj, self._q, self._A, b, self._cones, self._settings
        ).solve()
        st = str(res.status)
        S = self._clarabel.SolverStatus
        z = np.array(res.x, dtype=float)
        if res.status in (S.Solved, S.AlmostSolved) and self._violation(z, b) <= 1e-7:
            status = SolveStatus.OPTIMAL
        elif res.status in (S.PrimalInfeasible, S.AlmostPrimalInfeasible):
            status = SolveStatus.INFEASIBLE
        elif res.status == S.MaxIterations:
            status = SolveStatus.MAX_ITER
        else:
            status = SolveStatus.NUMERICAL_ERROR
        if status is not SolveStatus.OPTIMAL or not np.isfinite(z).all():
            status = status if status is not SolveStatus.OPTIMAL else SolveStatus.NUMERICAL_ERROR
            # incompatible = infeasible although the CBF and input constraints alone are not
            incompatible = (
                status is SolveStatus.INFEASIBLE and not self.relaxed and self._linear_feasible(b)
            )
            return Solution(
                status,
                None,
                None,
                None,
                None,
                int(res.iterations),
                time.perf_counter() - t0,
                self.solver,
                f"clarabel {st}",
                {"clf_cbf_incompatible": incompatible},
            )
        u = scale * z[:m]
        slack = scale**2 * float(max(z[m], 0.0)) if self.relaxed else 0.0
        info = {"slack": slack, "relaxed": bool(self.relaxed and z[m] > 1e-7 * tau0 + 1e-14)}
        return Solution(
            SolveStatus.OPTIMAL,
            u,
            u[None, :],
            np.vstack([x, self.system.step(x, u)]),
            scale**2 * float(res.obj_val),
            int(res.iterations),
            time.perf_counter() - t0,
            self.solver,
            f"clarabel {st}",
            info,
        )

    def _linear_feasible(self, b: np.ndarray) -> bool:
        """Whether the linear rows alone (CBFs, inputs, state polytopes) are feasible at ``b``."""
        k = self._linA.shape[0]
        if k == 0:
            return True
        m = self.system.n_u
        res = self._clarabel.DefaultSolver(
            sp.csc_matrix(self._Pobj[:m, :m]),
            np.zeros(m),
            sp.csc_matrix(self._linA[:, :m]),
            b[:k],
            [self._clarabel.NonnegativeConeT(k)],
            self._settings,
        ).solve()
        return res.status in (
            self._clarabel.SolverStatus.Solved,
            self._clarabel.SolverStatus.AlmostSolved,
        )
