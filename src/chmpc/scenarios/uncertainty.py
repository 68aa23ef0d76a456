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

from chmpc._validation import did_you_mean
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.model.disturbance import AdditiveNoise, GaussianNoise, NoiseSequence, UniformNoise
from chmpc.model.systems import LinearSystem
from chmpc.scenarios.tables import _array, _named, linear_system
from chmpc.simulation.uncertain import is_random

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
        return is_random(self.disturbance, self.measurement_noise)

    def simulate_kwargs(self, seed: int | None = None) -> dict[str, Any]:
        """The keyword arguments of :func:`~chmpc.simulation.simulate` (none for ``None``)."""
        out = {
            k: v
            for k in ("plant", "disturbance", "measurement_noise")
            if (v := getattr(self, k)) is not None
        }
        if seed is not None:
            out["seed"] = seed
        return out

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
            f"{where}.{bad[0]}: unknown key{did_you_mean(bad[0], sorted(allowed))}"
            f" (allowed here: {', '.join(sorted(allowed))})"
        )
    return value


def _plant(doc: Any, system: LinearSystem) -> LinearSystem:
    doc = _table(doc, "plant", PLANT_KEYS)
    plant = linear_system(doc, "plant", system.dt)
    a, b = ("Ac", "Bc") if "Ac" in doc or "Bc" in doc else ("A", "B")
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
    if not isinstance(kind, str) or kind not in NOISE_KINDS:
        raise ConfigurationError(
            f"{where}.kind: unknown kind {kind!r} (choose {', '.join(NOISE_KINDS)})"
        )
    _table(doc, where, NOISE_KINDS[kind])
    args = {k: _array(v, f"{where}.{k}") for k, v in doc.items() if k != "kind"}
    cls = {"gaussian": GaussianNoise, "uniform": UniformNoise, "sequence": NoiseSequence}[kind]
    model = _named(where, lambda: cls(**args))
    if model.n != n:
        key = next(k for k in _DIM_KEYS if k in args)
        size = {"values": "rows of length", "cov": "size"}.get(key, "length")
        raise ConfigurationError(f"{where}.{key}: has {size} {model.n}, the system has {n} states")
    return model
