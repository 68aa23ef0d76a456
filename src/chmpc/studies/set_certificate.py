"""Beta over seeded samples of the safe set, computed as a sweep (:func:`certify_set`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from chmpc._validation import as_int, as_scalar
from chmpc.certificates.scope import theorem1_horizons
from chmpc.certificates.sets import SetCertificate, set_estimate, set_per_inequality
from chmpc.errors import ConfigurationError
from chmpc.studies.maps import DEFAULT_WINDOW, _ref
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.sampling import SafeSet
from chmpc.studies.scenario_ref import ScenarioRef
from chmpc.studies.spec import ComputeOptions, SweepSpec, check_count

__all__ = ["certify_set"]


def certify_set(
    scenario: str | Path | ScenarioRef,
    N: int | None = None,
    M: int | None = None,
    K: int = 200,
    seed: int = 0,
    *,
    method: str = "hit-and-run",
    coords: Sequence[int | str] | None = None,
    base: Sequence[float] | None = None,
    lower=None,
    upper=None,
    margin: float = 0.0,
    default_bound: float | None = DEFAULT_WINDOW[1],
    db: str | Path | None = None,
    **run_kwargs: Any,
) -> SetCertificate:
    """Theorem 1's *estimate* over ``K`` seeded samples of the safe set: beta, alpha, bounds.

    A finite sample can miss the worst state of the set, so the result is an estimate for
    the set, not a guarantee; an infeasible sample means that Assumption 1 fails on the set,
    and then no estimate is given (see :mod:`chmpc.certificates.sets`).

    Each sample's beta-matrix column is computed as a sweep point
    (``ComputeOptions(closed_loop=False, state_certificate=True)``), so the samples are
    spread over the workers; the beta over the first ``k`` samples is the running maximum
    (the samples have the prefix property, see :mod:`chmpc.studies.sampling`).

    Parameters
    ----------
    scenario : str, Path or ScenarioRef
    N, M : int, optional
        Default: the scenario's.
    K : int
        Number of samples.
    seed : int
    method : {"hit-and-run", "rejection"}
    coords : names or indices, optional
        The sampled coordinates (default all); the others are fixed at ``base``.
    base : sequence of float, optional
        Default zeros.
    lower, upper : float or sequence, optional
        A box on the sampled coordinates.
    margin : float
        Sample ``c.x + d >= margin``.
    default_bound : float or None
        Bound used where the set is unbounded and no ``lower``/``upper`` is given (default
        1.5: the position wedge of the paper's example is unbounded).
    db : str or Path, optional
        Keep (and resume from) a store.
    **run_kwargs
        For :func:`~chmpc.studies.run_sweep`.

    Returns
    -------
    SetCertificate
    """
    K, margin, default_bound = _check_counts(K, margin, default_bound)
    ref = _ref(scenario)
    sc = ref.scenario
    Nv, Mv = _horizons(sc, N, M)
    ss = SafeSet.from_scenario(sc, coords, base, lower, upper, margin, default_bound)
    X = ss.sample(K, seed, method)
    spec = SweepSpec.build(
        ref,
        Nv,
        Mv,
        X,
        compute=ComputeOptions(closed_loop=False, state_certificate=True),
        name=f"certify-set {sc.name}",
        seed=seed,
    )
    plan = plan_sweep(spec)
    rep = run_sweep(plan, db, keep_results=True, **run_kwargs)
    by_key = {r.key: r for r in rep.results}
    res = [by_key[p.key] for p in plan.points]
    sb = np.array([np.nan if r.state_beta is None else r.state_beta for r in res])
    rows = [r.state_beta_row for r in res]
    VN = np.array([np.nan if r.state_VN is None else r.state_VN for r in res])
    feas = np.array([bool(r.state_values_computed) for r in res], dtype=bool)
    unc = np.array([r.state_uncovered or 0 for r in res], dtype=int)
    adm = theorem1_horizons(sc.problem.with_horizons(Nv, Mv))
    est = set_estimate(adm, sb, VN, feas, unc)
    usable = bool(feas.all() and not unc.any())
    est.update(set_per_inequality(adm, Nv, [r.state_entries for r in res], usable))
    cert = SetCertificate(
        scenario=sc.name,
        N=Nv,
        M=Mv,
        K=int(K),
        seed=int(seed),
        method=method,
        coords=ss.coords,
        names=tuple(ss.state_names),
        samples=X,
        state_beta=sb,
        state_beta_row=rows,
        state_VN=VN,
        feasible=feas,
        uncovered=unc,
        report=rep,
        **est,
    )
    if sc.x0 is not None:
        _start_bound(cert, sc, ss, Nv, Mv)
    return cert


def _check_counts(K, margin, default_bound):
    """``K``, ``margin`` and ``default_bound``, checked."""
    K = as_int("K", K, 1)
    check_count("K", K, "samples")
    margin = as_scalar("margin", margin)
    if default_bound is not None:
        default_bound = as_scalar("default_bound", default_bound)
        if default_bound <= 0:
            raise ConfigurationError(
                f"default_bound: must be a positive number, got {default_bound}"
            )
    return K, margin, default_bound


def _horizons(sc, N, M) -> tuple[int, int]:
    """``(N, M)``: the scenario's where not given (``M`` capped at a given ``N``), checked."""
    Nv = sc.problem.N if N is None else int(N)
    Mv = (sc.problem.M if N is None else min(sc.problem.M, Nv)) if M is None else int(M)
    if not 0 <= Mv <= Nv:  # named as the caller gave it (it said grid.M for -M)
        raise ConfigurationError(f"M: must satisfy 0 <= M <= N = {Nv}, got {Mv}")
    return Nv, Mv


def _start_bound(cert: SetCertificate, sc, ss, Nv: int, Mv: int) -> None:
    """The scenario's own start: its loop, whether it lies in the set, and its bounds."""
    from chmpc.simulation.closed_loop import simulate

    ctrl = sc.controller(Nv, Mv)
    cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol, "stop")
    cert.x0 = sc.x0.copy()
    cert.x0_in_set = bool(ss.contains(sc.x0[None, :])[0])
    cert.x0_J = cl.J if cl.status == "ok" else None
    cert.x0_VN = cl.open_loop_value
    # the estimate speaks only of the sampled set: no bound for a start outside it
    if cert.theorem_applies and cert.x0_in_set and cl.open_loop_value is not None:
        cert.x0_bound = cl.open_loop_value / cert.alpha
    sharp = cert.sharp_alpha
    if sharp is not None and sharp > 0 and cert.x0_in_set and cl.open_loop_value is not None:
        cert.x0_sharp_bound = cl.open_loop_value / sharp
