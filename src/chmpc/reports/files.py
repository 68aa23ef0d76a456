"""Writing results to files: JSON, CSV and figures."""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from chmpc.reports.output import open_output, save_clean, write_text
from chmpc.simulation.result import ClosedLoopResult

__all__ = [
    "open_output",
    "safe_stem",
    "unique_names",
    "write_closed_loop",
    "write_csv",
    "write_text",
]


_UNSAFE = re.compile(r"[^\w.-]+")


def safe_stem(name: str, default: str = "scenario", most: int = 80) -> str:
    """A file-name stem made from user data (a scenario's name): never a path.

    Every run of characters other than letters, digits, ``_``, ``.`` and ``-`` becomes one
    ``_`` (so path separators and ``..`` cannot leave the output folder), leading and trailing
    dots and underscores are removed, and the stem is at most ``most`` characters long.

    Parameters
    ----------
    name : str
    default : str
        The stem where nothing is left (an empty name, or ``"../.."``).
    most : int

    Returns
    -------
    str
    """
    stem = _UNSAFE.sub("_", str(name)).strip("._")[:most].strip("._")
    return stem or default


def unique_names(names: Sequence[str]) -> list[str]:
    """``names`` with ``_2``, ``_3`` .. appended to repeats (so that no file overwrites another)."""
    seen: set[str] = set()
    out = []
    for n in names:
        cand, k = n, 1
        while cand in seen:
            k += 1
            cand = f"{n}_{k}"
        seen.add(cand)
        out.append(cand)
    return out


def write_csv(path: Path, header: list[str], rows) -> Path:
    """Write ``rows`` under ``header`` to ``path`` (parents created); return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open_output(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _feature_columns(res: ClosedLoopResult) -> list[tuple[str, Any]]:
    """CSV columns of the outputs, the reference, the tracking error and the soft slacks."""
    cols: list[tuple[str, Any]] = []
    if res.outputs is not None:
        cols += [(f"y_{name}", res.outputs[:, i]) for i, name in enumerate(res.output_names)]
    if res.reference is not None:
        what = res.output_names if res.outputs is not None else res.state_names
        names = list(what) if len(what) == res.reference.shape[1] else []
        names = names or [f"r{i + 1}" for i in range(res.reference.shape[1])]
        cols += [(f"ref_{nm}", res.reference[:, i]) for i, nm in enumerate(names)]
        cols += [(f"err_{nm}", res.tracking_error[:, i]) for i, nm in enumerate(names)]
    for name, g in res.soft.items():
        cols.append((f"slack_{name}", ["" if v != v else v for v in g["slack"]]))
    return cols


def write_closed_loop(
    res: ClosedLoopResult, scenario, out: Path, doc: dict[str, Any] | None = None
) -> list[Path]:
    """Write ``result.json``, ``trajectory.csv`` and ``trajectory.png`` for one closed loop.

    Parameters
    ----------
    res : ClosedLoopResult
    scenario : Scenario
        For state/input names and the safe set of the figure.
    out : Path
        Output folder (created).
    doc : dict, optional
        The JSON document to write (default ``res.to_dict()``).

    Returns
    -------
    list of Path
        The files written.
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = out / "result.json"
    write_text(p, json.dumps(doc or res.to_dict(), indent=2, allow_nan=False) + "\n")
    paths.append(p)
    header = ["k", *scenario.state_names, *scenario.input_names, "stage_cost", *res.barrier_names]
    extra = _feature_columns(res)
    header += [name for name, _ in extra]
    rows = []
    for k in range(res.T + 1):
        u = list(res.inputs[k]) if k < res.T else [""] * res.inputs.shape[1]
        lk = res.stage_costs[k] if k < res.T else ""
        more = [col[k] if k < res.T else "" for _, col in extra]
        rows.append([k, *res.states[k], *u, lk, *res.barrier_values[k], *more])
    _uncertain_columns(res, scenario.state_names, header, rows)
    paths.append(write_csv(out / "trajectory.csv", header, rows))
    from chmpc.reports.figures import plot_closed_loop

    fig = plot_closed_loop(res, scenario)
    p = out / "trajectory.png"
    with open_output(p, binary=True) as fh:
        save_clean(fig, fh, dpi=120, format="png")
    paths.append(p)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return paths


def _uncertain_columns(res: ClosedLoopResult, names, header: list, rows: list) -> None:
    """Append the measured states ``y_<state>`` and the disturbance ``w_<state>`` columns.

    Only for a loop that has them (with another plant, disturbances or measurement noise the
    state columns are the true states); ``w`` is empty in the last row (``x(T)`` has none).
    """
    for prefix, arr, last in (("y_", res.measured_states, True), ("w_", res.disturbances, False)):
        if arr is None:
            continue
        header.extend(f"{prefix}{n}" for n in names)
        for k, row in enumerate(rows):
            row.extend(arr[k] if (last or k < res.T) else [""] * len(names))
