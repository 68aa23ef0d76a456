"""What every scenario can do: build its controller and simulate its closed loop."""

from __future__ import annotations

from chmpc.errors import ConfigurationError
from chmpc.simulation.closed_loop import simulate
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["ScenarioRunner"]


class ScenarioRunner:
    """The ``simulate`` method shared by every scenario type.

    Needs ``x0``, ``max_steps``, ``tol``, ``on_infeasible``, ``name`` and
    ``controller(N, M, solver)``.
    """

    def simulate(
        self,
        N: int | None = None,
        M: int | None = None,
        *,
        solver: str | None = None,
        max_steps: int | None = None,
        x0=None,
        on_infeasible: str | None = None,
    ) -> ClosedLoopResult:
        """Run the scenario's closed loop (arguments override the scenario's settings)."""
        start = self.x0 if x0 is None else x0
        if start is None:
            raise ConfigurationError(f"x0: scenario '{self.name}' gives no initial state; pass x0")
        return simulate(
            self.controller(N, M, solver),
            start,
            max_steps=self.max_steps if max_steps is None else max_steps,
            tol=self.tol,
            on_infeasible=on_infeasible or self.on_infeasible,
        )
