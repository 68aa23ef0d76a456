"""The figure of ``chmpc analyze --plot``: the decrease of ``V_N`` along a loop against ``alpha l``.

Left: per closed-loop step ``k``, the decrease ``V_N(x(k)) - V_N(x(k+1))`` and ``alpha
l(x(k), u(k))`` for each ``alpha > 0`` a certificate gives (the relaxed dynamic-programming
inequality ``V_N(x(k)) - V_N(x(k+1)) >= alpha l(x(k), u(k))`` that each of them rests on).
Steps where ``V_N`` did not decrease cannot be drawn on a log scale: they are marked at the
bottom of the panel, in the legend.  Right: ``J``, ``V_N(x(0))``, the lower bound
``V_N^full(x(0)) <= V_inf(x(0))`` and every bound on ``J`` that applies; those that do not are
named with "not claimed".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chmpc.errors import ConfigurationError

__all__ = [
    "FIGURE_SUFFIXES",
    "check_figure_path",
    "decrease_series",
    "plot_certificate",
    "write_certificate_figure",
]

FIGURE_SUFFIXES = (".png", ".svg", ".pdf")
"""The file formats of :func:`write_certificate_figure` (the suffix chooses)."""


_DASHES = ("--", "-.", (0, (1, 1.5)))
"""Line styles of the alpha l lines (distinct where two alphas are equal)."""


def check_figure_path(path: str | Path, option: str = "path") -> Path:
    """``path`` as a :class:`Path`, or a one-line error when its suffix is not a figure format.

    Parameters
    ----------
    path : str or Path
    option : str
        Names the option in the error (``--plot``).

    Returns
    -------
    Path

    Raises
    ------
    ConfigurationError
        When the suffix is not one of :data:`FIGURE_SUFFIXES`.
    """
    p = Path(path)
    if p.suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigurationError(
            f"{option}: expected a file ending in {', '.join(FIGURE_SUFFIXES)}, got {str(path)!r}"
        )
    return p


def decrease_series(loop: Any, cert: Any) -> dict[str, Any]:
    """The data the figure draws (no Matplotlib): decrease, stage cost and the alphas.

    Parameters
    ----------
    loop : ClosedLoopResult
    cert : Certificate
        From :func:`chmpc.certificates.analysis.analyze` on ``loop``.

    Returns
    -------
    dict
        ``k`` (steps ``0 .. T-1``), ``decrease`` (``V_N(x(k)) - V_N(x(k+1))``, NaN where a
        value is unknown; the last one needs ``V_N(x(T))``, known from the a-posteriori
        certificate), ``stage`` (``l(x(k), u(k))``) and ``alphas``: ``{label: alpha}`` of the
        certificates that apply with ``alpha > 0``.
    """
    T = loop.T
    stage = np.asarray(loop.stage_costs, dtype=float)[:T]
    values = np.asarray(loop.values, dtype=float)[:T]
    dec = np.full(T, np.nan)
    if T > 1:
        dec[:-1] = values[:-1] - values[1:]
    post = cert.a_posteriori
    if post is not None and np.size(post.decrease) == T:  # ratio * l: the last step too
        known = np.isfinite(post.decrease)
        dec[known] = post.decrease[known] * stage[known]
    kind = "" if cert.is_certificate else ", estimate"
    alphas: dict[str, float] = {}
    sharp = cert.per_inequality
    if post is not None and post.applies and post.alpha is not None:
        alphas["a posteriori"] = float(post.alpha)
    if sharp is not None and sharp.applies and sharp.alpha is not None and sharp.alpha > 0:
        alphas[f"Theorem 1, per inequality (M' = {sharp.M_eff}{kind})"] = float(sharp.alpha)
    if cert.theorem_applies and cert.alpha is not None and cert.alpha > 0:
        alphas[f"Theorem 1, paper's beta (M' = {cert.M_eff}{kind})"] = float(cert.alpha)
    return {"k": np.arange(T), "decrease": dec, "stage": stage, "alphas": alphas}


def _bounds(cert: Any) -> list[tuple[str, float | None, str]]:
    """``(label, value, note)`` of the bars: J, V_N(x0), V_N^full(x0) and the bounds."""
    rows: list[tuple[str, float | None, str]] = [
        ("closed-loop cost J", cert.J, ""),
        ("V_N(x(0))", cert.V_N0, ""),
    ]
    brk = cert.bracket
    if brk is not None:
        rows.append(("V_N^full(x(0)) <= V_inf(x(0))", brk.V_full if brk.applies else None, ""))
    sharp, post = cert.per_inequality, cert.a_posteriori
    est = "" if cert.is_certificate else " (estimate)"
    bounds = [
        ("bound: Theorem 1, paper's beta" + est, cert.bound if cert.theorem_applies else None),
        (
            "bound: Theorem 1, per inequality" + est,
            sharp.bound if sharp is not None and sharp.applies else None,
        ),
        ("bound: a posteriori", post.bound if post is not None and post.applies else None),
    ]
    rows += [(label, value, "" if value is not None else "not claimed") for label, value in bounds]
    return rows


def plot_certificate(loop: Any, cert: Any, title: str = ""):
    """The figure of ``chmpc analyze --plot`` (see the module docstring).

    Parameters
    ----------
    loop : ClosedLoopResult
    cert : Certificate
        Of ``loop``.
    title : str
        Put above both panels.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = decrease_series(loop, cert)
    fig, (ax, bx) = plt.subplots(
        1, 2, figsize=(11, 4.2), layout="constrained", gridspec_kw={"width_ratios": [3, 2]}
    )
    k, dec, stage = d["k"], d["decrease"], d["stage"]
    pos = np.isfinite(dec) & (dec > 0)
    # wide and light under the alpha l lines: where one equals it (alpha = 1), both show
    ax.semilogy(
        k[pos], dec[pos], color="C0", lw=3.5, alpha=0.45, label="decrease V_N(x(k)) - V_N(x(k+1))"
    )
    drawn = stage > 0
    ax.semilogy(k[drawn], stage[drawn], color="0.55", lw=0.9, ls=":", label="l(x(k), u(k))")
    for i, (label, a) in enumerate(d["alphas"].items()):
        ax.semilogy(
            k[drawn], a * stage[drawn], color=f"C{i + 1}", lw=1.1, ls=_DASHES[i % 3],
            label=f"alpha l, {label}: alpha = {a:.4g}",
        )  # fmt: skip
    bad = np.isfinite(dec) & (dec <= 0)
    if bad.any():  # off the log scale: marked at the bottom, named in the legend
        ax.plot(
            k[bad], np.full(bad.sum(), 0.02), transform=ax.get_xaxis_transform(), ls="none",
            marker="v", ms=6, color="red", clip_on=False,
            label=f"V_N did not decrease ({int(bad.sum())} step(s), off the log scale)",
        )  # fmt: skip
    ax.set_xlabel("closed-loop step k")
    ax.set_ylabel("cost per step (no unit)")
    ax.set_title("decrease of V_N along the loop against alpha l", fontsize=10)
    none = "" if d["alphas"] else "no certificate gives alpha > 0"
    ax.legend(fontsize=7, loc="upper right", title=none or None, title_fontsize=7)
    ax.grid(True, which="major", alpha=0.3)

    rows = _bounds(cert)
    ys = np.arange(len(rows))[::-1]
    top = max((v for _, v, _ in rows if v is not None), default=1.0)
    for y, (label, value, note) in zip(ys, rows, strict=True):
        if value is None:
            bx.text(0.01 * top, y, note or "n/a", va="center", fontsize=8, color="0.4")
            continue
        color = "C0" if label.startswith("closed-loop") else "0.6" if "V_" in label else "C2"
        bx.barh(y, value, color=color, height=0.6)
        bx.text(value, y, f" {value:.4g}", va="center", fontsize=8)
    bx.set_yticks(ys, [r[0] for r in rows], fontsize=8)
    bx.set_xlim(0, 1.3 * top)
    bx.set_ylim(-0.6, len(rows) - 0.4)
    bx.set_xlabel("cost (no unit)")
    bx.set_title("J and the bounds on it", fontsize=10)
    if title:
        fig.suptitle(title)
    return fig


def write_certificate_figure(loop: Any, cert: Any, path: str | Path, title: str = "") -> Path:
    """Draw :func:`plot_certificate` to exactly ``path`` (its folder must exist); return it.

    Parameters
    ----------
    loop : ClosedLoopResult
    cert : Certificate
    path : str or Path
        A ``.png``, ``.svg`` or ``.pdf`` file: nothing else is written.
    title : str

    Returns
    -------
    Path
    """
    import matplotlib.pyplot as plt

    from chmpc.reports.output import open_output, save_clean

    p = check_figure_path(path)
    fig = plot_certificate(loop, cert, title)
    fmt = p.suffix.lower()[1:]
    meta = {"png": {"Software": None}, "svg": {"Date": None, "Creator": None}}.get(
        fmt, {"CreationDate": None}
    )
    try:
        with open_output(p, binary=True) as fh:
            save_clean(fig, fh, format=fmt, dpi=130, metadata=meta or None)
    finally:
        plt.close(fig)
    return p
