"""Theorem 1 with one bound per inequality: the sharp form of the paper's certificate.

The proof of Theorem 1 chains, for each closed-loop step ``k``, the inequalities (7b) with
``n = N`` at ``x(k)``; along the optimal ``(N-1)``-step prediction ``z`` from ``x(k+1)``, (7b)
with ``n = N-1-j`` at ``z_j`` (``j = 0 .. M'-2``); and (7a) with ``Ñ' = N - M'`` at
``z_{M'-1}``.  The paper bounds all of them by one ``beta``.  Each may instead enter Lemma 2's
induction with its own constant (``docs/theory.md``, Lemma 3): with ``a`` the constant of (7a)
and ``b_j`` those of the (7b) levels, the induction carries ``c = max(a, 0)`` and, one (7b)
level at a time, ``c <- c b_j / (1 + b_j)``, and the step's decrease needs

    ``1 - alpha_k = b_N c = b_N max(a, 0) prod_j b_j / (1 + b_j)``,

with ``b_N`` the constant of (7b) with ``n = N`` at ``x(k)``.  With every constant equal to
``beta`` this is the paper's ``1 - beta^(M'+1) / (beta + 1)^(M'-1)``; the right-hand side grows
with every constant, so the per-inequality alpha is never below the paper's on the same
entries (but for the margin of "solver accuracy" below, at most ``VALUE_RTOL (1 + beta)``).

* **Along a closed loop** every constant is the entry at its own state, step by step
  (:func:`per_step_alpha`), and ``alpha = min_k alpha_k`` (Lemma 1 only needs each step's
  decrease).  With ``M' = 1`` this is ``1 - (V_N(x(k+1)) - V_{N-1}(x(k+1))) / l(x(k), u(k))``,
  which the Bellman identity makes the a-posteriori ratio.
* **Over a set of states** the state of each inequality is unknown, so each constant is the
  largest entry of its row (one row per ``n``) over the states (:func:`per_row_alpha`).

**Solver accuracy.**  The chain is tight: where the loop's first predicted input is nearly the
optimal one, ``alpha_k`` equals the true decrease ratio ``(V_N(x(k)) - V_N(x(k+1))) / l`` up to
the accuracy of the values, and round-off of ``1e-8`` in them decides whether the bound holds
(found by the property test: a terminal-weight loop whose ``alpha_k`` exceeded the decrease by
``6.5e-8``).  So every ``alpha_k`` is taken down by what an error of :data:`VALUE_RTOL` times
``V_N(x(k))`` in the decrease costs, ``VALUE_RTOL (1 + b_N)`` (``V_N(x(k)) / l = 1 + b_N``); over
states by the same with ``b_N`` the row's largest entry.  On ``paper-certificate`` this moves
alpha by about ``3e-6``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none, short_number
from chmpc.certificates.step_ratios import StepRatios

__all__ = [
    "VALUE_RTOL",
    "PerInequality",
    "assemble",
    "per_step_alpha",
    "per_row_alpha",
    "proof_step_alphas",
    "proof_step_alpha_matrix",
    "chain_factor",
]

#: The relative accuracy assumed of the solvers' values ``V_n`` in the per-inequality chain.
VALUE_RTOL = 1e-6


def chain_factor(levels: np.ndarray) -> np.ndarray:
    """``prod_j b_j / (1 + b_j)`` over the last axis (``b = inf`` gives 1, ``b <= 0`` gives 0).

    A (7b) entry ``V_n(x) / l(x, mu_n(x)) - 1 = V_{n-1}(x+) / l`` is ``>= 0``; a negative one
    is round-off and is taken as 0.
    """
    b = np.maximum(np.asarray(levels, dtype=float), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(np.isinf(b), 1.0, b / (1.0 + b))
    return np.prod(f, axis=-1)


def _alpha(top: np.ndarray, a: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """``1 - max(top, 0) max(a, 0) chain_factor(levels) - VALUE_RTOL (1 + max(top, 0))``.

    ``-inf`` where it is infinite; the last term is the margin for the values' accuracy.
    """
    top = np.maximum(np.asarray(top, dtype=float), 0.0)
    a = np.maximum(np.asarray(a, dtype=float), 0.0)
    with np.errstate(invalid="ignore"):
        prod = top * a * chain_factor(levels)
    prod = np.where((top == 0) | (a == 0), 0.0, prod)  # 0 * inf: the inequality holds
    margin = VALUE_RTOL * (1.0 + top)
    return np.where(np.isfinite(prod) & np.isfinite(margin), 1.0 - prod - margin, -np.inf)


def per_step_alpha(matrix: np.ndarray) -> np.ndarray:
    """The per-step alphas of a proof-set matrix (rows: 7b n=N, 7b at z_0 .. z_{M'-2}, 7a).

    Parameters
    ----------
    matrix : ndarray (M' + 1, T)
        ``Certificate.beta_matrix`` of ``samples="proof"`` for one ``M'``: row 0 is (7b) with
        ``n = N`` at ``x(k)``, rows ``1 .. M'-1`` (7b) along the prediction, the last row (7a).
        NaN (uncovered) entries give NaN.

    Returns
    -------
    ndarray (T,)
    """
    m = np.asarray(matrix, dtype=float)
    out = _alpha(m[0], m[-1], m[1:-1].T)
    return np.where(np.isnan(m).any(axis=0), np.nan, out)


def proof_step_alphas(loop_7b: np.ndarray, pred_7b: np.ndarray, pred_7a: np.ndarray, Ms) -> list:
    """:func:`per_step_alpha` of the proof-set matrix of every ``M'`` in ``Ms``, in one pass.

    The matrix of ``M'`` has the rows ``loop_7b``, ``pred_7b[:, :M'-1].T`` and
    ``pred_7a[:, M'-1]`` (:func:`chmpc.certificates.candidates.proof_candidates`); the chain
    factors of all ``M'`` are the running products along the prediction (the products
    :func:`chain_factor` forms, in the same order).

    Returns
    -------
    list of ndarray (T,)
        One per ``M'``.
    """
    return list(proof_step_alpha_matrix(loop_7b, pred_7b, pred_7a, Ms))


def proof_step_alpha_matrix(loop_7b, pred_7b, pred_7a, Ms) -> np.ndarray:
    """:func:`proof_step_alphas` as one array ``(len(Ms), T)``: row ``i`` is ``M' = Ms[i]``.

    Its row minima (``alpha.min(axis=1)``, NaN where a row has a NaN) are the per-step
    form's ``alpha`` of each ``M'`` (:func:`assemble`'s ``step_minima``).
    """
    top = np.maximum(np.asarray(loop_7b, dtype=float), 0.0)
    T, J = pred_7b.shape
    b = np.maximum(pred_7b, 0.0)
    Ms = tuple(Ms)
    # the columns of the M' (a slice, a view, where they are 1 .. M'_max as usual)
    cols = slice(0, len(Ms)) if Ms == tuple(range(1, len(Ms) + 1)) else np.asarray(Ms) - 1
    top_ = top[:, None]
    p7a = pred_7a[:, cols]
    a = np.maximum(p7a, 0.0)
    chain = np.ones((T, J + 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(np.isinf(b), 1.0, b / (1.0 + b))
        np.cumprod(f, axis=1, out=chain[:, 1:])  # chain[:, j]: the product over the first j levels
        prod = top_ * a * chain[:, cols]
    nan_run = np.zeros((T, J + 1), dtype=bool)
    np.logical_or.accumulate(np.isnan(pred_7b), axis=1, out=nan_run[:, 1:])
    nan_run |= np.isnan(loop_7b)[:, None]
    prod = np.where((top_ == 0) | (a == 0), 0.0, prod)
    margin = VALUE_RTOL * (1.0 + top_)
    alpha = np.where(np.isfinite(prod) & np.isfinite(margin), 1.0 - prod - margin, -np.inf)
    alpha[nan_run[:, cols] | np.isnan(p7a)] = np.nan
    return np.ascontiguousarray(alpha.T)


def per_row_alpha(matrix: np.ndarray) -> float:
    """The per-inequality alpha of a state-sample matrix, each row bounded by its largest entry.

    Parameters
    ----------
    matrix : ndarray (M' + 1, S)
        Row 0 (7a) ``V_{Ñ'+1} / V_Ñ' - 1``, row ``r`` (7b) with ``n = Ñ'+r`` (``r = 1 .. M'``),
        one column per state.  NaN entries are skipped (the caller decides whether a
        certificate may skip them).

    Returns
    -------
    float
        ``1 - b_N max(a, 0) prod_{n = Ñ'+1}^{N-1} b_n / (1 + b_n)`` with each constant the
        row's largest entry (NaN when a row has no entry).
    """
    m = np.asarray(matrix, dtype=float)
    if m.shape[1] == 0 or np.isnan(m).all(axis=1).any():
        return math.nan
    rows = np.nanmax(m, axis=1)
    return float(_alpha(rows[-1], rows[0], rows[1:-1]))


def _row_alpha_of(tops: list) -> float:
    """:func:`per_row_alpha` from the rows' largest entries (``None``: a row without one).

    The same operations on Python floats, in the same order (``chain_factor``'s product from
    the first level on).
    """
    if any(t is None for t in tops):
        return math.nan
    top, a = max(tops[-1], 0.0), max(tops[0], 0.0)
    chain = 1.0
    for level in tops[1:-1]:
        b = max(level, 0.0)
        chain *= 1.0 if math.isinf(b) else b / (1.0 + b)
    prod = 0.0 if top == 0 or a == 0 else top * a * chain
    margin = VALUE_RTOL * (1.0 + top)
    return 1.0 - prod - margin if math.isfinite(prod) and math.isfinite(margin) else -math.inf


@dataclass(frozen=True)
class PerInequality(StepRatios):
    """Theorem 1 with one constant per inequality (see the module docstring).

    Attributes
    ----------
    alpha : float or None
        The largest over the admissible ``M'`` of ``min_k alpha_k`` (loops) or of the per-row
        alpha (states).
    M_eff : int or None
        The ``M'`` that attains it.
    bound : float or None
        ``V_N(x(0)) / alpha`` when it applies.
    applies : bool
    reason : str
        Why not (empty when it applies).
    form : str
        ``"per step"`` (along a loop) or ``"per row"`` (over states).
    is_certificate : bool
        Whether the sample set makes it a certificate (else an estimate).
    step_alpha : ndarray
        ``alpha_k`` per closed-loop step for ``M_eff`` (empty over states).
    argmin : int or None
        The step that attains ``alpha`` (loops).
    candidates : list of dict
        ``{"M", "alpha"}`` per admissible ``M'``.
    alpha_J_le_VN : bool or None
        ``alpha J <= V_N(x(0))`` checked numerically (slack ``1e-9 (1 + V_N(x(0)))``).
    """

    alpha: float | None
    M_eff: int | None
    bound: float | None
    applies: bool
    reason: str
    form: str
    is_certificate: bool
    step_alpha: np.ndarray = field(default_factory=lambda: np.zeros(0))
    argmin: int | None = None
    candidates: list[dict[str, Any]] = field(default_factory=list)
    alpha_J_le_VN: bool | None = None

    def __repr__(self) -> str:
        """One line (the per-step alphas are in ``step_alpha``)."""
        a, b = short_number(self.alpha), short_number(self.bound)
        return (
            f"PerInequality(alpha={a}, bound={b}, M_eff={self.M_eff}, applies={self.applies},"
            f" form={self.form!r})"
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "alpha": finite_or_none(self.alpha),
            "M_eff": self.M_eff,
            "bound": finite_or_none(self.bound),
            "applies": self.applies,
            "reason": self.reason,
            "form": self.form,
            "is_certificate": self.is_certificate,
            "argmin_step": self.argmin,
            "candidates": [
                {"M": c["M"], "alpha": finite_or_none(c["alpha"])} for c in self.candidates
            ],
            "alpha_J_le_VN": self.alpha_J_le_VN,
        }


def assemble(
    cands: list,
    *,
    form: str,
    is_certificate: bool,
    J: float | None,
    V0: float | None,
    refused: str = "",
    step_alphas: dict | None = None,
    step_minima: dict | None = None,
) -> PerInequality:
    """The per-inequality certificate from the paper-form candidates (``Candidate`` objects).

    ``cands`` have ``M``, ``matrix``, ``uncovered`` and ``failed``; a candidate with an
    uncovered or failed entry is not claimed, as in the paper's form.  ``refused``: a reason
    that voids every candidate (the paper's form does not apply for it either).
    ``step_alphas``: ``{M': per_step_alpha(matrix)}`` where the caller has them
    (:func:`proof_step_alphas`), and ``step_minima``: ``{M': their minimum}`` (NaN where one
    is NaN: the rows' minima of :func:`proof_step_alpha_matrix`).
    """
    scored = []
    for c in cands:
        if c.matrix.shape[1] == 0:
            continue
        if form == "per step":
            steps = per_step_alpha(c.matrix) if step_alphas is None else step_alphas[c.M]
            if step_minima is not None:
                a = step_minima[c.M]
            else:
                a = math.nan if np.isnan(steps).any() else float(steps.min())
        elif getattr(c, "row_tops", None) is not None:
            steps, a = np.zeros(0), _row_alpha_of(c.row_tops)
        else:
            steps, a = np.zeros(0), per_row_alpha(c.matrix)
        usable = not (c.uncovered or c.failed or math.isnan(a))
        scored.append((c, a, steps, usable))
    candidates = [{"M": c.M, "alpha": None if math.isnan(a) else a} for c, a, _, _ in scored]
    good = [s for s in scored if s[3]]
    if refused or not good:
        reason = refused or (
            "no applied closed-loop step to check"
            if not scored
            else "every admissible M' needs an entry that was not computed or not checked"
        )
        return PerInequality(
            None, None, None, False, reason, form, is_certificate, candidates=candidates
        )
    c, a, steps, _ = max(good, key=lambda s: (s[1], s[0].M))
    argmin = int(np.argmin(steps)) if steps.size else None  # a is not NaN: no NaN in steps
    if not a > 0:
        return PerInequality(
            a, c.M, None, False, f"alpha = {a:.4g} <= 0 for every admissible M' (best M' = {c.M})",
            form, is_certificate, steps, argmin, candidates,
        )  # fmt: skip
    if V0 is None:
        return PerInequality(
            a, c.M, None, True, "", form, is_certificate, steps, argmin, candidates
        )
    check = None if J is None else bool(a * J <= V0 + 1e-9 * (1.0 + abs(V0)))
    return PerInequality(
        a, c.M, V0 / a, True, "", form, is_certificate, steps, argmin, candidates, check
    )
