"""Load a scenario: a TOML file, a Python file with ``scenario()``, or a built-in name."""

from __future__ import annotations

from pathlib import Path

from chmpc.errors import ScenarioError
from chmpc.scenarios.builtin import builtin_scenario_text
from chmpc.scenarios.toml_file import parse_toml, read_text
from chmpc.scenarios.toml_scenario import Scenario, scenario_from_dict

__all__ = ["load_scenario"]


def load_scenario(spec: str | Path) -> Scenario:
    """Load a scenario from a TOML file path or a built-in name.

    Parameters
    ----------
    spec : str or Path
        A path to a ``.toml`` file, a Python file exposing ``scenario()`` (see
        :mod:`chmpc.scenarios.python_scenario`), or the name of a built-in scenario (``chmpc scenarios``).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If the file is missing, not UTF-8, not valid TOML, or fails validation (the message
        names the key).
    """
    if str(spec).endswith(".py"):  # scenarios that TOML cannot express (e.g. nonlinear ones)
        from chmpc.scenarios.python_scenario import load_python_scenario

        return load_python_scenario(spec)
    spec_s = str(spec)
    path = Path(spec_s)
    if path.suffix != ".toml" and not path.exists():
        text, source = builtin_scenario_text(spec_s)
    else:
        if path.is_dir():
            raise ScenarioError(f"scenario: {spec_s} is a folder, expected a scenario file")
        if not path.is_file():
            raise ScenarioError(f"scenario: file not found: {spec_s}")
        text, source = read_text(path), str(path)
    return scenario_from_dict(parse_toml(text, source), source=source)
