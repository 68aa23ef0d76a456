"""Theorem 1 with one constraint horizon ``M'``: the candidates that :func:`analyze` chooses from.

A :class:`Candidate` holds the entries ``numerator / denominator - 1`` of one ``M'`` (its beta
matrix), how each was evaluated (codes into :data:`chmpc.certificates.beta.HOW`), beta, where
it is attained, and alpha.  The entries of every admissible ``M'`` are evaluated in one pass
(:func:`proof_candidates` from the proof set, :func:`table_candidates` from a table of
states); each candidate is then a choice of rows (and columns) of those arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import InitVar, dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from chmpc.certificates.beta import (
    FAILED,
    HOW,
    SOLVER,
    UNCOVERED,
    RatioEvaluator,
    ValueTable,
)
from chmpc.certificates.proof_set import ProofSetData
from chmpc.certificates.theorem1 import alpha_of

__all__ = ["Candidate", "excluded_entries", "proof_candidates", "table_candidates", "table_entries"]

_REASON = {
    "closed form": "denominator below tolerance: evaluated in closed form",
    "trivial": "the origin: holds for every beta",
    "uncovered": "denominator below tolerance and no closed form: not checked",
    "failed": "a value-function solve failed",
}
_REASON_OF_CODE = [_REASON.get(h, "") for h in HOW]


@dataclass
class Candidate:
    """Theorem 1 with one ``M'``: its entries, beta and alpha.

    Attributes
    ----------
    M : int
        ``M'``.
    matrix : ndarray (rows, columns)
        The entries; NaN uncovered, ``inf`` failed.
    how : ndarray of int8 (rows, columns)
        How each entry was evaluated: an index into :data:`chmpc.certificates.beta.HOW`.
    labels : tuple of str
        One per row.
    describe : callable
        ``(row, column) -> dict``: where an entry is, in words.
    beta, argmax, alpha
        The largest entry, its ``(row, column)`` and ``alpha_from_beta(beta, M')``
        (``-inf`` when beta is infinite); ``None`` without an entry.
    uncovered, failed : int
        Entries not checked, and entries whose solve failed.
    """

    M: int
    matrix: np.ndarray
    how: np.ndarray
    labels: tuple[str, ...]
    describe: Callable[[int, int], dict]
    beta: float | None = None
    argmax: tuple[int, int] | None = None
    alpha: float | None = None
    uncovered: int = 0
    failed: int = 0
    row_tops: list | None = None
    """The largest entry of each row (``None``: none) where the caller has them."""
    stats: InitVar[tuple | None] = None
    """``(uncovered, failed, argmax or None)`` when the caller has them (:func:`_row_stats`)."""

    def __post_init__(self, stats: tuple | None = None) -> None:
        m = self.matrix
        if stats is None:
            self.uncovered = int(np.count_nonzero(self.how == UNCOVERED))
            self.failed = int(np.count_nonzero(self.how == FAILED))
            nan = np.isnan(m)
            idx = None
            if m.size and not nan.all():
                idx = np.unravel_index(int(np.argmax(np.where(nan, -np.inf, m))), m.shape)
        else:
            self.uncovered, self.failed, idx = stats
        if idx is not None:
            self.beta = float(m[idx])
            self.argmax = (int(idx[0]), int(idx[1]))
            if math.isfinite(self.beta):  # an entry found here: a float, not NaN
                self.alpha = alpha_of(self.beta, int(self.M))
            else:
                self.alpha = -math.inf

    @property
    def score(self) -> float:
        """Alpha, with an unusable candidate last (uncovered entries disqualify)."""
        if self.alpha is None or self.uncovered or self.failed:
            return -math.inf
        return self.alpha


def excluded_entries(cand: Candidate) -> tuple[list[dict[str, Any]], int]:
    """``({"row", "sample", "reason", "how"}`` of every entry not from the solver, columns hit).

    Row-major order, as the matrix reads.
    """
    rows, cols = np.nonzero(cand.how != SOLVER)
    codes = cand.how[rows, cols].tolist()
    cols_l = cols.tolist()
    out = [
        {"row": r, "sample": c, "reason": _REASON_OF_CODE[h], "how": HOW[h]}
        for r, c, h in zip(rows.tolist(), cols_l, codes, strict=True)
    ]
    return out, len(set(cols_l))


# ------------------------------------------------------------------------------------------
# the proof set
# ------------------------------------------------------------------------------------------


def proof_candidates(data: ProofSetData, Ms: Sequence[int], N: int) -> list[Candidate]:
    """One :class:`Candidate` per ``M'`` in ``Ms`` from the proof set's entries.

    Rows of ``M'``: (7b) with ``n = N`` at ``x(k)``, (7b) at ``z_0 .. z_{M'-2}``, (7a) at
    ``z_{M'-1}``; one column per closed-loop step.  The row statistics of every row are
    formed once and each candidate's from them (:func:`_proof_stats`).
    """
    if data.T == 0:
        out = []
        for Mp in Ms:
            mat, how = np.full((Mp + 1, 0), np.nan), np.full((Mp + 1, 0), SOLVER, dtype=np.int8)
            out.append(Candidate(Mp, mat, how, _proof_labels(Mp, N), _proof_describe(Mp, N)))
        return out
    # rows 0 .. M_max-1: (7b) at x(k), then at z_0 .. z_{M_max-2}; row M_max + M' - 1: (7a) of M'
    vals = np.vstack([data.loop_7b[None, :], data.pred_7b.T, data.pred_7a.T])
    codes = np.vstack([data.how_loop[None, :], data.how_7b.T, data.how_7a.T])
    M_max = data.M_max
    stats = _row_stats(vals, codes)
    mats, hows = _stacked_matrices(vals, M_max, Ms), _stacked_matrices(codes, M_max, Ms)
    out = []
    cand_stats = _proof_stats(stats[:M_max], stats[M_max:], Ms)
    for i, (Mp, st) in enumerate(zip(Ms, cand_stats, strict=True)):
        mat, how = mats[i, : Mp + 1], hows[i, : Mp + 1]
        cand = Candidate(Mp, mat, how, _proof_labels(Mp, N), _proof_describe(Mp, N), stats=st)
        cand.row_tops = [s[2] for s in stats[:Mp]] + [stats[M_max + Mp - 1][2]]
        out.append(cand)
    return out


def _stacked_matrices(rows: np.ndarray, M_max: int, Ms: Sequence[int]) -> np.ndarray:
    """Every ``M'``'s matrix from the rows of :func:`proof_candidates`, in one array.

    ``out[i, :M' + 1]`` (``M' = Ms[i]``, a contiguous block) is the (7b) rows ``0 .. M'-1``
    followed by the (7a) row of ``M'``; the rows after it are not used.
    """
    out = np.empty((len(Ms), M_max + 1, rows.shape[1]), dtype=rows.dtype)
    out[:, :M_max] = rows[None, :M_max]
    M = np.asarray(Ms)
    out[np.arange(len(Ms)), M] = rows[M_max + M - 1]
    return out


def _proof_stats(b_stats: list[tuple], a_stats: list[tuple], Ms: Sequence[int]) -> list[tuple]:
    """:func:`_stats_of` of the rows ``b_stats[:M'] + [a_stats[M' - 1]]`` of each ``M'`` in ``Ms``.

    One pass down the (7b) rows: their counts and first largest entry so far, to which each
    ``M'`` adds its (7a) row (the last row of its matrix: it wins only by a larger entry).
    """
    by_M = {}
    unc = fail = 0
    best = None  # (top, row, column) over the (7b) rows so far
    for r, (u, f, top, col) in enumerate(b_stats[: max(Ms)]):
        unc, fail = unc + u, fail + f
        if top is not None and (best is None or top > best[0]):
            best = (top, r, col)
        au, af, atop, acol = a_stats[r]
        last = best
        if atop is not None and (last is None or atop > last[0]):
            last = (atop, r + 1, acol)
        by_M[r + 1] = (unc + au, fail + af, None if last is None else (last[1], last[2]))
    return [by_M[Mp] for Mp in Ms]


def _row_stats(vals: np.ndarray, how: np.ndarray) -> list[tuple]:
    """Per row: ``(uncovered, failed, largest usable entry or None, its first column)``."""
    nan = np.isnan(vals)
    usable = np.where(nan, -np.inf, vals)
    arg = usable.argmax(axis=1).tolist()
    top = usable.max(axis=1).tolist()  # the entry at arg: a maximum is exact
    has = (~nan.all(axis=1)).tolist()
    unc = (how == UNCOVERED).sum(axis=1).tolist()
    fail = (how == FAILED).sum(axis=1).tolist()
    return [
        (u, f, t if h else None, a) for u, f, t, h, a in zip(unc, fail, top, has, arg, strict=True)
    ]


def _stats_of(rows: list[tuple]) -> tuple:
    """The ``stats`` of a matrix of these rows: what ``np.argmax`` over it (row-major) finds."""
    best = None
    for r, (_, _, top, col) in enumerate(rows):
        if top is not None and (best is None or top > best[0]):
            best = (top, r, col)
    return (
        sum(s[0] for s in rows),
        sum(s[1] for s in rows),
        None if best is None else (best[1], best[2]),
    )


@lru_cache(maxsize=512)
def _proof_labels(Mp: int, N: int) -> tuple[str, ...]:
    return (
        (f"7b n={N} at x(k)",)
        + tuple(f"7b n={N - 1 - j} at z_{j}" for j in range(Mp - 1))
        + (f"7a Ñ'={N - Mp} at z_{Mp - 1}",)
    )


@lru_cache(maxsize=512)
def _proof_describe(Mp: int, N: int) -> Callable[[int, int], dict]:
    def describe(row: int, k: int) -> dict:
        if row == 0:
            return {"condition": "7b", "n": N, "state": f"x({k})", "k": k}
        if row < Mp:
            j = row - 1
            return {
                "condition": "7b",
                "n": N - 1 - j,
                "state": f"z_{j} of the {N - 1}-step prediction from x({k + 1})",
                "k": k,
            }
        return {
            "condition": "7a",
            "n": N - Mp,
            "state": f"z_{Mp - 1} of the {N - 1}-step prediction from x({k + 1})",
            "k": k,
        }

    return describe


# ------------------------------------------------------------------------------------------
# a table of states (trajectory, predicted, states)
# ------------------------------------------------------------------------------------------


def table_entries(
    table: ValueTable, ratios: RatioEvaluator, M_max: int, N: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every entry any ``M' <= M_max`` needs at the table's states, in one pass.

    Returns ``(values, codes)`` of shape ``(2 M_max, S)``: row ``M' - 1`` is (7a) with
    ``Ñ' = N - M'``, row ``M_max + i`` (7b) with ``n = N - M_max + 1 + i``.  The entries below
    the denominator tolerance are formed one by one (:meth:`RatioEvaluator.ratio`), as these
    sample sets always formed them.
    """
    S = table.states.shape[0]
    n7a = N - np.arange(1, M_max + 1)  # Ñ' of row M' - 1
    n7b = N - M_max + 1 + np.arange(M_max)
    c = table.col
    num = np.concatenate([table.V[:, [c(n + 1) for n in n7a]].T, table.V[:, [c(n) for n in n7b]].T])
    den = np.concatenate([table.V[:, [c(n) for n in n7a]].T, table.L[:, [c(n) for n in n7b]].T])
    ns = np.repeat(np.concatenate([n7a, n7b]), S)
    is_7a = np.repeat(np.arange(2 * M_max) < M_max, S)
    X = np.tile(table.states, (2 * M_max, 1))
    vals, codes = ratios.ratio_codes(
        is_7a, ns, X, num.reshape(-1), den.reshape(-1), one_by_one=True
    )
    return vals.reshape(2 * M_max, S), codes.reshape(2 * M_max, S)


def table_candidates(
    table: ValueTable,
    ratios: RatioEvaluator,
    Ms: Sequence[int],
    N: int,
    columns: Sequence[np.ndarray | None] | None = None,
    names: list[str] | None = None,
) -> list[Candidate]:
    """Per ``M'`` in ``Ms``: rows (7a) ``Ñ' = N - M'`` and (7b) ``n = Ñ'+1 .. N`` at the states.

    ``columns[i]``: the states (rows of ``table``) of ``Ms[i]`` (default all); ``names``: the
    states' names in ``describe`` (default ``x[s]``).
    """
    M_max = max(Ms)
    vals, codes = table_entries(table, ratios, M_max, N)
    shared = _row_stats(vals, codes) if columns is None and vals.shape[1] else None
    out = []
    for i, Mp in enumerate(Ms):
        cols = None if columns is None else columns[i]
        rows = [Mp - 1] + list(range(2 * M_max - Mp, 2 * M_max))
        mat, how = vals[rows], codes[rows]
        if cols is not None:
            mat, how = mat[:, cols], how[:, cols]
        stats = None if shared is None else _stats_of([shared[r] for r in rows])
        cols = np.arange(table.states.shape[0]) if cols is None else cols
        describe = _table_describe(Mp, N, cols, names)
        cand = Candidate(Mp, mat, how, _table_labels(Mp, N), describe, stats=stats)
        if shared is not None:
            cand.row_tops = [shared[r][2] for r in rows]
        out.append(cand)
    return out


@lru_cache(maxsize=1024)
def _table_labels(Mp: int, N: int) -> tuple[str, ...]:
    Nt = N - Mp
    return (f"7a: V_{Nt + 1}/V_{Nt} - 1",) + tuple(
        f"7b: V_{Nt + r}/l(x,mu_{Nt + r}) - 1" for r in range(1, Mp + 1)
    )


def _table_describe(Mp: int, N: int, cols: np.ndarray, names: list[str] | None):
    Nt = N - Mp

    def describe(row: int, col: int) -> dict:
        state = names[cols[col]] if names is not None else f"x[{int(cols[col])}]"
        if row == 0:
            return {"condition": "7a", "n": Nt, "state": state}
        return {"condition": "7b", "n": Nt + row, "state": state}

    return describe
