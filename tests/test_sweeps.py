"""Tests of sweeps (``chmpc.studies``), sampling (``chmpc.studies.sampling``), maps and set certificates
(``chmpc.studies``) and their command line (``chmpc.cli.studies``).

Ground truths: the library's one-point API on fresh controllers (``Scenario.simulate``,
``analysis.analyze``, ``analysis.analyze_states``), constraint values written down from the
paper (``helpers.paper_barriers``, ``helpers.paper_speed``), stores compared row by row, and
a trace file in which the workers log every point they compute.
"""

from __future__ import annotations

import collections
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import PAPER_X0, paper_barriers, paper_speed

from chmpc.baselines import with_gamma
from chmpc.certificates.analysis import analyze, analyze_states
from chmpc.certificates.theorem1 import alpha_from_beta
from chmpc.cli.main import build_parser
from chmpc.cli.main import main as sweep_main
from chmpc.errors import ChmpcError, ConfigurationError, ScenarioError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.problem import MPCProblem
from chmpc.reports.map_figures import write_map, write_set_certificate
from chmpc.scenarios.loader import load_scenario
from chmpc.studies.maps import feasibility_map
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.sampling import SafeSet
from chmpc.studies.set_certificate import certify_set
from chmpc.studies.spec import ComputeOptions, SweepSpec, load_sweep_spec, sweep_spec_from_dict
from chmpc.studies.store import ResultStore, StoreError

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "sweep_paper.toml"

SMALL = """
version = 1
name = "small"
seed = 11
[scenario]
name = "paper-certificate"
[grid]
N = [4, 8]
M = {start = 1, stop = 3, step = 2}
gamma = [0.5, 0.8]
[[initial_states]]
kind = "scenario"
[[initial_states]]
kind = "list"
states = [[-0.8, 0.6, -3.0, -3.0], [0.5, 0.5, 0.0, 0.0]]
[[initial_states]]
kind = "samples"
K = 3
coordinates = ["px", "py", "vx", "vy"]
lower = [-1.5, -1.5, -2.0, -2.0]
upper = [1.5, 1.5, 2.0, 2.0]
[compute]
certificate = true
state_certificate = true
"""

# about 4 s serial: long enough to be killed half-way
KILL = """
version = 1
name = "kill-test"
seed = 3
[scenario]
name = "paper"
[grid]
N = [6, 8]
M = [1, 3]
[[initial_states]]
kind = "samples"
K = 60
coordinates = ["px", "py"]
lower = [-1.0, -0.5]
upper = [1.0, 1.5]
[compute]
max_steps = 3000
"""


def _write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(db) -> list[tuple]:
    with ResultStore.open_existing(db) as st:
        return st.rows()


# ------------------------------------------------------------------------------------------
# the spec
# ------------------------------------------------------------------------------------------


def test_example_spec_loads():
    spec = load_sweep_spec(EXAMPLE)
    assert spec.scenario.name == "paper"
    assert spec.M == (1, 3, 5, 7, 9)
    assert (6, 7) in spec.skipped_pairs() and (6, 9) in spec.skipped_pairs()
    assert all(M <= N for N, M, _ in spec.settings())
    assert np.array_equal(spec.x0s[0], PAPER_X0)
    plan = plan_sweep(spec)
    assert len(plan.points) == len(spec.settings()) * spec.x0s.shape[0]


def test_spec_ranges_and_plan_keys(tmp_path):
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    assert spec.N == (4, 8) and spec.M == (1, 3) and spec.gamma == (0.5, 0.8)
    assert spec.x0s.shape == (6, 4)
    p1, p2 = plan_sweep(spec), plan_sweep(load_sweep_spec(_write(tmp_path, SMALL, "again.toml")))
    assert [p.key for p in p1.points] == [p.key for p in p2.points]
    assert p1.spec_hash == p2.spec_hash
    assert len({p.key for p in p1.points}) == len(p1.points) == 2 * 2 * 2 * 6
    # the key depends on the parameters and the scenario content, not on names or comments
    renamed = load_sweep_spec(
        _write(tmp_path, SMALL.replace('"small"', '"other"') + "# c\n", "r.toml")
    )
    assert plan_sweep(renamed).spec_hash == p1.spec_hash
    shifted = load_sweep_spec(_write(tmp_path, SMALL.replace("seed = 11", "seed = 12"), "s.toml"))
    assert plan_sweep(shifted).spec_hash != p1.spec_hash


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (("[grid]", "[grid]\nQ = 1"), "grid.Q"),
        (("M = {start = 1, stop = 3, step = 2}", "M = {start = 1, stop = 3}"), "grid.M"),
        (("M = {start = 1, stop = 3, step = 2}", "M = [1.5]"), "grid.M"),
        (("N = [4, 8]", "N = [0]"), "grid.N"),
        (("gamma = [0.5, 0.8]", "gamma = [1.5]"), "grid.gamma"),
        (('name = "paper-certificate"', 'name = "no-such-scenario"'), "scenario"),
        (('kind = "list"', 'kind = "lisst"'), "initial_states[1].kind"),
        (
            ("states = [[-0.8, 0.6, -3.0, -3.0], [0.5, 0.5, 0.0, 0.0]]", "states = [[1.0, 2.0]]"),
            "initial_states[1].states[0]",
        ),
        (("K = 3", "K = 0"), "initial_states[2].K"),
        (
            ('coordinates = ["px", "py", "vx", "vy"]', 'coordinates = ["px", "pz"]'),
            "initial_states[2].coordinates",
        ),
        (("upper = [1.5, 1.5, 2.0, 2.0]", ""), "initial_states[2].upper"),
        (("certificate = true", "certificate = true\nclosed_loop = false"), "compute.certificate"),
        (("certificate = true", "certificate = 1"), "compute.certificate"),
        (("[compute]", "[compute]\nmax_steps = -3"), "compute.max_steps"),
        (("version = 1", "version = 3"), "version"),
    ],
)
def test_spec_errors_name_the_key(tmp_path, change, key):
    old, new = change
    assert old in SMALL
    path = _write(tmp_path, SMALL.replace(old, new, 1))
    with pytest.raises(ConfigurationError) as exc:
        load_sweep_spec(path)
    msg = str(exc.value)
    assert str(path) in msg, msg
    assert f" {key}" in msg or f"{key}:" in msg, msg


def test_spec_errors_misc(tmp_path):
    with pytest.raises(ConfigurationError, match="file not found"):
        load_sweep_spec(tmp_path / "missing.toml")
    bad = _write(tmp_path, "this is = = not toml")
    with pytest.raises(ConfigurationError, match="not valid TOML"):
        load_sweep_spec(bad)
    with pytest.raises(ConfigurationError, match="scenario: missing"):
        sweep_spec_from_dict({"grid": {"N": [3]}})
    with pytest.raises(ConfigurationError, match="no \\(N, M\\) pair"):
        sweep_spec_from_dict({"scenario": "paper", "grid": {"N": [3], "M": [5]}})
    # a scenario file next to the spec, by relative path
    sc = (REPO / "src" / "chmpc" / "scenarios" / "data" / "paper.toml").read_text()
    (tmp_path / "mine.toml").write_text(sc)
    spec = load_sweep_spec(
        _write(tmp_path, '[scenario]\nfile = "mine.toml"\n[grid]\nN = [5]\nM = [2]\n')
    )
    assert spec.scenario.source == str(tmp_path / "mine.toml")
    assert (
        spec.scenario.digest
        == load_sweep_spec(
            _write(tmp_path, '[scenario]\nname = "paper"\n[grid]\nN = [5]\nM = [2]\n', "b.toml")
        ).scenario.digest
    )  # same content, same digest
    with pytest.raises(ScenarioError, match="file not found"):
        load_sweep_spec(_write(tmp_path, '[scenario]\nfile = "nope.toml"\n', "c.toml"))


def test_grid_states_and_safe_only(tmp_path):
    text = """
[scenario]
name = "paper"
[[initial_states]]
kind = "grid"
coordinates = ["px", "py"]
base = [9.0, 9.0, 0.1, -0.1]
axes = [[-1.0, 0.0, 1.0], {start = -1.0, stop = 1.0, num = 5}]
"""
    spec = load_sweep_spec(_write(tmp_path, text))
    assert spec.x0s.shape == (15, 4)
    assert np.allclose(spec.x0s[:, 2:], [0.1, -0.1])
    assert np.allclose(spec.x0s[:5, 0], -1.0) and np.allclose(
        spec.x0s[:5, 1], np.linspace(-1, 1, 5)
    )
    safe = load_sweep_spec(_write(tmp_path, text + "safe_only = true\n", "b.toml"))
    assert 0 < safe.x0s.shape[0] < 15
    assert (paper_barriers(safe.x0s) >= 0).all()


# ------------------------------------------------------------------------------------------
# results: equal to the one-point API, independent of executor and chunking
# ------------------------------------------------------------------------------------------


def test_results_equal_fresh_controllers(tmp_path):
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    rep = run_sweep(spec, tmp_path / "a.db", workers=1, chunk=5, progress=False, keep_results=True)
    assert rep.points_computed == len(rep.results) == 48
    sc = load_scenario("paper-certificate")
    checked = 0
    for r in rep.results[::5]:
        cons = with_gamma(sc.problem.constraints, r.gamma)
        prob = MPCProblem(sc.problem.system, sc.problem.cost, cons, r.N, r.M)
        ctrl = ConstraintHorizonMPC.from_problem(prob, sc.solver, sc.solver_options)
        from chmpc.simulation.closed_loop import simulate

        cl = simulate(ctrl, np.array(r.x0), sc.max_steps, sc.tol, "stop")
        assert (r.status, r.T, r.J, r.min_barrier) == (cl.status, cl.T, cl.J, cl.min_barrier)
        assert r.V_N0 == cl.open_loop_value
        cert = analyze(ctrl, cl)
        assert r.cert_beta == cert.beta and r.cert_alpha == cert.alpha
        assert r.cert_bound == cert.bound and r.cert_theorem_applies == cert.theorem_applies
        fresh = ConstraintHorizonMPC.from_problem(prob, sc.solver, sc.solver_options)
        sc_cert = analyze_states(fresh, np.array(r.x0)[None, :])
        assert r.state_beta == sc_cert.beta
        checked += 1
    assert checked >= 9
    statuses = collections.Counter(r.status for r in rep.results)
    assert statuses["infeasible"] >= 8  # the start with velocity [-3, -3] (every setting)


def test_chunking_does_not_change_results(tmp_path):
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    run_sweep(spec, tmp_path / "c1.db", workers=1, chunk=1, progress=False)
    run_sweep(spec, tmp_path / "c7.db", workers=1, chunk=7, progress=False)
    run_sweep(spec, tmp_path / "c48.db", workers=1, chunk=48, progress=False)
    a = _rows(tmp_path / "c1.db")
    assert a == _rows(tmp_path / "c7.db") == _rows(tmp_path / "c48.db")
    assert len(a) == 48


def test_serial_process_pool_and_dask_give_identical_stores(tmp_path):
    pytest.importorskip("distributed")
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    r1 = run_sweep(spec, tmp_path / "serial.db", workers=1, progress=False)
    r2 = run_sweep(spec, tmp_path / "pool.db", workers=2, chunk=3, progress=False)
    r3 = run_sweep(spec, tmp_path / "dask.db", dask="local", workers=2, chunk=5, progress=False)
    assert (r1.executor, r2.executor, r3.executor) == (
        "serial",
        "process pool",
        "dask LocalCluster",
    )
    assert r2.workers == 2 and r3.workers == 2
    serial = _rows(tmp_path / "serial.db")
    assert len(serial) == 48
    assert serial == _rows(tmp_path / "pool.db")
    assert serial == _rows(tmp_path / "dask.db")
    # the work ran in the pool's worker processes, not in this one (how the tasks spread over
    # the two is up to the machine's load: with the suite on both cores one worker took them all)
    with ResultStore.open_existing(tmp_path / "pool.db") as st:
        workers = {t["worker"] for t in st.tasks()}
    assert 1 <= len(workers) <= 2
    assert all(w.split("@")[0] != str(os.getpid()) for w in workers), workers


def test_resume_skips_stored_points(tmp_path):
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    db = tmp_path / "r.db"
    first = run_sweep(spec, db, workers=1, progress=False)
    assert first.points_computed == 48
    again = run_sweep(spec, db, workers=2, progress=False)
    assert again.points_done_before == 48 and again.points_computed == 0 and again.tasks == 0
    assert "nothing to compute" in again.format()
    with ResultStore.open_existing(db) as st:
        assert len(st.runs()) == 1  # a run with nothing to do leaves no record


def test_store_of_another_sweep_or_corrupt_file(tmp_path):
    spec = load_sweep_spec(_write(tmp_path, SMALL))
    db = tmp_path / "a.db"
    run_sweep(spec, db, workers=1, progress=False)
    other = load_sweep_spec(_write(tmp_path, SMALL.replace("N = [4, 8]", "N = [4]"), "o.toml"))
    with pytest.raises(StoreError, match="another sweep") as exc:
        run_sweep(other, db, workers=1, progress=False)
    assert str(db) in str(exc.value)
    garbage = tmp_path / "g.db"
    garbage.write_bytes(os.urandom(4096))
    with pytest.raises(StoreError, match="not an SQLite database"):
        run_sweep(spec, garbage, workers=1, progress=False)
    foreign = tmp_path / "f.db"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE t (a)")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="not a chmpc results store"):
        run_sweep(spec, foreign, workers=1, progress=False)


# ------------------------------------------------------------------------------------------
# interruption: SIGKILL and Ctrl-C
# ------------------------------------------------------------------------------------------


def _start(spec: Path, db: Path, trace: Path) -> subprocess.Popen:
    env = dict(os.environ, CHMPC_SWEEP_TRACE=str(trace))
    cmd = [sys.executable, "-m", "chmpc.cli", "sweep", str(spec), "--db", str(db)]
    cmd += ["--workers", "2", "--chunk", "3", "--no-progress"]
    return subprocess.Popen(
        cmd,
        cwd=spec.parent,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _committed(db: Path) -> int:
    try:
        con = sqlite3.connect(db, timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM results").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _wait_for(proc: subprocess.Popen, db: Path, at_least: int, timeout: float = 60.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        n = _committed(db) if db.exists() else 0
        if n >= at_least:
            return n
        if proc.poll() is not None:
            pytest.fail(f"the sweep ended before it could be interrupted: {proc.stderr.read()}")
        time.sleep(0.02)
    pytest.fail("the sweep did not commit anything in time")


def _cleanup(proc: subprocess.Popen) -> None:
    """Kill what is left of the process group this test started."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_sigkill_then_resume_gives_the_uninterrupted_store(tmp_path):
    spec_path = _write(tmp_path, KILL)
    spec = load_sweep_spec(spec_path)
    total = len(plan_sweep(spec).points)
    db, trace = tmp_path / "killed.db", tmp_path / "trace.txt"
    proc = _start(spec_path, db, trace)
    try:
        _wait_for(proc, db, at_least=30)
        os.kill(proc.pid, signal.SIGKILL)  # kill -9 of the sweep's main process only
        proc.wait(timeout=10)
        con = sqlite3.connect(db)
        snapshot = {r[0] for r in con.execute("SELECT key FROM results")}
        run_status = con.execute("SELECT status FROM runs").fetchall()
        workers = {
            int(w.split("@")[0]) for (w,) in con.execute("SELECT DISTINCT worker FROM tasks")
        }
        con.close()
        assert 30 <= len(snapshot) < total, "kill the sweep half-way"
        assert run_status == [("running",)]  # killed: the run never finished
        # orphaned pool workers notice that their parent is gone and exit by themselves
        t0 = time.monotonic()
        while any(_alive(p) for p in workers) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers)
    finally:
        _cleanup(proc)

    again = _start(spec_path, db, trace)
    out, err = again.communicate(timeout=120)
    assert again.returncode == 0, err
    assert f"{len(snapshot)} already in the store" in out

    ref = tmp_path / "reference.db"
    run_sweep(spec, ref, workers=2, chunk=7, progress=False)
    assert _rows(db) == _rows(ref)
    assert len(_rows(db)) == total

    # no committed point was computed twice; every point was computed
    counts = collections.Counter(trace.read_text().split())
    assert set(counts) == {p.key for p in plan_sweep(spec).points}
    assert all(counts[k] == 1 for k in snapshot)
    with ResultStore.open_existing(db) as st:
        runs = {t["key"]: t["run"] for t in st.timings()}
        assert [r["status"] for r in st.runs()] == ["running", "complete"]
    assert {k for k, r in runs.items() if r == 1} == snapshot


def test_ctrl_c_keeps_what_was_committed(tmp_path):
    spec_path = _write(tmp_path, KILL)
    db, trace = tmp_path / "int.db", tmp_path / "trace.txt"
    proc = _start(spec_path, db, trace)
    try:
        _wait_for(proc, db, at_least=20)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal reaches the whole group
        out, err = proc.communicate(timeout=30)
    finally:
        _cleanup(proc)
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err
    assert "Traceback" not in err, err
    with ResultStore.open_existing(db) as st:
        n = st.count()
        assert [r["status"] for r in st.runs()] == ["interrupted"]
    assert n >= 20
    rep = run_sweep(load_sweep_spec(spec_path), db, workers=1, progress=False)
    assert rep.points_done_before == n


# ------------------------------------------------------------------------------------------
# sampling in the safe set
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["hit-and-run", "rejection"])
def test_samples_satisfy_the_constraints_and_are_reproducible(method):
    sc = load_scenario("paper")
    ss = SafeSet.from_scenario(sc, lower=[-1.5, -1.5, -2, -2], upper=[1.5, 1.5, 2, 2])
    X = ss.sample(400, seed=5, method=method)
    assert X.shape == (400, 4)
    assert (paper_barriers(X) >= -1e-12).all()
    assert (paper_speed(X) <= 2 + 1e-12).all()
    assert (np.abs(X[:, :2]) <= 1.5 + 1e-12).all()
    assert ss.contains(X).all()
    assert np.array_equal(X, ss.sample(400, seed=5, method=method))
    assert not np.array_equal(X, ss.sample(400, seed=6, method=method))
    assert np.array_equal(X[:150], ss.sample(150, seed=5, method=method))  # prefix property
    # the samples spread over the set: both barriers come close to zero, speeds near 2
    assert paper_barriers(X).min(axis=0).max() < 0.1
    assert paper_speed(X).max() > 1.7
    assert len(np.unique(X[:, 0])) == 400


def _hit_and_run_reference(ss, K: int, seed: int, burn_in: int, thin: int) -> np.ndarray:
    """The hit-and-run chain written plainly (the sampler's code before its second pass)."""
    rng = np.random.default_rng(seed)
    A, b = ss._A, ss._b
    x = ss.center.copy()
    out = np.empty((K, ss.dim))
    kept = 0
    for step in range(1, burn_in + K * thin + 1):
        d = rng.standard_normal(ss.dim)
        d /= np.linalg.norm(d)
        Ad = A @ d
        slack = np.maximum(b - A @ x, 0.0)
        pos, neg = Ad > 1e-15, Ad < -1e-15
        tmax = np.min(slack[pos] / Ad[pos]) if pos.any() else np.inf
        tmin = np.max(slack[neg] / Ad[neg]) if neg.any() else -np.inf
        x_new = x + (tmin + rng.random() * (tmax - tmin)) * d
        if np.all(A @ x_new <= b):
            x = x_new
        if step > burn_in and (step - burn_in) % thin == 0:
            out[kept] = x
            kept += 1
    return ss.full(out)


@pytest.mark.parametrize("seed", range(6))
def test_hit_and_run_draws_the_chain_of_its_plain_formulation(seed):
    """The sampler's chain is the plain formulation's, bit for bit (stored sweeps and
    certify_set results depend on the samples of a seed)."""
    sc = load_scenario(["paper", "paper-certificate", "tracking"][seed % 3])
    coords = None if seed < 3 else [0, 1]
    ss = SafeSet.from_scenario(sc, coords, lower=-1.5 - seed / 4, upper=1.5 + seed / 3)
    rng = np.random.default_rng(seed)
    K, burn_in, thin = int(rng.integers(1, 60)), int(rng.integers(0, 80)), int(rng.integers(1, 9))
    got = ss.sample(K, seed=seed, burn_in=burn_in, thin=thin)
    assert got.tobytes() == _hit_and_run_reference(ss, K, seed, burn_in, thin).tobytes()


def test_samples_on_chosen_coordinates_with_the_others_fixed():
    sc = load_scenario("paper")
    ss = SafeSet.from_scenario(
        sc, coords=["px", "py"], base=[0, 0, 0.3, -0.2], lower=-1, upper=1, margin=0.05
    )
    X = ss.sample(200, seed=1)
    assert np.allclose(X[:, 2:], [0.3, -0.2])
    assert (paper_barriers(X) >= 0.05 - 1e-12).all()
    assert (np.abs(X[:, :2]) <= 1 + 1e-12).all()


def test_sampling_errors_name_the_problem():
    sc = load_scenario("paper")
    with pytest.raises(ConfigurationError, match="upper: the safe set is unbounded in px"):
        SafeSet.from_scenario(sc)
    with pytest.raises(ConfigurationError, match="velocity"):
        SafeSet.from_scenario(sc, coords=["px", "py"], base=[0, 0, 3, 0], lower=-1, upper=1)
    with pytest.raises(ConfigurationError, match="empty interior"):
        SafeSet.from_scenario(sc, coords=["px", "py"], lower=[-1, -1], upper=[-0.9, -0.9])
    with pytest.raises(ConfigurationError, match="method"):
        SafeSet.from_scenario(sc, lower=-1, upper=1).sample(3, method="gibbs")
    ss = SafeSet.from_scenario(sc, default_bound=1.5)  # the unbounded sides get +-1.5
    assert ss.contains(ss.sample(50, seed=0)).all()


# ------------------------------------------------------------------------------------------
# certificate over a set
# ------------------------------------------------------------------------------------------


def test_certificate_over_a_set(tmp_path):
    sc = load_scenario("paper-certificate")
    cert = certify_set(
        sc.source.split(":")[1],
        N=8,
        M=3,
        K=24,
        seed=2,
        coords=["px", "py"],
        workers=1,
        progress=False,
    )
    assert cert.K == 24 and cert.samples.shape == (24, 4)
    assert cert.feasible.all()
    fin = np.isfinite(cert.state_beta)
    assert fin.all()
    # beta over the set is the largest per-sample beta, attained at argmax, and it is the
    # beta of analyze_states over all the samples (up to the solvers' warm starts)
    assert cert.beta == pytest.approx(float(cert.state_beta.max()), abs=0)
    assert cert.state_beta[cert.argmax] == cert.beta
    ctrl = sc.controller(8, 3)
    whole = analyze_states(ctrl, cert.samples)
    assert whole.beta == pytest.approx(cert.beta, rel=1e-9)
    assert whole.beta_argmax[1] == cert.argmax
    # per sample: the column of analyze_states at that sample alone
    k = 7
    assert analyze_states(sc.controller(8, 3), cert.samples[k : k + 1]).beta == cert.state_beta[k]
    # beta against K: non-decreasing, the max over the first k samples, raised at the records
    assert (np.diff(cert.beta_vs_K) >= 0).all()
    for k in (1, 5, 24):
        assert cert.beta_vs_K[k - 1] == cert.state_beta[:k].max()
    assert cert.records[0] == 0 and cert.records[-1] == cert.argmax
    # nested sample sets (prefix property): fewer samples, never a larger beta
    small = certify_set(
        "paper-certificate", N=8, M=3, K=10, seed=2, coords=["px", "py"], workers=1, progress=False
    )
    assert np.array_equal(small.samples, cert.samples[:10])
    assert small.beta == cert.beta_vs_K[9] <= cert.beta
    # alpha and the bounds follow from beta
    assert cert.alpha == alpha_from_beta(cert.beta, 3)
    if cert.theorem_applies:
        assert np.allclose(cert.bounds, cert.state_VN / cert.alpha)
    else:
        assert np.isnan(cert.bounds).all() and cert.bound_reason
    files = write_set_certificate(cert, tmp_path / "cs", sc.problem.constraints)
    names = {f.name for f in files}
    assert {"certify_set.json", "samples.csv", "beta_vs_K.png", "samples.png"} <= names


def test_certificate_over_a_set_with_a_bound():
    """A small set near the origin of paper-certificate where alpha > 0 at M = 5."""
    cert = certify_set(
        "paper-certificate",
        N=20,
        M=5,
        K=12,
        seed=0,
        coords=["px", "py"],
        lower=[0.0, 0.0],
        upper=[0.3, 0.3],
        workers=1,
        progress=False,
    )
    assert cert.beta is not None and cert.beta < cert.beta_threshold
    assert cert.theorem_applies and cert.alpha > 0
    assert np.allclose(cert.bounds, cert.state_VN / cert.alpha)
    text = cert.format()
    assert "J(x) <= V_N(x)/alpha for a start x only if Assumption 1 holds" in text
    assert "the bound can fail at a sampled start" in text  # it is no claim about each start
    # one bound per inequality over the same samples: never below the paper's form (but for
    # its accuracy margin), and each row's largest entry recomputed from the stored entries
    from chmpc.certificates.per_inequality import VALUE_RTOL

    assert cert.sharp_alpha is not None and cert.sharp_alpha <= 1.0
    assert cert.sharp_alpha >= cert.alpha - VALUE_RTOL * (1.0 + cert.beta)
    assert "one bound per inequality" in text
    doc = cert.to_dict()
    assert doc["per_inequality_alpha_estimate"] == pytest.approx(cert.sharp_alpha)
    assert "can fail even at a sampled start" in doc["what_the_bound_means"]


# ------------------------------------------------------------------------------------------
# feasibility maps
# ------------------------------------------------------------------------------------------


def test_feasibility_map_marks_the_paper_start_feasible_and_fast_starts_infeasible():
    slow = feasibility_map(
        "paper", N=[20], M=[5], xs=[-0.8], ys=[0.6], base=PAPER_X0, workers=1, progress=False
    )
    assert slow.feasible[(20, 5)].shape == (1, 1)
    assert slow.feasible[(20, 5)][0, 0]
    assert slow.status[(20, 5)][0, 0] == "ok"
    direct = load_scenario("paper").simulate(20, 5)
    assert slow.J[(20, 5)][0, 0] == direct.J
    fast = feasibility_map(
        "paper",
        N=[20],
        M=[5],
        xs=[-0.8],
        ys=[0.6],
        base=[0, 0, -3.0, -3.0],
        workers=1,
        progress=False,
    )
    assert not fast.feasible[(20, 5)][0, 0]
    assert fast.status[(20, 5)][0, 0] == "infeasible at start"
    assert np.isnan(fast.J[(20, 5)][0, 0])


def test_feasibility_map_grid(tmp_path):
    sc = load_scenario("paper-certificate")
    fmap = feasibility_map(
        "paper-certificate",
        N=[4, 8],
        M=[1, 6],
        nx=4,
        ny=3,
        xlim=(-1, 1),
        ylim=(-0.5, 1.5),
        workers=1,
        progress=False,
    )
    assert fmap.settings == [(4, 1), (8, 1), (8, 6)]  # (4, 6) is skipped
    assert fmap.report.skipped_pairs == [(4, 6)]
    for key in fmap.settings:
        assert fmap.status[key].shape == (3, 4)
        # from rest, a safe start is feasible (u = 0 keeps it where it is); a start far
        # outside the safe set is not (the CBF asks h to recover by gamma |h| in one step)
        X = np.array([[x, y, 0, 0] for y in fmap.ys for x in fmap.xs])
        h = paper_barriers(X).min(axis=1).reshape(3, 4)
        at_start = fmap.status[key] == "infeasible at start"
        assert not at_start[h >= 0].any()
        assert at_start[h < -0.2].all() and (h < -0.2).any()
        ok = fmap.status[key] == "ok"
        assert np.isfinite(fmap.J[key][ok]).all() and np.isnan(fmap.J[key][~ok]).all()
        assert (fmap.min_barrier[key][fmap.feasible[key]] >= -1e-9).all()
    files = write_map(fmap, tmp_path / "m", sc.problem.constraints)
    assert {"map.csv", "map.json", "map_status.png", "map_J.png", "map_min_barrier.svg"} <= {
        f.name for f in files
    }


# ------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------


def test_cli_sweep_and_results(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = _write(tmp_path, SMALL)
    assert sweep_main(["sweep", str(spec), "--workers", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "48 computed" in out and "spec.db" in out
    assert (tmp_path / "spec.db").is_file()  # default store: the spec's name with .db
    assert sweep_main(["sweep", str(spec), "--workers", "1", "--no-progress"]) == 0
    assert "48 already in the store" in capsys.readouterr().out
    assert sweep_main(["results", "spec.db", "--csv", "r.csv"]) == 0
    out = capsys.readouterr().out
    assert "48 of 48 points done (complete)" in out and (tmp_path / "r.csv").is_file()
    (tmp_path / "junk.db").write_text("junk")
    assert sweep_main(["sweep", str(spec), "--db", "junk.db", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "junk.db" in err and "not an SQLite database" in err
    assert sweep_main(["sweep", str(tmp_path / "nope.toml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_cli_map_and_certify_set(tmp_path, capsys):
    args = ["map", "paper-certificate", "-N", "6", "-M", "2", "--grid", "3", "--workers", "1"]
    assert sweep_main([*args, "--no-progress", "--out", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out
    assert "3 x 3 starts" in out and (tmp_path / "m" / "map_status.png").is_file()
    args = [
        "certify-set",
        "paper-certificate",
        "-N",
        "6",
        "-M",
        "2",
        "-K",
        "8",
        "--coords",
        "px",
        "py",
    ]
    assert sweep_main([*args, "--workers", "1", "--no-progress", "--json", "-"]) == 0
    captured = capsys.readouterr()
    import json

    doc = json.loads(captured.out)
    assert doc["K"] == 8 and doc["coordinates"] == ["px", "py"] and doc["beta_estimate"] > 0
    assert "beta over the samples" in captured.err


def test_every_subcommand_has_a_handler():
    import argparse

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert {"sweep", "results", "certify-set", "map", "simulate", "reproduce"} <= set(sub.choices)
    for name, p in sub.choices.items():
        assert callable(p.get_default("handler")), name


def test_compute_options_and_build_errors():
    with pytest.raises(ConfigurationError, match="compute.certificate"):
        ComputeOptions(closed_loop=False, certificate=True)
    with pytest.raises(ConfigurationError, match="nothing to compute"):
        ComputeOptions(closed_loop=False)
    with pytest.raises(ConfigurationError, match="grid.gamma"):
        SweepSpec.build("paper", N=[5], M=[2], gamma=[0.0])
    with pytest.raises(ConfigurationError, match="initial_states"):
        SweepSpec.build("paper", N=[5], M=[2], x0s=[[1.0, 2.0]])
    assert isinstance(StoreError("x"), ChmpcError)


def test_the_python_snippet_of_docs_sweeps_guards_the_pool():
    """The snippet runs as a script: run_sweep is called under `if __name__ == "__main__":`."""
    import ast
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "sweeps.md").read_text()
    snippet = re.findall(r"```python\n(.*?)```", doc, re.S)[-1]
    tree = ast.parse(snippet)
    guards = [
        n
        for n in tree.body
        if isinstance(n, ast.If)
        and "__name__" in ast.unparse(n.test)
        and "__main__" in ast.unparse(n.test)
    ]
    assert len(guards) == 1
    calls = [
        n for n in ast.walk(tree) if isinstance(n, ast.Call) and ast.unparse(n.func) == "run_sweep"
    ]
    inside = {id(n) for n in ast.walk(guards[0])}
    assert calls and all(id(c) in inside for c in calls)


def test_set_per_inequality_equals_analyze_states_over_the_same_samples():
    """The sweep's per-sample entries, reduced row by row, give analyze_states' per-row alpha."""
    from chmpc.certificates import analyze_states
    from chmpc.certificates.scope import theorem1_horizons
    from chmpc.certificates.sets import set_per_inequality
    from chmpc.studies.worker import _entries_json

    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(20, 5)
    X = sc.simulate(20, 5).states[:12:2]  # feasible states
    whole = analyze_states(ctrl, X).per_inequality
    single = [_entries_json(analyze_states(ctrl, x[None, :]).extras["entries"]) for x in X]
    adm = theorem1_horizons(sc.problem.with_horizons(20, 5))
    got = set_per_inequality(adm, 20, single, usable=True)
    assert whole.applies and got["sharp_M_eff"] == whole.M_eff
    assert got["sharp_alpha"] == pytest.approx(whole.alpha, rel=1e-12)
    assert [c["M"] for c in got["sharp_candidates"]] == [1, 2, 3, 4, 5]


def test_an_empty_dask_address_is_an_error_before_the_store_is_written(tmp_path, capsys):
    """``--dask ''`` ran the process pool (an empty address is no cluster)."""
    from chmpc.cli import main

    db = tmp_path / "s.db"
    rc = main(["sweep", str(EXAMPLE), "--dask", "", "--db", str(db), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "--dask: expected a scheduler address" in err and not db.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--chunk", "100000000000000000000"], "--chunk: must be between 1 and"),
    ],
)
def test_executor_options_are_checked_before_the_store_is_written(tmp_path, capsys, args, message):
    from chmpc.cli import main

    db = tmp_path / "s.db"
    rc = main(["sweep", str(EXAMPLE), *args, "--db", str(db), "--no-progress"])
    assert rc == 2 and message in capsys.readouterr().err and not db.exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[grid]\nN = {start = 1, stop = 100000000, step = 1}\n",
            "grid.N: 1e+08 values, more than",
        ),
        ("[grid]\nN = {start = 1, stop = 2, num = 10000000}\n", "grid.N.num: 1e+07 values"),
        ("[monte_carlo]\nruns = 100000000000\n", "monte_carlo.runs: 1e+11 runs, more than"),
        (
            '[[initial_states]]\nkind = "samples"\nK = 1000000000\n',
            "initial_states[0].K: 1e+09 samples, more than",
        ),
    ],
)
def test_a_sweep_that_asks_for_too_many_points_is_an_error_before_any_work(
    tmp_path, capsys, text, message
):
    """They ran with no output (a grid of 1e8) or died of MemoryError (K = 1e9, runs = 1e11)."""
    from chmpc.cli import main

    spec = tmp_path / "big.toml"
    spec.write_text('version = 2\nname = "big"\nscenario = "paper"\n' + text)
    rc = main(["sweep", str(spec), "--db", str(tmp_path / "s.db"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "CHMPC_MAX_POINTS" in err, err
    assert not (tmp_path / "s.db").exists()


def test_certify_set_refuses_a_sample_count_beyond_the_limit(capsys):
    from chmpc.cli import main

    rc = main(["certify-set", "paper", "-K", "1000000000", "--no-progress"])
    assert rc == 2 and "K: 1e+09 samples, more than" in capsys.readouterr().err


def test_an_interrupt_right_after_a_commit_counts_what_the_store_holds(tmp_path, monkeypatch):
    """A Ctrl-C between a task's commit and its count printed fewer points than were stored."""
    from chmpc.studies.run import SweepInterrupted

    spec = load_sweep_spec(_write(tmp_path, SMALL))
    real, calls = ResultStore.add_task, []

    def add_then_interrupt(self, rec, run, i):
        n = real(self, rec, run, i)
        calls.append(n)
        if len(calls) == 2:
            raise KeyboardInterrupt  # after the commit, before the caller counted it
        return n

    monkeypatch.setattr(ResultStore, "add_task", add_then_interrupt)
    db = tmp_path / "i.db"
    with pytest.raises(SweepInterrupted) as ei:
        run_sweep(spec, db, workers=1, chunk=4, progress=False)
    with ResultStore.open_existing(db) as st:
        stored = st.count()
    assert stored == sum(calls) == 8 and ei.value.report.points_computed == stored


def test_pool_workers_start_with_one_blas_thread(monkeypatch):
    """The process pool's workers get one BLAS thread (unless the environment sets it), and
    the parent's environment is left as it was."""
    import os

    from chmpc.studies.executors import BLAS_THREAD_VARIABLES, _ProcessExecutor

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # set by the user: kept
    before = {v: os.environ.get(v) for v in BLAS_THREAD_VARIABLES}
    ex = _ProcessExecutor(1)
    ex.start()
    try:
        seen = ex._pool.submit(os.getenv, "OPENBLAS_NUM_THREADS").result()
        omp = ex._pool.submit(os.getenv, "OMP_NUM_THREADS").result()
        mkl = ex._pool.submit(os.getenv, "MKL_NUM_THREADS").result()
    finally:
        ex.close()
    assert (seen, omp, mkl) == ("1", "1", "3")
    assert {v: os.environ.get(v) for v in BLAS_THREAD_VARIABLES} == before
