"""A verified bound of one row of Assumption 1 from the explicit MPC (critical regions).

The explicit route of :func:`chmpc.certificates.verified.verify_set` (``route="explicit"``):

1. ``P``: the bounding box of the row's domain ``D_n = {V_n <= c}``
   (:meth:`~chmpc.certificates.verified.tails.TailProgram.box`), cut by the domain's state rows
   and by Farkas half-spaces of ``dom V_n`` until its vertices are feasible
   (:func:`~chmpc.certificates.verified.critical_regions.outer_polytope`): ``D_n`` lies in ``P``.
2. The critical regions of each tail the row uses (``n``, and ``n + 1`` for 7a) that meet ``P``,
   with the proof that they cover it (:func:`~chmpc.certificates.verified.critical_regions.explore`;
   with it, ``P`` lies in the tails' domains).  Without that proof the row has no explicit bound
   (the caller falls back to branch and bound).
3. The pieces: each region (7b) or each pair of regions with a common interior (7a), every law
   checked to be a KKT point at every vertex of its piece (by convexity it is then the optimal
   plan on the piece).  The piece where no row of any tail is active holds the origin: there the
   ratio is a ratio of Riccati forms and its supremum is their largest generalized eigenvalue.
   Every other piece is triangulated (qhull); on a simplex the ratio is a ratio of quadratic
   forms of the barycentric coordinates, maximised exactly by
   :func:`~chmpc.certificates.verified.regions.max_ratio_and_point`.
4. The sublevel set: a simplex whose least ``V_n`` exceeds ``c`` is dropped (a convex program,
   skipped when every vertex is inside); one whose maximiser lies outside ``D_n`` is halved, the
   largest bound first, until every open bound is within ``rtol`` of the largest entry met or
   the budget of simplices is spent.  The bound is the largest left: an upper bound either way.
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np
import scipy.linalg as sla

from chmpc.certificates.verified.branch_bound import RowBound, _whitening
from chmpc.certificates.verified.critical_regions import (
    VOLUME_RTOL,
    explore,
    infeasible_vertex,
    law_is_optimal,
    outer_polytope,
    polytope_geometry,
)
from chmpc.certificates.verified.regions import max_ratio_and_point
from chmpc.certificates.verified.simplices import bisect
from chmpc.certificates.verified.sublevel import sublevel_ratio_bound
from chmpc.certificates.verified.tails import SOLVE_RTOL

__all__ = ["ExplicitFailure", "bound_row_explicit", "row_polytope"]


class ExplicitFailure(Exception):
    """The explicit route cannot bound this row (why: the message); branch and bound can."""


def row_polytope(prog, level: float, P, state_rows) -> tuple[np.ndarray, np.ndarray, int]:
    """``(A, b, cuts)``: a polytope that contains ``{V_n <= level}`` ∩ the state rows, inside ``dom V_n``.

    Raises
    ------
    ExplicitFailure
        When a vertex of the box stays infeasible for the tail after the Farkas cuts.
    """
    basis = _whitening(P, prog.n_x)
    lo, hi = prog.box(level, basis)
    A, b = [basis, -basis], [hi, -lo]
    if state_rows is not None and len(state_rows[1]):
        Asr, bsr = np.asarray(state_rows[0], float), np.asarray(state_rows[1], float)
        nr = np.linalg.norm(Asr, axis=1)
        A.append(Asr / nr[:, None])
        b.append(bsr / nr)
    out = outer_polytope(prog, np.vstack(A), np.concatenate(b))
    if out is None:
        raise ExplicitFailure(
            f"the box of the domain of row n={prog.n} is not inside dom V_{prog.n} (no sound cut)"
        )
    return out


def _forms(prog, law, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``V`` and ``l(x, u_0)`` of ``law`` on the simplex ``T`` as forms of ``lambda``."""
    Z = np.vstack([T, law.plan(T.T).T])
    AV = 0.5 * Z.T @ prog.W @ Z
    Al = Z.T @ prog.S @ Z
    return 0.5 * (AV + AV.T), 0.5 * (Al + Al.T)


def _riccati(prog, law) -> tuple[np.ndarray, np.ndarray]:
    """``V`` and ``l`` of a linear law (no active row) as forms of ``x``."""
    Z = np.vstack([np.eye(prog.n_x), law.KU])
    return 0.5 * Z.T @ prog.W @ Z, Z.T @ prog.S @ Z


def _pieces(kind: str, n: int, regions: dict, volP: float) -> list[tuple[dict, np.ndarray]]:
    """``(laws, vertices)`` of each piece: a region (7b) or two regions' common part (7a)."""
    if kind == "7b":
        return [({n: g}, g.vertices) for g in regions[n]]
    out, total = [], 0.0
    for g in regions[n]:
        for h in regions[n + 1]:
            if (np.minimum(g.vertices.max(0), h.vertices.max(0))
                    <= np.maximum(g.vertices.min(0), h.vertices.min(0))).any():  # fmt: skip
                continue
            geo = polytope_geometry(np.vstack([g.A, h.A]), np.concatenate([g.b, h.b]))
            if geo is not None:
                out.append(({n: g, n + 1: h}, geo[0]))
                total += geo[1]
    if abs(total - volP) > 10 * VOLUME_RTOL * volP:
        raise ExplicitFailure(f"the region pairs' volumes sum to {total / volP:.10g} of vol(P)")
    return out


def bound_row_explicit(
    kind: str,
    n: int,
    level: float,
    programs: dict,
    P: np.ndarray | None = None,
    state_rows=None,
    *,
    rtol: float = 1e-3,
    max_simplices: int = 20_000,
    max_regions: int = 500,
) -> RowBound:
    """The explicit route's bound of one row (see the module docstring).

    Parameters
    ----------
    kind : {"7a", "7b"}
    n : int
    level : float
        ``c``: the domain is ``{V_n <= c}`` (cut by ``state_rows``).
    programs : dict int -> TailProgram
        Of the tails ``n`` (and ``n + 1`` for 7a), built with ``state_rows``.
    P : ndarray, optional
        The Riccati ``P_n`` (whitens the domain's box).
    state_rows : tuple of ndarray, optional
        ``(A, b)``: the domain's state constraints.
    rtol, max_simplices
        As for :func:`~chmpc.certificates.verified.branch_bound.bound_row`.
    max_regions : int
        The budget of critical regions per tail (past it: :class:`ExplicitFailure`).

    Returns
    -------
    RowBound
        With ``route="explicit"`` and ``regions`` the count per tail.

    Raises
    ------
    ExplicitFailure
        When coverage is not proved, a law fails its check or a ratio has no finite bound.
    """
    t0 = time.perf_counter()
    ns = (n,) if kind == "7b" else (n, n + 1)
    solves0 = sum(p.solves for p in programs.values())
    PA, Pb, cuts = _row_domain(kind, n, level, programs, P, state_rows)
    regions, qp_solves, volP = _covering_regions(ns, programs, PA, Pb, max_regions)
    ref = _Refiner(kind, n, level, programs, rtol)
    n_pieces = 0
    for laws, V in _pieces(kind, n, regions, volP):
        for k, g in laws.items():
            if not law_is_optimal(programs[k], g, V):
                raise ExplicitFailure(f"tail {k}: the law of active set {g.active} fails its check")
        n_pieces += 1
        if all(not g.active for g in laws.values()):
            ref.close(_origin_piece(kind, n, programs, laws, V, level, ref.entry))
            continue
        for T in _triangulate(V, volP):
            ref.place(T, laws)
    ref.refine(max_simplices)
    upper = max(ref.closed, -ref.heap[0][0] if ref.heap else -math.inf)
    upper = 0.0 if upper == -math.inf else upper - 1.0
    lower = ref.best[0] - 1.0 if math.isfinite(ref.best[0]) else math.nan
    converged = math.isfinite(lower) and upper <= lower + rtol * (1.0 + abs(lower))
    notes = [
        f"explicit MPC: {' + '.join(str(len(regions[k])) for k in ns)} critical regions"
        f" (tails {', '.join(map(str, ns))}), {n_pieces} pieces, {cuts} Farkas cuts of P"
    ]
    if ref.heap and not converged:
        notes.append(f"budget of {max_simplices} simplices spent with {len(ref.heap)} open")
    solves = sum(p.solves for p in programs.values()) - solves0 + qp_solves
    out = RowBound(
        kind, n, float(upper), lower, ref.best[1], bool(converged), ref.count, len(ref.heap),
        solves, time.perf_counter() - t0, notes, ref.heap[0][2] if ref.heap else None,
    )  # fmt: skip
    out.route = "explicit"
    out.regions = tuple(len(regions[k]) for k in ns)
    return out


def _row_domain(kind, n, level, programs, P, state_rows) -> tuple[np.ndarray, np.ndarray, int]:
    """The row's polytope: :func:`row_polytope`, for 7a also cut by ``dom V_{n+1}``.

    Each cut of ``dom V_{n+1}`` is made only where the support of ``D_n`` shows that it keeps
    all of ``D_n`` (else a state of ``D_n`` may lie outside ``dom V_{n+1}``).
    """
    prog = programs[n]
    PA, Pb, cuts = row_polytope(prog, level, P, state_rows)
    if kind == "7a":
        out = outer_polytope(
            programs[n + 1], PA, Pb, accept=lambda a, beta: prog.support(level, a) <= beta
        )
        if out is None:
            raise ExplicitFailure(
                f"a state of the domain may lie outside dom V_{n + 1} (the row may be unbounded)"
            )
        PA, Pb, more = out
        cuts += more
    return PA, Pb, cuts


def _covering_regions(ns, programs, PA, Pb, max_regions) -> tuple[dict, int, float]:
    """``(regions, QP solves, vol(P))``: each tail's regions, with the proof that they cover P."""
    regions, qp_solves, volP = {}, 0, math.nan
    for k in ns:
        bad = infeasible_vertex(programs[k], PA, Pb)
        if bad is not None:  # then P is not inside dom V_k (7a: the row may be unbounded)
            raise ExplicitFailure(
                f"tail {k} is infeasible at the vertex {np.array2string(bad, precision=6)} of P"
            )
        ex = explore(programs[k], PA, Pb, max_regions=max_regions)
        qp_solves += ex.solves
        if not ex.covered:
            raise ExplicitFailure(
                f"tail {k}: coverage of P not proved (" + "; ".join(ex.notes) + ")"
            )
        regions[k] = ex.regions
        volP = ex.volume_P
    return regions, qp_solves, volP


def _triangulate(V: np.ndarray, volP: float) -> list[np.ndarray]:
    """The triangulation (qhull) of the piece with vertices ``V`` (simplices as vertex columns)."""
    from scipy.spatial import Delaunay, QhullError

    try:
        simplices = Delaunay(V).simplices
    except QhullError as e:
        raise ExplicitFailure(f"qhull could not triangulate a piece ({e})") from None
    out = [V[s].T for s in simplices]
    return [T for T in out if abs(np.linalg.det(T[:, 1:] - T[:, :1])) > 1e-14 * volP]


class _Refiner:
    """The simplices of a row's pieces: exact bounds, entries met, and the halving of open ones."""

    def __init__(self, kind: str, n: int, level: float, programs: dict, rtol: float):
        self.kind, self.n, self.level, self.programs, self.rtol = kind, n, level, programs, rtol
        self.prog = programs[n]
        self.cap = level * (1 + SOLVE_RTOL) + self.prog.atol
        self.best: list = [-math.inf, None]
        self.closed = -math.inf
        self.heap: list = []
        self.count = 0

    def entry(self, r: float, x: np.ndarray) -> None:
        """A ratio met at a state of the domain."""
        if r > self.best[0]:
            self.best[:] = [r, x]

    def close(self, r: float) -> None:
        """A simplex (or piece) done with the bound ``r``."""
        self.closed = max(self.closed, r)

    def threshold(self) -> float:
        """Open simplices above this ratio are halved (``rtol`` of the largest row entry met)."""
        b = self.best[0] - 1.0 if math.isfinite(self.best[0]) else 0.0
        return b + 1.0 + self.rtol * (1.0 + abs(b))

    def place(self, T: np.ndarray, laws: dict) -> None:
        """Bound the ratio on ``T`` (exact); close it, drop it or keep it open."""
        n, prog, cap, level = self.n, self.prog, self.cap, self.level
        self.count += 1
        AV, Al = _forms(prog, laws[n], T)
        if self.kind == "7a":
            num, den = _forms(self.programs[n + 1], laws[n + 1], T)[0], AV
        else:
            num, den = AV, Al
        vals = np.diag(AV)
        least = prog.least_value(T) if vals.max() > cap else math.nan
        if least > cap:  # V_n is convex, not concave: the vertices alone cannot tell
            return  # no state of T in the domain
        inside = vals <= level  # entries only at states of the domain itself
        dd = np.diag(den)
        for j in np.nonzero(inside & (dd > 1e-10 * level))[0]:
            self.entry(float(num[j, j] / dd[j]), T[:, j])
        r, lam = max_ratio_and_point(num, den)
        if not math.isfinite(r):
            raise ExplicitFailure(
                "a ratio's denominator vanishes on a simplex away from the origin"
            )
        r = r * (1 + SOLVE_RTOL) + SOLVE_RTOL
        vstar = float(lam @ AV @ lam)
        if vstar <= cap:
            if vstar <= level:
                self.entry(float((lam @ num @ lam) / (lam @ den @ lam)), T @ lam)
            self.close(r)
            return
        # the maximiser lies outside D_n: the S-procedure over T cut by {V_n <= c}
        if self.kind == "7a":
            den_min = least
        else:
            den_min = float(np.linalg.eigvalsh(den)[0]) / den.shape[0]
        G = AV - cap * np.ones_like(AV)
        r = min(r, sublevel_ratio_bound(num, den, G, den_min) * (1 + SOLVE_RTOL) + SOLVE_RTOL)
        if r <= self.threshold():
            self.close(r)
        else:
            heapq.heappush(self.heap, (-r, self.count, T, laws))

    def refine(self, max_simplices: int) -> None:
        """Halve the open simplex with the largest bound until all are within ``rtol``."""
        while self.heap and -self.heap[0][0] > self.threshold() and self.count < max_simplices:
            _, _, T, laws = heapq.heappop(self.heap)
            a, b, _ = bisect(T)
            self.place(a, laws)
            self.place(b, laws)


def _origin_piece(kind, n, programs, laws, V, level, entry) -> float:
    """The piece without active rows: the largest generalized eigenvalue of the Riccati forms."""
    Pn, Ln = _riccati(programs[n], laws[n])
    num, den = (_riccati(programs[n + 1], laws[n + 1])[0], Pn) if kind == "7a" else (Pn, Ln)
    try:
        w, vec = sla.eigh(0.5 * (num + num.T), 0.5 * (den + den.T))
    except np.linalg.LinAlgError:
        raise ExplicitFailure(
            "the Riccati form of the denominator is not positive definite"
        ) from None
    v = vec[:, -1]
    A = np.vstack([g.A for g in laws.values()])
    b = np.concatenate([g.b for g in laws.values()])
    for k in range(60):  # a state along v inside the piece and the domain: an entry of value w
        x = v * 0.5**k
        if (A @ x <= b).all() and float(x @ Pn @ x) <= level:
            entry(float(w[-1]), x)
            break
    return float(w[-1]) * (1 + 1e-12) + 1e-12  # the eigenvalue's rounding
