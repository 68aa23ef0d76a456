"""What a closed loop reports about the issue-11 features: outputs, tracking, soft groups, names.

* outputs ``y(k) = C x(k) + D u(k)`` at the applied steps ``k = 0 .. T-1``;
* the reference ``r(k)`` at each applied step and the tracking error ``y(k) - r(k)`` (output
  references) or ``x(k) - r(k)`` (state references);
* per soft group: the largest slack of each step's solution and the largest violation the
  closed loop realised (``H x(k) - h`` over ``x(1) .. x(T)`` for a state polytope, the CBF
  condition ``(1 - gamma) h(x(k)) - h(x(k+1))`` over the steps, ``H y - h`` for an output
  polytope); ``<= 0`` means the loop kept the constraint;
* the state, input and output names (from the system and the output model).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chmpc.model.cbf_forms import cbf_condition

__all__ = ["feature_fields"]


def _names(obj, attr: str, size: int, prefix: str) -> tuple[str, ...]:
    names = tuple(getattr(obj, attr, ()) or ())
    return names if len(names) == size else tuple(f"{prefix}{i + 1}" for i in range(size))


def feature_fields(controller, rec, T: int, states: np.ndarray | None = None) -> dict[str, Any]:
    """The result fields of :class:`~chmpc.simulation.result.ClosedLoopResult` for the features.

    Parameters
    ----------
    controller
        The loop's controller (anything: fields a controller lacks are left empty).
    rec : StepRecords
    T : int
        Applied steps.
    states : ndarray (T+1, n), optional
        The true states where they are not the stepper's (a loop on another plant or with
        measurement noise): outputs, tracking errors and violations are measured on them.
    """
    X, U = (rec.states if states is None else states), rec.inputs
    system = controller.system
    n, m = X.shape[1], U.shape[1]
    out: dict[str, Any] = {
        "state_names": _names(system, "state_names", n, "x"),
        "input_names": _names(system, "input_names", m, "u"),
    }
    prob = getattr(controller, "problem", None)
    outputs = getattr(prob, "outputs", None)
    Y = None
    if outputs is not None:
        Y = outputs.outputs(X[:T], U[:T]) if T else np.zeros((0, outputs.n_y))
        out["outputs"] = Y
        out["output_names"] = tuple(outputs.names)
    reference = getattr(prob, "reference", None)
    if reference is not None:
        R = (
            reference.stack(0, T)
            if getattr(reference, "time_varying", False)
            else np.tile(reference.target, (T, 1))
        ).reshape(T, reference.n_r)
        kind = prob.reference_kind
        actual = Y if kind == "output" else X[:T]
        out["reference"] = R
        out["tracking_error"] = actual - R
    if getattr(prob, "target", None) is not None:
        out["steady_state"] = prob.target
    soft = _soft(controller, prob, rec, T, Y, X)
    if soft:
        out["soft"] = soft
    return out


def _soft(controller, prob, rec, T: int, Y, X) -> dict[str, dict[str, Any]]:
    """Per soft group: the slack per step and the largest realised violation."""
    if prob is None or not hasattr(prob.constraints, "soft_groups"):
        return {}
    groups = prob.constraints.soft_groups
    if not groups:
        return {}
    qp = getattr(controller, "qp", None)
    blocks = {b.name: b for b in getattr(qp, "soft_blocks", ())}
    U = rec.inputs
    out: dict[str, dict[str, Any]] = {}
    for g in groups:
        slack = np.full(T, np.nan)
        b = blocks.get(g.name)
        if b is not None and rec.slacks is not None:  # the lean path: slacks of each step
            start = b.start - qp.n_inputs
            part = rec.slacks[:T, start : start + b.size]
            if part.size:
                with np.errstate(invalid="ignore"):
                    slack = np.where(np.isnan(part).any(axis=1), np.nan, part.max(axis=1))
        else:  # the generic stepper: Solution.info of each step
            for k, info in enumerate(rec.step_info[:T]):
                s = (info or {}).get("slack", {}).get(g.name)
                if s is not None and np.size(s):
                    slack[k] = float(np.max(s))
        out[g.name] = {"slack": slack, "max_violation": realised_violation(g, prob, X, U, T, Y)}
    return out


def realised_violation(g, prob, X, U, T: int, Y) -> float | None:
    """The largest violation of group ``g`` along the loop (``None`` without an applied step).

    ``X`` (T+1, n) and ``U`` (T, m) are the loop's states and inputs, ``Y`` its outputs (or
    ``None``).  A polytope is measured at ``x(1) .. x(T)``, a CBF condition
    ``(1 - gamma) h(x(k)) - h(x(k+1))`` at every applied step (a higher-order CBF: the same of
    ``psi_{r-1}``; a relaxed CBF: ``-h(x(k+1))``), an output polytope at the
    outputs it constrains; ``> 0`` is a violation.
    """
    if T == 0:
        return None
    kind = type(g).__name__
    if kind == "StatePolytope":
        return float(g.violation(X[1 : T + 1]).max())
    if kind == "RelaxedCBF":  # h(x(k+1)) >= omega (1 - gamma) h(x(k)) >= 0, omega free
        return float(-np.asarray(g.value(X[1 : T + 1]), dtype=float).min())
    if kind == "HigherOrderCBF":  # the condition on psi_{r-1}
        c, d, gamma = cbf_condition(g, prob.system.A, prob.system.B)
        psi = X[: T + 1] @ c + d
        return float(((1.0 - gamma) * psi[:T] - psi[1 : T + 1]).max())
    if kind in ("AffineCBF", "NonlinearCBF"):
        h = np.asarray(g.value(X[: T + 1]), dtype=float).reshape(-1)
        return float(((1.0 - g.gamma) * h[:T] - h[1 : T + 1]).max())
    if kind == "OutputPolytope":
        outputs = prob.outputs
        if outputs.has_feedthrough:  # y(k) needs u(k): the applied outputs after the first
            return float(g.violation(Y[1:T]).max()) if T > 1 else None
        return float(g.violation(X[1 : T + 1] @ outputs.C.T).max())
    return None
