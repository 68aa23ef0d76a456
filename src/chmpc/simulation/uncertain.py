"""The closed loop on another plant, with disturbances and with measurement noise.

:func:`chmpc.simulation.simulate` runs this loop when it is given a ``plant``, a
``disturbance`` or a ``measurement_noise``.  At step ``k``::

    y(k)   = x(k) + v(k)                     # the controller sees the measured state
    u(k)   = the controller's input at y(k)  # (a shifted plan's input under "shifted")
    l_k    = l(x(k), u(k))                   # the cost is paid on the true state
    x(k+1) = f_plant(x(k), u(k)) + w(k)      # the plant moves the true state

The loop converges when ``l_k <= tol`` and diverges when a true state ``x(k)`` leaves the
divergence bound of ``x(0)``.  The controller's stepper records the states it solved at (the
measured ones), the applied inputs and ``l_k``; this loop keeps the true states and the
realisations ``w``, ``v``.  The disturbance and the measurement noise draw from two independent
generators spawned from the seed (:func:`loop_generators`), so a seed's disturbance
realisation does not change when measurement noise is added, nor with the controller.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from chmpc._validation import as_int
from chmpc.control.stepper import DIVERGED, StepRecords, divergence_bound
from chmpc.errors import ConfigurationError
from chmpc.model.cost import QuadraticCost
from chmpc.model.disturbance import AdditiveNoise, NoiseSequence
from chmpc.simulation.steppers import SolutionStepper

__all__ = [
    "Plant",
    "UncertainRun",
    "as_plant",
    "is_random",
    "loop_generators",
    "loop_seed",
    "run_uncertain",
]


@dataclass(frozen=True)
class Plant:
    """The true dynamics of a closed loop: ``x(k+1) = step(x(k), u(k))``.

    Attributes
    ----------
    step : callable(x, u) -> ndarray
    description : str
        For results (``repr`` of a system, ``"callable NAME"`` of a function).
    checked : bool
        Whether each successor must be checked (a user callable); a system's ``step`` is
        trusted.
    A, B : ndarray or None
        The matrices of a linear plant (the loop then forms ``x+`` with one product).
    """

    step: Callable[[np.ndarray, np.ndarray], Any]
    description: str
    checked: bool = False
    A: np.ndarray | None = None
    B: np.ndarray | None = None


def as_plant(plant, system) -> Plant | None:
    """``plant`` as the true dynamics of a loop on ``system``'s controller, or ``None``.

    Parameters
    ----------
    plant : LinearSystem, NonlinearSystem, callable ``f(x, u)`` or None
        A system (anything with ``step(x, u)``, ``n_x`` and ``n_u``) must have the dimensions of
        the controller's model.  ``None``, the model itself, or a system with the model's
        ``A`` and ``B`` is the model: ``None`` is returned (the nominal loop).
    system : the controller's model

    Raises
    ------
    ConfigurationError
        Naming ``plant``: other dimensions, or not a system nor a callable.
    """
    if plant is None or plant is system:
        return None
    if callable(getattr(plant, "step", None)) and hasattr(plant, "n_x") and hasattr(plant, "n_u"):
        if (plant.n_x, plant.n_u) != (system.n_x, system.n_u):
            raise ConfigurationError(
                f"plant: has {plant.n_x} states and {plant.n_u} inputs, the controller's model"
                f" has {system.n_x} states and {system.n_u} inputs"
            )
        pa, pb = getattr(plant, "A", None), getattr(plant, "B", None)
        ma, mb = getattr(system, "A", None), getattr(system, "B", None)
        if pa is not None and ma is not None and np.array_equal(pa, ma) and np.array_equal(pb, mb):
            return None
        return Plant(plant.step, repr(plant), False, pa, pb)
    if callable(plant):
        name = getattr(plant, "__name__", type(plant).__name__)
        return Plant(plant, f"callable {name}", checked=True)
    raise ConfigurationError(
        "plant: expected a LinearSystem, a NonlinearSystem or a callable f(x, u) -> x+, got"
        f" {type(plant).__name__}"
    )


def is_random(*models: AdditiveNoise | None) -> bool:
    """Whether any of the models draws from the loop's generators (not a given sequence)."""
    return any(m is not None and not isinstance(m, NoiseSequence) for m in models)


def loop_seed(seed, random: bool) -> int | None:
    """The seed of a loop: ``seed`` checked (an integer >= 0), or a fresh one if it is random.

    With ``seed=None`` a loop that draws anything gets a fresh seed from the operating
    system's entropy; it is recorded in the result, so that the loop can be rerun.
    """
    if seed is None:
        return int(np.random.default_rng().integers(2**63 - 1)) if random else None
    return as_int("seed", seed, 0)


def loop_generators(seed: int | None) -> tuple[np.random.Generator, np.random.Generator]:
    """The disturbance's and the measurement noise's generators of a loop with this seed."""
    gw, gv = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(gw), np.random.default_rng(gv)


def _checked(value, n: int, name: str, k: int) -> np.ndarray:
    """A draw or a plant's successor as a finite vector of length ``n``, or raise naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigurationError(
            f"{name}: returned {type(value).__name__} at step {k}, expected an array of length {n}"
        ) from None
    if arr.shape != (n,):
        if arr.size != n:
            raise ConfigurationError(
                f"{name}: returned an array of shape {arr.shape} at step {k}, expected ({n},)"
            )
        arr = arr.reshape(n)
    return arr


def _finite(value, n: int, name: str, k: int) -> np.ndarray:
    arr = _checked(value, n, name, k)
    if not np.isfinite(arr).all():
        raise ConfigurationError(f"{name}: returned NaN or inf at step {k}")
    return arr


def _true_step(controller, plant: Plant | None):
    """``(k, x, u) -> (l(x, u), x+)`` on the true dynamics (``x+`` may be a reused buffer).

    A linear plant (or model) with a quadratic cost takes one product
    ``[x+; Q x; R u] = S @ [x; u]`` (as the lean nominal step does); anything else calls the
    plant's ``step`` and the cost's ``stage``, and checks a user callable's successor.
    """
    system, cost = controller.system, controller.cost
    dyn = system if plant is None else plant
    A, B = getattr(dyn, "A", None), getattr(dyn, "B", None)
    own = getattr(controller, "stage_cost", None)
    plain = _plain_cost(controller)
    if A is not None and B is not None and isinstance(cost, QuadraticCost) and plain:
        n, m = B.shape
        S = np.zeros((2 * n + m, n + m))
        S[:n, :n], S[:n, n:] = A, B
        S[n : 2 * n, :n], S[2 * n :, n:] = cost.Q, cost.R
        v, o, dot = np.empty(n + m), np.empty(2 * n + m), np.dot
        xo, lo = o[:n], o[n:]

        def fused(k: int, x: np.ndarray, u: np.ndarray):
            v[:n] = x
            v[n:] = u
            dot(S, v, out=o)
            return float(v.dot(lo)), xo

        return fused
    f, n = dyn.step, system.n_x
    checked = plant is not None and plant.checked
    if callable(own) and not plain:  # the controller's own stage cost (target, rates, r(k))
        last = {"u_prev": None}

        def stage(k: int, x: np.ndarray, u: np.ndarray) -> float:
            lk = own(x, u, last["u_prev"], k)
            last["u_prev"] = u
            return lk

    else:

        def stage(k: int, x: np.ndarray, u: np.ndarray) -> float:
            return cost.stage(x, u)

    def generic(k: int, x: np.ndarray, u: np.ndarray):
        u = np.array(u, dtype=float)
        xn = f(x.copy() if checked else x, u)
        return stage(k, x, u), _checked(xn, n, "plant", k) if checked else xn

    return generic


def _plain_cost(controller) -> bool:
    """Whether the loop's stage cost is the cost's ``l(x, u)`` (no target, rates or outputs).

    Otherwise an MPC controller's own ``stage_cost(x, u, u_prev, k)`` is the loop's cost, as
    on the nominal path (about the reference's target, with the rate term).
    """
    prob = getattr(controller, "problem", None)
    cost = controller.cost
    return (
        getattr(prob, "target", None) is None
        and getattr(prob, "reference", None) is None
        and getattr(cost, "Qy", None) is None
        and getattr(cost, "Rdu", None) is None
    )


@dataclass
class UncertainRun:
    """What :func:`run_uncertain` hands back to :func:`~chmpc.simulation.simulate`."""

    records: StepRecords
    states: np.ndarray
    T: int
    converged: bool
    failure: dict | None
    fields: dict[str, Any]


def run_uncertain(
    controller,
    x0: np.ndarray,
    max_steps: int,
    tol: float,
    keep_plan: bool,
    fail: Callable[[int, int, np.ndarray, dict], dict],
    plant: Plant | None,
    disturbance: AdditiveNoise | None,
    noise: AdditiveNoise | None,
    seed: int | None,
) -> UncertainRun:
    """Run the loop of the module docstring from ``x0`` (arguments checked by ``simulate``).

    ``fail(k, code, x, extra)`` turns a failed solve at step ``k`` into the result's
    ``failure`` dict (or raises, with ``on_infeasible="raise"``).
    """
    system = controller.system
    n = system.n_x
    make = getattr(controller, "closed_loop_stepper", None)
    stepper = make() if callable(make) else None
    steps = None
    gw, gv = loop_generators(seed)
    W, draw_w, V, draw_v = _realizations(disturbance, noise, gw, gv, max_steps, x0)

    X = np.empty((max_steps + 1, n))
    X[0] = x0
    y = x0 if V is None else x0 + V[0]
    if stepper is not None:
        steps = stepper.start(y, max_steps, keep_plan)
    if steps is None or steps.move is None or steps.applied is None:
        steps = SolutionStepper(controller).start(y, max_steps, keep_plan)
    solve, shift, applied, move = steps.solve, steps.shift, steps.applied, steps.move
    true_step = _true_step(controller, plant)
    bound = divergence_bound(x0)
    add, converged, failure, T = np.add, False, None, 0
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop stops with a status
        for k in range(max_steps):
            xk = X[k]
            # without noise the stepper tests y = x against the bound; with noise, test x
            if V is not None and not float(np.abs(xk).max(initial=0.0)) <= bound:
                code = DIVERGED
            else:
                code = solve(k)
            if code and (code == DIVERGED or not (keep_plan and shift(k))):
                seen = {} if V is None else {"measured_state": np.array(y)}
                failure = fail(k, code, xk.copy(), seen)
                break
            u = applied()
            lk, xn = true_step(k, xk, u)
            xk1 = X[k + 1]
            if W is None:
                xk1[:] = xn
            else:
                if draw_w is not None:
                    w = draw_w(k, xk.copy(), np.array(u, dtype=float), gw)
                    W[k] = _finite(w, n, "disturbance", k)
                add(xn, W[k], out=xk1)
            T = k + 1
            if V is None:
                y = xk1
            else:
                if draw_v is not None:
                    v = draw_v(T, xk1.copy(), None, gv)
                    V[T] = _finite(v, n, "measurement_noise", T)
                y = xk1 + V[T]
            move(k, y, lk)
            if lk <= tol:
                converged = True
                break
        rec = steps.finish(T)
    fields = {
        "measured_states": None if noise is None else rec.states,
        "disturbances": None if W is None else W[:T].copy(),
        "measurement_noise": None if V is None else V[: T + 1].copy(),
        "uncertainty": _description(plant, disturbance, noise, seed),
        "seed": seed,
    }
    return UncertainRun(rec, X[: T + 1].copy(), T, converged, failure, fields)


def _realizations(disturbance, noise, gw, gv, max_steps: int, x0: np.ndarray):
    """``W, draw_w, V, draw_v``: the disturbance and noise realisations of one loop.

    Drawn at once, or (functions) zeros that ``draw_w`` / ``draw_v`` fill in step by step
    (``V[0]`` is drawn here).
    """
    n = x0.shape[0]
    W = V = draw_w = draw_v = None
    if disturbance is not None:
        W = disturbance.realize(gw, max_steps, "disturbance")
        if W is None:
            W, draw_w = np.zeros((max_steps, n)), disturbance.draw
    if noise is not None:
        V = noise.realize(gv, max_steps + 1, "measurement_noise")
        if V is None:
            V, draw_v = np.zeros((max_steps + 1, n)), noise.draw
            V[0] = _finite(draw_v(0, x0.copy(), None, gv), n, "measurement_noise", 0)
    return W, draw_w, V, draw_v


def _description(plant, disturbance, noise, seed) -> dict:
    """What the result's ``uncertainty`` field says of the run."""
    return {
        "plant": None if plant is None else plant.description,
        "disturbance": None if disturbance is None else disturbance.describe(),
        "measurement_noise": None if noise is None else noise.describe(),
        "seed": seed,
    }
