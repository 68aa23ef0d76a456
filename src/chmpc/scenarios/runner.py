"""What every scenario can do: build its controller and simulate its closed loop."""

from __future__ import annotations

from chmpc.errors import ConfigurationError
from chmpc.scenarios.uncertainty import Uncertainty
from chmpc.simulation.closed_loop import simulate
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["ScenarioRunner"]


class ScenarioRunner:
    """The ``simulate`` method shared by every scenario type.

    Needs ``x0``, ``max_steps``, ``tol``, ``on_infeasible``, ``name`` and
    ``controller(N, M, solver)``; ``plant``, ``disturbance``, ``measurement_noise`` and
    ``seed`` are used where the scenario has them.
    """

    def qp_solver(self, solver: str | None) -> str | None:
        """The QP solver a controller of this scenario gets for the argument ``solver``.

        ``solver`` when given; else the scenario's own where it names one (``solver_named``);
        else ``None``: chmpc chooses by size (:func:`chmpc.linear.sizes.choose_solver`).
        """
        if solver is None and getattr(self, "solver_named", True):
            return self.solver
        return solver

    def simulate(
        self,
        N: int | None = None,
        M: int | None = None,
        *,
        solver: str | None = None,
        max_steps: int | None = None,
        x0=None,
        on_infeasible: str | None = None,
        seed: int | None = None,
        nominal: bool = False,
        controller=None,
    ) -> ClosedLoopResult:
        """Run the scenario's closed loop (arguments override the scenario's settings).

        ``seed`` overrides the scenario's seed; ``nominal=True`` leaves out the scenario's
        plant, disturbance and measurement noise (the nominal loop, which the certificates
        speak about).  ``controller``: one built by :meth:`controller` already (then ``N``,
        ``M`` and ``solver`` are its own).
        """
        start = self.x0 if x0 is None else x0
        if start is None:
            raise ConfigurationError(f"x0: scenario '{self.name}' gives no initial state; pass x0")
        extra = {} if nominal else self.uncertainty(seed)
        return simulate(
            controller if controller is not None else self.controller(N, M, solver),
            start,
            max_steps=self.max_steps if max_steps is None else max_steps,
            tol=self.tol,
            on_infeasible=on_infeasible or self.on_infeasible,
            **extra,
        )

    def uncertainty(self, seed: int | None = None) -> dict:
        """The scenario's ``plant``, ``disturbance``, ``measurement_noise`` and ``seed``.

        As keyword arguments of :func:`~chmpc.simulation.simulate` (``seed`` overrides the
        scenario's); empty for a scenario that states none of them.
        """
        unc = Uncertainty(
            getattr(self, "plant", None),
            getattr(self, "disturbance", None),
            getattr(self, "measurement_noise", None),
        )
        return unc.simulate_kwargs(getattr(self, "seed", None) if seed is None else seed)
