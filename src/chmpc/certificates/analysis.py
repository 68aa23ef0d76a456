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
from dataclasses import replace
from typing import Any

import numpy as np

from chmpc._validation import as_int, as_scalar
from chmpc.certificates.a_posteriori import APosterioriBound, a_posteriori_bound
from chmpc.certificates.assemble import assemble_certificate
from chmpc.certificates.beta import DENOMINATOR_TOL, RatioEvaluator, ValueTable
from chmpc.certificates.bracket import OptimalityBracket, optimality_bracket
from chmpc.certificates.candidates import Candidate, proof_candidates, table_candidates
from chmpc.certificates.certificate import Certificate
from chmpc.certificates.loop_checks import OWN_LOOP_RTOL, check_loop, check_own_loop
from chmpc.certificates.nominal import not_nominal_reason
from chmpc.certificates.per_inequality import assemble as per_inequality_of
from chmpc.certificates.per_inequality import proof_step_alpha_matrix
from chmpc.certificates.proof_set import evaluate_proof_set
from chmpc.certificates.sample_sets import evaluate_sample_set, predicted_states
from chmpc.certificates.scope import certificate_scope, theorem1_horizons
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.problem import MPCProblem
from chmpc.simulation.result import ClosedLoopResult

__all__ = [
    "Certificate",
    "OWN_LOOP_RTOL",
    "SAMPLE_SETS",
    "predicted_states",
    "analyze",
    "analyze_states",
]

SAMPLE_SETS = {
    "proof": "certificate: exactly the states and inequalities the proof of Theorem 1 uses",
    "predicted": "certificate: every condition at the closed-loop and the predicted states",
    "trajectory": "estimate: every condition at the closed-loop states only (the paper's)",
    "states": "estimate: every condition at given states (a finite sample of a set)",
}
"""The sample sets beta can be taken over, and whether the result is a certificate."""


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
    ev, adm, tol, M_eff = _checked_call(controller, closed_loop, denominator_tol, samples, M_eff)
    prob, T = ev.problem, closed_loop.T
    if (why := not_nominal_reason(closed_loop)) is not None:  # first: nothing applies then
        return _not_nominal(ev, adm, closed_loop, samples, why, a_posteriori, bracket)
    solves = check_own_loop(ev, closed_loop)
    V0, J = closed_loop.open_loop_value, closed_loop.J
    tol_abs = tol * max(abs(V0) if V0 is not None else 0.0, 1e-300)
    ratios = RatioEvaluator(ev, tol_abs)
    cands: list[Candidate] = []
    extra: dict[str, Any] = {}
    V_N_final, tags, step_alphas, step_minima = None, [], None, None
    if adm.applicable and T:
        if samples == "proof":
            data = evaluate_proof_set(ev, closed_loop, adm.M_max, ratios)
            solves += data.solves
            V_N_final = data.V_N_final
            cands = proof_candidates(data, adm.values, controller.N)
            steps = proof_step_alpha_matrix(data.loop_7b, data.pred_7b, data.pred_7a, adm.values)
            step_alphas = dict(zip(adm.values, steps, strict=True))
            step_minima = dict(zip(adm.values, steps.min(axis=1).tolist(), strict=True))
            extra["beta_argmax_set"] = "proof"
        else:
            res = evaluate_sample_set(controller, closed_loop, ev, ratios, adm.values, samples)
            cands, tags = res.cands, res.tags
            solves += res.solves
            extra.update(res.extra)
    scope = ev.kept_value("certificate scope", lambda: certificate_scope(prob))
    if T and (a_posteriori or samples != "proof") and not scope.a_posteriori:
        if V_N_final is None:
            V_N_final = _final_value(ev, closed_loop)
            solves += 1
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
    cert = assemble_certificate(
        ev, adm, cands, samples, tol_abs, solves, J, V0, M_eff, step_alphas, step_minima, **extra
    )
    if samples == "predicted" and cert.beta_matrix.shape[1] > T:
        cert = _split_predicted(cert, T, extra["predicted_states"], tags)
    return cert


def _checked_call(controller, closed_loop, denominator_tol, samples, M_eff):
    """``analyze``'s arguments checked: ``(evaluator, admissible M', tolerance, M_eff)``."""
    check_loop(controller, closed_loop)
    if samples not in ("proof", "predicted", "trajectory"):
        raise ConfigurationError(
            f"samples: expected 'proof', 'predicted' or 'trajectory', got {samples!r}"
        )
    tol = as_scalar("denominator_tol", denominator_tol)
    if tol < 0:
        raise ConfigurationError(f"denominator_tol: must be >= 0, got {tol}")
    ev = ValueFunctionEvaluator(controller)
    # no M' where a feature is outside the theorem's hypotheses; with input rates the proof set
    # is evaluated on (x, u(-1)), the other sample sets are not
    aug = samples == "proof"
    adm = ev.kept_value(("theorem1 horizons", aug), lambda: theorem1_horizons(ev.problem, aug))
    if M_eff is not None and not_nominal_reason(closed_loop) is None:
        M_eff = as_int("M_eff", M_eff, 1)
        if M_eff not in adm.values:
            raise ConfigurationError(
                f"M_eff: {M_eff} is not an admissible constraint horizon for Theorem 1"
                f" (admissible: {list(adm.values) or 'none'}; {adm.reason})"
            )
    return ev, adm, tol, M_eff


def _final_value(ev: ValueFunctionEvaluator, closed_loop) -> float:
    """``V_N(x(T))``; with input rates at ``(x(T), u(-1) = u(T-1))`` (``inf`` if it fails)."""
    T = closed_loop.T
    kw = {"u_prev": closed_loop.inputs[T - 1]} if getattr(ev.problem, "has_rates", False) else {}
    sol = ev.tail(ev.problem.N).solve(closed_loop.states[T], **kw)
    return float(sol.value) if sol.ok else math.inf


def _split_predicted(cert: Certificate, T: int, Z: np.ndarray, tags: list[int]) -> Certificate:
    """The ``"predicted"`` certificate with its matrix split: loop states, predicted states."""
    excl = [e for e in cert.excluded if e["sample"] < T]
    pexcl = [{**e, "sample": e["sample"] - T} for e in cert.excluded if e["sample"] >= T]
    mat = cert.beta_matrix
    arg, where = cert.beta_argmax, "trajectory"
    if arg is not None and arg[1] >= T:
        arg, where = (arg[0], arg[1] - T), "predicted"
    return replace(
        cert,
        beta_argmax=arg,
        beta_argmax_set=where,
        beta_matrix=mat[:, :T],
        predicted_beta_matrix=mat[:, T:],
        excluded=excl,
        predicted_excluded=pexcl,
        predicted_states=Z[[i for i in range(len(Z)) if tags[i] <= cert.M_eff - 1]],
    )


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
    cert = assemble_certificate(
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
    adm = ev.kept_value(("theorem1 horizons", False), lambda: theorem1_horizons(prob))
    N = prob.N
    if not adm.applicable:
        return assemble_certificate(ev, adm, [], "states", 0.0, 0, None, None)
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
    cands = table_candidates(table, ratios, adm.values, N)
    sharp = per_inequality_of(cands, form="per row", is_certificate=False, J=None, V0=None)
    # every entry per state: (7a) per Ñ', (7b) per n (the same in every candidate)
    entries = {
        "7a": {N - c.M: c.matrix[0] for c in cands},
        "7b": {N - adm.M_max + r: cands[-1].matrix[r] for r in range(1, adm.M_max + 1)},
    }
    return assemble_certificate(
        ev, adm, cands[-1:], "states", tol_abs, table.solves + len(X), None, None,
        per_inequality=sharp, extras={"entries": entries},
    )  # fmt: skip
