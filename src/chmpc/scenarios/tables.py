"""Checks shared by the TOML tables of scenario files and sweep specs (errors name the key).

``_typed``, ``_array`` and ``_number`` check values, ``_named`` puts a table's name in front
of a model's own error, and :func:`linear_system` reads a linear system from a table
(``[system]`` of a scenario, ``[plant]`` of a scenario or a sweep spec).
"""

from __future__ import annotations

from typing import Any

from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.model.systems import LinearSystem

__all__ = ["linear_system"]


def _typed(value: Any, key: str, kinds: tuple[type, ...], what: str) -> Any:
    if isinstance(value, bool) and bool not in kinds:
        raise ScenarioError(f"{key}: expected {what}, got a boolean")
    if not isinstance(value, kinds):
        raise ScenarioError(f"{key}: expected {what}, got {type(value).__name__}")
    return value


def _array(value: Any, key: str) -> Any:
    _typed(value, key, (list,), "an array")
    if not value:
        raise ScenarioError(f"{key}: is empty (expected numbers)")
    flat = (
        value
        if not value or not isinstance(value[0], list)
        else [v for row in value for v in _typed(row, key, (list,), "an array of arrays")]
    )
    for v in flat:
        _typed(v, key, (int, float), "numbers")
    return value


def _number(value: Any, key: str) -> float:
    return float(_typed(value, key, (int, float), "a number"))


def _named(where: str, build):
    """Run ``build``; re-raise a ConfigurationError with the scenario section in front."""
    try:
        return build()
    except ScenarioError:
        raise
    except ConfigurationError as exc:
        msg = str(exc)
        prefix = "" if msg.startswith(where) else f"{where}."
        raise ScenarioError(f"{prefix}{msg}") from None


def linear_system(table: dict[str, Any], where: str, dt: float | None = None) -> LinearSystem:
    """The system of ``table``: ``A``, ``B`` (discrete time) or ``Ac``, ``Bc`` and ``dt``.

    Parameters
    ----------
    table : dict
        The table's keys (checked for unknown keys by the caller).
    where : str
        Its name in messages (``"system"``, ``"plant"``).
    dt : float, optional
        The sampling time when the table gives none (a plant's default: the system's).

    Raises
    ------
    ScenarioError
        Naming the key.
    """
    if "dt" in table:
        dt = _number(table["dt"], f"{where}.dt")
    discrete, continuous = {"A", "B"} & set(table), {"Ac", "Bc"} & set(table)
    if discrete and continuous:
        raise ScenarioError(
            f"{where}: give either A, B (discrete time) or Ac, Bc with dt, not both"
        )
    if continuous:
        for k in ("Ac", "Bc"):
            if k not in table:
                raise ScenarioError(f"{where}.{k}: missing (continuous time needs Ac, Bc and dt)")
        if dt is None:
            raise ScenarioError(f"{where}.dt: missing (continuous time needs Ac, Bc and dt)")
        return _named(
            where,
            lambda: LinearSystem.from_continuous(
                _array(table["Ac"], f"{where}.Ac"), _array(table["Bc"], f"{where}.Bc"), dt
            ),
        )
    for k in ("A", "B"):
        if k not in table:
            raise ScenarioError(f"{where}.{k}: missing (give A and B, or Ac, Bc and dt)")
    return _named(
        where,
        lambda: LinearSystem(
            _array(table["A"], f"{where}.A"), _array(table["B"], f"{where}.B"), dt=dt
        ),
    )
