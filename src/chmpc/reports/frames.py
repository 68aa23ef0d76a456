"""Tidy pandas DataFrames of chmpc's results (what the results' ``to_pandas()`` return).

pandas is optional (``pip install pandas``, or the ``parquet`` extra): without it every function
here raises a :class:`~chmpc.errors.ConfigurationError` that says how to install it.  Each frame
has one row per observation (a closed-loop step, a beta-matrix entry, a controller, a sweep
setting, a grid point, a sample) and one column per variable.  A value that does not exist for
a row (the input at ``x(T)``, ``V_N`` on a shifted step) is pandas' missing value (NaN, or
``<NA>`` in the nullable integer, boolean and string columns), never a made-up number.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.reports.files import unique_names

if TYPE_CHECKING:  # pragma: no cover
    import pandas

    from chmpc.baselines.compare import Comparison
    from chmpc.certificates.a_posteriori import APosterioriBound
    from chmpc.certificates.analysis import Certificate
    from chmpc.certificates.per_inequality import PerInequality
    from chmpc.certificates.sets import SetCertificate
    from chmpc.simulation.result import ClosedLoopResult
    from chmpc.studies.maps import FeasibilityMap
    from chmpc.studies.run import SweepReport
    from chmpc.studies.store import ResultStore, StoreSummary

__all__ = [
    "certificate_frame",
    "closed_loop_frame",
    "column_largest",
    "comparison_frame",
    "map_frame",
    "ratios_frame",
    "require_pandas",
    "set_certificate_frame",
    "step_frame",
    "store_frame",
    "summary_frame",
]


def require_pandas(what: str = "to_pandas"):
    """The ``pandas`` module, or a one-line error that says how to install it.

    Parameters
    ----------
    what : str
        Named at the start of the error (the method that needs pandas).

    Returns
    -------
    module
        ``pandas``.

    Raises
    ------
    ConfigurationError
        If pandas cannot be imported.
    """
    try:
        import pandas
    except ImportError:
        raise ConfigurationError(
            f"{what}: needs pandas (pip install pandas, or pip install 'chmpc[parquet]')"
        ) from None
    return pandas


def _pad(values, length: int, dtype=float) -> np.ndarray:
    """``values`` (rows first) padded with NaN rows to ``length`` rows."""
    a = np.asarray(values, dtype=dtype)
    if a.shape[0] >= length:
        return a[:length]
    pad = np.full((length - a.shape[0], *a.shape[1:]), np.nan)
    return np.concatenate([a, pad])


def _frame(columns: list[tuple[str, Any]], what: str) -> pandas.DataFrame:
    """A DataFrame of ``(name, column)`` pairs in order; a repeated name gets ``_2``, ``_3``."""
    pd = require_pandas(what)
    names = unique_names([name for name, _ in columns])
    return pd.DataFrame({n: col for n, (_, col) in zip(names, columns, strict=True)})


def _names(names, prefix: str, n: int) -> list[str]:
    return list(names) if len(names) == n else [f"{prefix}{i + 1}" for i in range(n)]


def closed_loop_frame(res: ClosedLoopResult) -> pandas.DataFrame:
    """One row per closed-loop state ``x(0) .. x(T)``: the state and what was applied there.

    Parameters
    ----------
    res : ClosedLoopResult

    Returns
    -------
    pandas.DataFrame
        ``k``; the states (by name); the inputs, ``stage_cost``, ``V_N``, ``shifted``,
        ``solver_status``, ``solve_time_s`` and ``iterations`` (missing at ``k = T``: no input
        is applied at the last state; ``V_N`` missing on shifted steps); one column per barrier
        value ``h(x(k))`` (by its name); with an output model ``y_<output>``; with a reference
        ``ref_<name>`` and ``err_<name>``; per soft group ``slack_<group>``; with uncertainty
        the measured states ``meas_<state>``, the disturbance ``w_<state>`` and the
        measurement noise ``v_<state>``.
    """
    pd = require_pandas("ClosedLoopResult.to_pandas")
    T, n = res.T, res.states.shape[1]
    rows = T + 1
    sn = _names(res.state_names, "x", n)
    un = _names(res.input_names, "u", res.inputs.shape[1])
    X, U = res.states[:rows], _pad(res.inputs, rows)
    cols: list[tuple[str, Any]] = [("k", np.arange(rows))]
    cols += [(s, X[:, i]) for i, s in enumerate(sn)]
    cols += [(u, U[:, i]) for i, u in enumerate(un)]
    cols += [
        ("stage_cost", _pad(res.stage_costs, rows)),
        ("V_N", _pad(res.values, rows)),
        ("shifted", pd.array([bool(v) for v in res.shifted[:T]] + [None], dtype="boolean")),
        ("solver_status", pd.array([str(s) for s in res.statuses[:T]] + [None], dtype="string")),
        ("solve_time_s", _pad(res.solve_times, rows)),
        ("iterations", pd.array([int(v) for v in res.iterations[:T]] + [None], dtype="Int64")),
    ]
    cols += [(b, res.barrier_values[:rows, j]) for j, b in enumerate(res.barrier_names)]
    if res.outputs is not None:
        on = _names(res.output_names, "y", res.outputs.shape[1])
        Y = _pad(res.outputs, rows)
        cols += [(f"y_{o}", Y[:, i]) for i, o in enumerate(on)]
    if res.reference is not None:
        what = res.output_names if res.outputs is not None else res.state_names
        rn = _names(what, "r", res.reference.shape[1])
        R, E = _pad(res.reference, rows), _pad(res.tracking_error, rows)
        cols += [(f"ref_{r}", R[:, i]) for i, r in enumerate(rn)]
        cols += [(f"err_{r}", E[:, i]) for i, r in enumerate(rn)]
    cols += [(f"slack_{g}", _pad(d["slack"], rows)) for g, d in res.soft.items()]
    for prefix, arr in (
        ("meas_", res.measured_states),
        ("w_", res.disturbances),
        ("v_", res.measurement_noise),
    ):
        if arr is not None:
            A = _pad(arr, rows)
            cols += [(f"{prefix}{s}", A[:, i]) for i, s in enumerate(sn)]
    return _frame(cols, "ClosedLoopResult.to_pandas")


def _column_name(cert: Certificate) -> str:
    """``k`` where the matrix columns are closed-loop steps, else ``sample``."""
    return "k" if cert.samples in ("proof", "trajectory") else "sample"


def certificate_frame(cert: Certificate, table: str = "entries") -> pandas.DataFrame:
    """A certificate's table: one row per beta-matrix entry, or per closed-loop step.

    Parameters
    ----------
    cert : Certificate
    table : {"entries", "steps"}
        ``"entries"``: the beta matrix in long form, with ``row`` (index into
        ``row_labels``), ``condition`` (the row's label), ``k`` (the closed-loop step,
        ``samples="proof"`` or ``"trajectory"``) or ``sample`` (the state's index otherwise),
        ``entry`` (``numerator / denominator - 1``; NaN where uncovered, ``inf`` where a solve
        failed) and ``how``: ``"computed"``, or why the entry is excluded (``"closed form"``,
        ``"trivial"``, ``"uncovered"``, ``"failed"``).  ``"steps"``: see :func:`step_frame`.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ConfigurationError
        For an unknown ``table``.
    """
    require_pandas("Certificate.to_pandas")
    if table == "steps":
        return step_frame(cert)
    if table != "entries":
        raise ConfigurationError(f"table: expected 'entries' or 'steps', got {table!r}")
    mat = np.asarray(cert.beta_matrix, dtype=float)
    rows, cols = np.meshgrid(np.arange(mat.shape[0]), np.arange(mat.shape[1]), indexing="ij")
    how = {(e["row"], e["sample"]): e.get("how", "excluded") for e in cert.excluded}
    labels = list(cert.row_labels) + [""] * max(0, mat.shape[0] - len(cert.row_labels))
    return _frame(
        [
            ("row", rows.ravel()),
            ("condition", [labels[r] for r in rows.ravel()]),
            (_column_name(cert), cols.ravel()),
            ("entry", mat.ravel()),
            (
                "how",
                [
                    how.get((int(r), int(c)), "computed")
                    for r, c in zip(rows.flat, cols.flat, strict=True)
                ],
            ),
        ],
        "Certificate.to_pandas",
    )


def step_frame(cert: Certificate) -> pandas.DataFrame:
    """One row per closed-loop step of a certificate along a loop: what each one checks there.

    Parameters
    ----------
    cert : Certificate
        Along a closed loop (``samples="proof"``).

    Returns
    -------
    pandas.DataFrame
        ``k``; ``largest_entry`` (the largest beta-matrix entry of the step's column, for
        ``M'``); ``a_posteriori_ratio`` (``(V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k))``) and
        ``per_inequality_alpha`` (``alpha_k`` of the sharp form), missing where not computed.

    Raises
    ------
    ConfigurationError
        For a certificate over states (it has no steps).
    """
    require_pandas("Certificate.to_pandas")
    if cert.samples != "proof":
        raise ConfigurationError(
            f"table='steps': a certificate with samples={cert.samples!r} has no closed-loop"
            " steps (use table='entries')"
        )
    mat = np.asarray(cert.beta_matrix, dtype=float)
    T = mat.shape[1]
    largest = column_largest(mat)
    post = cert.a_posteriori
    sharp = cert.per_inequality
    ratio = post.decrease if post is not None and len(post.decrease) == T else np.full(T, np.nan)
    alpha_k = (
        sharp.step_alpha if sharp is not None and len(sharp.step_alpha) == T else np.full(T, np.nan)
    )
    return _frame(
        [
            ("k", np.arange(T)),
            ("largest_entry", largest),
            ("a_posteriori_ratio", np.asarray(ratio, dtype=float)),
            ("per_inequality_alpha", np.asarray(alpha_k, dtype=float)),
        ],
        "Certificate.to_pandas",
    )


def column_largest(matrix) -> np.ndarray:
    """The largest entry of each column of a beta matrix (NaN where every entry is NaN).

    Parameters
    ----------
    matrix : array_like (rows, columns)

    Returns
    -------
    ndarray (columns,)
    """
    mat = np.asarray(matrix, dtype=float)
    if mat.shape[0] == 0:
        return np.full(mat.shape[1], np.nan)
    filled = np.where(np.isnan(mat), -np.inf, mat)
    return np.where(np.isnan(mat).all(axis=0), np.nan, filled.max(axis=0))


def ratios_frame(bound: APosterioriBound | PerInequality) -> pandas.DataFrame:
    """One row per closed-loop step: the a-posteriori ratio or the per-inequality ``alpha_k``.

    Parameters
    ----------
    bound : APosterioriBound or PerInequality

    Returns
    -------
    pandas.DataFrame
        ``k`` and ``ratio`` (``APosterioriBound``: ``(V_N(x(k)) - V_N(x(k+1))) / l(x(k), u(k))``,
        NaN where ``l = 0``) or ``alpha_k`` (``PerInequality`` along a loop; no rows over
        states).
    """
    name = type(bound).__name__
    require_pandas(f"{name}.to_pandas")
    values = bound.decrease if name == "APosterioriBound" else bound.step_alpha
    values = np.asarray(values, dtype=float)
    column = "ratio" if name == "APosterioriBound" else "alpha_k"
    return _frame([("k", np.arange(values.size)), (column, values)], f"{name}.to_pandas")


def comparison_frame(cmp: Comparison, table: str = "controllers") -> pandas.DataFrame:
    """The comparison's table: one row per controller, or per controller and gamma.

    Parameters
    ----------
    cmp : Comparison
    table : {"controllers", "gamma"}
        ``"controllers"``: the rows of ``chmpc compare`` (``name``, ``status``,
        ``closed_loop_cost``, ...); ``"gamma"``: the gamma sweep, one row per ``(gamma,
        controller)`` with ``J``, ``min_barrier``, ``status`` and ``steps``.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ConfigurationError
        For an unknown ``table``, or ``"gamma"`` without a gamma sweep.
    """
    pd = require_pandas("Comparison.to_pandas")
    if table == "controllers":
        return pd.DataFrame(cmp.rows)
    if table != "gamma":
        raise ConfigurationError(f"table: expected 'controllers' or 'gamma', got {table!r}")
    if cmp.gamma_sweep is None:
        raise ConfigurationError("table='gamma': this comparison has no gamma sweep")
    out = []
    for name, d in cmp.gamma_sweep["controllers"].items():
        for i, g in enumerate(cmp.gamma_sweep["gamma"]):
            out.append({"gamma": g, "controller": name, **{k: v[i] for k, v in d.items()}})
    return pd.DataFrame(out)


def store_frame(store: ResultStore) -> pandas.DataFrame:
    """Every result of a sweep store, one row per point (the columns of ``export_csv``).

    Parameters
    ----------
    store : ResultStore

    Returns
    -------
    pandas.DataFrame
        One row per point in the sweep's order; ``x0`` as one column per state.
    """
    pd = require_pandas("ResultStore.to_pandas")
    header, rows = store.table()
    return pd.DataFrame(rows, columns=header)


def sweep_frame(rep: SweepReport) -> pandas.DataFrame:
    """Every result of a sweep run, one row per point (the columns of ``export_csv``).

    Parameters
    ----------
    rep : SweepReport
        Read from its store file; an in-memory sweep needs ``keep_results=True``.

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ConfigurationError
        For an in-memory sweep run without ``keep_results=True`` (its results are gone).
    """
    from chmpc.studies.store import ResultStore, results_table

    pd = require_pandas("SweepReport.to_pandas")
    if rep.db != ":memory:":
        with ResultStore.open_existing(rep.db) as store:
            return store_frame(store)
    if rep.results or not rep.points_total:
        header, rows = results_table(rep.results, rep.state_names)
    else:
        raise ConfigurationError(
            "SweepReport.to_pandas: an in-memory sweep (db=None) keeps its results only with"
            " run_sweep(..., keep_results=True)"
        )
    return pd.DataFrame(rows, columns=header)


def summary_frame(summary: StoreSummary) -> pandas.DataFrame:
    """One row per ``(N, M, gamma)`` setting of a sweep: what ``chmpc results`` tabulates.

    Parameters
    ----------
    summary : StoreSummary

    Returns
    -------
    pandas.DataFrame
        The keys of :attr:`~chmpc.studies.store.StoreSummary.settings` as columns.
    """
    pd = require_pandas("StoreSummary.to_pandas")
    return pd.DataFrame(summary.settings)


def map_frame(fmap: FeasibilityMap) -> pandas.DataFrame:
    """One row per grid point and ``(N, M)`` of a feasibility map.

    Parameters
    ----------
    fmap : FeasibilityMap

    Returns
    -------
    pandas.DataFrame
        ``N``, ``M``, the two grid coordinates (by name), ``status``, ``feasible``, ``J``
        (NaN where the loop did not converge) and ``min_barrier`` (NaN where the start is
        infeasible).
    """
    require_pandas("FeasibilityMap.to_pandas")
    gx, gy = np.meshgrid(fmap.xs, fmap.ys)  # [j, i] as the map's arrays
    parts: dict[str, list] = {k: [] for k in ("N", "M", "x", "y", "st", "fe", "J", "mb")}
    for N, M in fmap.settings:
        size = gx.size
        parts["N"].append(np.full(size, N))
        parts["M"].append(np.full(size, M))
        parts["x"].append(gx.ravel())
        parts["y"].append(gy.ravel())
        parts["st"].append(np.asarray(fmap.status[(N, M)]).ravel().astype(str))
        parts["fe"].append(np.asarray(fmap.feasible[(N, M)]).ravel().astype(bool))
        parts["J"].append(np.asarray(fmap.J[(N, M)], dtype=float).ravel())
        parts["mb"].append(np.asarray(fmap.min_barrier[(N, M)], dtype=float).ravel())
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
    return _frame(
        [
            ("N", cat["N"].astype(int)),
            ("M", cat["M"].astype(int)),
            (fmap.names[0], cat["x"]),
            (fmap.names[1], cat["y"]),
            ("status", cat["st"]),
            ("feasible", cat["fe"].astype(bool)),
            ("J", cat["J"]),
            ("min_barrier", cat["mb"]),
        ],
        "FeasibilityMap.to_pandas",
    )


def set_certificate_frame(cert: SetCertificate) -> pandas.DataFrame:
    """One row per sample of a set certificate (the rows of ``samples.csv``).

    Parameters
    ----------
    cert : SetCertificate

    Returns
    -------
    pandas.DataFrame
        ``k``, the state (one column per name), ``feasible``, ``beta`` (the sample's largest
        entry; NaN: not usable, ``inf``: infeasible), ``beta_row`` (the condition attaining
        it), ``V_N``, ``bound_estimate`` (``V_N / alpha``, an estimate) and ``beta_first_k``
        (beta over the first ``k + 1`` samples).
    """
    pd = require_pandas("SetCertificate.to_pandas")
    S = np.asarray(cert.samples, dtype=float)
    names = _names(cert.names, "x", S.shape[1])
    return _frame(
        [
            ("k", np.arange(cert.K)),
            *[(s, S[:, i]) for i, s in enumerate(names)],
            ("feasible", np.asarray(cert.feasible, dtype=bool)),
            ("beta", np.asarray(cert.state_beta, dtype=float)),
            ("beta_row", pd.array(list(cert.state_beta_row), dtype="Int64")),
            ("V_N", np.asarray(cert.state_VN, dtype=float)),
            ("bound_estimate", np.asarray(cert.bounds, dtype=float)),
            ("beta_first_k", np.asarray(cert.beta_vs_K, dtype=float)),
        ],
        "SetCertificate.to_pandas",
    )
