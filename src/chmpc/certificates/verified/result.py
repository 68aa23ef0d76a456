"""The result of a verified set certificate (:func:`chmpc.certificates.verified.verify_set`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none, short_number
from chmpc.certificates.verified.branch_bound import RowBound

__all__ = ["VerifiedSetCertificate", "WHAT_IS_VERIFIED"]

WHAT_IS_VERIFIED = (
    "For every start x0 in the polytope S (every vertex of S is feasible, and V_N is convex, so"
    " V_N(x0) <= c): the closed loop of the exact MPC is recursively feasible, V_N decreases by at"
    " least alpha l(x(k), u(k)) at every step, and J(x0) <= V_N(x0) / alpha. Each row of"
    " Assumption 1 is bounded over a sublevel set that contains every state at which the proof"
    " of Theorem 1 uses it, for every such start: (7b, n) over {V_n <= c}, (7a) over"
    " {V_Ñ' <= c}, both cut by the enforced state constraints that S satisfies (docs/verified.md,"
    " 'What is verified'), from the explicit MPC's critical regions where they are proved to cover"
    " the row's polytope (route 'explicit', to a relative volume of 1e-8) or by branch and bound"
    " over simplices (route 'simplices'). It assumes, as every certificate of chmpc does, that the solvers' optimal values are"
    " accurate to their tolerance (margins of 1e-6 relative are added)."
)


@dataclass
class VerifiedSetCertificate:
    """A guarantee over a polytope of starts, or a witness state that none exists.

    Attributes
    ----------
    N, M : int
    M_eff : int or None
        The constraint horizon ``M'`` Theorem 1 is applied with.
    vertices : ndarray (V, n_x)
        The vertices of the starting set ``S``.
    vertex_VN : ndarray (V,)
        ``V_N`` at each vertex (``inf``: infeasible).
    witness : ndarray or None
        A vertex of ``S`` where ``V_N`` is infeasible: then no start set containing it has a
        certificate (the MPC itself has no solution there), and nothing else is computed.
    level : float or None
        ``c``: an upper bound of ``V_N`` over ``S`` (the largest vertex value, with margin).
    rows : list of RowBound
        Row ``7a`` at ``Ñ' = N - M'``, then ``7b`` for ``n = Ñ'+1 .. N``.
    alpha : float or None
        Theorem 1 with one bound per inequality, each the row's verified upper bound
        (:func:`chmpc.certificates.per_inequality.per_row_alpha`): a certificate for every start
        in ``S`` when it is positive (:data:`WHAT_IS_VERIFIED`).
    beta : float or None
        The largest verified row bound: the paper's one-beta form.
    alpha_paper : float or None
        ``1 - beta**(M'+1) / (beta+1)**(M'-1)`` from ``beta``.
    sampled_alpha : float or None
        The same formula from the largest entries met (a sampled *estimate*, never above
        ``alpha`` but for its accuracy margin): how far the verified bound is from the truth.
    guaranteed : bool
        Whether ``alpha > 0`` with every row verified.
    reason : str
        Why not (empty when guaranteed).
    candidates : list of dict
        ``{"M", "alpha"}`` for each ``M'`` tried (every admissible one by default); the
        result is the one with the largest guaranteed alpha.
    seconds : float
    solves : int
    bounded : list of RowBound
        Every row bounded, for all the ``M'`` tried (the (7a) rows first, then the shared (7b)
        rows), in the order they were given to the workers: each one task.
    """

    N: int
    M: int
    M_eff: int | None
    vertices: np.ndarray
    vertex_VN: np.ndarray
    witness: np.ndarray | None
    level: float | None
    rows: list[RowBound] = field(default_factory=list)
    alpha: float | None = None
    beta: float | None = None
    alpha_paper: float | None = None
    sampled_alpha: float | None = None
    guaranteed: bool = False
    reason: str = ""
    candidates: list = field(default_factory=list)
    seconds: float = 0.0
    solves: int = 0
    bounded: list[RowBound] = field(default_factory=list)

    @property
    def factor(self) -> float | None:
        """``1 / alpha``: ``J(x0) <= factor V_N(x0)`` for every ``x0`` in ``S`` (when guaranteed)."""
        return 1.0 / self.alpha if self.guaranteed and self.alpha else None

    def bound(self, VN: float) -> float | None:
        """``V_N(x0) / alpha`` for a start with value ``VN`` in ``S`` (``None`` without a guarantee)."""
        f = self.factor
        return None if f is None else float(VN) * f

    def __repr__(self) -> str:
        """One line: guaranteed or not, alpha, and the rows' count."""
        what = "guaranteed" if self.guaranteed else "not guaranteed"
        return (
            f"VerifiedSetCertificate({what}, N={self.N}, M={self.M}, M_eff={self.M_eff},"
            f" alpha={short_number(self.alpha)}, sampled_alpha={short_number(self.sampled_alpha)},"
            f" rows={len(self.rows)}, vertices={len(self.vertices)})"
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "kind": "verified certificate over a polytope of starts",
            "N": self.N,
            "M": self.M,
            "M_eff": self.M_eff,
            "vertices": self.vertices.tolist(),
            "vertex_V_N": [finite_or_none(v) for v in self.vertex_VN],
            "witness": None if self.witness is None else self.witness.tolist(),
            "level": finite_or_none(self.level),
            "rows": [
                {
                    "row": r.label,
                    "upper": finite_or_none(r.upper),
                    "lower": finite_or_none(r.lower),
                    "lower_at": None if r.lower_at is None else np.asarray(r.lower_at).tolist(),
                    "converged": r.converged,
                    "simplices": r.simplices,
                    "open": r.open,
                    "solves": r.solves,
                    "route": r.route,
                    "regions": list(r.regions),
                    "seconds": r.seconds,
                    "notes": r.notes,
                }
                for r in self.rows
            ],
            "alpha": finite_or_none(self.alpha),
            "beta": finite_or_none(self.beta),
            "alpha_paper": finite_or_none(self.alpha_paper),
            "sampled_alpha": finite_or_none(self.sampled_alpha),
            "guaranteed": self.guaranteed,
            "reason": self.reason,
            "factor": finite_or_none(self.factor),
            "candidates": [
                {"M": c["M"], "alpha": finite_or_none(c["alpha"])} for c in self.candidates
            ],
            "seconds": self.seconds,
            "solves": self.solves,
            "what_is_verified": WHAT_IS_VERIFIED if self.guaranteed else "",
        }

    def format(self) -> str:
        """Human-readable summary: the verdict first, then one line per row."""

        def f(v, spec=".6g"):
            return (
                "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)
            )

        head = f"verified set certificate: N={self.N} M={self.M} M'={f(self.M_eff, 'd')};"
        head += f" {len(self.vertices)} vertices of S"
        lines = [head]
        if self.witness is not None:
            lines.append(
                "  NO certificate: the MPC is infeasible at the vertex x = "
                + np.array2string(self.witness, precision=6, separator=", ")
                + " (a witness: S is not inside the MPC's feasible set)"
            )
            return "\n".join(lines) + "\n"
        if self.guaranteed:
            lines.append(
                f"  GUARANTEED for every start in S: J(x0) <= V_N(x0)/alpha with alpha ="
                f" {f(self.alpha)} (factor {f(self.factor)}); sampled estimate alpha ="
                f" {f(self.sampled_alpha)}; the paper's one-beta form: beta = {f(self.beta)},"
                f" alpha = {f(self.alpha_paper)}"
            )
        else:
            lines.append(f"  not guaranteed: {self.reason}")
        lines.append(
            f"  V_N <= c = {f(self.level)} on S; {self.solves} solves in {self.seconds:.1f} s"
        )
        lines.append(
            "  row        verified upper   largest met      gap        route     regions"
            "    simplices  status"
        )
        for r in self.rows:
            st = "converged" if r.converged else ("bounded" if r.verified else "no bound")
            regs = "+".join(map(str, r.regions)) or "-"
            lines.append(
                f"  {r.label:<10} {f(r.upper, '<16.8g')} {f(r.lower, '<16.8g')}"
                f" {f(r.gap, '<10.3g')} {r.route:<9} {regs:<10} {r.simplices:<10d} {st}"
            )
        for r in self.rows:
            lines += [
                f"  {r.label}: {note}" for note in r.notes if note.startswith("explicit route:")
            ]
        return "\n".join(lines) + "\n"
