"""Running a sweep: skip what the store has, run the rest, commit each task as it arrives."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from chmpc._validation import Summary, short_number
from chmpc.errors import ConfigurationError
from chmpc.studies.executors import _executor, check_executor_args
from chmpc.studies.plan import SweepPlan, default_chunk, default_workers, make_tasks, plan_sweep
from chmpc.studies.records import PointResult
from chmpc.studies.spec import SweepSpec
from chmpc.studies.store import ResultStore
from chmpc.studies.worker import _TRACE_ENV

__all__ = ["SweepInterrupted", "SweepReport", "run_sweep", "results_by_key"]


class SweepInterrupted(KeyboardInterrupt):
    """Raised by :func:`run_sweep` on Ctrl-C, after the store recorded what had arrived.

    Attributes
    ----------
    report : SweepReport
        What the run did until it was interrupted.
    """

    def __init__(self, report: SweepReport | None = None):
        super().__init__("sweep interrupted")
        self.report = report


@dataclass
class SweepReport:
    """What a run of :func:`run_sweep` did.

    Attributes
    ----------
    name : str
    db : str
        The store (``":memory:"`` without ``--db``).
    executor : str
    workers, chunk, tasks : int
    points_total : int
        Points of the sweep.
    points_done_before : int
        Already in the store (skipped: resume).
    points_computed : int
        Computed and committed by this run.
    skipped_pairs : list of (int, int)
        ``(N, M)`` pairs left out because ``M > N``.
    status_counts : dict
        Of the points computed in this run.
    closed_loops, solves : int
        Computed in this run.
    seconds : float
        Wall time of the run (start-up included).
    startup_seconds : float
        Starting the workers.
    loop_seconds : float
        From the first submitted task to the last committed one.
    compute_seconds : float
        Sum of the tasks' wall times inside the workers.
    overhead_per_task : float or None
        ``(loop_seconds * workers - compute_seconds) / tasks``: scheduling, transfer, commits
        and idle workers, per task.
    overhead_fraction : float or None
        ``overhead_per_task`` over the mean task time.
    interrupted : bool
    results : list of PointResult
        All results in sweep order (with ``keep_results=True``).
    duplicates : int
        Points left out because an earlier point of the sweep has the same key.
    executor_note : str
        Why the default ran serially or on a pool (empty for ``--workers`` or ``--dask``).
    state_names : list of str
        The scenario's state names (the ``x0_<name>`` columns of :meth:`to_pandas`).
    """

    name: str
    db: str
    executor: str
    workers: int
    chunk: int
    tasks: int
    points_total: int
    points_done_before: int
    points_computed: int
    skipped_pairs: list[tuple[int, int]]
    status_counts: dict[str, int]
    closed_loops: int
    solves: int
    seconds: float
    startup_seconds: float
    loop_seconds: float
    compute_seconds: float
    overhead_per_task: float | None
    overhead_fraction: float | None
    interrupted: bool = False
    results: list[PointResult] = field(default_factory=list)
    duplicates: int = 0
    executor_note: str = ""
    state_names: list[str] = field(default_factory=list)

    @property
    def closed_loops_per_second(self) -> float | None:
        """Closed loops per second of ``loop_seconds``."""
        return self.closed_loops / self.loop_seconds if self.loop_seconds > 0 else None

    @property
    def solves_per_second(self) -> float | None:
        """QP solves per second of ``loop_seconds``."""
        return self.solves / self.loop_seconds if self.loop_seconds > 0 else None

    def __repr__(self) -> str:
        """One line: the points, what this run computed, and where (``results`` stay in the field)."""
        return (
            f"SweepReport(name={self.name!r}, points={self.points_total},"
            f" already_stored={self.points_done_before}, computed={self.points_computed},"
            f" executor={self.executor!r}, seconds={short_number(self.seconds)}, db={self.db!r})"
        )

    def to_pandas(self) -> Any:
        """Every result of the sweep as a DataFrame, one row per point (needs pandas).

        The rows are read from the store ``db``, so points stored by earlier runs are there
        too; an in-memory sweep (``db=None``) has them only with ``keep_results=True``.
        """
        from chmpc.reports.frames import sweep_frame

        return sweep_frame(self)

    to_dataframe = to_pandas

    def plot(self, quantity: str = "J_mean", ax: Any = None) -> Any:
        """``quantity`` against M, one line per N, over every point of the store ``db``.

        See :meth:`chmpc.studies.store.StoreSummary.plot`; an in-memory sweep has no store
        left to plot (``ConfigurationError``).  Returns the Matplotlib Figure.
        """
        if self.db == ":memory:":
            raise ConfigurationError(
                "SweepReport.plot: an in-memory sweep (db=None) keeps no store to plot; run it"
                " with a db file"
            )
        with ResultStore.open_existing(self.db) as store:
            return store.summary().plot(quantity, ax)

    def summary(self) -> Summary:
        """The text ``chmpc sweep`` prints at the end (:meth:`format`)."""
        return Summary(self.format())

    def format(self) -> str:
        """The short summary printed at the end of ``chmpc sweep``."""
        st = ", ".join(f"{k} {v}" for k, v in sorted(self.status_counts.items())) or "-"
        lines = [
            f"sweep {self.name!r}: {self.points_total} points;"
            f" {self.points_done_before} already in the store, {self.points_computed} computed"
            + (" (interrupted: rerun the same command to resume)" if self.interrupted else ""),
        ]
        if self.tasks == 0 and self.points_total:
            lines.append(
                f"  nothing to compute: all {self.points_total} points are in the store {self.db}"
                " already (this sweep ran into it before; `chmpc results` shows them); to start"
                " afresh, delete the store or write to another one (--db FILE)"
            )
        elif self.tasks == 0:
            lines.append("  nothing to compute: the sweep has no points")
        else:
            lines += [
                f"  {self.executor}, {self.workers} worker(s), {self.tasks} task(s) of <= {self.chunk}"
                f" points; {self.seconds:.2f} s (start-up {self.startup_seconds:.2f} s)",
                f"  status of the computed points: {st}",
            ]
            if self.executor_note:
                lines.insert(-1, f"  {self.executor_note}")
        if self.loop_seconds > 0 and self.points_computed:
            cl = self.closed_loops_per_second or 0.0
            sps = self.solves_per_second or 0.0
            lines.append(
                f"  {self.closed_loops} closed loops ({cl:.1f}/s), {self.solves} QP solves"
                f" ({sps:.0f}/s)"
            )
        if self.overhead_per_task is not None and self.overhead_fraction is not None:
            lines.append(
                f"  per-task overhead {self.overhead_per_task * 1e3:.2f} ms"
                f" ({100 * self.overhead_fraction:.1f}% of the mean task time)"
            )
        if self.skipped_pairs:
            pairs = ", ".join(f"({n}, {m})" for n, m in self.skipped_pairs)
            lines.append(f"  skipped (N, M) with M > N: {pairs}")
        if self.duplicates:
            lines.append(
                f"  left out {self.duplicates} duplicate point(s) (same key as an earlier one)"
            )
        lines.append(f"  store: {self.db}")
        return "\n".join(lines) + "\n"


def run_sweep(
    spec: SweepSpec | SweepPlan,
    db: str | Path | None = None,
    *,
    dask: str | None = None,
    workers: int | None = None,
    chunk: int | None = None,
    progress: bool = True,
    stream: TextIO | None = None,
    keep_results: bool = False,
    dask_processes: bool = True,
    wait: float | None = 0.0,
) -> SweepReport:
    """Run a sweep, committing each finished task to the store; skip what is stored already.

    Parameters
    ----------
    spec : SweepSpec or SweepPlan
    db : str or Path, optional
        The SQLite store (created if missing).  ``None``: an in-memory store (nothing is kept
        after the call except ``results`` with ``keep_results``).
    dask : str, optional
        A scheduler address (``tcp://host:8786``) or ``"local"`` (start a
        ``distributed.LocalCluster``).  Default: a local process pool.
    workers : int, optional
        Process-pool or LocalCluster workers (default: all cores); ``1`` without ``dask`` runs
        serially in this process.
    chunk : int, optional
        Points per task (default :func:`default_chunk`).  Does not change any result.
    progress : bool
        A tqdm progress bar with ETA on ``stream``.
    stream : text file, optional
        Where the progress bar goes (default standard error).
    keep_results : bool
        Return every stored result in ``SweepReport.results``.
    dask_processes : bool
        LocalCluster with worker processes (default) or threads in this process.
    wait : float or None
        A store has one writer at a time: seconds to wait for another process that writes
        to ``db`` (``0``, the default: fail at once; ``None``: wait as long as it takes).
        The counts in the report are taken after the wait, so they are true.

    Returns
    -------
    SweepReport

    Raises
    ------
    StoreError
        If ``db`` is not a chmpc store, belongs to another sweep, or another process is
        writing to it (and ``wait`` ran out).
    SweepInterrupted
        (a ``KeyboardInterrupt``) on Ctrl-C, after committing what had arrived; the store
        records the run as interrupted.
    """
    t_start = time.perf_counter()
    check_executor_args(dask, workers, chunk)  # before anything is written
    plan = spec if isinstance(spec, SweepPlan) else plan_sweep(spec)

    def waiting(lock) -> None:
        (stream or sys.stderr).write(
            f"chmpc: waiting for another process to finish writing {db} (lock {lock})\n"
        )

    store = ResultStore.open(
        ":memory:" if db is None else db, plan.spec_hash, plan.meta(), wait=wait, on_wait=waiting
    )
    try:
        done = store.done_keys()
        pending = [p for p in plan.points if p.key not in done]
        w_guess = 1 if (workers == 1 and not dask) else (workers or default_workers())
        size = chunk if chunk is not None else default_chunk(len(pending), w_guess)
        tasks = make_tasks(pending, size)
        ex = _executor(dask, workers, len(tasks), dask_processes, [len(t) for t in tasks])
        state = _Run(plan, ":memory:" if db is None else str(db), ex, size, tasks, pending)
        state.t_start = t_start
        state.execute(store, progress, stream)
        rep = state.report()
        if keep_results:
            rep.results = store.results()
        return rep
    finally:
        store.close()


class _Run:
    """One run of a sweep: its tasks, the executor, and the tallies of what has arrived."""

    def __init__(self, plan: SweepPlan, db: str, ex, size: int, tasks: list, pending: list):
        self.plan, self.db, self.ex, self.size = plan, db, ex, size
        self.tasks, self.pending = tasks, pending
        self.n_before = len(plan.points) - len(pending)
        self.counts: dict[str, int] = {}
        self.computed = self.closed = self.solves = 0
        self.compute_s = self.startup = self.loop = 0.0
        self.interrupted = False
        self.done_tasks: list[int] = []
        self.t_start = time.perf_counter()

    def payloads(self):
        """``(index, payload)`` of each task, as the workers take them."""
        ref = self.plan.spec.scenario
        trace = os.environ.get(_TRACE_ENV) or None
        for i, t in enumerate(self.tasks):
            yield (
                i,
                {
                    "scenario_doc": ref.doc,
                    "scenario_source": ref.source,
                    "scenario_digest": ref.digest,
                    "points": [(p.key, p.idx, p.params) for p in t],
                    "trace": trace,
                },
            )

    def new_bar(self, show: bool, stream: TextIO | None):
        """The progress bar over the pending points (hidden when ``show`` is false)."""
        from tqdm import tqdm

        return tqdm(
            total=len(self.pending),
            unit="pt",
            desc=self.plan.spec.name,
            file=stream or sys.stderr,
            disable=not show,
            smoothing=0.05,
            mininterval=0.5,
            dynamic_ncols=True,
        )

    def record(self, rec, i: int, store: ResultStore, run) -> None:
        """Commit one finished task and count its results."""
        self.computed += store.add_task(rec, run, i)
        self.done_tasks.append(i)
        self.compute_s += rec.compute_seconds
        for r in rec.results:
            s = r.status or "state values only"
            self.counts[s] = self.counts.get(s, 0) + 1
            self.closed += r.status is not None and r.status != "error"
            self.solves += r.solves

    def execute(self, store: ResultStore, progress: bool, stream: TextIO | None) -> None:
        """Run the tasks, committing each as it arrives; on Ctrl-C raise ``SweepInterrupted``."""
        ex = self.ex
        bar = self.new_bar(
            False, stream
        )  # shown once the workers are up (a failed start prints one line)
        status, run = "interrupted", None
        t1 = time.perf_counter()
        try:
            if self.tasks:
                t0 = time.perf_counter()
                ex.start()
                bar = self.new_bar(progress and bool(self.pending), stream)
                self.startup = time.perf_counter() - t0
                run = store.start_run(ex.name, ex.workers, self.size, len(self.pending))
                t1 = time.perf_counter()
                for i, rec in ex.run(self.payloads()):
                    self.record(rec, i, store, run)
                    bar.update(len(rec.results))
                    bar.set_postfix_str(
                        ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())),
                        refresh=False,
                    )
                self.loop = time.perf_counter() - t1
            status = "complete"
        except KeyboardInterrupt:
            self.interrupted = True
            # the rows the store holds: a Ctrl-C between a task's commit and the count of it
            # printed "9750 computed" for a store of 10,000 rows
            self.computed = store.count() - self.n_before
            self.loop = time.perf_counter() - t1 if run is not None else 0.0
            bar.close()
            ex.close(cancel=True)
            if run is not None:
                store.finish_run(run, "interrupted")
                run = None
            raise SweepInterrupted(self.report()) from None
        finally:
            bar.close()
            ex.close(cancel=status != "complete")
            if run is not None:
                store.finish_run(run, status)

    def report(self) -> SweepReport:
        """The report of what the run did so far (true counts, the executor's overhead)."""
        ex, sp = self.ex, self.plan.spec
        lp = self.loop - getattr(ex, "late_startup", 0.0)  # a pool started after a first task
        over = frac = None
        n_done = len(self.done_tasks)
        if n_done and lp > 0:
            over = max(0.0, lp * ex.workers - self.compute_s) / n_done
            mean = self.compute_s / n_done
            frac = over / mean if mean > 0 else None
        return SweepReport(
            sp.name,
            self.db,
            ex.name,
            ex.workers,
            self.size,
            len(self.tasks),
            len(self.plan.points),
            self.n_before,
            self.computed,
            sp.skipped_pairs(),
            self.counts,
            self.closed,
            self.solves,
            time.perf_counter() - self.t_start,
            self.startup + getattr(ex, "late_startup", 0.0),
            lp,
            self.compute_s,
            over,
            frac,
            self.interrupted,
            duplicates=self.plan.duplicates,
            executor_note=getattr(ex, "note", ""),
            state_names=self.plan.state_names,
        )


def results_by_key(results: Iterable[PointResult]) -> dict[str, PointResult]:
    """Index results by key."""
    return {r.key: r for r in results}
