"""The certificates of a closed loop, and Theorem 1's estimate over states (paper, Section III).

* :func:`analyze` -- every certificate of one closed loop, side by side: Theorem 1 with beta
  over a chosen sample set (by default exactly the states and inequalities its proof uses),
  the a-posteriori ``alpha`` of Grüne and Pannek, and the bracket on the infinite-horizon
  optimum.
* :func:`analyze_states` -- Theorem 1 with beta over given states: an *estimate* for a set.

What each certificate assumes, guarantees and checks is in ``docs/theory.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from chmpc._validation import Summary, as_int, as_scalar, finite_or_none, short_number
from chmpc.certificates.a_posteriori import APosterioriBound, a_posteriori_bound
from chmpc.certificates.beta import DENOMINATOR_TOL, RatioEvaluator, ValueTable
from chmpc.certificates.bracket import OptimalityBracket, optimality_bracket
from chmpc.certificates.horizons import AdmissibleHorizons
from chmpc.certificates.nominal import not_nominal_reason
from chmpc.certificates.per_inequality import PerInequality
from chmpc.certificates.per_inequality import assemble as per_inequality_of
from chmpc.certificates.proof_set import ProofSetData, evaluate_proof_set
from chmpc.certificates.scope import certificate_scope, theorem1_horizons
from chmpc.certificates.summary import certificate_table
from chmpc.certificates.theorem1 import (
    alpha_from_beta,
    beta_threshold,
    stability_constraint_horizon,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.problem import MPCProblem
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["Certificate", "SAMPLE_SETS", "predicted_states", "analyze", "analyze_states"]

SAMPLE_SETS = {
    "proof": "certificate: exactly the states and inequalities the proof of Theorem 1 uses",
    "predicted": "certificate: every condition at the closed-loop and the predicted states",
    "trajectory": "estimate: every condition at the closed-loop states only (the paper's)",
    "states": "estimate: every condition at given states (a finite sample of a set)",
}
"""The sample sets beta can be taken over, and whether the result is a certificate."""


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


# ------------------------------------------------------------------------------------------
# choosing M' and assembling the result
# ------------------------------------------------------------------------------------------


@dataclass
class _Candidate:
    """Theorem 1 with one ``M'``: its entries, beta and alpha."""

    M: int
    matrix: np.ndarray
    how: np.ndarray
    labels: tuple[str, ...]
    describe: Any  # (row, col) -> dict
    beta: float | None = None
    argmax: tuple[int, int] | None = None
    alpha: float | None = None
    uncovered: int = 0
    failed: int = 0

    def __post_init__(self) -> None:
        m = self.matrix
        self.uncovered = int(np.sum(self.how == "uncovered"))
        self.failed = int(np.sum(self.how == "failed"))
        usable = np.where(np.isnan(m), -np.inf, m)
        if m.size and (~np.isnan(m)).any():
            idx = np.unravel_index(int(np.argmax(usable)), m.shape)
            self.beta = float(m[idx])
            self.argmax = (int(idx[0]), int(idx[1]))
            if math.isfinite(self.beta):
                self.alpha = alpha_from_beta(self.beta, self.M)
            else:
                self.alpha = -math.inf

    @property
    def score(self) -> float:
        """Alpha, with an unusable candidate last (uncovered entries disqualify)."""
        if self.alpha is None or self.uncovered or self.failed:
            return -math.inf
        return self.alpha


def _excluded(cand: _Candidate) -> tuple[list[dict], int]:
    out = []
    cols = set()
    for (r, c), how in np.ndenumerate(cand.how):
        if how in ("closed form", "trivial", "uncovered", "failed"):
            reason = {
                "closed form": "denominator below tolerance: evaluated in closed form",
                "trivial": "the origin: holds for every beta",
                "uncovered": "denominator below tolerance and no closed form: not checked",
                "failed": "a value-function solve failed",
            }[how]
            out.append({"row": int(r), "sample": int(c), "reason": reason, "how": how})
            cols.add(int(c))
    return out, len(cols)


def _assemble(
    ev: ValueFunctionEvaluator,
    adm: AdmissibleHorizons,
    cands: list[_Candidate],
    samples: str,
    tol_abs: float,
    solves: int,
    J: float | None,
    V0: float | None,
    force_M: int | None = None,
    **extra: Any,
) -> Certificate:
    N, M = ev.problem.N, ev.problem.M
    best = max(cands, key=lambda c: (c.score, c.M)) if cands else None
    if force_M is not None:
        best = next((c for c in cands if c.M == force_M), None)
    hyp = {
        "N >= 2": N >= 2,
        "admissible M'": adm.applicable,
        "values computed": best is not None and best.failed == 0,
        "every needed entry checked": best is not None and best.uncovered == 0,
    }
    alpha = bound = r = hor = None
    beta = argmax = beta_at = None
    matrix, labels, excl, n_excl, n_unc = np.full((1, 0), np.nan), (), [], 0, 0
    rows_max: list[float | None] = []
    if best is not None:
        matrix, labels = best.matrix, best.labels
        excl, n_excl = _excluded(best)
        n_unc = best.uncovered
        beta, argmax, alpha = best.beta, best.argmax, best.alpha
        if argmax is not None:
            beta_at = best.describe(*argmax)
            beta_at["value"] = finite_or_none(beta)
        rows_max = [
            float(row[~np.isnan(row)].max()) if (~np.isnan(row)).any() else None for row in matrix
        ]
        if beta is not None and math.isfinite(beta):
            hor, r = stability_constraint_horizon(beta)
    hyp["beta found"] = beta is not None
    hyp["alpha > 0"] = alpha is not None and alpha > 0
    applies = all(hyp.values())
    M_eff = None if best is None else best.M
    reason = ""
    if not hyp["N >= 2"] or not adm.applicable:
        reason = f"Theorem 1 does not apply: {adm.reason}"
    elif best is None:
        reason = "no applied closed-loop step to check"
    elif not hyp["values computed"]:
        reason = f"{best.failed} value-function solve(s) failed (V_n is infinite there)"
    elif not hyp["every needed entry checked"]:
        reason = (
            f"{n_unc} needed inequalit{'y' if n_unc == 1 else 'ies'} could not be checked"
            " (denominator below tolerance, no closed form near the origin)"
        )
    elif beta is None:
        reason = "no usable entry"
    elif not hyp["alpha > 0"]:
        reason = (
            f"alpha = {alpha:.4g} <= 0 for every admissible M' (best M' = {M_eff}: beta ="
            f" {beta:.4g} is not below beta*({M_eff}) = {beta_threshold(M_eff):.4g})"
        )
    if applies and V0 is not None:
        bound = V0 / alpha
    elif applies:
        reason = "no V_N(x(0)) (beta over states only: the bound from x is V_N(x) / alpha)"
    check = None
    if applies and J is not None and V0 is not None:
        check = bool(alpha * J <= V0 + 1e-9 * (1.0 + abs(V0)))
    if "per_inequality" not in extra:
        sharp = [c for c in cands if force_M is None or c.M == force_M]
        refused = reason if (not hyp["N >= 2"] or not adm.applicable) else ""
        extra["per_inequality"] = per_inequality_of(
            sharp,
            form="per step" if samples == "proof" else "per row",
            is_certificate=samples in ("proof", "predicted"),
            J=J,
            V0=V0,
            refused=refused,
        )
    candidates = [
        {
            "M": c.M,
            "N_tilde": N - c.M,
            "beta": c.beta,
            "alpha": c.alpha,
            "uncovered": c.uncovered,
            "failed": c.failed,
        }
        for c in cands
    ]
    # the NLP path's certificates assume that IPOPT's local optima are global (summary marks them)
    extra["extras"] = {"nonlinear": not isinstance(ev.problem, MPCProblem), **extra.get("extras", {})}
    return Certificate(
        N=N,
        M=M,
        N_tilde=None if M_eff is None else N - M_eff,
        beta_matrix=matrix,
        row_labels=tuple(labels),
        excluded=excl,
        beta=beta,
        beta_argmax=argmax,
        beta_rows_max=rows_max,
        alpha=alpha,
        bound=bound,
        bound_reason=reason,
        r=r,
        stability_constraint_horizon=hor,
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
        beta_at=beta_at,
        excluded_samples=n_excl,
        uncovered=n_unc,
        **extra,
    )


# ------------------------------------------------------------------------------------------
# beta over a table of states (trajectory, predicted, states)
# ------------------------------------------------------------------------------------------


def _table_candidate(
    table: ValueTable,
    ratios: RatioEvaluator,
    Mp: int,
    N: int,
    columns: np.ndarray | None = None,
    names: list[str] | None = None,
) -> _Candidate:
    """Rows 7a (Ñ' = N - M') and 7b (n = Ñ'+1 .. N) at the states of ``table`` (or a subset)."""
    Nt = N - Mp
    cols = np.arange(table.states.shape[0]) if columns is None else columns
    mat = np.full((Mp + 1, cols.size), np.nan)
    how = np.full(mat.shape, "", dtype=object)
    for c, s in enumerate(cols):
        x = table.states[s]
        mat[0, c], how[0, c] = ratios.ratio(
            "7a", Nt, x, table.V[s, table.col(Nt + 1)], table.V[s, table.col(Nt)]
        )
        for r in range(1, Mp + 1):
            n = Nt + r
            mat[r, c], how[r, c] = ratios.ratio(
                "7b", n, x, table.V[s, table.col(n)], table.L[s, table.col(n)]
            )
    labels = (f"7a: V_{Nt + 1}/V_{Nt} - 1",) + tuple(
        f"7b: V_{Nt + r}/l(x,mu_{Nt + r}) - 1" for r in range(1, Mp + 1)
    )

    def describe(row: int, col: int) -> dict:
        state = names[cols[col]] if names is not None else f"x[{int(cols[col])}]"
        if row == 0:
            return {"condition": "7a", "n": Nt, "state": state}
        return {"condition": "7b", "n": Nt + row, "state": state}

    return _Candidate(Mp, mat, how, labels, describe)


def _check_loop(controller, closed_loop) -> None:
    if not hasattr(controller, "tail_controller"):
        raise ConfigurationError(
            f"controller: expected an MPC controller with tail_controller(n) (e.g."
            f" ConstraintHorizonMPC), got {type(controller).__name__}"
        )
    if not isinstance(closed_loop, ClosedLoopResult):
        raise ConfigurationError(
            f"closed_loop: expected ClosedLoopResult, got {type(closed_loop).__name__}"
        )
    if closed_loop.N is not None and (closed_loop.N, closed_loop.M) != (controller.N, controller.M):
        raise ConfigurationError(
            f"closed_loop: was run with N={closed_loop.N}, M={closed_loop.M}, the controller"
            f" has N={controller.N}, M={controller.M}"
        )


#: Relative tolerance of :func:`_check_own_loop` (solver tolerances are far below it).
OWN_LOOP_RTOL = 1e-5


def _check_own_loop(ev: ValueFunctionEvaluator, closed_loop) -> int:
    """Raise unless ``closed_loop`` is a loop of ``ev``'s controller; return the solves spent.

    The certificates combine the loop's own values and stage costs with the controller's
    tail value functions, so both must be of one problem.  For a linear, time-invariant
    problem (a convex QP: ``V_N`` is unique) ``V_N(x(0))`` is solved again and compared with the
    loop's ``open_loop_value``; a loop of another problem with the same ``N`` and ``M`` (other
    weights, constraints or model) is an error that says so.  NMPC loops are not checked (a
    local optimum from another warm start may differ).
    """
    prob = ev.problem
    V0 = closed_loop.open_loop_value
    if not isinstance(prob, MPCProblem) or prob.time_varying or V0 is None or not closed_loop.T:
        return 0
    kw = {"u_prev": ev.controller.u_prev0} if prob.has_rates else {}
    sol = ev.tail(prob.N).solve(closed_loop.states[0], **kw)
    mine = float(sol.value) if sol.ok else math.inf
    if not abs(mine - V0) <= OWN_LOOP_RTOL * (1.0 + abs(V0)):
        raise ConfigurationError(
            f"closed_loop: its V_N(x(0)) = {V0:.10g}, but this controller gives {mine:.10g} at"
            " the same x(0): the loop was not run by this controller (pass the controller that"
            " produced it)"
        )
    return 1


def predicted_states(
    controller: ConstraintHorizonMPC,
    closed_loop: ClosedLoopResult,
    evaluator: ValueFunctionEvaluator | None = None,
    M: int | None = None,
) -> tuple[np.ndarray, bool]:
    """The states of the optimal ``(N-1)``-step predictions from every ``x(k+1)``.

    Returns ``z_1 .. z_{M-1}`` of the prediction from ``x(k+1)`` for every step ``k`` and
    ``x(T)``, and whether every prediction was solved (``M`` defaults to the problem's).
    """
    ev = evaluator or ValueFunctionEvaluator(controller)
    N, T = controller.N, closed_loop.T
    M = controller.M if M is None else M
    out = [closed_loop.states[T]] if T else []
    ok = True
    if M >= 2 and N >= 2:
        tail = ev.tail(N - 1)
        for k in range(T):
            sol = tail.solve(closed_loop.states[k + 1])
            if not sol.ok:
                ok = False
                continue
            out.extend(sol.states[1:M])
    Z = np.array(out, dtype=float).reshape(len(out), controller.problem.n_x)
    return Z, ok


# ------------------------------------------------------------------------------------------
# the proof set
# ------------------------------------------------------------------------------------------


def _proof_candidate(data: ProofSetData, Mp: int, N: int) -> _Candidate:
    rows = [data.loop_7b] + [data.pred_7b[:, j] for j in range(Mp - 1)] + [data.pred_7a[:, Mp - 1]]
    hows = [data.how_loop] + [data.how_7b[:, j] for j in range(Mp - 1)] + [data.how_7a[:, Mp - 1]]
    Nt = N - Mp
    labels = (
        (f"7b n={N} at x(k)",)
        + tuple(f"7b n={N - 1 - j} at z_{j}" for j in range(Mp - 1))
        + (f"7a Ñ'={Nt} at z_{Mp - 1}",)
    )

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
            "n": Nt,
            "state": f"z_{Mp - 1} of the {N - 1}-step prediction from x({k + 1})",
            "k": k,
        }

    if data.T == 0:
        return _Candidate(
            Mp, np.full((Mp + 1, 0), np.nan), np.full((Mp + 1, 0), ""), labels, describe
        )
    return _Candidate(Mp, np.vstack(rows), np.vstack(hows), labels, describe)


# ------------------------------------------------------------------------------------------
# the public functions
# ------------------------------------------------------------------------------------------


def analyze(
    controller: ConstraintHorizonMPC,
    closed_loop: ClosedLoopResult,
    denominator_tol: float = DENOMINATOR_TOL,
    samples: str = "proof",
    *,
    M_eff: int | None = None,
    a_posteriori: bool = True,
    bracket: bool = True,
) -> Certificate:
    """Every certificate of one closed loop: Theorem 1, a posteriori, and the optimum bracket.

    **Theorem 1.**  Beta is taken over ``samples`` (see :data:`SAMPLE_SETS`):

    ``"proof"`` (default)
        Exactly the inequalities the proof uses along this loop: (7b) with ``n = N`` at every
        ``x(k)``, and along the optimal ``(N-1)``-step prediction ``z`` from every ``x(k+1)``,
        (7b) with ``n = N-1-j`` at ``z_j`` (``j < M'-1``) and (7a) at ``z_{M'-1}``
        (:mod:`chmpc.certificates.proof_set`).  A certificate for this closed loop, and the
        sharpest one the proof allows; about ``M'`` solves per step.
    ``"predicted"``
        Every condition at the closed-loop states and at the predicted states: a superset of
        the proof set, so also a certificate, but more conservative and about ``M'^2`` solves
        per step.
    ``"trajectory"``
        Every condition at the closed-loop states only, as the paper does: an *estimate*,
        which can be wrong (the tests hold a loop where it gives ``alpha > 0`` with
        ``alpha J > V_N(x(0))``).

    The theorem is applied with every admissible constraint horizon ``M'``
    (:func:`chmpc.certificates.horizons.admissible_horizons`: per-group horizons and ``M = N``
    are handled there), and the one with the largest ``alpha`` is reported (``M_eff``, and all
    in ``candidates``).  Entries whose denominator is below ``denominator_tol * V_N(x(0))`` are
    evaluated in closed form where that is exact (linear problems, no constraint active), and
    are otherwise *uncovered*: a candidate that needs an uncovered entry does not apply.

    **A posteriori** (``a_posteriori=True``): ``alpha_post = min_k (V_N(x(k)) - V_N(x(k+1))) /
    l(x(k), u(k))``; ``alpha_post J <= V_N(x(0))`` with no assumption (one extra solve).

    **Bracket** (``bracket=True``): ``V_N^full(x0) <= V_inf(x0)`` and the certified bound
    ``J / V_N^full(x0)`` on the loop's suboptimality (one extra solve).

    **Features** (:mod:`chmpc.certificates.scope`): with soft groups or a reference trajectory
    no certificate is claimed, with input rates or a feedthrough output polytope not
    Theorem 1 (and not the bracket for the latter); each one not claimed says why in its
    reason (``bound_reason`` for Theorem 1).

    **Only the nominal closed loop.**  All three are statements about the loop of the
    controller's own model.  A loop simulated with another ``plant``, a ``disturbance`` or
    ``measurement_noise`` (``closed_loop.is_nominal`` is False) gets a certificate that
    applies to nothing: ``theorem_applies`` False, no ``alpha`` or ``bound``,
    ``hypotheses["nominal closed loop"]`` False, and ``bound_reason`` (and the reasons of the
    a-posteriori and bracket parts) saying why; no solve is spent on it.

    Parameters
    ----------
    controller : ConstraintHorizonMPC or NonlinearMPC
        The controller that produced ``closed_loop`` (anything with ``tail_controller(n)``).
    closed_loop : ClosedLoopResult
    denominator_tol : float
        Relative denominator tolerance (times ``V_N(x(0))``), see :data:`DENOMINATOR_TOL`.
    samples : {"proof", "predicted", "trajectory"}
    M_eff : int, optional
        Apply Theorem 1 with this constraint horizon ``M'`` only (it must be admissible);
        default: the admissible one with the largest ``alpha``.
    a_posteriori, bracket : bool
        Whether to compute these two as well.

    Returns
    -------
    Certificate
    """
    _check_loop(controller, closed_loop)
    if samples not in ("proof", "predicted", "trajectory"):
        raise ConfigurationError(
            f"samples: expected 'proof', 'predicted' or 'trajectory', got {samples!r}"
        )
    tol = as_scalar("denominator_tol", denominator_tol)
    if tol < 0:
        raise ConfigurationError(f"denominator_tol: must be >= 0, got {tol}")
    ev = ValueFunctionEvaluator(controller)
    prob, N, T = ev.problem, controller.N, closed_loop.T
    scope = certificate_scope(prob)
    # no M' where a feature is outside the theorem's hypotheses; with input rates the proof set
    # is evaluated on (x, u(-1)), the other sample sets are not
    adm = theorem1_horizons(prob, augmented=samples == "proof")
    if (why := not_nominal_reason(closed_loop)) is not None:  # first: nothing applies then
        return _not_nominal(ev, adm, closed_loop, samples, why, a_posteriori, bracket)
    if M_eff is not None:
        M_eff = as_int("M_eff", M_eff, 1)
        if M_eff not in adm.values:
            raise ConfigurationError(
                f"M_eff: {M_eff} is not an admissible constraint horizon for Theorem 1"
                f" (admissible: {list(adm.values) or 'none'}; {adm.reason})"
            )
    solves = _check_own_loop(ev, closed_loop)
    V0, J = closed_loop.open_loop_value, closed_loop.J
    tol_abs = tol * max(abs(V0) if V0 is not None else 0.0, 1e-300)
    ratios = RatioEvaluator(ev, tol_abs)
    cands: list[_Candidate] = []
    extra: dict[str, Any] = {}
    V_N_final = None
    if adm.applicable and T:
        if samples == "proof":
            data = evaluate_proof_set(ev, closed_loop, adm.M_max, ratios)
            solves += data.solves
            V_N_final = data.V_N_final
            cands = [_proof_candidate(data, Mp, N) for Mp in adm.values]
            extra["beta_argmax_set"] = "proof"
        else:
            ns = tuple(range(N - adm.M_max, N + 1))
            X = closed_loop.states[:T]
            traj = ValueTable.build(ev, X, ns, closed_loop.values, closed_loop.inputs)
            solves += traj.solves
            names = [f"x({k})" for k in range(T)]
            tcands = [_table_candidate(traj, ratios, Mp, N, names=names) for Mp in adm.values]
            extra["beta_trajectory"] = max(tcands, key=lambda c: (c.score, c.M)).beta
            if samples == "trajectory":
                cands = tcands
                extra["beta_argmax_set"] = "trajectory"
            else:
                Z, ok = predicted_states(controller, closed_loop, ev, adm.M_max)
                solves += T if adm.M_max >= 2 else 0
                # the predicted states tagged with j (x(T) is z_0 of the last step)
                per = max(adm.M_max - 1, 0)
                tags = (
                    [0] + [j for _ in range(T) for j in range(1, per + 1)] if ok else [0] * len(Z)
                )
                ztab = ValueTable.build(ev, Z, ns)
                solves += ztab.solves
                btab = traj.stacked(ztab)
                bnames = names + [
                    f"x({T})" if i == 0 else f"predicted state z_{tags[i]} (#{i})"
                    for i in range(len(Z))
                ]
                for Mp in adm.values:
                    sel = np.array(
                        list(range(T)) + [T + i for i in range(len(Z)) if tags[i] <= Mp - 1],
                        dtype=int,
                    )
                    cands.append(_table_candidate(btab, ratios, Mp, N, sel, bnames))
                    if not ok:
                        cands[-1].failed += 1
                extra["beta_argmax_set"] = "predicted"
                extra["predicted_states"] = Z
    if T and (a_posteriori or samples != "proof") and not scope.a_posteriori:
        if V_N_final is None:
            # with input rates V_N(x(T)) is the value at (x(T), u(-1) = u(T-1))
            kw = {"u_prev": closed_loop.inputs[T - 1]} if getattr(prob, "has_rates", False) else {}
            sol = ev.tail(N).solve(closed_loop.states[T], **kw)
            solves += 1
            V_N_final = float(sol.value) if sol.ok else math.inf
    if a_posteriori and T:
        if scope.a_posteriori:
            extra["a_posteriori"] = _refused_a_posteriori(closed_loop, scope.a_posteriori)
        else:
            extra["a_posteriori"] = a_posteriori_bound(closed_loop, V_N_final)
    if bracket and T:
        if scope.bracket:
            extra["bracket"] = _refused_bracket(prob, closed_loop, scope.bracket)
        else:
            extra["bracket"] = optimality_bracket(ev, closed_loop)
            solves += extra["bracket"].solves
    cert = _assemble(ev, adm, cands, samples, tol_abs, solves, J, V0, M_eff, **extra)
    if samples == "predicted" and cert.beta_matrix.shape[1] > T:
        excl = [e for e in cert.excluded if e["sample"] < T]
        pexcl = [{**e, "sample": e["sample"] - T} for e in cert.excluded if e["sample"] >= T]
        mat = cert.beta_matrix
        arg, where = cert.beta_argmax, "trajectory"
        if arg is not None and arg[1] >= T:
            arg, where = (arg[0], arg[1] - T), "predicted"
        cert = replace(
            cert,
            beta_argmax=arg,
            beta_argmax_set=where,
            beta_matrix=mat[:, :T],
            predicted_beta_matrix=mat[:, T:],
            excluded=excl,
            predicted_excluded=pexcl,
            predicted_states=extra["predicted_states"][
                [i for i in range(len(extra["predicted_states"])) if tags[i] <= cert.M_eff - 1]
            ],
        )
    return cert


def _refused_a_posteriori(closed_loop, reason: str) -> APosterioriBound:
    """The a-posteriori entry of a problem it is not claimed for (``reason`` says why)."""
    T = closed_loop.T
    return APosterioriBound(
        None, None, np.full(T, np.nan), None, False, reason, closed_loop.J,
        closed_loop.open_loop_value, None,
    )  # fmt: skip


def _refused_bracket(prob, closed_loop, reason: str) -> OptimalityBracket:
    """The bracket entry of a problem it is not claimed for (``reason`` says why)."""
    groups = tuple(g.name for g in prob.constraints.state_groups)
    J = closed_loop.J if closed_loop.T else None
    return OptimalityBracket(None, J, None, False, reason, prob.N, groups, solves=0)


def _not_nominal(ev, adm, closed_loop, samples, why, post: bool, brk: bool) -> Certificate:
    """The certificate of a loop that is not nominal: nothing applies, ``why`` says so."""
    extra: dict[str, Any] = {}
    if post and closed_loop.T:
        extra["a_posteriori"] = a_posteriori_bound(closed_loop, math.nan)
    if brk and closed_loop.T:
        extra["bracket"] = optimality_bracket(ev, closed_loop)
    cert = _assemble(
        ev, adm, [], samples, 0.0, 0, closed_loop.J, closed_loop.open_loop_value, **extra
    )
    hyp = {**cert.hypotheses, "nominal closed loop": False}
    sharp = replace(cert.per_inequality, applies=False, reason=why)
    return replace(
        cert, hypotheses=hyp, theorem_applies=False, bound_reason=why, per_inequality=sharp
    )


def analyze_states(
    controller: ConstraintHorizonMPC | MPCProblem, states, denominator_tol: float = DENOMINATOR_TOL
) -> Certificate:
    """Theorem 1 with beta taken over an array of states: an *estimate* for a set.

    Assumption 1 must hold at every state of the set; a finite sample can miss the worst
    state, so the result is an estimate of the set's beta, not a guarantee.  There is no
    ``J``/``bound`` (the bound from a start ``x`` is ``V_N(x) / alpha``).  The theorem is applied
    with the largest admissible ``M'`` (see :func:`analyze`) only.

    Parameters
    ----------
    controller : ConstraintHorizonMPC or MPCProblem
    states : array_like (K, n_x)
    denominator_tol : float
        Relative denominator tolerance, times the largest ``V_N`` over the states.

    Returns
    -------
    Certificate
    """
    ev = ValueFunctionEvaluator(controller)
    prob = ev.problem
    X = np.asarray(states, dtype=float)
    if X.ndim != 2 or X.shape[1] != prob.n_x:
        raise ConfigurationError(
            f"states: expected an array of shape (K, {prob.n_x}), got {X.shape}"
        )
    if not np.isfinite(X).all():
        raise ConfigurationError("states: contains NaN or inf")
    tol = as_scalar("denominator_tol", denominator_tol)
    adm = theorem1_horizons(prob)
    N = prob.N
    if not adm.applicable:
        return _assemble(ev, adm, [], "states", 0.0, 0, None, None)
    top = ev.tail(N)
    sols = [top.solve(x) for x in X]
    VN = np.array([s.value if s.ok else np.nan for s in sols])
    U0 = np.array([s.u if s.ok else np.full(prob.n_u, np.nan) for s in sols]).reshape(
        len(X), prob.n_u
    )
    scale = np.nanmax(np.abs(VN)) if np.isfinite(VN).any() else 1.0
    tol_abs = tol * scale
    ns = tuple(range(N - adm.M_max, N + 1))
    table = ValueTable.build(ev, X, ns, VN, U0)
    ratios = RatioEvaluator(ev, tol_abs)
    cands = [_table_candidate(table, ratios, Mp, N) for Mp in adm.values]
    sharp = per_inequality_of(cands, form="per row", is_certificate=False, J=None, V0=None)
    # every entry per state: (7a) per Ñ', (7b) per n (the same in every candidate)
    entries = {
        "7a": {N - c.M: c.matrix[0] for c in cands},
        "7b": {N - adm.M_max + r: cands[-1].matrix[r] for r in range(1, adm.M_max + 1)},
    }
    return _assemble(
        ev, adm, cands[-1:], "states", tol_abs, table.solves + len(X), None, None,
        per_inequality=sharp, extras={"entries": entries},
    )  # fmt: skip
