"""Verified certificates over a polytope of starts (chmpc.certificates.verified).

Ground truth: every verified row bound is at least the row's entries at random states of its
domain (an independent sampled estimate); every closed loop from a start in the set meets the
guarantee (J <= V_N(x0) / alpha, and the per-step decrease); an infeasible vertex is a witness.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    QuadraticCost,
    double_integrator,
    simulate,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.certificates.verified import polytope_vertices, verify_set
from chmpc.certificates.verified.simplices import bisect, cover_box, split_at_apex
from chmpc.errors import ChmpcError

BOX = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def _controller(N=8, M=3, gamma=0.5, Q=(1.0, 1.0), umax=1.0):
    system = double_integrator(1, dt=0.2)
    cost = QuadraticCost(Q=list(Q), R=[1.0])
    h = AffineCBF(c=[1.0, 0.0], d=1.0, gamma=gamma, name="h")
    cons = Constraints(inputs=InputBox([-umax], [umax]), barriers=[h])
    return ConstraintHorizonMPC(system, cost, cons, N=N, M=M)


@pytest.fixture(scope="module")
def verified():
    mpc = _controller()
    return mpc, verify_set(mpc, BOX, rtol=1e-2)


def _entries(mpc, cert, X):
    ev = ValueFunctionEvaluator(mpc)
    ns = sorted({r.n for r in cert.rows} | {r.n + 1 for r in cert.rows if r.kind == "7a"})
    X = X[X[:, 0] + 1.0 >= 0]  # the domains keep the barrier h = x1 + 1 >= 0 (S satisfies it)
    B = ev.evaluate_many(X, ns)
    out = {}
    for r in cert.rows:
        V = B.V[B.row(r.n)]
        if r.kind == "7b":
            dom = V <= cert.level
            out[r.label] = V[dom] / B.stage[B.row(r.n)][dom] - 1
        else:
            Vn1 = B.V[B.row(r.n + 1)]
            dom = (V <= cert.level) & np.isfinite(Vn1) & (V > 1e-9)
            out[r.label] = Vn1[dom] / V[dom] - 1
    return out


def test_verified_rows_bound_every_sampled_entry_of_their_domains(verified):
    mpc, cert = verified
    assert cert.guaranteed and cert.alpha > 0
    X = np.random.default_rng(0).uniform(-3, 3, size=(4000, 2))
    for label, ent in _entries(mpc, cert, X).items():
        row = next(r for r in cert.rows if r.label == label)
        assert ent.size > 50, label  # the sample reaches the domain
        assert np.nanmax(ent) <= row.upper, label
        assert row.lower <= row.upper
    # the set's sampled estimate (what certify-set would report) is never above the guarantee
    assert cert.sampled_alpha >= cert.alpha - 1e-6


def test_every_loop_from_the_set_meets_the_guarantee(verified):
    mpc, cert = verified
    starts = np.random.default_rng(1).uniform(-0.5, 0.5, size=(40, 2))
    starts = np.vstack([starts, BOX])
    for x0 in starts:
        loop = simulate(mpc, x0)
        assert loop.status == "ok"
        VN = loop.open_loop_value
        assert cert.alpha * loop.J <= VN * (1 + 1e-9)
        assert loop.J <= cert.bound(VN) * (1 + 1e-9)
        # the step-wise conclusion: V_N decreases by at least alpha l at every step
        dec = loop.values[:-1] - loop.values[1:]
        assert (dec >= cert.alpha * loop.stage_costs[: len(dec)] - 1e-9 * VN).all()


def test_the_sharp_form_is_at_least_the_papers_form(verified):
    _, cert = verified
    assert cert.alpha >= cert.alpha_paper
    assert cert.beta == max(r.upper for r in cert.rows)


def test_an_infeasible_vertex_is_a_witness():
    mpc = _controller()
    S = np.vstack([BOX, [[-1.2, 0.0]]])  # h = x1 + 1 < 0: outside the safe set
    cert = verify_set(mpc, S)
    assert not cert.guaranteed and cert.alpha is None
    np.testing.assert_allclose(cert.witness, [-1.2, 0.0])
    assert "infeasible" in cert.reason and "NO certificate" in cert.format()
    assert mpc.solve(cert.witness).ok is False


def test_polytope_vertices_of_a_box_and_a_triangle():
    A = np.vstack([np.eye(2), -np.eye(2)])
    V = polytope_vertices(A, [1, 2, 3, 4])
    assert {tuple(v) for v in np.round(V, 9)} == {(1, 2), (1, -4), (-3, 2), (-3, -4)}
    with pytest.raises(ChmpcError, match="unbounded"):
        polytope_vertices([[1.0, 0.0]], [1.0])


def test_a_vertex_set_gives_the_same_certificate_as_its_inequalities():
    mpc = _controller(N=4, M=2)
    A = np.vstack([np.eye(2), -np.eye(2)])
    small = 0.2 * BOX
    a = verify_set(mpc, small, rtol=5e-2, max_simplices=3000)
    b = verify_set(mpc, A=A, b=np.full(4, 0.1), rtol=5e-2, max_simplices=3000)
    assert a.level == pytest.approx(b.level)
    assert [r.upper for r in a.rows] == pytest.approx([r.upper for r in b.rows])


def test_simplices_cover_the_box_and_halve_its_volume():
    lo, hi = np.array([-1.0, -2.0, -1.0]), np.array([2.0, 1.0, 1.0])
    cover = cover_box(lo, hi)
    vol = sum(abs(np.linalg.det(S[:, 1:] - S[:, :1])) for S in cover) / 6
    assert vol == pytest.approx(np.prod(hi - lo))
    assert all(not np.any(S[:, 0]) for S in cover)  # the origin is a vertex of each
    a, b, mid = bisect(cover[0])
    v = abs(np.linalg.det(cover[0][:, 1:] - cover[0][:, :1]))
    assert abs(np.linalg.det(a[:, 1:] - a[:, :1])) == pytest.approx(v / 2)
    parts = split_at_apex(cover[0], 0.3)
    assert sum(abs(np.linalg.det(P[:, 1:] - P[:, :1])) for P in parts) == pytest.approx(v)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"vertices": None}, "either vertices or A and b"),
        ({"vertices": [[0.0, 0.0, 0.0]]}, "vertices"),
        ({"vertices": BOX, "rtol": 2.0}, "rtol"),
        ({"vertices": BOX, "M_eff": 7}, "M_eff"),
    ],
)
def test_bad_input_is_one_clear_error(kwargs, match):
    with pytest.raises(ChmpcError, match=match):
        verify_set(_controller(), **kwargs)


def test_cli_gives_a_witness_on_the_papers_set(tmp_path, capsys):
    from chmpc.cli import main

    rc = main(["certify-set", "paper", "--verified", "-N", "6", "-M", "3", "--out", str(tmp_path)])
    assert rc == 0
    text = capsys.readouterr()
    assert "NO certificate" in text.out + text.err
    assert [p.name for p in tmp_path.iterdir()] == ["verified_set.json"]


# CHMPC_VERIFIED_EXAMPLES=200 for a larger soundness run (4 in CI)
@pytest.mark.parametrize("seed", range(int(os.environ.get("CHMPC_VERIFIED_EXAMPLES", "4"))))
def test_random_problems_never_break_a_guarantee(seed):
    """Soundness on random data: a guarantee is held against every sampled loop and entry."""
    rng = np.random.default_rng(100 + seed)
    N = int(rng.integers(3, 9))
    M = int(rng.integers(1, N))
    mpc = _controller(
        N=N,
        M=M,
        gamma=float(rng.uniform(0.2, 0.9)),
        Q=tuple(rng.uniform(0.3, 3.0, size=2)),
        umax=float(rng.uniform(0.5, 2.0)),
    )
    w = float(rng.uniform(0.1, 0.4))
    cert = verify_set(mpc, w * BOX / 0.5, rtol=2e-2, max_simplices=1000)
    X = np.random.default_rng(seed).uniform(-2, 2, size=(2000, 2))
    for label, ent in _entries(mpc, cert, X).items():
        row = next(r for r in cert.rows if r.label == label)
        if ent.size:
            assert np.nanmax(ent) <= row.upper, label
    if cert.guaranteed:
        for x0 in np.random.default_rng(seed).uniform(-w, w, size=(15, 2)):
            loop = simulate(mpc, x0)
            assert cert.alpha * loop.J <= loop.open_loop_value * (1 + 1e-9) + 1e-12


def test_a_relaxed_cbf_is_refused_with_its_reason():
    from chmpc import RelaxedCBF

    system = double_integrator(1, dt=0.2)
    h = RelaxedCBF(c=[1.0, 0.0], d=1.0, gamma=0.5, name="h", penalty=10.0)
    cons = Constraints(inputs=InputBox([-1.0], [1.0]), barriers=[h])
    mpc = ConstraintHorizonMPC(system, QuadraticCost(Q=[1, 1], R=[1]), cons, N=5, M=2)
    with pytest.raises(ChmpcError, match="relaxed decay rates"):
        verify_set(mpc, BOX)


def test_a_higher_order_cbf_is_verified_without_assuming_h_is_kept():
    from chmpc import HigherOrderCBF, LinearSystem
    from chmpc.certificates.verified.verify import _state_rows

    system = LinearSystem(A=[[1.0, 0.2], [0.0, 1.0]], B=[[0.0], [0.2]])  # Euler: relative degree 2
    h = HigherOrderCBF(c=[1.0, 0.0], d=1.0, gammas=(0.5, 0.5), name="h")
    cons = Constraints(inputs=InputBox([-1.0], [1.0]), barriers=[h])
    mpc = ConstraintHorizonMPC(system, QuadraticCost(Q=[1, 1], R=[1]), cons, N=8, M=3)
    assert _state_rows(mpc.problem, BOX)[0].shape[0] == 0  # h >= 0 is not a domain constraint
    cert = verify_set(mpc, 0.4 * BOX, rtol=5e-2, max_simplices=1500)
    assert cert.guaranteed
    if cert.guaranteed:
        for x0 in np.random.default_rng(3).uniform(-0.2, 0.2, size=(10, 2)):
            loop = simulate(mpc, x0)
            assert cert.alpha * loop.J <= loop.open_loop_value * (1 + 1e-9)


def test_rows_on_a_process_pool_give_the_same_certificate():
    mpc = _controller(N=4, M=2)
    serial = verify_set(mpc, 0.2 * BOX, rtol=5e-2, max_simplices=500)
    pooled = verify_set(mpc, 0.2 * BOX, rtol=5e-2, max_simplices=500, workers=2)
    assert [r.upper for r in pooled.rows] == [r.upper for r in serial.rows]
    assert pooled.alpha == serial.alpha and pooled.candidates == serial.candidates


def _random_system_problem(seed):
    """A random 2-3 state system, full Q, a random CBF, a terminal weight on half of them."""
    from helpers import random_cost, random_system

    import chmpc

    rng = np.random.default_rng(5000 + seed)
    nx = int(rng.integers(2, 4))
    system = random_system(seed, n=nx, m=1, rho=float(rng.uniform(0.7, 1.05)))
    cost = random_cost(seed, nx, 1, terminal=bool(rng.integers(0, 2)))
    c, d = rng.normal(size=nx), float(rng.uniform(0.3, 1.5))
    h = AffineCBF(c=c, d=d, gamma=float(rng.uniform(0.2, 0.9)), name="h")
    cons = Constraints(inputs=InputBox([-1.0], [1.0]), barriers=[h])
    N = int(rng.integers(3, 8))
    mpc = chmpc.ConstraintHorizonMPC(system, cost, cons, N=N, M=int(rng.integers(1, N)))
    w = float(rng.uniform(0.05, 0.3))
    S = w * np.array(np.meshgrid(*[[-1, 1]] * nx)).reshape(nx, -1).T
    return mpc, S, w, nx, c, d


# CHMPC_VERIFIED_SYSTEMS=170 for the soundness run of the closing note (3 in CI: seed 2 is a
# 3-state problem that takes 2,400 simplices; seeds 0 and 1 lie where no constraint is active)
@pytest.mark.parametrize("seed", range(int(os.environ.get("CHMPC_VERIFIED_SYSTEMS", "3"))))
def test_random_systems_never_break_a_guarantee(seed):
    """Random 2-3 state systems, full Q, a random CBF, a terminal weight on half of them."""
    mpc, S, w, nx, c, d = _random_system_problem(seed)
    cert = verify_set(mpc, S, rtol=2e-2, max_simplices=800)
    if cert.witness is not None:
        return
    X = np.random.default_rng(seed).uniform(-1.5, 1.5, size=(3000, nx)) * np.sqrt(cert.level)
    if (S @ c + d >= 0).all():  # then the domains keep h >= 0
        X = X[X @ c + d >= 0]
    B = ValueFunctionEvaluator(mpc).evaluate_many(
        X, sorted({r.n for r in cert.rows} | {r.n + 1 for r in cert.rows if r.kind == "7a"})
    )
    for r in cert.rows:
        V = B.V[B.row(r.n)]
        dom = V <= cert.level
        if r.kind == "7b":
            ent = V[dom] / B.stage[B.row(r.n)][dom] - 1
        else:  # a state of the domain where V_{n+1} is infeasible counts as an infinite entry
            dom &= V > 1e-9 * cert.level
            ent = np.nan_to_num(B.V[B.row(r.n + 1)][dom] / V[dom] - 1, nan=np.inf)
        assert ent.size == 0 or ent.max() <= r.upper, r.label
    if cert.guaranteed:
        for x0 in np.random.default_rng(seed).uniform(-w, w, size=(10, nx)):
            loop = simulate(mpc, x0)
            dec = loop.values[:-1] - loop.values[1:]
            assert cert.alpha * loop.J <= loop.open_loop_value * (1 + 1e-9) + 1e-12
            assert (dec >= cert.alpha * loop.stage_costs[: len(dec)] - 1e-9 * loop.values[0]).all()


# ---------------------------------------------------------------- the explicit-MPC route


def _sampled_entries(mpc, cert, X, level=None):
    """The rows' entries at the states ``X`` of their domains (7a: infeasible V_{n+1} is inf)."""
    ev = ValueFunctionEvaluator(mpc)
    ns = sorted({r.n for r in cert.rows} | {r.n + 1 for r in cert.rows if r.kind == "7a"})
    B = ev.evaluate_many(X, ns)
    level = cert.level if level is None else level
    out = {}
    for r in cert.rows:
        V = B.V[B.row(r.n)]
        dom = V <= level
        if r.kind == "7b":
            out[r.label] = V[dom] / B.stage[B.row(r.n)][dom] - 1
        else:
            dom &= V > 1e-9 * level
            out[r.label] = np.nan_to_num(B.V[B.row(r.n + 1)][dom] / V[dom] - 1, nan=np.inf)
    return out


@pytest.fixture(scope="module")
def explicit_and_simplices():
    mpc = _controller(N=8, M=3)
    a = verify_set(mpc, BOX, rtol=1e-2, route="explicit", M_eff=2)
    b = verify_set(mpc, BOX, rtol=1e-2, route="simplices", M_eff=2, max_simplices=3000)
    return mpc, a, b


def test_explicit_rows_bound_every_sampled_entry(explicit_and_simplices):
    mpc, cert, _ = explicit_and_simplices
    assert [r.route for r in cert.rows] == ["explicit"] * len(cert.rows)
    assert all(r.regions and min(r.regions) >= 1 for r in cert.rows)
    X = np.random.default_rng(7).uniform(-2.5, 2.5, size=(6000, 2))
    X = X[X[:, 0] + 1.0 >= 0]  # the barrier h = x1 + 1 >= 0 is a domain row (S satisfies it)
    for label, ent in _sampled_entries(mpc, cert, X).items():
        row = next(r for r in cert.rows if r.label == label)
        assert ent.size > 100, label
        assert ent.max() <= row.upper, label
        assert row.lower <= row.upper and row.converged, label


def test_explicit_and_simplices_routes_agree(explicit_and_simplices):
    mpc, a, b = explicit_and_simplices
    assert [r.label for r in a.rows] == [r.label for r in b.rows]
    X = np.random.default_rng(8).uniform(-2.5, 2.5, size=(6000, 2))
    ent = _sampled_entries(mpc, a, X[X[:, 0] + 1.0 >= 0])
    for ra, rb in zip(a.rows, b.rows, strict=True):
        assert rb.route == "simplices"
        assert ra.upper <= rb.upper * (1 + 1e-2) + 1e-9, ra.label  # exact per piece: not looser
        assert min(ra.upper, rb.upper) >= ent[ra.label].max(), ra.label
        met = max(ra.lower, rb.lower)  # entries met by either route (the same closed form
        assert min(ra.upper, rb.upper) >= met - 1e-12 * (1 + abs(met)), ra.label  # to rounding)
    assert a.alpha >= b.alpha - 1e-9


def test_explicit_guarantee_holds_on_loops_from_the_set(explicit_and_simplices):
    mpc, cert, _ = explicit_and_simplices
    assert cert.guaranteed
    for x0 in np.vstack([np.random.default_rng(9).uniform(-0.5, 0.5, size=(25, 2)), BOX]):
        loop = simulate(mpc, x0)
        VN = loop.open_loop_value
        assert cert.alpha * loop.J <= VN * (1 + 1e-9)
        dec = loop.values[:-1] - loop.values[1:]
        assert (dec >= cert.alpha * loop.stage_costs[: len(dec)] - 1e-9 * VN).all()


def test_explicit_regions_hold_the_qp_solution_at_random_states():
    """Every state of P lies in a found region whose law is the QP's solution there (DAQP)."""
    from chmpc.certificates.near_origin import UnconstrainedTails
    from chmpc.certificates.verified.critical_regions import explore, polytope_geometry
    from chmpc.certificates.verified.explicit import row_polytope
    from chmpc.certificates.verified.regions import kkt_point
    from chmpc.certificates.verified.tails import TailProgram

    mpc = _controller(N=8, M=3)
    prob = mpc.problem
    n, level = 8, 12.0
    prog = TailProgram(prob.tail(n), level)
    PA, Pb, _ = row_polytope(prog, level, UnconstrainedTails(prob).P[n], None)
    ex = explore(prog, PA, Pb)
    assert ex.covered and len(ex.regions) >= 3
    assert sum(g.volume for g in ex.regions) == pytest.approx(ex.volume_P, rel=1e-8)
    V = polytope_geometry(PA, Pb)[0]
    X = np.random.default_rng(3).uniform(V.min(0), V.max(0), size=(3000, 2))
    X = X[(X @ PA.T <= Pb).all(axis=1)]
    assert len(X) > 500
    for x in X:
        holders = [g for g in ex.regions if g.contains(x, 1e-9)]
        assert holders, x
        p = kkt_point(prog, x)
        assert p is not None
        np.testing.assert_allclose(holders[0].plan(x[None])[0], p.U, atol=1e-6)


def test_a_coverage_failure_falls_back_to_branch_and_bound(monkeypatch):
    from chmpc.certificates.verified import rows

    monkeypatch.setitem(rows.EXPLICIT_REGIONS, "explicit", 1)  # no row's regions fit: no proof
    mpc = _controller(N=8, M=3)
    cert = verify_set(mpc, BOX, rtol=5e-2, route="explicit", M_eff=1, max_simplices=1500)
    assert cert.guaranteed
    fell = [r for r in cert.rows if r.route == "simplices"]
    assert fell, "every row had a single region"
    assert all("explicit route:" in r.notes[0] and "coverage" in r.notes[0] for r in fell)
    text = cert.format()
    assert "simplices" in text and "explicit route:" in text
    assert cert.to_dict()["rows"][0]["route"] in ("explicit", "simplices")


def test_explicit_route_refuses_a_row_that_may_leave_dom_of_the_next_tail():
    """A 7a row whose domain reaches past dom V_{n+1} is not given an explicit bound."""
    mpc = _controller(N=4, M=2)
    cert = verify_set(mpc, BOX, rtol=5e-2, route="explicit", M_eff=2, max_simplices=500)
    row = cert.rows[0]
    assert row.label == "7a n=2" and row.route == "simplices"
    assert "outside dom V_3" in row.notes[0]
    assert row.upper == math.inf and not cert.guaranteed  # branch and bound finds the state
    x = next(n for n in row.notes if "infeasible at x" in n)
    assert "the row is unbounded" in x


def test_papers_certificate_regression_numbers():
    """paper-certificate, S = box 0.03 (the issue): 7b n=3 is the Riccati bound 2.041206."""
    from chmpc.certificates.near_origin import UnconstrainedTails
    from chmpc.certificates.verified.rows import _eig
    from chmpc.scenarios.loader import load_scenario

    S = 0.03 * np.array(np.meshgrid(*[[-1, 1]] * 4)).reshape(4, -1).T
    ctrl = load_scenario("paper-certificate").controller(3, 1)
    cert = verify_set(ctrl, S, rtol=1e-2, route="explicit", max_simplices=300)
    r7a, r7b = cert.rows
    assert (r7a.route, r7b.route) == ("explicit", "explicit")
    assert (r7a.regions, r7b.regions) == ((1, 2), (2,))
    eig = _eig(UnconstrainedTails(ctrl.problem), "7b", 3)[0]
    assert eig == pytest.approx(2.041206, abs=5e-7)
    assert r7b.lower == pytest.approx(eig, rel=1e-12)  # met at a state of the domain
    assert eig <= r7b.upper <= eig * (1 + 3e-6)
    ent = _sampled_entries(ctrl, cert, np.random.default_rng(0).uniform(-0.2, 0.2, (4000, 4)))
    assert 2.0 < ent["7b n=3"].max() <= r7b.upper  # the sampled 2.040894 is below it
    assert ent["7a n=2"].max() <= r7a.upper
    ctrl = load_scenario("paper-certificate").controller(4, 2)
    cert = verify_set(ctrl, S, rtol=1e-2, route="explicit", M_eff=1, max_simplices=300)
    assert [r.regions for r in cert.rows] == [(2, 4), (4,)]  # tails 3, 4 (tail 2 has 1 region)
    assert all(r.converged for r in cert.rows)
    # branch and bound gives alpha = -6.7 at 3,000 simplices per row; the sampled estimate 0.353
    assert cert.guaranteed and cert.alpha == pytest.approx(cert.sampled_alpha, abs=1e-4)
    assert cert.alpha == pytest.approx(0.35298, abs=1e-4)


def test_bad_route_is_one_clear_error(capsys):
    from chmpc.cli import main

    with pytest.raises(ChmpcError, match="route"):
        verify_set(_controller(), BOX, route="regions")
    with pytest.raises(SystemExit):
        main(["certify-set", "paper", "--verified", "--route", "regions"])
    err = capsys.readouterr().err.strip().splitlines()
    assert "--route" in err[-1] and "invalid choice" in err[-1]


def _random_forms(seed, k, singular=False):
    """Forms of lambda on a simplex; ``singular``: B = V'PV of k vertices in k-1 dimensions
    away from the origin (a denominator that is a form of x alone, as under a linear law)."""
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(k + 1, k))
    A = Z.T @ Z + 0.1 * np.eye(k)
    if singular:
        V = rng.normal(size=(k - 1, k))
        V[0] += 6.0  # every vertex has x1 > 0: the origin is not in the simplex
        Y = rng.normal(size=(k - 1, k - 1))
        B = V.T @ (Y.T @ Y + 0.1 * np.eye(k - 1)) @ V
    else:
        Y = rng.normal(size=(k + 1, k))
        B = Y.T @ Y + 0.1 * np.eye(k)
    return A, B


def test_max_ratio_takes_no_false_pairs_of_a_singular_denominator():
    """A denominator form singular up to round-off (a form of x alone on a simplex in k-1
    dimensions) lets eigh(A, B) run and return pairs whose Rayleigh quotient is not their
    eigenvalue; those are refused and the pencil B v = s A v decides (seed 293: eigh(A, B)
    claimed 0.727 at a point of ratio 0.015; the supremum is 0.2478, at a vertex)."""
    import scipy.linalg as sla

    from chmpc.certificates.verified.regions import _RAYLEIGH_RTOL, _consistent, max_ratio_and_point

    A, B = _random_forms(293, 4, True)
    w, vec = sla.eigh(A, B)  # runs, with B's smallest eigenvalue at round-off
    assert not _consistent(A, B, w, vec, _RAYLEIGH_RTOL, 1e-12)
    r, lam = max_ratio_and_point(A, B)
    vertices = np.diag(A) / np.diag(B)
    assert r == pytest.approx(vertices.max(), rel=1e-12)
    assert float(lam @ A @ lam / (lam @ B @ lam)) == pytest.approx(r, rel=1e-12)
    L = np.random.default_rng(0).dirichlet(np.full(4, 0.3), size=20000)
    assert (np.einsum("ij,jk,ik->i", L, A, L) / np.einsum("ij,jk,ik->i", L, B, L)).max() <= r


def test_max_ratio_is_infinite_where_the_denominator_vanishes_on_the_simplex():
    """A denominator of x alone over a simplex that holds the origin vanishes there while the
    numerator does not: the supremum is infinite (the null vector of B has one sign)."""
    from chmpc.certificates.verified.regions import max_ratio_and_point

    V = np.array([[1.0, -1.0, 0.5], [0.5, 0.5, -1.0]])  # vertices around the origin
    B = V.T @ V
    r, lam = max_ratio_and_point(B + 0.1 * np.eye(3), B)
    assert math.isinf(r) and lam is None


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 5), st.booleans())
@example(293, 4, True)  # B singular up to round-off: eigh(A, B) ran and gave false pairs
def test_max_ratio_on_a_simplex_is_exact(seed, k, singular):
    from chmpc.certificates.verified.regions import max_ratio_and_point

    A, B = _random_forms(seed, k, singular)
    r, lam = max_ratio_and_point(A, B)
    L = np.random.default_rng(seed + 1).dirichlet(np.full(k, 0.3), size=4000)
    L = np.vstack([L, np.eye(k)])
    sampled = np.einsum("ij,jk,ik->i", L, A, L) / np.einsum("ij,jk,ik->i", L, B, L)
    assert sampled.max() <= r * (1 + 1e-9)
    assert lam.min() >= 0 and lam.sum() == pytest.approx(1.0)
    assert float(lam @ A @ lam / (lam @ B @ lam)) == pytest.approx(r, rel=1e-9)  # attained


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4), st.floats(0.2, 0.9))
def test_the_sublevel_bound_holds_on_the_cut_simplex(seed, k, frac):
    from chmpc.certificates.verified.regions import max_ratio_and_point
    from chmpc.certificates.verified.sublevel import sublevel_ratio_bound

    A, B = _random_forms(seed, k)
    rng = np.random.default_rng(seed + 2)
    Y = rng.normal(size=(k, k))
    AV = Y.T @ Y + 0.05 * np.eye(k)  # V on the simplex (convex); the cut {V <= c}
    L = rng.dirichlet(np.ones(k), size=6000)
    vals = np.einsum("ij,jk,ik->i", L, AV, L)
    c = float(np.quantile(vals, frac))
    den_min = float(np.linalg.eigvalsh(B)[0]) / k
    ub = sublevel_ratio_bound(A, B, AV - c * np.ones((k, k)), den_min)
    inside = L[vals <= c]
    sampled = np.einsum("ij,jk,ik->i", inside, A, inside) / np.einsum(
        "ij,jk,ik->i", inside, B, inside
    )
    assert sampled.max() <= ub * (1 + 1e-9)
    assert ub <= max_ratio_and_point(A, B)[0] * (1 + 1e-6) + 1e-9 or math.isinf(ub)


# the same family, both routes (CHMPC_VERIFIED_SYSTEMS of them; 3 in CI)
@pytest.mark.parametrize("seed", range(int(os.environ.get("CHMPC_VERIFIED_SYSTEMS", "3"))))
def test_random_systems_routes_agree(seed):
    """explicit <= branch and bound (1 + rtol) where both converge; both >= every sampled entry."""
    mpc, S, _, nx, c, d = _random_system_problem(seed)
    rtol = 2e-2
    a = verify_set(mpc, S, rtol=rtol, route="explicit", M_eff=1, max_simplices=400)
    if a.witness is not None:
        return
    b = verify_set(mpc, S, rtol=rtol, route="simplices", M_eff=1, max_simplices=400)
    X = np.random.default_rng(seed + 1).uniform(-1.5, 1.5, size=(3000, nx)) * np.sqrt(a.level)
    if (S @ c + d >= 0).all():
        X = X[X @ c + d >= 0]
    ent = _sampled_entries(mpc, a, X)
    for ra, rb in zip(a.rows, b.rows, strict=True):
        top = ent[ra.label].max(initial=-np.inf)
        assert ra.upper >= top and rb.upper >= top, ra.label
        # each route's entries met are below the other's bound (to the rounding of the ratio,
        # 1 + the row: both meet the same Riccati closed form, computed two ways)
        assert ra.upper >= rb.lower - 1e-12 * (1 + abs(rb.lower)), ra.label
        assert rb.upper >= ra.lower - 1e-12 * (1 + abs(ra.lower)), ra.label
        if ra.route == "explicit" and ra.converged and rb.converged:  # within rtol of the sup
            assert ra.upper <= rb.upper + rtol * (1 + abs(rb.upper)) + 1e-9, ra.label
