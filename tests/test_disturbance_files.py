"""Scenario files, the command line and sweeps with disturbances (issue 11, section 4).

Ground truths: the same loops run through the Python API (``simulate`` with the models built
by hand); a sweep's summary recomputed from single loops; stores compared row by row, and a
trace file in which the workers log every point they compute.
"""

from __future__ import annotations

import csv
import json
import re
import sqlite3

import numpy as np
import pytest
from helpers import run_cli

from chmpc import LinearSystem, simulate
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.model.disturbance import GaussianNoise, UniformNoise
from chmpc.scenarios.loader import load_scenario
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.spec import load_sweep_spec
from chmpc.studies.store import ResultStore

# ---------------------------------------------------------------------------------------------
# scenario files and the command line
# ---------------------------------------------------------------------------------------------

TOML = """version = 2
name = "wind"
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
dt = 0.1
[cost]
Q = [1.0, 1.0]
R = [[1.0]]
[inputs]
lower = [-2.0]
upper = [2.0]
[[barriers]]
name = "wall"
c = [-1.0, 0.0]
d = 0.1
gamma = 0.5
[horizon]
N = 15
M = 3
[simulation]
x0 = [-0.8, 0.6]
max_steps = 40
seed = 3
[plant]
A = [[1.0, 0.1], [0.0, 0.98]]
B = [[0.006], [0.11]]
[disturbance]
kind = "gaussian"
std = [0.0, 0.02]
[measurement_noise]
kind = "uniform"
bound = [0.005, 0.0]
"""


def test_scenario_sections_build_the_models_and_run_the_same_loop(tmp_path):
    p = tmp_path / "wind.toml"
    p.write_text(TOML)
    sc = load_scenario(p)
    assert isinstance(sc.disturbance, GaussianNoise) and np.allclose(sc.disturbance.std, [0, 0.02])
    assert isinstance(sc.measurement_noise, UniformNoise) and sc.seed == 3
    assert np.allclose(sc.plant.A, [[1.0, 0.1], [0.0, 0.98]]) and sc.plant.dt == 0.1
    res = sc.simulate()
    api = simulate(
        sc.controller(),
        sc.x0,
        40,
        plant=LinearSystem([[1.0, 0.1], [0.0, 0.98]], [[0.006], [0.11]]),
        disturbance=GaussianNoise(std=[0.0, 0.02]),
        measurement_noise=UniformNoise([-0.005, 0.0], [0.005, 0.0]),
        seed=3,
    )
    assert np.array_equal(res.states, api.states) and res.seed == 3
    assert sc.simulate(nominal=True).is_nominal
    assert sc.simulate(seed=4).seed == 4


BAD_SECTIONS = [
    (
        ("version = 2\n", "version = 1\n"),
        "disturbance: needs version = 2 (this file says version = 1)",
    ),
    (("std = [0.0, 0.02]", "std = [0.02]"), "disturbance.std: has length 1, the system has 2"),
    (
        ("std = [0.0, 0.02]", "std = [0.0, -0.02]"),
        "disturbance.std: standard deviations must be >= 0",
    ),
    (("std = [0.0, 0.02]", "cov = [[1.0, nan], [nan, 1.0]]"), "disturbance.cov: contains NaN"),
    (("std = [0.0, 0.02]", "cov = [0.1, -1.0]"), "disturbance.cov: variances must be >= 0"),
    (
        ("std = [0.0, 0.02]", "cov = [[1.0, 2.0], [2.0, 1.0]]"),
        "disturbance.cov: must be positive semidefinite",
    ),
    (('kind = "gaussian"', 'kind = "laplace"'), "disturbance.kind: unknown kind 'laplace'"),
    (('kind = "gaussian"\n', ""), "disturbance.kind: missing"),
    (
        ("std = [0.0, 0.02]", "std = [0.0, 0.02]\nlower = [0.0, 0.0]"),
        "disturbance.lower: unknown key",
    ),
    (
        ("bound = [0.005, 0.0]", "bound = [0.005, 0.0, 0.0]"),
        "measurement_noise.bound: has length 3",
    ),
    (
        ("bound = [0.005, 0.0]", "lower = [0.0, 0.0]\nupper = [0.0, -1.0]"),
        "measurement_noise.upper: entry 1",
    ),
    (
        ("A = [[1.0, 0.1], [0.0, 0.98]]\nB = [[0.006], [0.11]]", "A = [[1.0]]\nB = [[0.1]]"),
        "plant.A: is 1x1, the system has 2 states",
    ),
    (("B = [[0.006], [0.11]]", "B = [[0.006, 0.0], [0.11, 0.0]]"), "plant.B: has 2 column(s)"),
    (("B = [[0.006], [0.11]]\n", ""), "plant.B: missing"),
    (('kind = "gaussian"', 'kind = ["gaussian"]'), "disturbance.kind: unknown kind ['gaussian']"),
    (('kind = "gaussian"', "kind = 3"), "disturbance.kind: unknown kind 3"),
    (("seed = 3", "seed = -3"), "simulation.seed: must be >= 0"),
    (("seed = 3", "seed = 1.5"), "simulation.seed: expected an integer"),
]


@pytest.mark.parametrize(("change", "message"), BAD_SECTIONS)
def test_bad_sections_exit_2_naming_the_key_and_write_nothing(tmp_path, capsys, change, message):
    old, new = change
    assert old in TOML
    p = tmp_path / "bad.toml"
    p.write_text(TOML.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(p)
    out_dir, js = tmp_path / "run", tmp_path / "r.json"
    rc, _, err = run_cli(capsys, "simulate", p, "--json", js, "--out", out_dir)
    assert rc == 2 and err.startswith("chmpc: error: ") and message in err
    assert err.count("\n") == 1 and not out_dir.exists() and not js.exists()


def test_cli_simulate_and_analyze_with_uncertainty(tmp_path, capsys):
    p = tmp_path / "wind.toml"
    p.write_text(TOML)
    rc, out, _ = run_cli(capsys, "simulate", p, "--json", "-", "--seed", "11")
    doc = json.loads(out)
    assert rc == 0 and doc["seed"] == 11 and doc["nominal"] is False
    assert len(doc["measured_states"]) == doc["steps"] + 1
    rc, out2, _ = run_cli(capsys, "simulate", p, "--json", "-", "--seed", "11")
    assert json.loads(out2)["states"] == doc["states"]
    rc, out, _ = run_cli(capsys, "simulate", p, "--nominal", "--json", "-")
    assert json.loads(out)["nominal"] is True
    rc, _, _ = run_cli(capsys, "simulate", p, "--seed", "11", "--out", tmp_path / "run")
    with (tmp_path / "run" / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][-4:] == ["y_x1", "y_x2", "w_x1", "w_x2"] and len(rows) == doc["steps"] + 2
    assert [float(v) for v in rows[1][1:3]] == doc["states"][0]  # the true states
    assert [float(v) for v in rows[1][-4:-2]] == doc["measured_states"][0]
    assert [float(v) for v in rows[1][-2:]] == doc["disturbances"][0]
    assert rows[-1][-2:] == ["", ""]
    rc, out, _ = run_cli(capsys, "analyze", p)
    assert rc == 0 and "not the nominal loop: plant LinearSystem" in out
    assert "not the nominal closed loop" in out and "not claimed" in out
    rc, out, _ = run_cli(capsys, "analyze", p, "--nominal")
    assert rc == 0 and "not the nominal" not in out
    # the other commands say whether they use the scenario's uncertainty
    rc, out, _ = run_cli(capsys, "compare", p, "-M", "3", "--steps", "10")
    assert rc == 0 and "note: nominal loops: the scenario's [plant], [disturbance]" in out
    grid = ("--grid", "2", "--xlim", "-1", "0", "--ylim", "-0.5", "0.5", "--workers", "1")
    rc, out, _ = run_cli(capsys, "map", p, "-N", "15", "-M", "3", *grid, "--no-progress")
    assert rc == 0 and "the loops run with the scenario's [plant]" in out and "(seed 3)" in out


# ---------------------------------------------------------------------------------------------
# sweeps: Monte Carlo over seeds
# ---------------------------------------------------------------------------------------------

MC = """version = 2
name = "mc"
[scenario]
file = "wind.toml"
[grid]
N = [15]
M = [1, 3]
[monte_carlo]
seeds = {start = 0, stop = 5, step = 1}
[disturbance]
kind = "gaussian"
std = [0.0, 0.15]
[compute]
max_steps = 30
"""


def _mc_spec(tmp_path, text=MC):
    (tmp_path / "wind.toml").write_text(TOML)
    p = tmp_path / "mc.toml"
    p.write_text(text)
    return load_sweep_spec(p)


def test_a_monte_carlo_sweep_has_one_point_per_seed_and_the_right_summary(tmp_path, capsys):
    spec = _mc_spec(tmp_path)
    plan = plan_sweep(spec)
    assert spec.seeds == tuple(range(6)) and len(plan.points) == 2 * 6
    assert [p.params["seed"] for p in plan.points[:6]] == list(range(6))
    assert len({p.key for p in plan.points}) == 12
    # the seed is part of the key: other seeds, other keys; the same seed, the same key
    other = _mc_spec(tmp_path, MC.replace("start = 0, stop = 5", "start = 3, stop = 8"))
    shared = {p.key for p in plan.points} & {p.key for p in plan_sweep(other).points}
    assert len(shared) == 2 * 3
    db = tmp_path / "mc.db"
    rep = run_sweep(spec, db, workers=1, progress=False, keep_results=True)
    sc = load_scenario(tmp_path / "wind.toml")
    dist = GaussianNoise(std=[0.0, 0.15])
    expect: dict[int, list] = {1: [], 3: []}
    for r in rep.results:
        loop = simulate(
            sc.controller(15, r.M),
            np.array(r.x0),
            30,
            sc.tol,
            "stop",
            plant=sc.plant,
            disturbance=dist,
            measurement_noise=sc.measurement_noise,
            seed=r.seed,
        )
        assert (r.status, r.T, r.J, r.safe) == (loop.status, loop.T, loop.J, loop.safe)
        expect[r.M].append(loop.safe and loop.status in ("ok", "max_steps"))
    with ResultStore.open_existing(db) as store:
        summary = store.summary()
    by_M = {s["M"]: s for s in summary.settings}
    for M, safe in expect.items():
        assert by_M[M]["loops"] == 6 and by_M[M]["safe"] == sum(safe)
        assert by_M[M]["safe_fraction"] == pytest.approx(sum(safe) / 6)
    assert 0 < sum(expect[1]) + sum(expect[3]) < 12, "the case should mix safe and unsafe loops"
    rc, out, _ = run_cli(capsys, "results", db, "--csv", tmp_path / "mc.csv")
    assert rc == 0 and "safe" in out
    header = (tmp_path / "mc.csv").read_text().splitlines()[0].split(",")
    assert "seed" in header and "safe" in header


def test_a_monte_carlo_sweep_resumes(tmp_path, monkeypatch):
    spec = _mc_spec(tmp_path)
    full, part = tmp_path / "full.db", tmp_path / "part.db"
    run_sweep(spec, full, workers=1, progress=False)
    run_sweep(spec, part, workers=1, progress=False)
    con = sqlite3.connect(part)  # lose the tasks of five points, as a killed sweep would
    gone = [k for (k,) in con.execute("SELECT key FROM results ORDER BY idx LIMIT 5 OFFSET 4")]
    con.executemany("DELETE FROM results WHERE key = ?", [(k,) for k in gone])
    con.executemany("DELETE FROM timings WHERE key = ?", [(k,) for k in gone])
    con.commit()
    con.close()
    trace = tmp_path / "trace.txt"
    monkeypatch.setenv("CHMPC_SWEEP_TRACE", str(trace))
    again = run_sweep(spec, part, workers=1, progress=False)
    assert again.points_done_before == 7 and again.points_computed == 5
    assert sorted(trace.read_text().split()) == sorted(gone)  # only the lost points
    with ResultStore.open_existing(full) as a, ResultStore.open_existing(part) as b:
        assert a.rows() == b.rows()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("version = 2", "version = 1"), "monte_carlo: needs sweep spec version 2"),
        (("std = [0.0, 0.15]", "std = [0.15]"), "disturbance.std: has length 1, the system has 2"),
        (("std = [0.0, 0.15]", "std = [0.0, -0.15]"), "disturbance.std: standard deviations"),
        (
            ("seeds = {start = 0, stop = 5, step = 1}", "seeds = [1, 1]"),
            "monte_carlo.seeds: a seed is repeated",
        ),
        (
            ("seeds = {start = 0, stop = 5, step = 1}", "seeds = [-1]"),
            "monte_carlo.seeds: expected integers",
        ),
        (("seeds = {start = 0, stop = 5, step = 1}", "runs = 0"), "monte_carlo.runs: must be >= 1"),
        (
            ("seeds = {start = 0, stop = 5, step = 1}", "seeds = [1]\nruns = 2"),
            "monte_carlo: give exactly one",
        ),
        (
            ("[compute]", "[compute]\ncertificate = true"),
            "compute.certificate: the certificates hold",
        ),
        (("[disturbance]", "[disturbance]\nkind2 = 1"), "disturbance.kind2: unknown key"),
    ],
)
def test_bad_monte_carlo_specs_exit_2_naming_the_key(tmp_path, capsys, change, message):
    old, new = change
    assert old in MC
    text = MC.replace(old, new, 1)
    (tmp_path / "wind.toml").write_text(TOML)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigurationError, match=re.escape(message)):
        load_sweep_spec(p)
    rc, _, err = run_cli(capsys, "sweep", p, "--workers", "1", "--db", tmp_path / "bad.db")
    assert rc == 2 and message in err and err.startswith("chmpc: error: ")
    assert not (tmp_path / "bad.db").exists()


def test_monte_carlo_needs_something_random(tmp_path):
    nominal = TOML.split("[plant]")[0]
    (tmp_path / "wind.toml").write_text(nominal)
    text = MC.replace('[disturbance]\nkind = "gaussian"\nstd = [0.0, 0.15]\n', "")
    p = tmp_path / "mc.toml"
    p.write_text(text)
    with pytest.raises(ConfigurationError, match="monte_carlo.seeds: the seeds change nothing"):
        load_sweep_spec(p)
    # without [monte_carlo] a scenario's random disturbance runs once, with its own seed
    (tmp_path / "wind.toml").write_text(TOML)
    p.write_text(text.replace("[monte_carlo]\nseeds = {start = 0, stop = 5, step = 1}\n", ""))
    spec = load_sweep_spec(p)
    assert spec.loop_seeds() == (3,)
    assert all(pt.params["seed"] == 3 for pt in plan_sweep(spec).points)


def test_python_scenarios_carry_a_plant_and_noise(paper_scenario):
    from chmpc.scenarios.python_scenario import PythonScenario

    def plant(x, u):
        return paper_scenario.system.A @ x + 1.1 * paper_scenario.system.B @ u

    sc = PythonScenario(
        "py",
        paper_scenario.problem.with_horizons(8, 3),
        x0=paper_scenario.x0,
        max_steps=20,
        plant=plant,
        disturbance=GaussianNoise(std=[0, 0, 0.01, 0.01]),
        seed=5,
    )
    res = sc.simulate()
    assert res.seed == 5 and res.uncertainty["plant"] == "callable plant"
    assert np.allclose(
        res.states[1:],
        [plant(x, u) for x, u in zip(res.states[:-1], res.inputs, strict=True)] + res.disturbances,
        atol=1e-14,
    )
    with pytest.raises(ConfigurationError, match="^plant: has 2 states"):
        PythonScenario("py", paper_scenario.problem, plant=LinearSystem(np.eye(2), np.eye(2)))
    with pytest.raises(ConfigurationError, match="^measurement_noise: has dimension 1"):
        PythonScenario("py", paper_scenario.problem, measurement_noise=UniformNoise(bound=[1.0]))
    with pytest.raises(ConfigurationError, match="^seed: must be >= 0"):
        PythonScenario("py", paper_scenario.problem, seed=-2)


def test_the_python_snippet_of_docs_disturbances_prints_what_it_says(capsys):
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "disturbances.md").read_text()
    snippet = re.findall(r"```python\n(.*?)```", doc, re.S)[0]
    exec(compile(snippet, "docs/disturbances.md", "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    claimed = re.findall(r"# (max_steps .*|\(151, 4\).*|not the nominal .*)$", snippet, re.M)
    assert lines[0] == claimed[0] and lines[1].startswith("(151, 4) (151, 4) (150, 4)")
    assert lines[2].startswith("not the nominal closed loop (plant")


def test_the_monte_carlo_example_runs(tmp_path):
    import runpy
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "disturbance_monte_carlo.py"
    mod = runpy.run_path(str(path))
    mod["main"](["--out", str(tmp_path), "--workers", "1", "--runs", "4"])
    assert (tmp_path / "disturbance_monte_carlo_runs4.png").stat().st_size > 10_000
    rows = mod["summarise"](tmp_path / "disturbance_monte_carlo_runs4.db")
    assert [r["M"] for r in rows] == [1, 2, 3, 4, 6, 10, 19]
    assert all(r["loops"] == 4 and 0 <= r["safe"] <= 4 for r in rows)
    assert mod["wilson"](0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert mod["wilson"](5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)


def test_a_monte_carlo_spec_in_code_is_the_spec_file(tmp_path):
    from chmpc.studies.spec import SweepSpec

    spec = _mc_spec(tmp_path)
    built = SweepSpec.build(
        spec.scenario,
        N=15,
        M=[1, 3],
        seeds=range(6),
        uncertainty={"disturbance": {"kind": "gaussian", "std": np.array([0.0, 0.15])}},
        compute=spec.compute,
    )
    assert [p.key for p in plan_sweep(built).points] == [p.key for p in plan_sweep(spec).points]
    with pytest.raises(ConfigurationError, match="^uncertainty.disturbanc: unknown table"):
        SweepSpec.build(spec.scenario, seeds=[0], uncertainty={"disturbanc": {}})
    with pytest.raises(ConfigurationError, match="^seeds: a seed is repeated"):
        SweepSpec.build(spec.scenario, seeds=[0, 0])
