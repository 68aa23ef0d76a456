"""What every MPC controller of chmpc provides.

:class:`Controller` is what :func:`chmpc.simulation.simulate` needs of any controller (the
baselines satisfy it too); :class:`MPCControllerBase` holds what the linear and the nonlinear
constraint-horizon MPC share.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chmpc.errors import InfeasibleError

__all__ = ["MPCControllerBase"]


class MPCControllerBase:
    """What every MPC controller of chmpc shares (linear and nonlinear).

    Accessors of its ``problem`` (``system``, ``cost``, ``constraints``, ``N``, ``M``) and
    ``controller(x)``: the first input, or :class:`InfeasibleError` when there is none.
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
