"""The a-posteriori suboptimality estimate along a closed loop (Grüne and Pannek, 2009).

``alpha_post = min_k (V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k))`` over the applied steps
``k = 0 .. T-1``.  Summing ``V_N(x(k)) - V_N(x(k+1)) >= alpha_post l(x(k), u(k))`` over the loop
gives ``alpha_post J <= V_N(x(0)) - V_N(x(T)) <= V_N(x(0))`` with no assumption on beta: it
needs only the values ``V_N`` at the closed-loop states (and at ``x(T)``), which are known.
So when ``alpha_post > 0`` the bound ``J <= V_N(x(0)) / alpha_post`` holds for this closed loop
(up to the accuracy of the solver's values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none, short_number
from chmpc.certificates.nominal import not_nominal_reason
from chmpc.certificates.step_ratios import StepRatios

__all__ = ["APosterioriBound", "a_posteriori_bound"]


@dataclass(frozen=True)
class APosterioriBound(StepRatios):
    """``alpha_post`` along one closed loop and the bound it gives.

    Attributes
    ----------
    alpha : float or None
        ``min_k (V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k))`` (``None`` when a value is missing).
    argmin : int or None
        The step that attains it.
    decrease : ndarray (T,)
        ``V_N(x(k)) - V_N(x(k+1)) / l(x(k), u(k))`` per step (NaN at steps with ``l = 0``).
    bound : float or None
        ``V_N(x(0)) / alpha`` when ``alpha > 0``.
    applies : bool
        Whether the bound is given.
    reason : str
        Why not (empty when it applies).
    J, V_N0 : float or None
    alpha_J_le_VN : bool or None
        ``alpha J <= V_N(x(0))`` checked numerically (slack ``1e-9 (1 + V_N(x(0)))``).
    """

    alpha: float | None
    argmin: int | None
    decrease: np.ndarray
    bound: float | None
    applies: bool
    reason: str
    J: float | None
    V_N0: float | None
    alpha_J_le_VN: bool | None

    def __repr__(self) -> str:
        """One line (the per-step ratios are in ``decrease``)."""
        a, b = short_number(self.alpha), short_number(self.bound)
        return f"APosterioriBound(alpha={a}, bound={b}, applies={self.applies})"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "alpha": finite_or_none(self.alpha),
            "argmin_step": self.argmin,
            "bound": finite_or_none(self.bound),
            "applies": self.applies,
            "reason": self.reason,
            "alpha_J_le_VN": self.alpha_J_le_VN,
        }


def a_posteriori_bound(closed_loop, V_N_final: float) -> APosterioriBound:
    """``alpha_post`` of a closed loop, given ``V_N(x(T))``.

    Parameters
    ----------
    closed_loop : ClosedLoopResult
        With ``values[k] = V_N(x(k))`` of every applied step.  A loop that is not nominal
        (another plant, a disturbance, measurement noise) gets no bound: ``applies`` is False
        and ``reason`` says why.
    V_N_final : float
        ``V_N(x(T))`` (``inf`` when that problem is infeasible).

    Returns
    -------
    APosterioriBound
    """
    T, J, V0 = closed_loop.T, closed_loop.J, closed_loop.open_loop_value
    values = np.empty(T + 1)
    values[:T], values[T] = np.asarray(closed_loop.values, dtype=float)[:T], V_N_final
    stage = np.asarray(closed_loop.stage_costs, dtype=float)[:T]
    ratio = np.full(T, np.nan)

    def fail(reason: str) -> APosterioriBound:
        return APosterioriBound(None, None, ratio, None, False, reason, J, V0, None)

    if (why := not_nominal_reason(closed_loop)) is not None:
        return fail(why)
    if T == 0:
        return fail("no applied step")
    if not np.isfinite(values).all():
        missing = [k for k in range(T + 1) if not math.isfinite(values[k])]
        return fail(
            f"V_N is not known at every closed-loop state (missing at x(k), k = {missing[:5]}"
            + ("...)" if len(missing) > 5 else ")")
        )
    dV = values[:-1] - values[1:]
    pos = stage > 0
    np.divide(dV, stage, out=ratio, where=pos)  # NaN exactly where l = 0 (dV is finite)
    if not pos.all():
        bad_zero = np.flatnonzero(~pos & (dV < -1e-12 * (1.0 + np.abs(values[:-1]))))
        if bad_zero.size:
            return fail(f"V_N increases at step {int(bad_zero[0])} where l(x, u) = 0")
        if not pos.any():
            return fail("every stage cost is zero")
    k = int(np.argmin(np.where(pos, ratio, np.inf)))  # np.nanargmin(ratio), its own steps
    alpha = float(ratio[k])
    if alpha <= 0:
        return APosterioriBound(
            alpha,
            k,
            ratio,
            None,
            False,
            f"alpha_post = {alpha:.4g} <= 0: V_N does not decrease enough at step {k}",
            J,
            V0,
            None,
        )
    check = bool(alpha * J <= V0 + 1e-9 * (1.0 + abs(V0)))
    return APosterioriBound(alpha, k, ratio, V0 / alpha, True, "", J, V0, check)
