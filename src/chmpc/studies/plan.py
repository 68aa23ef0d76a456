"""A sweep resolved into points keyed by content hashes, and cut into tasks."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from chmpc.errors import ConfigurationError
from chmpc.studies.scenario_ref import _canonical, _sha
from chmpc.studies.spec import SweepSpec, check_count
from chmpc.studies.store import KEY_SCHEMA

__all__ = [
    "SweepPoint",
    "SweepPlan",
    "plan_sweep",
    "default_workers",
    "default_chunk",
    "make_tasks",
]

_MAX_CHUNK = 500


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its key, position and parameters (a JSON-ready dict)."""

    key: str
    idx: int
    params: dict


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """A sweep resolved into points.

    Attributes
    ----------
    spec : SweepSpec
    points : list of SweepPoint
        In the sweep's order; duplicates (same key) are dropped.
    spec_hash : str
        sha256 of the ordered keys: a store belongs to exactly one plan.
    duplicates : int
        Points dropped because an earlier point has the same key.
    """

    spec: SweepSpec
    points: list[SweepPoint]
    spec_hash: str
    duplicates: int = 0

    @property
    def state_names(self) -> list[str]:
        """The scenario's state names (``x1 .. xn`` where it has none)."""
        sc = self.spec.scenario.scenario
        return list(sc.state_names or [f"x{i + 1}" for i in range(sc.problem.n_x)])

    def meta(self) -> dict[str, Any]:
        """What the store's ``meta`` table records about the sweep."""
        sp, ref = self.spec, self.spec.scenario
        names = self.state_names
        return {
            "name": sp.name,
            "description": sp.description,
            "scenario": ref.name,
            "scenario_source": ref.source,
            "scenario_digest": ref.digest,
            "points": str(len(self.points)),
            "settings": _canonical([list(s) for s in sp.settings()]),
            "state_names": _canonical(names),
            "spec": _canonical(sp.doc),
            "seed": str(sp.seed),
            "loop_seeds": str(len(sp.seeds)) if sp.seeds else "",
        }


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Resolve a spec into keyed points (settings slowest, then initial states, then seeds).

    A point of a sweep with uncertainty carries its loop's ``seed`` (when the loops draw
    random numbers) and the spec's own uncertainty tables in its parameters, so both are part
    of its key.
    """
    sc = spec.scenario.scenario
    c = spec.compute
    common = {
        "max_steps": int(c.max_steps if c.max_steps is not None else sc.max_steps),
        "tol": float(sc.tol),
        "solver": c.solver or sc.solver,
        "solver_options": dict(sc.solver_options if c.solver is None else {}),
        "on_infeasible": "stop",
        "closed_loop": c.closed_loop,
        "certificate": c.certificate,
        "certificate_samples": c.certificate_samples,
        "state_certificate": c.state_certificate,
    }
    if spec.uncertainty_doc:
        common["uncertainty"] = spec.uncertainty_doc
    x0s = [[float(v) for v in x] for x in spec.x0s]
    seeds = spec.loop_seeds()
    settings = spec.settings()
    check_count("sweep", len(settings) * len(x0s) * max(1, len(seeds)), "closed loops")
    points: list[SweepPoint] = []
    seen: set[str] = set()
    dup = 0
    for N, M, g in settings:
        for x0 in x0s:
            for seed in seeds:
                params = {"N": N, "M": M, "gamma": g, "x0": x0, **common}
                if seed is not None:
                    params["seed"] = seed
                key = _sha(
                    _canonical(
                        {"scenario": spec.scenario.digest, "params": params, "schema": KEY_SCHEMA}
                    )
                )
                if key in seen:
                    dup += 1
                    continue
                seen.add(key)
                points.append(SweepPoint(key, len(points), params))
    spec_hash = _sha("\n".join(p.key for p in points))
    return SweepPlan(spec, points, spec_hash, dup)


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_chunk(pending: int, workers: int) -> int:
    """Points per task: about 20 tasks per worker, at most 500 points per task."""
    return max(1, min(_MAX_CHUNK, math.ceil(pending / (20 * max(1, workers)))))


def make_tasks(points: Sequence[SweepPoint], chunk: int) -> list[list[SweepPoint]]:
    """Cut points into tasks of ``chunk`` consecutive points (same settings stay together)."""
    if chunk < 1:
        raise ConfigurationError(f"--chunk: must be >= 1, got {chunk}")
    return [list(points[i : i + chunk]) for i in range(0, len(points), chunk)]
