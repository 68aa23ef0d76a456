"""The paper's claims, checked on one parameter set of the reproduction.

Each claim is a statement over the full grid of :func:`chmpc.reports.reproduce.grid` (for
every N, for M = 8 .. 19, ...).  It is checked as a list of *checks*, one per point or pair of
neighbouring points of that grid, each of which passes, fails or cannot be evaluated (the run
is not in this grid, or it gave no value).  The verdict of a claim is

* ``"fails"`` if some check fails (a counterexample);
* ``"holds"`` if every check of the full grid passes;
* ``"not checked"`` otherwise: the claim is vacuous here (e.g. "alpha J <= V_N(x0) whenever
  alpha > 0" where alpha <= 0 for every M), or some checks could not be evaluated (a quick
  run leaves points out; a run failed).

A check fails only on evidence that the full grid contains as well (a pair of neighbours of
the full grid, or a spread that can only grow with more points), so a run on a subset of the
grid (``--quick``) never contradicts the full run: it decides a claim the same way, or leaves
it "not checked".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["HOLDS", "FAILS", "NOT_CHECKED", "VERDICTS", "check_claims", "count_verdicts"]

HOLDS, FAILS, NOT_CHECKED = "holds", "fails", "not checked"
VERDICTS = (HOLDS, FAILS, NOT_CHECKED)

_RTOL = 1e-6
_ABSENT = object()  # the run is not in this grid


def _listing(items: Sequence[str], most: int = 4) -> str:
    shown = ", ".join(items[:most])
    return shown + (f" and {len(items) - most} more" if len(items) > most else "")


@dataclass
class _Checks:
    """The checks of one claim: passes, failures (with evidence) and open points by reason."""

    passed: list[str]
    failed: list[str]
    open: dict[str, list[str]]

    @classmethod
    def new(cls) -> _Checks:
        return cls([], [], {})

    def add(self, ok: bool | None, what: str, reason: str = "") -> None:
        """Record a check: passed (True), failed (False) or open (None, with its reason)."""
        if ok is None:
            self.open.setdefault(reason or "no value", []).append(what)
        else:
            (self.passed if ok else self.failed).append(what)

    def extend(self, other: _Checks) -> None:
        """Add the checks of ``other``."""
        self.passed += other.passed
        self.failed += other.failed
        for k, v in other.open.items():
            self.open.setdefault(k, []).extend(v)

    def verdict(self, claim: str, vacuous: str, passed_note: str = "") -> dict[str, Any]:
        """The claim's record: ``claim``, ``verdict``, ``holds`` (True/False/None), ``detail``."""
        if self.failed:
            verdict = FAILS
            detail = "; ".join(self.failed[:6]) + (
                f"; and {len(self.failed) - 6} more" if len(self.failed) > 6 else ""
            )
        elif not (self.passed or self.open):
            verdict, detail = NOT_CHECKED, vacuous
        elif self.open:
            verdict = NOT_CHECKED
            detail = "undecided: " + "; ".join(
                f"{reason} for {_listing(items)}" for reason, items in self.open.items()
            )
            if self.passed:
                detail += f"; holds where checked ({_listing(self.passed)})"
        else:
            verdict, detail = HOLDS, passed_note or "; ".join(self.passed)
        holds = {HOLDS: True, FAILS: False, NOT_CHECKED: None}[verdict]
        return {"claim": claim, "verdict": verdict, "holds": holds, "detail": detail}


_NOT_RUN = "not run on this grid"
_NO_VALUE = "the run gave no value"


def _table_values(t1: dict) -> dict[tuple[int, int], Any]:
    """``(N, M) -> J`` of the runs in this table (``None``: the run gave no J)."""
    return {(r["N"], r["M"]): r["J"] for r in t1["rows"] if r["status"] != "N.A."}


def _pair(values: dict, a, b) -> tuple[Any, Any] | str:
    """Both values, or why not (:data:`_NOT_RUN`, :data:`_NO_VALUE`)."""
    va, vb = values.get(a, _ABSENT), values.get(b, _ABSENT)
    if va is _ABSENT or vb is _ABSENT:
        return _NOT_RUN
    if va is None or vb is None:
        return _NO_VALUE
    return va, vb


def _monotone(values: dict, keys: Sequence, label) -> _Checks:
    """Checks that ``values`` does not increase along ``keys`` (neighbours of the full grid)."""
    ch = _Checks.new()
    for a, b in zip(keys, keys[1:], strict=False):
        pair = _pair(values, a, b)
        what = label(a, b)
        if isinstance(pair, str):
            ch.add(None, what, pair)
        else:
            ja, jb = pair
            ok = jb <= ja * (1 + _RTOL)
            ch.add(ok, what if ok else f"{what}: {ja:.4f} < {jb:.4f}")
    return ch


def _non_increasing(J: dict, Ns: list, Ms: list, along: str) -> dict[str, Any]:
    """The claim that J does not increase in ``along`` ("M" or "N") for every other horizon."""
    ch = _Checks.new()
    for fixed in Ns if along == "M" else Ms:
        if along == "M":
            keys = [(fixed, m) for m in Ms if m < fixed]
            label = lambda a, b: f"N={a[0]}: M={a[1]} to {b[1]}"  # noqa: E731
        else:
            keys = [(n, fixed) for n in Ns if fixed < n]
            label = lambda a, b: f"M={a[1]}: N={a[0]} to {b[0]}"  # noqa: E731
        ch.extend(_monotone(J, keys, label))
    claim = (
        "for every N, J is non-increasing in M"
        if along == "M"
        else "for fixed M, J is non-increasing in N"
    )
    return ch.verdict(claim, "no table", "no increase found")


def check_claims(t1: dict, f2: dict, full: dict[str, Any]) -> list[dict[str, Any]]:
    """Check each claim of the paper on one parameter set.

    Parameters
    ----------
    t1 : dict
        Table 1 of the set (``N``, ``M``, ``rows`` with ``N``, ``M``, ``status``, ``J``).
    f2 : dict
        Fig. 2 of the set (``N``, ``rows`` with ``M``, ``J``, ``alpha``, ``bound``,
        ``alpha_J_le_VN``, ``alpha_J_le_VN_trajectory``).
    full : dict
        The full grid (:func:`chmpc.reports.reproduce.grid` with ``quick=False``): the
        domain each claim speaks about, whatever subset ``t1`` and ``f2`` cover.

    Returns
    -------
    list of dict
        One per claim: ``claim``, ``verdict`` (``"holds"``, ``"fails"``, ``"not checked"``),
        ``holds`` (True, False or None for not checked) and ``detail`` (the evidence).
    """
    J = _table_values(t1)
    Ns = list(full["table_N"])
    Ms = [m for m in full["table_M"] if m >= 1]
    rows = {r["M"]: r for r in f2["rows"]}  # Fig. 2 (alpha, the bound, Theorem 1)
    fig_M = list(full["fig2_M"])
    return [
        _non_increasing(J, Ns, Ms, "M"),  # 1. for every N, J is non-increasing in M
        _claim_m1_costlier(J, Ns, Ms),
        _non_increasing(J, Ns, Ms, "N"),  # 3. for fixed M, J is non-increasing in N
        _claim_flat_in_N(J, Ns, Ms),
        _claim_alpha_threshold(rows, fig_M, f2),
        _claim_bound_monotone(rows, fig_M),
        _claim_bound_tight(rows, fig_M),
        _claim_theorem1(rows, fig_M, f2),
    ]


def _claim_m1_costlier(J: dict, Ns: list, Ms: list) -> dict[str, Any]:
    """Claim 2: M = 1 is 10-13% costlier than M >= 3 (half a percent of slack on each side)."""
    ch = _Checks.new()
    for N in Ns:
        for m in (m for m in Ms if 3 <= m < N):
            pair = _pair(J, (N, 1), (N, m))
            what = f"N={N}, M={m}"
            if isinstance(pair, str):
                ch.add(None, what, pair)
                continue
            gap = 100.0 * (pair[0] / pair[1] - 1.0)
            ch.add(9.5 <= gap <= 13.5, f"{what}: {gap:.1f}%")
    return ch.verdict("M = 1 is 10-13% costlier than M >= 3", "no M >= 3 in the table")


def _claim_flat_in_N(J: dict, Ns: list, Ms: list) -> dict[str, Any]:
    """Claim 4: J almost flat in N for M >= 3 (spread below 5%).

    A spread >= 5% among the values present is a counterexample for the full grid too: the
    spread only grows with more points.
    """
    ch = _Checks.new()
    for M in (m for m in Ms if m >= 3):
        keys = [(N, M) for N in Ns if M < N]
        if len(keys) < 2:
            continue
        vals = [J[k] for k in keys if J.get(k) is not None]
        spread = 100.0 * (max(vals) / min(vals) - 1.0) if len(vals) >= 2 else None
        if spread is not None and spread >= 5.0:
            ch.add(False, f"M={M}: spread {spread:.1f}%")
        elif len(vals) == len(keys):
            ch.add(True, f"M={M}: spread {spread:.1f}%")
        else:
            ch.add(None, f"M={M}", _NOT_RUN if any(k not in J for k in keys) else _NO_VALUE)
    return ch.verdict("J is almost flat in N for M >= 3 (spread below 5%)", "no M >= 3 with two N")


def _claim_alpha_threshold(rows: dict, fig_M: list, f2: dict) -> dict[str, Any]:
    """Claim 5: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8 (Fig. 2)."""
    ch = _Checks.new()
    for M in fig_M:
        a = rows[M]["alpha"] if M in rows else None
        if a is None:
            ch.add(None, f"M={M}", _NOT_RUN if M not in rows else _NO_VALUE)
        else:
            ok = a <= 0 if M <= 7 else a > 0
            ch.add(ok, f"M={M}" if ok else f"M={M}: alpha = {a:.4g}")
    rec = ch.verdict(
        f"N = {f2['N']}: alpha <= 0 for M = 1 .. 7 and alpha > 0 for M >= 8",
        "no M in the figure",
        "alpha <= 0 for M = 1 .. 7 and alpha > 0 for M = 8 .. 19",
    )
    pos = [M for M in fig_M if M in rows and (rows[M]["alpha"] or 0) > 0]
    rec["detail"] += (
        f" (alpha > 0 for M in {pos}" if pos else " (alpha <= 0 for every M run"
    ) + "; beta over the inequalities the proof uses along the loop)"
    return rec


def _claim_bound_monotone(rows: dict, fig_M: list) -> dict[str, Any]:
    """Claim 6: the bound improves monotonically in M = 8 .. 19 (a lost bound is infinite)."""
    big = [M for M in fig_M if M >= 8]
    bound = {
        M: (float("inf") if rows[M]["bound"] is None else rows[M]["bound"])
        for M in big
        if M in rows
    }
    finite = {M: b for M, b in bound.items() if b != float("inf")}
    ch = _monotone(bound, big, lambda a, b: f"M={a} to {b}") if finite else _Checks.new()
    no_bound = "no bound (alpha <= 0) for any M = 8 .. 19 run here"
    rec = ch.verdict(
        "the bound improves monotonically in M (M = 8 .. 19)", no_bound, "no increase found"
    )
    if finite:
        rec["detail"] += "; bound/J: " + ", ".join(
            f"M={M}: {b / rows[M]['J']:.4f}" for M, b in finite.items()
        )
    return rec


def _claim_bound_tight(rows: dict, fig_M: list) -> dict[str, Any]:
    """Claim 7: the bound is within 10% of J at the largest M."""
    last = max(fig_M)
    ch = _Checks.new()
    if last not in rows:
        ch.add(None, f"M={last}", _NOT_RUN)
    elif rows[last]["bound"] is not None:
        ratio = rows[last]["bound"] / rows[last]["J"]
        ch.add(ratio <= 1.10, f"M={last}: bound/J = {ratio:.4f}")
    return ch.verdict(
        "the bound is reasonably tight (within 10% of J at the largest M)",
        f"no bound at M = {last} (alpha <= 0)",
    )


def _claim_theorem1(rows: dict, fig_M: list, f2: dict) -> dict[str, Any]:
    """Claim 8: alpha J <= V_N(x0) whenever alpha > 0.

    The detail also says whether the trajectory-only estimate would violate it.
    """
    ch = _Checks.new()
    for M in fig_M:
        if M not in rows:
            ch.add(None, f"M={M}", _NOT_RUN)
            continue
        r = rows[M]
        if r["alpha"] is None or r["alpha"] <= 0 or r["alpha_J_le_VN"] is None:
            continue  # the theorem claims nothing here
        ok = bool(r["alpha_J_le_VN"])
        ch.add(ok, f"M={M}" if ok else f"M={M}: alpha J > V_N(x0)")
    est = [r["M"] for r in f2["rows"] if r.get("alpha_J_le_VN_trajectory") is False]
    rec = ch.verdict(
        "Theorem 1 holds numerically: alpha J <= V_N(x0) whenever alpha > 0",
        "vacuous: alpha <= 0 for every M, so the theorem claims nothing",
    )
    if ch.passed and not ch.failed and not ch.open:
        rec["detail"] = (
            "certificate checked for M in [" + ", ".join(p.split("=")[1] for p in ch.passed) + "]"
        )
    if ch.passed or ch.failed:
        rec["detail"] += (
            f"; the trajectory-only estimate violates it for M in {est}"
            if est
            else "; the trajectory-only estimate satisfies it too"
        )
    return rec


def count_verdicts(checks: Sequence[dict[str, Any]]) -> dict[str, int]:
    """``{"holds": n, "fails": n, "not checked": n}`` of a list from :func:`check_claims`."""
    counts = dict.fromkeys(VERDICTS, 0)
    for c in checks:
        counts[c["verdict"]] += 1
    return counts
