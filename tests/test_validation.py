"""Bad input to the Python API: the error type, and a message that names the problem."""

from __future__ import annotations

import numpy as np
import pytest

from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    StatePolytope,
    double_integrator,
    simulate,
)
from chmpc.errors import ChmpcError, ConfigurationError

NAN, INF = float("nan"), float("inf")


@pytest.fixture
def di():
    """A 2-axis double integrator (4 states, 2 inputs)."""
    return double_integrator(2, 0.2)


@pytest.fixture
def cost():
    return QuadraticCost([1.0, 1.0, 1.0, 1.0], [1.0, 1.0])


@pytest.fixture
def mpc(di, cost):
    return ConstraintHorizonMPC(di, cost, Constraints(InputBox([-2, -2], [2, 2])), N=5)


def test_error_hierarchy():
    from chmpc.errors import InfeasibleError, ScenarioError

    assert issubclass(ConfigurationError, ValueError) and issubclass(ConfigurationError, ChmpcError)
    assert issubclass(ScenarioError, ConfigurationError)
    assert issubclass(InfeasibleError, RuntimeError) and not issubclass(InfeasibleError, ValueError)


# ---------------------------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------------------------


def test_A_not_square():
    with pytest.raises(ConfigurationError, match=r"^A: must be square"):
        LinearSystem(np.ones((2, 3)), np.ones((2, 1)))


def test_A_not_a_matrix():
    with pytest.raises(ConfigurationError, match=r"^A: expected a 2-D matrix"):
        LinearSystem(np.ones(3), np.ones((3, 1)))
    with pytest.raises(ConfigurationError, match=r"^A: not a numeric matrix"):
        LinearSystem([[1.0, 2.0], [3.0]], np.ones((2, 1)))


def test_B_rows_mismatch():
    with pytest.raises(ConfigurationError, match=r"^B: expected shape 2x\?, got 3x1"):
        LinearSystem(np.eye(2), np.ones((3, 1)))


def test_B_without_inputs():
    with pytest.raises(ConfigurationError, match=r"^B: .*at least one input"):
        LinearSystem(np.eye(2), np.zeros((2, 0)))


def test_Q_size_mismatch(di):
    with pytest.raises(ConfigurationError, match=r"^Q: is 3x3, the system has 4 states"):
        MPCProblem(di, QuadraticCost(np.eye(3), np.eye(2)), N=3)
    with pytest.raises(ConfigurationError, match=r"^Q: "):
        ConstraintHorizonMPC(di, QuadraticCost([1.0, 1.0], [1.0, 1.0]), N=3)


def test_R_size_mismatch(di):
    with pytest.raises(ConfigurationError, match=r"^R: is 1x1, the system has 2 inputs"):
        MPCProblem(di, QuadraticCost(np.eye(4), [1.0]), N=3)


def test_Q_wrong_shape_matrix():
    with pytest.raises(ConfigurationError, match=r"^Q: "):
        QuadraticCost(np.ones((2, 3)), [1.0])
    with pytest.raises(ConfigurationError, match=r"^P: expected shape 2x2"):
        QuadraticCost(np.eye(2), [1.0], P=np.eye(3))


@pytest.mark.parametrize("Q, R, key", [([1.0, 1.0], [], "R"), ([], [1.0], "Q")])
def test_empty_weights_are_named(Q, R, key):
    with pytest.raises(ConfigurationError, match=rf"^{key}: the weight is empty"):
        QuadraticCost(Q, R)


def test_cbf_vector_wrong_length(di, cost):
    cons = Constraints(barriers=(AffineCBF([1.0, 0.0, 0.0], 0.5, 0.5, name="h1"),))
    with pytest.raises(ConfigurationError, match=r"^h1\.c: has length 3, the system has 4 states"):
        ConstraintHorizonMPC(di, cost, cons, N=3)


def test_state_polytope_wrong_columns(di, cost):
    cons = Constraints(state_polytopes=(StatePolytope(np.ones((2, 3)), [1.0, 1.0], name="vel"),))
    with pytest.raises(ConfigurationError, match=r"^vel\.H: has 3 columns"):
        MPCProblem(di, cost, cons, N=3)
    with pytest.raises(ConfigurationError, match=r"^vel\.h: expected length 2, got length 3"):
        StatePolytope(np.ones((2, 4)), [1.0, 1.0, 1.0], name="vel")


def test_input_box_wrong_length(di, cost):
    with pytest.raises(ConfigurationError, match=r"^inputs: bounds have length 3"):
        MPCProblem(di, cost, Constraints(InputBox([-1, -1, -1], [1, 1, 1])), N=3)
    with pytest.raises(ConfigurationError, match=r"^inputs\.upper: expected length 2"):
        InputBox([-1, -1], [1, 1, 1])


def test_input_box_lower_above_upper():
    with pytest.raises(ConfigurationError, match=r"lower\[1\] = 2\.0 exceeds upper\[1\] = 1\.0"):
        InputBox([0.0, 2.0], [1.0, 1.0])


def test_x0_wrong_length(mpc):
    with pytest.raises(ConfigurationError, match=r"^x: expected length 4, got length 3"):
        mpc.solve([1.0, 2.0, 3.0])
    with pytest.raises(ConfigurationError, match=r"^x0: expected length 4, got length 5"):
        simulate(mpc, np.zeros(5))
    with pytest.raises(ConfigurationError, match=r"^x0: expected a vector"):
        simulate(mpc, np.zeros((2, 2)))


# ---------------------------------------------------------------------------------------------
# NaN / inf
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
@pytest.mark.parametrize("which", ["A", "B"])
def test_nonfinite_system_matrices(which, bad):
    A, B = np.eye(2), np.ones((2, 1))
    (A if which == "A" else B)[0, 0] = bad
    word = "NaN" if np.isnan(bad) else "inf"
    with pytest.raises(ConfigurationError, match=rf"^{which}: contains {word}"):
        LinearSystem(A, B)


@pytest.mark.parametrize("bad", [NAN, INF])
@pytest.mark.parametrize("which", ["Q", "R", "P"])
@pytest.mark.parametrize("form", ["diagonal", "matrix"])
def test_nonfinite_weights(which, bad, form):
    w = {"Q": np.eye(2), "R": np.eye(1), "P": np.eye(2)}
    w[which] = w[which].copy()
    w[which][0, 0] = bad
    if form == "diagonal":
        w = {k: np.diag(v) for k, v in w.items()}
    word = "NaN" if np.isnan(bad) else "inf"
    with pytest.raises(ConfigurationError, match=rf"^{which}: contains {word}"):
        QuadraticCost(w["Q"], w["R"], w["P"])


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_nonfinite_x0(mpc, bad):
    word = "NaN" if np.isnan(bad) else "inf"
    x = [0.0, bad, 0.0, 0.0]
    with pytest.raises(ConfigurationError, match=rf"^x: contains {word}"):
        mpc.solve(x)
    with pytest.raises(ConfigurationError, match=rf"^x0: contains {word}"):
        simulate(mpc, x)


@pytest.mark.parametrize(
    "x",
    [[0.0, NAN, 0.0, 0.0], [INF, 0.0, 0.0, 0.0], [INF, -INF, 0.0, 0.0], [1e308, 1e308, 0.0, NAN]],
    ids=["nan", "inf", "inf-inf", "overflow-nan"],
)
@pytest.mark.filterwarnings("ignore:(overflow|invalid value) encountered:RuntimeWarning")
def test_nonfinite_x0_as_float_array(mpc, x):
    """The same checks for a float64 ndarray (the form a closed loop passes on)."""
    with pytest.raises(ConfigurationError, match=r"^x: contains (NaN|inf)"):
        mpc.solve(np.array(x, dtype=np.float64))
    with pytest.raises(ConfigurationError, match=r"^x0: contains (NaN|inf)"):
        simulate(mpc, np.array(x, dtype=np.float64))


# Regression: the fast path of check_state summed with numpy, which printed a RuntimeWarning
# (invalid value / overflow in reduce) before the fallback raised the right error.
# Issue 13: a state beyond 1e100 (e.g. x0 = 1e308) is an error, not overflow warnings later.
@pytest.mark.parametrize("n", [4, 70], ids=["small", "large"])  # both fast paths
@pytest.mark.parametrize(
    ("head", "error"),
    [
        ([INF, -INF], r"^x: contains (NaN|inf)"),
        ([1e308, 1e308], r"^x: an entry of magnitude 1e\+308 is beyond 1e\+100"),
        ([1e308, 1e308, NAN], r"^x: contains (NaN|inf)"),
        ([1e100, -1e100], None),
        ([0.0, 1.0, NAN], r"^x: contains NaN"),  # NaN after the first entry (min/max skip it)
        ([-1.1e100], r"^x: an entry of magnitude 1.1e\+100"),
    ],
    ids=["inf-inf", "overflow", "overflow-nan", "at-the-bound", "late-nan", "negative"],
)
def test_check_state_is_warning_free(n, head, error):
    import warnings

    system = LinearSystem(np.eye(n), np.ones((n, 1)))
    x = np.zeros(n)
    x[: len(head)] = head
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if error is None:
            np.testing.assert_array_equal(system.check_state(x, "x"), x)
        else:
            with pytest.raises(ConfigurationError, match=error):
                system.check_state(x, "x")


def test_state_is_not_aliased(mpc):
    """solve/simulate do not keep or modify the caller's array."""
    x = np.array([1.0, 0.5, 0.0, 0.0])
    keep = x.copy()
    res = simulate(mpc, x, max_steps=3)
    np.testing.assert_array_equal(x, keep)
    np.testing.assert_array_equal(res.states[0], keep)
    x[0] = 99.0
    assert res.states[0, 0] == 1.0


def test_nonfinite_constraint_data():
    with pytest.raises(ConfigurationError, match=r"^h\.c: contains NaN"):
        AffineCBF([NAN, 0.0], 0.0, 0.5)
    with pytest.raises(ConfigurationError, match=r"^h\.d: must be finite"):
        AffineCBF([1.0, 0.0], INF, 0.5)
    with pytest.raises(ConfigurationError, match=r"^poly\.h: contains inf"):
        StatePolytope([[1.0, 0.0]], [INF], name="poly")
    with pytest.raises(ConfigurationError, match=r"^inputs\.lower: contains NaN"):
        InputBox([NAN], [1.0])
    # infinite input bounds are allowed (an unbounded component)
    assert InputBox([-INF], [INF]).n_u == 1


# ---------------------------------------------------------------------------------------------
# definiteness and symmetry
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "Q",
    [[1.0, -1.0], [[1.0, 2.0], [2.0, 1.0]], [[-1e-3, 0.0], [0.0, 1.0]]],
    ids=["diag", "full", "small"],
)
def test_Q_not_psd(Q):
    with pytest.raises(ConfigurationError, match=r"^Q: must be positive semidefinite"):
        QuadraticCost(Q, [1.0])


def test_Q_psd_singular_is_fine():
    QuadraticCost([1.0, 0.0], [1.0])  # PSD, not PD: allowed


def test_Q_not_symmetric():
    with pytest.raises(ConfigurationError, match=r"^Q: must be symmetric"):
        QuadraticCost([[1.0, 0.5], [0.0, 1.0]], [1.0])


def test_P_not_psd_or_not_symmetric():
    with pytest.raises(ConfigurationError, match=r"^P: must be positive semidefinite"):
        QuadraticCost(np.eye(2), [1.0], P=-np.eye(2))
    with pytest.raises(ConfigurationError, match=r"^P: must be symmetric"):
        QuadraticCost(np.eye(2), [1.0], P=[[1.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize("R", [[0.0], [-1.0], [[1.0, 0.0], [0.0, 0.0]], [[1.0, 2.0], [2.0, 1.0]]])
def test_R_not_pd(R):
    with pytest.raises(ConfigurationError, match=r"^R: must be positive definite"):
        QuadraticCost([1.0], R)


def test_R_not_symmetric():
    with pytest.raises(ConfigurationError, match=r"^R: must be symmetric"):
        QuadraticCost([1.0], [[1.0, 0.3], [0.0, 1.0]])


# Regression: QuadraticCost used to call np.asarray(Q, dtype=float) before any validation, so
# a non-numeric or ragged weight raised numpy's plain ValueError, which does not name Q.
@pytest.mark.parametrize("Q", ["abc", [[1.0, 0.0], [0.0]]], ids=["string", "ragged"])
def test_Q_not_numeric(Q):
    with pytest.raises(ConfigurationError, match=r"^Q: "):
        QuadraticCost(Q, [1.0])


@pytest.mark.parametrize("which", ["R", "P"])
def test_R_or_P_not_numeric(which):
    ragged = [[1.0, 0.0], [0.0]]
    kwargs = {"Q": [1.0, 1.0], "R": [1.0], "P": None, which: ragged}
    with pytest.raises(ConfigurationError, match=rf"^{which}: not a numeric matrix"):
        QuadraticCost(**kwargs)


# ---------------------------------------------------------------------------------------------
# gamma, horizons
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("gamma", [0.0, -0.5, 1.5, 1.0 + 1e-12])
def test_gamma_outside_unit_interval(gamma):
    with pytest.raises(ConfigurationError, match=r"^h1\.gamma: must satisfy 0 < gamma <= 1"):
        AffineCBF([1.0, 0.0], 0.5, gamma, name="h1")


@pytest.mark.parametrize("gamma", [NAN, INF, "high", None, True])
def test_gamma_not_a_number(gamma):
    with pytest.raises(ConfigurationError, match=r"^h\.gamma: "):
        AffineCBF([1.0, 0.0], 0.5, gamma)


def test_gamma_one_is_allowed():
    assert AffineCBF([1.0, 0.0], 0.5, 1.0).gamma == 1.0


@pytest.mark.parametrize(("N", "M"), [(3, 4), (1, 2), (5, -1), (5, -5)])
def test_M_out_of_range(di, cost, N, M):
    with pytest.raises(
        ConfigurationError,
        match=rf"^M: the constraint horizon must satisfy 0 <= M <= N = {N}, got {M}",
    ):
        ConstraintHorizonMPC(di, cost, N=N, M=M)


@pytest.mark.parametrize("N", [0, -3])
def test_N_below_one(di, cost, N):
    with pytest.raises(ConfigurationError, match=rf"^N: must be >= 1, got {N}"):
        MPCProblem(di, cost, N=N)


@pytest.mark.parametrize("N", [2.5, "3", True, None, [3]])
def test_N_not_an_integer(di, cost, N):
    with pytest.raises(ConfigurationError, match=r"^N: expected an integer"):
        ConstraintHorizonMPC(di, cost, N=N)


@pytest.mark.parametrize("M", [1.5, "2", False])
def test_M_not_an_integer(di, cost, M):
    with pytest.raises(ConfigurationError, match=r"^M: expected an integer"):
        MPCProblem(di, cost, N=3, M=M)


def test_numpy_ints_are_accepted_and_floats_refused_as_in_scenario_files(di, cost):
    p = MPCProblem(di, cost, N=np.int64(4), M=2)
    assert (p.N, p.M) == (4, 2) and isinstance(p.N, int) and isinstance(p.M, int)
    with pytest.raises(ConfigurationError, match=r"^M: expected an integer, got 2.0"):
        MPCProblem(di, cost, N=4, M=2.0)  # horizon.M = 2.0 is refused in a TOML file too


@pytest.mark.parametrize("horizon", [-1, 1.5])
def test_group_horizon_invalid(horizon):
    with pytest.raises(ConfigurationError, match=r"^wall\.horizon: "):
        StatePolytope([[1.0, 0.0]], [1.0], horizon=horizon, name="wall")


def test_group_horizon_beyond_N(di, cost):
    cons = Constraints(barriers=(AffineCBF([1.0, 0, 0, 0], 1.0, 0.5, horizon=6, name="hb"),))
    with pytest.raises(
        ConfigurationError, match=r"^hb\.horizon: must satisfy 0 <= horizon <= N = 5, got 6"
    ):
        MPCProblem(di, cost, cons, N=5, M=2)


def test_wrong_object_types(di, cost):
    with pytest.raises(ConfigurationError, match=r"^system: expected LinearSystem"):
        MPCProblem("sys", cost)
    with pytest.raises(ConfigurationError, match=r"^cost: expected QuadraticCost"):
        MPCProblem(di, {"Q": 1})
    with pytest.raises(ConfigurationError, match=r"^constraints: expected Constraints"):
        MPCProblem(di, cost, constraints=[1])
    with pytest.raises(
        ConfigurationError, match=r"^barriers: expected AffineCBF, got StatePolytope"
    ):
        Constraints(barriers=(StatePolytope([[1.0]], [1.0]),))
    with pytest.raises(ConfigurationError, match=r"^problem: expected MPCProblem"):
        ConstraintHorizonMPC.from_problem("p")


def test_dt_not_positive():
    with pytest.raises(ConfigurationError, match=r"^dt: must be positive"):
        LinearSystem(np.eye(1), np.eye(1), dt=0.0)
    with pytest.raises(ConfigurationError, match=r"^dt: must be positive"):
        LinearSystem.from_continuous(np.eye(1), np.eye(1), -0.1)
    with pytest.raises(ConfigurationError, match=r"^dt: "):
        double_integrator(2, dt=float("nan"))


# ---------------------------------------------------------------------------------------------
# solvers and closed-loop arguments
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["gurobi", "DAQP", ""])
def test_unknown_solver(di, cost, solver):
    with pytest.raises(
        ConfigurationError, match=r"^solver: unknown solver .*choose from daqp, osqp, piqp, qpmad"
    ):
        ConstraintHorizonMPC(di, cost, N=3, solver=solver)


def test_solver_none_is_chmpcs_choice(di, cost):
    """Issue 13: solver=None lets chmpc choose (DAQP on the condensed QP for short horizons)."""
    mpc = ConstraintHorizonMPC(di, cost, N=3, solver=None)
    assert (mpc.solver, mpc.solver_note) == ("daqp", "")


# Regression: an unhashable solver name used to raise TypeError from the `in SOLVERS` test.
def test_unknown_solver_unhashable(di, cost):
    with pytest.raises(ConfigurationError, match=r"^solver: "):
        ConstraintHorizonMPC(di, cost, N=3, solver=["daqp"])


@pytest.mark.parametrize(
    ("solver", "option"), [("daqp", "eps_abs"), ("qpmad", "primal_tol"), ("osqp", "tolerance")]
)
def test_unknown_solver_option(di, cost, solver, option):
    box = Constraints(InputBox([-1, -1], [1, 1]))
    with pytest.raises(
        ConfigurationError,
        match=rf"^solver_options: unknown option\(s\) {option} for solver '{solver}'",
    ):
        ConstraintHorizonMPC(di, cost, box, N=3, solver=solver, solver_options={option: 1e-6})


def test_known_solver_options_are_used(di, cost):
    """A known option reaches the solver (an iteration limit of 1 stops osqp)."""
    box = Constraints(InputBox([-1, -1], [1, 1]))
    mpc = ConstraintHorizonMPC(
        di, cost, box, N=5, solver="osqp", solver_options={"max_iter": 1, "polishing": False}
    )
    sol = mpc.solve([5.0, 5.0, 0.0, 0.0])
    assert not sol.ok and sol.u is None and str(sol.status) == "max_iter"


# Regression: option values used to be unchecked; a wrong type reached the solver library and
# raised its own TypeError / ValueError, which does not name the option.
@pytest.mark.parametrize(
    ("solver", "option"), [("daqp", "iter_limit"), ("qpmad", "tolerance"), ("osqp", "eps_abs")]
)
def test_solver_option_of_wrong_type(di, cost, solver, option):
    box = Constraints(InputBox([-1, -1], [1, 1]))
    with pytest.raises(ConfigurationError, match=option):
        ConstraintHorizonMPC(di, cost, box, N=3, solver=solver, solver_options={option: "x"})


@pytest.mark.parametrize(
    ("solver", "options", "pattern"),
    [
        ("osqp", {"eps_abs": True}, r"^solver_options\.eps_abs: expected a number, got a bool"),
        ("osqp", {"max_iter": 2.5}, r"^solver_options\.max_iter: expected an integer"),
        ("osqp", {"max_iter": 0}, r"^solver_options\.max_iter: must be >= 1"),
        ("osqp", {"alpha": 2.0}, r"^solver_options\.alpha: must be < 2"),
        ("osqp", {"rho": 0.0}, r"^solver_options\.rho: must be > 0"),
        ("osqp", {"polishing": "yes"}, r"^solver_options\.polishing: expected a boolean"),
        ("daqp", {"primal_tol": -1e-9}, r"^solver_options\.primal_tol: must be >= 0"),
        ("daqp", {"iter_limit": True}, r"^solver_options\.iter_limit: expected an integer"),
        ("qpmad", {"tolerance": 0.0}, r"^solver_options\.tolerance: must be > 0"),
        ("qpmad", {"max_iter": NAN}, r"^solver_options\.max_iter: expected an integer"),
    ],
)
def test_solver_option_value_checked(di, cost, solver, options, pattern):
    box = Constraints(InputBox([-1, -1], [1, 1]))
    with pytest.raises(ConfigurationError, match=pattern):
        ConstraintHorizonMPC(di, cost, box, N=3, solver=solver, solver_options=options)


def test_solver_option_values_are_converted(di, cost):
    box = Constraints(InputBox([-1, -1], [1, 1]))
    opts = {"eps_abs": 0, "max_iter": np.int64(5000), "polishing": 1, "adaptive_rho": False}
    mpc = ConstraintHorizonMPC(di, cost, box, N=3, solver="osqp", solver_options=opts)
    used = mpc._backend.options
    assert used["eps_abs"] == 0.0 and isinstance(used["eps_abs"], float)
    assert used["max_iter"] == 5000 and isinstance(used["max_iter"], int)
    assert used["polishing"] is True and used["adaptive_rho"] == 0
    mpc = ConstraintHorizonMPC(di, cost, box, N=3, solver="daqp", solver_options={"eps_prox": 0})
    assert mpc.solve([1.0, 0.0, 0.0, 0.0]).ok


def test_make_backend_unhashable_name(di, cost):
    from chmpc.linear.backends.registry import make_backend

    with pytest.raises(ConfigurationError, match=r"^solver: unknown solver \['daqp'\]"):
        make_backend(["daqp"], MPCProblem(di, cost, None, 3))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"max_steps": 0}, r"^max_steps: must be >= 1"),
        ({"max_steps": 2.5}, r"^max_steps: expected an integer"),
        ({"tol": 0.0}, r"^tol: must be positive"),
        ({"tol": -1.0}, r"^tol: must be positive"),
        ({"tol": NAN}, r"^tol: must be finite"),
        ({"on_infeasible": "ignore"}, r"^on_infeasible: unknown policy 'ignore'"),
    ],
)
def test_bad_simulate_arguments(mpc, kwargs, pattern):
    with pytest.raises(ConfigurationError, match=pattern):
        simulate(mpc, [1.0, 0.0, 0.0, 0.0], **kwargs)


# ---------------------------------------------------------------------------------------------
# the API is as strict as the scenario files (issue 19, item 7: each of these was accepted or
# raised a raw exception)
# ---------------------------------------------------------------------------------------------

_H1 = dict(c=[1.0, 0.0], d=1.0, gamma=0.5)
API_CASES = [
    (
        lambda: Constraints(barriers=[AffineCBF(**_H1, name="h1"), AffineCBF(**_H1, name="h1")]),
        r"^h1: two constraint groups have this name",
    ),
    (
        lambda: Constraints(
            state_polytopes=[StatePolytope([[1.0, 0.0]], [1.0], name="h1")],
            barriers=[AffineCBF(**_H1, name="h1")],
        ),
        r"^h1: two constraint groups have this name",
    ),
    (
        lambda: LinearSystem(np.eye(2), [[0.0], [1.0]], state_names=["p", "p"]),
        r"^state_names: the name 'p' appears twice",
    ),
    (lambda: AffineCBF(**_H1, name=5), r"^AffineCBF\.name: expected a non-empty string, got 5"),
    (lambda: AffineCBF(**_H1, name=None), r"^AffineCBF\.name: expected a non-empty string"),
    (
        lambda: StatePolytope([[1.0, 0.0]], [1.0], name=["a"]),
        r"^StatePolytope\.name: expected a non-empty string",
    ),
    (lambda: AffineCBF([1.0, 0.0], 1.0, "0.5"), r"^h\.gamma: expected a number, got the string"),
    (lambda: InputBox([], []), r"^inputs\.lower: is empty"),
    (
        lambda: Constraints(barriers=AffineCBF(**_H1, name="h1")),
        r"^barriers: expected a sequence of AffineCBF, got one AffineCBF",
    ),
    (lambda: Constraints(barriers=3), r"^barriers: expected a sequence of AffineCBF, got int"),
]


@pytest.mark.parametrize(("make", "message"), API_CASES)
def test_the_api_refuses_what_a_scenario_file_refuses(make, message):
    with pytest.raises(ConfigurationError, match=message):
        make()


def test_tol_and_solver_options_of_the_wrong_type(di, cost):
    box = Constraints(InputBox([-1, -1], [1, 1]))
    with pytest.raises(ConfigurationError, match=r"^solver_options: expected a table"):
        ConstraintHorizonMPC(di, cost, box, N=3, solver_options=[1])
    mpc = ConstraintHorizonMPC(di, cost, box, N=3)
    with pytest.raises(ConfigurationError, match=r"^tol: expected a number, got the string"):
        simulate(mpc, [1.0, 0.0, 0.0, 0.0], tol="1e-9")


def test_groups_left_with_their_default_name_are_numbered():
    c = Constraints(barriers=[AffineCBF(**_H1), AffineCBF(**_H1)])
    assert [b.name for b in c.barriers] == ["h1", "h2"]  # not two CSV columns named h
