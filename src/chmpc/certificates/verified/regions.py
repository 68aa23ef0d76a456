"""Exact bounds on a simplex that lies in one critical region of a tail problem.

Where every vertex of a simplex ``T`` has the same active constraints (every constraint with a
positive multiplier at some vertex is active at all of them), the interpolations of the
vertices' optimal plans and multipliers satisfy the KKT conditions at every state of ``T``:
primal feasibility by convexity, stationarity because it is linear in ``(x, U, nu)``, dual
feasibility as a convex combination, and complementarity because each slack of a constraint in
the support is linear and zero at every vertex.  So on ``T`` the optimal plan is the
interpolation ``U(lambda) = U_V lambda`` (the law of the explicit MPC on this region), and
``V_n``, ``l(x, mu_n(x))`` are quadratic forms of the barycentric coordinates ``lambda``.

The supremum of a ratio of two quadratic forms ``lambda'A lambda / lambda'B lambda`` over the
simplex (``B`` positive definite on it) is attained where its gradient vanishes on the face of
the support of ``lambda``: an eigenvector of the face's ``(A_F, B_F)`` with entries of one sign.
:func:`max_ratio_on_simplex` enumerates the faces, so it is exact (``2^(d+1) - 1`` small
eigenproblems).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import nnls

__all__ = [
    "KKTPoint",
    "kkt_point",
    "same_region",
    "region_forms",
    "max_ratio_on_simplex",
    "max_ratio_and_point",
]

_ACTIVE_TOL = 1e-9
_STATIONARY_TOL = 1e-8
_NU_TOL = 0.0
"""Multipliers above this count in the support: every positive one (NNLS gives exact zeros off
the support), since ignoring a small one would leave the interpolated plan only nearly optimal."""


@dataclass(frozen=True)
class KKTPoint:
    """The optimal plan of a tail at one state, with its multipliers and active rows."""

    U: np.ndarray
    nu: np.ndarray
    active: np.ndarray


def kkt_point(prog, x: np.ndarray) -> KKTPoint | None:
    """Solve the tail's QP at ``x`` (DAQP) and recover its multipliers (``None``: no KKT point).

    The multipliers solve the stationarity ``H U + F x + C_A' nu = 0`` on the active rows by
    nonnegative least squares; a residual above ``1e-8`` relative gives ``None``.
    """
    import daqp

    nx, k = prog.n_x, prog.n_qp_rows
    C = prog.Cz[:k]
    Cx, CU = C[:, :nx], C[:, nx:]
    rhs = prog.cz[:k] - Cx @ x
    f = prog.F @ x
    if k:
        sense = np.zeros(k, dtype=np.int32)
        U, _, flag, _ = daqp.solve(prog.H, f, CU, rhs, np.full(k, -1e30), sense)
    else:
        U, flag = np.linalg.solve(prog.H, -f), 1
    if flag not in (1, 2):
        return None
    U = np.asarray(U, dtype=float)
    slack = rhs - CU @ U
    scale = 1.0 + np.abs(rhs) + np.abs(CU @ U)
    if (slack < -_ACTIVE_TOL * scale).any():
        return None
    active = slack <= _ACTIVE_TOL * scale
    g = prog.H @ U + f
    nu = np.zeros(k)
    if active.any():
        coef, res = nnls(CU[active].T, -g)
        nu[active] = coef
    else:
        res = float(np.linalg.norm(g))
    if res > _STATIONARY_TOL * (1.0 + np.linalg.norm(prog.H @ U) + np.linalg.norm(f)):
        return None
    return KKTPoint(U, nu, active)


def same_region(points: list[KKTPoint | None]) -> bool:
    """Whether the interpolated plans and multipliers are KKT points on the whole simplex."""
    if any(p is None for p in points):
        return False
    nus = np.array([p.nu for p in points])
    if nus.size == 0:
        return True
    support = (nus > _NU_TOL * (1.0 + np.abs(nus).max())).any(axis=0)
    act = np.array([p.active for p in points])
    return bool(act[:, support].all())


def region_forms(prog, V: np.ndarray, points: list[KKTPoint]) -> tuple[np.ndarray, np.ndarray]:
    """``(A_V, A_l)``: ``V_n`` and ``l(x, mu_n(x))`` on the simplex as forms of ``lambda``.

    With ``z(lambda) = [V lambda; U_V lambda]``, ``V_n = 0.5 z'Wz`` and ``l = z'Sz``.
    """
    Z = np.vstack([V, np.array([p.U for p in points]).T])
    AV = 0.5 * Z.T @ prog.W @ Z
    Al = Z.T @ prog.S @ Z
    return 0.5 * (AV + AV.T), 0.5 * (Al + Al.T)


def max_ratio_on_simplex(A: np.ndarray, B: np.ndarray) -> float:
    """``sup lambda'A lambda / lambda'B lambda`` over the simplex (exact; ``inf`` if B can vanish)."""
    return max_ratio_and_point(A, B)[0]


def max_ratio_and_point(A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray | None]:
    """The supremum of :func:`max_ratio_on_simplex` and a maximiser ``lambda`` (sums to 1).

    On a face where ``B`` is singular but ``A`` is positive definite (a denominator that is a
    form of ``x`` alone, e.g. ``V_n`` under a linear law, has ``B``'s null vector ``T lambda =
    0``), the stationary points solve the definite pencil ``B lambda = s A lambda`` instead,
    with ``r = 1 / s``; a null vector of ``B`` with entries of one sign (``B`` vanishes on the
    face) or a null space of dimension two or more gives ``inf``.  ``(inf, None)`` where neither
    form is positive definite on a face.
    """
    k = A.shape[0]
    best, arg = -math.inf, None
    for size in range(1, k + 1):
        for face in itertools.combinations(range(k), size):
            f = list(face)
            Af, Bf = A[np.ix_(f, f)], B[np.ix_(f, f)]
            for r, v in _face_stationary(Af, Bf):
                if not math.isfinite(r):
                    return math.inf, None
                if r > best:
                    best = r
                    arg = np.zeros(k)
                    arg[f] = np.abs(v) / np.abs(v).sum()
    return best, arg


def _one_sign(v: np.ndarray) -> bool:
    tol = 1e-12 * np.abs(v).max()
    return bool((v > tol).all() or (v < -tol).all())


#: A stationary pair ``(r, v)`` of a pencil is taken where its Rayleigh quotient agrees with
#: ``r`` to this (relative): with a denominator form that is singular but for round-off (a
#: form of ``x`` alone), ``eigh(A, B)`` runs without error and may return pairs that are not
#: stationary points at all, whose ``r`` lies above or below the supremum.
_RAYLEIGH_RTOL = 1e-8

#: The largest condition number of the denominator form of a pencil that is trusted.
_COND_MAX = 1e10

_EPS = float(np.finfo(float).eps)


def _face_stationary(Af: np.ndarray, Bf: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """The ratio's stationary points with entries of one sign on a face: ``(r, lambda)``.

    From the pencil ``A v = r B v`` where every pair it gives is a true one to
    :data:`_RAYLEIGH_RTOL` (the numbers of a definite, well-conditioned ``B``).  Else from the
    pencil over the better-conditioned of the two forms (condition number at most
    :data:`_COND_MAX`), its pairs checked to its round-off: ``A v = r B v``, or ``B v = s A v``
    with ``r = 1 / s``, where an ``s`` within round-off of zero is a null vector of ``B``:
    one of one sign (``B`` vanishes on the face) or a null space of dimension two or more
    gives ``inf``.  ``inf`` where neither form is well enough conditioned, or the pairs are
    not true ones.
    """
    try:
        pencil = sla.eigh(Af, Bf)
    except np.linalg.LinAlgError:  # B not positive definite on this face
        pencil = None
    else:
        if _consistent(Af, Bf, *pencil, _RAYLEIGH_RTOL, 1e-12):
            return _one_signed(*pencil)
    cond_a, cond_b = _condition(Af), _condition(Bf)
    if min(cond_a, cond_b) > _COND_MAX:
        return [(math.inf, Bf[0])]
    if cond_b <= cond_a:
        return _pairs_over_b(Af, Bf, cond_b, pencil)
    return _pairs_over_a(Af, Bf, cond_a)


def _one_signed(w: np.ndarray, vec: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """The pairs ``(w_j, v_j)`` whose vector has entries of one sign."""
    return [(float(w[j]), vec[:, j]) for j in range(len(w)) if _one_sign(vec[:, j])]


def _condition(M: np.ndarray) -> float:
    """The condition number of a symmetric form, ``inf`` where it is not positive definite."""
    ev = np.linalg.eigvalsh(M)
    return float(ev[-1] / ev[0]) if ev[0] > 0 else math.inf


def _round_off(cond: float) -> float:
    """The relative round-off of a pencil over a denominator of condition number ``cond``."""
    return max(_RAYLEIGH_RTOL, 1e3 * _EPS * cond)


def _consistent(
    N: np.ndarray,
    D: np.ndarray,
    r: np.ndarray,
    vec: np.ndarray,
    rtol: float,
    atol: float,
    bounded: bool = False,
) -> bool:
    """Whether each column ``v`` of ``vec`` has ``v'N v = r v'D v``.

    To ``rtol`` relative, beside an absolute allowance of round-off (a pair with ``r = 0`` has
    ``v'N v`` of that size): ``atol max|N| v'D v``, or with ``bounded`` (the caller has
    bounded the denominator's condition number, so ``|v|^2`` is too)
    ``atol (max|N| + |r| max|D|) |v|^2``.
    """
    q = np.einsum("ij,ik,kj->j", vec, N, vec)
    p = np.einsum("ij,ik,kj->j", vec, D, vec)
    rp = r * p
    if bounded:
        size = np.abs(N).max() + np.abs(r) * np.abs(D).max()
        allow = atol * size * np.einsum("ij,ij->j", vec, vec)
    else:
        allow = atol * np.abs(N).max() * np.abs(p)
    tol = rtol * np.maximum(np.abs(q), np.abs(rp)) + allow
    return bool(np.all(np.abs(q - rp) <= tol))


def _pairs_over_b(
    Af: np.ndarray, Bf: np.ndarray, cond: float, pencil: tuple | None
) -> list[tuple[float, np.ndarray]]:
    """The pairs of ``A v = r B v`` (``B`` of condition number ``cond``), checked to its round-off.

    ``pencil``: ``eigh(A, B)`` as :func:`_face_stationary` computed it (``None``: it failed).
    """
    if pencil is None or not _consistent(
        Af, Bf, *pencil, _round_off(cond), 1e3 * _EPS, bounded=True
    ):
        return [(math.inf, Bf[0])]
    return _one_signed(*pencil)


def _pairs_over_a(Af: np.ndarray, Bf: np.ndarray, cond: float) -> list[tuple[float, np.ndarray]]:
    """The pairs of ``B v = s A v`` (``A`` of condition number ``cond``) as ``(1 / s, v)``."""
    unbounded = [(math.inf, Bf[0])]
    try:
        s, vec = sla.eigh(Bf, Af)
    except np.linalg.LinAlgError:
        return unbounded
    # s is found to about eps cond(A) of the largest: below that it is a null direction of B
    noise = _round_off(cond)
    null = np.abs(s) <= noise * max(np.abs(s).max(), 1e-300)
    if null.sum() > 1 or any(_one_sign(vec[:, j]) for j in np.nonzero(null)[0]):
        return unbounded
    keep = np.flatnonzero(~null)
    if keep.size and not _consistent(
        Bf, Af, s[keep], vec[:, keep], noise, 1e3 * _EPS, bounded=True
    ):
        return unbounded
    return [
        (1.0 / float(s[j]), vec[:, j])
        for j in range(len(s))
        if not null[j] and s[j] > 0 and _one_sign(vec[:, j])
    ]
