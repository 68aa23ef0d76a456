"""The text of a feasibility map (:class:`~chmpc.studies.maps.FeasibilityMap`): what ``chmpc map`` prints."""

from __future__ import annotations

from typing import Any

__all__ = ["map_table"]


def map_table(fmap: Any, note: str = "") -> str:
    """A map as text: the grid, then per ``(N, M)`` the feasible and converged starts and J's range.

    Parameters
    ----------
    fmap : FeasibilityMap
        From :func:`chmpc.studies.maps.feasibility_map`.
    note : str
        Lines put under the first one (the CLI's note on the scenario's uncertainty).

    Returns
    -------
    str
        The text ``chmpc map`` prints.
    """
    lines = [
        f"scenario {fmap.scenario}: {fmap.xs.size} x {fmap.ys.size} starts over"
        f" {fmap.names[0]} in [{fmap.xs[0]:g}, {fmap.xs[-1]:g}], {fmap.names[1]} in"
        f" [{fmap.ys[0]:g}, {fmap.ys[-1]:g}]\n",
        note,
        f"  {'N':>4s} {'M':>4s} {'feasible':>9s} {'converged':>10s} {'infeas. at start':>17s}"
        f" {'J min':>10s} {'J max':>10s}\n",
    ]
    for s in fmap.to_dict()["settings"]:
        jmin = "-" if s["J_min"] is None else f"{s['J_min']:.5g}"
        jmax = "-" if s["J_max"] is None else f"{s['J_max']:.5g}"
        lines.append(
            f"  {s['N']:4d} {s['M']:4d} {s['feasible']:5d}/{s['points']:<3d} {s['converged']:10d}"
            f" {s['infeasible_at_start']:17d} {jmin:>10s} {jmax:>10s}\n"
        )
    if fmap.report is not None and fmap.report.skipped_pairs:
        pairs = ", ".join(f"({n}, {m})" for n, m in fmap.report.skipped_pairs)
        lines.append(f"  skipped (N, M) with M > N: {pairs}\n")
    return "".join(lines)
