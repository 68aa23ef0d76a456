"""The beta matrix of Assumption 1 over a set of states (conditions 7a and 7b)."""

from __future__ import annotations

import math

import numpy as np

from chmpc.certificates.value_functions import ValueFunctionEvaluator

__all__ = ["DENOMINATOR_TOL"]

DENOMINATOR_TOL = 1e-10


def _beta_matrix(
    ev: ValueFunctionEvaluator,
    states: np.ndarray,
    known_VN: np.ndarray | None,
    known_u: np.ndarray | None,
    tol_abs: float,
) -> tuple[np.ndarray, list[dict], int]:
    """Fill the (M+1, T) beta matrix; return it, the exclusions and the number of solves.

    ``known_VN[k]`` and ``known_u[k]`` (``V_N`` and ``mu_N`` at state k, e.g. from the closed
    loop) are used where finite instead of solving the N-step problem again.
    """
    prob = ev.problem
    N, M = prob.N, prob.M
    Nt = N - M
    T = states.shape[0]
    B = np.full((M + 1, T), np.nan)
    excluded: list[dict] = []
    solves = 0
    ns = list(range(Nt, N + 1))
    for k in range(T):
        x = states[k]
        reuse = (
            known_VN is not None
            and known_u is not None
            and np.isfinite(known_VN[k])
            and np.isfinite(known_u[k]).all()
        )
        need = ns[:-1] if reuse else ns
        vf = ev.evaluate(x, need)
        solves += sum(1 for n in need if n > 0)
        V, stage = dict(vf.V), dict(vf.stage)
        if reuse:
            V[N], stage[N] = float(known_VN[k]), prob.cost.stage(x, known_u[k])
        # row 0: V_{Ñ+1} / V_Ñ - 1
        den, num = V.get(Nt, math.nan), V.get(Nt + 1, math.nan)
        if Nt == 0:
            excluded.append(
                {"row": 0, "sample": k, "reason": "V_0 = 0 (no unconstrained tail, M = N)"}
            )
        elif not (np.isfinite(den) and np.isfinite(num)):
            excluded.append({"row": 0, "sample": k, "reason": "a value-function solve failed"})
        elif den < tol_abs:
            excluded.append(
                {"row": 0, "sample": k, "reason": f"denominator V_{Nt} = {den:.3g} below tolerance"}
            )
        else:
            B[0, k] = num / den - 1.0
        for r in range(1, M + 1):
            n = Nt + r
            num, den = V.get(n, math.nan), stage.get(n, math.nan)
            if not (np.isfinite(den) and np.isfinite(num)):
                excluded.append({"row": r, "sample": k, "reason": "a value-function solve failed"})
            elif den < tol_abs:
                excluded.append(
                    {
                        "row": r,
                        "sample": k,
                        "reason": f"denominator l(x, mu_{n}) = {den:.3g} below tolerance",
                    }
                )
            else:
                B[r, k] = num / den - 1.0
    return B, excluded, solves
