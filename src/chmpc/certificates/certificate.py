"""The :class:`Certificate` of a closed loop or of states: every certificate side by side.

The fields are filled by :func:`chmpc.certificates.assemble.assemble_certificate`; what each
certificate assumes and guarantees is in ``docs/theory.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import Summary, finite_or_none, short_number
from chmpc.certificates.a_posteriori import APosterioriBound
from chmpc.certificates.bracket import OptimalityBracket
from chmpc.certificates.horizons import AdmissibleHorizons
from chmpc.certificates.per_inequality import PerInequality
from chmpc.certificates.summary import certificate_table

__all__ = ["Certificate"]


@dataclass(frozen=True)
class Certificate:
    """Theorem 1 for one controller (along a closed loop or over states), with the others.

    Attributes
    ----------
    N, M : int
        The problem's horizons.
    N_tilde : int or None
        ``Ñ' = N - M'`` of the constraint horizon ``M'`` the theorem was applied with.
    M_eff : int or None
        That ``M'``: the admissible one (``1 <= M' <= M'_max``, see ``admissible``) with the
        largest ``alpha``.  ``None`` when no ``M'`` is admissible.
    admissible : AdmissibleHorizons
        The admissible ``M'`` and why (per-group horizons, ``M = N``, ``M = 0``).
    candidates : list of dict
        ``{"M", "N_tilde", "beta", "alpha", "uncovered"}`` for every admissible ``M'``.
    samples : str
        The sample set, one of :data:`SAMPLE_SETS`.
    is_certificate : bool
        Whether the sample set makes the bound a certificate (``"proof"``, ``"predicted"``) or
        an estimate (``"trajectory"``, ``"states"``).
    beta_matrix : ndarray (rows, columns)
        The entries ``numerator / denominator - 1`` for ``M'``.  ``"proof"``: one column per
        closed-loop step, rows as in ``row_labels``; otherwise one column per state, row 0
        (7a) ``V_{Ñ'+1}/V_Ñ' - 1`` and row ``r`` (7b) ``V_{Ñ'+r}/l(x, mu_{Ñ'+r}) - 1``.
        Uncovered entries are NaN, failed ones ``inf``.
    row_labels : tuple of str
    excluded : list of dict
        ``{"row", "sample", "reason", "how"}`` of every entry whose denominator is below the
        tolerance or whose solve failed (``how``: ``"closed form"``, ``"trivial"``,
        ``"uncovered"``, ``"failed"``).
    excluded_samples : int
        Distinct states (columns) with at least one such entry.
    uncovered : int
        Entries that could not be checked (denominator below tolerance, no closed form): a
        certificate that needs one does not apply.
    beta : float or None
        The largest entry for ``M'``.
    beta_argmax : (int, int) or None
        ``(row, column)`` of ``beta_matrix`` where beta is attained.
    beta_at : dict or None
        Where beta is attained, in words: ``condition``, ``n``, ``state`` and the index ``k``.
    beta_rows_max : list of float or None
    alpha : float or None
        ``1 - beta**(M'+1) / (beta+1)**(M'-1)``.
    bound : float or None
        ``V_N(x(0)) / alpha`` when the theorem applies.
    bound_reason : str
    r : float or None
    stability_constraint_horizon : int or None
        ``floor(r) + 1`` for this beta.  Beta itself depends on ``M``, so this is not a
        prediction of the stability of other constraint horizons.
    hypotheses : dict
    theorem_applies : bool
        The theorem's hypotheses hold with this sample set (for an estimate: on its samples).
    J, V_N0 : float or None
    alpha_J_le_VN : bool or None
    denominator_tol : float
        The absolute denominator tolerance used.
    solves : int
        Solves spent on this certificate (Theorem 1, a posteriori and bracket).
    beta_trajectory : float or None
        Beta over the closed-loop states alone (the paper's estimate) when it was computed.
    predicted_beta_matrix, predicted_states, predicted_excluded
        For ``samples="predicted"``: the matrix over the predicted states.
    a_posteriori : APosterioriBound or None
        The a-posteriori ``alpha`` along the loop (``None`` over states).
    bracket : OptimalityBracket or None
        ``V_N^full(x0) <= V_inf(x0)`` and ``J / V_N^full(x0)`` (``None`` over states).
    per_inequality : PerInequality or None
        Theorem 1 with one constant per inequality (:mod:`chmpc.certificates.per_inequality`):
        per step along a loop, per row over states; never a smaller alpha than the paper's
        form on the same entries.  A certificate or an estimate as the sample set is.
    """

    N: int
    M: int
    N_tilde: int | None
    beta_matrix: np.ndarray
    row_labels: tuple[str, ...]
    excluded: list[dict[str, Any]]
    beta: float | None
    beta_argmax: tuple[int, int] | None
    beta_rows_max: list[float | None]
    alpha: float | None
    bound: float | None
    bound_reason: str
    r: float | None
    stability_constraint_horizon: int | None
    hypotheses: dict[str, bool]
    theorem_applies: bool
    J: float | None
    V_N0: float | None
    alpha_J_le_VN: bool | None
    denominator_tol: float
    solves: int = 0
    samples: str = "proof"
    beta_trajectory: float | None = None
    beta_argmax_set: str = ""
    predicted_beta_matrix: np.ndarray | None = None
    predicted_states: np.ndarray | None = None
    predicted_excluded: list[dict[str, Any]] = field(default_factory=list)
    M_eff: int | None = None
    admissible: AdmissibleHorizons | None = None
    candidates: list[dict[str, Any]] = field(default_factory=list)
    beta_at: dict[str, Any] | None = None
    excluded_samples: int = 0
    uncovered: int = 0
    a_posteriori: APosterioriBound | None = None
    bracket: OptimalityBracket | None = None
    per_inequality: PerInequality | None = None
    extras: dict = field(default_factory=dict)
    """E.g. ``nonlinear`` (the NLP path's loop) and ``entries`` (over states)."""

    @property
    def is_certificate(self) -> bool:
        """Whether the sample set makes the bound a certificate (not an estimate)."""
        return self.samples in ("proof", "predicted")

    def __repr__(self) -> str:
        """One line: each certificate's alpha and bound (``print`` showed 22k characters)."""
        f = short_number

        sharp, post, brk = self.per_inequality, self.a_posteriori, self.bracket
        parts = [
            f"samples={self.samples!r}",
            f"N={self.N}",
            f"M={self.M}",
            f"alpha={f(self.alpha)}",
            f"bound={f(self.bound)}",
        ]
        if sharp is not None:
            parts.append(f"per_inequality_alpha={f(sharp.alpha)}")
        if post is not None:
            parts.append(f"a_posteriori_alpha={f(post.alpha)}")
        if brk is not None:
            parts.append(f"bracket_ratio={f(brk.ratio if brk.applies else None)}")
        return f"Certificate({', '.join(parts)})"

    def summary(self) -> Summary:
        """The table ``chmpc analyze`` prints (:func:`chmpc.certificates.summary.certificate_table`)."""
        return Summary(certificate_table(self, nonlinear=self.extras.get("nonlinear", False)))

    def plot(self) -> Any:
        """The certificate's figure: beta's entries, the per-step decrease and the bounds.

        See :func:`chmpc.reports.plotting.plot_certificate`.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_certificate

        return plot_certificate(self)

    def to_pandas(self, table: str = "entries") -> Any:
        """One row per beta-matrix entry (``"entries"``) or per closed-loop step (``"steps"``).

        See :func:`chmpc.reports.frames.certificate_frame` (needs pandas).
        """
        from chmpc.reports.frames import certificate_frame

        return certificate_frame(self, table)

    to_dataframe = to_pandas

    def to_dict(self, include_matrix: bool = True) -> dict[str, Any]:
        """A JSON-ready dict (NaN and inf entries of the matrices become ``null``)."""
        out = {
            "samples": self.samples,
            "is_certificate": self.is_certificate,
            "N": self.N,
            "M": self.M,
            "M_eff": self.M_eff,
            "N_tilde": self.N_tilde,
            "admissible_M": None if self.admissible is None else list(self.admissible.values),
            "admissible_reason": None if self.admissible is None else self.admissible.reason,
            "candidates": [
                {k: finite_or_none(v) if isinstance(v, float) else v for k, v in c.items()}
                for c in self.candidates
            ],
            "beta": finite_or_none(self.beta),
            "beta_argmax": None if self.beta_argmax is None else list(self.beta_argmax),
            "beta_at": self.beta_at,
            "beta_rows_max": [finite_or_none(v) for v in self.beta_rows_max],
            "alpha": finite_or_none(self.alpha),
            "bound": finite_or_none(self.bound),
            "bound_reason": self.bound_reason,
            "r": finite_or_none(self.r),
            "stability_constraint_horizon": self.stability_constraint_horizon,
            "hypotheses": self.hypotheses,
            "theorem_applies": self.theorem_applies,
            "alpha_J_le_VN": self.alpha_J_le_VN,
            "excluded_entries": self.excluded,
            "excluded_samples": self.excluded_samples,
            "uncovered_entries": self.uncovered,
            "denominator_tol": self.denominator_tol,
            "row_labels": list(self.row_labels),
            "beta_trajectory": finite_or_none(self.beta_trajectory),
            "predicted_samples": 0
            if self.predicted_states is None
            else int(self.predicted_states.shape[0]),
            "solves": self.solves,
            "a_posteriori": None if self.a_posteriori is None else self.a_posteriori.to_dict(),
            "bracket": None if self.bracket is None else self.bracket.to_dict(),
            "per_inequality": None
            if self.per_inequality is None
            else self.per_inequality.to_dict(),
        }
        if include_matrix:
            out["beta_matrix"] = _json_matrix(self.beta_matrix)
            if self.predicted_beta_matrix is not None:
                out["predicted_beta_matrix"] = _json_matrix(self.predicted_beta_matrix)
        return out


def _json_matrix(mat: np.ndarray) -> list[list[float | None]]:
    return [[finite_or_none(v) for v in row] for row in np.atleast_2d(mat)]
