"""The built-in scenario files (``chmpc scenarios`` lists them)."""

from __future__ import annotations

import re
import tomllib
from importlib import resources

from chmpc._validation import did_you_mean
from chmpc.errors import ScenarioError

__all__ = ["builtin_scenarios", "builtin_scenario_text"]

_DATA = resources.files("chmpc.scenarios").joinpath("data")
"""The folder of the built-in scenario files (package data)."""

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


def builtin_scenarios() -> dict[str, str]:
    """Return ``{name: description}`` of the built-in scenarios."""
    out = {}
    for entry in sorted(_DATA.iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text())
            out[entry.name[:-5]] = str(data.get("description", ""))
    return out


def builtin_scenario_text(name: str) -> tuple[str, str]:
    """Return ``(toml_text, "builtin:NAME")`` of a built-in scenario, or raise naming the choices.

    A built-in name is a plain name (letters, digits, ``-``, ``_``): a name with a path in it
    (``../data/paper``) is never looked up in the package's files.
    """
    res = _DATA.joinpath(f"{name}.toml") if _NAME.fullmatch(name) else None
    if res is None or not res.is_file():
        known = list(builtin_scenarios())
        raise ScenarioError(
            f"scenario: no file '{name}' and no built-in scenario of that name"
            f"{did_you_mean(name, known)} (built-in: {', '.join(known)})"
        )
    return res.read_text(), f"builtin:{name}"
