"""``summary()`` and the one-line reprs of the results (issue 20, item 1).

Ground truth: the CLI prints the same tables (``summary()`` and the CLI share one
implementation, so the text of one must be the text of the other), and the numbers in a
table are the result's own fields.
"""

from __future__ import annotations

import math

import pytest
from helpers import FREE_TOML, run_cli

from chmpc._validation import Summary, duration
from chmpc.baselines.compare import Comparison
from chmpc.certificates.analysis import analyze
from chmpc.scenarios.loader import load_scenario


@pytest.fixture
def free_toml(tmp_path):
    p = tmp_path / "free.toml"
    p.write_text(FREE_TOML)
    return p


def _untimed(text: str) -> list[str]:
    """The lines of a table without the solve-time line (times differ between runs)."""
    return [line for line in text.splitlines() if "solve time" not in line]


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(812.4e-6, "812.4 us"), (14254.5e-6, "14.3 ms"), (0.9994, "999.4 ms"), (2.5, "2.5 s"),
     (None, "-"), (math.nan, "-")],
)  # fmt: skip
def test_duration_picks_a_readable_unit(seconds, text):
    assert duration(seconds) == text


def test_summary_is_a_str_whose_repr_is_the_table():
    s = Summary("a\n  b\n")
    assert isinstance(s, str) and s == "a\n  b\n"
    assert repr(s) == "a\n  b"


def test_closed_loop_summary_is_what_simulate_prints(capsys, free_toml):
    rc, out, _ = run_cli(capsys, "simulate", free_toml)
    assert rc == 0
    sc = load_scenario(free_toml)
    res = sc.simulate()
    text = res.summary()
    assert isinstance(text, Summary)
    # the same lines but the first (the CLI names the scenario) and the solve times
    assert _untimed(text)[1:] == _untimed(out)[1:]
    assert out.startswith("scenario free: N=4 M=0 solver=")
    assert f"closed-loop cost J = {res.J:.6g}" in text
    # no state constraints and no barriers: said so, not "n/a (>= 0: satisfied)"
    assert "no state constraints" in text and "no barriers" in text
    assert "n/a" not in text


def test_simulate_with_state_constraints_prints_their_margin(capsys, paper_scenario):
    ctrl = paper_scenario.controller(4, 2)
    res = paper_scenario.simulate(controller=ctrl, max_steps=40)
    text = res.summary()
    assert f"smallest state-constraint margin {-res.max_state_violation:.6g}" in text
    assert f"smallest barrier value {res.min_barrier:.6g}" in text


def test_certificate_summary_is_what_analyze_prints(capsys, paper_scenario):
    rc, out, _ = run_cli(capsys, "analyze", "paper", "-N", "4", "-M", "2", "--steps", "60")
    assert rc == 0
    ctrl = paper_scenario.controller(4, 2)
    res = paper_scenario.simulate(controller=ctrl, max_steps=60, on_infeasible="stop")
    cert = analyze(ctrl, res)
    text = cert.summary()
    assert isinstance(text, Summary) and text in out
    assert "Theorem 1, the paper's one beta" in text
    assert f"{cert.alpha:.4g}" in text  # the paper's alpha, as the table prints it


def _comparison(gamma_sweep=None) -> Comparison:
    def row(name, status, J, margin, t):
        return {
            "name": name, "status": status, "closed_loop_cost": J, "min_barrier": margin, "safe": True,
            "steps": 12, "converged": status == "ok", "infeasible_steps": 0,
            "relaxed_steps": 0, "shifted_steps": 0, "max_abs_input": 1.5,
            "solve_time_median_s": t, "solve_time_p90_s": t, "failure_step": None,
        }  # fmt: skip

    rows = [row("A", "ok", 3.25, 0.1, 14254.5e-6), row("B", "ok", 2.5, 0.2, 5e-6)]
    return Comparison("toy", 6, (1, 3), rows, gamma_sweep=gamma_sweep)


def test_comparison_summary_and_repr():
    cmp = _comparison()
    text = cmp.summary()
    lines = text.splitlines()
    assert lines[0] == "scenario toy: N=6, M in [1, 3]"
    a = next(line for line in lines if line.strip().startswith("A "))
    assert "3.2500" in a and "14.3 ms" in a  # a nonlinear solve time in ms, not "14254.5us"
    b = next(line for line in lines if line.strip().startswith("B "))
    assert "5.0 us" in b
    assert lines[-1] == "  lowest cost among safe, converged loops: B (J = 2.5000)"
    r = repr(cmp)
    assert "\n" not in r and "lowest_cost='B' (J=2.5)" in r and len(r) < 200


def test_comparison_summary_is_what_compare_prints(capsys, tmp_path):
    from chmpc.baselines.compare import compare

    rc, out, _ = run_cli(capsys, "compare", "paper", "-N", "3", "-M", "1", "--steps", "20")
    assert rc == 0
    cmp = compare(load_scenario("paper"), 3, [1], max_steps=20)
    # every row but its two time columns (times differ between runs)
    mine = [line[:-20] for line in cmp.summary().splitlines()[2:]]
    cli = [line[:-20] for line in out.splitlines()[2:]]
    assert mine == cli and len(mine) == len(cmp.rows)


def test_map_and_sweep_results_summaries(tmp_path, capsys):
    from chmpc.studies.maps import feasibility_map
    from chmpc.studies.store import ResultStore

    db = tmp_path / "m.db"
    fmap = feasibility_map(
        "paper", [3], [1], nx=3, ny=2, xlim=(-1, 0), ylim=(0, 0.5), workers=1, db=db,
        progress=False,
    )  # fmt: skip
    text = fmap.summary()
    rc, out, _ = run_cli(
        capsys, "map", "paper", "-N", "3", "-M", "1", "--grid", "3", "2", "--xlim", "-1", "0",
        "--ylim", "0", "0.5", "--workers", "1", "--db", db, "--no-progress",
    )  # fmt: skip
    assert rc == 0 and out.startswith(text)  # the same store: the same numbers
    feas = int(fmap.feasible[(3, 1)].sum())
    assert f"{feas:5d}/6" in text
    r = repr(fmap)
    assert "\n" not in r and len(r) < 300 and "3x2" in r
    assert repr(fmap.report).startswith("SweepReport(") and "\n" not in repr(fmap.report)
    assert fmap.report.summary() == fmap.report.format()
    with ResultStore.open_existing(db) as store:
        summ = store.summary()
    assert summ.summary() == summ.format() and "6 of 6 points done" in summ.summary()
    assert "\n" not in repr(summ) and "points_done=6" in repr(summ)
    rc, out, _ = run_cli(capsys, "results", db)
    assert rc == 0 and out.startswith(summ.summary())


def test_set_certificate_summary_is_its_format():
    from chmpc.studies.set_certificate import certify_set

    cert = certify_set("paper", 3, 1, 4, 0, workers=1, progress=False)
    assert cert.summary() == cert.format() and "ESTIMATE" in cert.summary()
    assert f"{cert.K} samples" in cert.summary() and cert.K == 4


def test_comparison_markdown_times_in_readable_units():
    from chmpc.reports.comparison import comparison_markdown

    lines = comparison_markdown(_comparison(), {})
    a = next(line for line in lines if line.startswith("| A |"))
    b = next(line for line in lines if line.startswith("| B |"))
    assert a.endswith("| 14.3 ms | 14.3 ms |") and b.endswith("| 5.0 us | 5.0 us |")
