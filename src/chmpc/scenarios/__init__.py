"""Scenarios: TOML and Python scenario files, and the built-in ones (``data/``)."""

from chmpc.scenarios.builtin import builtin_scenario_text, builtin_scenarios
from chmpc.scenarios.loader import load_scenario
from chmpc.scenarios.python_scenario import PythonScenario, load_python_scenario
from chmpc.scenarios.runner import ScenarioRunner
from chmpc.scenarios.toml_scenario import SCHEMA_VERSION, Scenario, scenario_from_dict

__all__ = [
    "PythonScenario",
    "SCHEMA_VERSION",
    "Scenario",
    "ScenarioRunner",
    "builtin_scenario_text",
    "builtin_scenarios",
    "load_python_scenario",
    "load_scenario",
    "scenario_from_dict",
]
