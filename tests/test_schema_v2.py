"""TOML schema version 2 (issue 11): every new key parsed, version-1 files still read, bad input.

Each bad file is an error that names its key (``ScenarioError``), and on the CLI one line
``chmpc: error: ...`` on stderr with exit status 2.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from helpers import run_cli

import chmpc
from chmpc.errors import ScenarioError
from chmpc.model import ReferenceTrajectory
from chmpc.scenarios.loader import load_scenario
from chmpc.scenarios.toml_scenario import V2_KEYS

BASE = """\
name = "v2"

[system]
A = [[1.0, 0.2], [0.0, 1.0]]
B = [[0.02], [0.2]]
dt = 0.2
state_names = ["p", "v"]
input_names = ["a"]

[outputs]
C = [[1.0, 0.0]]
names = ["height"]
units = ["m"]

[reference]
target = [0.5]

[cost]
Q = [0.0, 0.1]
R = [0.01]
Qy = [10.0]
Rdu = [1.0]
P = "dare"

[inputs]
lower = [-1.0]
upper = [1.0]

[input_rates]
lower = [-0.3]
upper = [0.3]

[[state_constraints]]
name = "speed"
H = [[0.0, 1.0], [0.0, -1.0]]
h = [1.0, 1.0]
soft = { l1 = 50.0 }

[[barriers]]
name = "floor"
c = [1.0, 0.0]
d = 1.0
gamma = 0.5
soft = { l1 = 20.0, l2 = 1.0 }

[[output_constraints]]
name = "ceiling"
H = [[1.0]]
h = [0.8]
horizon = 3

[[terminal_constraints]]
name = "Xf"
H = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
h = [2.0, 2.0, 2.0, 2.0]

[horizon]
N = 12
M = 4

[simulation]
x0 = [0.0, 0.0]
u_prev = [0.1]
max_steps = 200
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def edit(old: str, new: str, text: str = BASE) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def test_every_v2_key_is_read(tmp_path):
    sc = load_scenario(write(tmp_path, BASE))
    p = sc.problem
    assert sc.version == 2
    assert p.outputs.names == ("height",) and p.outputs.units == ("m",)
    np.testing.assert_allclose(p.target.y_s, [0.5])
    assert p.cost.terminal_rule == "dare" and p.cost.P is not None
    np.testing.assert_array_equal(p.cost.Qy, [[10.0]])
    np.testing.assert_array_equal(p.cost.Rdu, [[1.0]])
    c = p.constraints
    np.testing.assert_array_equal(c.input_rates.lower, [-0.3])
    assert c.state_polytopes[0].soft.l1 == 50.0 and c.barriers[0].soft.l2 == 1.0
    assert c.output_polytopes[0].name == "ceiling" and p.horizons == (4, 4, 3)
    assert c.terminal_polytopes[0].name == "Xf"
    np.testing.assert_array_equal(sc.u_prev, [0.1])
    assert sc.system.state_names == ("p", "v")
    ctrl = sc.controller()
    np.testing.assert_array_equal(ctrl.u_prev0, [0.1])
    res = sc.simulate()
    assert res.status == "ok" and res.output_names == ("height",)
    assert abs(res.outputs[-1, 0] - 0.5) < 1e-3
    assert set(res.soft) == {"speed", "floor"}


def test_a_trajectory_reference(tmp_path):
    text = edit("target = [0.5]", 'trajectory = [[0.0], [0.2], [0.4]]\nkind = "output"')
    sc = load_scenario(write(tmp_path, text))
    assert isinstance(sc.problem.reference, ReferenceTrajectory)
    np.testing.assert_array_equal(sc.problem.reference.stack(0, 5)[:, 0], [0, 0.2, 0.4, 0.4, 0.4])


def test_version_1_files_are_still_read(tmp_path):
    v1 = """\
version = 1
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
[cost]
Q = [1.0, 1.0]
R = [1.0]
P = [1.0, 1.0]
[horizon]
N = 5
[simulation]
x0 = [0.5, 0.0]
"""
    sc = load_scenario(write(tmp_path, v1))
    assert sc.version == 1 and sc.simulate().status in ("ok", "max_steps")
    assert sc.simulate().T > 0
    assert load_scenario("paper").version == 2  # no version key: read as the latest


@pytest.mark.parametrize(
    "key, text",
    [
        ("outputs", "[outputs]\nC = [[1.0, 0.0]]\n"),
        ("reference", "[reference]\ntarget = [0.0, 0.0]\n"),
        ("input_rates", "[input_rates]\nlower = [-1.0]\n"),
        ("cost.Rdu", None),
        ("state_constraints[0].soft", None),
        ("simulation.u_prev", None),
    ],
)
def test_version_1_files_may_not_use_version_2_keys(tmp_path, key, text):
    v1 = """\
version = 1
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
[cost]
Q = [1.0, 1.0]
R = [1.0]
[horizon]
N = 5
[simulation]
x0 = [0.5, 0.0]
"""
    if key == "cost.Rdu":
        v1 = v1.replace("R = [1.0]", "R = [1.0]\nRdu = [1.0]")
    elif key == "simulation.u_prev":
        v1 = v1.replace("x0 = [0.5, 0.0]", "x0 = [0.5, 0.0]\nu_prev = [0.0]")
    elif key.startswith("state_constraints"):
        v1 += "[[state_constraints]]\nH = [[0.0, 1.0]]\nh = [1.0]\nsoft = { l1 = 1.0 }\n"
    else:
        v1 += text
    pattern = "^" + re.escape(key) + ": needs version = 2"
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(write(tmp_path, v1))
    assert key in V2_KEYS or key.split("[")[0] + "." + key.split(".")[-1] in V2_KEYS


BAD = [
    (
        "cost.P",
        edit('P = "dare"', 'P = "lqr"'),
        r"^cost\.P: expected a matrix, a diagonal or 'dare'",
    ),
    ("cost.Qy", edit("Qy = [10.0]", "Qy = [-1.0]"), r"^cost\.Qy: must be positive semidefinite"),
    ("cost.Qy size", edit("Qy = [10.0]", "Qy = [1.0, 1.0]"), r"^cost\.Qy: is 2x2, the output"),
    ("cost.Rdu", edit("Rdu = [1.0]", "Rdu = [1.0, 2.0]"), r"^cost\.Rdu: expected length 1"),
    (
        "R semidefinite",
        edit("Rdu = [1.0]\n", "Rdu = [0.0]\n", edit("R = [0.01]", "R = [0.0]")),
        r"^cost\.R: is only positive semidefinite",
    ),
    (
        "dare with R = 0",
        edit("R = [0.01]", "R = [0.0]"),
        r"^cost\.P: 'dare' needs the input weight R \+ D'QyD positive definite \(the DARE",
    ),
    ("target", edit("target = [0.5]", "target = [0.5, 1.0]"), r"^reference\.target: has length 2"),
    ("unreachable", edit("target = [0.5]", "target = [3.0]"), r"^reference\.target: the steady"),
    (
        "both",
        edit("target = [0.5]", "target = [0.5]\ntrajectory = [[0.5]]"),
        r"^reference: give either target",
    ),
    ("kind", edit("target = [0.5]", 'target = [0.5]\nkind = "input"'), r"^reference\.kind"),
    (
        "policy",
        edit("target = [0.5]", 'target = [0.5]\non_unreachable = "maybe"'),
        r"^reference\.on_unreachable: expected 'error' or 'nearest'",
    ),
    (
        "trajectory policy",
        edit("target = [0.5]", 'trajectory = [[0.5]]\non_unreachable = "nearest"'),
        r"^reference\.on_unreachable: applies to a set-point",
    ),
    ("rates", edit("lower = [-0.3]", "lower = [0.3]"), r"^input_rates\.lower: entry 0 is 0.3 > 0"),
    ("rates size", edit("lower = [-0.3]", "lower = [-0.3, -1.0]"), r"^input_rates\.upper: "),
    (
        "soft zero",
        edit("soft = { l1 = 50.0 }", "soft = { l1 = 0.0 }"),
        r"^state_constraints\[0\]"
        r"\.soft: a soft group needs a positive weight",
    ),  # fmt: skip
    ("soft negative", edit("l1 = 20.0", "l1 = -20.0"), r"^barriers\[0\]\.soft\.l1: must be >= 0"),
    ("soft key", edit("l1 = 20.0", "l3 = 20.0"), r"^barriers\[0\]\.soft\.l3: unknown key"),
    (
        "soft type",
        edit("soft = { l1 = 50.0 }", "soft = 50.0"),
        r"^state_constraints\[0\]\.soft: "
        r"expected a table",
    ),  # fmt: skip
    ("C", edit("C = [[1.0, 0.0]]", "C = [[1.0, 0.0, 0.0]]"), r"^outputs\.C: has 3 columns"),
    ("D", edit("C = [[1.0, 0.0]]", "C = [[1.0, 0.0]]\nD = [[1.0, 2.0]]"), r"^outputs\.D: has 2"),
    ("names", edit('names = ["height"]', 'names = ["a", "b"]'), r"^outputs\.names: expected 1"),
    ("out H", edit("H = [[1.0]]", "H = [[1.0, 0.0]]"), r"^output_constraints\[0\]\.H: has 2"),
    (
        "out no outputs",
        edit(
            '[outputs]\nC = [[1.0, 0.0]]\nnames = ["height"]\nunits = ["m"]\n',
            "",
            edit(
                "Qy = [10.0]\n", "", edit("target = [0.5]", 'target = [0.5, 0.0]\nkind = "state"')
            ),
        ),
        r"^output_constraints\[0\]: an output constraint needs an \[outputs\] table",
    ),  # fmt: skip
    (
        "terminal H",
        edit("h = [2.0, 2.0, 2.0, 2.0]", "h = [2.0, 2.0, 2.0]"),
        r"^terminal_constraints\[0\]\.Xf\.h: expected length 4",
    ),
    ("u_prev", edit("u_prev = [0.1]", "u_prev = [0.1, 0.2]"), r"^simulation\.u_prev: expected"),
    ("unknown", edit("[input_rates]", "[input_rates]\nmax = 1.0"), r"^input_rates\.max: unknown"),
]


@pytest.mark.parametrize("what, text, pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_v2_files_name_the_key(tmp_path, capsys, what, text, pattern):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(path)
    rc, out, err = run_cli(capsys, "simulate", path)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("chmpc: error: "), err
    assert "Traceback" not in err


def test_cli_simulate_and_analyze_report_the_features(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "simulate", write(tmp_path, BASE), "--json", "-")
    assert rc == 0
    doc = json.loads(out)
    assert doc["output_names"] == ["height"] and doc["state_names"] == ["p", "v"]
    assert doc["steady_state"]["exact"] is True
    assert doc["tracking_error_final"] < 1e-3 and len(doc["tracking_error"]) == doc["steps"]
    assert set(doc["soft"]) == {"speed", "floor"}
    assert "tracking error (outputs height)" in err and "soft 'speed'" in err
    rc, out, err = run_cli(capsys, "analyze", write(tmp_path, BASE), "--json", "-")
    assert rc == 0
    doc = json.loads(out)
    assert doc["bound"] is None and "hard constraints only" in doc["bound_reason"]
    assert doc["a_posteriori"]["applies"] is False


def test_builtin_tracking_scenario(capsys):
    sc = load_scenario("tracking")
    assert sc.problem.has_rates and sc.problem.target.exact
    rc, out, err = run_cli(capsys, "simulate", "tracking")
    assert rc == 0 and "tracking error (outputs px, py)" in out
    res = chmpc.simulate(sc.controller(), sc.x0, sc.max_steps)
    assert res.status == "ok" and res.tracking_error_final < 1e-4
    du = np.diff(np.vstack([sc.u_prev, res.inputs]), axis=0)
    assert np.abs(du).max() <= 0.5 + 1e-7


def test_the_docs_v2_example_is_a_valid_part_of_a_scenario():
    """docs/scenarios.md: the version-2 block, merged into the page's first example, runs."""
    from pathlib import Path

    from chmpc.scenarios.toml_file import parse_toml
    from chmpc.scenarios.toml_scenario import scenario_from_dict

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", doc, re.S)
    base, v2 = parse_toml(blocks[0], "docs"), parse_toml(blocks[1], "docs")
    for key, val in v2.items():
        if isinstance(val, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **val}
        else:
            base[key] = val
    base.pop("barriers")  # the wall of the first example is beyond the set-point
    sc = scenario_from_dict(base, "docs/scenarios.md")
    assert sc.version == 2 and set(sc.problem.features) >= {"set-point", "input rates", "outputs"}
    assert sc.simulate().T > 0


def test_compare_refuses_what_the_baselines_cannot_do(capsys):
    rc, out, err = run_cli(capsys, "compare", "tracking")
    assert rc == 2 and out == ""
    assert err.startswith("chmpc: error: scenario: compare runs the paper's baselines")
    assert "set-point, input rates, outputs" in err and len(err.strip().splitlines()) == 1


def test_sweep_of_a_feature_scenario(tmp_path):
    """A sweep over the built-in tracking scenario: the gamma override keeps the features."""
    from chmpc.studies.run import run_sweep
    from chmpc.studies.spec import load_sweep_spec

    spec = write(tmp_path, """\
version = 1
name = "tracking-sweep"
[scenario]
name = "tracking"
[grid]
N = [10]
M = [3]
gamma = [0.5]
[[initial_states]]
kind = "list"
states = [[-0.8, 0.6, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
[compute]
certificate = true
""", "spec.toml")  # fmt: skip
    rep = run_sweep(load_sweep_spec(spec), tmp_path / "s.db", workers=1, progress=False,
                    keep_results=True)  # fmt: skip
    assert rep.points_computed == 2
    sc = load_scenario("tracking")
    from dataclasses import replace

    from chmpc.baselines.mpc_variants import with_gamma

    prob = replace(sc.problem.with_horizons(10, 3), constraints=with_gamma(
        sc.problem.constraints, 0.5))  # fmt: skip
    ctrl = chmpc.ConstraintHorizonMPC.from_problem(prob, u_prev=sc.u_prev)
    for r in rep.results:
        cl = chmpc.simulate(ctrl, np.array(r.x0), sc.max_steps, sc.tol, "stop")
        assert (r.status, r.T, r.J) == (cl.status, cl.T, cl.J)
        cert = chmpc.certificates.analyze(ctrl, cl)  # Theorem 1 on (x, u(-1)), as the sweep
        assert (r.cert_theorem_applies, r.cert_bound_reason) == (
            cert.theorem_applies,
            cert.bound_reason,
        )


def test_two_soft_groups_of_one_name(tmp_path):
    text = edit('name = "floor"', 'name = "speed"')
    with pytest.raises(ScenarioError, match=r"^speed: two soft groups have this name"):
        load_scenario(write(tmp_path, text))


def test_certify_set_says_why_not(capsys):
    rc, out, err = run_cli(
        capsys, "certify-set", "tracking", "-K", "3", "--coords", "px", "py", "--no-progress"
    )
    assert rc == 0
    assert "no bound: Theorem 1 does not apply: input rates" in out
