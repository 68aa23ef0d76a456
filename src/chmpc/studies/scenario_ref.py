"""A scenario as a study refers to it: its canonical content and hash (:class:`ScenarioRef`)."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chmpc.errors import ScenarioError

__all__ = ["ScenarioRef", "resolve_scenario"]


@dataclass(frozen=True)
class ScenarioRef:
    """A scenario together with the content that identifies it.

    Attributes
    ----------
    name : str
        The scenario's name.
    source : str
        File path or ``"builtin:NAME"``.
    doc : dict
        The parsed TOML document (what workers rebuild the scenario from).
    digest : str
        sha256 of a canonical JSON of ``doc`` (comments and layout do not count).
    scenario : Scenario
    """

    name: str
    source: str
    doc: dict
    digest: str
    scenario: Any


def _canonical(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def resolve_scenario(spec: str | Path, base_dir: str | Path | None = None) -> ScenarioRef:
    """Load a scenario by built-in name or path, keeping its parsed document and digest.

    Parameters
    ----------
    spec : str or Path
        A built-in name (``chmpc scenarios``) or a ``.toml`` path.
    base_dir : str or Path, optional
        Relative paths are looked up here first (the folder of a sweep spec), then in the
        current folder.

    Raises
    ------
    ScenarioError
        If there is no such file or built-in scenario, or the file fails validation.
    """
    from chmpc.scenarios.builtin import builtin_scenario_text
    from chmpc.scenarios.toml_file import parse_toml, read_text
    from chmpc.scenarios.toml_scenario import scenario_from_dict

    text_spec = str(spec)
    path = Path(text_spec)
    if path.suffix == ".py":
        raise ScenarioError(
            f"scenario: {text_spec}: sweeps take TOML scenarios (their content is hashed into"
            " the keys and sent to the workers); a Python scenario is not supported here"
        )
    candidates = []
    if base_dir is not None and not path.is_absolute():
        candidates.append(Path(base_dir) / path)
    candidates.append(path)
    found = next((p for p in candidates if p.is_file()), None)
    if found is not None:
        text, source = read_text(found), str(found)
    elif path.is_dir():
        raise ScenarioError(f"scenario: {text_spec} is a folder, expected a scenario file")
    elif path.suffix == ".toml" or os.sep in text_spec:
        raise ScenarioError(f"scenario: file not found: {text_spec}")
    else:
        text, source = builtin_scenario_text(text_spec)
    doc = parse_toml(text, source)
    sc = scenario_from_dict(doc, source=source)
    return ScenarioRef(sc.name, source, doc, _sha(_canonical(doc)), sc)
