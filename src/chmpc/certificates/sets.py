"""Theorem 1 with beta over samples of a set: an estimate for the set, from per-sample betas."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import finite_or_none

__all__ = ["SetCertificate"]


@dataclass
class SetCertificate:
    """Theorem 1's certificate with beta taken over ``K`` samples of the safe set.

    Attributes
    ----------
    scenario : str
    N, M : int
    K : int
    seed : int
    method : str
    coords : tuple of int
        The sampled coordinates (the others fixed at ``base``).
    samples : ndarray (K, n)
        The states, in sample order.
    state_beta : ndarray (K,)
        The largest beta-matrix entry at each sample alone (NaN: no usable entry, e.g. an
        infeasible sample).
    state_beta_row : list of (int or None)
        The condition (row) where it is attained.
    state_VN : ndarray (K,)
        ``V_N`` at each sample (NaN where infeasible).
    feasible : ndarray of bool (K,)
        Every value-function solve at the sample succeeded.
    beta : float or None
        The largest ``state_beta``: the beta over the samples.
    argmax : int or None
        The sample that attains it.
    beta_vs_K : ndarray (K,)
        Beta over the first ``k`` samples, ``k = 1 .. K`` (non-decreasing; NaN until a sample
        is usable).
    records : list of int
        Samples at which ``beta_vs_K`` increases (the last one is ``argmax``).
    alpha : float or None
        ``1 - beta**(M+1) / (beta+1)**(M-1)``.
    beta_threshold : float
        ``beta*(M)``: ``alpha > 0`` iff ``beta < beta*(M)``.
    stability_constraint_horizon : int or None
    theorem_applies : bool
        ``N >= 2``, ``1 <= M <= N-1``, a usable beta and ``alpha > 0``.
    bounds : ndarray (K,)
        ``V_N(x) / alpha`` at every sample (NaN without a bound).
    x0, x0_J, x0_VN, x0_bound : optional
        The scenario's start, its closed-loop cost, ``V_N(x0)`` and ``V_N(x0) / alpha``.
    x0_in_set : bool or None
        Whether the scenario's start lies in the sampled set.
    report : SweepReport
    """

    scenario: str
    N: int
    M: int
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
    x0: np.ndarray | None = None
    x0_in_set: bool | None = None
    x0_J: float | None = None
    x0_VN: float | None = None
    x0_bound: float | None = None
    report: Any = None
    extras: dict = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (per-sample values in ``samples.csv``)."""
        return {
            "scenario": self.scenario,
            "N": self.N,
            "M": self.M,
            "K": self.K,
            "seed": self.seed,
            "method": self.method,
            "coordinates": [self.names[i] for i in self.coords],
            "feasible_samples": int(self.feasible.sum()),
            "beta": self.beta,
            "argmax": self.argmax,
            "argmax_state": None if self.argmax is None else self.samples[self.argmax].tolist(),
            "argmax_row": None if self.argmax is None else self.state_beta_row[self.argmax],
            "records": self.records,
            "alpha": finite_or_none(self.alpha) if self.alpha is not None else None,
            "beta_threshold": self.beta_threshold,
            "stability_constraint_horizon": self.stability_constraint_horizon,
            "theorem_applies": self.theorem_applies,
            "bound_reason": self.bound_reason,
            "beta_vs_K": [finite_or_none(v) for v in self.beta_vs_K],
            "x0": None if self.x0 is None else self.x0.tolist(),
            "x0_in_set": self.x0_in_set,
            "x0_J": self.x0_J,
            "x0_V_N": self.x0_VN,
            "x0_bound": self.x0_bound,
        }

    def format(self) -> str:
        """Human-readable summary."""

        def f(v, spec=".6g"):
            return "n/a" if v is None else format(v, spec)

        lines = [
            f"scenario {self.scenario}: N={self.N} M={self.M}; {self.K} samples ({self.method}, seed"
            f" {self.seed}) over {', '.join(self.names[i] for i in self.coords)};"
            f" {int(self.feasible.sum())} feasible",
            f"  beta over the samples = {f(self.beta)} (sample {self.argmax}"
            + (
                f", row {self.state_beta_row[self.argmax]}, x = "
                f"{np.array2string(self.samples[self.argmax], precision=4, separator=', ')})"
                if self.argmax is not None
                else ")"
            ),
            f"  alpha = {f(self.alpha)}  (beta*(M={self.M}) = {f(self.beta_threshold, '.5g')});"
            f" stability constraint horizon floor(r)+1 = {f(self.stability_constraint_horizon, 'd')}",
        ]
        if self.theorem_applies:
            fin = self.bounds[np.isfinite(self.bounds)]
            lines.append(
                f"  bound J(x) <= V_N(x)/alpha = {1 / self.alpha:.6g} V_N(x) for every sampled start"
                + (f" (largest {fin.max():.6g})" if fin.size else "")
            )
        else:
            lines.append(f"  no bound: {self.bound_reason}")
        if self.x0 is not None:
            lines.append(
                f"  scenario x0 (in the set: {self.x0_in_set}): J = {f(self.x0_J)},"
                f" V_N(x0) = {f(self.x0_VN)}, bound V_N(x0)/alpha = {f(self.x0_bound)}"
            )
        return "\n".join(lines) + "\n"
