"""Theorem 1 with beta over samples of a set: an *estimate* for the set, not a guarantee.

Assumption 1 must hold at every state of the set.  A finite sample can miss the worst state,
so the beta over ``K`` samples is an estimate of the set's beta (it can only grow with more
samples), and the alpha and bounds it gives are estimates too.  If any sample is infeasible
(some ``V_n`` is infinite there), Assumption 1 fails on the set and no estimate is given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import Summary, finite_or_none, short_number
from chmpc.certificates.horizons import AdmissibleHorizons
from chmpc.certificates.per_inequality import per_row_alpha
from chmpc.certificates.theorem1 import (
    alpha_from_beta,
    beta_threshold,
    stability_constraint_horizon,
)

__all__ = ["SetCertificate", "WHAT_THE_BOUND_MEANS", "set_estimate", "set_per_inequality"]

WHAT_THE_BOUND_MEANS = (
    "alpha is taken over the inequalities of Assumption 1 at the sampled states only. The bound"
    " J(x) <= V_N(x)/alpha for a start x needs Assumption 1 at every state that x's closed loop"
    " and its predictions visit, which can lie outside the samples: it is an estimate, and it can"
    " fail even at a sampled start."
)


@dataclass
class SetCertificate:
    """Theorem 1's estimate with beta taken over ``K`` samples of a set.

    Attributes
    ----------
    scenario : str
    N, M : int
    M_eff : int or None
        The constraint horizon ``M'`` Theorem 1 is applied with: the largest admissible one
        (:func:`chmpc.certificates.horizons.admissible_horizons`).
    K, seed : int
    method : str
    coords : tuple of int
        The sampled coordinates (the others fixed at ``base``).
    names : tuple of str
    samples : ndarray (K, n)
        The states, in sample order.
    state_beta : ndarray (K,)
        The largest beta-matrix entry at each sample alone (NaN: not usable; ``inf``: a
        value-function solve failed, i.e. the sample is infeasible).
    state_beta_row : list of (int or None)
        The condition (row) where it is attained.
    state_VN : ndarray (K,)
        ``V_N`` at each sample (NaN where infeasible).
    feasible : ndarray of bool (K,)
        Every value-function solve at the sample succeeded.
    uncovered : ndarray of int (K,)
        Inequalities at each sample that could not be checked (near the origin, no closed form).
    beta : float or None
        The largest ``state_beta`` over the feasible samples: the estimate of the set's beta.
    argmax : int or None
        The sample that attains it.
    beta_vs_K : ndarray (K,)
        Beta over the first ``k`` samples, ``k = 1 .. K`` (non-decreasing; NaN until a sample
        is usable).
    records : list of int
        Samples at which ``beta_vs_K`` increases (the last one is ``argmax``).
    alpha : float or None
        ``1 - beta**(M'+1) / (beta+1)**(M'-1)``.
    beta_threshold : float or None
        ``beta*(M')``.
    stability_constraint_horizon : int or None
    theorem_applies : bool
        Whether the estimate gives a bound: an admissible ``M'``, every sample feasible and
        checked, and ``alpha > 0`` on the samples.  Even then it is an *estimate* for the set.
    estimate : bool
        Always ``True``: a finite sample certifies nothing about the states it missed.
    bound_reason : str
    bounds : ndarray (K,)
        ``V_N(x) / alpha`` at every sample (NaN without a bound): estimates.
    x0, x0_J, x0_VN, x0_bound : optional
        The scenario's start, its closed-loop cost, ``V_N(x0)`` and (only when ``x0`` lies in
        the sampled set) ``V_N(x0) / alpha``.
    x0_in_set : bool or None
        Whether the scenario's start lies in the sampled set.
    sharp_alpha : float or None
        Theorem 1 with one bound per inequality, each row's largest entry over the samples
        (:func:`chmpc.certificates.per_inequality.per_row_alpha`): an estimate too, never below
        ``alpha`` on the same samples (but for its accuracy margin); ``None`` where the samples
        do not allow one (``bound_reason``).
    sharp_M_eff : int or None
        The ``M'`` that attains it (every admissible one is tried).
    sharp_candidates : list of dict
        ``{"M", "alpha"}`` per admissible ``M'``.
    x0_sharp_bound : float or None
        ``V_N(x0) / sharp_alpha`` when ``x0`` lies in the sampled set.
    report : SweepReport
    """

    scenario: str
    N: int
    M: int
    M_eff: int | None
    K: int
    seed: int
    method: str
    coords: tuple[int, ...]
    names: tuple[str, ...]
    samples: np.ndarray
    state_beta: np.ndarray
    state_beta_row: list[int | None]
    state_VN: np.ndarray
    feasible: np.ndarray
    uncovered: np.ndarray
    beta: float | None
    argmax: int | None
    beta_vs_K: np.ndarray
    records: list[int]
    alpha: float | None
    beta_threshold: float | None
    stability_constraint_horizon: int | None
    theorem_applies: bool
    bound_reason: str
    bounds: np.ndarray
    estimate: bool = True
    x0: np.ndarray | None = None
    x0_in_set: bool | None = None
    x0_J: float | None = None
    x0_VN: float | None = None
    x0_bound: float | None = None
    sharp_alpha: float | None = None
    sharp_M_eff: int | None = None
    sharp_candidates: list = field(default_factory=list)
    x0_sharp_bound: float | None = None
    report: Any = None
    extras: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        """One line: the estimate's alpha over how many samples (it is an estimate)."""
        f = short_number

        return (
            f"SetCertificate(estimate, scenario={self.scenario!r}, N={self.N}, M={self.M},"
            f" K={self.K}, feasible={self.feasible_count}, alpha={f(self.alpha)},"
            f" per_inequality_alpha={f(self.sharp_alpha)})"
        )

    def plot(self, kind: str = "beta_vs_K", scenario: Any = None, ax: Any = None) -> Any:
        """Beta against the number of samples (``"beta_vs_K"``) or the samples (``"samples"``).

        See :func:`chmpc.reports.plotting.plot_set_certificate`.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_set_certificate

        return plot_set_certificate(self, kind, scenario, ax)

    def to_pandas(self) -> Any:
        """One row per sample: see :func:`chmpc.reports.frames.set_certificate_frame` (pandas)."""
        from chmpc.reports.frames import set_certificate_frame

        return set_certificate_frame(self)

    to_dataframe = to_pandas

    @property
    def feasible_count(self) -> int:
        """How many samples were feasible."""
        return int(self.feasible.sum())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (per-sample values in ``samples.csv``)."""
        return {
            "kind": "estimate over a finite sample of the set (not a guarantee)",
            "scenario": self.scenario,
            "N": self.N,
            "M": self.M,
            "M_eff": self.M_eff,
            "K": self.K,
            "seed": self.seed,
            "method": self.method,
            "coordinates": [self.names[i] for i in self.coords],
            "feasible_samples": self.feasible_count,
            "infeasible_samples": int(self.K - self.feasible_count),
            "uncovered_entries": int(self.uncovered.sum()),
            "beta_estimate": finite_or_none(self.beta),
            "argmax": self.argmax,
            "argmax_state": None if self.argmax is None else self.samples[self.argmax].tolist(),
            "argmax_row": None if self.argmax is None else self.state_beta_row[self.argmax],
            "records": self.records,
            "alpha_estimate": finite_or_none(self.alpha),
            "beta_threshold": self.beta_threshold,
            "stability_constraint_horizon": self.stability_constraint_horizon,
            "estimate_gives_bound": self.theorem_applies,
            "bound_reason": self.bound_reason,
            "beta_vs_K": [finite_or_none(v) for v in self.beta_vs_K],
            "x0": None if self.x0 is None else self.x0.tolist(),
            "x0_in_set": self.x0_in_set,
            "x0_J": self.x0_J,
            "x0_V_N": self.x0_VN,
            "x0_bound_estimate": self.x0_bound,
            "per_inequality_alpha_estimate": finite_or_none(self.sharp_alpha),
            "per_inequality_M_eff": self.sharp_M_eff,
            "per_inequality_candidates": [
                {"M": c["M"], "alpha": finite_or_none(c["alpha"])} for c in self.sharp_candidates
            ],
            "x0_per_inequality_bound_estimate": self.x0_sharp_bound,
            "what_the_bound_means": WHAT_THE_BOUND_MEANS,
        }

    def summary(self) -> Summary:
        """The text ``chmpc certify-set`` prints (:meth:`format`)."""
        return Summary(self.format())

    def format(self) -> str:
        """Human-readable summary."""

        def f(v, spec=".6g"):
            return "n/a" if v is None else format(v, spec)

        inf = self.K - self.feasible_count
        lines = [
            f"scenario {self.scenario}: N={self.N} M={self.M}; {self.K} samples ({self.method}, seed"
            f" {self.seed}) over {', '.join(self.names[i] for i in self.coords)};"
            f" {self.feasible_count} feasible, {inf} infeasible",
            "  an ESTIMATE over a finite sample of the set, not a guarantee for the set",
            f"  beta over the samples = {f(self.beta)} (sample {self.argmax}"
            + (
                f", row {self.state_beta_row[self.argmax]}, x = "
                f"{np.array2string(self.samples[self.argmax], precision=4, separator=', ')})"
                if self.argmax is not None
                else ")"
            ),
            f"  alpha = {f(self.alpha)} with M' = {f(self.M_eff, 'd')}"
            f" (beta*(M') = {f(self.beta_threshold, '.5g')}); stability constraint horizon"
            f" floor(r)+1 = {f(self.stability_constraint_horizon, 'd')}",
        ]
        if self.sharp_alpha is not None:
            lines.append(
                f"  one bound per inequality (each row's largest entry over the samples):"
                f" alpha = {f(self.sharp_alpha)} with M' = {f(self.sharp_M_eff, 'd')}"
            )
        if self.theorem_applies:
            best = max(self.alpha, self.sharp_alpha or -np.inf)
            lines.append(
                f"  estimated factor 1/alpha = {1 / best:.6g}: J(x) <= V_N(x)/alpha for a start x"
                " only if Assumption 1 holds with these constants at every state its closed loop"
                " and predictions visit; the samples are evidence for that, not a proof (a"
                " start's own loop can leave the samples: the bound can fail at a sampled start)"
            )
        elif self.sharp_alpha is not None and self.sharp_alpha > 0:
            lines.append(
                f"  paper's form: no bound ({self.bound_reason}); per inequality: estimated"
                f" factor 1/alpha = {1 / self.sharp_alpha:.6g}, with the same caveat:"
                " J(x) <= V_N(x)/alpha only if Assumption 1 holds along each start's loop"
            )
        else:
            lines.append(f"  no bound: {self.bound_reason}")
        if self.x0 is not None:
            where = "in the sampled set" if self.x0_in_set else "NOT in the sampled set"
            tail = (
                f", estimated bound V_N(x0)/alpha = {f(self.x0_bound)} (paper's form),"
                f" {f(self.x0_sharp_bound)} (per inequality)"
                if self.x0_in_set
                else " (the estimate says nothing about it)"
            )
            lines.append(
                f"  scenario x0 ({where}): J = {f(self.x0_J)}, V_N(x0) = {f(self.x0_VN)}{tail}"
            )
        return "\n".join(lines) + "\n"


def set_estimate(
    adm: AdmissibleHorizons,
    state_beta: np.ndarray,
    state_VN: np.ndarray,
    feasible: np.ndarray,
    uncovered: np.ndarray,
) -> dict[str, Any]:
    """Reduce per-sample betas to the set's estimate (the fields of :class:`SetCertificate`).

    Parameters
    ----------
    adm : AdmissibleHorizons
        Of the problem; the estimate uses ``M' = adm.M_max``.
    state_beta, state_VN : ndarray (K,)
    feasible : ndarray of bool (K,)
    uncovered : ndarray of int (K,)

    Returns
    -------
    dict
        ``M_eff``, ``beta``, ``argmax``, ``beta_vs_K``, ``records``, ``alpha``,
        ``beta_threshold``, ``stability_constraint_horizon``, ``theorem_applies``,
        ``bound_reason``, ``bounds``.
    """
    K = len(state_beta)
    run = np.full(K, np.nan)
    records: list[int] = []
    best = -np.inf
    for k, v in enumerate(state_beta):
        if feasible[k] and np.isfinite(v) and v > best:
            best = v
            records.append(k)
        run[k] = best if np.isfinite(best) else np.nan
    beta = float(best) if records else None
    argmax = records[-1] if records else None
    Mp = adm.M_max if adm.applicable else None
    alpha = hor = None
    thr = beta_threshold(Mp) if Mp is not None else None
    if beta is not None and Mp is not None:
        alpha = alpha_from_beta(beta, Mp)
        hor = stability_constraint_horizon(beta)[0]
    n_inf = int(K - np.sum(feasible))
    reason = ""
    if not adm.applicable:
        reason = f"Theorem 1 does not apply: {adm.reason}"
    elif n_inf:
        reason = (
            f"{n_inf} of {K} samples are infeasible (V_n is infinite there), so Assumption 1"
            " fails on the set"
        )
    elif int(np.sum(uncovered)):
        reason = (
            f"{int(np.sum(uncovered))} inequalities at the samples could not be checked"
            " (denominator below tolerance, no closed form)"
        )
    elif beta is None:
        reason = "no usable sample"
    elif not alpha > 0:
        reason = f"alpha = {alpha:.4g} <= 0: beta = {beta:.4g} is not below beta*({Mp}) = {thr:.4g}"
    applies = not reason
    bounds = state_VN / alpha if applies else np.full(K, np.nan)
    return {
        "M_eff": Mp,
        "beta": beta,
        "argmax": argmax,
        "beta_vs_K": run,
        "records": records,
        "alpha": alpha,
        "beta_threshold": thr,
        "stability_constraint_horizon": hor,
        "theorem_applies": applies,
        "bound_reason": reason,
        "bounds": bounds,
    }


def set_per_inequality(
    adm: AdmissibleHorizons,
    N: int,
    entries: list[str | None],
    usable: bool,
) -> dict[str, Any]:
    """The per-inequality alpha over samples: each row's largest entry (an estimate).

    Parameters
    ----------
    adm : AdmissibleHorizons
    N : int
    entries : list of str or None
        ``PointResult.state_entries`` of each sample (JSON).
    usable : bool
        Whether every sample was feasible and checked (as the paper's form requires).

    Returns
    -------
    dict
        ``sharp_alpha``, ``sharp_M_eff`` and ``sharp_candidates``.
    """
    out: dict[str, Any] = {"sharp_alpha": None, "sharp_M_eff": None, "sharp_candidates": []}
    if not (usable and adm.applicable and entries) or any(e is None for e in entries):
        return out
    docs = [json.loads(e) for e in entries]

    def col(kind: str, n: int) -> np.ndarray:
        vals = [d[kind].get(str(n), None) for d in docs]
        return np.array([np.nan if v is None else float(v) for v in vals], dtype=float)

    best = None
    for Mp in adm.values:
        Nt = N - Mp
        rows = [col("7a", Nt)] + [col("7b", Nt + r) for r in range(1, Mp + 1)]
        mat = np.vstack(rows)
        if np.isnan(mat).any() or np.isinf(mat).any():
            out["sharp_candidates"].append({"M": Mp, "alpha": None})
            continue
        a = per_row_alpha(mat)
        out["sharp_candidates"].append({"M": Mp, "alpha": a})
        if best is None or a >= best[0]:
            best = (a, Mp)
    if best is not None:
        out["sharp_alpha"], out["sharp_M_eff"] = best
    return out
