"""``simulate_many``: closed loops from many starts in one call (issue 22, item 1).

Ground truth: a Python loop of ``simulate`` on the same (reset) controller, start by start.
On the lean path the loops run the same code, so states, inputs, costs and statuses must be
equal to the bit; the table's safety fields are compared with ``ClosedLoopResult``'s own.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import chmpc
from chmpc import (
    ConstraintHorizonMPC,
    GaussianNoise,
    InfeasibleError,
    InputRateBox,
    QuadraticCost,
    simulate,
    simulate_many,
)
from chmpc.errors import ConfigurationError
from chmpc.linear.check import CHECK_TOL


def _starts(sc, K=12, seed=3):
    """Starts around the scenario's x0: some converge, some are infeasible at once or later."""
    rng = np.random.default_rng(seed)
    X = np.tile(sc.x0, (K, 1))
    X[:, :2] += rng.uniform(-0.8, 0.8, (K, 2))
    X[0] = sc.x0
    return X


def _loop(ctrl, X, policy="stop", **kw):
    out = []
    for x in X:
        ctrl.reset()
        out.append(simulate(ctrl, x, 400, 1e-9, policy, **kw))
    return out


def _assert_equal(batch, loops, atol=0.0):
    assert len(batch) == len(loops)
    for i, r in enumerate(loops):
        assert batch.status[i] == r.status
        assert batch.T[i] == r.T and batch.converged[i] == r.converged
        assert batch.safe[i] == r.safe
        assert batch.failure_step[i] == (-1 if r.failure is None else r.failure["step"])
        np.testing.assert_allclose(batch.states_of(i), r.states, rtol=0, atol=atol)
        np.testing.assert_allclose(batch.inputs_of(i), r.inputs, rtol=0, atol=atol)
        np.testing.assert_allclose(batch.stage_costs_of(i), r.stage_costs, rtol=0, atol=atol)
        np.testing.assert_allclose(batch.J[i], r.J, rtol=0, atol=atol)
        if r.open_loop_value is None:
            assert np.isnan(batch.V_N0[i])
        else:
            np.testing.assert_allclose(batch.V_N0[i], r.open_loop_value, rtol=0, atol=atol)
        for got, want in (
            (batch.min_barrier[i], r.min_barrier),
            (batch.max_state_violation[i], r.max_state_violation),
        ):
            assert np.isnan(got) if want is None else abs(got - want) <= atol
        assert batch.iterations[i] == int(r.iterations.sum())
        assert batch.solves[i] == r.T + (r.failure is not None)
        assert (batch.solve_seconds[i] > 0) == (r.T > 0)


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
def test_equals_a_loop_of_simulate(paper_scenario, solver):
    sc = paper_scenario
    ctrl = sc.controller(13, 3, solver=solver)
    assert ctrl.closed_loop_stepper() is not None  # the lean path is what is tested
    X = _starts(sc)
    batch = simulate_many(ctrl, X, 400, 1e-9)
    loops = _loop(ctrl, X)
    _assert_equal(batch, loops)
    st = set(batch.status.tolist())
    assert "ok" in st and "infeasible" in st  # a failed start did not stop the others
    assert (batch.failure_step == 0).any()
    assert not batch.safe[batch.failure_step == 0].any()
    # order does not matter: every loop starts from a reset controller
    rev = simulate_many(ctrl, X[::-1], 400, 1e-9)
    np.testing.assert_array_equal(rev.J[::-1], batch.J)
    np.testing.assert_array_equal(rev.states_of(0), batch.states_of(len(X) - 1))


def test_shifted_policy_and_rates(paper_problem, paper_scenario):
    """The non-plain kernel (input rates, u(-1)) and the shifted policy."""
    prob = paper_problem
    m = prob.system.n_u
    cost = QuadraticCost(prob.cost.Q, prob.cost.R, Rdu=np.eye(m))
    ctrl = ConstraintHorizonMPC(
        prob.system,
        cost,
        replace(prob.constraints, input_rates=InputRateBox(-1.5 * np.ones(m), 1.5 * np.ones(m))),
        N=10,
        M=3,
    )
    X = _starts(paper_scenario, K=6, seed=5)
    _assert_equal(simulate_many(ctrl, X, 400, 1e-9, "shifted"), _loop(ctrl, X, "shifted"))


def test_generic_stepper_osqp(paper_scenario):
    """A controller without a lean stepper (OSQP on the sparse QP) gives the same table."""
    ctrl = paper_scenario.controller(6, 3, solver="osqp")
    assert ctrl.closed_loop_stepper() is None
    X = _starts(paper_scenario, K=4, seed=7)
    _assert_equal(simulate_many(ctrl, X, 400, 1e-9), _loop(ctrl, X))


def test_monte_carlo_seeds(paper_scenario):
    """One seed per start: each loop is ``simulate`` with that seed."""
    ctrl = paper_scenario.controller(13, 3)
    X = np.tile(paper_scenario.x0, (3, 1))
    noise = GaussianNoise(std=1e-3 * np.ones(4))
    batch = simulate_many(ctrl, X, 400, 1e-9, disturbance=noise, seeds=[1, 2, 1])
    loops = [
        _loop(ctrl, X[i : i + 1], disturbance=noise, seed=s)[0] for i, s in enumerate([1, 2, 1])
    ]
    _assert_equal(batch, loops)
    assert batch.J[0] == batch.J[2] and batch.J[0] != batch.J[1]
    assert batch.T[0] > 1


def test_table_only_and_errors(paper_scenario):
    ctrl = paper_scenario.controller(6, 3)
    X = _starts(paper_scenario, K=3)
    b = simulate_many(ctrl, X, 400, 1e-9, trajectories=False)
    assert b.states is None and b.T.shape == (3,)
    with pytest.raises(ConfigurationError, match="trajectories"):
        b.states_of(0)
    with pytest.raises(ConfigurationError, match="x0s"):
        simulate_many(ctrl, np.zeros((2, 3)))
    with pytest.raises(ConfigurationError, match=r"x0s\[1\]"):
        simulate_many(ctrl, [[0, 0, 0, 0], [np.nan, 0, 0, 0]])
    with pytest.raises(ConfigurationError, match="seeds"):
        simulate_many(ctrl, X, seeds=[1])
    with pytest.raises(InfeasibleError):
        simulate_many(ctrl, X, 400, 1e-9, "raise")
    assert "ClosedLoopBatch(K=3" in repr(b)
    assert chmpc.ClosedLoopBatch is type(b)


def test_sweep_tasks_use_the_batch_and_match_simulate(paper_scenario, monkeypatch):
    """A map's closed loops run as one simulate_many per task, with simulate's results."""
    import chmpc.studies.worker as worker
    from chmpc.studies import feasibility_map

    calls = []
    real = worker.batch_points
    monkeypatch.setattr(worker, "batch_points", lambda *a: calls.append(len(a[1])) or real(*a))
    fm = feasibility_map("paper", 6, 3, nx=4, max_steps=300, workers=1, chunk=8, progress=False)
    assert calls == [8, 8]
    ctrl = paper_scenario.controller(6, 3)
    by_x0 = {r.x0: r for r in fm.report.results}
    assert len(by_x0) == 16
    for x0, r in by_x0.items():
        ctrl.reset()
        ref = simulate(ctrl, np.array(x0), 300, paper_scenario.tol, "stop")
        assert (r.status, r.T, r.J, r.safe) == (ref.status, ref.T, ref.J, ref.safe)
        assert r.failure_step == (None if ref.failure is None else ref.failure["step"])
        assert r.solves == ref.T + (ref.failure is not None)
        assert r.min_barrier == ref.min_barrier and r.V_N0 == ref.open_loop_value
    st = set(fm.status[(6, 3)].ravel())
    assert "infeasible at start" in st and st & {"ok", "max_steps"}


def test_kept_sweep_controllers_give_the_results_of_fresh_ones(monkeypatch):
    """The worker keeps its controllers across tasks and calls; every result stays the same."""
    import chmpc.studies.worker as worker
    from chmpc.studies import certify_set

    worker._CONTROLLER_CACHE.clear()
    with monkeypatch.context() as mp:  # a fresh controller for every point (one per task)
        mp.setattr(worker, "_keep", lambda *a: None)
        fresh = certify_set("paper-certificate", 8, 4, 6, workers=1, chunk=1, progress=False)
    assert not next(iter(worker._CONTROLLER_CACHE.values()))
    certify_set("paper-certificate", 8, 4, 2, workers=1, progress=False)
    assert len(next(iter(worker._CONTROLLER_CACHE.values()))) == 1  # one setting, one kept
    kept = certify_set("paper-certificate", 8, 4, 6, workers=1, chunk=3, progress=False)
    np.testing.assert_array_equal(fresh.state_beta, kept.state_beta)
    np.testing.assert_array_equal(fresh.state_VN, kept.state_VN)
    assert [r.state_entries for r in fresh.report.results] == [
        r.state_entries for r in kept.report.results
    ]
    assert fresh.alpha == kept.alpha and fresh.sharp_alpha == kept.sharp_alpha


def test_reference_trajectory_loops_each_start_from_the_clock_zero():
    """A previewed trajectory (the kernel's reference slot moves on): every loop from r(0)."""
    from chmpc import Constraints, InputBox, LinearSystem, OutputModel, ReferenceTrajectory

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    sysm = LinearSystem(A, np.array([[0.005], [0.1]]))
    rows = np.sin(0.3 * np.arange(40))[:, None] * 0.5
    ctrl = ConstraintHorizonMPC(
        sysm,
        QuadraticCost(np.eye(2), [[0.1]], Qy=[5.0]),
        Constraints(inputs=InputBox([-1.0], [1.0])),
        N=6,
        outputs=OutputModel([[1.0, 0.0]]),
        reference=ReferenceTrajectory(rows),
    )
    assert ctrl.closed_loop_stepper() is not None
    X = np.array([[0.5, 0.0], [-0.3, 0.2], [0.5, 0.0]])
    batch = simulate_many(ctrl, X, 30, 1e-12)
    loops = []
    for x in X:
        ctrl.reset()
        loops.append(simulate(ctrl, x, 30, 1e-12, "stop"))
    _assert_equal(batch, loops)
    np.testing.assert_array_equal(batch.states_of(0), batch.states_of(2))


# ---------------------------------------------------------------------------------------------
# the deferred solution check (issue 22, item 1): the loop of chmpc.linear.deferred against the
# loop that checks every solution before applying it (DEFERRED_CHECKS off), to the bit
# ---------------------------------------------------------------------------------------------


def _pair(monkeypatch, ctrl, x0, steps, policy="stop"):
    """``simulate`` with the deferred check and with the check per step (each after a reset).

    Also the controller's next solve at ``x0`` after each loop (what the loop left behind:
    the solver's working set, the kernel's vector).
    """
    import chmpc.simulation.closed_loop as cl

    out = []
    for deferred in (True, False):
        with monkeypatch.context() as mp:
            mp.setattr(cl, "DEFERRED_CHECKS", deferred)
            ctrl.reset()
            try:
                res = simulate(ctrl, x0, steps, 1e-9, policy)
            except InfeasibleError as exc:
                res = exc
            kern = ctrl.closed_loop_stepper()
            left = (kern._W.copy(), kern._buf.copy())
            after = ctrl.solve(np.asarray(x0, dtype=float))
        out.append((res, left, after))
    return out


def _assert_identical(a, b):
    """Two loops equal to the bit (every record, the failure, the controller left behind)."""
    (ra, la, sa), (rb, lb, sb) = a, b
    if isinstance(rb, InfeasibleError):
        assert isinstance(ra, InfeasibleError) and str(ra) == str(rb) and ra.step == rb.step
    else:
        assert (ra.status, ra.T, ra.converged) == (rb.status, rb.T, rb.converged)
        assert ra.statuses == rb.statuses
        for f in ("states", "inputs", "stage_costs", "values", "iterations", "barrier_values"):
            np.testing.assert_array_equal(getattr(ra, f), getattr(rb, f), err_msg=f)
        assert ra.soft.keys() == rb.soft.keys()
        for g in rb.soft:
            np.testing.assert_array_equal(ra.soft[g]["slack"], rb.soft[g]["slack"])
            assert ra.soft[g]["max_violation"] == rb.soft[g]["max_violation"]
        assert ra.J == rb.J and ra.open_loop_value == rb.open_loop_value
        assert (ra.failure is None) == (rb.failure is None)
        if rb.failure is not None:
            assert ra.failure["step"] == rb.failure["step"]
            assert ra.failure["status"] == rb.failure["status"]
            np.testing.assert_array_equal(ra.failure["state"], rb.failure["state"])
    for p, q in zip(la, lb, strict=True):
        np.testing.assert_array_equal(p, q)
    assert (sa.status, sa.iterations) == (sb.status, sb.iterations)
    if sb.ok:
        np.testing.assert_array_equal(sa.inputs, sb.inputs)


@pytest.mark.parametrize("name", ["paper", "paper-certificate", "paper-terminal", "tracking"])
@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
def test_deferred_check_equals_the_check_per_step(monkeypatch, name, solver):
    """Builtin scenarios at three (N, M), starts that converge and that are infeasible at once."""
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario(name)
    seen = set()
    for N, M in ((6, 3), (13, 3), (20, 5)):
        ctrl = sc.controller(N, M, solver=solver)
        for x in _starts(sc, K=6, seed=N):
            a, b = _pair(monkeypatch, ctrl, x, 400)
            _assert_identical(a, b)
            seen.add(b[0].status)
    assert "ok" in seen or "max_steps" in seen


@pytest.mark.parametrize("primal_tol", [1e-4, 1e-3])
@pytest.mark.parametrize("policy", ["stop", "raise"])
def test_deferred_check_cuts_the_loop_back_at_the_first_failed_check(
    monkeypatch, paper_scenario, primal_tol, policy
):
    """DAQP with a loose primal tolerance: solutions that fail the check in the middle of a loop.

    The deferred loop ran on past them; it must end where the per-step loop ended (same step,
    status, state, records), raise the same error, and leave the solver as that loop did.
    """
    prob = paper_scenario.controller(13, 3).problem
    ctrl = ConstraintHorizonMPC.from_problem(prob, "daqp", {"primal_tol": primal_tol})
    mid = 0
    for x in _starts(paper_scenario, K=10, seed=11):
        a, b = _pair(monkeypatch, ctrl, x, 400, policy)
        _assert_identical(a, b)
        rb = b[0]
        step = rb.step if isinstance(rb, InfeasibleError) else (rb.failure or {}).get("step", 0)
        status = (
            str(rb.status)
            if isinstance(rb, InfeasibleError)
            else str(rb.failure and rb.failure["status"])
        )
        mid += step > 0 and "constraint_violation" in status
    assert mid >= 2  # not vacuous: loops whose check failed after some applied steps


def _unstable(solver):
    from chmpc import Constraints, InputBox, LinearSystem

    system = LinearSystem([[1.5, 0.0], [0.0, 0.5]], [[1.0], [0.0]])
    cons = Constraints(inputs=InputBox([-0.01], [0.01]))
    return ConstraintHorizonMPC(system, QuadraticCost([1.0, 1.0], [1.0]), cons, N=4, solver=solver)


@pytest.mark.parametrize("solver", ["daqp", "qpmad"])
def test_deferred_check_of_diverging_and_runaway_loops(monkeypatch, solver):
    """A loop beyond the divergence bound stops there (the deferred run went on past it); a
    start whose stage cost is beyond the guard (1e150) ends the deferred run at once, and the
    loop goes on with a check per step (qpmad: DAQP calls that start infeasible)."""
    from chmpc.linear import deferred

    segments = []
    real = deferred._Loop.steps

    def spy(self, k0, tol, check_each, solved=False):
        out = real(self, k0, tol, check_each, solved)
        segments.append((k0, check_each, out))
        return out

    monkeypatch.setattr(deferred._Loop, "steps", spy)
    ctrl = _unstable(solver)
    for x0, steps in (([1.0, 1.0], 300), ([1.0, 1.0], 1000), ([1e80, 1e80], 300)):
        segments.clear()
        a, b = _pair(monkeypatch, ctrl, x0, steps)
        _assert_identical(a, b)
        if x0[0] == 1.0:
            ran_on = segments[0][2][0]  # steps of the deferred run
            assert b[0].status == "diverged" and b[0].T == 57 < ran_on
        elif solver == "qpmad":
            assert b[0].status == "diverged"
            assert [s[:2] for s in segments] == [(0, False), (1, True)]  # guard, then per step
        else:
            assert b[0].status == "infeasible" and b[0].T == 0 and not segments


def test_deferred_check_with_slacks_rates_and_random_problems(monkeypatch, paper_problem):
    """The kernel with parameters (input rates), soft groups (slacks) and random problems."""
    from helpers import random_constrained_problem

    from chmpc import Soft

    prob = paper_problem
    m = prob.system.n_u
    c = prob.constraints
    soft = replace(
        c,
        barriers=tuple(replace(g, soft=Soft(l1=10.0, l2=1.0)) for g in c.barriers),
        input_rates=InputRateBox(-1.5 * np.ones(m), 1.5 * np.ones(m)),
    )
    cost = QuadraticCost(prob.cost.Q, prob.cost.R, Rdu=np.eye(m))
    for solver in ("daqp", "qpmad"):
        ctrl = ConstraintHorizonMPC(prob.system, cost, soft, N=10, M=3, solver=solver)
        assert ctrl.qp.n_var > ctrl.qp.n_inputs  # slacks
        for x in _starts(chmpc.scenarios.loader.load_scenario("paper"), K=4, seed=2):
            a, b = _pair(monkeypatch, ctrl, x, 400)
            _assert_identical(a, b)
            assert b[0].soft
    for seed in range(12):
        rprob, x0 = random_constrained_problem(seed)
        for solver in ("daqp", "qpmad"):
            ctrl = ConstraintHorizonMPC.from_problem(rprob, solver)
            a, b = _pair(monkeypatch, ctrl, x0, 150)
            _assert_identical(a, b)


def test_batch_equals_simulate_on_failing_and_diverging_loops(paper_scenario):
    """simulate_many on the deferred loop: mid-loop check failures, infeasible starts,
    divergence, and soft groups with tracking (the table against a loop of simulate)."""
    from chmpc.scenarios.loader import load_scenario

    prob = paper_scenario.controller(13, 3).problem
    ctrl = ConstraintHorizonMPC.from_problem(prob, "daqp", {"primal_tol": 1e-3})
    X = _starts(paper_scenario, K=10, seed=11)
    batch = simulate_many(ctrl, X, 400, 1e-9)
    _assert_equal(batch, _loop(ctrl, X))
    assert ((batch.status == "solver_failed") & (batch.failure_step > 0)).any()
    ctrl = _unstable("daqp")
    X = np.array([[1.0, 1.0], [0.5, -1.0], [1e80, 1e80]])
    batch = simulate_many(ctrl, X, 1000, 1e-9)
    _assert_equal(batch, _loop(ctrl, X))
    assert (batch.status[:2] == "diverged").all()
    sc = load_scenario("tracking")
    ctrl = sc.controller(13, 3)
    X = _starts(sc, K=6, seed=4)
    _assert_equal(simulate_many(ctrl, X, 400, 1e-9), _loop(ctrl, X))


def test_kept_step_rows_never_change_an_earlier_loops_records(paper_problem, paper_scenario):
    """The kernel keeps its step rows for the next loop: what a loop returned (the values too,
    which a loop with slacks computes when read) stays as a fresh controller gives it."""
    from chmpc import Soft

    prob = paper_problem
    m = prob.system.n_u
    c = prob.constraints
    soft = replace(
        c,
        barriers=tuple(replace(g, soft=Soft(l1=10.0, l2=1.0)) for g in c.barriers),
        input_rates=InputRateBox(-1.5 * np.ones(m), 1.5 * np.ones(m)),
    )
    cost = QuadraticCost(prob.cost.Q, prob.cost.R, Rdu=np.eye(m))

    def make():
        return ConstraintHorizonMPC(prob.system, cost, soft, N=10, M=3, solver="daqp")

    ctrl = make()
    X = _starts(paper_scenario, K=3, seed=9)
    first = simulate(ctrl, X[0], 400, 1e-9, "stop")
    for x in X[1:]:
        ctrl.reset()
        simulate(ctrl, x, 400, 1e-9, "stop")
    fresh = simulate(make(), X[0], 400, 1e-9, "stop")
    assert first.T > 10
    for f in ("values", "states", "inputs", "stage_costs"):
        np.testing.assert_array_equal(getattr(first, f), getattr(fresh, f))


@pytest.mark.parametrize("seed", range(4))
def test_a_sure_pass_of_the_deferred_check_is_a_pass_of_the_check_per_step(seed):
    """Soundness of the bulk decision: recorded step rows moved so that constraint rows sit
    within round-off of the tolerance (both sides, by a few ulps up to 1e-9): every row the
    bulk test calls a sure pass passes the per-step check, and both outcomes occur."""
    from chmpc.linear import deferred
    from chmpc.scenarios.loader import load_scenario

    sc = load_scenario("paper")
    ctrl = sc.controller(13, 3)
    ctrl.reset()
    simulate(ctrl, sc.x0, 400, 1e-9, "stop")
    kern = ctrl.closed_loop_stepper()
    rows = kern._loop_rows[:60].copy()  # the loop's step vectors [1; x; U]
    rng = np.random.default_rng(seed)
    n = kern.n_x
    C = kern._C
    moved = []
    for w in rows:
        j = int(np.argmax(C @ w))  # move U along the gradient of its most active row
        a = C[j, 1 + n :]
        gap = CHECK_TOL - float(C[j] @ w)
        for eps in rng.choice([0.0, 1e-16, -1e-16, 1e-13, -1e-13, 1e-9, -1e-9], size=3):
            v = w.copy()
            v[1 + n :] += (gap + eps) * a / float(a @ a)
            moved.append(v)
    moved = np.array(moved)
    with np.errstate(over="ignore", invalid="ignore"):
        sure = deferred._sure_passes(kern, moved, moved[:, 1 + n :])
    sure = np.ones(len(moved), dtype=bool) if sure is None else sure  # None: all sure
    W = kern._W
    exact = []
    for v in moved:
        W[:] = v
        exact.append(kern._check_loop() == 0)
    exact = np.array(exact)
    assert not (sure & ~exact).any()  # never a sure pass that the per-step check fails
    assert sure.any() and (~sure).any() and (~exact).any()
