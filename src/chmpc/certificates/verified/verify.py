"""Theorem 1 verified over a polytope of starts (linear problems): :func:`verify_set`.

The argument (``docs/theory.md``, "Verified certificates over a set"):

1. ``V_N`` is convex with a convex domain (the projection of the QP's feasible polyhedron), so
   the polytope ``S`` lies in the MPC's feasible set iff its vertices do, and
   ``V_N <= c = max_v V_N(v)`` on ``S``.  An infeasible vertex is returned as a witness.
2. For a start in ``S`` the proof of Theorem 1 uses (7b, ``N``) at ``x(k)``, with
   ``V_N(x(k)) <= V_N(x(0)) <= c`` while the decrease holds; (7b, ``N-1-j``) at the predicted
   ``z_j`` from ``x(k+1)``, whose tail value is at most ``V_{N-1}(x(k+1)) = V_N(x(k)) - l <= c``
   (Bellman); and (7a) at ``z_{M'-1}``, with ``V_Ñ'(z_{M'-1}) <= c``.  So each row holds at
   every state where the proof uses it if it holds on its sublevel set, and by induction over
   ``k`` the decrease holds at every step: the bounds are a guarantee for every start in ``S``.
3. Each row's supremum over its sublevel set is bounded from the explicit MPC's critical
   regions where they provably cover the set's outer polytope
   (:mod:`chmpc.certificates.verified.explicit`), else by branch and bound over simplices
   (:mod:`chmpc.certificates.verified.branch_bound`), with one QP or cone program per simplex
   and the Riccati closed form where no constraint is active.
"""

from __future__ import annotations

import math
import time

import numpy as np

from chmpc._validation import as_float_array, as_int, as_scalar
from chmpc.certificates.near_origin import UnconstrainedTails
from chmpc.certificates.per_inequality import per_row_alpha
from chmpc.certificates.scope import theorem1_horizons
from chmpc.certificates.theorem1 import alpha_from_beta
from chmpc.certificates.verified.polytopes import chebyshev_center, unique_points
from chmpc.certificates.verified.result import VerifiedSetCertificate
from chmpc.certificates.verified.rows import ROUTES, RowTask, Values, bound_rows
from chmpc.certificates.verified.tails import SOLVE_RTOL
from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.constraints import AffineCBF
from chmpc.model.cost import QuadraticCost
from chmpc.model.problem import MPCProblem

__all__ = ["verify_set", "polytope_vertices"]


def polytope_vertices(A, b) -> np.ndarray:
    """The vertices of the bounded polytope ``{x : A x <= b}`` (rows of the returned array).

    Raises
    ------
    ConfigurationError
        When the polytope is empty, unbounded or has an empty interior.
    """
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    A = as_float_array("A", A, "matrix")
    b = as_float_array("b", b, "vector")
    if A.ndim != 2 or b.shape != (A.shape[0],):
        raise ConfigurationError(f"A, b: expected shapes (k, n) and (k,), got {A.shape}, {b.shape}")
    d = A.shape[1]
    ball = chebyshev_center(A, b)
    if ball is None or ball[1] <= 1e-12:
        raise ConfigurationError("the polytope is empty, unbounded or has an empty interior")
    for i in range(d):
        for s in (1.0, -1.0):
            c = np.zeros(d)
            c[i] = s
            if linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * d).status == 3:
                raise ConfigurationError(f"the polytope is unbounded in x{i + 1}")
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), ball[0])
    return unique_points(hs.intersections, 1e-9)


def _controller(problem) -> ConstraintHorizonMPC:
    if isinstance(problem, MPCProblem):
        return ConstraintHorizonMPC.from_problem(problem)
    if not isinstance(problem, ConstraintHorizonMPC):
        raise ConfigurationError(
            "controller: verified set certificates are for linear problems (ConstraintHorizonMPC"
            f" or MPCProblem), got {type(problem).__name__}"
        )
    return problem


def _check_scope(prob) -> None:
    if not isinstance(prob.cost, QuadraticCost) or getattr(prob, "target", None) is not None:
        raise ConfigurationError(
            "controller: verified set certificates need a plain quadratic cost about the origin"
            " (no set-point, output or rate weights)"
        )
    if getattr(prob.cost, "Qy", None) is not None or getattr(prob.cost, "Rdu", None) is not None:
        raise ConfigurationError(
            "controller: verified set certificates need x'Qx + u'Ru (no output or rate weights)"
        )


def _state_rows(prob, Vx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)``: the enforced state polytopes and barriers (``h >= 0``) that ``S`` satisfies.

    Every state where the proof uses Assumption 1 satisfies them: ``x(0)`` is in ``S``, the
    later loop states and the predicted states the proof uses are constrained successors
    (every group with ``M_g >= 1`` has ``M_g >= M'``), and a CBF condition keeps ``h >= 0`` from
    ``h(x(0)) >= 0`` on.  A group that a vertex of ``S`` violates is left out.
    """
    cons = prob.constraints
    hp, hb, _ = cons.split(prob.horizons)
    A, b = [], []
    for poly, h in zip(cons.state_polytopes, hp, strict=True):
        if h >= 1 and (Vx @ poly.H.T <= poly.h + 1e-12).all():
            A.append(poly.H)
            b.append(poly.h)
    for bar, h in zip(cons.barriers, hb, strict=True):
        plain = type(bar) is AffineCBF  # a higher-order CBF keeps psi_{r-1} >= 0, not h itself
        if plain and h >= 1 and (Vx @ bar.c + bar.d >= -1e-12).all():
            A.append(-bar.c[None, :])
            b.append(np.array([bar.d]))
    if not A:
        return np.zeros((0, prob.n_x)), np.zeros(0)
    return np.vstack(A), np.concatenate(b)


def verify_set(
    controller: ConstraintHorizonMPC | MPCProblem,
    vertices=None,
    *,
    A=None,
    b=None,
    M_eff: int | None = None,
    rtol: float = 1e-3,
    max_simplices: int = 20_000,
    workers: int = 1,
    dask: str | None = None,
    route: str = "auto",
) -> VerifiedSetCertificate:
    """Verify Theorem 1 (one bound per inequality) for every start in a polytope ``S``.

    Parameters
    ----------
    controller : ConstraintHorizonMPC or MPCProblem
        A linear problem with a quadratic cost ``x'Qx + u'Ru`` about the origin, hard
        polytopic constraints and affine CBFs (no input rates, reference or soft groups).
    vertices : array_like (V, n_x), optional
        The vertices of ``S`` (its convex hull is the starting set).
    A, b : array_like, optional
        Or ``S = {x : A x <= b}`` (bounded, with an interior).
    M_eff : int, optional
        The constraint horizon ``M'`` of the theorem (default: every admissible one is tried,
        the rows of (7b) shared between them, and the largest guaranteed alpha is returned).
    rtol : float
        Each row's branch and bound stops when its bound is within ``rtol (1 + lower)`` of the
        largest entry met.
    max_simplices : int
        The budget of simplices per row (past it the bound is still an upper bound, looser).
    workers : int
        Rows bounded in parallel on this many processes (each row is independent).
    dask : str, optional
        Or on a Dask cluster: a scheduler address, or ``"local"`` for a ``LocalCluster`` of
        ``workers`` processes.
    route : {"auto", "explicit", "simplices"}
        How each row is bounded: ``"explicit"`` from the critical regions of the explicit MPC
        (:mod:`chmpc.certificates.verified.explicit`; a row whose coverage is not proved falls
        back to branch and bound, and says so), ``"simplices"`` by branch and bound over
        simplices only, ``"auto"`` the explicit route with a budget of
        ``EXPLICIT_REGIONS["auto"]`` critical regions per tail, then branch and bound
        (``docs/verified.md``, "Scale"). ``RowBound.route`` tells which route gave each row.

    Returns
    -------
    VerifiedSetCertificate
        A guarantee (``guaranteed``), or a witness vertex where the MPC is infeasible, or the
        reason no guarantee was found.
    """
    t0 = time.perf_counter()
    ctrl = _controller(controller)
    prob = ctrl.problem
    _check_scope(prob)
    Vx = _vertices(prob, vertices, A, b)
    rtol = as_scalar("rtol", rtol)
    if not 0 < rtol < 1:
        raise ConfigurationError(f"rtol: must lie in (0, 1), got {rtol}")
    max_simplices = as_int("max_simplices", max_simplices, 1)
    workers = as_int("workers", workers, 1)
    if route not in ROUTES:
        raise ConfigurationError(f"route: expected one of {', '.join(ROUTES)}, got {route!r}")
    if dask is not None and (not isinstance(dask, str) or not dask.strip()):
        raise ConfigurationError(f"dask: expected a scheduler address or 'local', got {dask!r}")
    adm = theorem1_horizons(prob)
    N, M = prob.N, prob.M
    out = VerifiedSetCertificate(N, M, None, Vx, np.full(len(Vx), np.nan), None, None)
    if not adm.applicable:
        out.reason = f"Theorem 1 does not apply: {adm.reason}"
        return out
    if M_eff is None:
        choices = adm.values[::-1]
    else:
        Mp = as_int("M_eff", M_eff, 1)
        if Mp not in adm.values:
            raise ConfigurationError(f"M_eff: must be an admissible M' in 1..{adm.M_max}, got {Mp}")
        choices = (Mp,)
    values = Values(ctrl, UnconstrainedTails(prob))
    VN = values(Vx, (N,))[0][N]
    out.vertex_VN = VN
    bad = np.nonzero(~np.isfinite(VN))[0]
    if bad.size:
        out.M_eff = choices[0]
        out.witness = Vx[int(bad[0])].copy()
        out.reason = "the MPC is infeasible at a vertex of S (the witness)"
        out.seconds = time.perf_counter() - t0
        return out
    c = max(float(VN.max()) * (1 + SOLVE_RTOL) + 1e-12, 1e-12)
    out.level = c
    specs = [("7a", N - Mp) for Mp in choices]
    specs += [("7b", n) for n in range(N - max(choices) + 1, N + 1)]
    common = (prob, ctrl.solver, dict(ctrl.solver_options or {}))
    tasks = [
        RowTask(*common, k, n, c, _state_rows(prob, Vx), rtol, max_simplices, route)
        for k, n in specs
    ]
    rows = dict(zip(specs, bound_rows(tasks, workers, dask), strict=True))
    out.bounded = list(rows.values())

    _choose(out, rows, choices)
    out.solves = sum(r.solves for r in rows.values())
    out.seconds = time.perf_counter() - t0
    return out


def _vertices(prob, vertices, A, b) -> np.ndarray:
    """The vertices of ``S`` from either form, checked."""
    if (vertices is None) == (A is None):
        raise ConfigurationError("S: give either vertices or A and b")
    if vertices is None:
        Vx = polytope_vertices(A, b)
    else:
        Vx = as_float_array("vertices", vertices, "array")
    if Vx.ndim != 2 or Vx.shape[1] != prob.n_x or Vx.shape[0] < 1 or not np.isfinite(Vx).all():
        raise ConfigurationError(f"vertices: expected finite numbers of shape (V, {prob.n_x})")
    return Vx


def _choose(out: VerifiedSetCertificate, rows: dict, choices) -> None:
    """Fill ``out`` with the ``M'`` of largest guaranteed alpha (every candidate recorded)."""
    best = None
    N = out.N
    for Mp in choices:
        Nt = N - Mp
        trial = VerifiedSetCertificate(N, out.M, Mp, out.vertices, out.vertex_VN, None, out.level)
        trial.rows = [rows["7a", Nt]] + [rows["7b", n] for n in range(Nt + 1, N + 1)]
        _conclude(trial, Mp)
        out.candidates.append({"M": Mp, "alpha": trial.alpha})
        key = (trial.guaranteed, -math.inf if trial.alpha is None else trial.alpha)
        if best is None or key > best[0]:
            best = (key, trial)
    trial = best[1]
    for name in ("M_eff", "rows", "alpha", "beta", "alpha_paper", "sampled_alpha", "guaranteed"):
        setattr(out, name, getattr(trial, name))
    out.reason = trial.reason


def _conclude(out: VerifiedSetCertificate, Mp: int) -> None:
    """The alpha of the rows' verified bounds (and the sampled estimate from the largest met)."""
    up = np.array([[r.upper] for r in out.rows])
    lo = np.array([[r.lower] for r in out.rows])
    if np.isfinite(lo).all():
        out.sampled_alpha = per_row_alpha(lo)
    missing = [r.label for r in out.rows if not r.verified]
    if missing:
        out.reason = "no finite bound for the row(s) " + ", ".join(missing)
        return
    out.alpha = per_row_alpha(up)
    out.beta = float(up.max())
    out.alpha_paper = alpha_from_beta(max(out.beta, 0.0), Mp)
    if not out.alpha > 0:
        out.reason = f"alpha = {out.alpha:.4g} <= 0 with the verified row bounds"
        return
    out.guaranteed = True
