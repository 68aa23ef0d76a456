"""Tests of the baselines (``chmpc.baselines``), the comparison (``chmpc.baselines.compare``) and
``chmpc compare``.

Ground truths, all computed here without chmpc code except for reading matrices off the
objects under test:

* the one-step programs (CBF-QP filter, CLF-CBF program, hard and relaxed) written from
  scratch in CVXPY and solved by Clarabel, with the CBF conditions, input box and state
  polytopes on ``x+ = A x + B u`` re-encoded from their definitions;
* ``V = x'Px`` and ``K = (R + B'PB)^{-1} B'PA`` from scipy's ``solve_discrete_are``;
* the sparse CVXPY MPC of ``helpers.RefMPC`` for MPC-DC and the full-horizon MPC-CBF;
* the paper's barrier functions ``helpers.paper_barriers`` for the safety margins.
"""

from __future__ import annotations

import csv
import json
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import pytest
from helpers import (
    CLARABEL_OPTS,
    PAPER_X0,
    RefMPC,
    paper_barriers,
    random_constrained_problem,
    random_system,
    run_cli,
)
from scipy.linalg import solve_discrete_are

import chmpc
from chmpc import (
    AffineCBF,
    ConfigurationError,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    Solution,
    SolveStatus,
    StatePolytope,
    simulate,
)
from chmpc.baselines import CLFCBFQP, CBFQPFilter, DistanceConstraintMPC, full_horizon_mpc_cbf
from chmpc.baselines.compare import Comparison, compare, gamma_sweep
from chmpc.control.protocol import Controller
from chmpc.reports.comparison import comparison_markdown
from chmpc.scenarios.loader import load_scenario

ROW_KEYS = {
    "name",
    "status",
    "closed_loop_cost",
    "min_barrier",
    "steps",
    "infeasible_steps",
    "relaxed_steps",
    "max_abs_input",
    "solve_time_median_s",
    "solve_time_p90_s",
}
SAFE_TOL = 1e-7


# ---------------------------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------------------------


def dare(A, B, Q, R):
    """``(P, K)`` of the infinite-horizon LQR from scipy (``u = -K x``, ``V = x'Px``)."""
    P = solve_discrete_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return P, K


@dataclass
class OneStep:
    """A one-step case written as raw arrays: ``x``, system, weights and the constraints.

    ``box`` is ``(lower, upper)`` or None, ``polys`` a list of ``(H, h)`` (on ``x+``),
    ``cbfs`` a list of ``(c, d, gamma)``.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    x: np.ndarray
    box: tuple | None = None
    polys: list = field(default_factory=list)
    cbfs: list = field(default_factory=list)

    @property
    def system(self):
        return LinearSystem(self.A, self.B)

    @property
    def cost(self):
        return QuadraticCost(self.Q, self.R)

    def constraints(self):
        box = None if self.box is None else InputBox(*self.box)
        polys = tuple(StatePolytope(H, h, name=f"p{i}") for i, (H, h) in enumerate(self.polys))
        bars = tuple(AffineCBF(c, d, g, name=f"h{i}") for i, (c, d, g) in enumerate(self.cbfs))
        return Constraints(inputs=box, state_polytopes=polys, barriers=bars)

    # -- constraint residuals (> 0 means violated), per kind ------------------------------
    def residuals(self, u):
        u = np.asarray(u, float)
        xp = self.A @ self.x + self.B @ u
        out = {"box": np.zeros(0), "poly": np.zeros(0), "cbf": np.zeros(0)}
        if self.box is not None:
            lo, hi = self.box
            out["box"] = np.concatenate([u - hi, lo - u])
            out["box"] = out["box"][np.isfinite(out["box"])]
        if self.polys:
            out["poly"] = np.concatenate([H @ xp - h for H, h in self.polys])
        if self.cbfs:
            out["cbf"] = np.array(
                [(1 - g) * (c @ self.x + d) - (c @ xp + d) for c, d, g in self.cbfs]
            )
        return out

    def active_kinds(self, u, tol=1e-6):
        return {k for k, r in self.residuals(u).items() if r.size and np.abs(r).min() <= tol}

    def max_violation(self, u):
        r = np.concatenate(list(self.residuals(u).values()))
        return float(r.max()) if r.size else -np.inf

    def _cvx_constraints(self, u):
        xp = self.A @ self.x + self.B @ u
        cons = []
        if self.box is not None:
            lo, hi = self.box
            for j in range(len(lo)):
                if np.isfinite(lo[j]):
                    cons.append(u[j] >= lo[j])
                if np.isfinite(hi[j]):
                    cons.append(u[j] <= hi[j])
        for H, h in self.polys:
            cons.append(H @ xp <= h)
        for c, d, g in self.cbfs:
            cons.append(c @ xp + d >= (1 - g) * (c @ self.x + d))
        return cons, xp


#: The second reference for a cone program that Clarabel solves only to "optimal_inaccurate"
#: (e.g. case mixed-4 with clarabel 0.11): SCS, a first-order (ADMM) method, independent of
#: Clarabel's interior point, driven to a tight tolerance (these programs have 1-3 variables).
SCS_OPTS = {"eps_abs": 1e-11, "eps_rel": 1e-11, "max_iters": 200_000}


def _cvx_solve(prob):
    """Solve a reference program: ``"optimal"`` or ``"infeasible"``, never an inaccurate answer.

    Clarabel first (then at a slightly looser target); a solution it reports only as
    inaccurate is re-solved by SCS, and the test fails unless one of them reports an optimum.
    """
    with warnings.catch_warnings():  # "may be inaccurate": handled just below
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
        if prob.status == cp.OPTIMAL_INACCURATE:  # the cone programs: a slightly looser target
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9)
        if prob.status == cp.OPTIMAL_INACCURATE:  # a second, independent reference
            prob.solve(solver=cp.SCS, **SCS_OPTS)
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return "infeasible"
    assert prob.status == cp.OPTIMAL, prob.status
    return "optimal"


def ref_filter(case: OneStep, u_nom):
    """``min (u-u_nom)'R(u-u_nom)`` s.t. the one-step constraints: ``(status, u)``."""
    u = cp.Variable(case.B.shape[1])
    cons, _ = case._cvx_constraints(u)
    R = 0.5 * (case.R + case.R.T)
    prob = cp.Problem(cp.Minimize(cp.quad_form(u - u_nom, R)), cons)
    st = _cvx_solve(prob)
    return st, (None if st != "optimal" else np.array(u.value))


def ref_clf(case: OneStep, lam, *, relaxed=False, slack_weight=1e3, with_clf=True):
    """The CLF-CBF program from scratch: ``(status, u, slack, clf_multiplier)``."""
    P, _ = dare(case.A, case.B, case.Q, case.R)
    u = cp.Variable(case.B.shape[1])
    cons, xp = case._cvx_constraints(u)
    R = 0.5 * (case.R + case.R.T)
    obj = cp.quad_form(u, R)
    tau = (1 - lam) * float(case.x @ P @ case.x)
    delta = None
    if with_clf:
        if relaxed:
            delta = cp.Variable(nonneg=True)
            clf = cp.quad_form(xp, P) <= tau + delta
            obj = obj + slack_weight * delta
        else:
            clf = cp.quad_form(xp, P) <= tau
        cons.append(clf)
    prob = cp.Problem(cp.Minimize(obj), cons)
    st = _cvx_solve(prob)
    if st != "optimal":
        return st, None, None, None
    mult = float(np.sum(clf.dual_value)) if with_clf else None
    return st, np.array(u.value), (0.0 if delta is None else float(delta.value)), mult


# ---------------------------------------------------------------------------------------------
# random one-step cases
# ---------------------------------------------------------------------------------------------


def _unit(v):
    return v / np.linalg.norm(v)


def random_one_step(seed, kind, anchor="lqr"):
    """A random one-step case whose ``kind`` constraints are violated at the anchor input.

    ``anchor``: ``"lqr"`` (``u = -Kx``, the filter's default nominal) or ``"zero"`` (``u = 0``,
    the unconstrained minimiser of the CLF-CBF objective).  ``kind``: ``"none"`` (every
    constraint holds at the anchor with a wide margin), ``"box"``, ``"cbf"``, ``"poly"`` (only
    that kind is violated at the anchor, the others are loose) or ``"mixed"`` (random
    tightness for all kinds, possibly infeasible).  R is a full (non-diagonal) matrix for m >= 2.
    """
    rng = np.random.default_rng(7919 * seed + 17)
    m = (2, 2, 3, 1)[seed % 4]
    n = max(m, int(rng.integers(2, 5)))
    sysm = random_system(seed, n=n, m=m)
    A, B = sysm.A, sysm.B
    L = rng.normal(size=(m, m))
    R = L @ L.T + 0.3 * np.eye(m)
    Lq = rng.normal(size=(n, n))
    Q = Lq @ Lq.T / n + 0.2 * np.eye(n)
    x = _unit(rng.normal(size=n)) * rng.uniform(0.5, 2.0)
    _, K = dare(A, B, Q, R)
    ua = -K @ x if anchor == "lqr" else np.zeros(m)
    scale = max(np.abs(-K @ x).max(), 0.2)
    loose = 100.0 * (1.0 + scale)

    def margin(tight, gain):  # slack of one row at the anchor
        gain = max(gain, 1e-3)
        if kind == "mixed":
            return rng.uniform(-0.8, 1.0) * gain * scale
        return -rng.uniform(0.3, 1.0) * gain * scale if tight else loose * (1 + gain)

    if kind == "box":
        half = np.maximum(rng.uniform(0.2, 0.7, m) * np.abs(-K @ x), 0.02)
        if anchor == "zero":  # the anchor u = 0 is inside every symmetric box: shift it
            off = rng.uniform(0.3, 1.0, m) * scale
            box = (off, off + 2 * scale)
        else:
            box = (-half, half)
    elif kind == "mixed":
        half = rng.uniform(0.3, 1.5, m) * np.abs(-K @ x) + 0.02
        box = (-half, half)
    else:
        half = np.abs(ua) + loose
        box = (-half, half)
    cbfs = []
    for j in range(int(rng.integers(1, 3))):
        c = _unit(rng.normal(size=n))
        g = float(rng.uniform(0.2, 0.9))
        cB = c @ B
        s = margin(kind == "cbf" and j == 0, np.linalg.norm(cB))
        # slack at ua:  cAx + cB ua + g d - (1-g) c x = s
        d = (s - cB @ ua + (1 - g) * (c @ x) - c @ A @ x) / g
        cbfs.append((c, float(d), g))
    H = np.stack([_unit(rng.normal(size=n)) for _ in range(2)])
    s = np.array(
        [margin(kind == "poly" and i == 0, np.linalg.norm(H[i] @ B)) for i in range(len(H))]
    )
    h = H @ (A @ x + B @ ua) + s
    return OneStep(A, B, Q, R, x, box, [(H, h)], cbfs)


FILTER_CASES = (
    [("none", s) for s in range(3)]
    + [(k, s) for k in ("box", "cbf", "poly") for s in range(4)]
    + [("mixed", s) for s in range(16)]
)


# ---------------------------------------------------------------------------------------------
# 1. CBF-QP filter
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "seed"), FILTER_CASES)
def test_cbf_filter_is_the_R_weighted_projection(kind, seed):
    case = random_one_step(seed, kind)
    P, K = dare(case.A, case.B, case.Q, case.R)
    filt = CBFQPFilter(case.system, case.cost, case.constraints())
    u_nom = -K @ case.x
    sol = filt.solve(case.x)
    assert isinstance(sol, Solution)
    np.testing.assert_allclose(sol.info["u_nom"], u_nom, rtol=1e-9, atol=1e-12)
    st, u_ref = ref_filter(case, u_nom)
    if kind != "mixed":
        assert st == "optimal"
    if st == "infeasible":
        assert sol.status is SolveStatus.INFEASIBLE
        assert sol.u is None and sol.inputs is None and sol.value is None
        return
    assert sol.ok, sol.raw_status
    if kind == "none":
        assert case.max_violation(u_nom) < 0
        np.testing.assert_allclose(sol.u, u_nom, rtol=0, atol=1e-12 * (1 + np.abs(u_nom).max()))
        assert sol.info["filter_active"] is False
        assert sol.value == pytest.approx(0.0, abs=1e-20)
        return
    if kind in ("box", "cbf", "poly"):
        # the construction works: the nominal violates that kind, the projection makes it active
        assert case.max_violation(u_nom) > 0
        assert kind in case.active_kinds(u_ref)
    scale = 1 + np.abs(u_ref).max()
    assert case.max_violation(sol.u) <= 1e-8 * scale
    np.testing.assert_allclose(sol.u, u_ref, rtol=0, atol=2e-6 * scale)
    d, dref = sol.u - u_nom, u_ref - u_nom
    J, Jref = d @ case.R @ d, dref @ case.R @ dref
    assert J <= Jref * (1 + 1e-6) + 1e-10  # never worse than the reference optimum
    assert sol.value == pytest.approx(J, rel=1e-9, abs=1e-14)
    assert sol.info["filter_active"] is bool(np.abs(d).max() > 1e-9)
    np.testing.assert_allclose(sol.states[1], case.A @ case.x + case.B @ sol.u, atol=1e-12)


def test_cbf_filter_random_cases_cover_every_active_kind_and_infeasibility():
    """The mixed cases are not vacuous: several kinds active together, and infeasible ones."""
    n_infeasible, multi = 0, 0
    for kind, seed in FILTER_CASES:
        if kind != "mixed":
            continue
        case = random_one_step(seed, kind)
        _, K = dare(case.A, case.B, case.Q, case.R)
        st, u = ref_filter(case, -K @ case.x)
        if st == "infeasible":
            n_infeasible += 1
        elif len(case.active_kinds(u)) >= 2:
            multi += 1
    assert n_infeasible >= 1
    assert multi >= 1


def test_cbf_filter_default_nominal_is_the_dare_lqr_gain(make_random_system, rng):
    for seed in range(4):
        sysm = make_random_system(seed)
        n, m = sysm.n_x, sysm.n_u
        L = rng.normal(size=(m, m))
        R = L @ L.T + 0.5 * np.eye(m)
        Q = np.diag(rng.uniform(0.5, 2.0, n))
        _, K = dare(sysm.A, sysm.B, Q, R)
        box = InputBox(-1e3 * np.ones(m), 1e3 * np.ones(m))
        filt = CBFQPFilter(sysm, QuadraticCost(Q, R), Constraints(inputs=box))
        np.testing.assert_allclose(filt.K, K, rtol=1e-8, atol=1e-10)
        x = rng.normal(size=n)
        sol = filt.solve(x)
        assert sol.ok
        np.testing.assert_allclose(sol.u, -K @ x, rtol=1e-8, atol=1e-10)
        assert sol.info["filter_active"] is False


def test_cbf_filter_default_nominal_on_the_paper(paper_problem):
    p = paper_problem
    _, K = dare(p.system.A, p.system.B, p.cost.Q, p.cost.R)
    filt = CBFQPFilter(p.system, p.cost, p.constraints)
    x = np.array([0.01, 0.02, 0.0, 0.0])  # near the origin: the LQR input is safe
    sol = filt.solve(x)
    np.testing.assert_array_equal(sol.info["u_nom"], -filt.K @ x)
    np.testing.assert_allclose(sol.u, -K @ x, rtol=1e-9, atol=1e-14)
    # at the paper's start the LQR input violates a CBF: the filter changes it
    sol0 = filt.solve(PAPER_X0)
    case = OneStep(
        p.system.A,
        p.system.B,
        p.cost.Q,
        p.cost.R,
        PAPER_X0,
        (p.constraints.inputs.lower, p.constraints.inputs.upper),
        [(s.H, s.h) for s in p.constraints.state_polytopes],
        [(b.c, b.d, b.gamma) for b in p.constraints.barriers],
    )
    st, u_ref = ref_filter(case, -K @ PAPER_X0)
    assert st == "optimal" and sol0.info["filter_active"] is True
    assert "cbf" in case.active_kinds(u_ref)
    np.testing.assert_allclose(sol0.u, u_ref, atol=1e-6)


def test_cbf_filter_custom_nominal():
    feasible = 0
    for seed in range(6):
        case = random_one_step(seed, "cbf")
        m = case.B.shape[1]
        w = np.arange(1, m + 1, dtype=float)

        def nominal(x, w=w):
            return list(np.sin(x[: len(w)].sum() * w) + 0.5 * w)  # any callable, any sequence

        u_nom = np.asarray(nominal(case.x))
        filt = CBFQPFilter(case.system, case.cost, case.constraints(), nominal=nominal)
        assert filt.nominal is nominal
        sol = filt.solve(case.x)
        np.testing.assert_allclose(sol.info["u_nom"], u_nom, rtol=0, atol=0)
        st, u_ref = ref_filter(case, u_nom)
        if st == "infeasible":
            assert sol.status is SolveStatus.INFEASIBLE
            continue
        assert sol.ok
        feasible += 1
        np.testing.assert_allclose(sol.u, u_ref, atol=2e-6 * (1 + np.abs(u_ref).max()))
        if case.max_violation(u_nom) < 0:
            np.testing.assert_allclose(sol.u, u_nom, atol=1e-12 * (1 + np.abs(u_nom).max()))
    assert feasible >= 3


def test_cbf_filter_bad_nominal():
    case = random_one_step(0, "none")
    with pytest.raises(ConfigurationError, match="nominal"):
        CBFQPFilter(case.system, case.cost, case.constraints(), nominal=[1.0, 2.0])
    filt = CBFQPFilter(
        case.system, case.cost, case.constraints(), nominal=lambda x: np.full(2, np.nan)
    )
    with pytest.raises(ConfigurationError, match="nominal"):
        filt.solve(case.x)


def test_cbf_filter_infeasible_step_reports_status_and_recovers():
    case = random_one_step(0, "cbf")
    _, K = dare(case.A, case.B, case.Q, case.R)
    m = case.B.shape[1]
    # tiny box around the origin + a CBF that needs a large input: no input satisfies both
    c, d, g = case.cbfs[0]
    cB = c @ case.B
    need = 5.0 * np.linalg.norm(cB)  # cB u >= need is required, |cB u| <= 0.01 |cB|_1
    d_bad = (-need + (1 - g) * (c @ case.x) - c @ case.A @ case.x) / g
    bad = OneStep(case.A, case.B, case.Q, case.R, case.x, (-0.01 * np.ones(m), 0.01 * np.ones(m)))
    bad.cbfs = [(c, d_bad, g)]
    assert ref_filter(bad, -K @ case.x)[0] == "infeasible"
    filt = CBFQPFilter(bad.system, bad.cost, bad.constraints())
    sol = filt.solve(bad.x)
    assert sol.status is SolveStatus.INFEASIBLE and not sol.ok
    assert sol.u is None and sol.inputs is None and sol.states is None and sol.value is None
    # the same filter at a state where the CBF can be met: the working set is not stale
    x2 = np.zeros_like(bad.x)
    x2_case = OneStep(bad.A, bad.B, bad.Q, bad.R, x2, bad.box, [], bad.cbfs)
    st, u_ref = ref_filter(x2_case, np.zeros(m))
    sol2 = filt.solve(x2)
    assert sol2.ok == (st == "optimal")
    if st == "optimal":
        np.testing.assert_allclose(sol2.u, u_ref, atol=1e-6)
    # and in a closed loop the infeasible step stops the loop without an exception
    res = simulate(filt, bad.x, max_steps=5, on_infeasible="stop")
    assert res.status == "infeasible" and res.T == 0 and res.failure["step"] == 0
    json.dumps(res.to_dict(), allow_nan=False)


def _input_independent_case(which):
    """x2 is not actuated (HB = 0, cB = 0); at x = (1, 1) the one-step condition fails."""
    A = np.diag([1.0, 0.5])
    B = np.array([[1.0], [0.0]])
    case = OneStep(A, B, np.eye(2), np.eye(1), np.array([1.0, 1.0]))
    if which == "cbf":  # h = x2 + 1, gamma = 0.2: h(x+) = 1.5 < 0.8 h(x) = 1.6
        case.cbfs = [(np.array([0.0, 1.0]), 1.0, 0.2)]
    else:  # x2+ <= 0.4, but x2+ = 0.5 whatever u
        case.polys = [(np.array([[0.0, 1.0]]), np.array([0.4]))]
    return case


@pytest.mark.parametrize("which", ["cbf", "poly"])
def test_cbf_filter_input_independent_constraint_is_checked(which):
    case = _input_independent_case(which)
    assert ref_filter(case, np.zeros(1))[0] == "infeasible"
    sol = CBFQPFilter(case.system, case.cost, case.constraints()).solve(case.x)
    assert sol.status is SolveStatus.INFEASIBLE


def test_cbf_filter_input_independent_constraint_that_holds():
    case = _input_independent_case("cbf")
    case.x = np.array([1.0, 0.0])  # h(x+) = 1 >= 0.8 h(x) = 0.8
    _, K = dare(case.A, case.B, case.Q, case.R)
    sol = CBFQPFilter(case.system, case.cost, case.constraints()).solve(case.x)
    assert sol.ok
    np.testing.assert_allclose(sol.u, -K @ case.x, atol=1e-12)


def test_cbf_filter_without_constraints_returns_the_nominal():
    case = random_one_step(0, "none")
    _, K = dare(case.A, case.B, case.Q, case.R)
    filt = CBFQPFilter(case.system, case.cost)  # constraints=None: no constraint at all
    sol = filt.solve(case.x)
    assert sol.ok
    np.testing.assert_allclose(sol.u, -K @ case.x, atol=1e-12)


def test_cbf_filter_half_infinite_box():
    case = random_one_step(2, "none")
    _, K = dare(case.A, case.B, case.Q, case.R)
    u_nom = -K @ case.x
    m = len(u_nom)
    hi = u_nom - 0.1  # every component of the nominal is 0.1 above its upper bound
    case.box = (np.full(m, -np.inf), hi)
    case.polys, case.cbfs = [], []
    sol = CBFQPFilter(case.system, case.cost, case.constraints()).solve(case.x)
    st, u_ref = ref_filter(case, u_nom)
    assert st == "optimal" and sol.ok
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# 2. CLF-CBF program
# ---------------------------------------------------------------------------------------------


def clf_case(seed, kind):
    """A one-step case for the CLF-CBF program; ``lam`` makes the CLF active at ``u = 0``.

    For ``kind == "clf"`` the rate is chosen so that the CLF alone is feasible:
    ``(1-lam) V(x)`` lies between ``min_u V(Ax+Bu)`` and ``min(V(Ax), V(x))``.
    """
    case = random_one_step(seed, kind, anchor="zero")
    rng = np.random.default_rng(31 * seed + 5)
    P, _ = dare(case.A, case.B, case.Q, case.R)
    A, B, x = case.A, case.B, case.x
    V = float(x @ P @ x)
    VAx = float((A @ x) @ P @ (A @ x))
    S = B.T @ P @ B
    Vmin = float(x @ (A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)) @ x)
    t = rng.uniform(0.2, 0.8)
    lam = 1.0 - (Vmin + t * (min(VAx, V) - Vmin)) / V
    assert 0 < lam < 1
    return case, float(lam)


CLF_CASES = (
    [("clf", s) for s in range(4)]
    + [(k, s) for k in ("box", "cbf", "poly") for s in range(3)]
    + [("mixed", s) for s in range(12)]
)


def _clf_holds(P, x, xp, lam, slack=0.0, rtol=1e-7):
    V, Vp = x @ P @ x, xp @ P @ xp
    return Vp <= (1 - lam) * V + slack + rtol * ((1 - lam) * V + slack) + 1e-12


@pytest.mark.parametrize(("kind", "seed"), CLF_CASES)
def test_clf_cbf_hard_matches_the_socp(kind, seed):
    case, lam = clf_case(seed, kind)
    P, _ = dare(case.A, case.B, case.Q, case.R)
    ctrl = CLFCBFQP(case.system, case.cost, case.constraints(), lam=lam)
    np.testing.assert_allclose(ctrl.P, P, rtol=1e-9, atol=1e-10)
    assert ctrl.clf(case.x) == pytest.approx(case.x @ P @ case.x, rel=1e-9)
    sol = ctrl.solve(case.x)
    st, u_ref, _, _ = ref_clf(case, lam)
    if kind in ("clf", "box", "cbf", "poly"):
        # the construction works: the CLF is violated at u = 0
        assert not _clf_holds(P, case.x, case.A @ case.x, lam)
    if kind == "clf":
        assert st == "optimal"
    if st == "infeasible":
        assert sol.status is SolveStatus.INFEASIBLE
        assert sol.u is None and sol.inputs is None and sol.value is None
        # incompatible exactly when the CBF/input/state rows alone are feasible (checked with
        # the one-step filter, an independent DAQP solve of the same rows)
        linear_ok = CBFQPFilter(case.system, case.cost, case.constraints()).solve(case.x).ok
        assert sol.info["clf_cbf_incompatible"] is linear_ok
        return
    assert sol.ok, sol.raw_status
    xp = case.A @ case.x + case.B @ sol.u
    np.testing.assert_allclose(sol.states[1], xp, atol=1e-12)
    assert _clf_holds(P, case.x, xp, lam)  # the CLF decrease holds to ~1e-7 relative
    scale = 1 + np.abs(u_ref).max()
    assert case.max_violation(sol.u) <= 1e-7 * scale
    np.testing.assert_allclose(sol.u, u_ref, rtol=0, atol=2e-5 * scale)
    Jref = u_ref @ case.R @ u_ref
    assert sol.value == pytest.approx(Jref, rel=1e-5, abs=1e-9)
    assert sol.info == {"slack": 0.0, "relaxed": False}
    if kind in ("box", "cbf", "poly"):
        assert kind in case.active_kinds(u_ref, tol=1e-5)


def test_clf_cbf_random_cases_are_not_vacuous():
    """Among the mixed cases: infeasible ones, and ones with the CLF and a CBF both active."""
    n_inf, both = 0, 0
    for kind, seed in CLF_CASES:
        if kind != "mixed":
            continue
        case, lam = clf_case(seed, kind)
        P, _ = dare(case.A, case.B, case.Q, case.R)
        st, u, _, mult = ref_clf(case, lam)
        if st == "infeasible":
            n_inf += 1
        elif mult > 1e-6 and "cbf" in case.active_kinds(u, tol=1e-5):
            both += 1
    assert n_inf >= 1 and both >= 1


@pytest.mark.parametrize(("kind", "seed"), CLF_CASES)
def test_clf_cbf_relaxed_is_an_exact_penalty(kind, seed):
    case, lam = clf_case(seed, kind)
    P, _ = dare(case.A, case.B, case.Q, case.R)
    w = 1e3
    hard = CLFCBFQP(case.system, case.cost, case.constraints(), lam=lam).solve(case.x)
    relaxed_ctrl = CLFCBFQP(
        case.system, case.cost, case.constraints(), lam=lam, relaxed=True, slack_weight=w
    )
    sol = relaxed_ctrl.solve(case.x)
    st_lin = ref_clf(case, lam, with_clf=False)[0]
    st, u_ref, slack_ref, _ = ref_clf(case, lam, relaxed=True, slack_weight=w)
    assert st == st_lin  # the relaxed program is feasible iff the linear constraints are
    if st == "infeasible":
        assert sol.status is SolveStatus.INFEASIBLE and sol.u is None
        return
    assert sol.ok, sol.raw_status
    xp = case.A @ case.x + case.B @ sol.u
    slack = sol.info["slack"]
    assert slack >= 0
    assert _clf_holds(P, case.x, xp, lam, slack)
    scale = 1 + np.abs(u_ref).max()
    np.testing.assert_allclose(sol.u, u_ref, atol=2e-5 * scale)
    tau = (1 - lam) * case.x @ P @ case.x
    assert slack == pytest.approx(slack_ref, abs=1e-6 * (1 + tau))
    st_h, u_h, _, mult = ref_clf(case, lam)
    if st_h == "optimal" and mult < 0.5 * w:
        # hard form feasible and the weight above the CLF multiplier: zero slack, same input
        assert hard.ok
        assert slack <= 1e-7 * (1 + tau)
        assert sol.info["relaxed"] is False
        np.testing.assert_allclose(sol.u, hard.u, atol=2e-5 * scale)
    if st_h == "infeasible":
        assert slack > 1e-6 and sol.info["relaxed"] is True


def test_clf_cbf_exact_penalty_cases_are_not_vacuous():
    checked = 0
    for kind, seed in CLF_CASES:
        case, lam = clf_case(seed, kind)
        st, _, _, mult = ref_clf(case, lam)
        checked += st == "optimal" and 1e-6 < mult < 500
    assert checked >= 10


@pytest.fixture(scope="module")
def paper_clf_failure():
    """The paper's closed loop under the hard CLF-CBF program with lam = 0.5."""
    sc = load_scenario("paper")
    p = sc.problem
    hard = CLFCBFQP(p.system, p.cost, p.constraints, lam=0.5)
    res = simulate(hard, PAPER_X0, max_steps=sc.max_steps, tol=sc.tol, on_infeasible="stop")
    return sc, hard, res


def _paper_case(p, x):
    c = p.constraints
    return OneStep(
        p.system.A,
        p.system.B,
        p.cost.Q,
        p.cost.R,
        np.asarray(x, float),
        (c.inputs.lower, c.inputs.upper),
        [(s.H, s.h) for s in c.state_polytopes],
        [(b.c, b.d, b.gamma) for b in c.barriers],
    )


def test_clf_cbf_hard_becomes_infeasible_on_the_paper(paper_clf_failure):
    sc, hard, res = paper_clf_failure
    assert res.status == "infeasible"
    assert res.failure["step"] == 2 and res.T == 2
    assert res.failure["status"] is SolveStatus.INFEASIBLE
    assert not res.converged
    assert np.isfinite(res.states).all() and np.isfinite(res.inputs).all()
    json.dumps(res.to_dict(), allow_nan=False)
    xf = res.failure["state"]
    np.testing.assert_array_equal(xf, res.states[-1])
    sol = hard.solve(xf)
    assert sol.status is SolveStatus.INFEASIBLE
    assert sol.u is None and sol.inputs is None and sol.states is None and sol.value is None
    assert sol.info["clf_cbf_incompatible"] is True
    # independently: infeasible with the CLF, feasible without it (a true incompatibility)
    case = _paper_case(sc.problem, xf)
    assert ref_clf(case, 0.5)[0] == "infeasible"
    assert ref_clf(case, 0.5, with_clf=False)[0] == "optimal"
    # with on_infeasible="raise" the failure is an InfeasibleError naming the step
    with pytest.raises(chmpc.InfeasibleError) as ei:
        simulate(hard, PAPER_X0, max_steps=10, tol=sc.tol)
    assert ei.value.step == 2


def test_clf_cbf_relaxed_resolves_the_paper_incompatibility(paper_clf_failure):
    sc, hard, res = paper_clf_failure
    p = sc.problem
    xf = res.failure["state"]
    relaxed = CLFCBFQP(p.system, p.cost, p.constraints, lam=0.5, relaxed=True)
    sol = relaxed.solve(xf)
    assert sol.ok
    assert sol.info["relaxed"] is True and sol.info["slack"] > 1e-3
    P, _ = dare(p.system.A, p.system.B, p.cost.Q, p.cost.R)
    xp = p.system.A @ xf + p.system.B @ sol.u
    slack = sol.info["slack"]
    assert _clf_holds(P, xf, xp, 0.5, slack)
    # the slack is the smallest that makes the CLF hold: the condition is tight
    assert xp @ P @ xp == pytest.approx(0.5 * xf @ P @ xf + slack, rel=1e-6)
    case = _paper_case(p, xf)
    assert case.max_violation(sol.u) <= 1e-7
    st, u_ref, slack_ref, _ = ref_clf(case, 0.5, relaxed=True)
    assert st == "optimal"
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-5)
    assert slack == pytest.approx(slack_ref, rel=1e-5)
    # along the relaxed closed loop: the same first two steps as the hard one, then slack
    rres = simulate(relaxed, PAPER_X0, max_steps=sc.max_steps, tol=sc.tol, on_infeasible="stop")
    assert rres.status == "ok"
    np.testing.assert_allclose(rres.states[:3], res.states[:3], atol=1e-5)
    assert [i["relaxed"] for i in rres.step_info[:3]] == [False, False, True]
    assert len(rres.step_info) == rres.T
    assert rres.min_barrier >= -SAFE_TOL
    for k in range(min(rres.T, 30)):
        x, xn = rres.states[k], rres.states[k + 1]
        assert _clf_holds(P, x, xn, 0.5, rres.step_info[k]["slack"], rtol=1e-6)
    json.dumps(rres.to_dict(), allow_nan=False)


def _blocked_double_integrator():
    """1-D double integrator at rest at p = 1; the barrier p >= 0.9 blocks the way to 0."""
    sysm = chmpc.double_integrator(1, dt=0.1)
    case = OneStep(sysm.A, sysm.B, np.eye(2), np.eye(1), np.array([1.0, 0.0]), ([-2.0], [2.0]), [])
    case.cbfs = [(np.array([1.0, 0.0]), -0.9, 0.3)]
    return case


def test_clf_cbf_incompatible_on_a_blocked_double_integrator():
    case = _blocked_double_integrator()
    assert ref_clf(case, 0.5)[0] == "infeasible"
    assert ref_clf(case, 0.5, with_clf=False)[0] == "optimal"
    hard = CLFCBFQP(case.system, case.cost, case.constraints(), lam=0.5)
    sol = hard.solve(case.x)
    assert sol.status is SolveStatus.INFEASIBLE and sol.u is None
    assert sol.info["clf_cbf_incompatible"] is True
    res = simulate(hard, case.x, max_steps=20, on_infeasible="stop")
    assert res.status == "infeasible" and res.failure["step"] == 0 and res.T == 0
    json.dumps(res.to_dict(), allow_nan=False)
    relaxed = CLFCBFQP(case.system, case.cost, case.constraints(), lam=0.5, relaxed=True)
    rs = relaxed.solve(case.x)
    assert rs.ok and rs.info["relaxed"] is True and rs.info["slack"] > 0
    P, _ = dare(case.A, case.B, case.Q, case.R)
    assert _clf_holds(P, case.x, rs.states[1], 0.5, rs.info["slack"])
    assert case.max_violation(rs.u) <= 1e-8


@pytest.mark.parametrize("relaxed", [False, True])
def test_clf_cbf_incompatibility_flag_is_not_set_when_the_cbf_alone_fails(relaxed):
    case = _blocked_double_integrator()
    case.x = np.array([1.0, -0.5])  # heading into the barrier faster than |a| <= 2 can brake
    assert ref_clf(case, 0.5, with_clf=False)[0] == "infeasible"
    ctrl = CLFCBFQP(case.system, case.cost, case.constraints(), lam=0.5, relaxed=relaxed)
    sol = ctrl.solve(case.x)
    assert sol.status is SolveStatus.INFEASIBLE
    assert sol.info["clf_cbf_incompatible"] is False


def _clf_only_case(seed):
    """No constraints and a rate at which the CLF condition cannot be met at x.

    Without constraints the program is positively homogeneous: at ``s x`` the hard form is
    infeasible for every ``s > 0`` and the relaxed one has the solution ``(s u, s^2 delta)``.
    """
    sysm = random_system(seed, n=3, m=1)
    A, B = sysm.A, sysm.B
    Q, R = np.eye(3), np.eye(1)
    P, _ = dare(A, B, Q, R)
    x = np.random.default_rng(seed).normal(size=3)
    V = x @ P @ x
    Vmin = x @ (A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(B.T @ P @ B, B.T @ P @ A)) @ x
    lam = float(1 - 0.5 * Vmin / V)  # (1 - lam) V(x) = Vmin / 2 < min_u V(Ax + Bu)
    return OneStep(A, B, Q, R, x), lam


@pytest.mark.parametrize("seed", range(3))
def test_clf_cbf_clf_only_case_at_unit_scale(seed):
    case, lam = _clf_only_case(seed)
    assert ref_clf(case, lam)[0] == "infeasible"
    hard = CLFCBFQP(case.system, case.cost, lam=lam).solve(case.x)
    assert hard.status is SolveStatus.INFEASIBLE
    rs = CLFCBFQP(case.system, case.cost, lam=lam, relaxed=True).solve(case.x)
    st, u_ref, slack_ref, _ = ref_clf(case, lam, relaxed=True)
    assert rs.ok and rs.info["relaxed"] is True
    np.testing.assert_allclose(rs.u, u_ref, atol=1e-5)
    assert rs.info["slack"] == pytest.approx(slack_ref, rel=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_clf_cbf_is_scale_invariant_near_the_origin(seed):
    case, lam = _clf_only_case(seed)
    hard = CLFCBFQP(case.system, case.cost, lam=lam)
    relaxed = CLFCBFQP(case.system, case.cost, lam=lam, relaxed=True)
    r1 = relaxed.solve(case.x)
    for s in (1e-2, 1e-3, 1e-4, 1e-5):
        assert hard.solve(s * case.x).status is SolveStatus.INFEASIBLE, s
        rs = relaxed.solve(s * case.x)
        assert rs.ok, s
        np.testing.assert_allclose(rs.u, s * r1.u, rtol=1e-4, atol=0)
        assert rs.info["slack"] == pytest.approx(s**2 * r1.info["slack"], rel=1e-4)


def test_clf_cbf_relaxed_flag_marks_every_step_that_uses_slack(paper_scenario):
    p = paper_scenario.problem
    P, _ = dare(p.system.A, p.system.B, p.cost.Q, p.cost.R)
    relaxed = CLFCBFQP(p.system, p.cost, p.constraints, lam=0.5, relaxed=True)
    res = simulate(relaxed, PAPER_X0, max_steps=paper_scenario.max_steps, tol=paper_scenario.tol)
    for k in range(res.T):
        x, xn = res.states[k], res.states[k + 1]
        tau = 0.5 * x @ P @ x
        if xn @ P @ xn > tau * (1 + 1e-3):  # the applied input needed slack
            assert res.step_info[k]["relaxed"] is True, k


@pytest.mark.parametrize("lam", [0.0, -0.1, 1.0 + 1e-9, 2.0, float("nan"), float("inf")])
def test_clf_cbf_rejects_bad_lam(lam):
    case = random_one_step(0, "none")
    with pytest.raises(ConfigurationError, match="lam"):
        CLFCBFQP(case.system, case.cost, case.constraints(), lam=lam)


@pytest.mark.parametrize("w", [0.0, -1.0, float("nan"), float("inf")])
def test_clf_cbf_rejects_bad_slack_weight(w):
    case = random_one_step(0, "none")
    with pytest.raises(ConfigurationError, match="slack_weight"):
        CLFCBFQP(case.system, case.cost, case.constraints(), relaxed=True, slack_weight=w)


def test_clf_cbf_lam_one_is_allowed():
    case = random_one_step(0, "none")
    ctrl = CLFCBFQP(case.system, case.cost, case.constraints(), lam=1.0)
    assert ctrl.lam == 1.0
    sol = ctrl.solve(np.zeros(case.A.shape[0]))  # at the origin V(x+) <= 0 with u = 0
    assert sol.ok
    np.testing.assert_allclose(sol.u, 0.0, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# 3. MPC-DC and the full-horizon MPC-CBF
# ---------------------------------------------------------------------------------------------


def gamma_one(cons: Constraints) -> Constraints:
    """The same constraints with every CBF's gamma = 1 (built here, not by chmpc)."""
    bars = tuple(AffineCBF(b.c, b.d, 1.0, horizon=b.horizon, name=b.name) for b in cons.barriers)
    return Constraints(cons.inputs, cons.input_polytopes, cons.state_polytopes, bars)


def _same_loop(r1, r2, atol=1e-7):
    assert r1.status == r2.status and r1.T == r2.T
    np.testing.assert_allclose(r1.states, r2.states, atol=atol)
    np.testing.assert_allclose(r1.inputs, r2.inputs, atol=atol)
    assert r1.J == pytest.approx(r2.J, rel=1e-7, abs=1e-12)
    if r1.failure is not None:
        assert r1.failure["step"] == r2.failure["step"]


@pytest.mark.parametrize("seed", range(8))
def test_mpc_dc_equals_cbf_mpc_with_gamma_one_on_random_systems(seed):
    prob, x0 = random_constrained_problem(seed)
    sysm, cost, cons, N, M = prob.system, prob.cost, prob.constraints, prob.N, prob.M
    dc = DistanceConstraintMPC(sysm, cost, cons, N=N, M=M)
    cbf1 = ConstraintHorizonMPC(sysm, cost, gamma_one(cons), N=N, M=M)
    ref = RefMPC.from_problem(MPCProblem(sysm, cost, gamma_one(cons), N, M))
    s_dc, s_1, s_ref = dc.solve(x0), cbf1.solve(x0), ref.solve(x0)
    assert s_dc.ok == s_1.ok == s_ref.ok
    if s_dc.ok:
        assert s_dc.value == pytest.approx(s_1.value, rel=1e-8, abs=1e-10)
        assert s_dc.value == pytest.approx(s_ref.value, rel=1e-6, abs=1e-9)
        np.testing.assert_allclose(s_dc.u, s_1.u, atol=1e-7)
        np.testing.assert_allclose(s_dc.inputs, s_ref.inputs, atol=1e-4)
        # the CBF conditions (gamma < 1, h(x0) > 0) imply h >= 0 on x(1..M): V_DC <= V_CBF
        s_g = ConstraintHorizonMPC(sysm, cost, cons, N=N, M=M).solve(x0)
        if s_g.ok:
            assert s_dc.value <= s_g.value * (1 + 1e-8) + 1e-10
    r_dc = simulate(dc, x0, max_steps=40, on_infeasible="stop")
    r_1 = simulate(cbf1, x0, max_steps=40, on_infeasible="stop")
    _same_loop(r_dc, r_1)
    # barrier values of MPC-DC are those of the original CBFs
    assert dc.constraints is cons
    assert r_dc.barrier_names == tuple(b.name for b in cons.barriers)
    expected = np.stack([r_dc.states @ b.c + b.d for b in cons.barriers], axis=1)
    np.testing.assert_allclose(r_dc.barrier_values, expected, atol=1e-12)
    assert r_dc.min_barrier == pytest.approx(expected.min(), abs=1e-12)


@pytest.mark.parametrize("M", [1, 3])
def test_mpc_dc_equals_cbf_mpc_with_gamma_one_on_the_paper(paper_scenario, M):
    p = paper_scenario.problem
    dc = DistanceConstraintMPC(p.system, p.cost, p.constraints, N=20, M=M)
    assert dc.N == 20 and dc.M == M and dc.name == f"MPC-DC N=20 M={M}"
    cbf1 = ConstraintHorizonMPC(p.system, p.cost, gamma_one(p.constraints), N=20, M=M)
    s_dc, s_1 = dc.solve(PAPER_X0), cbf1.solve(PAPER_X0)
    assert s_dc.ok and s_1.ok
    assert s_dc.value == pytest.approx(s_1.value, rel=1e-9)
    np.testing.assert_allclose(s_dc.inputs, s_1.inputs, atol=1e-7)
    ref = RefMPC.from_problem(MPCProblem(p.system, p.cost, gamma_one(p.constraints), 20, M))
    assert s_dc.value == pytest.approx(ref.solve(PAPER_X0).value, rel=1e-6)
    kw = {"max_steps": paper_scenario.max_steps, "tol": paper_scenario.tol}
    r_dc = simulate(dc, PAPER_X0, on_infeasible="stop", **kw)
    r_1 = simulate(cbf1, PAPER_X0, on_infeasible="stop", **kw)
    _same_loop(r_dc, r_1)
    if M == 1:  # as docs/baselines.md says: MPC-DC with M = 1 loses feasibility at step 1
        assert r_dc.status == "infeasible" and r_dc.failure["step"] == 1
    # barrier values are reported for the paper's h1, h2 (with their gamma = 0.8)
    assert tuple(b.gamma for b in dc.constraints.barriers) == (0.8, 0.8)
    assert r_dc.barrier_names == ("h1", "h2")
    np.testing.assert_allclose(r_dc.barrier_values, paper_barriers(r_dc.states), atol=1e-12)


def test_mpc_dc_differs_from_cbf_mpc_with_gamma_below_one(paper_scenario):
    p = paper_scenario.problem
    M = 3
    dc = DistanceConstraintMPC(p.system, p.cost, p.constraints, N=20, M=M)
    cbf = ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=20, M=M)  # gamma = 0.8
    s_dc, s_cbf = dc.solve(PAPER_X0), cbf.solve(PAPER_X0)
    assert s_dc.ok and s_cbf.ok
    # a CBF condition is active in the CBF-MPC's prediction
    Hs = paper_barriers(s_cbf.states)
    cond = Hs[1 : M + 1] - 0.2 * Hs[:M]
    assert cond.min() == pytest.approx(0.0, abs=1e-7)
    assert s_dc.value < s_cbf.value - 1e-3
    assert np.abs(s_dc.u - s_cbf.u).max() > 1e-3
    kw = {"max_steps": paper_scenario.max_steps, "tol": paper_scenario.tol}
    r_dc = simulate(dc, PAPER_X0, on_infeasible="stop", **kw)
    r_cbf = simulate(cbf, PAPER_X0, on_infeasible="stop", **kw)
    assert r_dc.status == r_cbf.status == "ok"
    assert abs(r_dc.J - r_cbf.J) > 1e-2


def test_full_horizon_mpc_cbf_is_M_equals_N(paper_scenario):
    p = paper_scenario.problem
    full = full_horizon_mpc_cbf(p.system, p.cost, p.constraints, 20)
    same = ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=20, M=20)
    assert isinstance(full, ConstraintHorizonMPC)
    assert full.N == full.M == 20
    s_f, s_s = full.solve(PAPER_X0), same.solve(PAPER_X0)
    assert s_f.value == pytest.approx(s_s.value, rel=1e-12)
    np.testing.assert_allclose(s_f.inputs, s_s.inputs, atol=1e-10)
    ref = RefMPC.from_problem(MPCProblem(p.system, p.cost, p.constraints, 20, 20))
    r = ref.solve(PAPER_X0)
    assert s_f.value == pytest.approx(r.value, rel=1e-6)
    np.testing.assert_allclose(s_f.inputs, r.inputs, atol=1e-4)
    kw = {"max_steps": paper_scenario.max_steps, "tol": paper_scenario.tol}
    _same_loop(simulate(full, PAPER_X0, **kw), simulate(same, PAPER_X0, **kw), atol=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_full_horizon_mpc_cbf_on_random_systems(seed):
    prob, x0 = random_constrained_problem(seed)
    args = (prob.system, prob.cost, prob.constraints)
    full = full_horizon_mpc_cbf(*args, prob.N, solver="qpmad")
    same = ConstraintHorizonMPC(*args, N=prob.N, M=prob.N, solver="qpmad")
    assert full.M == prob.N and full.solver == "qpmad"
    s_f, s_s = full.solve(x0), same.solve(x0)
    assert s_f.ok == s_s.ok
    ref = RefMPC.from_problem(MPCProblem(*args, prob.N, prob.N)).solve(x0)
    assert s_f.ok == ref.ok
    if s_f.ok:
        assert s_f.value == pytest.approx(s_s.value, rel=1e-10)
        assert s_f.value == pytest.approx(ref.value, rel=1e-6, abs=1e-9)
    _same_loop(
        simulate(full, x0, max_steps=30, on_infeasible="stop"),
        simulate(same, x0, max_steps=30, on_infeasible="stop"),
        atol=1e-10,
    )


# ---------------------------------------------------------------------------------------------
# 4. the comparison
# ---------------------------------------------------------------------------------------------


def _own_controllers(sc, N=20, Ms=(1, 3, 5), lams=(0.1, 0.5)):
    """The comparison's controllers, built here by name from the scenario's matrices."""
    p = sc.problem
    s, c, k = p.system, p.cost, p.constraints
    out = {"CBF-QP filter (LQR nominal)": CBFQPFilter(s, c, k)}
    for lam in lams:
        out[f"CLF-CBF QP hard, lam={lam:g}"] = CLFCBFQP(s, c, k, lam=lam)
        out[f"CLF-CBF QP relaxed, lam={lam:g}"] = CLFCBFQP(s, c, k, lam=lam, relaxed=True)
    for m in Ms:
        out[f"MPC-CBF N={N} M={m}"] = ConstraintHorizonMPC(s, c, k, N=N, M=m)
    if N not in Ms:
        out[f"MPC-CBF full N={N} M={N}"] = full_horizon_mpc_cbf(s, c, k, N)
    for m in sorted(set(Ms) | {N}):
        out[f"MPC-DC N={N} M={m}"] = DistanceConstraintMPC(s, c, k, N=N, M=m)
    return out


@pytest.fixture(scope="module")
def comparison():
    sc = load_scenario("paper")
    cmp = compare(sc, 20, [1, 3, 5])
    own = {
        name: simulate(ctrl, sc.x0, max_steps=sc.max_steps, tol=sc.tol, on_infeasible="stop")
        for name, ctrl in _own_controllers(sc).items()
    }
    return sc, cmp, own


def test_compare_rows_have_the_documented_keys(comparison):
    sc, cmp, own = comparison
    assert cmp.N == 20 and tuple(cmp.Ms) == (1, 3, 5) and cmp.scenario == "paper"
    assert [r["name"] for r in cmp.rows] == list(own)
    assert len(cmp.results) == len(cmp.rows)
    for r in cmp.rows:
        assert ROW_KEYS <= set(r), ROW_KEYS - set(r)
        assert r["status"] in ("ok", "infeasible", "max_steps")
        for key in ("solve_time_median_s", "solve_time_p90_s"):
            assert r[key] is None or (r[key] >= 0 and np.isfinite(r[key]))
    json.dumps(cmp.to_dict(), allow_nan=False)
    untimed = cmp.to_dict(include_times=False)["controllers"]
    assert all(not ({"solve_time_median_s", "solve_time_p90_s"} & set(r)) for r in untimed)


def test_compare_rows_agree_with_own_closed_loops(comparison):
    sc, cmp, own = comparison
    for r, res in zip(cmp.rows, cmp.results, strict=True):
        mine = own[r["name"]]
        assert r["status"] == mine.status, r["name"]
        assert r["steps"] == mine.T == res.T
        np.testing.assert_allclose(res.states, mine.states, atol=1e-9)
        # J, margin and inputs recomputed from the states with the paper's formulas
        X, U = mine.states, mine.inputs
        J = float(np.sum(X[:-1] ** 2) + 10.0 * np.sum(U**2))
        assert r["closed_loop_cost"] == pytest.approx(J, rel=1e-9, abs=1e-12)
        assert r["min_barrier"] == pytest.approx(paper_barriers(X).min(), abs=1e-12)
        assert r["max_abs_input"] == pytest.approx(np.abs(U).max() if len(U) else 0.0, abs=1e-12)
        fail = mine.failure
        assert r["infeasible_steps"] == (0 if fail is None else 1)
        assert r.get("failure_step") == (None if fail is None else fail["step"])
        assert r["relaxed_steps"] == sum(1 for i in mine.step_info if i.get("relaxed"))
        if not r["name"].startswith("CLF-CBF QP relaxed"):
            assert r["relaxed_steps"] == 0


def test_compare_reports_what_the_docs_say_on_the_paper(comparison):
    sc, cmp, own = comparison
    rows = {r["name"]: r for r in cmp.rows}
    hard = rows["CLF-CBF QP hard, lam=0.5"]
    assert hard["status"] == "infeasible" and hard["failure_step"] == 2
    assert hard["infeasible_steps"] == 1
    rel = rows["CLF-CBF QP relaxed, lam=0.5"]
    assert rel["status"] == "ok" and rel["relaxed_steps"] > 0
    dc1 = rows["MPC-DC N=20 M=1"]
    assert dc1["status"] == "infeasible" and dc1["failure_step"] == 1
    for name, r in rows.items():
        if name.startswith("MPC-CBF"):
            assert r["status"] == "ok" and r["infeasible_steps"] == 0


def test_compare_safety_margins(comparison):
    sc, cmp, own = comparison
    for r in cmp.rows:
        assert r["min_barrier"] >= -SAFE_TOL or r["safe"] is False, r["name"]
        assert r["safe"] is (r["min_barrier"] >= -SAFE_TOL)


def test_compare_lowest_cost_and_markdown(comparison):
    sc, cmp, own = comparison
    ok = {
        n: res.J
        for n, res in own.items()
        if res.status == "ok" and paper_barriers(res.states).min() >= -SAFE_TOL
    }
    best_name = min(ok, key=ok.get)
    best = cmp.lowest_cost()
    assert best["name"] == best_name
    assert best["closed_loop_cost"] == pytest.approx(ok[best_name], rel=1e-9)
    md = "\n".join(comparison_markdown(cmp, {}))
    assert f"**{best_name}**" in md
    assert f"J = {ok[best_name]:.4f}" in md
    for r in cmp.rows:
        assert f"| {r['name']} |" in md


def test_compare_reports_an_unsafe_start(paper_scenario):
    """From a start outside the safe set (h1(x0) < 0) every loop has a negative margin."""
    x0 = np.array([-0.8, 0.35, 0.0, 0.0])
    h1 = paper_barriers(x0)[0, 0]
    assert h1 < -0.03
    cmp = compare(paper_scenario, 20, [3], clf_rates=(0.1,), x0=x0)
    for r, res in zip(cmp.rows, cmp.results, strict=True):
        np.testing.assert_array_equal(res.states[0], x0)
        assert r["min_barrier"] == pytest.approx(paper_barriers(res.states).min(), abs=1e-12)
        assert r["min_barrier"] <= h1 + 1e-12
        assert r["safe"] is False
    assert cmp.lowest_cost() is None
    md = "\n".join(comparison_markdown(cmp, {}))
    assert "Lowest closed-loop cost" not in md
    assert "barrier violated by " + ", ".join(r["name"] for r in cmp.rows) in md


def _row(name, status, J, margin):
    return {
        "name": name,
        "status": status,
        "closed_loop_cost": J,
        "min_barrier": margin,
        "safe": margin is None or margin >= -SAFE_TOL,
        "steps": 10,
        "converged": status == "ok",
        "infeasible_steps": int(status == "infeasible"),
        "relaxed_steps": 0,
        "shifted_steps": 0,
        "max_abs_input": 1.0,
        "solve_time_median_s": 1e-5,
        "solve_time_p90_s": 2e-5,
        "failure_step": 3 if status == "infeasible" else None,
    }


def test_lowest_cost_skips_unsafe_and_unconverged_rows():
    rows = [
        _row("unsafe", "ok", 1.0, -0.01),
        _row("stopped", "infeasible", 2.0, 0.5),
        _row("slow", "max_steps", 3.0, 0.5),
        _row("good", "ok", 5.0, 0.0),
        _row("worse", "ok", 6.0, 0.3),
        _row("no barriers", "ok", 7.0, None),
    ]
    cmp = Comparison("synthetic", 5, (1,), rows)
    assert cmp.lowest_cost()["name"] == "good"
    md = "\n".join(comparison_markdown(cmp, {}))
    assert "**good**" in md and "**unsafe**" not in md
    assert "barrier violated by unsafe." in md
    assert "stopped" in md.split("Infeasible (stopped):")[1]
    # a stopped loop has no J, and its margin says it covers the steps before the failure only
    assert "| stopped | infeasible at step 3 | – | 0.5 (until it stopped) |" in md
    assert "| slow | max_steps | 3.0000 | 0.5 |" in md
    safe_only = Comparison("synthetic", 5, (1,), [rows[1], rows[3]])
    md = "\n".join(comparison_markdown(safe_only, {}))
    assert "kept every barrier >= 0 over the steps it ran (1 loop(s) stopped" in md
    none = Comparison("synthetic", 5, (1,), [rows[0], rows[1]])
    assert none.lowest_cost() is None
    assert "Lowest closed-loop cost" not in "\n".join(comparison_markdown(none, {}))


@pytest.fixture(scope="module")
def sweep():
    return gamma_sweep(load_scenario("paper"), 20, 1)


def test_gamma_sweep_has_one_entry_per_gamma(sweep):
    gammas = [round(0.1 * k, 1) for k in range(1, 11)]
    assert sweep["gamma"] == gammas
    assert set(sweep["controllers"]) == {"CBF-QP filter", "MPC-CBF N=20 M=1"}
    for d in sweep["controllers"].values():
        for key in ("J", "min_barrier", "status", "steps"):
            assert len(d[key]) == len(gammas), key
    json.dumps(sweep, allow_nan=False)


def test_gamma_sweep_agrees_with_the_comparison_and_own_runs(sweep, comparison):
    sc, cmp, own = comparison
    rows = {r["name"]: r for r in cmp.rows}
    i = sweep["gamma"].index(0.8)
    for sweep_name, row_name in (
        ("CBF-QP filter", "CBF-QP filter (LQR nominal)"),
        ("MPC-CBF N=20 M=1", "MPC-CBF N=20 M=1"),
    ):
        d = sweep["controllers"][sweep_name]
        r = rows[row_name]
        assert d["J"][i] == pytest.approx(r["closed_loop_cost"], rel=1e-9)
        assert d["min_barrier"][i] == pytest.approx(r["min_barrier"], abs=1e-12)
        assert d["status"][i] == r["status"] and d["steps"][i] == r["steps"]
    # gamma = 1 is the distance constraint: the MPC-CBF then equals MPC-DC (item 3)
    j = sweep["gamma"].index(1.0)
    d, r = sweep["controllers"]["MPC-CBF N=20 M=1"], rows["MPC-DC N=20 M=1"]
    assert d["J"][j] == pytest.approx(r["closed_loop_cost"], rel=1e-7)
    assert d["status"][j] == r["status"] and d["steps"][j] == r["steps"]
    # each gamma of the filter against an own filter with that gamma
    p = sc.problem
    for g, J, st, T in zip(
        sweep["gamma"],
        *(sweep["controllers"]["CBF-QP filter"][k] for k in ("J", "status", "steps")),
        strict=True,
    ):
        bars = tuple(AffineCBF(b.c, b.d, g, name=b.name) for b in p.constraints.barriers)
        cons = Constraints(p.constraints.inputs, (), p.constraints.state_polytopes, bars)
        res = simulate(
            CBFQPFilter(p.system, p.cost, cons),
            sc.x0,
            max_steps=sc.max_steps,
            tol=sc.tol,
            on_infeasible="stop",
        )
        assert (res.status, res.T) == (st, T), g
        assert res.J == pytest.approx(J, rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# 5. the command line
# ---------------------------------------------------------------------------------------------


def test_cli_compare_json_to_stdout(capsys, comparison):
    sc, cmp, own = comparison
    rc, out, err = run_cli(capsys, "compare", "paper", "-M", "1", "5", "--json", "-")
    assert rc == 0, err
    doc = json.loads(out)  # the whole of stdout is one JSON document
    assert doc["N"] == 20 and doc["M"] == [1, 5] and doc["scenario"] == "paper"
    rows = doc["controllers"]
    assert isinstance(rows, list) and rows
    for r in rows:
        assert ROW_KEYS <= set(r)
    names = [r["name"] for r in rows]
    assert "MPC-CBF N=20 M=1" in names and "MPC-CBF N=20 M=5" in names
    assert "MPC-CBF N=20 M=3" not in names
    assert names == list(_own_controllers(sc, Ms=(1, 5)))
    # the same numbers as the library's comparison with M = 1, 3, 5
    lib = {r["name"]: r for r in cmp.rows}
    for r in rows:
        assert r["closed_loop_cost"] == pytest.approx(lib[r["name"]]["closed_loop_cost"])
        assert r["status"] == lib[r["name"]]["status"]
    assert "lowest cost" in err  # the table goes to stderr


def test_cli_compare_out_with_gamma_sweep(capsys, tmp_path):
    out_dir = tmp_path / "cmp"
    rc, out, err = run_cli(
        capsys, "compare", "paper", "-M", "1", "5", "--out", out_dir, "--gamma-sweep"
    )
    assert rc == 0, err
    expected = [
        "compare.csv",
        "compare.json",
        "compare.md",
        "compare_trajectories.png",
        "compare_trajectories.svg",
        "compare_gamma.png",
        "compare_gamma.svg",
    ]
    for name in expected:
        f = out_dir / name
        assert f.is_file() and f.stat().st_size > 0, name
    doc = json.loads((out_dir / "compare.json").read_text())
    assert doc["gamma_sweep"] is not None and len(doc["gamma_sweep"]["gamma"]) == 10
    assert doc["gamma_sweep"]["M"] == 5  # the largest -M, as in chmpc reproduce
    with open(out_dir / "compare.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(doc["controllers"])
    assert ROW_KEYS <= set(table[0])
    assert [t["name"] for t in table] == [r["name"] for r in doc["controllers"]]
    md = (out_dir / "compare.md").read_text()
    assert "Lowest closed-loop cost" in md and "Gamma sweep" in md
    assert (out_dir / "compare_trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in (out_dir / "compare_gamma.svg").read_text()


def test_cli_compare_bad_constraint_horizon(capsys):
    rc, out, err = run_cli(capsys, "compare", "paper", "-M", "30")
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("chmpc: error:")
    assert "M" in lines[0] and "30" in lines[0]


# ---------------------------------------------------------------------------------------------
# 6. one interface for all controllers
# ---------------------------------------------------------------------------------------------


def _with_gamma(p, g):
    bars = tuple(AffineCBF(b.c, b.d, g, name=b.name) for b in p.constraints.barriers)
    return Constraints(p.constraints.inputs, (), p.constraints.state_polytopes, bars)


# name -> (factory, expected closed-loop status, failure step)
CONTROLLERS = {
    "CBF-QP filter": (lambda p: CBFQPFilter(p.system, p.cost, p.constraints), "ok", None),
    "CBF-QP filter, gamma=0.1": (
        lambda p: CBFQPFilter(p.system, p.cost, _with_gamma(p, 0.1)),
        "infeasible",
        0,
    ),
    "CLF-CBF hard, lam=0.5": (
        lambda p: CLFCBFQP(p.system, p.cost, p.constraints, lam=0.5),
        "infeasible",
        2,
    ),
    "CLF-CBF relaxed, lam=0.5": (
        lambda p: CLFCBFQP(p.system, p.cost, p.constraints, lam=0.5, relaxed=True),
        "ok",
        None,
    ),
    "MPC-DC M=3": (
        lambda p: DistanceConstraintMPC(p.system, p.cost, p.constraints, N=20, M=3),
        "ok",
        None,
    ),
    "MPC-DC M=1": (
        lambda p: DistanceConstraintMPC(p.system, p.cost, p.constraints, N=20, M=1),
        "infeasible",
        1,
    ),
    "full-horizon MPC-CBF": (
        lambda p: full_horizon_mpc_cbf(p.system, p.cost, p.constraints, 20),
        "ok",
        None,
    ),
    "MPC-CBF M=3": (
        lambda p: ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=20, M=3),
        "ok",
        None,
    ),
}


@pytest.mark.parametrize("which", list(CONTROLLERS))
def test_every_controller_has_the_same_interface(paper_scenario, which):
    factory, status, failure_step = CONTROLLERS[which]
    p = paper_scenario.problem
    ctrl = factory(p)
    assert isinstance(ctrl, Controller)
    assert ctrl.system is p.system and ctrl.cost is p.cost
    assert isinstance(ctrl.constraints, Constraints) and len(ctrl.constraints.barriers) == 2
    assert isinstance(ctrl.name, str) and ctrl.name
    sol = ctrl.solve(PAPER_X0)
    assert isinstance(sol, Solution)
    if sol.ok:
        assert sol.u.shape == (2,) and np.isfinite(sol.u).all()
        assert sol.inputs.shape[1] == 2 and np.isfinite(sol.value)
        np.testing.assert_allclose(sol.states[0], PAPER_X0)
    else:
        assert sol.u is None and sol.inputs is None and sol.value is None
    res = simulate(
        ctrl,
        PAPER_X0,
        max_steps=paper_scenario.max_steps,
        tol=paper_scenario.tol,
        on_infeasible="stop",
    )
    doc = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert doc["controller"] == ctrl.name and doc["steps"] == res.T
    assert res.status == status
    if failure_step is not None:
        assert res.failure["step"] == failure_step == res.T
        assert doc["failure"]["step"] == failure_step
    assert len(res.step_info) == res.T
