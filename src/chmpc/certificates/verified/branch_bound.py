"""A verified upper bound of one inequality of Assumption 1 over a sublevel set (branch and bound).

Row ``("7b", n)``: ``sup V_n(x) / l(x, mu_n(x)) - 1`` over ``D_n = {x : V_n(x) <= c}``.
Row ``("7a", n)``: ``sup V_{n+1}(x) / V_n(x) - 1`` over ``D_n = {x : V_n(x) <= c}``: a state of
``D_n`` where ``V_{n+1}`` is infeasible makes the supremum infinite (the row has no bound).
Both domains are intersected with the polytope ``{A x <= b}`` of ``in_domain`` when one is given.

The domain's bounding box (:meth:`TailProgram.box`) is covered by simplices
(:func:`~chmpc.certificates.verified.simplices.cover_box`, the origin a vertex), and each
simplex ``T`` gets an upper bound of the ratio over ``T`` and the domain:

* where the *unconstrained* optimum of every tail involved is feasible at each vertex of ``T``,
  it is feasible on all of ``T`` (the plan is linear in ``x`` and the constraints are convex
  in ``(x, U)``), so it is the constrained optimum there, ``V_n = x'P_n x``, and the ratio is
  at most the generalized eigenvalue of :mod:`chmpc.certificates.near_origin` (the only bound
  near the origin, where the ratio is ``0/0``);
* where every vertex of ``T`` has the same active constraints, the explicit law is affine on
  ``T`` and the ratio's supremum over ``T`` is exact
  (:mod:`chmpc.certificates.verified.regions`);
* otherwise ``V`` is convex, so on ``T`` it is at most the interpolation of its vertex values
  (and at most ``c`` on ``D_n``), and :meth:`TailProgram.ratio_bound` bounds the ratio of that
  interpolation to ``l(x, mu_n(x))`` (7b) or ``V_n`` (7a) over ``T``.

A simplex with no state of the domain is dropped; the simplex with the largest bound is halved
(:func:`~chmpc.certificates.verified.simplices.bisect`) until every bound is within ``rtol`` of
the largest ratio met at a vertex (a sampled *lower* bound of the supremum), or until the
budget of simplices is spent.  The bound returned is the largest over the simplices left, so it
is an upper bound of the supremum in either case (``inf`` where some simplex has none).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from chmpc.certificates.verified.regions import (
    kkt_point,
    max_ratio_on_simplex,
    region_forms,
    same_region,
)
from chmpc.certificates.verified.simplices import bisect, cover_box, split_at_apex
from chmpc.certificates.verified.tails import SOLVE_RTOL

__all__ = ["RowBound", "bound_row"]


@dataclass
class RowBound:
    """The verified bound of one row of Assumption 1 over its domain.

    Attributes
    ----------
    kind : str
        ``"7a"`` or ``"7b"``.
    n : int
        The horizon: ``V_n / l - 1`` (7b) or ``V_{n+1} / V_n - 1`` (7a).
    upper : float
        An upper bound of the row's supremum over its domain (``inf``: none found).
    lower : float
        The largest entry met (at a vertex, or the closed form near the origin): a sampled
        lower bound of the supremum (``nan`` when none was met).
    lower_at : ndarray or None
        Where it was met.
    converged : bool
        Whether ``upper`` is within the tolerance of ``lower`` (else the budget was spent).
    simplices : int
        Simplices bounded.
    open : int
        Simplices left unrefined when the budget was spent.
    solves : int
        Convex programs and QP solves spent.
    seconds : float
    notes : list of str
    loosest : ndarray or None
        The vertices (columns) of the open simplex with the largest bound: where the bound is
        loosest (``None`` when none is open).
    route : str
        Which route gave the bound: ``"simplices"`` (this branch and bound) or ``"explicit"``
        (the critical regions, :mod:`chmpc.certificates.verified.explicit`).
    regions : tuple of int
        The explicit route's critical regions per tail (``n``, then ``n + 1`` for 7a).
    """

    kind: str
    n: int
    upper: float
    lower: float
    lower_at: np.ndarray | None
    converged: bool
    simplices: int
    open: int
    solves: int
    seconds: float
    notes: list[str] = field(default_factory=list)
    loosest: np.ndarray | None = None
    route: str = "simplices"
    regions: tuple[int, ...] = ()

    @property
    def verified(self) -> bool:
        """Whether a finite upper bound was proved."""
        return math.isfinite(self.upper)

    @property
    def label(self) -> str:
        """``7b n=5`` and the like."""
        return f"{self.kind} n={self.n}"

    @property
    def gap(self) -> float:
        """``upper - lower`` (``nan`` without a lower value)."""
        return self.upper - self.lower if math.isfinite(self.lower) else math.nan


class _Vertices:
    """The vertex values of the tails a row uses, computed once per vertex."""

    def __init__(self, values, ns: tuple[int, ...], programs: dict):
        self.values, self.ns, self.programs = values, ns, programs
        self.kkt: dict[int, list] = {n: [] for n in ns}
        self._index: dict[bytes, int] = {}
        self.X: list[np.ndarray] = []
        self.V: dict[int, list[float]] = {n: [] for n in ns}
        self.stage: dict[int, list[float]] = {n: [] for n in ns}
        self.free: dict[int, list[bool]] = {n: [] for n in ns}

    def add(self, points: list[np.ndarray]) -> None:
        new = []
        for p in points:
            key = p.tobytes()
            if key not in self._index:
                self._index[key] = len(self.X) + len(new)
                new.append(p)
        if not new:
            return
        X = np.array(new)
        V, stage, free = self.values(X, self.ns)
        self.X += new
        for n in self.ns:
            self.V[n] += list(V[n])
            self.stage[n] += list(stage[n])
            self.free[n] += list(free[n])
            prog = self.programs[n]
            self.kkt[n] += [
                kkt_point(prog, x) if np.isfinite(v) else None for x, v in zip(X, V[n], strict=True)
            ]

    def columns(self, S: np.ndarray) -> list[int]:
        return [self._index[S[:, j].tobytes()] for j in range(S.shape[1])]


def bound_row(
    kind: str,
    n: int,
    level: float,
    programs: dict,
    values,
    eig: float,
    eig_point,
    region=None,
    in_domain=None,
    P=None,
    *,
    rtol: float = 1e-3,
    max_simplices: int = 20_000,
    batch: int = 32,
) -> RowBound:
    """Branch and bound of one row over its domain (see the module docstring).

    Parameters
    ----------
    kind : {"7a", "7b"}
    n : int
    level : float
        ``c``: the domain is ``{V_n <= c}``.
    programs : dict int -> TailProgram
        Of the tails ``n`` (and ``n + 1`` for 7a).
    values : callable
        ``values(X, ns) -> (V, stage, free)``: dicts ``n -> array`` of ``V_n``, ``l(x, mu_n(x))``
        and whether the unconstrained optimum of tail ``n`` is feasible, at the rows of ``X``.
    eig : float
        The row's supremum where no constraint is active (closed form).
    eig_point : ndarray or None
        A state where the row's entry equals ``eig`` (no constraint active there), or ``None``.
    region : tuple of ndarray, optional
        ``(A, b)``: a polytope ``{A x <= b}`` around the origin where no constraint of the
        tails is active.  Each initial simplex at the origin is then split where its edges leave
        it (:func:`~chmpc.certificates.verified.simplices.split_at_apex`): the inner part is
        bounded by the closed form at once.
    in_domain : callable, optional
        ``in_domain(x) -> bool``: the state constraints of the domain (the programs carry them
        too, :class:`~chmpc.certificates.verified.tails.TailProgram`); default every state.
    P : ndarray, optional
        A positive definite form close to ``V_n`` (the Riccati ``P_n``): the domain's box is
        taken in the coordinates that make it the identity, so that the first simplices fit
        the domain.
    rtol : float
        Stop when every bound is within ``rtol (1 + lower)`` of the largest entry met.
    max_simplices : int
        The budget.
    batch : int
        Simplices halved per round (their new vertices are solved in one batch).

    Returns
    -------
    RowBound
    """
    search = _RowSearch(kind, n, level, programs, values, eig, eig_point, region, in_domain, P)
    return search.run(rtol, max_simplices, batch)


class _RowSearch:
    """The state of one row's branch and bound (:func:`bound_row`), a method per step."""

    def __init__(self, kind, n, level, programs, values, eig, eig_point, region, in_domain, P):
        self.t0 = time.perf_counter()
        self.kind, self.n, self.level, self.programs = kind, n, level, programs
        self.ns = (n,) if kind == "7b" else (n, n + 1)
        self.prog = prog = programs[n]
        self.solves0 = sum(p.solves for p in programs.values())
        self.verts = _Vertices(values, self.ns, programs)
        basis = _whitening(P, prog.n_x)
        lo, hi = prog.box(level, basis)
        cover = [np.linalg.solve(basis, S) for S in cover_box(lo, hi)]
        self.cover = _split_cover(cover, *region) if region is not None else cover
        self.best: list = [-math.inf, None]
        if eig_point is not None and math.isfinite(eig):
            self.best[:] = [eig, np.asarray(eig_point, dtype=float)]
        self.tiny = 1e-10 * level
        self.failures = 0
        self.unbounded = None  # a state of the domain where V_{n+1} is infeasible
        self.probes: list = []  # maximisers of the simplices' programs: states worth sampling
        self.inside = in_domain if in_domain is not None else (lambda x: True)
        self.cap = level * (1 + SOLVE_RTOL) + prog.atol
        self.eig_up = (eig + 1.0) * (1 + 1e-12) + 1e-12 - 1.0  # the eigenvalue's rounding, up
        self.heap: list[tuple[float, int, np.ndarray]] = []
        self.closed = -math.inf
        self.count = 0
        self.rtol = 1e-3

    def sample(self, idx: int) -> None:
        """The row's entry at vertex ``idx``: a lower bound of its supremum (kept if larger)."""
        verts, n = self.verts, self.n
        Vn = verts.V[n][idx]
        if not (np.isfinite(Vn) and Vn <= self.level) or not self.inside(verts.X[idx]):
            return
        if self.kind == "7b":
            den, num = verts.stage[n][idx], Vn
        else:
            den, num = Vn, verts.V[n + 1][idx]
            if not np.isfinite(num):  # a state of the domain where V_{n+1} is infeasible
                self.unbounded = verts.X[idx]
                return
        if den > self.tiny and np.isfinite(num):
            r = num / den - 1.0
            if r > self.best[0]:
                self.best[:] = [r, verts.X[idx]]

    def bound(self, S: np.ndarray) -> tuple[float, bool]:
        """The bound over ``S`` and whether halving ``S`` can lower it (closed form: no)."""
        verts = self.verts
        cols = verts.columns(S)
        if all(verts.free[k][c] for k in self.ns for c in cols):
            return self.eig_up, True
        try:
            return self._bound(S, cols), False
        except ArithmeticError:  # a program the solver did not finish: no bound, halve it
            self.failures += 1
            return math.inf, False

    def _bound(self, S: np.ndarray, cols: list[int]) -> float:
        verts, n, programs, prog = self.verts, self.n, self.programs, self.prog
        kkts = {k: [verts.kkt[k][c] for c in cols] for k in self.ns}
        if all(same_region(kkts[k]) for k in self.ns):  # the explicit law on S: exact
            AV, Al = region_forms(programs[n], S, kkts[n])
            num = region_forms(programs[n + 1], S, kkts[n + 1])[0] if self.kind == "7a" else AV
            r = max_ratio_on_simplex(num, AV if self.kind == "7a" else Al)
            if math.isfinite(r):
                return r * (1 + SOLVE_RTOL) + SOLVE_RTOL - 1.0
        Vn = np.array([verts.V[n][c] for c in cols])
        if self.kind == "7b":
            caps = Vn if np.isfinite(Vn).all() else None
            # V_n <= its vertex interpolation on S (convex), and <= c on the domain; never
            # clip the vertex values themselves: that interpolation would bound nothing
            top = (
                np.full(len(cols), self.cap)
                if caps is None
                else caps * (1 + SOLVE_RTOL) + prog.atol
            )
            r = prog.ratio_bound(
                S, top, "stage", caps, self.level, probe=self.probes, ceiling=self.cap
            )
        else:
            if prog.least_value(S) > self.cap:
                return -math.inf  # no state of S in the domain
            Vnum = np.array([verts.V[n + 1][c] for c in cols])
            if not np.isfinite(Vnum).all():  # S may hold states of D_n outside dom V_{n+1}
                return math.inf
            top = Vnum * (1 + SOLVE_RTOL) + programs[n + 1].atol
            r = prog.ratio_bound(S, top, "value", probe=self.probes)
        return r - 1.0 if math.isfinite(r) else r

    def threshold(self) -> float:
        """Bounds at most this are final: within ``rtol (1 + |best|)`` of the best entry."""
        b = self.best[0] if math.isfinite(self.best[0]) else 0.0
        return b + self.rtol * (1.0 + abs(b))

    def place(self, S: np.ndarray, bu: tuple[float, bool]) -> None:
        """Close ``S`` (its bound is final or below the threshold) or queue it for halving."""
        u, final = bu
        self.count += 1
        if u == -math.inf:
            return
        if final or u <= self.threshold():
            self.closed = max(self.closed, u)
        else:
            heapq.heappush(self.heap, (-u, self.count, S))

    def _halve(self, batch: int) -> None:
        """Halve the ``batch`` simplices of largest bound; their midpoints solved in one batch."""
        heap, verts = self.heap, self.verts
        todo = [heapq.heappop(heap)[2] for _ in range(min(batch, len(heap)))]
        halves, mids = [], []
        for S in todo:
            a, b, mid = bisect(S)
            halves += [a, b]
            mids.append(mid)
        before = len(verts.X)
        verts.add(mids + self.probes)
        self.probes.clear()
        for i in range(before, len(verts.X)):
            self.sample(i)
        for S in halves:
            self.place(S, self.bound(S))

    def run(self, rtol: float, max_simplices: int, batch: int) -> RowBound:
        """The search until every open bound is within the threshold or the budget is spent."""
        self.rtol = rtol
        verts = self.verts
        verts.add([S[:, j] for S in self.cover for j in range(S.shape[1])])
        for i in range(len(verts.X)):
            self.sample(i)
        for S in self.cover:
            self.place(S, self.bound(S))
        heap = self.heap
        while (
            self.unbounded is None
            and heap
            and -heap[0][0] > self.threshold()
            and self.count < max_simplices
        ):
            self._halve(batch)
        return self._result(max_simplices)

    def _result(self, max_simplices: int) -> RowBound:
        heap, n, best = self.heap, self.n, self.best
        top = -heap[0][0] if heap else -math.inf
        upper = max(self.closed, top) if self.unbounded is None else math.inf
        if upper == -math.inf:  # every simplex dropped: the domain has no state but the origin
            upper = 0.0
        notes = []
        converged = upper <= self.threshold()
        if self.unbounded is not None:
            notes.append(
                f"V_{n + 1} is infeasible at x = {np.array2string(self.unbounded, precision=6)},"
                f" a state of the domain (V_{n} <= c there): the row is unbounded"
            )
        if self.failures:
            notes.append(f"{self.failures} simplex programs failed in the solver (halved instead)")
        if not converged:
            notes.append(f"budget of {max_simplices} simplices spent with {len(heap)} open")
        solves = sum(p.solves for p in self.programs.values()) - self.solves0
        return RowBound(
            self.kind,
            n,
            float(upper),
            float(best[0]) if math.isfinite(best[0]) else math.nan,
            best[1],
            bool(converged),
            self.count,
            len(heap),
            solves + len(self.verts.X) * len(self.ns),
            time.perf_counter() - self.t0,
            notes,
            heap[0][2] if heap else None,
        )


def _split_cover(cover: list[np.ndarray], A: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Split the simplices at the origin where their edges leave ``{A x <= b}`` (``b > 0``)."""
    if b.size and not (b > 0).all():
        return cover
    out = []
    for S in cover:
        if np.any(S[:, 0]):
            out.append(S)
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            Av = A @ S[:, 1:]  # rows x vertices
            ratio = np.where(Av > 0, b[:, None] / Av, np.inf)
        t = float(np.min(ratio, initial=np.inf)) * 0.999
        if not 0 < t < 1:
            out.append(S)
            continue
        out += split_at_apex(S, t)
    return out


def _whitening(P, n: int) -> np.ndarray:
    """``L'`` with ``P = L L'`` (``y = L'x`` has ``x'Px = |y|^2``), scaled to entries of at most 1.

    The identity where ``P`` is missing or not positive definite.
    """
    if P is None:
        return np.eye(n)
    try:
        L = np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        return np.eye(n)
    return L.T / np.abs(L).max()
