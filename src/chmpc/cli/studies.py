"""``chmpc sweep``, ``results``, ``certify-set`` and ``map``: studies over many closed loops."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, TextIO

from chmpc.cli.args import (
    finite_float,
    nonneg_int,
    out_path,
    positive_int,
    uncertainty_note,
    write_json,
)

__all__ = ["add_parsers"]


def exec_args(p: argparse.ArgumentParser, db_help: str) -> None:
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on a Dask cluster: a scheduler address (tcp://host:8786) or 'local' to start"
        " a distributed.LocalCluster (default: a local process pool)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help="process-pool or LocalCluster workers (default: all cores; 1 runs serially)",
    )
    p.add_argument(
        "--chunk",
        type=positive_int,
        metavar="K",
        help="points per task (default: about 20 tasks per worker, at most 500 points)",
    )
    p.add_argument("--db", type=out_path, metavar="FILE", help=db_help)
    p.add_argument(
        "--wait",
        action="store_true",
        help="a store has one writer at a time: if another process is writing to the --db"
        " store, wait until it has finished (then resume) instead of stopping with an error",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_parsers(subparsers: Any) -> None:
    """Add ``sweep``, ``results``, ``certify-set`` and ``map`` to ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From ``parser.add_subparsers(...)``.
    """
    _add_sweep(subparsers)
    _add_results(subparsers)
    _add_certify_set(subparsers)
    _add_map(subparsers)


def _add_sweep(subparsers: Any) -> None:
    """``chmpc sweep SPEC``."""
    s = subparsers.add_parser(
        "sweep",
        help="run a sweep spec (TOML) into a resumable SQLite store",
        description="Run every point of a sweep spec (a TOML file naming a scenario, the"
        " grid of N, M and gamma, and the initial states: examples/sweep_paper.toml,"
        " docs/sweeps.md); finished tasks are committed to the store as they arrive, and"
        " rerunning the same command resumes. A small sweep runs serially in this process, a"
        " large one on a process pool (the output says which); --dask runs it on a Dask"
        " cluster. To start afresh, delete the store or give another --db.",
    )
    s.add_argument("spec", metavar="SPEC", help="a sweep spec (.toml), see docs/sweeps.md")
    exec_args(s, "the results store (default: SPEC's file name with .db, in the current folder)")
    s.set_defaults(handler=_cmd_sweep)


def _add_results(subparsers: Any) -> None:
    """``chmpc results DB``."""
    r = subparsers.add_parser(
        "results",
        help="summarise or export a sweep's results store",
        description="Summarise a results store written by chmpc sweep, certify-set --db or map"
        " --db: points done, status counts and, per (N, M, gamma), the converged loops, mean J,"
        " safety and the largest betas (the columns are in docs/sweeps.md). Where settings"
        " converged from different starts, it says so and adds the mean J over the starts"
        " that converged in every setting. --csv and --parquet export one row per point.",
    )
    r.add_argument("db", metavar="DB", help="a results store written by chmpc sweep")
    r.add_argument("--csv", type=out_path, metavar="FILE", help="export the results to CSV")
    r.add_argument(
        "--parquet",
        type=out_path,
        metavar="FILE",
        help="export the results to Parquet (pandas, pyarrow)",
    )
    r.set_defaults(handler=_cmd_results)


def _add_certify_set(subparsers: Any) -> None:
    """``chmpc certify-set SCENARIO`` (sampled estimate, or ``--verified``)."""
    c = subparsers.add_parser(
        "certify-set",
        help="Theorem 1's beta over K samples of the safe set (figure of beta against K)",
        description="Sample K states of the scenario's safe set (the barriers and state"
        " constraints, within a box where the set is unbounded), evaluate Assumption 1 at"
        " each and report beta and alpha over the samples. This is an ESTIMATE for the set,"
        " not a guarantee (a finite sample can miss the worst state); the beta-against-K"
        " figure shows whether it has settled. docs/theory.md says what it means.",
    )
    c.add_argument(
        "scenario", metavar="SCENARIO", help="a scenario file (.toml) or a built-in name"
    )
    c.add_argument("-N", "--horizon", type=positive_int, metavar="N", help="prediction horizon")
    c.add_argument(
        "-M", "--constraint-horizon", type=nonneg_int, metavar="M", help="constraint horizon"
    )
    c.add_argument(
        "-K",
        "--samples",
        type=positive_int,
        default=200,
        metavar="K",
        help="samples (default 200)",
    )
    c.add_argument("--seed", type=nonneg_int, default=0, help="sampling seed (default 0)")
    c.add_argument(
        "--method",
        choices=["hit-and-run", "rejection"],
        default="hit-and-run",
        help="sampler (default hit-and-run)",
    )
    c.add_argument(
        "--coords",
        nargs="+",
        metavar="NAME",
        help="sampled coordinates, names or indices (default all; the others are fixed by --base)",
    )
    c.add_argument(
        "--base",
        type=float,
        nargs="+",
        metavar="X",
        help="values of the fixed coordinates (default 0)",
    )
    c.add_argument(
        "--lower",
        type=float,
        nargs="+",
        metavar="LO",
        help="lower bounds of the sampled coordinates",
    )
    c.add_argument(
        "--upper",
        type=float,
        nargs="+",
        metavar="HI",
        help="upper bounds of the sampled coordinates",
    )
    c.add_argument(
        "--margin", type=float, default=0.0, help="sample where every barrier is >= MARGIN"
    )
    c.add_argument(
        "--default-bound",
        type=float,
        default=1.5,
        metavar="B",
        help="bound |x_i| <= B where the safe set is unbounded and no bound is given (default 1.5)",
    )
    c.add_argument(
        "--verified",
        action="store_true",
        help="a guarantee for every start in the set (linear problems; explicit MPC or branch and bound)"
        " instead of the sampled estimate: -K, --seed and --method are not used, --workers and"
        " --dask spread the rows of Assumption 1",
    )
    c.add_argument(
        "--rtol",
        type=float,
        default=1e-3,
        help="with --verified: stop each row when its bound is within RTOL of the largest entry met",
    )
    c.add_argument(
        "--max-simplices",
        type=positive_int,
        default=20_000,
        metavar="K",
        help="with --verified: the budget of simplices per row (default 20000)",
    )
    c.add_argument(
        "--route",
        choices=["auto", "explicit", "simplices"],
        default="auto",
        help="with --verified: bound each row from the explicit MPC's critical regions"
        " (explicit; rows whose coverage is not proved fall back to branch and bound), by branch"
        " and bound over simplices, or choose by size (auto, the default)",
    )
    c.add_argument("--out", metavar="DIR", help="write certify_set.json, samples.csv and figures")
    c.add_argument(
        "--json", metavar="FILE", help="write the summary as JSON ('-' for standard output)"
    )
    exec_args(c, "keep the per-sample results in this store (and resume from it)")
    c.set_defaults(handler=_cmd_certify_set)


def _add_map(subparsers: Any) -> None:
    """``chmpc map SCENARIO``."""
    m = subparsers.add_parser(
        "map",
        help="feasibility, cost and safety-margin maps over a grid of initial positions",
        description="Run the closed loop from every point of a grid over two state"
        " coordinates (the others from --base), for each (N, M), and map where it stays"
        " feasible, what it costs and its smallest barrier value. Prints one row per (N, M);"
        " --out writes map.csv, map.json and the heat maps. Runs as a sweep (resumable with"
        " --db).",
    )
    m.add_argument(
        "scenario", metavar="SCENARIO", help="a scenario file (.toml) or a built-in name"
    )
    m.add_argument(
        "-N", "--horizon", type=positive_int, nargs="+", metavar="N", help="prediction horizons"
    )
    m.add_argument(
        "-M",
        "--constraint-horizon",
        type=nonneg_int,
        nargs="+",
        metavar="M",
        help="constraint horizons (pairs with M > N are skipped)",
    )
    m.add_argument(
        "--grid",
        type=positive_int,
        nargs="+",
        default=[21],
        metavar="NX",
        help="grid points per axis: NX [NY] (default 21)",
    )
    for flag, which in (("--xlim", "first"), ("--ylim", "second")):
        m.add_argument(
            flag,
            type=finite_float,
            nargs=2,
            default=[-1.5, 1.5],
            metavar=("LO", "HI"),
            help=f"range of the {which} gridded coordinate (default -1.5 1.5)",
        )
    m.add_argument(
        "--coords",
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help="the two gridded coordinates (default the first two states)",
    )
    m.add_argument(
        "--base",
        type=float,
        nargs="+",
        metavar="X",
        help="the full state the grid starts from (the gridded coordinates are replaced; default 0)",
    )
    m.add_argument("--gamma", type=finite_float, help="CBF decay rate of every barrier")
    m.add_argument("--steps", type=positive_int, metavar="T", help="step limit")
    m.add_argument(
        "--out", type=out_path, metavar="DIR", help="write map.csv, map.json and the heat maps"
    )
    m.add_argument(
        "--json",
        type=out_path,
        metavar="FILE",
        help="write the summary as JSON ('-' for standard output)",
    )
    exec_args(m, "keep the results in this store (and resume from it)")
    m.set_defaults(handler=_cmd_map)


def run_kwargs(args) -> dict[str, Any]:
    return {
        "dask": args.dask,
        "workers": args.workers,
        "chunk": args.chunk,
        "progress": not args.no_progress,
        "wait": None if args.wait else 0.0,
    }


def _cmd_sweep(args, out: TextIO, info: TextIO) -> int:
    from chmpc.studies.run import SweepInterrupted, run_sweep
    from chmpc.studies.spec import load_sweep_spec

    spec = load_sweep_spec(args.spec)
    db = args.db or f"{Path(args.spec).stem}.db"
    try:
        rep = run_sweep(spec, db, **run_kwargs(args))
    except SweepInterrupted as exc:
        sys.stderr.write(exc.report.format() if exc.report is not None else "")
        sys.stderr.write(
            f"chmpc: interrupted; every finished task is in {db}: rerun the same command to resume\n"
        )
        return 130
    info.write(rep.format())
    return 0


def _cmd_results(args, out: TextIO, info: TextIO) -> int:
    from chmpc.studies.store import ResultStore, parquet_available

    if args.parquet and not parquet_available():  # before anything is printed
        from chmpc.errors import ConfigurationError

        raise ConfigurationError("--parquet: needs pandas and pyarrow (pip install pandas pyarrow)")
    with ResultStore.open_existing(args.db) as store:
        out.write(store.summary().format())
        if args.csv:
            p = store.export_csv(args.csv)
            out.write(f"  wrote {p}\n")
        if args.parquet:
            p = store.export_parquet(args.parquet)
            out.write(f"  wrote {p}\n")
    return 0


def _cmd_certify_set(args, out: TextIO, info: TextIO) -> int:
    from chmpc.reports.map_figures import write_set_certificate
    from chmpc.studies.scenario_ref import resolve_scenario
    from chmpc.studies.set_certificate import certify_set

    ref = resolve_scenario(args.scenario)
    coords = None if args.coords is None else [int(c) if c.isdigit() else c for c in args.coords]
    base = args.base
    if base is not None and len(base) != ref.scenario.problem.n_x:
        from chmpc.errors import ConfigurationError

        raise ConfigurationError(
            f"--base: expected {ref.scenario.problem.n_x} values (the full state), got {len(base)}"
        )
    the_set = {
        "coords": coords,
        "base": base,
        "lower": args.lower,
        "upper": args.upper,
        "margin": args.margin,
        "default_bound": args.default_bound,
    }
    if args.verified:
        return _verified_set(args, ref, the_set, out, info)
    cert = certify_set(
        ref,
        args.horizon,
        args.constraint_horizon,
        args.samples,
        args.seed,
        method=args.method,
        db=args.db,
        **the_set,
        **run_kwargs(args),
    )
    info.write(cert.format())
    if args.out:
        files = write_set_certificate(
            cert, args.out, ref.scenario.problem.constraints, ref.scenario.state_units
        )
        info.write("  wrote " + ", ".join(str(f) for f in files) + "\n")
    write_json(cert.to_dict(), args.json, out)
    return 0


def _verified_set(args, ref, the_set: dict, out: TextIO, info: TextIO) -> int:
    """``certify-set --verified``: the guarantee over the set (or a witness)."""
    import json

    from chmpc.reports.output import write_text
    from chmpc.studies.verified_set import verify_safe_set

    cert = verify_safe_set(
        ref,
        args.horizon,
        args.constraint_horizon,
        rtol=args.rtol,
        max_simplices=args.max_simplices,
        workers=args.workers or 1,
        dask=args.dask,
        route=args.route,
        **the_set,
    )
    info.write(cert.format())
    if args.out:
        from pathlib import Path

        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "verified_set.json"
        write_text(path, json.dumps(cert.to_dict(), indent=2) + "\n")
        info.write(f"  wrote {path}\n")
    write_json(cert.to_dict(), args.json, out)
    return 0


def _cmd_map(args, out: TextIO, info: TextIO) -> int:
    from chmpc.errors import ConfigurationError
    from chmpc.reports.map_figures import write_map
    from chmpc.studies.maps import feasibility_map
    from chmpc.studies.scenario_ref import resolve_scenario
    from chmpc.studies.summary import map_table

    ref = resolve_scenario(args.scenario)
    if len(args.grid) > 2:
        raise ConfigurationError(f"--grid: expected NX [NY], got {len(args.grid)} numbers")
    nx = args.grid[0]
    ny = args.grid[1] if len(args.grid) > 1 else nx
    coords = (0, 1) if args.coords is None else [int(c) if c.isdigit() else c for c in args.coords]
    fmap = feasibility_map(
        ref,
        args.horizon,
        args.constraint_horizon,
        nx=nx,
        ny=ny,
        xlim=args.xlim,
        ylim=args.ylim,
        coords=coords,
        base=args.base,
        gamma=args.gamma,
        max_steps=args.steps,
        db=args.db,
        **run_kwargs(args),
    )
    doc = fmap.to_dict()
    sc = ref.scenario
    random = any(getattr(sc, k) is not None for k in ("disturbance", "measurement_noise"))
    seed = (0 if sc.seed is None else sc.seed) if random else None  # the map's spec seed is 0
    info.write(map_table(fmap, note=uncertainty_note(sc, used=True, seed=seed)))
    if args.out:
        info.write(f"  writing map.csv, map.json and 3 heat maps (PNG, SVG) to {args.out} ...\n")
        info.flush()
        files = write_map(fmap, args.out, ref.scenario.problem.constraints)
        info.write("  wrote " + ", ".join(str(f) for f in files) + "\n")
    write_json(doc, args.json, out)
    return 0
