"""A friendlier command line (issue 20, items 3 and 4).

Ground truths: argparse's own parser objects (descriptions, choices), the built-in scenario
files (what ``scenarios show`` prints must load back to the same scenario, whose closed loop
is the same loop), the library API on the same scenario (``--x0``, ``--gamma``), the folder
listing around ``analyze --plot`` (exactly one file appears), the formula of
:func:`~chmpc.studies.executors.pool_pays` written down here, and the store's rows (a serial
and a pool run give the same store).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import FREE_TOML, run_cli

from chmpc.baselines.mpc_variants import with_gamma
from chmpc.scenarios.builtin import builtin_scenarios
from chmpc.scenarios.loader import load_scenario
from chmpc.studies.run import run_sweep
from chmpc.studies.spec import load_sweep_spec
from chmpc.studies.store import ResultStore, StoreSummary, _common_converged

TINY_SWEEP = """
version = 1
name = "tiny"
[scenario]
name = "paper-certificate"
[grid]
N = [3, 4]
M = [1]
[[initial_states]]
kind = "list"
states = [[-0.8, 0.6, -0.45, 0.65], [0.5, 0.5, 0.0, 0.0], [-0.3, 0.2, 0.0, 0.0],
          [0.2, 0.1, 0.1, 0.0], [-0.5, 0.4, 0.0, 0.1], [0.1, 0.3, 0.0, 0.0]]
"""


def _one_error_line(rc, out, err, *needles):
    assert rc == 2, (rc, err)
    assert out == "" and "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    for n in needles:
        assert n in err, (n, err)


# ---------------------------------------------------------------------------------------------
# --help, did you mean
# ---------------------------------------------------------------------------------------------


def test_every_command_has_a_description_in_its_help(capsys):
    from chmpc.cli.main import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) >= {
        "scenarios", "simulate", "analyze", "compare", "reproduce", "sweep", "results",
        "certify-set", "map",
    }  # fmt: skip
    for name, sp in sub.choices.items():
        assert sp.description and len(sp.description) > 60, name
        rc, out, _ = run_cli(capsys, name, "--help")
        assert rc == 0 and sp.description.split()[0] in out, name


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["simualte", "paper"], "(did you mean 'simulate'?)"),
        (["analyze", "paper", "--samples", "proff"], "(did you mean 'proof'?)"),
        (["simulate", "paper", "--solver", "osq"], "(did you mean 'osqp'?)"),
        (["simulate", "papr"], "(did you mean 'paper'?)"),
        (["scenarios", "shw", "paper"], "(did you mean 'show'?)"),
    ],
)
def test_a_misspelt_name_gets_the_closest_one(capsys, argv, hint):
    rc, out, err = run_cli(capsys, *argv)
    _one_error_line(rc, out, err, hint)


def test_no_suggestion_where_nothing_is_close(capsys):
    rc, out, err = run_cli(capsys, "simulate", "paper", "--solver", "zzz")
    _one_error_line(rc, out, err, "invalid choice")
    assert "did you mean" not in err


def test_a_misspelt_toml_key_gets_the_closest_key(capsys, tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text(FREE_TOML.replace("[cost]", "[cots]"))
    rc, out, err = run_cli(capsys, "simulate", p)
    _one_error_line(rc, out, err, "cots: unknown key (did you mean 'cost'?)")
    sweep = tmp_path / "s.toml"
    sweep.write_text(TINY_SWEEP.replace("[grid]", "[gird]"))
    rc, out, err = run_cli(capsys, "sweep", sweep, "--no-progress")
    _one_error_line(rc, out, err, "gird: unknown key (did you mean 'grid'?)")


def test_sweep_given_a_scenario_file_says_a_sweep_spec_is_expected(capsys, tmp_path):
    p = tmp_path / "scenario.toml"
    p.write_text(FREE_TOML)
    rc, out, err = run_cli(capsys, "sweep", p, "--no-progress", "--db", tmp_path / "x.db")
    _one_error_line(rc, out, err, "is a scenario file", "not a sweep spec", "[grid]",
                    "examples/sweep_paper.toml")  # fmt: skip
    assert "unknown key" not in err and not (tmp_path / "x.db").exists()


# ---------------------------------------------------------------------------------------------
# scenarios show
# ---------------------------------------------------------------------------------------------


def test_scenarios_and_scenarios_list_print_the_same(capsys):
    assert run_cli(capsys, "scenarios") == run_cli(capsys, "scenarios", "list")


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_scenarios_show_round_trips(capsys, tmp_path, name):
    rc, out, err = run_cli(capsys, "scenarios", "show", name)
    assert rc == 0 and err == ""
    p = tmp_path / "mine.toml"
    p.write_text(out)
    mine, ref = load_scenario(p), load_scenario(name)
    assert (mine.name, mine.description) == (ref.name, ref.description)
    a, b = mine.problem, ref.problem
    assert (a.N, a.M) == (b.N, b.M)
    for attr in ("A", "B"):
        np.testing.assert_array_equal(getattr(a.system, attr), getattr(b.system, attr))
    np.testing.assert_array_equal(mine.x0, ref.x0)
    # the same scenario runs the same closed loop
    la, lb = mine.simulate(max_steps=8), ref.simulate(max_steps=8)
    np.testing.assert_array_equal(la.states, lb.states)
    assert la.J == lb.J


def test_scenarios_show_an_unknown_name_is_one_line(capsys):
    rc, out, err = run_cli(capsys, "scenarios", "show", "paper-certifcate")
    _one_error_line(rc, out, err, "did you mean 'paper-certificate'?")


# ---------------------------------------------------------------------------------------------
# --x0, --gamma
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["simulate", "analyze"])
def test_x0_sets_the_start(capsys, command):
    x0 = [-0.5, 0.4, 0.0, 0.1]
    rc, out, err = run_cli(capsys, command, "paper-certificate", "-N", "4", "-M", "2",
                           "--steps", "30", "--x0", *x0, "--json", "-")  # fmt: skip
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["states"][0] == x0
    assert "start x0 = [-0.5, 0.4, 0, 0.1] (--x0)" in err
    ref = load_scenario("paper-certificate").simulate(4, 2, x0=x0, max_steps=30)
    assert doc["closed_loop_cost"] == ref.J


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--x0", "1", "2"], "--x0: expected 4 numbers (the state: px, py, vx, vy), got 2"),
        (["--x0", "1", "nan", "0", "0"], "--x0: expected a finite number, got 'nan'"),
        (["--x0", "1", "a", "0", "0"], "--x0: expected a number, got 'a'"),
        (["--gamma", "1.5"], "--gamma: expected a decay rate with 0 < gamma <= 1, got 1.5"),
        (["--gamma", "0"], "--gamma: expected a decay rate with 0 < gamma <= 1, got 0"),
    ],
)
@pytest.mark.parametrize("command", ["simulate", "analyze"])
def test_bad_x0_and_gamma_are_one_line(capsys, command, extra, needle):
    rc, out, err = run_cli(capsys, command, "paper", *extra)
    _one_error_line(rc, out, err, needle)


def test_gamma_replaces_every_barriers_decay_rate(capsys):
    rc, out, err = run_cli(capsys, "simulate", "paper", "-N", "6", "-M", "3",
                           "--steps", "60", "--gamma", "0.95", "--json", "-")  # fmt: skip
    assert rc == 0, err
    sc = load_scenario("paper")  # its barriers are active (gamma 0.8): gamma matters
    prob = sc.problem.with_horizons(6, 3)
    prob = replace(prob, constraints=with_gamma(prob.constraints, 0.95))
    from chmpc.linear.controller import ConstraintHorizonMPC

    ref = sc.simulate(controller=ConstraintHorizonMPC.from_problem(prob), max_steps=60)
    default = sc.simulate(6, 3, max_steps=60)
    doc = json.loads(out)
    assert doc["closed_loop_cost"] == pytest.approx(ref.J, rel=1e-9)
    assert doc["closed_loop_cost"] != pytest.approx(default.J, rel=1e-6)  # gamma mattered
    assert "gamma = 0.95 for every barrier (--gamma)" in err


def test_gamma_without_barriers_is_one_line(capsys, tmp_path):
    p = tmp_path / "free.toml"
    p.write_text(FREE_TOML)
    rc, out, err = run_cli(capsys, "simulate", p, "--gamma", "0.5")
    _one_error_line(rc, out, err, "--gamma: scenario 'free' has no barrier (CBF)")


# ---------------------------------------------------------------------------------------------
# analyze --plot
# ---------------------------------------------------------------------------------------------


def test_analyze_plot_writes_exactly_the_file_asked(capsys, tmp_path):
    target = tmp_path / "fig" / "decrease.png"
    target.parent.mkdir()
    (tmp_path / "keep.txt").write_text("keep\n")
    before = sorted(tmp_path.rglob("*"))
    rc, out, err = run_cli(capsys, "analyze", "paper-certificate", "-N", "4", "-M", "2",
                           "--plot", target)  # fmt: skip
    assert rc == 0, err
    assert sorted(tmp_path.rglob("*")) == sorted([*before, target])
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {target}" in out


@pytest.mark.parametrize(
    ("name", "needle"),
    [("fig.txt", "--plot: expected a file ending in .png, .svg, .pdf"),
     ("missing/fig.png", "--plot: the folder")],
)  # fmt: skip
def test_analyze_plot_bad_path_is_one_line_and_writes_nothing(capsys, tmp_path, name, needle):
    rc, out, err = run_cli(capsys, "analyze", "paper", "--plot", tmp_path / name)
    _one_error_line(rc, out, err, needle)
    assert list(tmp_path.iterdir()) == []


def test_decrease_series_is_the_value_difference(paper_scenario):
    from chmpc.certificates.analysis import analyze
    from chmpc.reports.certificate_figure import decrease_series

    sc = load_scenario("paper-certificate")
    ctrl = sc.controller(4, 2)
    loop = sc.simulate(controller=ctrl)
    cert = analyze(ctrl, loop)
    d = decrease_series(loop, cert)
    v = loop.values
    np.testing.assert_allclose(d["decrease"][:-1], v[:-1] - v[1:], rtol=1e-9, atol=1e-12)
    # the a-posteriori alpha is the smallest decrease ratio: alpha l never exceeds the decrease
    a = d["alphas"]["a posteriori"]
    ok = d["stage"] > 0
    assert np.all(d["decrease"][ok] >= a * d["stage"][ok] - 1e-9 * (1 + v[0]))


# ---------------------------------------------------------------------------------------------
# results: mean J over different subsets of converged starts
# ---------------------------------------------------------------------------------------------


def _pt(x0, status, J):
    return SimpleNamespace(x0=x0, seed=None, status=status, J=J)


def test_mean_j_over_the_common_converged_starts():
    groups = {
        (4, 1, None): [_pt((0.0,), "ok", 1.0), _pt((1.0,), "ok", 3.0), _pt((2.0,), "ok", 8.0)],
        (4, 2, None): [_pt((0.0,), "ok", 2.0), _pt((1.0,), "infeasible", None),
                       _pt((2.0,), "ok", 4.0)],
        (6, 1, None): [_pt((0.0,), "infeasible", None)] * 3,  # no mean: not compared
    }  # fmt: skip
    settings = [{} for _ in groups]
    assert _common_converged(groups, settings) == 2  # starts 0 and 2
    assert settings[0]["J_mean_common"] == pytest.approx((1.0 + 8.0) / 2)
    assert settings[1]["J_mean_common"] == pytest.approx((2.0 + 4.0) / 2)
    assert settings[2]["J_mean_common"] is None
    same = {k: v for k, v in groups.items() if k != (4, 2, None)}
    assert _common_converged(same, [{} for _ in same]) is None  # same starts: nothing to say


def test_results_table_says_the_subsets_differ():
    row = dict(N=4, M=1, gamma=None, points=3, ok=3, infeasible=0, max_steps=0, J_mean=4.0,
               J_mean_run=4.0, safe_fraction=1.0, min_barrier=0.1, cert_beta_max=None,
               state_beta_max=None, theorem1_certified=None, post_certified=None,
               J_mean_common=4.5)  # fmt: skip
    s = StoreSummary("x.db", {"name": "t"}, 6, 6, {"ok": 5}, [row, {**row, "M": 2}],
                     common_converged=2)  # fmt: skip
    text = s.format()
    header = next(line for line in text.splitlines() if "mean J (ok)" in line)
    assert header.endswith("J (common)")
    assert "compares different subsets" in text and "over the 2 start(s)" in text
    plain = replace(s, common_converged=None).format()
    assert "J (common)" not in plain and "subsets" not in plain


# ---------------------------------------------------------------------------------------------
# sweeps: the executor that pays, and a store that has everything
# ---------------------------------------------------------------------------------------------


def test_pool_pays_where_startup_plus_share_beats_serial():
    from chmpc.studies.executors import pool_pays

    # W workers finish after S + R / W; the pool pays where that is below R: R > S W / (W - 1)
    assert not pool_pays(11.9, 2, startup=6.0) and pool_pays(12.1, 2, startup=6.0)
    assert not pool_pays(7.9, 4, startup=6.0) and pool_pays(8.1, 4, startup=6.0)
    assert not pool_pays(1e9, 1, startup=6.0)


def _tiny(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY_SWEEP)
    return p


def test_a_small_default_sweep_runs_serially_and_says_why(tmp_path, monkeypatch):
    import chmpc.studies.executors as ex

    monkeypatch.setattr(ex, "default_workers", lambda: 2)
    spec = load_sweep_spec(_tiny(tmp_path))
    rep = run_sweep(spec, tmp_path / "a.db", chunk=2, progress=False)
    assert (rep.executor, rep.workers, rep.points_computed) == ("serial", 1, 12)
    assert rep.executor_note.startswith("serial: about") and "--workers N" in rep.executor_note
    assert rep.executor_note in rep.format()


def test_the_default_takes_a_pool_where_it_pays(tmp_path, monkeypatch):
    """With a start-up of 0 the pool always pays: the rest of the tasks go to it."""
    import chmpc.studies.executors as ex

    ran = []

    class FakePool(ex._Executor):  # the process pool's interface, run here (no spawn)
        name = "process pool"

        def __init__(self, workers):
            self.workers = workers

        def run(self, payloads):
            for i, p in payloads:
                ran.append(i)
                yield i, ex.run_chunk(p)

    monkeypatch.setattr(ex, "POOL_STARTUP_S", 0.0)
    monkeypatch.setattr(ex, "_ProcessExecutor", FakePool)
    monkeypatch.setattr(ex, "default_workers", lambda: 2)
    spec = load_sweep_spec(_tiny(tmp_path))
    rep = run_sweep(spec, tmp_path / "auto.db", chunk=2, progress=False)
    assert (rep.executor, rep.workers) == ("process pool", 2)
    assert ran == [2, 3, 4, 5]  # the first two tasks ran serially before the choice
    run_sweep(spec, tmp_path / "serial.db", workers=1, progress=False)
    with ResultStore.open_existing(tmp_path / "auto.db") as a, ResultStore.open_existing(
        tmp_path / "serial.db"
    ) as b:
        assert a.rows() == b.rows()


def test_a_sweep_whose_points_are_all_stored_says_how_to_start_afresh(capsys, tmp_path):
    spec = _tiny(tmp_path)
    db = tmp_path / "t.db"
    assert run_cli(capsys, "sweep", spec, "--db", db, "--workers", "1", "--no-progress")[0] == 0
    rc, out, err = run_cli(capsys, "sweep", spec, "--db", db, "--no-progress")
    assert rc == 0, err
    assert f"nothing to compute: all 12 points are in the store {db} already" in out
    assert "delete the store or write to another one (--db FILE)" in out


def test_docs_state_the_pool_startup_the_code_uses():
    from chmpc.studies.executors import POOL_STARTUP_S

    text = (Path(__file__).resolve().parents[1] / "docs" / "sweeps.md").read_text()
    assert f"`POOL_STARTUP_S = {POOL_STARTUP_S:g}` s" in text
