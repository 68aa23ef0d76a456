"""The text of a certificate (:class:`~chmpc.certificates.analysis.Certificate`): what ``chmpc analyze`` prints.

It leads with what the certificates certify in a user's words; the table keeps the proof's
vocabulary.
"""

from __future__ import annotations

from typing import Any

from chmpc._validation import fmt

__all__ = ["certificate_table"]


def _status(applies: bool, is_certificate: bool, check: bool | None, nonlinear: bool) -> str:
    """The status column: what the row establishes, in words."""
    if not applies:
        return "not claimed"
    if not is_certificate:  # an estimate: say whether its own conclusion held on this loop
        return "estimate, fails" if check is False else "estimate"
    return "certified*" if nonlinear else "certified"


def _headline(cert, nonlinear: bool) -> list[str]:
    """What a user asks first: how large J may be, and how far above the optimum."""
    J = cert.J
    star = " (* if IPOPT's local optima are global)" if nonlinear else ""
    out = []
    best = []
    sharp = cert.per_inequality
    if sharp is not None and sharp.applies and sharp.is_certificate and sharp.bound is not None:
        best.append(
            (
                sharp.bound,
                f"Theorem 1 with one bound per inequality (alpha = {fmt(sharp.alpha, '.6g')}, M' = {sharp.M_eff})",
            )
        )
    if cert.theorem_applies and cert.is_certificate and cert.bound is not None:
        best.append(
            (
                cert.bound,
                f"Theorem 1 in the paper's form (alpha = {fmt(cert.alpha, '.4g')}, M' = {cert.M_eff})",
            )
        )
    post = cert.a_posteriori
    if post is not None and post.applies and post.bound is not None:
        best.append((post.bound, f"the a-posteriori alpha = {fmt(post.alpha, '.6g')}"))
    if best and J is not None:
        b, why = min(best, key=lambda t: t[0])
        out.append(
            f"  certified: the closed-loop cost is at most {fmt(b, '.6g')} (J = {fmt(J)}), by {why}{star}"
        )
    elif J is not None:
        out.append("  certified: no bound on the closed-loop cost (see the reasons below)")
    brk = cert.bracket
    if brk is not None and brk.applies:
        pct = 100.0 * (brk.ratio - 1.0)
        out.append(
            f"  certified: J is at most {pct:.3g}% above the infinite-horizon optimum V_inf(x0),"
            f" because V_N^full(x0) = {fmt(brk.V_full, '.6g')} <= V_inf(x0){star}"
        )
    return out


def certificate_table(cert: Any, nonlinear: bool = False) -> str:
    """The certificates of one closed loop side by side, as text (what ``analyze`` prints).

    Leads with what they certify in a user's words; the table keeps the proof's vocabulary.

    Parameters
    ----------
    cert : Certificate
        From :func:`~chmpc.certificates.analysis.analyze` or
        :func:`~chmpc.certificates.analysis.analyze_states`.
    nonlinear : bool
        The loop is the NLP path's, whose certificates assume that the local optima IPOPT
        found are global (marked ``*``).

    Returns
    -------
    str
        The table, one line per certificate, with the notes under it.
    """
    rows = [
        r
        for r in (
            _sharp_row(cert, nonlinear),
            _theorem_row(cert, nonlinear),
            _post_row(cert.a_posteriori, nonlinear),
            _bracket_row(cert.bracket, nonlinear),
        )
        if r is not None
    ]
    w = max(len(r[0]) for r in rows)
    lines = _headline(cert, nonlinear)
    lines.append(f"  {'':{w}s}  {'alpha':>9s}  {'bound on J':>11s}  {'status':15s}  detail")
    lines += [f"  {a:{w}s}  {b:>9s}  {c:>11s}  {d:15s}  {e}" for a, b, c, d, e in rows]
    return "\n".join(lines + _notes(cert, nonlinear)) + "\n"


def _kind(cert: Any) -> str:
    return "certificate" if cert.is_certificate else "estimate"


def _sharp_row(cert: Any, nonlinear: bool) -> tuple | None:
    """The row of Theorem 1 with one bound per inequality (``None`` without it)."""
    sharp = cert.per_inequality
    if sharp is None:
        return None
    form = "per step" if sharp.form == "per step" else "per row of the matrix"
    where = f"; smallest alpha_k at step {sharp.argmin}" if sharp.argmin is not None else ""
    return (
        f"Theorem 1, one bound per inequality ({cert.samples} set, {_kind(cert)})",
        fmt(sharp.alpha, ".6g"),
        fmt(sharp.bound, ".6g"),
        _status(sharp.applies, sharp.is_certificate, sharp.alpha_J_le_VN, nonlinear),
        f"({sharp.reason})"
        if not sharp.applies
        else f"constants {form}; M' = {sharp.M_eff}{where}",
    )


def _theorem_row(cert: Any, nonlinear: bool) -> tuple:
    """The row of Theorem 1 with the paper's one beta."""
    Mp = "-" if cert.M_eff is None else f"M' = {cert.M_eff}, Ñ' = {cert.N_tilde}"
    detail = (
        f"({cert.bound_reason})"
        if not cert.theorem_applies
        else f"beta = {fmt(cert.beta, '.6g')} at {_where(cert.beta_at)}; {Mp}"
    )
    if cert.theorem_applies and cert.alpha_J_le_VN is False:
        detail += "; alpha J > V_N(x0) on this loop: the estimate is wrong here"
    return (
        f"Theorem 1, the paper's one beta ({cert.samples} set, {_kind(cert)})",
        fmt(cert.alpha, ".4g"),
        fmt(cert.bound, ".6g"),
        _status(cert.theorem_applies, cert.is_certificate, cert.alpha_J_le_VN, nonlinear),
        detail,
    )


def _post_row(post: Any, nonlinear: bool) -> tuple | None:
    """The a-posteriori row (``None`` without it)."""
    if post is None:
        return None
    return (
        "a posteriori alpha (certificate)",
        fmt(post.alpha, ".6g"),
        fmt(post.bound, ".6g"),
        _status(post.applies, True, post.alpha_J_le_VN, nonlinear),
        f"({post.reason})" if not post.applies else f"smallest decrease ratio at step {post.argmin}",
    )


def _bracket_row(brk: Any, nonlinear: bool) -> tuple | None:
    """The row of the bracket on the infinite-horizon optimum (``None`` without it)."""
    if brk is None:
        return None
    if brk.applies:
        detail = (
            f"J / V_N^full(x0) = {fmt(brk.ratio, '.8g')} with V_N^full(x0) ="
            f" {fmt(brk.V_full, '.6g')} <= V_inf(x0)"
        )
        if brk.clipped is not None:
            detail += f" (computed {brk.clipped:.10g} < 1 from the tail of J: shown as 1)"
    else:
        detail = f"({brk.reason})"
    return (
        "bracket on the infinite-horizon optimum (certificate)",
        "-",
        "-",
        _status(brk.applies, True, None, nonlinear),
        detail,
    )


def _notes(cert: Any, nonlinear: bool) -> list[str]:
    """The lines under the table: the NLP caveat, the admissible M', excluded entries, beta."""
    lines = []
    if nonlinear:
        lines.append(
            "  * NLP path: these certificates assume that the local optima IPOPT found are"
            " global (a nonconvex problem may have others); docs/nonlinear.md"
        )
    adm = cert.admissible
    if adm is not None:
        lines.append(f"  admissible M' for Theorem 1: {_span(adm.values)} ({adm.reason})")
    n_cf = sum(e["how"] == "closed form" for e in cert.excluded)
    if cert.excluded:
        lines.append(
            f"  {len(cert.excluded)} entr{'y' if len(cert.excluded) == 1 else 'ies'} at"
            f" {cert.excluded_samples} state(s) not taken from the solver (denominator below"
            f" tolerance): {n_cf} in closed form near the origin, {cert.uncovered} uncovered"
        )
    if cert.beta_trajectory is not None and cert.samples != "trajectory":
        lines.append(
            "  beta over the closed-loop states only (the paper's estimate):"
            f" {fmt(cert.beta_trajectory, '.6g')}"
        )
    return lines


def _where(at: dict | None) -> str:
    if not at:
        return "-"
    return f"({at['condition']}, n = {at['n']}) at {at['state']}"


def _span(values: tuple[int, ...]) -> str:
    if not values:
        return "none"
    return f"{values[0]}..{values[-1]}" if len(values) > 1 else str(values[0])
