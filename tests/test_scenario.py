"""TOML scenarios: the built-in paper scenario, loading files, and every kind of bad file."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import paper_barriers, paper_speed, rel_err

import chmpc
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.scenarios.builtin import builtin_scenarios
from chmpc.scenarios.loader import load_scenario
from chmpc.scenarios.toml_scenario import Scenario

TINY = """\
name = "tiny"
description = "a one-axis double integrator"

[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
dt = 0.1

[cost]
Q = [1.0, 1.0]
R = [1.0]

[inputs]
lower = [-1.0]
upper = [1.0]

[[state_constraints]]
name = "speed"
H = [[0.0, 1.0], [0.0, -1.0]]
h = [1.0, 1.0]

[[barriers]]
name = "wall"
c = [1.0, 0.0]
d = 1.0
gamma = 0.5

[horizon]
N = 10
M = 3

[simulation]
x0 = [0.5, 0.0]
max_steps = 300
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def edit(old, new, text=TINY):
    assert old in text, old
    return text.replace(old, new, 1)


# ---------------------------------------------------------------------------------------------
# the built-in paper scenario is the paper's example
# ---------------------------------------------------------------------------------------------


def test_builtin_list_contains_paper():
    names = builtin_scenarios()
    assert "paper" in names and isinstance(names["paper"], str)


def test_paper_scenario_is_the_papers_example(paper_scenario, rng):
    sc = paper_scenario
    assert isinstance(sc, Scenario) and sc.source == "builtin:paper"
    p = sc.problem
    dt = 0.2
    A = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    B = np.array([[dt**2 / 2, 0], [0, dt**2 / 2], [dt, 0], [0, dt]])
    np.testing.assert_allclose(p.system.A, A, atol=1e-14)
    np.testing.assert_allclose(p.system.B, B, atol=1e-15)
    assert p.system.dt == dt
    np.testing.assert_array_equal(sc.x0, [-0.8, 0.6, -0.45, 0.65])
    np.testing.assert_array_equal(p.cost.Q, np.eye(4))
    np.testing.assert_array_equal(p.cost.R, 10 * np.eye(2))
    assert p.cost.P is None
    c = p.constraints
    np.testing.assert_array_equal(c.inputs.lower, [-2, -2])
    np.testing.assert_array_equal(c.inputs.upper, [2, 2])
    assert [b.name for b in c.barriers] == ["h1", "h2"]
    assert all(b.gamma == 0.8 for b in c.barriers)
    # the sets agree with the paper's formulas at random points
    X = rng.uniform(-3, 3, size=(2000, 4))
    np.testing.assert_allclose(c.barrier_values(X), paper_barriers(X), atol=1e-12)
    inside = c.state_violation(X) <= 0
    np.testing.assert_array_equal(inside, paper_speed(X) <= 2)
    assert (p.N, p.M) == (20, 5)
    assert sc.state_names == ("px", "py", "vx", "vy") and sc.input_names == ("ax", "ay")
    assert sc.on_infeasible == "raise" and sc.solver == "daqp"


def test_scenario_controller_and_overrides(paper_scenario):
    ctrl = paper_scenario.controller(N=6, M=2, solver="osqp")
    assert (ctrl.N, ctrl.M, ctrl.solver) == (6, 2, "osqp")
    # M defaults to the file's M, capped at N
    assert paper_scenario.controller(N=3).M == 3
    assert paper_scenario.controller(N=12).M == 5
    assert paper_scenario.controller().N == 20
    res = paper_scenario.simulate(13, 3, max_steps=7)
    assert res.T == 7 and res.status == "max_steps"
    direct = chmpc.simulate(paper_scenario.controller(13, 3), paper_scenario.x0, max_steps=7)
    np.testing.assert_array_equal(res.states, direct.states)


# ---------------------------------------------------------------------------------------------
# loading files
# ---------------------------------------------------------------------------------------------


def test_load_file(tmp_path):
    path = write(tmp_path, TINY)
    for spec in (path, str(path)):
        sc = load_scenario(spec)
        assert sc.name == "tiny" and sc.source == str(path)
        assert (sc.problem.N, sc.problem.M) == (10, 3)
        np.testing.assert_array_equal(sc.system.A, [[1.0, 0.1], [0.0, 1.0]])
        assert sc.problem.horizons == (3, 3)
        assert sc.max_steps == 300 and sc.state_names == ("x1", "x2")
    res = sc.simulate()
    assert res.status == "ok"
    # and the loaded problem is the one written in the file
    mpc = chmpc.ConstraintHorizonMPC(
        chmpc.LinearSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]]),
        chmpc.QuadraticCost([1.0, 1.0], [1.0]),
        chmpc.Constraints(
            chmpc.InputBox([-1.0], [1.0]),
            state_polytopes=(chmpc.StatePolytope([[0.0, 1.0], [0.0, -1.0]], [1.0, 1.0]),),
            barriers=(chmpc.AffineCBF([1.0, 0.0], 1.0, 0.5),),
        ),
        N=10,
        M=3,
    )
    assert rel_err(chmpc.simulate(mpc, [0.5, 0.0], max_steps=300).J, res.J) <= 1e-12


def test_load_continuous_time_file(tmp_path):
    text = edit(
        "A = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]",
        "Ac = [[0.0, 1.0], [0.0, 0.0]]\nBc = [[0.0], [1.0]]",
    )
    sc = load_scenario(write(tmp_path, text))
    np.testing.assert_allclose(sc.system.A, [[1.0, 0.1], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(sc.system.B, [[0.005], [0.1]], atol=1e-15)


def test_load_group_horizons_and_defaults(tmp_path):
    text = edit("gamma = 0.5", "gamma = 0.5\nhorizon = 7")
    text = edit("[simulation]\nx0 = [0.5, 0.0]\nmax_steps = 300\n", "", text)
    text = edit("M = 3\n", "", text)
    sc = load_scenario(write(tmp_path, text))
    assert sc.problem.M == 10 and sc.problem.horizons == (10, 7)
    assert sc.x0 is None and sc.max_steps == 200
    with pytest.raises(ConfigurationError, match="x0"):
        sc.simulate()


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"file not found: .*nope\.toml"):
        load_scenario(tmp_path / "nope.toml")


def test_unknown_builtin_name():
    with pytest.raises(ScenarioError, match=r"no built-in scenario of that name.*paper"):
        load_scenario("no-such-scenario")


def test_invalid_toml_syntax(tmp_path):
    with pytest.raises(ScenarioError, match=r"not valid TOML"):
        load_scenario(write(tmp_path, TINY + "\n[horizon\n"))


# ---------------------------------------------------------------------------------------------
# bad files: each error names the key
# ---------------------------------------------------------------------------------------------

BAD = [
    # unknown keys
    ("top-level", edit('name = "tiny"', 'name = "tiny"\nfoo = 1'), r"^foo: unknown key"),
    ("system.foo", edit("dt = 0.1", "dt = 0.1\nfoo = 1"), r"^system\.foo: unknown key"),
    ("horizon.K", edit("M = 3", "M = 3\nK = 1"), r"^horizon\.K: unknown key"),
    (
        "barriers[0].foo",
        edit("gamma = 0.5", "gamma = 0.5\nfoo = 2"),
        r"^barriers\[0\]\.foo: unknown key",
    ),
    (
        "simulation.x",
        edit("max_steps = 300", "max_steps = 300\nx = 1"),
        r"^simulation\.x: unknown key",
    ),
    # wrong types
    ("N string", edit("N = 10", 'N = "20"'), r"^horizon\.N: expected an integer, got '20'"),
    ("N float", edit("N = 10", "N = 10.0"), r"^horizon\.N: expected an integer"),
    ("M bool", edit("M = 3", "M = true"), r"^horizon\.M: expected an integer"),
    (
        "gamma string",
        edit("gamma = 0.5", 'gamma = "high"'),
        r"^barriers\[0\]\.gamma: expected a number, got str",
    ),
    (
        "d bool",
        edit("d = 1.0", "d = false"),
        r"^barriers\[0\]\.d: expected a number, got a boolean",
    ),
    ("dt string", edit("dt = 0.1", 'dt = "0.1"'), r"^system\.dt: expected a number"),
    (
        "A string",
        edit("A = [[1.0, 0.1], [0.0, 1.0]]", 'A = "eye"'),
        r"^system\.A: expected an array",
    ),
    (
        "A strings",
        edit("A = [[1.0, 0.1], [0.0, 1.0]]", 'A = [["1", "0"], ["0", "1"]]'),
        r"^system\.A: expected numbers",
    ),
    ("Q string", edit("Q = [1.0, 1.0]", 'Q = "I"'), r"^cost\.Q: expected an array"),
    ("x0 string", edit("x0 = [0.5, 0.0]", 'x0 = "origin"'), r"^simulation\.x0: expected an array"),
    (
        "max_steps float",
        edit("max_steps = 300", "max_steps = 1.5"),
        r"^simulation\.max_steps: expected an integer",
    ),
    (
        "policy int",
        edit("max_steps = 300", "max_steps = 300\non_infeasible = 3"),
        r"^simulation\.on_infeasible: expected a string",
    ),
    ("name int", edit('name = "tiny"', "name = 3"), r"^name: expected a string"),
    (
        "horizon not a table",
        "horizon = 10\n" + edit("[horizon]\nN = 10\nM = 3\n", ""),
        r"^horizon: expected a table",
    ),
    (
        "barriers table",
        edit("[[barriers]]", "[barriers]"),
        r"^barriers: expected an array of tables",
    ),
    # missing pieces
    (
        "no [cost]",
        edit("[cost]\nQ = [1.0, 1.0]\nR = [1.0]\n", ""),
        r"^cost: missing required table \[cost\]",
    ),
    (
        "no [horizon]",
        edit("[horizon]\nN = 10\nM = 3\n", ""),
        r"^horizon: missing required table \[horizon\]",
    ),
    (
        "no [system]",
        edit("[system]\nA = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]\ndt = 0.1\n", ""),
        r"^system: missing required table \[system\]",
    ),
    ("no N", edit("N = 10\n", ""), r"^horizon\.N: missing"),
    ("no R", edit("R = [1.0]\n", ""), r"^cost\.R: missing"),
    ("no B", edit("B = [[0.005], [0.1]]\n", ""), r"^system\.B: missing"),
    ("no gamma", edit("gamma = 0.5\n", ""), r"^barriers\[0\]\.gamma: missing"),
    (
        "Ac without dt",
        edit(
            "A = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]\ndt = 0.1",
            "Ac = [[0.0]]\nBc = [[1.0]]",
        ),
        r"^system\.dt: missing",
    ),
    ("A and Ac", edit("dt = 0.1", "dt = 0.1\nAc = [[0.0]]"), r"^system: give either A, B"),
    # values
    (
        "gamma 1.5",
        edit("gamma = 0.5", "gamma = 1.5"),
        r"gamma: must satisfy 0 < gamma <= 1, got 1\.5",
    ),
    ("gamma 0", edit("gamma = 0.5", "gamma = 0.0"), r"gamma: must satisfy 0 < gamma <= 1"),
    ("M > N", edit("M = 3", "M = 11"), r"^horizon\.M: .*0 <= M <= N = 10, got 11"),
    ("M < 0", edit("M = 3", "M = -1"), r"^horizon\.M: .*got -1"),
    ("N = 0", edit("N = 10", "N = 0"), r"^horizon\.N: must be >= 1"),
    ("R not PD", edit("R = [1.0]", "R = [0.0]"), r"^cost\.R: must be positive definite"),
    (
        "Q not PSD",
        edit("Q = [1.0, 1.0]", "Q = [1.0, -1.0]"),
        r"^cost\.Q: must be positive semidefinite",
    ),
    (
        "Q not symmetric",
        edit("Q = [1.0, 1.0]", "Q = [[1.0, 0.5], [0.0, 1.0]]"),
        r"^cost\.Q: must be symmetric",
    ),
    ("Q nan", edit("Q = [1.0, 1.0]", "Q = [1.0, nan]"), r"^cost\.Q: contains NaN"),
    (
        "A inf",
        edit("A = [[1.0, 0.1], [0.0, 1.0]]", "A = [[1.0, inf], [0.0, 1.0]]"),
        r"^system\.A: contains inf",
    ),
    ("x0 length", edit("x0 = [0.5, 0.0]", "x0 = [0.5]"), r"^simulation\.x0: expected length 2"),
    ("x0 nan", edit("x0 = [0.5, 0.0]", "x0 = [nan, 0.0]"), r"^simulation\.x0: contains NaN"),
    (
        "A not square",
        edit("A = [[1.0, 0.1], [0.0, 1.0]]", "A = [[1.0, 0.1]]"),
        r"^system\.A: must be square",
    ),
    ("B rows", edit("B = [[0.005], [0.1]]", "B = [[0.005]]"), r"^system\.B: expected shape 2x\?"),
    (
        "lower > upper",
        edit("lower = [-1.0]", "lower = [2.0]"),
        r"^inputs: lower\[0\] = 2\.0 exceeds upper",
    ),
    (
        "policy",
        edit("max_steps = 300", 'max_steps = 300\non_infeasible = "ignore"'),
        r"^simulation\.on_infeasible: unknown policy 'ignore'",
    ),
    (
        "max_steps 0",
        edit("max_steps = 300", "max_steps = 0"),
        r"^simulation\.max_steps: must be >= 1",
    ),
    (
        "tol",
        edit("max_steps = 300", "max_steps = 300\ntol = 0.0"),
        r"^simulation\.tol: must be positive",
    ),
    ("solver", TINY + '\n[solver]\nname = "gurobi"\n', r"^solver\.name: unknown solver 'gurobi'"),
    (
        "solver option",
        TINY + '\n[solver]\nname = "daqp"\noptions = { eps = 1 }\n',
        r"^solver\.options\.eps: unknown option for solver 'daqp'",
    ),
    ("version", "version = 3\n" + TINY, r"^version: unsupported schema version 3"),
    (
        "names",
        edit("dt = 0.1", 'dt = 0.1\nstate_names = ["p"]'),
        r"^system\.state_names: expected 2 strings",
    ),
    (
        "group horizon",
        edit("gamma = 0.5", "gamma = 0.5\nhorizon = 1.5"),
        r"^barriers\[0\]\.horizon: expected an integer",
    ),
]


@pytest.mark.parametrize(("text", "pattern"), [pytest.param(t, p, id=i) for i, t, p in BAD])
def test_bad_scenario_file(tmp_path, text, pattern):
    with pytest.raises(ScenarioError, match=pattern) as info:
        load_scenario(write(tmp_path, text))
    assert isinstance(info.value, ValueError)


# Regression: scenario._build used to wrap the whole MPCProblem construction in
# _named("horizon", ...), so every dimension error found there was prefixed "horizon." instead
# of the offending key ("horizon.Q: ...", "horizon.wall.c: ...").  The loader now checks the
# dimensions of each section against the system before building the problem.
@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        pytest.param(edit("Q = [1.0, 1.0]", "Q = [1.0, 1.0, 1.0]"), r"^cost\.Q: ", id="Q size"),
        pytest.param(
            edit("c = [1.0, 0.0]", "c = [1.0, 0.0, 0.0]"), r"^barriers\[0\].*c: ", id="c length"
        ),
        pytest.param(
            edit(
                "h = [1.0, 1.0]",
                "h = [1.0, 1.0]",
                edit("H = [[0.0, 1.0], [0.0, -1.0]]", "H = [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]"),
            ),
            r"^state_constraints\[0\].*H: ",
            id="H columns",
        ),
        pytest.param(
            edit("lower = [-1.0]\nupper = [1.0]", "lower = [-1.0, -1.0]\nupper = [1.0, 1.0]"),
            r"^inputs",
            id="box length",
        ),
    ],
)
def test_dimension_errors_name_the_key(tmp_path, text, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(write(tmp_path, text))


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        pytest.param(edit("R = [1.0]", "R = [1.0, 1.0]"), r"^cost\.R: is 2x2", id="R size"),
        pytest.param(
            edit("lower = [-1.0]\nupper = [1.0]", "lower = [-1.0, -1.0]"),
            r"^inputs\.lower: has length 2, the system has 1 inputs",
            id="lower only",
        ),
        pytest.param(
            edit("lower = [-1.0]\nupper = [1.0]", "upper = [1.0, 1.0]"),
            r"^inputs\.upper: has length 2, the system has 1 inputs",
            id="upper only",
        ),
        pytest.param(
            TINY + '\n[[input_polytopes]]\nname = "cone"\nG = [[1.0, 1.0]]\ng = [1.0]\n',
            r"^input_polytopes\[0\]\.cone\.G: has 2 columns, the system has 1 inputs",
            id="G columns",
        ),
    ],
)
def test_more_dimension_errors_name_the_key(tmp_path, text, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(write(tmp_path, text))


def test_dimension_errors_are_scenario_errors(tmp_path):
    """What works today: the error is a ScenarioError and names the quantity."""
    text = edit("c = [1.0, 0.0]", "c = [1.0, 0.0, 0.0]")
    with pytest.raises(ScenarioError, match=r"wall\.c: has length 3, the system has 2 states"):
        load_scenario(write(tmp_path, text))
    text = edit("Q = [1.0, 1.0]", "Q = [1.0, 1.0, 1.0]")
    with pytest.raises(ScenarioError, match=r"Q: is 3x3, the system has 2 states"):
        load_scenario(write(tmp_path, text))


# Regression: cost.Q as a ragged array passes the scenario's type check (only the first row is
# checked to be a list) and numpy's ValueError used to escape QuadraticCost unwrapped.
def test_ragged_matrix_in_file(tmp_path):
    text = edit("Q = [1.0, 1.0]", "Q = [[1.0, 0.0], [0.0]]")
    with pytest.raises(ScenarioError, match=r"cost\.Q"):
        load_scenario(write(tmp_path, text))


# Regression: solver options used to be checked by name only; a value of the wrong type was
# accepted by the loader and failed later, inside the solver library, naming no key.
def test_solver_option_of_wrong_type_in_file(tmp_path):
    text = TINY + '\n[solver]\nname = "qpmad"\noptions = { tolerance = "tight" }\n'
    with pytest.raises(ScenarioError, match=r"solver\.options\.tolerance"):
        load_scenario(write(tmp_path, text))


@pytest.mark.parametrize(
    ("options", "pattern"),
    [
        ("{ eps_abs = true }", r"^solver\.options\.eps_abs: expected a number, got a boolean"),
        ("{ max_iter = 0 }", r"^solver\.options\.max_iter: must be >= 1"),
        ("{ polishing = 2 }", r"^solver\.options\.polishing: expected a boolean"),
    ],
)
def test_solver_option_value_in_file(tmp_path, options, pattern):
    text = TINY + f'\n[solver]\nname = "osqp"\noptions = {options}\n'
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(write(tmp_path, text))


def test_solver_options_in_file_are_converted(tmp_path):
    text = TINY + '\n[solver]\nname = "daqp"\noptions = { primal_tol = 0, iter_limit = 500 }\n'
    sc = load_scenario(write(tmp_path, text))
    assert sc.solver_options == {"primal_tol": 0.0, "iter_limit": 500}
    assert isinstance(sc.solver_options["primal_tol"], float)
    assert sc.controller().solve(sc.x0).ok


# Regression: version = true used to be accepted as schema version 1 (True == 1).
def test_version_boolean(tmp_path):
    with pytest.raises(ScenarioError, match="version"):
        load_scenario(write(tmp_path, "version = true\n" + TINY))


def test_the_example_of_docs_scenarios_runs_and_converges_within_its_step_limit():
    import re
    from pathlib import Path

    from chmpc.scenarios.toml_file import parse_toml
    from chmpc.scenarios.toml_scenario import scenario_from_dict

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    text = re.findall(r"```toml\n(.*?)```", doc, re.S)[0]
    sc = scenario_from_dict(parse_toml(text, "docs/scenarios.md"), "docs/scenarios.md")
    res = sc.simulate()
    assert res.status == "ok" and res.converged and res.T < sc.max_steps
    assert sc.state_units == ("m", "m/s") and sc.input_units == ("m/s^2",)


# ---------------------------------------------------------------------------------------------
# the paper's literal index reading (convention "paper") and the fitted set paper-fit
# ---------------------------------------------------------------------------------------------


def test_the_paper_convention_is_chmpcs_with_M_plus_one():
    """Every loop and certificate under convention 'paper' is chmpc's with M + 1 (capped at N)."""
    import numpy as np

    import chmpc
    from chmpc.certificates import analyze

    sc = load_scenario("paper-fit")
    assert sc.convention == "paper" and sc.problem.M == 2  # the file's N - Ñ = 1
    p = sc.problem
    for N, M_paper in ((13, 1), (6, 3), (6, 6)):
        lit = sc.controller(N, M_paper)
        assert lit.M == min(M_paper + 1, N)
        own = chmpc.ConstraintHorizonMPC.from_problem(p.with_horizons(N, min(M_paper + 1, N)))
        a = chmpc.simulate(lit, sc.x0, 600, sc.tol, "stop")
        b = chmpc.simulate(own, sc.x0, 600, sc.tol, "stop")
        assert (a.status, a.T) == (b.status, b.T) and a.J == b.J
        np.testing.assert_array_equal(a.states, b.states)
        ca, cb = analyze(lit, a), analyze(own, b)
        assert (ca.alpha, ca.M_eff, ca.per_inequality.alpha) == (
            cb.alpha,
            cb.M_eff,
            cb.per_inequality.alpha,
        )
    # the keyword of the Python API reads M the same way
    kw = chmpc.ConstraintHorizonMPC(p.system, p.cost, p.constraints, N=13, M=1, convention="paper")
    assert kw.M == 2


def test_the_paper_convention_refuses_per_group_horizons_and_unknown_names():
    from dataclasses import replace

    import chmpc
    from chmpc.errors import ConfigurationError

    p = load_scenario("paper-fit").problem
    c = p.constraints
    own = replace(c, barriers=(replace(c.barriers[0], horizon=3), c.barriers[1]))
    with pytest.raises(ConfigurationError, match=r"^h1\.horizon: per-group horizons are in chmpc"):
        chmpc.ConstraintHorizonMPC(p.system, p.cost, own, N=13, M=1, convention="paper")
    with pytest.raises(ConfigurationError, match=r"^convention: expected 'chmpc' or 'paper'"):
        chmpc.ConstraintHorizonMPC(p.system, p.cost, c, N=13, M=1, convention="literal")


def test_paper_fit_is_the_stated_fit():
    """dt, Q, R as the issue states them, and P = 4.22164370175815 x DARE(A, B, Q, R)."""
    import numpy as np
    import scipy.linalg as sla

    sc = load_scenario("paper-fit")
    cost, sysm = sc.problem.cost, sc.problem.system
    np.testing.assert_allclose(
        np.diag(cost.Q), [0.1103566370913, 0.1479138368523, 1.1671616139156, 1.1671616139156]
    )
    np.testing.assert_allclose(cost.R, 8.1564806876256 * np.eye(2))
    dare = sla.solve_discrete_are(sysm.A, sysm.B, cost.Q, cost.R)
    np.testing.assert_allclose(cost.P, 4.22164370175815 * dare, rtol=1e-12)
    assert sysm.A[0, 2] == pytest.approx(0.10655189276158314, rel=1e-15)
    assert sc.tol == 1e-12
    res = sc.simulate(13, 1)  # the paper's N = 13, N - Ñ = 1
    assert res.status == "ok" and 290 <= res.T <= 450
