"""What every MPC controller of chmpc provides.

:class:`Controller` is what :func:`chmpc.simulation.simulate` needs of any controller (the
baselines satisfy it too); :class:`MPCControllerBase` holds what the linear and the nonlinear
constraint-horizon MPC share.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chmpc.control.solution import PlanBatch, SolveBatch
from chmpc.control.status import SolveStatus
from chmpc.errors import InfeasibleError

__all__ = ["MPCControllerBase"]


class MPCControllerBase:
    """What every MPC controller of chmpc shares (linear and nonlinear).

    Accessors of its ``problem`` (``system``, ``cost``, ``constraints``, ``N``, ``M``),
    ``controller(x)``: the first input, or :class:`InfeasibleError` when there is none, and
    :meth:`solve_many` (one :meth:`solve` per state here; the linear MPC has a lean one).
    """

    @property
    def system(self) -> Any:
        """The controlled system."""
        return self.problem.system

    @property
    def cost(self) -> Any:
        """The stage cost."""
        return self.problem.cost

    @property
    def constraints(self) -> Any:
        """The constraints."""
        return self.problem.constraints

    @property
    def N(self) -> int:
        """Prediction horizon."""
        return self.problem.N

    @property
    def M(self) -> int:
        """Constraint horizon."""
        return self.problem.M

    def __call__(self, x) -> np.ndarray:
        """Return the first input ``mu_N(x)``; raise :class:`InfeasibleError` if there is none."""
        sol = self.solve(x)
        if not sol.ok:
            raise InfeasibleError(
                f"{self.name}: problem not solved at x ="
                f" {np.array2string(np.asarray(x, float), precision=4)}: {sol.status} ({sol.raw_status})",
                state=np.asarray(x, float),
                status=str(sol.status),
            )
        return sol.u

    def solve_many(self, states, *, timed: bool = True) -> SolveBatch:
        """Solve at each row of ``states`` (K, n) in order (warm starts follow that order).

        ``timed`` is accepted for the signature every controller shares: one solve per state
        here always records its time (the lean linear path leaves the clocks out with
        ``timed=False``).

        Returns
        -------
        SolveBatch
            Statuses, ``V_N``, first inputs (NaN where not optimal), iterations, solve times.
        """
        X = np.asarray(states, dtype=float)
        K, m = X.shape[0], self.problem.n_u
        value, u = np.full(K, np.nan), np.full((K, m), np.nan)
        its, times, status = np.zeros(K, dtype=int), np.zeros(K), []
        for k in range(K):
            sol = self.solve(X[k])
            status.append(sol.status)
            its[k], times[k] = sol.iterations, sol.solve_time
            if sol.status is SolveStatus.OPTIMAL:
                value[k], u[k] = sol.value, sol.u
        return SolveBatch(tuple(status), value, u, its, times)

    def plan_many(self, states) -> PlanBatch:
        """The optimal plan (inputs and predicted states) at each row of ``states``, in order.

        Returns
        -------
        PlanBatch
        """
        X = np.asarray(states, dtype=float)
        K, N, m, n = X.shape[0], self.problem.N, self.problem.n_u, self.problem.n_x
        value = np.full(K, np.nan)
        inputs, pred = np.full((K, N, m), np.nan), np.full((K, N + 1, n), np.nan)
        status = []
        for k in range(K):
            sol = self.solve(X[k])
            status.append(sol.status)
            if sol.status is SolveStatus.OPTIMAL:
                value[k], inputs[k], pred[k] = sol.value, sol.inputs, sol.states
        return PlanBatch(tuple(status), value, inputs, pred)
