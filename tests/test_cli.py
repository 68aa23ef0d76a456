"""Tests of the ``chmpc`` command line (``chmpc.cli``).

The CLI runs in-process through ``chmpc.cli.main`` (output captured with ``capsys``); one
test runs it in a real subprocess to check the exit codes the shell sees.  Ground truths: the
library API on the same scenario, the paper's dynamics (exact zero-order hold of the double
integrator), constraints and barrier functions written down here from the paper.
"""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

import chmpc
from chmpc.certificates.analysis import analyze
from chmpc.certificates.theorem1 import alpha_from_beta
from chmpc.scenarios.builtin import builtin_scenarios
from chmpc.scenarios.loader import load_scenario

SIMULATE_KEYS = {
    "scenario",
    "N",
    "M",
    "status",
    "closed_loop_cost",
    "open_loop_value",
    "steps",
    "converged",
    "states",
    "inputs",
    "min_barrier",
    "solver",
    "solve_time_median_s",
}
ANALYZE_KEYS = {
    "samples",
    "is_certificate",
    "M_eff",
    "beta",
    "beta_matrix",
    "alpha",
    "bound",
    "beta_rows_max",
    "excluded_entries",
    "excluded_samples",
    "uncovered_entries",
    "stability_constraint_horizon",
    "theorem_applies",
    "a_posteriori",
    "bracket",
}
TIMING_KEYS = {"solve_time_median_s", "solve_time_p90_s"}


def _paper_dynamics(dt):
    """Exact zero-order hold of the 2-D double integrator, state [px, py, vx, vy]."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    A = np.block([[eye, dt * eye], [zero, eye]])
    B = np.vstack([0.5 * dt**2 * eye, dt * eye])
    return A, B


def _paper_barriers(X):
    X = np.atleast_2d(X)
    return np.stack([5 / 9 * X[:, 0] + X[:, 1] + 0.5 / 9, X[:, 0] - X[:, 1] + 1.6], axis=1)


def _one_error_line(rc, out, err):
    assert rc == 2, (rc, err)
    assert out == ""
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "error" in err


# a scenario written from the paper (not copied from the built-in file); x0 moves too fast
INFEASIBLE_TOML = """
name = "too-fast"
description = "paper system with |vx| + |vy| = 6 at the start"

[system]
Ac = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
Bc = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
dt = 0.2

[cost]
Q = [1.0, 1.0, 1.0, 1.0]
R = [10.0, 10.0]

[inputs]
lower = [-2.0, -2.0]
upper = [2.0, 2.0]

[[state_constraints]]
name = "velocity"
H = [[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, -1.0], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, -1.0, -1.0]]
h = [2.0, 2.0, 2.0, 2.0]

[horizon]
N = 6
M = 2

[simulation]
x0 = [-0.8, 0.6, -3.0, -3.0]
"""


@pytest.fixture
def infeasible_toml(tmp_path):
    p = tmp_path / "too_fast.toml"
    p.write_text(INFEASIBLE_TOML)
    return p


# ---------------------------------------------------------------------------------------------
# scenarios, simulate
# ---------------------------------------------------------------------------------------------


def test_scenarios_lists_the_builtins(capsys):
    rc, out, err = run_cli(capsys, "scenarios")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    names = [line.split()[0] for line in lines]
    assert {"paper", "paper-certificate"} <= set(names)
    assert len(names) == len(builtin_scenarios())
    for line in lines:
        name = line.split()[0]
        assert builtin_scenarios()[name] in line


@pytest.fixture(scope="module")
def paper_n20_m3():
    """The library's own closed loop of `paper` at N = 20, M = 3, 400 steps."""
    return load_scenario("paper").simulate(20, 3, max_steps=400)


def test_simulate_prints_a_summary_with_J(capsys, paper_n20_m3):
    rc, out, err = run_cli(capsys, "simulate", "paper", "-N", "20", "-M", "3", "--steps", "400")
    assert rc == 0 and err == ""
    res = paper_n20_m3
    assert "scenario paper: N=20 M=3" in out
    assert f"closed-loop cost J = {res.J:.6g}" in out
    assert f"V_N(x0) = {res.open_loop_value:.6g}" in out
    assert f"status {res.status} after {res.T} steps" in out


def test_simulate_json_file(capsys, tmp_path, paper_n20_m3):
    target = tmp_path / "sub" / "res.json"
    target.parent.mkdir()  # chmpc creates --out folders only, not the folder of a --json file
    rc, out, err = run_cli(
        capsys, "simulate", "paper", "-N", "20", "-M", "3", "--steps", "400", "--json", target
    )
    assert rc == 0 and err == ""
    assert "closed-loop cost J" in out  # the summary stays on stdout
    doc = json.loads(target.read_text())
    assert SIMULATE_KEYS <= set(doc)
    res = paper_n20_m3
    assert (doc["scenario"], doc["N"], doc["M"], doc["solver"]) == ("paper", 20, 3, "daqp")
    assert doc["status"] == res.status == "ok" and doc["converged"] is True
    T = doc["steps"]
    assert T == res.T
    X, U = np.array(doc["states"]), np.array(doc["inputs"])
    assert X.shape == (T + 1, 4) and U.shape == (T, 2)
    np.testing.assert_allclose(X, res.states, rtol=0, atol=1e-12)
    # ground truth from the paper: dynamics, input box, velocity set, barriers, cost
    A, B = _paper_dynamics(0.2)
    np.testing.assert_allclose(X[1:], X[:-1] @ A.T + U @ B.T, atol=1e-12)
    np.testing.assert_allclose(X[0], [-0.8, 0.6, -0.45, 0.65])
    assert np.abs(U).max() <= 2 + 1e-9
    assert (np.abs(X[1:, 2]) + np.abs(X[1:, 3])).max() <= 2 + 1e-9
    assert doc["min_barrier"] == pytest.approx(_paper_barriers(X).min(), abs=1e-12)
    assert doc["min_barrier"] >= -1e-9
    J = float(np.sum(X[:-1] ** 2) + 10.0 * np.sum(U**2))  # Q = I, R = 10 I
    assert doc["closed_loop_cost"] == pytest.approx(J, rel=1e-12)
    assert doc["open_loop_value"] == pytest.approx(res.open_loop_value, rel=1e-12)
    assert isinstance(doc["solve_time_median_s"], float) and doc["solve_time_median_s"] >= 0


def test_simulate_json_stdout_is_one_document(capsys, tmp_path):
    argv = ["simulate", "paper", "-N", "20", "-M", "3", "--steps", "400"]
    rc, out, err = run_cli(capsys, *argv, "--json", "-")
    assert rc == 0
    doc = json.loads(out)  # the whole of stdout is one JSON document
    assert SIMULATE_KEYS <= set(doc)
    assert "closed-loop cost J" in err and "closed-loop cost" not in out
    target = tmp_path / "res.json"
    run_cli(capsys, *argv, "--json", target)
    ref = json.loads(target.read_text())
    assert {k: v for k, v in doc.items() if k not in TIMING_KEYS} == {
        k: v for k, v in ref.items() if k not in TIMING_KEYS
    }


def test_simulate_out_dir(capsys, tmp_path, paper_n20_m3):
    out_dir = tmp_path / "run"
    rc, out, err = run_cli(
        capsys, "simulate", "paper", "-N", "20", "-M", "3", "--steps", "400", "--out", out_dir
    )
    assert rc == 0 and err == ""
    assert {p.name for p in out_dir.iterdir()} == {
        "result.json",
        "trajectory.csv",
        "trajectory.png",
    }
    doc = json.loads((out_dir / "result.json").read_text())
    assert SIMULATE_KEYS <= set(doc) and doc["steps"] == paper_n20_m3.T
    with (out_dir / "trajectory.csv").open() as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    for col in ("k", "px", "py", "vx", "vy", "ax", "ay", "stage_cost", "h1", "h2"):
        assert col in header
    assert len(body) == paper_n20_m3.T + 1
    px = [float(r[header.index("px")]) for r in body]
    np.testing.assert_allclose(px, paper_n20_m3.states[:, 0], atol=1e-12)
    assert (out_dir / "trajectory.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert str(out_dir / "trajectory.png") in out


@pytest.mark.parametrize("name", ["result.json", "trajectory.csv", "trajectory.png"])
def test_simulate_out_refuses_a_planted_symlink(capsys, tmp_path, name):
    """A link planted in --out is not written through (it pointed outside the folder)."""
    out_dir, outside = tmp_path / "run", tmp_path / "outside.txt"
    out_dir.mkdir()
    outside.write_text("keep me\n")
    (out_dir / name).symlink_to(outside)
    rc, out, err = run_cli(capsys, "simulate", "paper", "-N", "6", "-M", "1", "--out", out_dir)
    assert rc == 2 and "symbolic link" in err and name in err
    assert len(err.strip().splitlines()) == 1  # one line, no traceback
    assert outside.read_text() == "keep me\n"


def test_figures_refuse_a_planted_symlink(tmp_path):
    import matplotlib.pyplot as plt

    from chmpc.errors import ConfigurationError
    from chmpc.reports.figures import save_figure

    outside = tmp_path / "elsewhere.svg"
    outside.write_text("keep\n")
    (tmp_path / "fig.svg").symlink_to(outside)
    with pytest.raises(ConfigurationError, match="symbolic link"):
        save_figure(plt.figure(), tmp_path / "fig")
    assert outside.read_text() == "keep\n"


# ---------------------------------------------------------------------------------------------
# analyze
# ---------------------------------------------------------------------------------------------


def test_analyze_json_matches_the_api(capsys):
    rc, out, err = run_cli(capsys, "analyze", "paper-certificate", "-M", "10", "--json", "-")
    assert rc == 0
    doc = json.loads(out)
    assert SIMULATE_KEYS | ANALYZE_KEYS <= set(doc)
    assert "Theorem 1, the paper's one beta (proof set, certificate)" in err
    assert "M' = 10, Ñ' = 10" in err
    assert "Theorem 1, one bound per inequality (proof set, certificate)" in err
    assert "a posteriori alpha" in err and "bracket on the infinite-horizon optimum" in err
    assert "certified: the closed-loop cost is at most" in err

    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(None, 10)
    res = sc.simulate(None, 10, on_infeasible="stop")
    cert = analyze(ctrl, res)
    assert (doc["N"], doc["M"], doc["M_eff"]) == (20, 10, 10) == (cert.N, cert.M, cert.M_eff)
    assert doc["samples"] == "proof" and doc["is_certificate"] is True
    assert doc["closed_loop_cost"] == pytest.approx(res.J, rel=1e-12)
    # the matrix of the proof set: 7b at x(k), 7b along the prediction, 7a; one column a step
    mat = doc["beta_matrix"]
    assert len(mat) == cert.M_eff + 1 and all(len(row) == res.T for row in mat)
    for row, ref in zip(mat, cert.beta_matrix, strict=True):
        for v, r in zip(row, ref, strict=True):
            if np.isfinite(r):
                assert v == pytest.approx(r, rel=1e-9, abs=1e-12)
            else:
                assert v is None
    assert doc["excluded_entries"] == [dict(e) for e in cert.excluded]
    assert doc["excluded_samples"] == len({e["sample"] for e in cert.excluded})
    assert doc["uncovered_entries"] == 0
    assert doc["beta_rows_max"] == pytest.approx(cert.beta_rows_max, rel=1e-9)
    assert doc["alpha"] == pytest.approx(cert.alpha, rel=1e-9)
    assert doc["bound"] == pytest.approx(cert.bound, rel=1e-9)
    assert doc["stability_constraint_horizon"] == cert.stability_constraint_horizon
    assert doc["theorem_applies"] is True is cert.theorem_applies
    # and consistent in itself
    finite = [v for row in mat for v in row if v is not None]
    beta = max(finite)
    assert doc["beta"] == pytest.approx(beta, rel=1e-12)
    assert [max(v for v in row if v is not None) for row in mat] == pytest.approx(
        doc["beta_rows_max"], rel=1e-12
    )
    assert doc["alpha"] == pytest.approx(alpha_from_beta(beta, 10), rel=1e-12)
    assert doc["alpha"] == pytest.approx(1 - beta**11 / (beta + 1) ** 9, rel=1e-9)
    assert doc["bound"] == pytest.approx(doc["open_loop_value"] / doc["alpha"], rel=1e-12)
    assert doc["alpha"] * doc["closed_loop_cost"] <= doc["open_loop_value"] * (1 + 1e-9)
    r = (math.log1p(beta) + math.log(beta)) / (math.log1p(beta) - math.log(beta))
    assert doc["stability_constraint_horizon"] == math.floor(r) + 1
    # the other certificates, side by side
    post, brk = doc["a_posteriori"], doc["bracket"]
    assert post["applies"] and post["alpha"] * doc["closed_loop_cost"] <= doc["open_loop_value"] * (
        1 + 1e-9
    )
    assert brk["applies"] and brk["V_N_full"] <= doc["closed_loop_cost"] * (1 + 1e-9)
    assert brk["ratio_J_over_V_N_full"] == pytest.approx(
        doc["closed_loop_cost"] / brk["V_N_full"], rel=1e-12
    )


def test_analyze_where_the_theorem_does_not_apply(capsys):
    # M = N is certified with Ñ' >= 1; here alpha <= 0 for every admissible M'
    rc, out, err = run_cli(
        capsys, "analyze", "paper-certificate", "-N", "6", "-M", "6", "--json", "-"
    )
    assert rc == 0
    doc = json.loads(out)
    assert doc["theorem_applies"] is False and doc["bound"] is None
    assert doc["admissible_M"] == [1, 2, 3, 4, 5]
    assert "for every admissible M'" in doc["bound_reason"]
    assert "Theorem 1, the paper's one beta (proof set" in err and "not claimed" in err
    # M = 0: no constraint horizon, but the a-posteriori estimate still applies
    rc, out, err = run_cli(capsys, "analyze", "paper", "-N", "6", "-M", "0", "--json", "-")
    doc = json.loads(out)
    assert rc == 0 and doc["M_eff"] is None and "M = 0" in doc["bound_reason"]
    assert doc["a_posteriori"]["alpha"] is not None
    # the paper's estimate says that it is one
    rc, out, err = run_cli(
        capsys, "analyze", "paper-certificate", "-M", "8", "--samples", "trajectory"
    )
    assert rc == 0 and "trajectory set, estimate" in out


INFEASIBLE_START = """
version = 2
name = "inf"
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.0], [0.1]]
[cost]
Q = [1.0, 1.0]
R = [1.0]
[inputs]
lower = [-0.01]
upper = [0.01]
[[state_constraints]]
name = "wall"
H = [[1.0, 0.0]]
h = [1.0]
[horizon]
N = 5
[simulation]
x0 = [0.99, 5.0]
"""


def test_analyze_of_an_infeasible_start_is_an_error_as_in_simulate(capsys, tmp_path):
    """It exited 0 and printed J = 0 for a loop that never ran."""
    p = tmp_path / "inf.toml"
    p.write_text(INFEASIBLE_START)
    for cmd in ("simulate", "analyze"):
        rc, out, err = run_cli(capsys, cmd, p)
        assert rc == 2 and err.count("\n") == 1, cmd
        assert "solve failed at step 0 (infeasible)" in err and "J = 0" not in out


def test_analyze_says_when_its_bounds_are_over_a_truncated_loop(capsys):
    rc, out, _ = run_cli(capsys, "analyze", "paper", "-N", "13", "-M", "3", "--steps", "10")
    assert rc == 0 and "the loop did not converge (max_steps)" in out
    assert "over the 10 step(s) it ran" in out
    assert "did not converge within its step limit" in out  # the bracket's reason
    rc, out, _ = run_cli(capsys, "analyze", "paper-certificate", "-M", "10")
    assert rc == 0 and "did not converge" not in out


# ---------------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------------


def test_reproduce_quick(capsys, tmp_path):
    out_dir = tmp_path / "results"
    rc, out, err = run_cli(capsys, "reproduce", "--quick", "--out", out_dir, "--no-progress")
    assert rc == 0
    assert "Traceback" not in err
    report = out_dir / "report.md"
    assert report.is_file() and "Where the results differ" in report.read_text()
    assert str(report) in out
    for key in ("paper", "paper-certificate", "paper-terminal"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(f"{key}:"))
        m = re.search(r"(\d+) hold, (\d+) fail, (\d+) not checked \(of (\d+) claims\)", line)
        assert m, line
        held, failed, unchecked, total = map(int, m.groups())
        assert held + failed + unchecked == total == 8
    assert "quick grid" in out


# ---------------------------------------------------------------------------------------------
# errors: exit 2, one line on standard error, no traceback
# ---------------------------------------------------------------------------------------------


def _bad_toml(tmp_path, text, name):
    p = tmp_path / name
    p.write_text(text)
    return p


ERROR_CASES = {
    "unknown-scenario": (lambda d: ["simulate", "no-such-scenario"], "no-such-scenario"),
    "missing-file": (lambda d: ["simulate", d / "missing.toml"], "not found"),
    "unknown-key": (
        lambda d: [
            "simulate",
            _bad_toml(d, INFEASIBLE_TOML.replace("M = 2", "M = 2\nfoo = 1"), "k.toml"),
        ],
        "horizon.foo",
    ),
    "unknown-top-key": (
        lambda d: ["simulate", _bad_toml(d, "colour = 1\n" + INFEASIBLE_TOML, "t.toml")],
        "colour",
    ),
    "not-toml": (lambda d: ["simulate", _bad_toml(d, "[system\nA = ", "bad.toml")], "TOML"),
    "M-above-N": (lambda d: ["simulate", "paper", "-N", "5", "-M", "9"], "M"),
    "M-above-N-analyze": (lambda d: ["analyze", "paper", "-N", "5", "-M", "9"], "M"),
    "N-zero": (lambda d: ["simulate", "paper", "-N", "0"], "-N"),
    "N-not-a-number": (lambda d: ["simulate", "paper", "-N", "abc"], "abc"),
    "M-negative": (lambda d: ["simulate", "paper", "-M", "-1"], "-M"),
    "unknown-solver": (lambda d: ["simulate", "paper", "--solver", "nosuch"], "nosuch"),
    "unknown-solver-analyze": (lambda d: ["analyze", "paper", "--solver", "nosuch"], "nosuch"),
    "no-command": (lambda d: [], "required"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_errors_exit_2_with_one_line(capsys, tmp_path, case):
    argv, needle = ERROR_CASES[case]
    rc, out, err = run_cli(capsys, *argv(tmp_path))
    _one_error_line(rc, out, err)
    assert needle in err


def test_infeasible_start_raise_names_the_step(capsys, infeasible_toml):
    rc, out, err = run_cli(capsys, "simulate", infeasible_toml)
    _one_error_line(rc, out, err)
    assert "step 0" in err and "infeasible" in err


def test_infeasible_start_stop_policy(capsys, infeasible_toml):
    rc, out, err = run_cli(
        capsys, "simulate", infeasible_toml, "--on-infeasible", "stop", "--json", "-"
    )
    assert rc == 0
    doc = json.loads(out)
    assert doc["status"] == "infeasible" and doc["converged"] is False
    assert doc["steps"] == 0 and doc["inputs"] == [] and len(doc["states"]) == 1
    assert doc["failure"]["step"] == 0 and doc["open_loop_value"] is None
    assert "solve failed at step 0" in err


def test_a_closed_standard_output_is_no_crash(tmp_path):
    """``chmpc simulate ... >&-`` crashed with a traceback; the files are still written."""
    import os

    js = tmp_path / "r.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "chmpc.cli",
            "simulate",
            "paper",
            "-N",
            "6",
            "-M",
            "1",
            "--json",
            str(js),
        ],
        stderr=subprocess.PIPE,
        text=True,
        timeout=120,
        preexec_fn=lambda: os.close(1),
    )
    assert proc.returncode == 0 and proc.stderr == "" and json.loads(js.read_text())["steps"] > 0


def test_subprocess_exit_codes(tmp_path, infeasible_toml):
    """The exit codes and streams as the shell sees them."""

    def run(*argv):
        return subprocess.run(
            [sys.executable, "-m", "chmpc.cli", *map(str, argv)],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )

    ok = run("scenarios")
    assert ok.returncode == 0 and "paper-certificate" in ok.stdout and ok.stderr == ""
    for argv in (["simulate", "no-such-scenario"], ["simulate", "paper", "-N", "abc"]):
        bad = run(*argv)
        assert bad.returncode == 2, bad.stderr
        assert bad.stdout == "" and "Traceback" not in bad.stderr
        assert bad.stderr.count("\n") == 1
    stop = run("simulate", infeasible_toml, "--on-infeasible", "stop", "--json", "-")
    assert stop.returncode == 0 and json.loads(stop.stdout)["status"] == "infeasible"


# ---------------------------------------------------------------------------------------------
# bad input found by fuzzing (issue 13): each a one-line error with exit status 2
# ---------------------------------------------------------------------------------------------

# a valid scenario; each case below breaks one thing
OK_TOML = INFEASIBLE_TOML.replace("x0 = [-0.8, 0.6, -3.0, -3.0]", "x0 = [-0.8, 0.6, 0.0, 0.0]")


def _file(d, name, data):
    p = d / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def _toml(d, text, name="bad.toml"):
    return ["simulate", _file(d, name, text)]


def _sweep(d, *options):
    return ["sweep", _file(d, "s.toml", SWEEP_SPEC), "--db", d / "s.db", *options]


def _free_port() -> int:
    import socket

    with socket.socket() as s:  # a port on the loopback that nothing listens on
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


FUZZ_CASES = {
    "latin-1": (
        lambda d: _toml(d, OK_TOML.replace('"velocity"', '"vélocité"').encode("latin-1")),
        "not UTF-8",
    ),
    "utf-16": (lambda d: _toml(d, OK_TOML.encode("utf-16")), "not UTF-8"),
    "binary": (lambda d: _toml(d, bytes(range(256)) * 8), "not UTF-8"),
    "binary-sweep-spec": (
        lambda d: ["sweep", _file(d, "spec.toml", bytes(range(256)) * 8)],
        "not UTF-8",
    ),
    "nested-arrays": (lambda d: _toml(d, OK_TOML + "x = " + "[" * 3000 + "]" * 3000), "deeply"),
    "nested-tables": (
        lambda d: _toml(d, OK_TOML + "x = " + "{a = " * 2000 + "1" + "}" * 2000),
        "deeply",
    ),
    "R-empty": (lambda d: _toml(d, OK_TOML.replace("R = [10.0, 10.0]", "R = []")), "cost.R"),
    **{
        f"name-{kind}": (
            lambda d, v=value: _toml(d, OK_TOML.replace('name = "velocity"', f"name = {v}")),
            "state_constraints[0].name",
        )
        for kind, value in (
            ("bool", "true"),
            ("list", '["a"]'),
            ("table", "{a = 1}"),
            ("nan", "nan"),
            ("empty", '""'),
        )
    },
    "version-float": (lambda d: _toml(d, "version = 1.0\n" + OK_TOML), "version"),
    "builtin-with-a-path": (lambda d: ["simulate", "../data/paper"], "../data/paper"),
    "simulate-out-empty": (lambda d: ["simulate", "paper", "--out", ""], "--out"),
    "simulate-json-empty": (lambda d: ["simulate", "paper", "--json", ""], "--json"),
    "map-grid-huge": (lambda d: ["map", "paper", "--grid", "100000", "--no-progress"], "grid"),
    "map-xlim-nan": (lambda d: ["map", "paper", "--xlim", "nan", "1"], "--xlim"),
    "map-dask-scheme": (
        lambda d: ["map", "paper", "--grid", "2", "--dask", "bogus-scheme://x:1"],
        "bogus-scheme",
    ),
    "sweep-dask-address": (lambda d: _sweep(d, "--dask", "not-an-address"), "not-an-address"),
    "sweep-dask-refused": (
        lambda d: _sweep(d, "--dask", f"tcp://127.0.0.1:{_free_port()}"),
        "cannot reach the scheduler",
    ),
    "solver-ipopt-for-a-linear-scenario": (
        lambda d: ["simulate", "paper", "--solver", "ipopt"],
        "linear (a QP)",
    ),
    "compare-gamma-M-above-N": (
        lambda d: ["compare", "paper", "-N", "6", "-M", "1", "--gamma-sweep", "--gamma-M", "9"],
        "--gamma-M",
    ),
}

SWEEP_SPEC = """
version = 1
name = "tiny"
[scenario]
name = "paper"
[grid]
N = [6]
M = [1, 3]
[[initial_states]]
kind = "scenario"
[[initial_states]]
kind = "grid"
coordinates = ["px", "py"]
base = [0.0, 0.0, 0.0, 0.0]
axes = [{start = -0.5, stop = 0.5, num = 4}, {start = 0.0, stop = 1.0, num = 4}]
"""


@pytest.mark.parametrize("case", sorted(FUZZ_CASES))
def test_fuzz_found_bad_input_is_one_line(capsys, tmp_path, case):
    argv, needle = FUZZ_CASES[case]
    rc, out, err = run_cli(capsys, *argv(tmp_path))
    _one_error_line(rc, out, err)
    assert needle in err, err


def test_compare_M_0_prints_no_nan(capsys, tmp_path):
    rc, out, err = run_cli(
        capsys, "compare", "paper", "-N", "6", "-M", "0", "--steps", "50", "--json", "-"
    )
    assert rc == 0, err
    assert "nan" not in (out + err).lower()
    doc = json.loads(out)
    assert all(
        r["solve_time_median_s"] is None or r["solve_time_median_s"] > 0 for r in doc["controllers"]
    )


def test_compare_nothing_measured_is_a_dash(capsys, infeasible_toml):
    """A loop infeasible at its start has no J and no inputs: '-' and null, not 0."""
    rc, out, err = run_cli(capsys, "compare", infeasible_toml, "-M", "1", "--json", "-")
    assert rc == 0, err
    doc = json.loads(out)
    row = next(r for r in doc["controllers"] if r["name"] == "MPC-CBF N=6 M=1")
    assert row["status"] == "infeasible" and row["steps"] == 0
    assert row["closed_loop_cost"] is None and row["max_abs_input"] is None
    line = next(ln for ln in err.splitlines() if "MPC-CBF N=6 M=1" in ln)
    assert line.split()[4] == "-"  # the J column


def test_compare_gamma_M(capsys, paper_scenario):
    from chmpc.baselines.compare import gamma_sweep

    rc, out, err = run_cli(
        capsys, "compare", "paper", "-M", "1", "5", "--gamma-sweep", "--gamma-M", "1", "--json", "-"
    )
    assert rc == 0, err
    gs = json.loads(out)["gamma_sweep"]
    assert gs["M"] == 1
    lib = gamma_sweep(paper_scenario, 20, 1)
    assert gs["controllers"]["MPC-CBF N=20 M=1"]["J"] == pytest.approx(
        lib["controllers"]["MPC-CBF N=20 M=1"]["J"], rel=1e-12
    )
    assert "gamma sweep at N=20, M=1" in err
    rc, out, err = run_cli(capsys, "compare", "paper", "-M", "1", "--gamma-M", "1")
    _one_error_line(rc, out, err)


def test_simulate_prints_the_state_constraint_margin(capsys, paper_scenario):
    rc, out, err = run_cli(capsys, "simulate", "paper", "-N", "6", "-M", "1")
    assert rc == 0
    res = paper_scenario.simulate(6, 1)
    assert "violation" not in out
    assert f"smallest state-constraint margin {-res.max_state_violation:.6g}" in out


def test_help_texts(capsys):
    for argv, needles in (
        (["simulate", "--help"], ["(.py)", "Only run files you trust", "ipopt for a nonlinear"]),
        (["compare", "--help"], ["--gamma-M", "the largest -M", "Only run files you trust"]),
        (["map", "--help"], ["range of the first gridded coordinate", "--wait"]),
        (["sweep", "--help"], ["--wait", "one writer at a time"]),
    ):
        rc, out, err = run_cli(capsys, *argv)
        assert rc == 0
        text = " ".join(out.split())
        for n in needles:
            assert n in text, (argv, n)


def test_missing_casadi_gives_the_install_hint(capsys, monkeypatch):
    from pathlib import Path

    monkeypatch.setitem(sys.modules, "casadi", None)  # makes "import casadi" fail
    example = Path(__file__).resolve().parents[1] / "examples" / "unicycle.py"
    rc, out, err = run_cli(capsys, "simulate", example)
    note = f"note: running the Python code of {example} (a scenario file runs with your rights)\n"
    assert out == note  # said before the file's code ran
    _one_error_line(rc, "", err)
    assert "pip install 'chmpc[nonlinear]'" in err


def test_a_second_sweep_on_a_store_gets_an_error_or_waits_and_counts_true(capsys, tmp_path):
    """One writer at a time: the second `chmpc sweep` stops with one line, or waits with
    --wait and then reports what really happened (every point was in the store already)."""
    import threading

    from chmpc.studies.run import run_sweep
    from chmpc.studies.spec import load_sweep_spec
    from chmpc.studies.store import ResultStore, lock_path

    spec = _file(tmp_path, "s.toml", SWEEP_SPEC)
    db = tmp_path / "s.db"
    started = threading.Event()
    report = {}

    def sweep():
        started.set()
        report["first"] = run_sweep(load_sweep_spec(spec), db, workers=1, progress=False, wait=None)

    # hold the lock as the first writer would, while the test starts the second
    from filelock import FileLock

    holder = FileLock(str(lock_path(db)))
    holder.acquire()
    try:
        rc, out, err = run_cli(capsys, "sweep", spec, "--db", db, "--workers", "1", "--no-progress")
        _one_error_line(rc, out, err)
        assert "another process is writing" in err and "--wait" in err
    finally:
        holder.release()
    t = threading.Thread(target=sweep)
    holder.acquire()  # both sweeps queue behind the test; whichever gets the store first runs
    t.start()
    started.wait(10)
    holder.release()
    rc, out, err = run_cli(
        capsys, "sweep", spec, "--db", db, "--workers", "1", "--no-progress", "--wait"
    )
    t.join(60)
    assert rc == 0, err
    total = report["first"].points_total
    before = re.search(r"(\d+) already in the store, (\d+) computed", out)
    assert before, out
    done_before, computed = map(int, before.groups())
    assert done_before + computed == total
    assert report["first"].points_computed + computed == total  # nothing counted twice
    with ResultStore.open_existing(db) as st:
        assert st.count() == total


def test_small_truths_of_the_third_fuzzing_round(capsys, tmp_path):
    """A folder is not 'file not found'; -M beyond N names M; an empty group array is refused."""
    rc, _, err = run_cli(capsys, "simulate", tmp_path)
    assert rc == 2 and "is a folder, expected a scenario file" in err
    rc, _, err = run_cli(capsys, "certify-set", "paper", "-N", "20", "-M", "50", "-K", "5")
    assert rc == 2 and "M: must satisfy 0 <= M <= N = 20, got 50" in err and "grid" not in err
    text = (Path(chmpc.__file__).parent / "scenarios" / "data" / "paper.toml").read_text()
    bad = tmp_path / "empty.toml"
    bad.write_text("barriers = []\n" + text.split("[[barriers]]")[0] + "[horizon]\nN = 6\nM = 1\n")
    rc, _, err = run_cli(capsys, "simulate", bad)
    assert rc == 2 and "barriers: an empty array; leave the key out for none" in err


def test_names_with_control_and_cjk_characters_draw_without_warnings(capsys, tmp_path):
    text = (Path(chmpc.__file__).parent / "scenarios" / "data" / "paper.toml").read_text()
    odd = text.replace(
        'state_names = ["px", "py", "vx", "vy"]',
        'state_names = ["p\\u0000x", "p\\ty", "速度", "vy"]',
    )
    p = tmp_path / "names.toml"
    p.write_text(odd)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, out, err = run_cli(
            capsys, "simulate", p, "-N", "6", "-M", "1", "--steps", "20", "--out", tmp_path / "o"
        )
    assert rc == 0 and err == "", err
    assert (tmp_path / "o" / "trajectory.png").stat().st_size > 0
