"""Theorem 1's certificate along a closed loop or over states (paper, Section III).

* :func:`analyze` -- the certificate along a closed loop: the beta matrix, ``beta``, ``alpha``,
  the bound ``J <= V_N(x(0)) / alpha`` and the stability constraint horizon.
* :func:`analyze_states` -- the same over an array of states (an estimate for a set).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import as_scalar, finite_or_none
from chmpc.certificates.beta import DENOMINATOR_TOL, _beta_matrix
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

__all__ = ["Certificate", "predicted_states", "analyze", "analyze_states"]


@dataclass(frozen=True)
class Certificate:
    """Theorem 1's certificate for one controller (along a closed loop or over states).

    Attributes
    ----------
    N, M : int
    N_tilde : int
        ``N - M``.
    beta_matrix : ndarray (M+1, T)
        Row 0: ``V_{Ñ+1}/V_Ñ - 1`` (condition 7a); row r = 1..M: ``V_{Ñ+r}/l(x, mu_{Ñ+r}) - 1``
        (condition 7b); column k: state k.  Excluded samples are NaN.
    row_labels : tuple of str
    excluded : list of dict
        ``{"row", "sample", "reason"}`` for every NaN entry.
    beta : float or None
        The largest entry (``None`` when no entry is usable).
    beta_argmax : (int, int) or None
        ``(row, sample)`` where beta is attained.
    beta_rows_max : list of float or None
        Largest entry of each row.
    alpha : float or None
        ``1 - beta**(M+1) / (beta+1)**(M-1)``.
    bound : float or None
        ``V_N(x(0)) / alpha`` when the theorem applies and ``alpha > 0``.
    bound_reason : str
        Why ``bound`` is None (empty when it is given).
    r : float or None
        ``(log(beta+1) + log beta) / (log(beta+1) - log beta)``.
    stability_constraint_horizon : int or None
        ``floor(r) + 1``: the smallest ``M`` with ``alpha > 0`` for this beta.
    hypotheses : dict
        ``N >= 2``, ``1 <= M <= N-1``, ``alpha > 0`` and whether all values were computed.
    theorem_applies : bool
    J : float or None
        Closed-loop cost (for a closed loop).
    V_N0 : float or None
        ``V_N(x(0))``.
    alpha_J_le_VN : bool or None
        Whether ``alpha J <= V_N(x(0))`` holds numerically (slack ``1e-9 (1 + V_N(x(0)))``).
    denominator_tol : float
        Absolute tolerance that was used for exclusions.
    solves : int
        Number of QP solves spent.
    samples : str
        ``"predicted"``: beta over the closed-loop states and the states that the proof of
        Theorem 1 visits (see :func:`analyze`); ``"trajectory"``: over the closed-loop states
        only (the paper's estimate); ``"states"``: over given states (:func:`analyze_states`).
    beta_trajectory : float or None
        The largest entry over the closed-loop states alone (the paper's beta).
    beta_argmax_set : str
        ``"trajectory"`` or ``"predicted"``: which matrix ``beta_argmax`` indexes.
    predicted_beta_matrix : ndarray (M+1, K) or None
        The beta matrix over the predicted states.
    predicted_states : ndarray (K, n) or None
    predicted_excluded : list of dict
        Exclusions in ``predicted_beta_matrix``.
    """

    N: int
    M: int
    N_tilde: int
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
    samples: str = "trajectory"
    beta_trajectory: float | None = None
    beta_argmax_set: str = "trajectory"
    predicted_beta_matrix: np.ndarray | None = None
    predicted_states: np.ndarray | None = None
    predicted_excluded: list[dict[str, Any]] = field(default_factory=list)
    extras: dict = field(default_factory=dict)

    def to_dict(self, include_matrix: bool = True) -> dict[str, Any]:
        """A JSON-ready dict (NaN entries of the matrix become ``null``)."""
        out = {
            "N": self.N,
            "M": self.M,
            "N_tilde": self.N_tilde,
            "beta": self.beta,
            "beta_argmax": None if self.beta_argmax is None else list(self.beta_argmax),
            "beta_rows_max": self.beta_rows_max,
            "alpha": finite_or_none(self.alpha),
            "bound": self.bound,
            "bound_reason": self.bound_reason,
            "r": finite_or_none(self.r),
            "stability_constraint_horizon": self.stability_constraint_horizon,
            "hypotheses": self.hypotheses,
            "theorem_applies": self.theorem_applies,
            "alpha_J_le_VN": self.alpha_J_le_VN,
            "excluded_samples": self.excluded,
            "denominator_tol": self.denominator_tol,
            "row_labels": list(self.row_labels),
            "samples": self.samples,
            "beta_trajectory": self.beta_trajectory,
            "beta_argmax_set": self.beta_argmax_set,
            "predicted_samples": 0
            if self.predicted_states is None
            else int(self.predicted_states.shape[0]),
            "predicted_excluded_samples": len(self.predicted_excluded),
        }
        if include_matrix:
            out["beta_matrix"] = [
                [None if not np.isfinite(v) else float(v) for v in row] for row in self.beta_matrix
            ]
        return out


def _certificate(
    prob: MPCProblem,
    B: np.ndarray,
    excluded: list[dict],
    solves: int,
    tol_abs: float,
    J: float | None,
    V0: float | None,
    all_solved: bool,
    samples: str = "trajectory",
    B_pred: np.ndarray | None = None,
    excl_pred: list[dict] | None = None,
    Z: np.ndarray | None = None,
) -> Certificate:
    N, M = prob.N, prob.M
    Nt = N - M
    labels = (f"V_{Nt + 1}/V_{Nt} - 1",) + tuple(
        f"V_{Nt + r}/l(x,mu_{Nt + r}) - 1" for r in range(1, M + 1)
    )

    def top(mat):
        if mat is None or not np.isfinite(mat).any():
            return None, None
        idx = np.unravel_index(int(np.argmax(np.where(np.isfinite(mat), mat, -np.inf))), mat.shape)
        return float(mat[idx]), (int(idx[0]), int(idx[1]))

    both = B if B_pred is None else np.hstack([B, B_pred])
    rows_max = [float(np.nanmax(row)) if np.isfinite(row).any() else None for row in both]
    beta_traj, arg_traj = top(B)
    beta_pred, arg_pred = top(B_pred)
    beta, argmax, where = beta_traj, arg_traj, "trajectory"
    if beta_pred is not None and (beta is None or beta_pred > beta):
        beta, argmax, where = beta_pred, arg_pred, "predicted"
    alpha = bound = r = hor = None
    hyp = {"N >= 2": N >= 2, "1 <= M <= N-1": 1 <= M <= N - 1, "values computed": all_solved}
    if beta is not None and M >= 1:
        alpha = alpha_from_beta(beta, M)
        hor, r = stability_constraint_horizon(beta)
    hyp["beta found"] = beta is not None
    hyp["alpha > 0"] = alpha is not None and alpha > 0
    theorem = all(hyp.values())
    reason = ""
    if not hyp["N >= 2"] or not hyp["1 <= M <= N-1"]:
        reason = f"Theorem 1 needs N >= 2 and 1 <= M <= N-1 (N = {N}, M = {M})"
    elif not hyp["values computed"]:
        reason = "some value-function solves failed"
    elif beta is None:
        reason = "no usable beta-matrix entry (all samples excluded)"
    elif not hyp["alpha > 0"]:
        reason = f"alpha = {alpha:.4g} <= 0: beta = {beta:.4g} is not below beta*(M={M}) = {beta_threshold(M):.4g}"
    if theorem and V0 is not None:
        bound = V0 / alpha
    elif theorem:
        reason = "no V_N(x(0)) (certificate over states only)"
    check = None
    if theorem and J is not None and V0 is not None:
        check = bool(alpha * J <= V0 + 1e-9 * (1.0 + abs(V0)))
    return Certificate(
        N,
        M,
        Nt,
        B,
        labels,
        excluded,
        beta,
        argmax,
        rows_max,
        alpha,
        bound,
        reason,
        r,
        hor,
        hyp,
        theorem,
        J,
        V0,
        check,
        tol_abs,
        solves,
        samples,
        beta_traj,
        where,
        B_pred,
        Z,
        list(excl_pred or []),
    )


def predicted_states(
    controller: ConstraintHorizonMPC,
    closed_loop: ClosedLoopResult,
    evaluator: ValueFunctionEvaluator | None = None,
) -> tuple[np.ndarray, bool]:
    """The states at which the proof of Theorem 1 needs Assumption 1 besides the loop's own.

    The proof applies Lemma 2 at every successor ``x(k+1)``; its induction runs down the
    optimal ``(N-1)``-step prediction from ``x(k+1)``: ``z_0 = x(k+1), z_1, .., z_{M-1}``
    (by the principle of optimality, ``z_{j+1} = f(z_j, mu_{N-1-j}(z_j))``).  This returns
    ``z_1 .. z_{M-1}`` for every ``k`` and ``x(T)`` (``z_0`` of the last step), and whether every
    prediction was solved.
    """
    ev = evaluator or ValueFunctionEvaluator(controller)
    N, M, T = controller.N, controller.M, closed_loop.T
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


def analyze(
    controller: ConstraintHorizonMPC,
    closed_loop: ClosedLoopResult,
    denominator_tol: float = DENOMINATOR_TOL,
    samples: str = "predicted",
) -> Certificate:
    """Certificate of Theorem 1 for a closed loop.

    For each closed-loop state ``x(k)``, ``k = 0 .. T-1``, the value functions
    ``V_Ñ .. V_N`` are evaluated (``M + 1`` tail problems, each built once; ``V_N`` and
    ``mu_N`` are reused from the closed loop) and the beta matrix is filled.

    Taking beta over the closed-loop states alone, as the paper does, gives an *estimate*:
    the proof of Theorem 1 also uses Assumption 1 at the states of the optimal
    ``(N-1)``-step predictions from each ``x(k+1)`` (see :func:`predicted_states`), and chmpc's
    tests contain a closed loop where the trajectory-only beta gives ``alpha > 0`` although
    ``alpha J > V_N(x(0))``.  With ``samples="predicted"`` (default) those states are added,
    and the bound is a certificate for this closed loop.

    Parameters
    ----------
    controller : ConstraintHorizonMPC
        The controller that produced ``closed_loop``.
    closed_loop : ClosedLoopResult
    denominator_tol : float
        Relative exclusion tolerance (times ``V_N(x(0))``), see :data:`DENOMINATOR_TOL`.
    samples : {"predicted", "trajectory"}
        ``"predicted"``: the closed-loop states and the predicted states the proof visits
        (about ``M`` times more solves); ``"trajectory"``: the closed-loop states only (the
        paper's estimate).

    Returns
    -------
    Certificate
    """
    if not hasattr(controller, "tail_controller"):
        raise ConfigurationError(
            f"controller: expected an MPC controller with tail_controller(n) (e.g."
            f" ConstraintHorizonMPC), got {type(controller).__name__}"
        )
    if not isinstance(closed_loop, ClosedLoopResult):
        raise ConfigurationError(
            f"closed_loop: expected ClosedLoopResult, got {type(closed_loop).__name__}"
        )
    if samples not in ("predicted", "trajectory"):
        raise ConfigurationError(f"samples: expected 'predicted' or 'trajectory', got {samples!r}")
    if closed_loop.N is not None and (closed_loop.N, closed_loop.M) != (controller.N, controller.M):
        raise ConfigurationError(
            f"closed_loop: was run with N={closed_loop.N}, M={closed_loop.M}, the controller has N={controller.N}, M={controller.M}"
        )
    tol = as_scalar("denominator_tol", denominator_tol)
    ev = ValueFunctionEvaluator(controller)
    states = closed_loop.states[: closed_loop.T]
    V0 = closed_loop.open_loop_value
    tol_abs = tol * max(abs(V0) if V0 is not None else 0.0, 1e-300)
    if controller.M < 1:
        B = np.zeros((1, states.shape[0])) * np.nan
        excl = [
            {"row": 0, "sample": k, "reason": "M = 0: no constraint horizon"}
            for k in range(states.shape[0])
        ]
        return _certificate(
            controller.problem, B[:1], excl, 0, tol_abs, closed_loop.J, V0, True, samples
        )
    B, excl, solves = _beta_matrix(ev, states, closed_loop.values, closed_loop.inputs, tol_abs)
    all_solved = not any(e["reason"].startswith("a value-function") for e in excl)
    if samples == "trajectory":
        return _certificate(
            controller.problem, B, excl, solves, tol_abs, closed_loop.J, V0, all_solved
        )
    Z, ok = predicted_states(controller, closed_loop, ev)
    solves += closed_loop.T if controller.M >= 2 else 0
    Bp, exp, sp = _beta_matrix(ev, Z, None, None, tol_abs)
    all_solved = (
        all_solved and ok and not any(e["reason"].startswith("a value-function") for e in exp)
    )
    return _certificate(
        controller.problem,
        B,
        excl,
        solves + sp,
        tol_abs,
        closed_loop.J,
        V0,
        all_solved,
        "predicted",
        Bp,
        exp,
        Z,
    )


def analyze_states(
    controller: ConstraintHorizonMPC | MPCProblem, states, denominator_tol: float = DENOMINATOR_TOL
) -> Certificate:
    """Certificate of Theorem 1 with beta taken over an array of states.

    A beta over samples of a set certifies every start in that set (as far as the samples
    cover it); the result has no ``J``/``bound`` (``V_N(x(0))`` depends on the start: the bound
    for a start ``x`` is ``V_N(x) / alpha``).

    Parameters
    ----------
    controller : ConstraintHorizonMPC or MPCProblem
    states : array_like (K, n_x)
    denominator_tol : float
        Relative exclusion tolerance, times the largest ``V_N`` over the states.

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
    if prob.M < 1:
        B = np.full((1, X.shape[0]), np.nan)
        excl = [
            {"row": 0, "sample": k, "reason": "M = 0: no constraint horizon"}
            for k in range(X.shape[0])
        ]
        return _certificate(prob, B, excl, 0, 0.0, None, None, True)
    top = ev.tail(prob.N)
    sols = [top.solve(x) for x in X]
    VN = np.array([s.value if s.ok else np.nan for s in sols])
    U0 = np.array([s.u if s.ok else np.full(prob.n_u, np.nan) for s in sols]).reshape(
        len(X), prob.n_u
    )
    scale = np.nanmax(np.abs(VN)) if np.isfinite(VN).any() else 1.0
    B, excl, solves = _beta_matrix(ev, X, VN, U0, tol * scale)
    all_solved = np.isfinite(VN).all() and not any(
        e["reason"].startswith("a value-function") for e in excl
    )
    return _certificate(
        prob, B, excl, solves + X.shape[0], tol * scale, None, None, bool(all_solved), "states"
    )
