"""The inequalities of Assumption 1 (conditions 7a and 7b) and their beta, evaluated at states.

Condition 7a at ``x`` with ``Ñ``: ``V_{Ñ+1}(x) <= (beta + 1) V_Ñ(x)``; condition 7b with ``n``:
``V_n(x) <= (beta + 1) l(x, mu_n(x))``.  Each inequality at a state needs a beta of at least
``numerator / denominator - 1``; this module evaluates those ratios.

How an entry is evaluated (``how``):

``"solver"``
    From the value-function solves.
``"closed form"``
    The denominator is below the tolerance (near the origin the ratio is 0/0 and dominated
    by solver tolerance), but the problem is linear and the unconstrained optimum of the tail
    problems involved is feasible at the state, so the ratio is a quotient of Riccati
    quadratic forms, exact at ``x / |x|`` (:mod:`chmpc.certificates.near_origin`).
``"trivial"``
    The state is the origin (numerator and denominator both zero): the inequality holds for
    every beta.
``"uncovered"``
    The denominator is below the tolerance and no closed form applies: the inequality is
    *not checked*, and a certificate that needs it does not apply.
``"failed"``
    A value-function solve failed: the value is infinite and the inequality fails.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chmpc.certificates.near_origin import UnconstrainedTails
from chmpc.certificates.rowwise import row_abs_max, row_any
from chmpc.certificates.value_functions import (
    ValueFunctionEvaluator,
    stage_cost_of,
)

__all__ = ["DENOMINATOR_TOL", "ValueTable", "RatioEvaluator", "HOW", "HOW_NAMES"]

DENOMINATOR_TOL = 1e-10
"""Entries whose denominator (``V_Ñ`` or ``l(x, mu_n(x))``) is below this times a scale
(``V_N(x(0))`` along a closed loop, the largest ``V_N`` over the states for a set) are not taken
from the solver: near the origin the ratios are 0/0 and dominated by solver tolerance.  They
are evaluated in closed form where that is exact, and are otherwise reported as uncovered."""

HOW = ("solver", "closed form", "trivial", "uncovered", "failed")
"""How an entry was evaluated (module docstring); the codes of :meth:`RatioEvaluator.ratio_codes`
index this tuple."""
SOLVER, CLOSED_FORM, TRIVIAL, UNCOVERED, FAILED = range(len(HOW))
HOW_NAMES = np.array(HOW, dtype=object)
"""``HOW_NAMES[codes]``: the names of an array of codes."""


@dataclass
class ValueTable:
    """``V_n`` and ``l(x, mu_n(x))`` at a list of states for the horizons ``ns``.

    Attributes
    ----------
    states : ndarray (S, n_x)
    ns : tuple of int
    V, L : ndarray (S, len(ns))
        NaN where the solve failed (``V_0`` is the terminal cost and ``L`` is 0 there).
    solves : int
        Solves spent.
    """

    states: np.ndarray
    ns: tuple[int, ...]
    V: np.ndarray
    L: np.ndarray
    solves: int

    def col(self, n: int) -> int:
        """Column of horizon ``n``."""
        return self.ns.index(n)

    def stacked(self, other: ValueTable) -> ValueTable:
        """A table of this one's states followed by ``other``'s (same ``ns``)."""
        assert other.ns == self.ns
        return ValueTable(
            np.vstack([self.states, other.states]),
            self.ns,
            np.vstack([self.V, other.V]),
            np.vstack([self.L, other.L]),
            self.solves + other.solves,
        )

    @classmethod
    def build(
        cls,
        ev: ValueFunctionEvaluator,
        states: np.ndarray,
        ns: Sequence[int],
        known_VN: np.ndarray | None = None,
        known_u: np.ndarray | None = None,
    ) -> ValueTable:
        """Evaluate ``V_n`` and ``l(x, mu_n(x))`` for ``n`` in ``ns`` at every state.

        ``known_VN[s]`` and ``known_u[s]`` (``V_N`` and ``mu_N`` at state ``s``, e.g. from the
        closed loop) are used where finite instead of solving the N-step problem again.
        """
        N = ev.problem.N
        cost = stage_cost_of(ev.problem)
        ns = tuple(ns)
        S = states.shape[0]
        V = np.full((S, len(ns)), np.nan)
        L = np.full((S, len(ns)), np.nan)
        solves = 0
        for s in range(S):
            x = states[s]
            reuse = (
                known_VN is not None
                and known_u is not None
                and np.isfinite(known_VN[s])
                and np.isfinite(known_u[s]).all()
            )
            need = [n for n in ns if n > 0 and not (reuse and n == N)]
            vf = ev.evaluate(x, need) if need else None
            solves += len(need)
            for c, n in enumerate(ns):
                if n == 0:
                    V[s, c], L[s, c] = cost.terminal(x), 0.0
                elif reuse and n == N:
                    V[s, c], L[s, c] = float(known_VN[s]), cost.stage(x, known_u[s])
                else:
                    V[s, c], L[s, c] = vf.V[n], vf.stage[n]
        return cls(states, ns, V, L, solves)


class RatioEvaluator:
    """Evaluates the ratios of 7a / 7b from values, falling back to the closed form near 0.

    Parameters
    ----------
    ev : ValueFunctionEvaluator
        Gives the tail controllers (their condensed QPs decide whether the closed form is exact).
    tol_abs : float
        Absolute denominator tolerance.
    """

    def __init__(self, ev: ValueFunctionEvaluator, tol_abs: float):
        self.ev = ev
        self.tol_abs = tol_abs
        prob = ev.problem
        # with input rates the state of the value functions is (x, u(-1)): the closed form of
        # near_origin is of x alone, and x = 0 is not the target, so neither is used
        self.augmented = bool(getattr(prob, "has_rates", False))
        linear = hasattr(ev.controller, "qp") and hasattr(prob.system, "A") and not self.augmented
        self.tails = None
        if linear:  # kept on the controller: the Riccati recursion and maps are built once
            cache = ev.kept()
            self.tails = None if cache is None else cache.get("unconstrained tails")
            if self.tails is None:
                self.tails = UnconstrainedTails(prob, stage_cost_of(prob))
                if cache is not None:
                    cache["unconstrained tails"] = self.tails

    def _feasible(self, x: np.ndarray, n: int) -> bool:
        if n == 0:
            return True
        return self.tails.optimum_is_feasible(self.ev.tail_readonly(n), x)

    def ratio(self, kind: str, n: int, x: np.ndarray, num: float, den: float) -> tuple[float, str]:
        """``(num / den - 1, how)`` for condition ``kind`` ("7a": n is Ñ; "7b": n is n) at ``x``.

        ``num`` and ``den`` are the values from the solves; ``how`` is one of :data:`HOW`.  The
        value is NaN when the entry is uncovered and ``inf`` when a solve failed.
        """
        if not (math.isfinite(num) and math.isfinite(den)):
            return math.inf, "failed"
        if den >= self.tol_abs and den > 0:
            return num / den - 1.0, "solver"
        if self.augmented:
            return math.nan, "uncovered"
        if (self.tails.at_target(x)) if self.tails is not None else not np.any(x):
            return 0.0, "trivial"
        if self.tails is not None:
            if kind == "7b" and self._feasible(x, n):
                return self.tails.ratio_7b(x, n) - 1.0, "closed form"
            if kind == "7a" and self._feasible(x, n) and self._feasible(x, n + 1):
                return self.tails.ratio_7a(x, n) - 1.0, "closed form"
        return math.nan, "uncovered"

    def ratio_codes(
        self,
        is_7a: np.ndarray,
        n,
        X: np.ndarray,
        num: np.ndarray,
        den: np.ndarray,
        one_by_one: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`ratio` of entries of both conditions at once: values and codes into :data:`HOW`.

        Entry ``i`` is (7a) with ``Ñ = n[i]`` where ``is_7a[i]``, else (7b) with ``n[i]``, at
        ``X[i]``.  Entries with a denominator at or above the tolerance are formed in one
        pass; those below it near the target in closed form, in one pass for all horizons
        (:meth:`UnconstrainedTails.feasible_where` and ``ratios_where``): each entry is what
        :meth:`ratio` gives it, up to the round-off of the closed form's quadratic forms (a few
        ulps of the ratio).  ``one_by_one``: the entries below the tolerance through
        :meth:`ratio` itself, bit for bit (the sample sets over tables of states, whose entries
        were always formed so).
        """
        num = np.asarray(num, dtype=float)
        den = np.asarray(den, dtype=float)
        ns = n if getattr(n, "shape", None) == num.shape else np.broadcast_to(n, num.shape)
        vals = np.full(num.shape, np.nan)
        codes = np.zeros(num.shape, dtype=np.int8)  # SOLVER
        fin = np.isfinite(num) & np.isfinite(den)
        big = fin & (den >= self.tol_abs) & (den > 0)
        np.divide(num, den, out=vals, where=big)  # num / den - 1 where big, NaN elsewhere
        np.subtract(vals, 1.0, out=vals, where=big)
        failed = ~fin
        vals[failed] = math.inf
        codes[failed] = FAILED
        small = np.flatnonzero(fin ^ big)  # big is a part of fin
        if not small.size:
            return vals, codes
        if one_by_one:
            for i in small:
                kind = "7a" if is_7a[i] else "7b"
                vals[i], how = self.ratio(kind, int(ns[i]), X[i], float(num[i]), float(den[i]))
                codes[i] = HOW.index(how)
            return vals, codes
        if self.augmented:  # every one uncovered, as ratio() finds it
            codes[small] = UNCOVERED
        elif self.tails is None:  # the origin trivial, the others uncovered (as ratio())
            zero = ~row_any(X[small])
            codes[small] = np.where(zero, TRIVIAL, UNCOVERED)
            vals[small[zero]] = 0.0
        else:
            vals[small], codes[small] = self._near_target(is_7a[small], ns[small], X[small])
        return vals, codes

    def _near_target(
        self, is_7a: np.ndarray, ns: np.ndarray, Xs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`ratio` of entries below the tolerance at the rows ``Xs`` (both conditions)."""
        zero = ~row_any(Xs - self.tails.x_s)
        if zero.any():  # the target itself: trivial; the closed form for the others
            vals = np.full(Xs.shape[0], np.nan)
            codes = np.full(Xs.shape[0], UNCOVERED, dtype=np.int8)
            vals[zero], codes[zero] = 0.0, TRIVIAL
            rest = np.flatnonzero(~zero)
            if rest.size:
                vals[rest], codes[rest] = self._closed_forms(is_7a[rest], ns[rest], Xs[rest])
            return vals, codes
        return self._closed_forms(is_7a, ns, Xs)

    def _closed_forms(self, ar: np.ndarray, nr: np.ndarray, Xr: np.ndarray) -> tuple:
        """The closed form at rows ``Xr`` (none the target) where it is exact, else uncovered."""
        # (7b) needs the n-step tail's optimum unconstrained at x, (7a) the n- and (n+1)-step's:
        # the shortcut decides the rows of both passes at once, the exact test stays per pass
        tail, K = self.ev.tail_readonly, Xr.shape[0]  # their QPs are read, not solved
        n7a, xinf = nr[ar] + 1, row_abs_max(Xr)
        sure = self.tails.sure_where(
            tail, np.concatenate([nr, n7a]), None, np.concatenate([xinf, xinf[ar]])
        )
        feas = self.tails.feasible_where(tail, nr, Xr, sure[:K])
        if n7a.size:
            feas[ar] &= self.tails.feasible_where(tail, n7a, Xr[ar], sure[K:])
        if feas.all():
            return self.tails.ratios_where(ar, nr, Xr) - 1.0, np.full(K, CLOSED_FORM, np.int8)
        vals = np.full(K, np.nan)
        codes = np.full(K, UNCOVERED, dtype=np.int8)
        if feas.any():
            vals[feas] = self.tails.ratios_where(ar[feas], nr[feas], Xr[feas]) - 1.0
            codes[feas] = CLOSED_FORM
        return vals, codes
