"""The examples of the README and of the feature pages (docs/tracking.md, input_rates.md,
soft_constraints.md, outputs.md, terminal.md, results.md) run, and do what their comments say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _run(page: str) -> dict:
    text = (DOCS / page).read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, page
    ns: dict = {}
    exec(compile(blocks[0], str(DOCS / page), "exec"), ns)  # noqa: S102 - our own docs
    return ns


def test_readme_example_prints_its_commented_numbers(capsys):
    ns = _run("../README.md")
    marker = "print(loop.J, cert.alpha, cert.bound, cert.per_inequality.alpha)"
    line = (ROOT / "README.md").read_text().split(marker)[1]
    expected = re.findall(r"(\d+\.\d+)\.\.\.", line.splitlines()[0])
    assert len(expected) == 4
    printed = capsys.readouterr().out.split()
    for got, want in zip(printed, expected, strict=True):
        assert got.startswith(want), (got, want)
    assert ns["loop"].status == "ok" and ns["cert"].theorem_applies
    text = (ROOT / "README.md").read_text()  # the numbers the prose quotes are this run's
    cert = ns["cert"]
    assert f"certifies `J <= {cert.per_inequality.bound:.4f}` where the paper's form gives" in text
    assert f"gives `{cert.bound:.2f}`" in text


def test_tracking_page(capsys):
    ns = _run("tracking.md")
    np.testing.assert_array_equal(ns["mpc"].problem.target.x_s, [-0.3, 0.0])  # after set_reference
    assert ns["loop"].status == "ok" and ns["loop"].tracking_error_final < 1e-4
    assert "[0.8 0. ] [0.]" in capsys.readouterr().out


def test_input_rates_page():
    ns = _run("input_rates.md")
    loop = ns["loop"]
    assert loop.status == "ok"
    du = np.diff(np.vstack([[0.0], loop.inputs]), axis=0)
    assert np.abs(du).max() <= 0.2 + 1e-9
    np.testing.assert_array_equal(ns["mpc"].u_prev, [0.0])  # reset()


def test_soft_constraints_page():
    ns = _run("soft_constraints.md")
    assert ns["sol"].ok and ns["sol"].info["max_slack"] > 0
    assert ns["loop"].soft["wall"]["max_violation"] > 0


def test_outputs_page():
    ns = _run("outputs.md")
    loop = ns["loop"]
    assert loop.output_names == ("height",) and loop.state_names == ("p", "v")
    np.testing.assert_allclose(loop.outputs[:, 0], loop.states[:-1, 0])


@pytest.mark.filterwarnings("ignore")
def test_terminal_page():
    ns = _run("terminal.md")
    import scipy.linalg as sla

    mpc = ns["mpc"]
    A, B = mpc.system.A, mpc.system.B
    np.testing.assert_allclose(
        mpc.problem.cost.P, sla.solve_discrete_are(A, B, np.diag([1.0, 0.1]), np.eye(1))
    )
    assert np.abs(ns["sol"].states[-1]).max() <= 0.05 + 1e-9


def test_verified_page(capsys):
    ns = _run("verified.md")
    cert = ns["cert"]
    assert cert.guaranteed
    assert capsys.readouterr().out.strip() == f"True {round(cert.alpha, 2)}"
    assert round(cert.alpha, 2) == 0.45  # the number the page's comment quotes


def test_cbf_forms_page(capsys):
    ns = _run("cbf_forms.md")
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "AffineCBF infeasible" and out[1] == "RelaxedCBF optimal"
    omega = ns["sol"].info["omega"]["wall"]
    assert omega.shape == (5,) and omega[0] < 1.0 and (omega >= -1e-9).all()
    assert out[3] == "ok True" and out[4] == "max_steps True"

def test_results_page(capsys):
    """docs/results.md: a python-control model, plot_closed_loop, plot(), and the tables."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    ns = _run("results.md")
    loop, cert = ns["loop"], ns["cert"]
    assert loop.status == "ok" and loop.safe and loop.min_barrier > 0
    assert capsys.readouterr().out.startswith("ClosedLoopResult(status='ok'")
    A = ns["system"].A
    np.testing.assert_allclose(A, [[1.0, 0.2], [0.0, 1.0]])  # the exact ZOH of p'' = u
    np.testing.assert_allclose(ns["system"].B[:, 0], [0.02, 0.2])
    assert isinstance(ns["fig"], Figure) and len(ns["fig"].axes) == 3  # cert.plot()
    assert cert.a_posteriori.applies and cert.per_inequality.applies
    pytest.importorskip("pandas", reason="the tables of docs/results.md need pandas")
    text = (DOCS / "results.md").read_text()
    tables = re.findall(r"```python\n(.*?)```", text, re.S)[1]
    exec(compile(tables, str(DOCS / "results.md"), "exec"), ns)  # noqa: S102 - our own docs
    assert capsys.readouterr().out.split() == ["True", "True", "True"]

