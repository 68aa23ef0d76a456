"""``plot()`` and ``to_pandas()`` of the results: the frames hold the objects' own numbers, the
figures draw what they say (labels with units, one line per series), and pandas is optional."""

from __future__ import annotations

import dataclasses
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from chmpc import (  # noqa: E402
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    QuadraticCost,
    double_integrator,
    simulate,
)
from chmpc.baselines.compare import compare, gamma_sweep  # noqa: E402
from chmpc.certificates import analyze  # noqa: E402
from chmpc.errors import ConfigurationError  # noqa: E402
from chmpc.scenarios.loader import load_scenario  # noqa: E402
from chmpc.studies.maps import feasibility_map  # noqa: E402
from chmpc.studies.records import PointResult, PointTiming, TaskRecord  # noqa: E402
from chmpc.studies.set_certificate import certify_set  # noqa: E402
from chmpc.studies.store import ResultStore  # noqa: E402


def _pandas():
    return pytest.importorskip("pandas", reason="to_pandas needs pandas (pip install pandas)")


@pytest.fixture(scope="module")
def loop_and_cert():
    system = double_integrator(1, dt=0.3)
    cons = Constraints(
        inputs=InputBox([-1], [1]), barriers=[AffineCBF(c=[1, 0], d=1.0, gamma=0.5, name="wall")]
    )
    mpc = ConstraintHorizonMPC(system, QuadraticCost(Q=[1, 1], R=[1]), cons, N=6, M=2)
    loop = simulate(mpc, x0=[-0.5, 0.3])
    return loop, analyze(mpc, loop)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _lines(ax) -> list:
    """The data lines of ``ax`` (not the horizontal reference lines)."""
    return [ln for ln in ax.get_lines() if len(np.unique(ln.get_ydata())) > 1]


# -- the closed loop -------------------------------------------------------------------------


def test_closed_loop_frame_holds_the_loop(loop_and_cert):
    _pandas()
    loop, _ = loop_and_cert
    df = loop.to_pandas()
    T = loop.T
    assert len(df) == T + 1 and list(df["k"]) == list(range(T + 1))
    np.testing.assert_array_equal(df[["x1", "x2"]].to_numpy(), loop.states)
    np.testing.assert_array_equal(df["u1"].to_numpy()[:T], loop.inputs[:, 0])
    assert np.isnan(df["u1"].iloc[T]) and np.isnan(df["stage_cost"].iloc[T])  # no input at x(T)
    np.testing.assert_array_equal(df["wall"].to_numpy(), loop.barrier_values[:, 0])
    np.testing.assert_array_equal(df["V_N"].to_numpy()[:T], loop.values)
    assert df["stage_cost"].sum() == pytest.approx(loop.J, rel=1e-12)  # J = sum_k l(x(k), u(k))
    assert df["shifted"].isna().iloc[T] and not df["shifted"].iloc[:T].any()
    assert df["iterations"].iloc[:T].tolist() == loop.iterations.tolist()
    assert loop.to_dataframe().equals(df)


def test_closed_loop_frame_with_uncertainty_and_outputs():
    _pandas()
    sc = load_scenario("paper")
    from chmpc import GaussianNoise

    mpc = sc.controller(6, 2)
    loop = simulate(
        mpc, sc.x0, max_steps=5, measurement_noise=GaussianNoise(std=[1e-3] * 4), seed=3
    )
    df = loop.to_pandas()
    names = list(sc.state_names)
    np.testing.assert_array_equal(df[names].to_numpy(), loop.states)
    np.testing.assert_array_equal(
        df[[f"meas_{n}" for n in names]].to_numpy(), loop.measured_states[: loop.T + 1]
    )
    assert len(set(df.columns)) == len(df.columns)


def test_closed_loop_plot_has_labelled_panels(loop_and_cert):
    loop, _ = loop_and_cert
    fig = loop.plot()
    assert isinstance(fig, Figure)
    states, inputs, barriers = fig.axes
    assert [len(states.get_lines()), len(inputs.get_lines())] == [2, 1]
    assert all(ax.get_xlabel() == "step k" for ax in fig.axes)
    assert [ln.get_label() for ln in barriers.get_lines()][0] == "wall"
    sc = load_scenario("paper")
    path = simulate(sc.controller(6, 2), sc.x0, max_steps=10).plot(scenario=sc)
    assert path.axes[0].get_xlabel() == "px (m)" and path.axes[0].get_ylabel() == "py (m)"
    assert path.axes[1].get_xlabel() == "time t (s)"


# -- the certificate -------------------------------------------------------------------------


def test_certificate_frames_hold_the_matrix_and_the_steps(loop_and_cert):
    _pandas()
    loop, cert = loop_and_cert
    df = cert.to_pandas()
    wide = df.pivot(index="row", columns="k", values="entry").to_numpy()
    np.testing.assert_array_equal(wide, cert.beta_matrix)
    assert df["condition"].iloc[0] == cert.row_labels[0]
    assert set(df["how"]) <= {"computed", "closed form", "trivial", "uncovered", "failed"}
    steps = cert.to_pandas("steps")
    assert steps["largest_entry"].max() == cert.beta  # beta is the largest entry
    # the a-posteriori ratio from the loop's own values, computed here
    dV = loop.values[:-1] - loop.values[1:]  # V_N(x(k)) - V_N(x(k+1)), k < T - 1
    np.testing.assert_allclose(
        steps["a_posteriori_ratio"].to_numpy()[:-1], dV / loop.stage_costs[:-1], rtol=1e-12
    )
    assert steps["a_posteriori_ratio"].min() == pytest.approx(cert.a_posteriori.alpha)
    assert steps["per_inequality_alpha"].min() == pytest.approx(cert.per_inequality.alpha)
    np.testing.assert_array_equal(
        cert.a_posteriori.to_pandas()["ratio"].to_numpy(), cert.a_posteriori.decrease
    )
    assert cert.per_inequality.to_pandas()["alpha_k"].min() == cert.per_inequality.alpha
    with pytest.raises(ConfigurationError, match="table: expected"):
        cert.to_pandas("matrix")


def test_certificate_plot_draws_each_bound_that_exists(loop_and_cert):
    _, cert = loop_and_cert
    fig = cert.plot()
    entries, ratios, bounds = fig.axes
    assert entries.get_xlabel() == ratios.get_xlabel() == "closed-loop step k"
    assert "dimensionless" in entries.get_ylabel() and "dimensionless" in bounds.get_ylabel()
    assert len(_lines(ratios)) == 2  # the a-posteriori ratio and the per-inequality alpha_k
    # one bar per value that exists: V_N(x0), the sharp and a-posteriori bounds, V_N^full;
    # the paper's form gives no bound here (alpha < 0), so it has no bar
    assert cert.bound is None and cert.alpha < 0
    heights = sorted(p.get_height() for p in bounds.patches)
    want = [cert.V_N0, cert.per_inequality.bound, cert.a_posteriori.bound, cert.bracket.V_full]
    np.testing.assert_allclose(heights, sorted(want))
    fig = cert.a_posteriori.plot()
    assert len(_lines(fig.axes[0])) == 1 and fig.axes[0].get_ylabel() == "ratio (dimensionless)"
    fig, ax = plt.subplots()
    assert cert.per_inequality.plot(ax=ax) is fig
    over_states = dataclasses.replace(cert.per_inequality, form="per row", step_alpha=np.zeros(0))
    with pytest.raises(ConfigurationError, match="has no per-step alpha"):
        over_states.plot()


# -- comparison ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def comparison():
    sc = load_scenario("paper")
    cmp = compare(sc, N=6, Ms=[1, 3], max_steps=40)
    cmp.gamma_sweep = gamma_sweep(sc, N=6, M=3, gammas=(0.4, 0.8), max_steps=40)
    return sc, cmp


def test_comparison_frames(comparison):
    _pandas()
    _, cmp = comparison
    df = cmp.to_pandas()
    pd = _pandas()
    assert list(df.columns) == list(cmp.rows[0]) and len(df) == len(cmp.rows)
    for i, row in enumerate(cmp.rows):
        for key, v in row.items():  # a missing value (no failure step) is pandas' NA
            assert df.at[i, key] == v if v is not None else pd.isna(df.at[i, key])
    g = cmp.to_pandas("gamma")
    assert len(g) == 2 * len(cmp.gamma_sweep["controllers"])
    for name, d in cmp.gamma_sweep["controllers"].items():
        assert g[g["controller"] == name]["J"].tolist() == d["J"]


def test_comparison_plots(comparison):
    sc, cmp = comparison
    fig = cmp.plot(scenario=sc)
    assert fig.axes[0].get_xlabel() == "px (m)"
    assert len(cmp.plot("gamma").axes) == 4
    with pytest.raises(ConfigurationError, match="kind: expected"):
        cmp.plot("bars")


# -- sweep results ---------------------------------------------------------------------------


def _store(tmp_path) -> ResultStore:
    results = [
        PointResult(
            key=f"k{i}",
            idx=i,
            N=N,
            M=M,
            gamma=None,
            x0=(float(i), 0.0),
            status=st,
            converged=st == "ok",
            T=5,
            J=J,
            V_N0=1.0,
            min_barrier=0.1,
            failure_step=None,
            solves=1,
            safe=True,
        )  # fmt: skip
        for i, (N, M, st, J) in enumerate(
            [
                (6, 1, "ok", 2.0),
                (6, 1, "ok", 4.0),
                (6, 3, "ok", 1.0),
                (6, 3, "infeasible", None),
                (8, 1, "ok", 5.0),
                (8, 1, "ok", 7.0),
            ]
        )
    ]
    st = ResultStore.open(tmp_path / "s.db", "h" * 64, {"name": "demo", "points": "6"})
    run = st.start_run("serial", 1, 6, 6)
    st.add_task(
        TaskRecord(results, [PointTiming(r.key, 0.0, 0.0) for r in results], "1", 0, 0, 0, 0),
        run,
        0,
    )
    st.finish_run(run, "complete")
    return st


def test_store_frames(tmp_path):
    _pandas()
    with _store(tmp_path) as st:
        df = st.to_pandas()
        header, rows = st.table()
        assert list(df.columns) == header and len(df) == 6
        assert df["J"].tolist()[:3] == [2.0, 4.0, 1.0] and df["x0_x1"].tolist() == list(range(6))
        s = st.summary().to_pandas()
    assert s[["N", "M", "points", "ok"]].to_numpy().tolist() == [
        [6, 1, 2, 2],
        [6, 3, 2, 1],
        [8, 1, 2, 2],
    ]
    assert s["J_mean"].tolist() == [3.0, 1.0, 6.0]


def test_sweep_plot_marks_means_over_a_subset(tmp_path):
    with _store(tmp_path) as st:
        fig = st.plot()
        conv = st.summary().plot("converged_fraction")
        with pytest.raises(ConfigurationError, match="quantity: expected"):
            st.summary().plot("speed")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "constraint horizon M" and "dimensionless" in ax.get_ylabel()
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["N=6", "N=8"]
    # per N: the line, the filled markers (every start converged), the open ones (a subset)
    filled, hollow = ax.get_lines()[1], ax.get_lines()[2]
    assert list(filled.get_ydata()) == [3.0] and list(hollow.get_ydata()) == [1.0]
    np.testing.assert_array_equal(conv.axes[0].get_lines()[0].get_ydata(), [1.0, 0.5])


# -- maps and set certificates ---------------------------------------------------------------


def test_map_frame_and_plot():
    fmap = feasibility_map(
        "paper-certificate", N=[4], M=[1, 2], nx=3, ny=2, workers=1, progress=False
    )
    fig = fmap.plot("J")
    assert len(fig.axes) == 3  # two panels and the colour bar
    assert fig.axes[0].get_xlabel() == "px (m)"
    pd = _pandas()
    df = fmap.to_pandas()
    assert len(df) == 2 * 6 and isinstance(df, pd.DataFrame)
    part = df[(df["N"] == 4) & (df["M"] == 2)]
    np.testing.assert_array_equal(part["J"].to_numpy(), fmap.J[(4, 2)].ravel())
    np.testing.assert_array_equal(part["status"].to_numpy(), fmap.status[(4, 2)].ravel())
    np.testing.assert_array_equal(part["px"].to_numpy(), np.tile(fmap.xs, 2))
    np.testing.assert_array_equal(part["py"].to_numpy(), np.repeat(fmap.ys, 3))


def test_set_certificate_frame_and_plot():
    sc = load_scenario("paper-certificate")
    cert = certify_set(
        "paper-certificate", N=6, M=2, K=6, seed=1, coords=["px", "py"], workers=1, progress=False
    )
    fig, ax = plt.subplots()
    assert cert.plot(ax=ax) is fig and ax.get_xlabel() == "number of samples k"
    assert cert.plot("samples", scenario=sc).axes[0].get_xlabel() == "px"
    pd = _pandas()
    df = cert.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == cert.K
    np.testing.assert_array_equal(df[list(cert.names)].to_numpy(), cert.samples)
    np.testing.assert_array_equal(df["beta"].to_numpy(), cert.state_beta)
    assert df["beta_first_k"].iloc[-1] == cert.beta


# -- pandas is optional ----------------------------------------------------------------------


def test_without_pandas_the_error_says_how_to_install_it(loop_and_cert, monkeypatch):
    loop, cert = loop_and_cert
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError
    for call in (loop.to_pandas, cert.to_pandas, cert.a_posteriori.to_dataframe):
        with pytest.raises(ConfigurationError) as err:
            call()
        msg = str(err.value)
        assert "needs pandas (pip install pandas" in msg and "\n" not in msg
        assert msg.split(":")[0].endswith("to_pandas")


_SWEEP = """
version = 1
name = "frame"
[scenario]
name = "paper"
[grid]
N = [4]
M = [1, 2]
[[initial_states]]
kind = "list"
states = [[-1.0, 0.5, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]]
"""


def test_sweep_report_frame_reads_the_store_and_keeps_earlier_points(tmp_path):
    from chmpc.studies.run import run_sweep
    from chmpc.studies.spec import load_sweep_spec

    _pandas()
    path = tmp_path / "frame.toml"
    path.write_text(_SWEEP)
    spec = load_sweep_spec(path)
    db = tmp_path / "frame.db"
    rep = run_sweep(spec, db, workers=1, progress=False)
    with ResultStore.open_existing(db) as st:
        header, rows = st.table()
    df = rep.to_pandas()
    assert list(df.columns) == header and len(df) == 4 == rep.points_total
    assert df["M"].tolist() == [r[header.index("M")] for r in rows]
    again = run_sweep(spec, db, workers=1, progress=False)  # computes nothing: same frame
    assert again.points_computed == 0 and again.to_pandas().equals(df)
    # in memory: the frame of the kept results is the store's; without them, one clear error
    kept = run_sweep(spec, None, workers=1, progress=False, keep_results=True).to_pandas()
    assert kept.equals(df) and "x0_px" in df.columns
    with pytest.raises(ConfigurationError, match="keep_results=True"):
        run_sweep(spec, None, workers=1, progress=False).to_pandas()
    fig = rep.plot()  # the store's summary: one line for N = 4 over M = 1, 2
    assert fig.axes[0].get_xlabel() == "constraint horizon M"
    assert list(fig.axes[0].get_lines()[0].get_xdata()) == [1, 2]
    plt.close(fig)
    with pytest.raises(ConfigurationError, match="keeps no store"):
        run_sweep(spec, None, workers=1, progress=False).plot()
