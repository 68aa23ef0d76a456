"""Beta over seeded samples of the safe set, computed as a sweep (:func:`certify_set`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from chmpc.certificates.sets import SetCertificate
from chmpc.certificates.theorem1 import (
    alpha_from_beta,
    beta_threshold,
    stability_constraint_horizon,
)
from chmpc.studies.maps import DEFAULT_WINDOW, _ref
from chmpc.studies.plan import plan_sweep
from chmpc.studies.run import run_sweep
from chmpc.studies.sampling import SafeSet
from chmpc.studies.scenario_ref import ScenarioRef
from chmpc.studies.spec import ComputeOptions, SweepSpec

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
    """Beta, alpha and the bound of Theorem 1 over ``K`` seeded samples of the safe set.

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
    ref = _ref(scenario)
    sc = ref.scenario
    Nv = sc.problem.N if N is None else int(N)
    Mv = (sc.problem.M if N is None else min(sc.problem.M, Nv)) if M is None else int(M)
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
    run = np.full(len(res), np.nan)
    records: list[int] = []
    best = -np.inf
    for k, v in enumerate(sb):
        if np.isfinite(v) and v > best:
            best = v
            records.append(k)
        run[k] = best if np.isfinite(best) else np.nan
    beta = float(best) if records else None
    argmax = records[-1] if records else None
    alpha = hor = None
    thr = beta_threshold(Mv) if Mv >= 1 else None
    if beta is not None and Mv >= 1:
        alpha = alpha_from_beta(beta, Mv)
        hor = stability_constraint_horizon(beta)[0]
    reason = ""
    if not (Nv >= 2 and 1 <= Mv <= Nv - 1):
        reason = f"Theorem 1 needs N >= 2 and 1 <= M <= N-1 (N = {Nv}, M = {Mv})"
    elif beta is None:
        reason = "no usable sample (all infeasible or excluded)"
    elif not alpha > 0:
        reason = (
            f"alpha = {alpha:.4g} <= 0: beta = {beta:.4g} is not below beta*(M={Mv}) = {thr:.4g}"
        )
    applies = not reason
    bounds = VN / alpha if applies else np.full(len(res), np.nan)
    cert = SetCertificate(
        sc.name,
        Nv,
        Mv,
        int(K),
        int(seed),
        method,
        ss.coords,
        tuple(ss.state_names),
        X,
        sb,
        rows,
        VN,
        feas,
        beta,
        argmax,
        run,
        records,
        alpha,
        thr,
        hor,
        applies,
        reason,
        bounds,
        report=rep,
    )
    if sc.x0 is not None:
        from chmpc.simulation.closed_loop import simulate

        ctrl = sc.controller(Nv, Mv)
        cl = simulate(ctrl, sc.x0, sc.max_steps, sc.tol, "stop")
        cert.x0 = sc.x0.copy()
        cert.x0_in_set = bool(ss.contains(sc.x0[None, :])[0])
        cert.x0_J = cl.J if cl.status == "ok" else None
        cert.x0_VN = cl.open_loop_value
        if applies and cl.open_loop_value is not None:
            cert.x0_bound = cl.open_loop_value / alpha
    return cert
