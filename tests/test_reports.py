"""Tests of what the reports say: the claim verdicts, the data behind the comparison figures,
safe output names and axis labels (``chmpc.reports``).

Ground truths: claim verdicts worked out by hand on small tables; the logical relation
between a run on a subset of the grid and the full run (a quick run may leave a claim
undecided but never contradicts the full run), checked with Hypothesis over random tables;
closed loops simulated directly with the library.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from chmpc.baselines.compare import compare, comparison_size, gamma_sweep
from chmpc.reports.claims import FAILS, HOLDS, NOT_CHECKED, check_claims, count_verdicts
from chmpc.reports.figures import gamma_sweep_series, plot_gamma_sweep, trajectory_panels
from chmpc.reports.files import safe_stem, unique_names
from chmpc.reports.labels import axis_label, state_labels
from chmpc.reports.report import claims_summary
from chmpc.reports.reproduce import grid

FULL = grid(False)
CLAIMS = 8


def _t1(J: dict, Ns=FULL["table_N"], Ms=FULL["table_M"]) -> dict:
    rows = []
    for N in Ns:
        for M in Ms:
            if M >= N and M > 0:
                rows.append({"N": N, "M": M, "status": "N.A.", "J": None})
            else:
                v = J.get((N, M))
                rows.append({"N": N, "M": M, "status": "ok" if v is not None else "x", "J": v})
    return {"N": list(Ns), "M": list(Ms), "rows": rows}


def _f2(rows: dict, Ms=FULL["fig2_M"]) -> dict:
    out = []
    for M in Ms:
        a, b, ok = rows.get(M, (-1.0, None, None))
        out.append(
            {
                "M": M,
                "J": 100.0,
                "alpha": a,
                "bound": b,
                "alpha_J_le_VN": ok,
                "alpha_J_le_VN_trajectory": ok,
            }
        )
    return {"N": FULL["fig2_N"], "rows": out}


def _paper_like_table():
    """J that falls in M and N, M = 1 11% above M >= 3, flat in N for M >= 3."""
    J = {}
    for N in FULL["table_N"]:
        for M in FULL["table_M"]:
            if M >= N and M > 0:
                continue
            J[N, M] = {0: 90.0, 1: 111.0}.get(M, 100.0) - 0.01 * N
    return J


def _by_claim(checks):
    return {c["claim"].split(":")[0][:24]: c for c in checks}


# ---------------------------------------------------------------------------------------------
# claim verdicts
# ---------------------------------------------------------------------------------------------


def test_a_vacuous_claim_is_not_checked():
    """alpha <= 0 for every M: Theorem 1 claims nothing, there is no bound to judge."""
    checks = check_claims(_t1(_paper_like_table()), _f2({}), FULL)
    assert len(checks) == CLAIMS
    v = {c["claim"]: c["verdict"] for c in checks}
    theorem = "Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0"
    assert v[theorem] == NOT_CHECKED
    assert "vacuous" in next(c["detail"] for c in checks if c["claim"] == theorem)
    assert v["the bound improves monotonically in M (M = 8 .. 19)"] == NOT_CHECKED
    assert v["the bound is reasonably tight (within 10% of J at the largest M)"] == NOT_CHECKED
    assert v["N = 20: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8"] == FAILS
    assert v["for every N, J is non-increasing in M"] == HOLDS
    assert v["M = 1 is 10-13% costlier than M >= 3"] == HOLDS
    assert v["J is almost flat in N for M >= 3 (spread below 5%)"] == HOLDS
    counts = count_verdicts(checks)
    assert counts == {HOLDS: 4, FAILS: 1, NOT_CHECKED: 3}
    assert claims_summary(checks) == "4 hold, 1 fail, 3 not checked (of 8 claims)"
    for c in checks:
        assert c["holds"] is {HOLDS: True, FAILS: False, NOT_CHECKED: None}[c["verdict"]]


def test_claims_that_hold_and_fail_on_fig2():
    good = {M: (-1.0, None, None) for M in range(1, 8)}
    good |= {M: (0.5, 200.0 - M, True) for M in range(8, 20)}  # bound falls towards J = 100
    checks = check_claims(_t1(_paper_like_table()), _f2(good), FULL)
    v = {c["claim"]: c["verdict"] for c in checks}
    assert v["N = 20: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8"] == HOLDS
    assert v["the bound improves monotonically in M (M = 8 .. 19)"] == HOLDS
    assert v["the bound is reasonably tight (within 10% of J at the largest M)"] == FAILS  # 1.81
    assert v["Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0"] == HOLDS
    bad = dict(good)
    bad[5] = (0.1, 900.0, False)  # alpha > 0 too early, and alpha J > V_N there
    bad[19] = (-0.5, None, None)  # the bound is lost at the largest M
    checks = check_claims(_t1(_paper_like_table()), _f2(bad), FULL)
    by = {c["claim"]: c for c in checks}
    assert by["N = 20: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8"]["verdict"] == FAILS
    assert "M=5" in by["N = 20: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8"]["detail"]
    assert by["the bound improves monotonically in M (M = 8 .. 19)"]["verdict"] == FAILS
    assert by["Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0"]["verdict"] == (
        FAILS
    )


def test_an_increase_in_the_table_fails_the_claim_and_a_failed_run_leaves_it_open():
    J = _paper_like_table()
    J[13, 5] = 100.5  # above J(13, 3) = 99.87
    v = {c["claim"]: c for c in check_claims(_t1(J), _f2({}), FULL)}
    c = v["for every N, J is non-increasing in M"]
    assert c["verdict"] == FAILS and "N=13: M=3 to 5" in c["detail"]
    J = _paper_like_table()
    del J[20, 7]  # the run gave no J (a failed loop)
    v = {c["claim"]: c for c in check_claims(_t1(J), _f2({}), FULL)}
    c = v["for every N, J is non-increasing in M"]
    assert c["verdict"] == NOT_CHECKED and "no value" in c["detail"]


def _subsets():
    """The quick grid and every full grid less one point (of Table 1's N or M, or Fig. 2's M)."""
    quick = grid(True)
    full = (FULL["table_N"], FULL["table_M"], FULL["fig2_M"])
    out = [(quick["table_N"], quick["table_M"], quick["fig2_M"])]
    for axis in range(3):
        for drop in full[axis]:
            sub = [list(v) for v in full]
            sub[axis] = [v for v in sub[axis] if v != drop]
            out.append(tuple(sub))
    return out


SUBSETS = _subsets()


@st.composite
def _data(draw):
    """Tables near the claims' thresholds: J = base(M) (1 + eps(N, M)), some runs without J."""
    base = {M: draw(st.sampled_from([90.0, 100.0, 111.0, 120.0])) for M in FULL["table_M"]}
    J = {}
    for N in FULL["table_N"]:
        for M in FULL["table_M"]:
            if not (M >= N and M > 0):
                eps = draw(st.sampled_from([0.0, 0.0, 0.0, 0.0, 0.01, 0.08, -0.08, None]))
                J[N, M] = None if eps is None else base[M] * (1 + eps)
    rows = {}
    for M in FULL["fig2_M"]:
        a = draw(st.sampled_from([-1.0, -1.0, 0.5, 0.5, None]))
        b = draw(st.sampled_from([None, 101.0, 105.0, 150.0])) if a and a > 0 else None
        ok = draw(st.booleans()) if a and a > 0 else None
        rows[M] = (a, b, ok)
    return J, rows


def _spread_at_a_dropped_point():
    """Flat in N on N = 13, 20; J(6, 3) 30% off: only the full run sees the spread."""
    J = _paper_like_table()
    J[6, 3] = 130.0
    return J, {}


def _loose_bound_at_the_last_M():
    rows = {M: (0.5, 101.0, True) for M in range(8, 19)} | {19: (0.5, 150.0, True)}
    return _paper_like_table(), rows


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(_data())
@example(_spread_at_a_dropped_point())
@example(_loose_bound_at_the_last_M())
def test_a_run_on_a_subset_of_the_grid_never_contradicts_the_full_run(data):
    """What a quick run (or any grid less some points) decides, the full run decides alike."""
    J, rows = data
    full = check_claims(_t1(J), _f2(rows), FULL)
    for sub_N, sub_M, sub_f in SUBSETS:
        part = check_claims(_t1(J, sub_N, sub_M), _f2(rows, sub_f), FULL)
        for a, b in zip(part, full, strict=True):
            assert a["claim"] == b["claim"]
            assert a["verdict"] in (NOT_CHECKED, b["verdict"]), (sub_N, sub_M, sub_f, a, b)


def test_the_quick_grid_is_a_subset_of_the_full_grid():
    quick = grid(True)
    for k in ("table_N", "table_M", "fig2_M", "fig3_M", "compare_M", "compare_gammas"):
        assert set(quick[k]) <= set(FULL[k]), k
    for k in ("fig2_N", "fig3_N", "compare_N"):
        assert quick[k] == FULL[k]


# ---------------------------------------------------------------------------------------------
# the comparison figures: failed loops are drawn as failed
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep(paper_scenario):
    return gamma_sweep(paper_scenario, 20, 5, (0.5, 0.8, 1.0))


def test_gamma_sweep_draws_failed_loops_as_failures_not_values(sweep, paper_scenario):
    series = gamma_sweep_series(sweep)
    filt, mpc = series["CBF-QP filter"], series["MPC-CBF N=20 M=5"]
    # gamma = 0.5: both loops are infeasible at step 0 (h2(x0) = 0.2 is no margin of a loop)
    for d in (filt, mpc):
        assert d["outcome"][0] == "infeasible at step 0"
        assert d["J"][0] is None and d["margin"][0] is None and 0.5 in d["failed"]
    # gamma = 0.8: the loops converge; J and margin are the library's
    direct = paper_scenario.simulate(20, 5, on_infeasible="stop")
    assert mpc["outcome"][1] == "ok" and mpc["J"][1] == pytest.approx(direct.J, rel=1e-12)
    assert mpc["margin"][1] == pytest.approx(direct.min_barrier, rel=1e-12)
    # gamma = 1: the filter fails after one step, the MPC converges
    assert filt["outcome"][2] == "infeasible at step 1" and filt["margin"][2] is None
    assert mpc["outcome"][2] == "ok" and mpc["J"][2] is not None
    # the figure's curves carry no value where a loop failed
    fig = plot_gamma_sweep(sweep, "paper")
    ax_J, ax_m = fig.axes[0], fig.axes[1]
    for ax in (ax_J, ax_m):
        curves = [ln for ln in ax.get_lines() if ln.get_label() in series]
        assert {ln.get_label() for ln in curves} == set(series)
        for ln in curves:
            y = np.asarray(ln.get_ydata(), dtype=float)
            assert np.isnan(y[0])  # gamma = 0.5 failed for both
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_gamma_sweep_series_of_a_loop_that_did_not_converge():
    sw = {
        "gamma": [0.5, 1.0],
        "controllers": {
            "A": {
                "J": [3.0, 7.0],
                "min_barrier": [0.1, 0.2],
                "status": ["max_steps", "ok"],
                "steps": [40, 12],
            }
        },
    }
    d = gamma_sweep_series(sw)["A"]
    assert d["J"] == [None, 7.0] and d["margin"] == [0.1, 0.2]
    assert d["unconverged"] == [0.5] and d["failed"] == []
    assert d["outcome"] == ["no convergence in 40 steps", "ok"]


def test_trajectory_panels_split_by_family_and_name_the_coinciding_paths(paper_scenario):
    cmp = compare(paper_scenario, 20, (1, 3, 5))
    assert len(cmp.rows) == comparison_size(20, (1, 3, 5))
    names = [r["name"] for r in cmp.rows]
    panels = trajectory_panels(names, cmp.results)
    assert [p["family"] for p in panels] == ["CBF-QP filter", "CLF-CBF QP", "MPC-CBF", "MPC-DC"]
    drawn = [n for p in panels for e in p["entries"] for n in e["names"]]
    assert sorted(drawn) == sorted(names)  # every loop is in exactly one entry
    by = {n: e for p in panels for e in p["entries"] for n in e["names"]}
    same = by["MPC-CBF N=20 M=3"]["names"]
    assert same == ["MPC-CBF N=20 M=3", "MPC-CBF N=20 M=5", "MPC-CBF full N=20 M=20"]
    assert "same path" in by["MPC-CBF N=20 M=3"]["label"]
    assert by["MPC-CBF N=20 M=1"]["names"] == ["MPC-CBF N=20 M=1"]  # M = 1 differs
    res = {n: r for n, r in zip(names, cmp.results, strict=True)}
    for p in panels:
        for e in p["entries"]:
            first = res[e["names"][0]].states
            for n in e["names"][1:]:
                assert np.allclose(res[n].states, first, rtol=0, atol=1e-6)
        for a, b in zip(p["entries"], p["entries"][1:], strict=False):
            sa, sb = res[a["names"][0]].states, res[b["names"][0]].states
            assert sa.shape != sb.shape or not np.allclose(sa, sb, rtol=0, atol=1e-6)


def test_comparison_size_counts_every_controller(paper_scenario):
    for N, Ms in ((6, (0, 6)), (6, (1,))):
        assert len(compare(paper_scenario, N, Ms, max_steps=2).rows) == comparison_size(N, Ms)


# ---------------------------------------------------------------------------------------------
# names from user data, labels
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, stem",
    [
        ("paper", "paper"),
        ("/../../../../tmp/x/ESCAPED", "tmp_x_ESCAPED"),
        ("..", "scenario"),
        ("", "scenario"),
        (".hidden", "hidden"),
        ("a b\\c:d", "a_b_c_d"),
        ("Düsentrieb-2", "Düsentrieb-2"),
    ],
)
def test_safe_stem(name, stem):
    assert safe_stem(name) == stem
    assert "/" not in stem and "\\" not in stem and not stem.startswith(".")


def test_unique_names():
    assert unique_names(["a", "b", "a", "a"]) == ["a", "b", "a_2", "a_3"]


def test_axis_labels_carry_units(paper_scenario):
    assert state_labels(paper_scenario) == ["px (m)", "py (m)", "vx (m/s)", "vy (m/s)"]
    assert axis_label("x1") == "x1"


# ---------------------------------------------------------------------------------------------
# no file leaves the output folder
# ---------------------------------------------------------------------------------------------


def _tiny_grid(quick: bool) -> dict:
    return {
        "table_N": (6,),
        "table_M": (0, 1),
        "fig2_N": 6,
        "fig2_M": (2,),
        "fig3_N": 6,
        "fig3_M": (1,),
        "compare_N": 6,
        "compare_M": (1,),
        "compare_gammas": (0.8,),
    }


def _files_under(root):
    return {p for p in root.rglob("*") if p.is_file()}


def test_names_from_user_data_stay_inside_the_output_folder(tmp_path, monkeypatch):
    """A scenario named '/../../../../tmp/x/ESCAPED': every file lands in --out."""
    import chmpc.reports.reproduce as rep
    from chmpc.reports.comparison import write_comparison
    from chmpc.scenarios.builtin import builtin_scenario_text
    from chmpc.scenarios.loader import load_scenario

    text, _ = builtin_scenario_text("paper-certificate")  # short closed loops
    evil = "/../../../../ESCAPED"
    src = tmp_path / "scenario" / "evil.toml"
    src.parent.mkdir()
    src.write_text(text.replace('name = "paper-certificate"', f'name = "{evil}"', 1))
    out = tmp_path / "a" / "b" / "c" / "out"  # four levels below tmp_path
    before = _files_under(tmp_path)
    monkeypatch.setattr(rep, "grid", _tiny_grid)
    res = rep.reproduce(out, progress=False, scenarios=(str(src),))
    sc = load_scenario(src)
    files = write_comparison(res.comparison, sc, out / "cmp", stem="../../../../ESCAPED")
    written = _files_under(tmp_path) - before
    assert written and all(out in p.parents for p in written), sorted(written)
    assert {p.resolve() for p in res.files + files} == {p.resolve() for p in written}
    assert res.stems == {evil: "ESCAPED"}
    assert (out / "table1_ESCAPED.csv").is_file() and (out / "compare_ESCAPED.md").is_file()
    assert (out / "cmp" / "ESCAPED.json").is_file()
    assert evil in (out / "report.md").read_text()  # the name itself is still reported
