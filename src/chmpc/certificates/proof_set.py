"""The states and inequalities the proof of Theorem 1 uses along one closed loop.

For the closed-loop step ``k`` (state ``x(k)``, applied input ``u(k) = mu_N(x(k))``), Lemma 1
needs ``V_N(x(k+1)) - V_{N-1}(x(k+1)) <= (1 - alpha) l(x(k), u(k))``.  The proof gets it from

* (7b) with ``n = N`` at ``x(k)``;
* Lemma 2 at ``x(k+1)``, whose induction runs down the optimal ``(N-1)``-step prediction
  ``z_0 = x(k+1), z_1, ..`` from ``x(k+1)`` (by the principle of optimality
  ``z_{j+1} = f(z_j, mu_{N-1-j}(z_j))``): (7b) with ``n = N-1-j`` at ``z_j`` for
  ``j = 0 .. M'-2``, and (7a) with ``Ñ' = N - M'`` at ``z_{M'-1}``.

Nothing else.  Along the prediction the values need no further solve:
``V_{N-1-j}(z_j)`` is the prediction's own cost from ``z_j`` on and ``mu_{N-1-j}(z_j)`` its
``j``-th input; only the numerator ``V_{Ñ'+1}(z_{M'-1})`` of (7a) takes a solve.  So one step
costs ``1 + M'_max - 1`` solves for all admissible ``M' = 1 .. M'_max`` at once (plus
``V_N(x(T))`` once).

**Input rates** (``docs/theory.md``, Theorem 1 on the augmented state): the value functions
are of ``s = (x, u(-1))``.  The loop's states are ``(x(k), u(k-1))``, the predictions start at
``(x(k+1), u(k))``, the ``j``-th predicted state is ``(z_j, w_{j-1})`` and its stage cost has
the rate term against ``w_{j-1}``; the solves take ``u_prev`` state by state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from chmpc.certificates.beta import FAILED, RatioEvaluator
from chmpc.certificates.value_functions import ValueFunctionEvaluator, stage_cost_of
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.linear.controller import ConstraintHorizonMPC

__all__ = ["ProofSetData", "evaluate_proof_set"]


@dataclass
class ProofSetData:
    """The ratios ``numerator / denominator - 1`` of every inequality the proof uses.

    Attributes
    ----------
    T, M_max : int
    loop_7b : ndarray (T,)
        (7b) with ``n = N`` at ``x(k)``.
    pred_7b : ndarray (T, max(M_max - 1, 0))
        Column ``j``: (7b) with ``n = N-1-j`` at ``z_j`` of step ``k``.
    pred_7a : ndarray (T, M_max)
        Column ``M' - 1``: (7a) with ``Ñ' = N - M'`` at ``z_{M'-1}`` of step ``k``.
    how_loop, how_7b, how_7a : ndarrays of int8
        How each entry was evaluated: indices into :data:`chmpc.certificates.beta.HOW`.
    Z : ndarray (T, M_max, n_x)
        ``z_0 .. z_{M_max-1}`` of every step (NaN where the prediction failed).
    V_N_final : float
        ``V_N(x(T))`` (``inf`` when that solve failed).
    solves : int
    failures : list of dict
        ``{"step", "what"}`` of every failed solve.
    """

    T: int
    M_max: int
    loop_7b: np.ndarray
    pred_7b: np.ndarray
    pred_7a: np.ndarray
    how_loop: np.ndarray
    how_7b: np.ndarray
    how_7a: np.ndarray
    Z: np.ndarray
    V_N_final: float
    solves: int
    failures: list[dict] = field(default_factory=list)


def _stage_costs(cost, Z: np.ndarray, W: np.ndarray, Wprev: np.ndarray | None = None) -> np.ndarray:
    """``l(z_i, w_i)`` for arrays of states (..., n) and inputs (..., m) (``Wprev``: rates)."""
    if hasattr(cost, "stage_many"):
        shape = Z.shape[:-1]
        flat = [Z.reshape(-1, Z.shape[-1]), W.reshape(-1, W.shape[-1])]
        if Wprev is not None:
            flat.append(Wprev.reshape(-1, Wprev.shape[-1]))
        return cost.stage_many(*flat).reshape(shape)
    out = np.empty(Z.shape[:-1])
    for idx in np.ndindex(*Z.shape[:-1]):
        out[idx] = cost.stage(Z[idx], W[idx])
    return out


class _Batch(NamedTuple):
    status: tuple
    value: np.ndarray
    inputs: np.ndarray
    states: np.ndarray


def _solve_each(ctrl, X: np.ndarray, U_prev: np.ndarray) -> _Batch:
    """Solve at each row of ``X`` with its own ``u(-1)`` (input rates): values and statuses."""
    sols = [ctrl.solve(x, u_prev=up) for x, up in zip(X, U_prev, strict=True)]
    value = np.array([s.value if s.ok else np.nan for s in sols], dtype=float)
    return _Batch(tuple(s.status for s in sols), value, np.zeros(0), np.zeros(0))


def _plans_from(ctrl, X: np.ndarray, U_prev: np.ndarray, N: int, n: int, m: int) -> _Batch:
    """The ``(N-1)``-step plans from each ``(x(k+1), u(k))``: states (T, N, n), inputs (T, N-1, m)."""
    T = X.shape[0]
    states, inputs = np.full((T, N, n), np.nan), np.full((T, N - 1, m), np.nan)
    status, value = [], np.full(T, np.nan)
    for k in range(T):
        sol = ctrl.solve(X[k], u_prev=U_prev[k])
        status.append(sol.status)
        if sol.ok:
            value[k] = sol.value
            states[k] = np.asarray(sol.states, dtype=float)[:N]
            inputs[k] = np.asarray(sol.inputs, dtype=float).reshape(N - 1, m)
    return _Batch(tuple(status), value, inputs, states)


def _terminal_costs(cost, Z: np.ndarray) -> np.ndarray:
    """The terminal cost at each row of ``Z`` (K, n): ``(z - x_s)'P(z - x_s)`` for quadratic costs."""
    P = getattr(cost, "P", None)
    if hasattr(cost, "stage_many"):  # a QuadraticCost or a StageCost (about its target x_s)
        if P is None:
            return np.zeros(Z.shape[0])
        E = Z - getattr(cost, "x_s", 0.0)
        return np.einsum("ki,ij,kj->k", E, P, E)
    return np.array([cost.terminal(z) for z in Z])


def _numerators_7a(ev, zs, ws, values, steps, M_max: int, failures: list) -> tuple[np.ndarray, int]:
    """``V_{Ñ'+1}(z_{M'-1})`` for every ``M' <= M_max`` (columns), one pass per ``M'``.

    ``M' = 1`` is ``V_N(x(k+1))`` from the loop; the others are solved in the loop's order (so
    that the warm starts stay useful), with rates state by state.  Failed solves are ``inf``
    and recorded in ``failures``.  Returns the numerators and the solves spent.
    """
    N = ev.problem.N
    rates = bool(getattr(ev.problem, "has_rates", False))
    nums = np.empty((zs.shape[0], M_max))
    solves = 0
    for Mp in range(1, M_max + 1):
        Nt, zj = N - Mp, zs[:, Mp - 1]
        if Mp == 1:
            nums[:, 0] = values[steps + 1]
            continue
        tail = ev.tail(Nt + 1)
        if rates and isinstance(tail, ConstraintHorizonMPC):  # V_{Ñ'+1}(z_{M'-1}, w_{M'-2})
            batch = tail.solve_many(zj, u_prev=ws[:, Mp - 2])
        elif rates:  # state by state
            batch = _solve_each(tail, zj, ws[:, Mp - 2])
        elif isinstance(tail, ConstraintHorizonMPC) and (
            lean := tail._values_of_checked(zj)  # predicted states: valid by construction
        ):
            codes, v = lean
            status = [STATUS_OF_CODE[c] for c in codes.tolist()] if codes.any() else None
            batch = None
        else:
            batch = tail.solve_many(zj)
        if batch is not None:
            v, status = batch.value, batch.status
        solves += len(zj)
        if np.isfinite(v).all():
            nums[:, Mp - 1] = v
            continue
        bad = ~np.isfinite(v)
        nums[:, Mp - 1] = np.where(bad, np.inf, v)
        for i in np.flatnonzero(bad):
            failures.append(
                {"step": int(steps[i]), "what": f"V_{Nt + 1}(z_{Mp - 1}) ({status[i]})"}
            )
    return nums, solves


def evaluate_proof_set(
    ev: ValueFunctionEvaluator,
    closed_loop,
    M_max: int,
    ratios: RatioEvaluator,
) -> ProofSetData:
    """Evaluate every inequality of the proof set along ``closed_loop`` for ``M' <= M_max``.

    The predictions from ``x(1) .. x(T)`` are solved in one pass of the ``(N-1)``-step tail
    controller (``plan_many``), and the numerators of (7a) in one pass per ``M'``
    (``solve_many``), each in the loop's order so that the warm starts stay useful; the
    ratios of every entry, all steps and horizons, are formed in one pass
    (:meth:`~chmpc.certificates.beta.RatioEvaluator.ratio_codes`).

    Parameters
    ----------
    ev : ValueFunctionEvaluator
        Of the controller that ran the loop.
    closed_loop : ClosedLoopResult
    M_max : int
        The largest admissible ``M'`` (>= 1), see :mod:`chmpc.certificates.horizons`.
    ratios : RatioEvaluator

    Returns
    -------
    ProofSetData
    """
    prob = ev.problem
    N, n_x, cost = prob.N, prob.n_x, stage_cost_of(prob)
    T = closed_loop.T
    X = np.asarray(closed_loop.states, dtype=float)
    failures: list[dict] = []
    solves = 0
    # V_N(x(T)): the last successor's value (7a with M' = 1 at the last step, a posteriori)
    rates = bool(getattr(prob, "has_rates", False))
    U = np.asarray(closed_loop.inputs, dtype=float)
    V_N_final = np.inf
    if T:
        sol = ev.tail(N).solve(X[T], **({"u_prev": U[T - 1]} if rates else {}))
        solves += 1
        if sol.ok:
            V_N_final = float(sol.value)
        else:
            failures.append({"step": T, "what": f"V_N(x({T})) ({sol.status})"})
    values = np.append(np.asarray(closed_loop.values, dtype=float)[:T], V_N_final)
    # the (N-1)-step predictions from x(1) .. x(T)
    if not T:
        plans = None
    elif rates and not isinstance(ev.tail(N - 1), ConstraintHorizonMPC):
        plans = _plans_from(ev.tail(N - 1), X[1 : T + 1], U[:T], N, n_x, prob.n_u)
    elif rates:  # one u(-1) per state: u(k) before x(k+1)
        plans = ev.tail(N - 1).plan_many(X[1 : T + 1], u_prev=U[:T])
    else:
        plans = ev.tail(N - 1).plan_many(X[1 : T + 1])
    solves += T
    ok = np.array([s is SolveStatus.OPTIMAL for s in plans.status], dtype=bool) if T else []
    for k in np.flatnonzero(~np.asarray(ok, dtype=bool)):
        failures.append({"step": int(k), "what": f"V_{N - 1}(x({k + 1})) ({plans.status[k]})"})
    # every entry in one ratio pass: (7b) with n = N at x(k), then those along the predictions
    entries = [(False, np.full(T, N), X[:T], values[:T], closed_loop.stage_costs[:T])]
    Z = np.full((T, M_max, n_x), np.nan)
    K = int(np.count_nonzero(ok)) if T else 0
    if K:
        zs, ws = plans.states[ok, :N], plans.inputs[ok]  # z_0 .. z_{N-1}, w_0 .. w_{N-2}
        # with rates, w_{j-1} of each predicted state (w_{-1} = u(k), the input before z_0)
        wprev = np.concatenate([U[:T][ok][:, None, :], ws[:, :-1]], axis=1) if rates else None
        stage = _stage_costs(cost, zs[:, : N - 1], ws, wprev)  # (K, N-1)
        tail = (
            np.cumsum(stage[:, ::-1], axis=1)[:, ::-1]
            + _terminal_costs(cost, zs[:, N - 1])[:, None]
        )  # V_{N-1-j}(z_j)
        Z[ok] = zs[:, :M_max]
        J = M_max - 1
        # (7b) with n = N-1-j at z_j
        entries.append(
            (
                False,
                np.tile(N - 1 - np.arange(J), K),
                zs[:, :J].reshape(K * J, n_x),
                tail[:, :J].reshape(-1),
                stage[:, :J].reshape(-1),
            )
        )
        nums, n_solves = _numerators_7a(ev, zs, ws, values, np.flatnonzero(ok), M_max, failures)
        solves += n_solves
        # (7a) with Ñ' = N - M' at z_{M'-1}
        entries.append(
            (
                True,
                np.tile(N - np.arange(1, M_max + 1), K),
                zs[:, :M_max].reshape(K * M_max, n_x),
                nums.reshape(-1),
                tail[:, :M_max].reshape(-1),
            )
        )
    sizes = [e[1].size for e in entries]
    v, h = ratios.ratio_codes(
        np.repeat([e[0] for e in entries], sizes),
        np.concatenate([e[1] for e in entries]),
        np.concatenate([e[2] for e in entries]),
        np.concatenate([np.asarray(e[3], dtype=float) for e in entries]),
        np.concatenate([np.asarray(e[4], dtype=float) for e in entries]),
    )
    loop_7b, how_loop = v[:T], h[:T]
    pred_7b = np.full((T, max(M_max - 1, 0)), np.inf)
    pred_7a = np.full((T, M_max), np.inf)
    how_7b = np.full(pred_7b.shape, FAILED, dtype=np.int8)
    how_7a = np.full(pred_7a.shape, FAILED, dtype=np.int8)
    if K:
        i, j = T, T + sizes[1]
        pred_7b[ok], how_7b[ok] = v[i:j].reshape(K, M_max - 1), h[i:j].reshape(K, M_max - 1)
        pred_7a[ok], how_7a[ok] = v[j:].reshape(K, M_max), h[j:].reshape(K, M_max)
    return ProofSetData(
        T,
        M_max,
        np.asarray(loop_7b, dtype=float),
        pred_7b,
        pred_7a,
        how_loop,
        how_7b,
        how_7a,
        Z,
        float(V_N_final),
        solves,
        failures,
    )
