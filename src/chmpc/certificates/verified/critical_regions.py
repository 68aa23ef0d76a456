"""The critical regions of a tail's multiparametric QP over a polytope of states, with a coverage proof.

A tail's condensed QP (:class:`~chmpc.certificates.verified.tails.TailProgram`: rows
``Cx x + CU U <= c``) has, for an active set ``A`` whose rows ``CU_A`` are linearly independent,
the affine law and multipliers of the KKT system

    ``H U + F x + CU_A' nu = 0``,   ``CU_A U = c_A - Cx_A x``,

and its critical region is where that law is optimal: the inactive rows hold and ``nu >= 0``.
:func:`explore` finds the regions that meet a polytope ``P``: from the origin it steps across
each facet of each region found, solves the QP there (DAQP, :func:`~.regions.kkt_point`) and
takes its active set (or, where that set is degenerate, the rows with a positive multiplier),
then samples ``P`` for states that no region holds and starts again from them.

:func:`explore` also *proves* (or fails to prove) that the regions cover ``P``: the regions are
closed, their pairwise intersections have no interior (a linear program each, for the pairs
whose bounding boxes meet), and their volumes (qhull) sum to ``vol(P)`` to a relative
:data:`VOLUME_RTOL`.  Then ``P`` minus their union is relatively open in ``P`` with volume
below that tolerance: empty up to a sliver of that relative volume.  :func:`outer_polytope`
shrinks ``P`` to the domain of the tail where a vertex of ``P`` is infeasible: a Farkas
certificate of that vertex is a half-space that holds on the whole domain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from chmpc.certificates.verified.polytopes import chebyshev_center, unique_points

__all__ = [
    "VOLUME_RTOL",
    "CriticalRegion",
    "Exploration",
    "explore",
    "infeasible_vertex",
    "law_is_optimal",
    "outer_polytope",
    "region_of",
    "polytope_geometry",
]

#: Relative tolerance of the coverage proof: the regions' volumes must sum to vol(P) within it.
#: The sums met on the benchmark's cases (2-D N = 15, 30; 4-D N = 4, 6) differ from vol(P) by at
#: most 1.3e-15 relative, and by 1.4e-12 on a random problem of the tests (rounding of qhull's
#: volumes): 1e-10 leaves a margin of about 70 over the largest rounding seen.
VOLUME_RTOL = 1e-10
_LAW_TOL = 1e-9  # primal and dual feasibility of a law at a vertex, relative to the row's scale


@dataclass(frozen=True)
class CriticalRegion:
    """One active set's affine law on its region ``{x : A x <= b}`` (cut by the polytope ``P``).

    Attributes
    ----------
    active : tuple of int
        The active rows of the tail's QP.
    KU, kU : ndarray
        The plan ``U(x) = KU x + kU``.
    Knu, knu : ndarray
        The multipliers of the active rows ``nu(x) = Knu x + knu``.
    A, b : ndarray
        The region's half-spaces (rows of unit norm), ``P``'s included.
    vertices : ndarray (V, n_x)
    volume : float
    """

    active: tuple[int, ...]
    KU: np.ndarray
    kU: np.ndarray
    Knu: np.ndarray
    knu: np.ndarray
    A: np.ndarray
    b: np.ndarray
    vertices: np.ndarray
    volume: float

    def plan(self, X: np.ndarray) -> np.ndarray:
        """The law's plans at the rows of ``X``."""
        return X @ self.KU.T + self.kU

    def contains(self, x: np.ndarray, tol: float = 1e-12) -> bool:
        """Whether ``x`` satisfies the region's half-spaces (to ``tol``)."""
        return bool((self.A @ x <= self.b + tol).all())


@dataclass
class Exploration:
    """The regions found over ``P`` and whether they provably cover it."""

    regions: list[CriticalRegion]
    covered: bool
    volume: float
    volume_P: float
    solves: int
    notes: list[str] = field(default_factory=list)


def _rows(prog):
    nx, k = prog.n_x, prog.n_qp_rows
    C = prog.Cz[:k]
    return C[:, :nx], C[:, nx:], prog.cz[:k]


def polytope_geometry(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float, np.ndarray] | None:
    """``(vertices, volume, center)`` of the polytope ``{A x <= b}`` (``None``: no interior).

    The center is its Chebyshev center (a linear program); the vertices come from qhull's
    half-space intersection (repeated ones merged), the volume from their convex hull.
    """
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    ball = chebyshev_center(A, b)
    scale = 1.0 + float(np.abs(b).max(initial=0.0))
    if ball is None or ball[1] <= 1e-10 * scale:
        return None
    center = ball[0]
    try:
        hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), center)
        V = unique_points(hs.intersections)
        vol = float(ConvexHull(V).volume)
    except (QhullError, ValueError):
        return None
    return V, vol, center


def region_of(
    prog, active: tuple[int, ...], PA: np.ndarray, Pb: np.ndarray
) -> CriticalRegion | None:
    """The critical region of ``active`` within ``P = {PA x <= Pb}``.

    ``None`` when the active rows are linearly dependent (no unique multipliers) or the
    region has no interior in ``P``.
    """
    Cx, CU, c = _rows(prog)
    nx, nu = prog.n_x, prog.nu
    a = list(active)
    m = len(a)
    if m and np.linalg.matrix_rank(CU[a]) < m:
        return None
    K = np.zeros((nu + m, nu + m))
    K[:nu, :nu] = prog.H
    K[:nu, nu:] = CU[a].T
    K[nu:, :nu] = CU[a]
    rhs = np.zeros((nu + m, nx + 1))
    rhs[:nu, :nx] = -prog.F
    rhs[nu:, :nx] = -Cx[a]
    rhs[nu:, nx] = c[a]
    try:
        sol = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        return None
    KU, kU = sol[:nu, :nx], sol[:nu, nx]
    Knu, knu = sol[nu:, :nx], sol[nu:, nx]
    inactive = [i for i in range(len(c)) if i not in set(a)]
    rows = [Cx[inactive] + CU[inactive] @ KU, -Knu, PA]
    rhs_ = [c[inactive] - CU[inactive] @ kU, knu, Pb]
    A, b = np.vstack(rows), np.concatenate(rhs_)
    norms = np.linalg.norm(A, axis=1)
    flat = norms <= 1e-12 * (1.0 + norms.max(initial=0.0))
    if (b[flat] < 0).any():
        return None
    A, b = A[~flat] / norms[~flat, None], b[~flat] / norms[~flat]
    geo = polytope_geometry(A, b)
    if geo is None:
        return None
    V, vol, _ = geo
    return CriticalRegion(tuple(sorted(a)), KU, kU, Knu, knu, A, b, V, vol)


def law_is_optimal(prog, region: CriticalRegion, X: np.ndarray) -> bool:
    """Whether the region's law is a KKT point of the tail's QP at every row of ``X``.

    Primal feasibility of every row and ``nu >= 0`` are checked (to ``1e-9`` of the rows'
    scale); stationarity and the active rows hold by construction.  By convexity the law is
    then optimal on the convex hull of ``X`` (:mod:`chmpc.certificates.verified.regions`).
    """
    Cx, CU, c = _rows(prog)
    U = region.plan(X)
    lhs = X @ Cx.T + U @ CU.T
    scale = 1.0 + np.abs(c) + np.abs(X @ Cx.T) + np.abs(U @ CU.T)
    if (lhs - c > _LAW_TOL * scale).any():
        return False
    nu = X @ region.Knu.T + region.knu
    if nu.size and (nu < -_LAW_TOL * (1.0 + np.abs(nu).max())).any():
        return False
    g = U @ prog.H.T + X @ prog.F.T
    if region.active:
        g = g + nu @ CU[list(region.active)]
    tol = 1e-8 * (1.0 + np.abs(U @ prog.H.T).max() + np.abs(X @ prog.F.T).max())
    return bool(np.abs(g).max(initial=0.0) <= tol)


def outer_polytope(prog, PA: np.ndarray, Pb: np.ndarray, max_cuts: int = 40, accept=None):
    """``P`` cut by Farkas half-spaces of the tail's domain until its vertices are feasible.

    For a vertex ``v`` where no plan is feasible, the linear program
    ``min y'(c - Cx v)`` over ``y >= 0, CU'y = 0, sum y <= 1`` has a negative value; then
    ``y'(c - Cx x) >= y'CU U`` for every feasible ``(x, U)``, so ``(y'Cx) x <= y'c + r`` holds on
    the whole domain, ``r`` bounding ``|y'CU U|`` by the input bounds and the residual of
    ``CU'y = 0``.  ``accept(a, beta)``, when given, must confirm each cut ``a'x <= beta`` before
    it is made (for 7a: that the row's domain lies in it, so that no state of the domain is
    cut away).

    Returns
    -------
    tuple or None
        ``(PA, Pb, cuts)``; ``None`` when no cut can be made sound (no input bounds),
        ``accept`` refuses one or the budget is spent.
    """
    Cx, CU, c = _rows(prog)
    cuts = 0
    while True:
        bad = infeasible_vertex(prog, PA, Pb)
        if bad is None:
            return PA, Pb, cuts
        if cuts >= max_cuts or not math.isfinite(prog.u_bound):
            return None
        y = _farkas(CU, c - Cx @ bad)
        resid = float(np.abs(CU.T @ y).sum()) * prog.u_bound
        row, rhs = y @ Cx, float(y @ c) + resid + 1e-12 * (1.0 + abs(float(y @ c)))
        nrm = float(np.linalg.norm(row))
        if nrm <= 1e-12 or (accept is not None and not accept(row / nrm, rhs / nrm)):
            return None
        PA, Pb = np.vstack([PA, row / nrm]), np.append(Pb, rhs / nrm)
        cuts += 1
        if polytope_geometry(PA, Pb) is None:
            return None


def infeasible_vertex(prog, PA: np.ndarray, Pb: np.ndarray) -> np.ndarray | None:
    """A vertex of ``P`` where the tail has no feasible plan (a Farkas certificate), or ``None``.

    ``None`` proves (to the linear program's accuracy) that every vertex, hence by convexity of
    the tail's domain all of ``P``, is feasible.
    """
    Cx, CU, c = _rows(prog)
    geo = polytope_geometry(PA, Pb)
    if geo is None:
        return None
    for v in geo[0]:
        if _farkas(CU, c - Cx @ v) is not None:
            return v
    return None


def _farkas(CU: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """A ``y >= 0`` with ``CU'y = 0`` and ``y'rhs < 0`` (``None`` when the LP finds none)."""
    k = len(rhs)
    if k == 0:
        return None
    res = linprog(
        rhs,
        A_eq=CU.T,
        b_eq=np.zeros(CU.shape[1]),
        A_ub=np.ones((1, k)),
        b_ub=[1.0],
        bounds=[(0, None)] * k,
        method="highs",
    )
    if res.status != 0 or res.fun >= -1e-9 * (1.0 + np.abs(rhs).max()):
        return None
    return res.x


def _active_sets(prog, x: np.ndarray) -> list[tuple[int, ...]]:
    """Candidate active sets at ``x`` (a region is built from each in turn).

    DAQP's working set, the rows active to ``1e-7``, and those of them with a positive
    multiplier.
    """
    import daqp

    Cx, CU, c = _rows(prog)
    k = len(c)
    if k == 0:
        return [()]
    rhs = c - Cx @ x
    U, _, flag, info = daqp.solve(
        prog.H, prog.F @ x, CU, rhs, np.full(k, -1e30), np.zeros(k, dtype=np.int32)
    )
    if flag not in (1, 2):
        return []
    lam = np.asarray(info.get("lam", np.zeros(k)))
    slack = rhs - CU @ np.asarray(U)
    near = slack <= 1e-7 * (1.0 + np.abs(rhs))
    out: list[tuple[int, ...]] = []
    for mask in (lam != 0, near, near & (lam > 0)):
        act = tuple(int(i) for i in np.nonzero(mask)[0])
        if act not in out:
            out.append(act)
    return out


def _facet_points(region: CriticalRegion, n_P: int, step: float) -> list[np.ndarray]:
    """A state just outside each facet of the region that is not a facet of ``P``."""
    d = region.A.shape[1]
    out = []
    V = region.vertices
    for j in range(region.A.shape[0] - n_P):
        tight = np.abs(V @ region.A[j] - region.b[j]) <= 1e-9 * (1.0 + np.abs(region.b[j]))
        if tight.sum() < d:
            continue
        F = V[tight]
        if np.linalg.matrix_rank(F - F.mean(axis=0), tol=1e-12) < d - 1:
            continue
        out.append(F.mean(axis=0) + step * region.A[j])
    return out


def explore(
    prog,
    PA: np.ndarray,
    Pb: np.ndarray,
    *,
    max_regions: int = 500,
    seed: int = 0,
    rounds: int = 4,
    samples: int = 400,
) -> Exploration:
    """The critical regions of the tail's QP that meet ``P = {PA x <= Pb}``, and the coverage proof.

    Parameters
    ----------
    prog : TailProgram
    PA, PB : ndarray
        ``P`` (bounded, with an interior).
    max_regions : int
        Stop (with ``covered = False``) past this many regions.
    seed, rounds, samples
        The sampling of ``P`` for states no region holds: up to ``rounds`` rounds of
        ``samples`` uniform states each, after the facet walk.

    Returns
    -------
    Exploration
    """
    geo = polytope_geometry(PA, Pb)
    if geo is None:
        return Exploration([], False, 0.0, 0.0, 0, ["the polytope P has no interior"])
    VP, volP, center = geo
    diam = float(np.linalg.norm(VP.max(axis=0) - VP.min(axis=0)))
    step = 1e-6 * diam
    found: dict[tuple[int, ...], CriticalRegion | None] = {}
    solves = 0
    queue: list[np.ndarray] = [
        np.zeros(prog.n_x) if (PA @ np.zeros(prog.n_x) < Pb).all() else center
    ]
    rng = np.random.default_rng(seed)
    lo, hi = VP.min(axis=0), VP.max(axis=0)
    notes: list[str] = []

    def visit(x: np.ndarray) -> None:
        nonlocal solves
        if not (PA @ x <= Pb).all():
            return
        solves += 1
        for act in _active_sets(prog, x):
            if act not in found:
                reg = found[act] = region_of(prog, act, PA, Pb)
                if reg is not None:
                    queue.extend(_facet_points(reg, len(Pb), step))
            reg = found[act]
            if reg is not None and reg.contains(x, 1e-3 * step):
                return

    for r in range(rounds + 1):
        while queue and len(found) <= 4 * max_regions:
            visit(queue.pop())
            if sum(v is not None for v in found.values()) > max_regions:
                notes.append(f"more than {max_regions} critical regions")
                return Exploration(_kept(found), False, math.nan, volP, solves, notes)
        regs = _kept(found)
        total = sum(g.volume for g in regs)
        if abs(total - volP) <= VOLUME_RTOL * volP or r == rounds:
            break
        X = rng.uniform(lo, hi, size=(samples, len(lo)))
        X = X[(X @ PA.T <= Pb).all(axis=1)]
        for x in X:
            if not any(g.contains(x, 1e-12) for g in regs):
                queue.append(x)
        if not queue:
            break
    regs = _kept(found)
    total = sum(g.volume for g in regs)
    covered = abs(total - volP) <= VOLUME_RTOL * volP
    if not covered:
        notes.append(f"the regions' volumes sum to {total / volP:.10g} of vol(P)")
    elif not _disjoint(regs):
        covered = False
        notes.append("two critical regions overlap (a degenerate active set)")
    return Exploration(regs, covered, total, volP, solves, notes)


def _kept(found: dict) -> list[CriticalRegion]:
    return [g for g in found.values() if g is not None]


def _disjoint(regs: list[CriticalRegion]) -> bool:
    """Whether no two regions share an interior point (Chebyshev radius of each meeting pair)."""
    boxes = [(g.vertices.min(axis=0), g.vertices.max(axis=0)) for g in regs]
    for i in range(len(regs)):
        for j in range(i + 1, len(regs)):
            (li, hi_), (lj, hj) = boxes[i], boxes[j]
            if (np.minimum(hi_, hj) <= np.maximum(li, lj)).any():
                continue
            A = np.vstack([regs[i].A, regs[j].A])
            b = np.concatenate([regs[i].b, regs[j].b])
            d = A.shape[1]
            res = linprog(
                np.r_[np.zeros(d), -1.0],
                A_ub=np.hstack([A, np.ones((len(b), 1))]),
                b_ub=b,
                bounds=[(None, None)] * d + [(0, None)],
                method="highs",
            )
            width = float(np.linalg.norm(hi_ - li))
            if res.status == 0 and res.x[-1] > 1e-8 * width:
                return False
    return True
