"""Reading TOML documents from files that users write: every failure a one-line error."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from chmpc.errors import ConfigurationError, ScenarioError

__all__ = ["parse_toml", "read_text", "read_toml_file"]


def parse_toml(
    text: str, source: str, error: type[ConfigurationError] = ScenarioError, what: str = "scenario"
) -> dict[str, Any]:
    """Parse TOML ``text``; raise ``error`` naming ``source`` if it is not valid TOML.

    Deeply nested arrays or inline tables (which exhaust the parser's recursion) are
    reported the same way, not as a ``RecursionError``.
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what}: {source} is not valid TOML ({exc})") from None
    except RecursionError:
        raise error(
            f"{what}: {source} nests arrays or tables too deeply to be read"
            " (a scenario needs at most two levels: a matrix)"
        ) from None


def read_text(
    path: str | Path, error: type[ConfigurationError] = ScenarioError, what: str = "scenario"
) -> str:
    """The text of a UTF-8 file; raise ``error`` naming the file if it cannot be read as such."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise error(f"{what}: cannot read {path} ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(
            f"{what}: {path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset"
            f" {exc.start}); TOML files are UTF-8: save it as UTF-8"
        ) from None


def read_toml_file(
    path: str | Path, error: type[ConfigurationError] = ScenarioError, what: str = "scenario"
) -> dict[str, Any]:
    """Read and parse a TOML file (UTF-8), every failure an ``error`` naming the file."""
    return parse_toml(read_text(path, error, what), str(path), error, what)
