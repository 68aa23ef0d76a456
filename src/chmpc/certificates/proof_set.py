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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chmpc.certificates.beta import RatioEvaluator
from chmpc.certificates.value_functions import ValueFunctionEvaluator, stage_cost_of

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
    how_loop, how_7b, how_7a : ndarrays of str
        How each entry was evaluated (:data:`chmpc.certificates.beta.HOW`).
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


def evaluate_proof_set(
    ev: ValueFunctionEvaluator,
    closed_loop,
    M_max: int,
    ratios: RatioEvaluator,
) -> ProofSetData:
    """Evaluate every inequality of the proof set along ``closed_loop`` for ``M' <= M_max``.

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
    X = closed_loop.states
    loop_7b = np.full(T, np.nan)
    pred_7b = np.full((T, max(M_max - 1, 0)), np.nan)
    pred_7a = np.full((T, M_max), np.nan)
    how_loop = np.full(T, "", dtype=object)
    how_7b = np.full(pred_7b.shape, "", dtype=object)
    how_7a = np.full(pred_7a.shape, "", dtype=object)
    Z = np.full((T, M_max, n_x), np.nan)
    failures: list[dict] = []
    solves = 0
    # V_N(x(T)): the last successor's value (7a with M' = 1 at the last step, a posteriori)
    sol = ev.tail(N).solve(X[T]) if T else None
    solves += 1 if T else 0
    V_N_final = float(sol.value) if sol is not None and sol.ok else np.inf
    if sol is not None and not sol.ok:
        failures.append({"step": T, "what": f"V_N(x({T})) ({sol.status})"})
    values = np.append(np.asarray(closed_loop.values, dtype=float), V_N_final)
    pred = ev.tail(N - 1)
    for k in range(T):
        l_k = float(closed_loop.stage_costs[k])
        v_k = float(values[k]) if closed_loop.values.size > k else np.nan
        loop_7b[k], how_loop[k] = ratios.ratio("7b", N, X[k], v_k, l_k)
        sol = pred.solve(X[k + 1])
        solves += 1
        if not sol.ok:
            failures.append({"step": k, "what": f"V_{N - 1}(x({k + 1})) ({sol.status})"})
            pred_7b[k], pred_7a[k] = np.inf, np.inf
            how_7b[k], how_7a[k] = "failed", "failed"
            continue
        z, w = np.asarray(sol.states), np.asarray(sol.inputs)
        Z[k] = z[:M_max]
        stage = np.array([cost.stage(z[i], w[i]) for i in range(N - 1)])
        tail = np.cumsum(stage[::-1])[::-1] + cost.terminal(z[N - 1])  # V_{N-1-j}(z_j)
        for j in range(M_max - 1):
            pred_7b[k, j], how_7b[k, j] = ratios.ratio("7b", N - 1 - j, z[j], tail[j], stage[j])
        for Mp in range(1, M_max + 1):
            zj, Nt = z[Mp - 1], N - Mp
            if Mp == 1:
                num = float(values[k + 1])
            else:
                s = ev.tail(Nt + 1).solve(zj)
                solves += 1
                num = float(s.value) if s.ok else np.inf
                if not s.ok:
                    failures.append({"step": k, "what": f"V_{Nt + 1}(z_{Mp - 1}) ({s.status})"})
            pred_7a[k, Mp - 1], how_7a[k, Mp - 1] = ratios.ratio("7a", Nt, zj, num, tail[Mp - 1])
    return ProofSetData(
        T,
        M_max,
        loop_7b,
        pred_7b,
        pred_7a,
        how_loop,
        how_7b,
        how_7a,
        Z,
        V_N_final,
        solves,
        failures,
    )
