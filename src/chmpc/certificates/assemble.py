"""The :class:`~chmpc.certificates.certificate.Certificate` from the candidates of Theorem 1.

:func:`assemble_certificate` chooses ``M'`` (the admissible one with the largest ``alpha``,
or the one asked for), states the hypotheses and the reason when the theorem does not apply,
and adds the per-inequality form and the certificates computed beside it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none
from chmpc.certificates.candidates import Candidate, excluded_entries
from chmpc.certificates.certificate import Certificate
from chmpc.certificates.horizons import AdmissibleHorizons
from chmpc.certificates.per_inequality import assemble as per_inequality_of
from chmpc.certificates.theorem1 import beta_threshold, stability_constraint_horizon
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.model.problem import MPCProblem

__all__ = ["assemble_certificate"]


def assemble_certificate(
    ev: ValueFunctionEvaluator,
    adm: AdmissibleHorizons,
    cands: list[Candidate],
    samples: str,
    tol_abs: float,
    solves: int,
    J: float | None,
    V0: float | None,
    force_M: int | None = None,
    step_alphas: dict | None = None,
    step_minima: dict | None = None,
    **extra: Any,
) -> Certificate:
    """The certificate of the best candidate (or of ``M' = force_M``) with ``extra`` fields.

    Parameters
    ----------
    ev : ValueFunctionEvaluator
        Of the controller (its problem's ``N``, ``M`` and whether it is linear).
    adm : AdmissibleHorizons
    cands : list of Candidate
        One per admissible ``M'`` evaluated (empty: nothing to check).
    samples : str
        The sample set (:data:`chmpc.certificates.analysis.SAMPLE_SETS`).
    tol_abs : float
        The absolute denominator tolerance used.
    solves : int
        Solves spent on the certificate.
    J, V0 : float or None
        The loop's cost and ``V_N(x(0))`` (``None`` over states).
    force_M : int, optional
    step_alphas : dict, optional
        ``{M': per-step alphas}`` of the per-inequality form where the caller has them.
    step_minima : dict, optional
        ``{M': min of its per-step alphas}`` (NaN where one is NaN), with ``step_alphas``.
    **extra
        Further :class:`Certificate` fields (``a_posteriori``, ``bracket``,
        ``per_inequality``, ``extras``, ...).

    Returns
    -------
    Certificate
    """
    N, M = ev.problem.N, ev.problem.M
    best = max(cands, key=lambda c: (c.score, c.M)) if cands else None
    if force_M is not None:
        best = next((c for c in cands if c.M == force_M), None)
    fields = _best_fields(best)
    hyp, applies, reason, bound, check = _verdict(N, adm, best, fields, J, V0)
    if "per_inequality" not in extra:
        refused = reason if (not hyp["N >= 2"] or not adm.applicable) else ""
        extra["per_inequality"] = per_inequality_of(
            [c for c in cands if force_M is None or c.M == force_M],
            form="per step" if samples == "proof" else "per row",
            is_certificate=samples in ("proof", "predicted"),
            J=J,
            V0=V0,
            refused=refused,
            step_alphas=step_alphas,
            step_minima=step_minima,
        )
    candidates = [_candidate_row(c, N) for c in cands]
    # the NLP path's certificates assume that IPOPT's local optima are global (summary marks them)
    extra["extras"] = {
        "nonlinear": not isinstance(ev.problem, MPCProblem),
        **extra.get("extras", {}),
    }
    M_eff = None if best is None else best.M
    return Certificate(
        N=N,
        M=M,
        N_tilde=None if M_eff is None else N - M_eff,
        **fields,
        bound=bound,
        bound_reason=reason,
        hypotheses=hyp,
        theorem_applies=applies,
        J=J,
        V_N0=V0,
        alpha_J_le_VN=check,
        denominator_tol=tol_abs,
        solves=solves,
        samples=samples,
        M_eff=M_eff,
        admissible=adm,
        candidates=candidates,
        **extra,
    )


def _verdict(N: int, adm, best: Candidate | None, fields: dict, J, V0):
    """Theorem 1's hypotheses, whether it applies, why not, the bound and ``alpha J <= V_N``.

    Returns ``(hypotheses, applies, reason, bound, check)``.
    """
    beta, alpha = fields["beta"], fields["alpha"]
    hyp = {
        "N >= 2": N >= 2,
        "admissible M'": adm.applicable,
        "values computed": best is not None and best.failed == 0,
        "every needed entry checked": best is not None and best.uncovered == 0,
        "beta found": beta is not None,
        "alpha > 0": alpha is not None and alpha > 0,
    }
    applies = all(hyp.values())
    reason = _reason(hyp, adm, best, beta, alpha)
    bound = check = None
    if applies and V0 is not None:
        bound = V0 / alpha
    elif applies:
        reason = "no V_N(x(0)) (beta over states only: the bound from x is V_N(x) / alpha)"
    if applies and J is not None and V0 is not None:
        check = bool(alpha * J <= V0 + 1e-9 * (1.0 + abs(V0)))
    return hyp, applies, reason, bound, check


def _candidate_row(c: Candidate, N: int) -> dict[str, Any]:
    """One row of :attr:`Certificate.candidates`."""
    return {
        "M": c.M,
        "N_tilde": N - c.M,
        "beta": c.beta,
        "alpha": c.alpha,
        "uncovered": c.uncovered,
        "failed": c.failed,
    }


def _best_fields(best: Candidate | None) -> dict[str, Any]:
    """The :class:`Certificate` fields that describe the chosen candidate's matrix."""
    out: dict[str, Any] = {
        "beta_matrix": np.full((1, 0), np.nan),
        "row_labels": (),
        "excluded": [],
        "excluded_samples": 0,
        "uncovered": 0,
        "beta": None,
        "beta_argmax": None,
        "beta_at": None,
        "beta_rows_max": [],
        "alpha": None,
        "r": None,
        "stability_constraint_horizon": None,
    }
    if best is None:
        return out
    matrix = best.matrix
    excl, n_excl = excluded_entries(best)
    out.update(
        beta_matrix=matrix,
        row_labels=tuple(best.labels),
        excluded=excl,
        excluded_samples=n_excl,
        uncovered=best.uncovered,
        beta=best.beta,
        beta_argmax=best.argmax,
        alpha=best.alpha,
    )
    if best.argmax is not None:
        at = best.describe(*best.argmax)
        at["value"] = finite_or_none(best.beta)
        out["beta_at"] = at
    if matrix.shape[1] and best.row_tops is not None:  # the same maxima, found before
        out["beta_rows_max"] = [None if t is None else float(t) for t in best.row_tops]
    elif matrix.shape[1]:
        usable = ~np.isnan(matrix)
        top = np.where(usable, matrix, -np.inf).max(axis=1)
        out["beta_rows_max"] = [
            float(v) if u else None
            for v, u in zip(top.tolist(), usable.any(axis=1).tolist(), strict=True)
        ]
    else:
        out["beta_rows_max"] = [None] * matrix.shape[0]
    if best.beta is not None and math.isfinite(best.beta):
        out["stability_constraint_horizon"], out["r"] = stability_constraint_horizon(best.beta)
    return out


def _reason(hyp: dict, adm: AdmissibleHorizons, best, beta, alpha) -> str:
    """Why Theorem 1 does not apply (empty when it does)."""
    if not hyp["N >= 2"] or not adm.applicable:
        return f"Theorem 1 does not apply: {adm.reason}"
    if best is None:
        return "no applied closed-loop step to check"
    if not hyp["values computed"]:
        return f"{best.failed} value-function solve(s) failed (V_n is infinite there)"
    if not hyp["every needed entry checked"]:
        n = best.uncovered
        return (
            f"{n} needed inequalit{'y' if n == 1 else 'ies'} could not be checked"
            " (denominator below tolerance, no closed form near the origin)"
        )
    if beta is None:
        return "no usable entry"
    if not hyp["alpha > 0"]:
        M_eff = best.M
        return (
            f"alpha = {alpha:.4g} <= 0 for every admissible M' (best M' = {M_eff}: beta ="
            f" {beta:.4g} is not below beta*({M_eff}) = {beta_threshold(M_eff):.4g})"
        )
    return ""
