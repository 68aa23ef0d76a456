"""The long-horizon solver PIQP on the sparse QP (issue 22, item 4).

Ground truths: the Riccati recursion of the unconstrained LQ problem (an input box that never
binds), DAQP on the condensed QP (the same problem at a short horizon), and an infeasible
start (a state outside what the CBF condition allows).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import lq_riccati, rel_err

from chmpc import ConstraintHorizonMPC, Constraints, InputBox, LinearSystem, QuadraticCost
from chmpc.control.status import SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear import sizes


def test_long_horizon_default_is_piqp_and_matches_riccati():
    """N = 3000 (beyond the condensed limit): the default solver, V_N and u(0) of Riccati."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    Q, R = np.diag([1.0, 0.5]), np.array([[0.2]])
    cons = Constraints(inputs=InputBox([-50.0], [50.0]))  # never active from this start
    ctrl = ConstraintHorizonMPC(LinearSystem(A, B), QuadraticCost(Q, R), cons, N=3000)
    assert ctrl.solver == sizes.LONG_HORIZON_SOLVER == "piqp" and "piqp" in ctrl.solver_note
    x0 = np.array([1.0, -0.5])
    sol = ctrl.solve(x0)
    V, u0 = lq_riccati(A, B, Q, R, 3000, x0)
    assert sol.status is SolveStatus.OPTIMAL
    assert rel_err(sol.value, V) <= 1e-7
    np.testing.assert_allclose(sol.u, u0, atol=1e-6)


def test_piqp_equals_daqp_and_reports_infeasibility(paper_scenario):
    sc = paper_scenario
    d, p = sc.controller(30, 5, "daqp"), sc.controller(30, 5, "piqp")
    for x in (sc.x0, sc.x0 * 0.5, np.array([0.3, -0.2, 0.1, 0.0])):
        a, b = d.solve(x), p.solve(x)
        assert a.ok and b.ok
        assert rel_err(b.value, a.value) <= 1e-7
        np.testing.assert_allclose(b.inputs, a.inputs, atol=1e-5)
    bad = np.array([-1.5, 0.4, -0.45, 0.65])  # infeasible at once for daqp
    assert d.solve(bad).status is SolveStatus.INFEASIBLE
    assert p.solve(bad).status is SolveStatus.INFEASIBLE
    assert p.solve(sc.x0).ok  # no state left behind by the failed solve


def test_piqp_options_are_checked(paper_scenario):
    with pytest.raises(ConfigurationError, match="eps_abs"):
        paper_scenario.controller(10, 5, "piqp", {"eps_abs": -1.0})
    with pytest.raises(ConfigurationError, match="unknown option"):
        paper_scenario.controller(10, 5, "piqp", {"rho": 1.0})
    c = paper_scenario.controller(10, 5, "piqp", {"eps_abs": 1e-9, "max_iter": 200})
    assert c.solve(paper_scenario.x0).ok
