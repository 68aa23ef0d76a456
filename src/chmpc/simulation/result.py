"""The result of a simulated closed loop (:class:`ClosedLoopResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import Summary, finite_or_none, short_number
from chmpc.control.status import SolveStatus
from chmpc.simulation.summary import closed_loop_summary

__all__ = ["SAFETY_TOL", "ClosedLoopResult", "deferred_values"]

#: A barrier value ``>= -SAFETY_TOL`` and a state-constraint residual ``<= SAFETY_TOL`` count
#: as satisfied in :attr:`ClosedLoopResult.safe` (the solution check's tolerance at states of
#: order one, so that a nominal loop on its constraints' boundary is safe).
SAFETY_TOL = 1e-6


@dataclass(frozen=True)
class ClosedLoopResult:
    """A simulated closed loop.

    Attributes
    ----------
    states : ndarray (T+1, n)
        ``x(0) .. x(T)``.
    inputs : ndarray (T, m)
        Applied inputs ``u(0) .. u(T-1)``.
    stage_costs : ndarray (T,)
        ``l(x(k), u(k))``.
    J : float
        Closed-loop cost ``sum_k l(x(k), u(k))``.
    statuses : tuple of SolveStatus, length T
        Solver status of each applied step (a non-optimal one means a shifted input).
    shifted : ndarray of bool (T,)
        Steps whose input came from a previous plan.
    values : ndarray (T,)
        ``V_N(x(k))`` where the solve succeeded, NaN where it did not (shifted steps).  A
        closed loop may compute them on first access (:func:`deferred_values`).
    solve_times, iterations : ndarray (T,)
        Per applied step: the solver call's wall time in seconds (on the lean path of
        ``ConstraintHorizonMPC`` the data were formed by the previous step's product) and
        its iterations.
    barrier_values : ndarray (T+1, n_barriers)
        ``h_j(x(k))`` for every barrier of the controller's constraints.
    barrier_names : tuple of str
    min_barrier : float or None
        Smallest barrier value over ``x(0) .. x(T)`` (``None`` without barriers).
    max_state_violation : float or None
        Largest ``H x - h`` over the states and every state polytope (``None`` without).
    converged : bool
        Whether a stage cost fell to ``tol``.
    T : int
        Number of applied steps.
    status : str
        ``"ok"`` (converged), ``"infeasible"`` (stopped where the problem is infeasible),
        ``"solver_failed"`` (stopped on a solve that failed otherwise: an iteration limit, a
        numerical error, a solution that fails chmpc's check; nothing is known about
        feasibility there),
        ``"diverged"`` (stopped at a state beyond the divergence bound, see
        :func:`~chmpc.simulation.simulate`) or ``"max_steps"`` (not converged within the step
        limit).
    open_loop_value : float or None
        ``V_N(x(0))`` (``None`` if the first solve failed).
    failure : dict or None
        When the loop stopped on a failed solve or a diverged state: ``step``, ``state`` and
        ``status`` (the solve's status, or ``"diverged"``).
    controller, solver : str
    N, M : int or None
    tol : float
    step_info : tuple of dict
        Per applied step, the controller's ``Solution.info`` (e.g. slack use); empty dicts
        for controllers that report nothing.
    state_names, input_names : tuple of str
        From the system (``x1 ..``, ``u1 ..`` when it names none).
    outputs : ndarray (T, p) or None
        ``y(k) = C x(k) + D u(k)`` at the applied steps (``None`` without an output model).
    output_names : tuple of str
    reference : ndarray (T, n_r) or None
        The reference ``r(k)`` at each applied step (``None`` without one).
    tracking_error : ndarray (T, n_r) or None
        ``y(k) - r(k)`` (output reference) or ``x(k) - r(k)`` (state reference).
    steady_state : SteadyState or None
        The target pair of a set-point (its ``note`` says when it is not the set-point).
    soft : dict
        Per soft group name: ``slack`` (T,), the largest slack of each step's solution (NaN
        on shifted steps), and ``max_violation``, the largest violation the closed loop
        realised (``<= 0``: kept); see :mod:`chmpc.simulation.features`.
    extras : dict
        E.g. the controller's ``solver_note``.
    measured_states : ndarray (T+1, n) or None
        ``y(k) = x(k) + v(k)``, the states the controller saw (``None`` without measurement
        noise: it saw the true ``states``).  ``states`` are always the true states, and the
        barrier values, violations and :attr:`safe` are measured on them.
    disturbances : ndarray (T, n) or None
        The realisation ``w(0) .. w(T-1)``: ``x(k+1) = f_plant(x(k), u(k)) + w(k)``.
    measurement_noise : ndarray (T+1, n) or None
        The realisation ``v(0) .. v(T)``.
    uncertainty : dict or None
        ``None`` for the nominal closed loop (the controller's own model, no disturbance, no
        measurement noise); else ``plant`` (a description, ``None``: the model),
        ``disturbance`` and ``measurement_noise`` (descriptions or ``None``) and ``seed``.
        The certificates of :mod:`chmpc.certificates` hold for nominal loops only.
    seed : int or None
        The seed of the loop's random draws (``None``: nothing was drawn).
    """

    states: np.ndarray
    inputs: np.ndarray
    stage_costs: np.ndarray
    J: float
    statuses: tuple[SolveStatus, ...]
    shifted: np.ndarray
    values: np.ndarray
    solve_times: np.ndarray
    iterations: np.ndarray
    barrier_values: np.ndarray
    barrier_names: tuple[str, ...]
    min_barrier: float | None
    max_state_violation: float | None
    converged: bool
    T: int
    status: str
    open_loop_value: float | None
    failure: dict | None
    controller: str
    solver: str
    N: int | None
    M: int | None
    tol: float
    step_info: tuple[dict, ...] = ()
    extras: dict = field(default_factory=dict)
    # -- issue 11: names, outputs, tracking, soft groups (chmpc.simulation.features) --
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    outputs: np.ndarray | None = None
    output_names: tuple[str, ...] = ()
    reference: np.ndarray | None = None
    tracking_error: np.ndarray | None = None
    steady_state: Any = None
    soft: dict = field(default_factory=dict)

    @property
    def tracking_error_rms(self) -> float | None:
        """Root mean square of the tracking error over the steps and components (``None``: none)."""
        e = self.tracking_error
        return None if e is None or not e.size else float(np.sqrt(np.mean(e * e)))

    @property
    def tracking_error_max(self) -> float | None:
        """Largest absolute tracking error (``None`` without a reference or an applied step)."""
        e = self.tracking_error
        return None if e is None or not e.size else float(np.abs(e).max())

    @property
    def tracking_error_final(self) -> float | None:
        """``|e(T-1)|_inf``: the tracking error at the last applied step."""
        e = self.tracking_error
        return None if e is None or not e.size else float(np.abs(e[-1]).max())

    measured_states: np.ndarray | None = None
    disturbances: np.ndarray | None = None
    measurement_noise: np.ndarray | None = None
    uncertainty: dict | None = None
    seed: int | None = None

    @property
    def is_nominal(self) -> bool:
        """Whether this is the nominal closed loop (the model, no disturbance, no noise)."""
        return self.uncertainty is None

    @property
    def safe(self) -> bool:
        """Whether every true state ``x(0) .. x(T)`` satisfies every barrier and state polytope.

        ``h_j(x(k)) >= -SAFETY_TOL`` and ``H x(k) - h <= SAFETY_TOL`` (:data:`SAFETY_TOL`);
        without barriers and state polytopes every loop is safe.  A loop that stopped early is
        judged on the states it reached (``status`` says why it stopped); a loop that stopped
        before its first step showed nothing and is not safe.
        """
        if self.T == 0 and self.status != "ok":
            return False
        ok = self.min_barrier is None or self.min_barrier >= -SAFETY_TOL
        return bool(
            ok and (self.max_state_violation is None or self.max_state_violation <= SAFETY_TOL)
        )

    @property
    def solve_time_median(self) -> float | None:
        """Median solve time in seconds (``None`` when no step was applied: nothing measured)."""
        return float(np.median(self.solve_times)) if self.T else None

    @property
    def solve_time_p90(self) -> float | None:
        """90th percentile of the solve time in seconds (``None`` when no step was applied)."""
        return float(np.percentile(self.solve_times, 90)) if self.T else None

    def __repr__(self) -> str:
        """One line: what the loop did (the arrays are in the fields; ``print`` showed 9.5k characters)."""
        J = short_number(self.J)
        return (
            f"ClosedLoopResult(status={self.status!r}, T={self.T}, J={J}, N={self.N}, M={self.M},"
            f" safe={self.safe}, controller={self.controller!r})"
        )

    def summary(self) -> Summary:
        """The text ``chmpc simulate`` prints for this loop (:mod:`chmpc.simulation.summary`)."""
        return Summary(closed_loop_summary(self))

    def plot(self, scenario: Any = None) -> Any:
        """The closed loop's figure: path or states, inputs, barrier values (and outputs).

        See :func:`chmpc.reports.figures.plot_closed_loop`; ``scenario`` (optional) supplies
        the names, units and safe set.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_closed_loop

        return plot_closed_loop(self, scenario)

    def to_pandas(self) -> Any:
        """One row per state ``x(0) .. x(T)``: states, inputs, costs, barrier values, ...

        See :func:`chmpc.reports.frames.closed_loop_frame` (needs pandas).
        """
        from chmpc.reports.frames import closed_loop_frame

        return closed_loop_frame(self)

    to_dataframe = to_pandas

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the schema of ``chmpc simulate --json``)."""
        return {
            "controller": self.controller,
            "N": self.N,
            "M": self.M,
            "status": self.status,
            "closed_loop_cost": self.J,
            "open_loop_value": self.open_loop_value,
            "steps": self.T,
            "converged": self.converged,
            "tol": self.tol,
            "states": self.states.tolist(),
            "inputs": self.inputs.tolist(),
            "stage_costs": self.stage_costs.tolist(),
            "barrier_names": list(self.barrier_names),
            "barrier_values": self.barrier_values.tolist(),
            "min_barrier": self.min_barrier,
            "max_state_violation": self.max_state_violation,
            "step_status": [str(s) for s in self.statuses],
            "shifted_steps": int(self.shifted.sum()),
            "failure": None
            if self.failure is None
            else {
                "step": self.failure["step"],
                "state": np.asarray(self.failure["state"]).tolist(),
                "status": str(self.failure["status"]),
            },
            "solver": self.solver,
            "solve_time_median_s": finite_or_none(self.solve_time_median),
            "solve_time_p90_s": finite_or_none(self.solve_time_p90),
            "iterations_total": int(self.iterations.sum()),
            **self._feature_dict(),
            "safe": self.safe,
            "nominal": self.is_nominal,
            **self._uncertainty_dict(),
        }

    def _uncertainty_dict(self) -> dict[str, Any]:
        """The keys of a loop with uncertainty (none for the nominal loop)."""
        if self.uncertainty is None:
            return {}

        def rows(a):
            return None if a is None else a.tolist()

        return {
            "uncertainty": self.uncertainty,
            "seed": self.seed,
            "measured_states": rows(self.measured_states),
            "disturbances": rows(self.disturbances),
            "measurement_noise": rows(self.measurement_noise),
        }

    def _feature_dict(self) -> dict[str, Any]:
        """The issue-11 keys of :meth:`to_dict` (names always; the rest when present)."""
        out: dict[str, Any] = {
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
        }
        if self.outputs is not None:
            out["output_names"] = list(self.output_names)
            out["outputs"] = self.outputs.tolist()
        if self.reference is not None:
            out["reference"] = self.reference.tolist()
            out["tracking_error"] = self.tracking_error.tolist()
            out["tracking_error_rms"] = finite_or_none(self.tracking_error_rms)
            out["tracking_error_max"] = finite_or_none(self.tracking_error_max)
            out["tracking_error_final"] = finite_or_none(self.tracking_error_final)
        if self.steady_state is not None:
            out["steady_state"] = self.steady_state.to_dict()
        if self.soft:
            out["soft"] = {
                name: {
                    "slack": [finite_or_none(v) for v in g["slack"]],
                    "max_slack": finite_or_none(
                        np.nanmax(g["slack"]) if np.isfinite(g["slack"]).any() else None
                    ),
                    "max_violation": finite_or_none(g["max_violation"]),
                }
                for name, g in self.soft.items()
            }
        return out


class _DeferredValues(ClosedLoopResult):
    """A :class:`ClosedLoopResult` whose ``values`` are computed on first access.

    A closed loop whose backend does not report the QP's objective (qpmad) would otherwise
    pay an ``Nm x Nm`` product per step for values that most studies never read.  It is a
    ``ClosedLoopResult`` in every respect; the property caches its array in the instance.
    """

    @property
    def values(self) -> np.ndarray:  # type: ignore[override]
        """``V_N(x(k))`` (computed on first access)."""
        d = self.__dict__
        if "_values" not in d:
            d["_values"] = d.pop("_values_fn")()
        return d["_values"]

    @values.setter
    def values(self, v) -> None:  # used by the dataclass __init__ (dataclasses.replace)
        if callable(v):
            self.__dict__.pop("_values", None)
            self.__dict__["_values_fn"] = v
        else:
            self.__dict__["_values"] = v

    def __getstate__(self) -> dict:
        """Pickle and copy with the values computed (the function is not picklable)."""
        self.values  # noqa: B018 - computes and caches them
        return dict(self.__dict__)


def deferred_values(**fields: Any) -> ClosedLoopResult:
    """A :class:`ClosedLoopResult` from its fields; ``values`` may be a function computing them."""
    cls = _DeferredValues if callable(fields["values"]) else ClosedLoopResult
    return cls(**fields)
