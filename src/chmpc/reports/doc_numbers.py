"""The numbers that ``docs/reproduction.md`` quotes from a full ``chmpc reproduce``, as text.

The documentation's "Parameters" section describes what each built-in parameter set shows.
Its numbers come from one run: :func:`reproduction_numbers` renders that section's block from
the run's Table 1 and Fig. 2 data, ``python bench/reproduction_doc.py RESULTS`` writes it into
the page, and a test renders it again from a fresh computation and compares, so the page
cannot go stale.
"""

from __future__ import annotations

from typing import Any

__all__ = ["BEGIN", "END", "reproduction_numbers", "replace_block"]

BEGIN = "<!-- numbers: written by `python bench/reproduction_doc.py RESULTS` from a full run -->"
END = "<!-- end of the numbers written by the run -->"


def _table(t1: dict) -> dict[tuple[int, int], dict]:
    return {(r["N"], r["M"]): r for r in t1["rows"]}


def _span(values: list[float], fmt: str = ".2f") -> str:
    lo, hi = min(values), max(values)
    return f"{lo:{fmt}}" if f"{lo:{fmt}}" == f"{hi:{fmt}}" else f"{lo:{fmt}} to {hi:{fmt}}"


def _constrained(t: dict, N: int) -> list[dict]:
    return [r for (n, m), r in t.items() if n == N and m >= 1 and r["J"] is not None]


def _sharp(rows: list[dict]) -> str:
    """One line on the per-inequality form over the rows of Fig. 2."""
    ok = [r for r in rows if r.get("bound_sharp") is not None and r.get("J")]
    if not ok:
        return "  With one bound per inequality (Lemma 3 of the theory page) no M is certified.\n"
    alphas = [r["alpha_sharp"] for r in ok]
    ratio = [r["bound_sharp"] / r["J"] for r in ok]
    Ms = [r["M"] for r in ok]
    which = "every M" if len(ok) == len(rows) else f"M in {Ms}"
    return (
        f"  With one bound per inequality (Lemma 3 of the theory page) {which} is certified:"
        f" alpha\n  {_span(alphas, '.6f')}, bound {_span(ratio, '.6f')} J.\n"
    )


def _paper(t1: dict, f2: dict) -> str:
    t, rows = _table(t1), f2["rows"]
    pct = {N: 100 * (t[N, 1]["J"] / t[N, 3]["J"] - 1) for N in (6, 13, 20)}
    beta = [r["beta"] for r in rows if r["beta"] is not None]
    btraj = [r["beta_trajectory"] for r in rows if r["beta_trajectory"] is not None]
    above = all(r["alpha"] is not None and r["alpha"] <= 0 for r in rows)
    steps6 = [r["steps"] for r in _constrained(t, 6)]
    return (
        "* **Myopia** (`paper`: dt = 0.2, Q = I, R = 10 I). The CBFs are active on a slow,\n"
        "  input-penalised approach. J is non-increasing in M and in N; at N = 6, J(M=1) is\n"
        f"  {pct[6]:.1f}% above J(M=3) (the paper: 10-13%); at N = 13 and 20 {pct[13]:.1f}% and"
        f" {pct[20]:.1f}%.\n"
        f"  Beta over the proof's sample set is {_span(beta)} for M = 1 .. {rows[-1]['M']}"
        f" (along the trajectory\n  alone {_span(btraj)}), "
        + (
            "above beta*(M) for every M, so alpha <= 0 and Theorem 1 in the paper's form gives\n"
            "  no bound, although every closed loop is safe and converges (alpha > 0 is"
            " sufficient only).\n"
            if above
            else "below beta*(M) for some M.\n"
        )
        + _sharp(rows)
        + f"  At N = 6 the closed loop creeps along h1 = 0 and needs {_span(steps6, 'd')} steps"
        " to converge.\n"
    )


def _certificate(t1: dict, f2: dict) -> str:
    t, rows = _table(t1), f2["rows"]
    steps = [r["steps"] for r in _constrained(t, 20)]
    beta = [r["beta"] for r in rows if r["beta"] is not None]
    pos = [r for r in rows if r["alpha"] is not None and r["alpha"] > 0 and r["bound"]]
    ratio = {r["M"]: r["bound"] / r["J"] for r in pos}
    first = pos[0]["M"] if pos else None
    tail = [ratio[m] for m in sorted(ratio) if m >= 8]
    mono = all(b <= a + 1e-12 for a, b in zip(tail, tail[1:], strict=False))
    spread = max(
        abs(r["J"] - t[N, 0]["J"]) / t[N, 0]["J"] for N in (6, 13, 20) for r in _constrained(t, N)
    )
    last = rows[-1]["M"]
    out = (
        "* **Certificate** (`paper-certificate`: dt = 0.3, Q = diag(10, 10, 1, 1), R = I). The\n"
        f"  loop settles in {_span(steps, 'd')} steps; beta over the proof's sample set is"
        f" {_span(beta, '.4f')} for every M,\n"
    )
    if first is not None:
        out += (
            f"  so at N = 20 alpha > 0 from M = {first} on (the paper reports M >= 8), and the"
            f" bound falls from\n  {ratio[first]:.1f} J at M = {first} to {ratio.get(8, float('nan')):.2f} J"
            f" at M = 8 and {ratio[last]:.4f} J at M = {last}"
            + (" (monotone from M = 8 on).\n" if mono else " (not monotone from M = 8 on).\n")
        )
    same = (
        "equals the M = 0 column"
        if spread < 1e-9
        else f"is within {100 * spread:.2g}% of the M = 0 column"
    )
    return (
        out
        + _sharp(rows)
        + (
            f"  But the state constraints are never active (J {same}),\n"
            "  so J does not depend on M.\n"
        )
    )


def _terminal(t1: dict, f2: dict) -> str:
    t, rows = _table(t1), f2["rows"]
    j1 = ", ".join(f"{t[N, 1]['J']:.1f}" for N in (6, 13, 20))
    j3 = ", ".join(f"{t[N, 3]['J']:.1f}" for N in (6, 13, 20))
    pct = [100 * (t[N, 1]["J"] / t[N, 3]["J"] - 1) for N in (6, 13, 20)]
    beta = [r["beta"] for r in rows if r["beta"] is not None]
    none = all(r["alpha"] is None or r["alpha"] <= 0 for r in rows)
    return (
        "* **Terminal weight** (`paper-terminal`: dt = 0.2, Q = 3.0707 I, R = 9.2121 I and a"
        " terminal\n  weight P = 10 Q). **The paper states that it uses no terminal cost**, so"
        " this set is a\n  hypothesis about the paper's experiments, not a reading of its text."
        " With it Table 1 has\n  the structure the paper reports and neither set above shows: J"
        f" nearly flat in N for\n  M >= 3 ({j3} for N = 6, 13, 20) and M = 1 {_span(pct, '.1f')}%"
        f" costlier ({j1}).\n  Its certificate (computed as for the other sets, with"
        f" V_0(x) = x'Px) has beta {_span(beta)},\n  "
        + (
            "so alpha <= 0 for every M at N = 20: no bound in the paper's form.\n"
            if none
            else "and alpha > 0 for some M.\n"
        )
        + _sharp(rows)
    )


def _unconstrained(t1: dict) -> str:
    t = _table(t1)
    r0 = t[6, 0]
    cons = [r["J"] for r in _constrained(t, 6)]
    return (
        f"\nThe unconstrained reference column (M = 0) of `paper` costs {r0['J']:.0f} at N = 6"
        f" against {_span(cons, '.0f')}\nwith the constraints. The report says why, from the"
        " data: with a 1.2 s horizon,\nR = 10 and no terminal cost the unconstrained plan brakes"
        f" only weakly (its largest |u| is\n{r0['max_abs_input']:.2f}, far from the input bound"
        " 2, so this is not input saturation), and the initial velocity\ncarries the state out"
        f" through the unsafe set (smallest barrier value {r0['min_barrier']:.2f}) before it"
        " turns\nback; the CBF conditions stop the constrained loops at the barrier, nearer the"
        " origin.\n"
    )


def reproduction_numbers(table1: dict[str, Any], fig2: dict[str, Any]) -> str:
    """The block of ``docs/reproduction.md`` that quotes a full run (markers included).

    Parameters
    ----------
    table1, fig2 : dict
        ``ReproductionResult.table1`` and ``.fig2`` of a full (not ``--quick``) run, keyed by
        parameter set, or the same documents read back from its ``table1_*.json`` and
        ``fig2_*.json`` files.

    Returns
    -------
    str
    """
    body = (
        _paper(table1["paper"], fig2["paper"])
        + _certificate(table1["paper-certificate"], fig2["paper-certificate"])
        + _terminal(table1["paper-terminal"], fig2["paper-terminal"])
        + _unconstrained(table1["paper"])
    )
    return f"{BEGIN}\n{body}{END}"


def replace_block(text: str, block: str, begin: str = BEGIN, end: str = END) -> str:
    """``text`` with its block from ``begin`` to ``end`` (markers included) replaced by ``block``.

    ``block`` carries the markers itself.  The default markers are the reproduction page's;
    the benchmarks that write other pages pass their own.
    """
    head, sep, rest = text.partition(begin)
    if not sep or end not in rest:
        raise ValueError(f"the page has no block between the markers {begin!r} and {end!r}")
    return head + block + rest.split(end, 1)[1]
