"""The closed-form pieces of Theorem 1: alpha from beta, the threshold beta*(M), the stability horizon."""

from __future__ import annotations

import math

from scipy.optimize import brentq

from chmpc._validation import as_int, as_scalar

__all__ = ["alpha_from_beta", "alpha_of", "beta_threshold", "stability_constraint_horizon"]


def alpha_from_beta(beta: float, M: int) -> float:
    """Theorem 1: ``alpha = 1 - beta**(M+1) / (beta+1)**(M-1)``.

    Parameters
    ----------
    beta : float
        ``beta >= 0`` (a non-positive beta from the data is used as 0: Assumption 1 then holds
        for every beta > 0, and ``alpha -> 1``).
    M : int
        Constraint horizon ``M = N - Ñ >= 1``.

    Returns
    -------
    float
        Computed in logarithms, so it does not overflow for large ``M``.
    """
    return alpha_of(as_scalar("beta", beta), as_int("M", M, 1))


def alpha_of(beta: float, M: int) -> float:
    """:func:`alpha_from_beta` of a float ``beta`` (not NaN) and an int ``M >= 1``, unchecked.

    For callers whose beta is an entry they found themselves (a candidate's largest entry).
    """
    if beta <= 0.0:
        return 1.0
    log_ratio = (M + 1) * math.log(beta) - (M - 1) * math.log1p(beta)
    if log_ratio > 700:
        return -math.inf
    return 1.0 - math.exp(log_ratio)


def beta_threshold(M: int) -> float:
    """The ``beta*(M)`` with ``alpha = 0``: the root of ``(b+1)**(M-1) = b**(M+1)``.

    ``alpha > 0`` iff ``beta < beta_threshold(M)``.  Reference values: M=1: 1, M=2: 1.3247,
    M=3: 1.6180, M=5: 2.1479, M=10: 3.2955.
    """
    M = as_int("M", M, 1)

    def g(b: float) -> float:
        return (M - 1) * math.log1p(b) - (M + 1) * math.log(b)

    hi = 2.0
    while g(hi) > 0:
        hi *= 2.0
    return brentq(g, 1e-12, hi, xtol=1e-14, rtol=1e-15)


def stability_constraint_horizon(beta: float) -> tuple[int, float]:
    """The smallest constraint horizon with ``alpha > 0`` for a given ``beta`` (strict form).

    With ``r = (log(beta+1) + log(beta)) / (log(beta+1) - log(beta))``, ``alpha > 0`` iff
    ``M > r``, so the smallest such ``M`` is ``floor(r) + 1`` (also when ``r`` is an integer,
    where the paper's ceiling would give ``alpha = 0``).

    An ``r`` within ``1e-9`` (or a few ulps, for huge ``r``) of an integer ``k`` is taken as ``k``: then
    ``alpha(beta, k)`` is zero up to rounding, and the answer is ``k + 1``.  The denominator
    is computed as ``log1p(1/beta)``, which does not cancel for large beta.

    Returns
    -------
    (int, float)
        ``(floor(r) + 1, r)``; for ``beta <= 0`` it is ``(1, -inf)``.
    """
    beta = as_scalar("beta", beta)
    if beta <= 0.0:
        return 1, -math.inf
    r = (math.log1p(beta) + math.log(beta)) / math.log1p(1.0 / beta)
    k = round(r)
    base = k if abs(r - k) <= max(1e-9, 8 * 2.2e-16 * abs(r)) else math.floor(r)
    return max(1, base + 1), r
