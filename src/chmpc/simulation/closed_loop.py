"""Receding-horizon closed loop ``x(k+1) = f(x(k), mu_N(x(k)))`` (paper, eqs. 10-11)."""

from __future__ import annotations

import enum
import os
from typing import NamedTuple

import numpy as np

from chmpc._validation import as_int, as_scalar
from chmpc.control.protocol import Controller
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.control.stepper import DIVERGED, StepRecords
from chmpc.errors import ConfigurationError, InfeasibleError
from chmpc.linear.deferred import LoopRow, run_nominal
from chmpc.linear.kernel import SolveKernel
from chmpc.model.disturbance import as_noise
from chmpc.simulation.features import feature_fields
from chmpc.simulation.result import ClosedLoopResult, deferred_values
from chmpc.simulation.steppers import SolutionStepper
from chmpc.simulation.uncertain import as_plant, is_random, loop_seed, run_uncertain

__all__ = ["DEFAULT_TOL", "InfeasiblePolicy", "simulate"]

DEFAULT_TOL = 1e-9

#: Whether nominal loops on a lean kernel check their solutions at the loop's end
#: (:mod:`chmpc.linear.deferred`; the same results) rather than step by step.  Tests switch it
#: off to compare the two.
DEFERRED_CHECKS = True


class InfeasiblePolicy(enum.StrEnum):
    """What the closed loop does when a solve fails.

    ``RAISE``
        Raise :class:`~chmpc.errors.InfeasibleError` naming the step and the state (default).
    ``STOP``
        End the loop; the result is marked ``infeasible`` and keeps all data so far.
    ``SHIFTED``
        Apply the next input of the last successful plan (flagged per step in
        ``ClosedLoopResult.shifted``); stop as ``infeasible`` when that plan is used up or
        when there is none.
    """

    RAISE = "raise"
    STOP = "stop"
    SHIFTED = "shifted"


def simulate(
    controller: Controller,
    x0,
    max_steps: int = 200,
    tol: float = DEFAULT_TOL,
    on_infeasible: str | InfeasiblePolicy = InfeasiblePolicy.RAISE,
    *,
    plant=None,
    disturbance=None,
    measurement_noise=None,
    seed: int | None = None,
) -> ClosedLoopResult:
    """Run the receding-horizon closed loop from ``x0``.

    At each step the controller is solved at ``x(k)``, its first input is applied to the
    controller's (nominal) system, and the stage cost is added to ``J``.  The loop stops
    when ``l(x(k), u(k)) <= tol`` (converged), when ``max_steps`` inputs were applied, on a
    failed solve (see ``on_infeasible``), or when the state diverges: at the first ``x(k)``
    with an entry beyond ``1e10 * max(1, |x(0)|_inf)`` (or ``1e100``, or not finite) the
    result has status ``"diverged"`` and ``failure`` names the step.

    With a ``plant``, a ``disturbance`` or a ``measurement_noise`` the loop is not the
    nominal one (:mod:`chmpc.simulation.uncertain`): the controller is solved at the
    measured state ``y(k) = x(k) + v(k)``, its input moves the true state by
    ``x(k+1) = f_plant(x(k), u(k)) + w(k)``, and the cost, the convergence test, the
    divergence test, the barrier values and :attr:`~ClosedLoopResult.safe` are taken on the
    true states.  The result keeps the true ``states``, the ``measured_states`` and the
    realisations; its ``uncertainty`` says what was given, and the certificates of
    :mod:`chmpc.certificates` refuse such a loop.  A persistent disturbance rarely lets the
    stage cost fall to ``tol``: such loops usually run ``max_steps`` steps.

    A :class:`~chmpc.linear.controller.ConstraintHorizonMPC` runs on its lean path (one
    product and the solver call per step, records in preallocated arrays, see
    :mod:`chmpc.linear.kernel`; the solution checks of a nominal loop at its end, see
    :mod:`chmpc.linear.deferred`); every other controller through its ``solve``.

    Parameters
    ----------
    controller : Controller
        E.g. a :class:`~chmpc.linear.controller.ConstraintHorizonMPC`.
    x0 : array_like, shape (n,)
        Initial state.  A state outside the safe set is allowed (a CBF condition lets the
        state recover); the result reports the barrier values.
    max_steps : int
        Step limit (>= 1).
    tol : float
        Convergence tolerance on the stage cost (> 0).
    on_infeasible : {"raise", "stop", "shifted"}
        Policy for a failed solve, see :class:`InfeasiblePolicy`.  A solution that violates
        the constraints (status ``constraint_violation``) counts as a failed solve.
    plant : LinearSystem, NonlinearSystem or callable ``f(x, u) -> x+``, optional
        The true dynamics (default: the controller's model), with the model's dimensions.  A
        system with the model's ``A`` and ``B`` is the model.
    disturbance : AdditiveNoise, array_like (max_steps, n) or callable, optional
        Additive process noise ``w(k)``: a :class:`~chmpc.model.disturbance.GaussianNoise`,
        :class:`~chmpc.model.disturbance.UniformNoise`, a realisation (one row per step) or
        a callable ``fn(k, x, u, rng)`` (see :mod:`chmpc.model.disturbance`).
    measurement_noise : AdditiveNoise, array_like (max_steps + 1, n) or callable, optional
        Additive noise ``v(k)`` on what the controller sees (a callable gets ``u = None``).
    seed : int, optional
        Seed (>= 0) of the random draws.  Default: a fresh seed when something is drawn,
        recorded in the result's ``seed``.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    InfeasibleError
        With ``on_infeasible="raise"``, naming the step and the state.
    ConfigurationError
        On a bad ``controller``, ``x0``, ``max_steps``, ``tol``, policy, ``plant``,
        ``disturbance``, ``measurement_noise`` or ``seed`` (the message names it).
    """
    policy = as_policy(on_infeasible)
    check_controller(controller)
    x = controller.system.check_state(x0, "x0")
    max_steps, tol = check_limits(controller, max_steps, tol)
    if plant is not None or disturbance is not None or measurement_noise is not None:
        res = _uncertain_loop(
            controller, x, max_steps, tol, policy, plant, disturbance, measurement_noise, seed
        )
        if res is not None:
            return res
    elif seed is not None:
        loop_seed(seed, False)  # checked, though nothing is drawn
    rec, T, converged, failure = nominal_loop(
        controller, loop_stepper(controller), x, max_steps, tol, policy
    )
    return _result(controller, rec, T, converged, failure, tol)


def as_policy(on_infeasible: str | InfeasiblePolicy) -> InfeasiblePolicy:
    """The :class:`InfeasiblePolicy` named by ``on_infeasible`` (a one-line error otherwise)."""
    try:
        return InfeasiblePolicy(on_infeasible)
    except ValueError:
        raise ConfigurationError(
            f"on_infeasible: unknown policy {on_infeasible!r} (choose raise, stop or shifted)"
        ) from None


def check_controller(controller) -> None:
    """Raise unless ``controller`` has what a closed loop needs."""
    missing = [a for a in ("system", "cost", "constraints", "solve") if not hasattr(controller, a)]
    if missing:
        raise ConfigurationError(
            f"controller: expected a controller (e.g. ConstraintHorizonMPC), got "
            f"{type(controller).__name__} without {', '.join(missing)}"
        )


def check_limits(controller, max_steps, tol) -> tuple[int, float]:
    """``max_steps`` (>= 1, records that fit) and ``tol`` (> 0), checked."""
    max_steps = as_int("max_steps", max_steps, 1)
    check_capacity(controller, max_steps)
    tol = as_scalar("tol", tol)
    if tol <= 0:
        raise ConfigurationError(f"tol: must be positive, got {tol}")
    return max_steps, tol


def loop_stepper(controller):
    """The controller's lean stepper, or the generic one that drives its ``solve``."""
    make = getattr(controller, "closed_loop_stepper", None)
    stepper = make() if callable(make) else None
    return SolutionStepper(controller) if stepper is None else stepper


def nominal_loop(
    controller, stepper, x: np.ndarray, max_steps: int, tol: float, policy: InfeasiblePolicy
) -> tuple[StepRecords, int, bool, dict | None]:
    """One nominal closed loop on ``stepper``: ``(records, T, converged, failure)``.

    On the lean kernel the checks are deferred to the loop's end (:mod:`chmpc.linear.deferred`)
    unless the policy shifts plans.
    """
    if defers_checks(stepper, policy):
        out = nominal_run(controller, stepper, x, max_steps, tol, policy)
        return out.records, out.T, out.converged, out.failure
    steps = stepper.start(x, max_steps, policy is InfeasiblePolicy.SHIFTED)
    solve, advance, shift = steps.solve, steps.advance, steps.shift
    shifted_policy = policy is InfeasiblePolicy.SHIFTED
    converged, failure, T = False, None, 0
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop stops with a status
        for k in range(max_steps):
            code = solve(k)
            if code and (code == DIVERGED or not (shifted_policy and shift(k))):
                failure = _failure(controller, policy, k, code, steps.state(), {})
                break
            T = k + 1
            if advance(k) <= tol:
                converged = True
                break
        rec = steps.finish(T)
    return rec, T, converged, failure


def defers_checks(stepper, policy: InfeasiblePolicy) -> bool:
    """Whether the nominal loop on ``stepper`` runs with its checks deferred (the same results)."""
    return (
        DEFERRED_CHECKS and policy is not InfeasiblePolicy.SHIFTED and type(stepper) is SolveKernel
    )


class NominalLoop(NamedTuple):
    """One nominal loop with deferred checks: ``records`` (or a :class:`LoopRow`) and the end."""

    records: StepRecords | LoopRow
    T: int
    converged: bool
    failure: dict | None


def nominal_run(
    controller, stepper, x: np.ndarray, max_steps: int, tol: float, policy, row: bool = False
) -> NominalLoop:
    """The loop of :func:`nominal_loop` on a kernel that :func:`defers_checks`.

    ``row``: keep a :class:`~chmpc.linear.deferred.LoopRow` instead of the step records (what
    :func:`~chmpc.simulation.simulate_many` reads).
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop stops with a status
        out = run_nominal(stepper, x, max_steps, tol, row)
    failure = None
    if out.code:
        failure = _failure(controller, policy, out.T, out.code, out.state, {})
    return NominalLoop(out.records, out.T, out.converged, failure)


def loop_status(converged: bool, failure: dict | None) -> str:
    """``ok``, ``infeasible``, ``solver_failed``, ``diverged`` or ``max_steps``."""
    if converged:
        return "ok"
    if failure is not None:
        # a solver that failed (an iteration limit, a numerical error, a solution that fails
        # the check) says nothing about feasibility: only an infeasible problem is "infeasible"
        return {"diverged": "diverged", "infeasible": "infeasible"}.get(
            str(failure["status"]), "solver_failed"
        )
    return "max_steps"


def _uncertain_loop(
    controller, x, max_steps, tol, policy, plant, disturbance, measurement_noise, seed
) -> ClosedLoopResult | None:
    """The loop of :mod:`chmpc.simulation.uncertain`; ``None`` when it is the nominal loop."""
    true_plant = as_plant(plant, controller.system)
    n = controller.system.n_x
    dist = as_noise(disturbance, n, "disturbance")
    noise = as_noise(measurement_noise, n, "measurement_noise")
    seed = loop_seed(seed, is_random(dist, noise))
    if true_plant is None and dist is None and noise is None:
        return None
    run = run_uncertain(
        controller,
        x,
        max_steps,
        tol,
        policy is InfeasiblePolicy.SHIFTED,
        lambda k, code, xk, extra: _failure(controller, policy, k, code, xk, extra),
        true_plant,
        dist,
        noise,
        seed,
    )
    return _result(
        controller,
        run.records,
        run.T,
        run.converged,
        run.failure,
        tol,
        states=run.states,
        **run.fields,
    )


#: The most memory a closed loop may set aside for its records (bytes); the environment
#: variable ``CHMPC_MAX_RECORD_BYTES`` lifts it.  A loop keeps a row of records per step up to
#: ``max_steps``, so ``max_steps = 1e12`` would ask for terabytes before the first step.
MAX_RECORD_BYTES = 4 * 2**30


def check_capacity(controller, max_steps: int) -> None:
    """Raise unless the records of ``max_steps`` steps of ``controller``'s loop fit the limit.

    The estimate is ``8 * max_steps * (3 (n + m) + N m + 8)`` bytes (states, inputs and the
    parameter vector, each step's solution, times and statuses).
    """
    limit = int(os.environ.get("CHMPC_MAX_RECORD_BYTES", MAX_RECORD_BYTES))
    n, m = controller.system.n_x, controller.system.n_u
    N = int(getattr(controller, "N", 1) or 1)
    per_step = 8 * (3 * (n + m) + N * m + 8)
    need = per_step * max_steps
    if need > limit:
        raise ConfigurationError(
            f"max_steps: {max_steps} steps would set aside about {need / 2**30:.3g} GiB of"
            f" records; at most {limit // per_step} fit in {limit / 2**30:.3g} GiB"
            " (set CHMPC_MAX_RECORD_BYTES to allow more)"
        )


def _failure(controller, policy, k: int, code: int, xk: np.ndarray, extra: dict) -> dict:
    """The ``failure`` of a loop stopped at step ``k`` (or raise, with ``on_infeasible="raise"``).

    ``extra``: more keys (the measured state of a loop with measurement noise).
    """
    if code == DIVERGED:
        return {"step": k, "state": xk, "status": "diverged", **extra}
    status = STATUS_OF_CODE[code]
    if policy is InfeasiblePolicy.RAISE:
        y = extra.get("measured_state")
        seen = "" if y is None else f" (measured state y = {_vec(y)})"
        raise InfeasibleError(
            f"{controller.name}: solve failed at step {k} ({status}) at state x = {_vec(xk)}{seen}",
            step=k,
            state=xk,
            status=str(status),
        )
    return {"step": k, "state": xk, "status": status, **extra}


def _vec(x: np.ndarray) -> str:
    return np.array2string(x, precision=6, separator=", ")


def _result(
    controller,
    rec: StepRecords,
    T: int,
    converged: bool,
    failure,
    tol,
    states: np.ndarray | None = None,
    **uncertain,
) -> ClosedLoopResult:
    """The typed result of a loop (built once, from the stepper's records).

    ``states``: the true states when they are not the stepper's (a loop with uncertainty,
    whose other fields come in ``uncertain``).
    """
    X = rec.states if states is None else states
    cons = controller.constraints
    status = loop_status(converged, failure)
    shifted = np.array([s is not SolveStatus.OPTIMAL for s in rec.statuses], dtype=bool)
    v0 = rec.value0 if T and not shifted[0] else None
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged loop has huge states
        J = float(np.sum(rec.stage_costs))
        bvals = cons.barrier_values(X)
        viol = float(cons.state_violation(X).max()) if cons.state_polytopes else None
    return deferred_values(
        states=X,
        inputs=rec.inputs,
        stage_costs=rec.stage_costs,
        J=J,
        statuses=rec.statuses,
        shifted=shifted,
        values=rec.values,
        solve_times=rec.solve_times,
        iterations=rec.iterations,
        barrier_values=bvals,
        barrier_names=tuple(b.name for b in cons.barriers),
        min_barrier=float(bvals.min()) if bvals.size else None,
        max_state_violation=viol,
        converged=converged,
        T=T,
        status=status,
        open_loop_value=v0,
        failure=failure,
        controller=controller.name,
        solver=getattr(controller, "solver", ""),
        N=getattr(controller, "N", None),
        M=getattr(controller, "M", None),
        tol=tol,
        step_info=rec.step_info,
        extras={"solver_note": note} if (note := getattr(controller, "solver_note", "")) else {},
        **feature_fields(controller, rec, T, X),
        **uncertain,
    )
