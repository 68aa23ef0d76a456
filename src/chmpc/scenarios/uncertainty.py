"""The ``[plant]``, ``[disturbance]`` and ``[measurement_noise]`` tables (scenario schema 2).

Shared by scenario files and sweep specs (where the same tables override the scenario's)::

    [plant]                      # the true dynamics: A, B or Ac, Bc (dt: default the system's)
    A = [[1.0, 0.1], [0.0, 1.0]]
    B = [[0.0], [0.11]]

    [disturbance]                # x(k+1) = A_p x(k) + B_p u(k) + w(k)
    kind = "gaussian"            # std = [...] or cov = [...] / [[...]]; mean optional
    std = [0.0, 0.01]

    [measurement_noise]          # the controller sees y(k) = x(k) + v(k)
    kind = "uniform"             # lower and upper, or bound
    bound = [0.005, 0.0]

``kind = "sequence"`` gives a realisation, ``values`` (one row per step).  Every error names
the key (``disturbance.std: has length 3, the system has 2 states``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.model.disturbance import AdditiveNoise, GaussianNoise, NoiseSequence, UniformNoise
from chmpc.model.systems import LinearSystem

__all__ = [
    "NOISE_KINDS",
    "UNCERTAINTY_SECTIONS",
    "Uncertainty",
    "parse_uncertainty",
]

UNCERTAINTY_SECTIONS = ("plant", "disturbance", "measurement_noise")
"""The tables of this module, in scenario files (schema version 2) and sweep specs."""

PLANT_KEYS = {"A", "B", "Ac", "Bc", "dt"}

NOISE_KINDS: dict[str, set[str]] = {
    "gaussian": {"kind", "std", "cov", "mean"},
    "uniform": {"kind", "lower", "upper", "bound"},
    "sequence": {"kind", "values"},
}
"""The keys of each ``kind`` of a noise table."""

_DIM_KEYS = ("std", "cov", "lower", "bound", "values")  # the key that fixes a model's dimension


@dataclass(frozen=True)
class Uncertainty:
    """What a scenario or a sweep spec states about the true loop.

    Attributes
    ----------
    plant : LinearSystem or None
        The true dynamics (``None``: the model).
    disturbance, measurement_noise : AdditiveNoise or None
    """

    plant: Any = None
    disturbance: AdditiveNoise | None = None
    measurement_noise: AdditiveNoise | None = None

    @property
    def nominal(self) -> bool:
        """Whether nothing is stated (the nominal loop)."""
        return self.plant is None and self.disturbance is None and self.measurement_noise is None

    @property
    def random(self) -> bool:
        """Whether a loop with this uncertainty draws random numbers (so its seed matters)."""
        return any(
            m is not None and not isinstance(m, NoiseSequence)
            for m in (self.disturbance, self.measurement_noise)
        )

    def over(self, base: Uncertainty) -> Uncertainty:
        """Override ``base``: its entries where this one states none, this one's elsewhere."""
        return Uncertainty(
            self.plant if self.plant is not None else base.plant,
            self.disturbance if self.disturbance is not None else base.disturbance,
            self.measurement_noise
            if self.measurement_noise is not None
            else base.measurement_noise,
        )


def parse_uncertainty(
    data: dict[str, Any], system: LinearSystem, error: type[ConfigurationError] = ScenarioError
) -> Uncertainty:
    """The tables of :data:`UNCERTAINTY_SECTIONS` in ``data`` (others are ignored).

    Parameters
    ----------
    data : dict
        A parsed scenario file or sweep spec.
    system : LinearSystem
        The scenario's model (dimensions, and the default ``dt`` of a continuous plant).
    error : type
        The exception raised (:class:`ScenarioError` for scenarios).

    Raises
    ------
    ConfigurationError
        Of type ``error``, naming the key.
    """
    try:
        plant = _plant(data["plant"], system) if "plant" in data else None
        noises = [
            _noise(data[key], system.n_x, key) if key in data else None
            for key in ("disturbance", "measurement_noise")
        ]
    except ConfigurationError as exc:
        raise error(str(exc)) from None
    return Uncertainty(plant, *noises)


def _table(value: Any, where: str, allowed: set[str]) -> dict:
    if not isinstance(value, dict):
        raise ConfigurationError(f"{where}: expected a table, got {type(value).__name__}")
    bad = sorted(set(value) - allowed)
    if bad:
        raise ConfigurationError(
            f"{where}.{bad[0]}: unknown key (allowed here: {', '.join(sorted(allowed))})"
        )
    return value


def _numbers(value: Any, key: str) -> list:
    """A non-empty array of numbers (or of arrays of numbers); booleans are refused."""
    if not isinstance(value, list) or not value:
        raise ConfigurationError(f"{key}: expected a non-empty array of numbers, got {value!r}")
    flat = value if not isinstance(value[0], list) else [v for row in value for v in row]
    for v in flat:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigurationError(f"{key}: expected numbers, got {v!r}")
    return value


def _named(where: str, build):
    try:
        return build()
    except ConfigurationError as exc:
        msg = str(exc)
        raise ConfigurationError(msg if msg.startswith(where) else f"{where}.{msg}") from None


def _plant(doc: Any, system: LinearSystem) -> LinearSystem:
    doc = _table(doc, "plant", PLANT_KEYS)
    discrete, continuous = {"A", "B"} & set(doc), {"Ac", "Bc"} & set(doc)
    if discrete and continuous:
        raise ConfigurationError("plant: give either A, B or Ac, Bc (with dt), not both")
    if not discrete and not continuous:
        raise ConfigurationError("plant: give A and B, or Ac and Bc (the true dynamics)")
    need = ("Ac", "Bc") if continuous else ("A", "B")
    for k in need:
        if k not in doc:
            raise ConfigurationError(f"plant.{k}: missing (give {need[0]} and {need[1]})")
    if "dt" in doc and (isinstance(doc["dt"], bool) or not isinstance(doc["dt"], (int, float))):
        raise ConfigurationError(f"plant.dt: expected a number, got {doc['dt']!r}")
    dt = float(doc["dt"]) if "dt" in doc else system.dt
    if continuous:
        if dt is None:
            raise ConfigurationError("plant.dt: missing (the system has no dt either)")
        plant = _named(
            "plant",
            lambda: LinearSystem.from_continuous(
                _numbers(doc["Ac"], "plant.Ac"), _numbers(doc["Bc"], "plant.Bc"), dt
            ),
        )
    else:
        plant = _named(
            "plant",
            lambda: LinearSystem(_numbers(doc["A"], "plant.A"), _numbers(doc["B"], "plant.B"), dt),
        )
    a, b = need
    if plant.n_x != system.n_x:
        raise ConfigurationError(
            f"plant.{a}: is {plant.n_x}x{plant.n_x}, the system has {system.n_x} states"
        )
    if plant.n_u != system.n_u:
        raise ConfigurationError(
            f"plant.{b}: has {plant.n_u} column(s), the system has {system.n_u} input(s)"
        )
    return plant


def _noise(doc: Any, n: int, where: str) -> AdditiveNoise:
    if not isinstance(doc, dict):
        raise ConfigurationError(f"{where}: expected a table, got {type(doc).__name__}")
    if "kind" not in doc:
        raise ConfigurationError(f"{where}.kind: missing ({', '.join(NOISE_KINDS)})")
    kind = doc["kind"]
    if kind not in NOISE_KINDS:
        raise ConfigurationError(
            f"{where}.kind: unknown kind {kind!r} (choose {', '.join(NOISE_KINDS)})"
        )
    _table(doc, where, NOISE_KINDS[kind])
    args = {k: _numbers(v, f"{where}.{k}") for k, v in doc.items() if k != "kind"}
    cls = {"gaussian": GaussianNoise, "uniform": UniformNoise, "sequence": NoiseSequence}[kind]
    model = _named(where, lambda: cls(**args))
    if model.n != n:
        key = next(k for k in _DIM_KEYS if k in args)
        size = {"values": "rows of length", "cov": "size"}.get(key, "length")
        raise ConfigurationError(f"{where}.{key}: has {size} {model.n}, the system has {n} states")
    return model
