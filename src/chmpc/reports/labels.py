"""Axis labels: a scenario's state and input names with their units."""

from __future__ import annotations

__all__ = [
    "COST_UNIT",
    "axis_label",
    "barrier_unit",
    "input_labels",
    "output_labels",
    "printable",
    "state_labels",
    "time_label",
]


COST_UNIT = "no unit"
"""The unit written beside a cost (``J``, ``V_N``, ``l``): a weighted sum of squares, dimensionless."""


def barrier_unit(constraints, units) -> str:
    """The unit of the barrier values ``h(x) = c.x + d``, or ``""`` where none is known.

    The unit of the state coordinates every affine barrier depends on, where they all share
    one (``m`` for the paper's barriers in ``px``, ``py``); the coefficients ``c`` are taken as
    pure numbers.  ``""`` for nonlinear barriers, mixed units or a scenario without units.

    Parameters
    ----------
    constraints : Constraints or None
    units : sequence of str
        The state units (empty: none given).

    Returns
    -------
    str
    """
    bars = getattr(constraints, "barriers", ()) or ()
    units = list(units or ())
    if not bars or not units or not all(hasattr(b, "c") for b in bars):
        return ""
    used = {units[i] for b in bars for i, ci in enumerate(b.c) if ci != 0 and i < len(units)}
    return used.pop() if len(used) == 1 and "" not in used else ""


def printable(text: str) -> str:
    """``text`` with control characters (a NUL, a tab) escaped, as a figure can draw it."""
    text = str(text)
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode() for ch in text)


def axis_label(name: str, unit: str = "") -> str:
    """``"px (m)"``, or the bare name without a unit (control characters escaped)."""
    name, unit = printable(name), printable(unit)
    return f"{name} ({unit})" if unit else name


def _labels(names, units, prefix: str, n: int) -> list[str]:
    names = list(names) or [f"{prefix}{i + 1}" for i in range(n)]
    units = list(units) if len(units or ()) == len(names) else [""] * len(names)
    return [axis_label(a, u) for a, u in zip(names, units, strict=True)]


def state_labels(scenario, n: int = 0) -> list[str]:
    """Axis labels of the states of ``scenario`` (names and, where given, units)."""
    return _labels(
        getattr(scenario, "state_names", ()), getattr(scenario, "state_units", ()), "x", n
    )


def input_labels(scenario, n: int = 0) -> list[str]:
    """Axis labels of the inputs of ``scenario`` (names and, where given, units)."""
    return _labels(
        getattr(scenario, "input_names", ()), getattr(scenario, "input_units", ()), "u", n
    )


def output_labels(scenario, n: int = 0) -> list[str]:
    """Axis labels of the outputs of ``scenario`` (or a closed-loop result): names and units."""
    return _labels(
        getattr(scenario, "output_names", ()), getattr(scenario, "output_units", ()), "y", n
    )


def time_label(dt: float | None) -> str:
    """``"time t (s)"`` for a sampled system with a known sampling time, else ``"step k"``."""
    return "time t (s)" if dt else "step k"
