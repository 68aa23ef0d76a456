"""The resumable SQLite store of a sweep (WAL mode, one commit per task, keyed by content hashes)."""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import sqlite3
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from chmpc._validation import Summary
from chmpc.errors import ChmpcError, ConfigurationError
from chmpc.studies.records import PointResult, TaskRecord

__all__ = [
    "FORMAT",
    "KEY_SCHEMA",
    "SCHEMA",
    "parquet_available",
    "StoreError",
    "COLUMNS",
    "RESULT_COLUMNS",
    "StoreSummary",
    "ResultStore",
    "lock_path",
    "worker_id",
    "append_trace",
]

FORMAT = "chmpc-sweep-store"
SCHEMA = "4"

#: The schema that enters every point's key (``chmpc.studies.plan``).  It stays "3" through
#: schema 4, which only added columns: an upgraded store keeps its keys and resumes.
KEY_SCHEMA = "3"

#: Older schemas this chmpc upgrades in place: "3" lacks the per-inequality and state-entry
#: columns (schema 4), which its finished points keep as NULL.
_UPGRADES = {"3": "4"}
_SQLITE_HEADER = b"SQLite format 3\x00"


class StoreError(ChmpcError):
    """A results store cannot be used: not SQLite, corrupt, foreign, or another sweep's."""


_SQL_TYPES = {int: "INTEGER", float: "REAL", str: "TEXT", bool: "INTEGER"}


def _columns() -> list[tuple[str, str, type]]:
    hints = get_type_hints(PointResult)
    out = []
    for f in fields(PointResult):
        t = hints[f.name]
        base = next(
            (k for k in (bool, int, float, str) if t is k or k in getattr(t, "__args__", ())), str
        )
        if f.name == "x0":
            base = str
        out.append((f.name, _SQL_TYPES[base], base))
    return out


COLUMNS = _columns()
RESULT_COLUMNS = tuple(c for c, _, _ in COLUMNS)


def _to_sql(value: Any, kind: type) -> Any:
    if value is None:
        return None
    if kind is bool:
        return int(bool(value))
    if kind is float:
        v = float(value)
        return None if math.isnan(v) else v
    if kind is int:
        return int(value)
    if isinstance(value, (tuple, list)):
        return json.dumps([float(v) for v in value])
    return str(value)


def _from_sql(name: str, value: Any, kind: type) -> Any:
    if value is None:
        return None
    if name == "x0":
        return tuple(json.loads(value))
    if kind is bool:
        return bool(value)
    return value


def _canonical(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)


@dataclass
class StoreSummary:
    """What ``chmpc results DB`` prints.

    Attributes
    ----------
    path : str
    meta : dict
        The ``meta`` table.
    points_total : int or None
        Points of the sweep (from ``meta``).
    points_done : int
    status_counts : dict
    settings : list of dict
        Per ``(N, M, gamma)``: points, counts per status, mean J over converged loops, mean
        J over the loops that were not stopped by a failure (``J_mean_run``: status ``ok`` or
        ``max_steps``; with a persistent disturbance few loops converge),
        ``loops`` (points with a closed loop), ``safe`` (of those, the loops that ran to the
        end, status ``ok`` or ``max_steps``, with every true state satisfying every barrier
        and state polytope: a loop stopped by a failed solve is not counted as safe, as what
        its plant does next is unknown), ``safe_states`` (the loops whose states, as far as
        they ran, are safe) and ``safe_fraction = safe / loops``, smallest barrier value,
        largest betas; ``J_mean_common`` where ``common_converged`` is set.
    runs : list of dict
    compute_seconds : float
        Sum of the per-point compute times.
    solves : int
    common_converged : int or None
        Set when the settings converged from different starts (their mean J are over
        different subsets): how many starts converged in every setting with a mean J; each
        such setting's ``J_mean_common`` is the mean J over those.  ``None``: the same starts
        everywhere.
    """

    path: str
    meta: dict[str, str]
    points_total: int | None
    points_done: int
    status_counts: dict[str, int]
    settings: list[dict[str, Any]]
    runs: list[dict[str, Any]] = field(default_factory=list)
    compute_seconds: float = 0.0
    solves: int = 0
    common_converged: int | None = None

    def __repr__(self) -> str:
        """One line: the store, its sweep and how many points are done."""
        return (
            f"StoreSummary(path={self.path!r}, sweep={self.meta.get('name')!r},"
            f" points_done={self.points_done}, points_total={self.points_total},"
            f" settings={len(self.settings)})"
        )

    def summary(self) -> Summary:
        """The text ``chmpc results`` prints (:meth:`format`)."""
        return Summary(self.format())

    def plot(self, quantity: str = "J_mean", ax: Any = None) -> Any:
        """``quantity`` against M, one line per N (and gamma).

        See :func:`chmpc.reports.plotting.plot_sweep_summary`.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_sweep_summary

        return plot_sweep_summary(self, quantity, ax)

    def to_pandas(self) -> Any:
        """One row per ``(N, M, gamma)``: see :func:`chmpc.reports.frames.summary_frame` (pandas)."""
        from chmpc.reports.frames import summary_frame

        return summary_frame(self)

    to_dataframe = to_pandas

    def format(self) -> str:
        """Human-readable text."""

        def f(v, spec=".6g"):
            return "-" if v is None else format(v, spec)

        m = self.meta
        total = "?" if self.points_total is None else str(self.points_total)
        lines = [
            f"store {self.path}: sweep {m.get('name', '?')!r} on scenario {m.get('scenario', '?')!r}"
            f" (spec hash {m.get('spec_hash', '?')[:12]})",
            f"  {self.points_done} of {total} points done"
            + (
                " (complete)"
                if self.points_total is not None and self.points_done >= self.points_total
                else " (rerun the sweep to resume)"
                if self.points_total is not None
                else ""
            ),
            "  status: "
            + (", ".join(f"{k} {v}" for k, v in sorted(self.status_counts.items())) or "-"),
            f"  {len(self.runs)} run(s); {self.solves} QP solves; {self.compute_seconds:.2f} s of"
            " compute in the workers",
        ]
        if self.settings:
            lines.append(
                f"  {'N':>4s} {'M':>4s} {'gamma':>6s} {'points':>7s} {'ok':>6s} {'infeas':>6s}"
                f" {'maxst':>6s} {'mean J (ok)':>12s} {'mean J (run)':>12s} {'safe':>6s}"
                f" {'min h':>10s} {'cert beta':>10s}"
                f" {'state beta':>10s} {'thm1 ok':>7s} {'post ok':>7s}"
            )
            for s in self.settings:
                lines.append(
                    f"  {s['N']:4d} {s['M']:4d} {f(s['gamma'], '6.3g'):>6s} {s['points']:7d}"
                    f" {s['ok']:6d} {s['infeasible']:6d} {s['max_steps']:6d}"
                    f" {f(s['J_mean'], '12.6g'):>12s} {f(s['J_mean_run'], '12.6g'):>12s}"
                    f" {f(s['safe_fraction'], '6.3f'):>6s} {f(s['min_barrier'], '10.4g'):>10s}"
                    f" {f(s['cert_beta_max'], '10.4g'):>10s} {f(s['state_beta_max'], '10.4g'):>10s}"
                    f" {f(s['theorem1_certified'], 'd'):>7s} {f(s['post_certified'], 'd'):>7s}"
                    + (
                        f" {f(s['J_mean_common'], '12.6g'):>12s}"
                        if self.common_converged is not None
                        else ""
                    )
                )
            if self.common_converged is not None:
                lines[-len(self.settings) - 1] += f" {'J (common)':>12s}"
                lines.append(
                    "  note: the settings converged from different starts, so 'mean J (ok)'"
                    " compares different subsets; "
                    + (
                        f"'J (common)' is the mean over the {self.common_converged} start(s)"
                        " that converged in every setting with a mean J"
                        if self.common_converged
                        else "no start converged in every setting with a mean J (no common mean)"
                    )
                )
        return "\n".join(lines) + "\n"


def _common_converged(groups: dict[tuple, list], settings: list[dict[str, Any]]) -> int | None:
    """Where the settings' mean J are over different converged starts: the common ones.

    A start is its ``(x0, seed)``.  When two settings' converged starts differ, their mean J
    compare different subsets; then each setting gets ``J_mean_common``, the mean J over the
    starts that converged in every setting with a mean J, and the count of those starts is
    returned (``None``: every mean is over the same starts, nothing to say).
    """
    conv = [
        {(tuple(r.x0), r.seed): r.J for r in rs if r.status == "ok" and r.J is not None}
        for _, rs in sorted(
            groups.items(),
            key=lambda kv: (kv[0][0], kv[0][1], -1.0 if kv[0][2] is None else kv[0][2]),
        )
    ]
    means = [c for c in conv if c]  # the settings with a mean J at all
    if len(means) < 2 or all(c.keys() == means[0].keys() for c in means):
        return None
    shared = set.intersection(*(set(c) for c in means))
    for s, c in zip(settings, conv, strict=True):
        s["J_mean_common"] = sum(c[k] for k in shared) / len(shared) if shared and c else None
    return len(shared)


class ResultStore:
    """A sweep's results in one SQLite file.

    Use :meth:`open` (for a sweep: creates the file or checks that it belongs to the sweep)
    or :meth:`open_existing` (to read any chmpc store).

    Parameters
    ----------
    path : str or Path
        The file, or ``":memory:"`` for a store that lives only in this process.
    """

    def __init__(self, path: str | Path, _conn: sqlite3.Connection, _lock: Any = None):
        self.path = str(path)
        self._conn = _conn
        self._lock = _lock

    # -- opening ----------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        path: str | Path,
        spec_hash: str,
        meta: dict[str, Any] | None = None,
        wait: float | None = 0.0,
        on_wait: Any = None,
    ) -> ResultStore:
        """Open the store of a sweep for writing, creating it if the file does not exist.

        A store has one writer at a time: this takes the store's writer lock (the file
        ``<path>.lock`` beside it, an OS file lock that is released when the process ends,
        however it ends) before it reads or creates anything, and holds it until
        :meth:`close`.  Readers (:meth:`open_existing`) need no lock.

        Parameters
        ----------
        path : str or Path
        spec_hash : str
            The sweep's hash (:attr:`chmpc.studies.SweepPlan.spec_hash`).
        meta : dict, optional
            Written to the ``meta`` table of a new store.
        wait : float or None
            Seconds to wait for another writer to finish: ``0`` (default) fails at once,
            ``None`` waits as long as it takes.
        on_wait : callable, optional
            Called with the lock file's path once, if the store is locked and this waits.

        Raises
        ------
        StoreError
            If another process is writing to the store (and ``wait`` ran out), the file is
            not an SQLite database, is corrupt, is an SQLite database but not a chmpc store,
            or is the store of another sweep (the message names the file).
        """
        lock = _writer_lock(path, wait, on_wait)
        try:
            conn = cls._connect(path, create=True)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
        store = cls(path, conn, lock)
        try:
            store._open_for(spec_hash, meta or {})
        except BaseException:
            store.close()
            raise
        return store

    def _open_for(self, spec_hash: str, meta: dict[str, Any]) -> None:
        """Create the tables of a new store, or check that the store is this sweep's."""
        path = self.path
        store = self
        tables = store._tables()
        if "meta" not in tables:
            if tables:
                raise StoreError(
                    f"{path}: an SQLite database but not a chmpc results store (it has tables"
                    f" {', '.join(sorted(tables))} and no meta table); use another --db file"
                )
            if store._create(spec_hash, meta):
                return
        store._check_format()
        have = store.meta().get("spec_hash")
        if have != spec_hash:
            raise StoreError(
                f"{path}: holds the results of another sweep (spec hash {str(have)[:12]},"
                f" this sweep {spec_hash[:12]}); use another --db file or delete this one"
            )

    @classmethod
    def open_existing(cls, path: str | Path) -> ResultStore:
        """Open an existing chmpc store for reading (any sweep).

        Raises
        ------
        StoreError
            If the file is missing, not SQLite, corrupt or not a chmpc store.
        """
        if str(path) != ":memory:" and not Path(path).is_file():
            raise StoreError(f"{path}: no such results store")
        conn = cls._connect(path, create=False)
        store = cls(path, conn)
        if "meta" not in store._tables():
            store.close()
            raise StoreError(
                f"{path}: an SQLite database but not a chmpc results store (no meta table)"
            )
        store._check_format()
        return store

    @staticmethod
    def _connect(path: str | Path, create: bool) -> sqlite3.Connection:
        spath = str(path)
        if spath != ":memory:":
            p = Path(spath)
            if p.is_dir():
                raise StoreError(f"{spath}: is a folder, not a results store")
            if p.exists() and p.stat().st_size > 0:
                with p.open("rb") as fh:
                    head = fh.read(16)
                if head != _SQLITE_HEADER:
                    raise StoreError(
                        f"{spath}: not a chmpc results store (not an SQLite database file)"
                    )
            elif create:
                p.parent.mkdir(parents=True, exist_ok=True)
        if not create and spath != ":memory:" and not _writable(Path(spath)):
            return _connect_read_only(Path(spath))
        try:
            conn = sqlite3.connect(spath, timeout=60.0, isolation_level=None)
            row = conn.execute("PRAGMA quick_check").fetchone()
            if row is None or row[0] != "ok":
                conn.close()
                raise StoreError(
                    f"{spath}: the SQLite database is corrupt (quick_check: {row and row[0]})"
                )
            if spath != ":memory:":
                mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if str(mode).lower() != "wal":  # pragma: no cover - e.g. some network file systems
                    conn.close()
                    raise StoreError(f"{spath}: cannot switch the database to WAL mode ({mode})")
            conn.execute("PRAGMA synchronous=NORMAL")
        except sqlite3.DatabaseError as exc:
            raise StoreError(
                f"{spath}: corrupt or unreadable SQLite database ({exc}); not a usable results store"
            ) from None
        return conn

    def _tables(self) -> set[str]:
        try:
            rows = self._conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table'"
            ).fetchall()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: corrupt SQLite database ({exc})") from None
        return {r[0] for r in rows if not r[0].startswith("sqlite_")}

    def _check_format(self) -> None:
        meta = self.meta()
        if meta.get("format") != FORMAT:
            self.close()
            raise StoreError(
                f"{self.path}: an SQLite database with a meta table but not a chmpc results store"
                f" (format {meta.get('format')!r})"
            )
        if meta.get("schema") in _UPGRADES:
            self._upgrade(meta["schema"])
            meta = self.meta()
        if meta.get("schema") != SCHEMA:
            self.close()
            raise StoreError(
                f"{self.path}: results store schema {meta.get('schema')!r}, this chmpc reads {SCHEMA!r}"
            )
        missing = {"results", "timings", "tasks", "runs"} - self._tables()
        if missing:
            self.close()
            raise StoreError(
                f"{self.path}: corrupt results store (missing tables {sorted(missing)})"
            )

    def _upgrade(self, old: str) -> None:
        """Add the columns a newer schema has (NULL for the finished points), in one transaction."""
        c = self._conn
        try:
            c.execute("BEGIN IMMEDIATE")
            have = {r[1] for r in c.execute("PRAGMA table_info(results)").fetchall()}
            for name, sqltype, _ in COLUMNS:
                if name not in have:
                    c.execute(f"ALTER TABLE results ADD COLUMN {name} {sqltype}")
            c.execute(
                "UPDATE meta SET value = ? WHERE key = 'schema' AND value = ?",
                (_UPGRADES[old], old),
            )
            c.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            if c.in_transaction:
                c.execute("ROLLBACK")
            self.close()
            raise StoreError(
                f"{self.path}: cannot upgrade the results store from schema {old!r} ({exc})"
            ) from None

    def _create(self, spec_hash: str, meta: dict[str, Any]) -> bool:
        """Create the tables in one transaction; ``False`` if a store appeared meanwhile.

        (With the writer lock nothing else creates it; the check inside the transaction
        keeps a process that writes without the lock from failing with "table meta already
        exists".)
        """
        from chmpc._version import __version__

        cols = ",\n  ".join(
            f"{name} {sqltype}" + (" PRIMARY KEY" if name == "key" else "")
            for name, sqltype, _ in COLUMNS
        )
        c = self._conn
        c.execute("BEGIN IMMEDIATE")
        try:
            if self._tables():
                c.execute("ROLLBACK")
                return False
            c.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            c.execute(f"CREATE TABLE results (\n  {cols}\n)")
            c.execute("CREATE INDEX results_idx ON results (idx)")
            c.execute(
                "CREATE TABLE timings (key TEXT PRIMARY KEY, run INTEGER, task INTEGER,"
                " worker TEXT, seconds REAL, solve_seconds REAL)"
            )
            c.execute(
                "CREATE TABLE tasks (run INTEGER, task INTEGER, worker TEXT, points INTEGER,"
                " compute_seconds REAL, build_seconds REAL, started REAL, finished REAL,"
                " received REAL, PRIMARY KEY (run, task))"
            )
            c.execute(
                "CREATE TABLE runs (run INTEGER PRIMARY KEY AUTOINCREMENT, started REAL,"
                " finished REAL, executor TEXT, workers INTEGER, chunk INTEGER, pending INTEGER,"
                " computed INTEGER, host TEXT, status TEXT)"
            )
            doc = {
                "format": FORMAT,
                "schema": SCHEMA,
                "spec_hash": spec_hash,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "chmpc_version": __version__,
            }
            for k, v in meta.items():
                doc.setdefault(k, v if isinstance(v, str) else _canonical(v))
            c.executemany("INSERT INTO meta VALUES (?, ?)", sorted(doc.items()))
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise
        return True

    # -- writing ----------------------------------------------------------------------------
    def start_run(self, executor: str, workers: int, chunk: int, pending: int) -> int:
        """Record the start of a run; return its id."""
        cur = self._conn.execute(
            "INSERT INTO runs (started, executor, workers, chunk, pending, computed, host, status)"
            " VALUES (?, ?, ?, ?, ?, 0, ?, 'running')",
            (time.time(), executor, workers, chunk, pending, socket.gethostname()),
        )
        return int(cur.lastrowid)

    def finish_run(self, run: int, status: str) -> None:
        """Record the end of a run (``status``: ``"complete"`` or ``"interrupted"``).

        A task transaction that an interrupt left open is rolled back first, so that the run's
        end is committed (this statement runs in autocommit mode).
        """
        if self._conn.in_transaction:
            self._conn.execute("ROLLBACK")
        self._conn.execute(
            "UPDATE runs SET finished = ?, status = ?,"
            " computed = (SELECT COUNT(*) FROM timings WHERE timings.run = runs.run) WHERE run = ?",
            (time.time(), status, run),
        )

    def add_task(self, record: TaskRecord, run: int, task: int) -> int:
        """Commit one finished task (its results, timings and task record) in one transaction.

        Returns
        -------
        int
            The number of new result rows (a key that is already stored is left as it is).
        """
        c = self._conn
        names = ", ".join(RESULT_COLUMNS)
        marks = ", ".join("?" * len(RESULT_COLUMNS))
        rows = [
            tuple(_to_sql(getattr(r, name), kind) for name, _, kind in COLUMNS)
            for r in record.results
        ]
        try:  # BEGIN inside: a Ctrl-C right after it must not leave the transaction open
            c.execute("BEGIN IMMEDIATE")
            before = c.total_changes
            c.executemany(f"INSERT OR IGNORE INTO results ({names}) VALUES ({marks})", rows)
            new = c.total_changes - before
            c.executemany(
                "INSERT OR IGNORE INTO timings VALUES (?, ?, ?, ?, ?, ?)",
                [
                    (t.key, run, task, record.worker, t.seconds, t.solve_seconds)
                    for t in record.timings
                ],
            )
            c.execute(
                "INSERT OR REPLACE INTO tasks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run,
                    task,
                    record.worker,
                    len(record.results),
                    record.compute_seconds,
                    record.build_seconds,
                    record.started,
                    record.finished,
                    time.time(),
                ),
            )
            c.execute("COMMIT")
        except BaseException:
            if c.in_transaction:
                c.execute("ROLLBACK")
            raise
        return new

    # -- reading ----------------------------------------------------------------------------
    def meta(self) -> dict[str, str]:
        """The ``meta`` table as a dict."""
        try:
            return dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: corrupt results store ({exc})") from None

    def done_keys(self) -> set[str]:
        """Keys of every stored result."""
        return {r[0] for r in self._conn.execute("SELECT key FROM results")}

    def count(self) -> int:
        """Number of stored results."""
        return int(self._conn.execute("SELECT COUNT(*) FROM results").fetchone()[0])

    def rows(self) -> list[tuple]:
        """Every result row as stored, ordered by key (for comparing stores)."""
        names = ", ".join(RESULT_COLUMNS)
        return self._conn.execute(f"SELECT {names} FROM results ORDER BY key").fetchall()

    def results(self) -> list[PointResult]:
        """Every result, in the sweep's order."""
        names = ", ".join(RESULT_COLUMNS)
        out = []
        for row in self._conn.execute(f"SELECT {names} FROM results ORDER BY idx, key"):
            out.append(
                PointResult(
                    **{
                        name: _from_sql(name, v, kind)
                        for (name, _, kind), v in zip(COLUMNS, row, strict=True)
                    }
                )
            )
        return out

    def timings(self) -> list[dict[str, Any]]:
        """The ``timings`` table (one dict per point)."""
        cur = self._conn.execute(
            "SELECT key, run, task, worker, seconds, solve_seconds FROM timings ORDER BY run, task, key"
        )
        cols = [d[0] for d in cur.description]
        return [dict(zip(cols, r, strict=True)) for r in cur]

    def tasks(self) -> list[dict[str, Any]]:
        """The ``tasks`` table."""
        cur = self._conn.execute("SELECT * FROM tasks ORDER BY run, task")
        cols = [d[0] for d in cur.description]
        return [dict(zip(cols, r, strict=True)) for r in cur]

    def runs(self) -> list[dict[str, Any]]:
        """The ``runs`` table."""
        cur = self._conn.execute("SELECT * FROM runs ORDER BY run")
        cols = [d[0] for d in cur.description]
        return [dict(zip(cols, r, strict=True)) for r in cur]

    def state_names(self, n: int) -> list[str]:
        """State names from ``meta`` (``x1 .. xn`` if absent)."""
        try:
            names = json.loads(self.meta().get("state_names", "null"))
        except json.JSONDecodeError:
            names = None
        if not isinstance(names, list) or len(names) != n:
            names = [f"x{i + 1}" for i in range(n)]
        return [str(v) for v in names]

    def summary(self) -> StoreSummary:
        """Counts per status and per setting, runs and compute time."""
        meta = self.meta()
        try:
            total = int(meta["points"]) if "points" in meta else None
        except ValueError:
            total = None
        res = self.results()
        counts: dict[str, int] = {}
        groups: dict[tuple, list[PointResult]] = {}
        for r in res:
            s = r.status or "state values only"
            counts[s] = counts.get(s, 0) + 1
            groups.setdefault((r.N, r.M, r.gamma), []).append(r)
        settings = []
        for (N, M, g), rs in sorted(
            groups.items(),
            key=lambda kv: (kv[0][0], kv[0][1], -1.0 if kv[0][2] is None else kv[0][2]),
        ):
            ok = [r.J for r in rs if r.status == "ok" and r.J is not None]
            run = [r.J for r in rs if r.status in ("ok", "max_steps") and r.J is not None]
            loops = [r for r in rs if r.safe is not None]
            safe = sum(bool(r.safe) and r.status in ("ok", "max_steps") for r in loops)
            mb = [r.min_barrier for r in rs if r.min_barrier is not None]
            cb = [r.cert_beta for r in rs if r.cert_beta is not None]
            sb = [r.state_beta for r in rs if r.state_beta is not None]
            settings.append(
                {
                    "N": N,
                    "M": M,
                    "gamma": g,
                    "points": len(rs),
                    "ok": sum(r.status == "ok" for r in rs),
                    "infeasible": sum(r.status == "infeasible" for r in rs),
                    "solver_failed": sum(r.status == "solver_failed" for r in rs),
                    "max_steps": sum(r.status == "max_steps" for r in rs),
                    "J_mean": sum(ok) / len(ok) if ok else None,
                    "J_mean_run": sum(run) / len(run) if run else None,
                    "loops": len(loops),
                    "safe": safe,
                    "safe_states": sum(bool(r.safe) for r in loops),
                    "safe_fraction": safe / len(loops) if loops else None,
                    "min_barrier": min(mb) if mb else None,
                    "cert_beta_max": max(cb) if cb else None,
                    "state_beta_max": max(sb) if sb else None,
                    # points whose certificate applies (None: no certificate was computed)
                    "theorem1_certified": sum(bool(r.cert_theorem_applies) for r in rs)
                    if any(r.cert_theorem_applies is not None for r in rs)
                    else None,
                    "post_certified": sum(r.post_bound is not None for r in rs)
                    if any(r.cert_samples is not None for r in rs)
                    else None,
                }
            )
        common = _common_converged(groups, settings)
        secs = self._conn.execute("SELECT COALESCE(SUM(seconds), 0) FROM timings").fetchone()[0]
        return StoreSummary(
            self.path,
            meta,
            total,
            len(res),
            counts,
            settings,
            self.runs(),
            float(secs),
            sum(r.solves for r in res),
            common,
        )

    def plot(self, quantity: str = "J_mean", ax: Any = None) -> Any:
        """The summary's figure: ``quantity`` against M per N (:meth:`StoreSummary.plot`)."""
        return self.summary().plot(quantity, ax)

    def to_pandas(self) -> Any:
        """Every result, one row per point: see :func:`chmpc.reports.frames.store_frame` (pandas)."""
        from chmpc.reports.frames import store_frame

        return store_frame(self)

    to_dataframe = to_pandas

    # -- export -----------------------------------------------------------------------------
    def table(self) -> tuple[list[str], list[list[Any]]]:
        """The results as ``(header, rows)``: one row per point, ``x0`` one column per state."""
        res = self.results()
        return results_table(res, self.state_names(len(res[0].x0) if res else 0))

    def export_csv(self, path: str | Path) -> Path:
        """Write the results (``x0`` as one column per state, sweep order) to a CSV file."""
        header, rows = self.table()
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(["" if v is None else v for v in row] for row in rows)
        return p

    def export_parquet(self, path: str | Path) -> Path:
        """Write the results to a Parquet file (needs pandas and pyarrow).

        Raises
        ------
        ConfigurationError
            If pandas or pyarrow is not installed.
        """
        try:
            import pandas as pd
            import pyarrow  # noqa: F401
        except ImportError:
            raise ConfigurationError(
                "--parquet: needs pandas and pyarrow (pip install pandas pyarrow)"
            ) from None
        header, rows = self.table()
        df = pd.DataFrame(rows, columns=header)
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        df.to_parquet(p, index=False)
        return p

    def close(self) -> None:
        """Close the connection and release the writer lock (committed tasks are on disk)."""
        try:
            self._conn.close()
        except sqlite3.Error:  # pragma: no cover
            pass
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def lock_path(path: str | Path) -> Path:
    """The writer lock of the store ``path``: ``<path>.lock`` beside it."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def _writer_lock(path: str | Path, wait: float | None, on_wait: Any = None) -> Any:
    """Take the writer lock of the store ``path`` (none for ``":memory:"``), or raise."""
    if str(path) == ":memory:":
        return None
    from filelock import FileLock, Timeout

    p = Path(path)
    if p.is_dir():
        raise StoreError(f"{path}: is a folder, not a results store")
    lp = lock_path(p)
    try:
        lp.parent.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(lp))
        try:
            lock.acquire(timeout=0)
            return lock
        except Timeout:
            if wait is not None and wait <= 0:
                raise StoreError(
                    f"{path}: another process is writing to this store (one writer at a"
                    f" time; lock {lp}); let it finish, or wait for it (chmpc sweep --wait)"
                ) from None
        if on_wait is not None:
            on_wait(lp)
        try:
            lock.acquire(timeout=-1 if wait is None else wait)
        except Timeout:
            raise StoreError(
                f"{path}: another process is still writing to this store after {wait:g} s of"
                f" waiting (lock {lp})"
            ) from None
        return lock
    except OSError as exc:
        raise StoreError(
            f"{path}: cannot take the store's writer lock {lp} ({exc.strerror or exc})"
        ) from None


def worker_id() -> str:
    """``pid@host`` of this process."""
    return f"{os.getpid()}@{socket.gethostname()}"


def append_trace(path: str | Path, key: str) -> None:
    """Append a computed point's key to a trace file (a test hook: ``CHMPC_SWEEP_TRACE``).

    The kill-and-resume tests read it to check that no point was computed twice.
    """
    with open(path, "a") as fh:
        fh.write(key + "\n")


def parquet_available() -> bool:
    """Whether pandas and pyarrow can be imported (what ``export_parquet`` needs)."""
    try:
        import pandas  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _writable(path: Path) -> bool:
    """Whether the store and its folder can be written (not on a read-only file system)."""
    return os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)


def results_table(res: list[PointResult], names: list[str]) -> tuple[list[str], list[list[Any]]]:
    """Point results as ``(header, rows)``: the columns of ``export_csv``, ``x0`` one per state.

    Parameters
    ----------
    res : list of PointResult
    names : list of str
        The state names (``x0_<name>`` columns).
    """
    header = [c for c in RESULT_COLUMNS if c != "x0"]
    pos = header.index("gamma") + 1
    header = header[:pos] + [f"x0_{s}" for s in names] + header[pos:]
    rows = []
    for r in res:
        d = r.to_dict()
        x0 = d.pop("x0")
        vals = [d[c] for c in RESULT_COLUMNS if c != "x0"]
        rows.append(vals[:pos] + list(x0) + vals[pos:])
    return header, rows


def _connect_read_only(path: Path) -> sqlite3.Connection:
    """A read-only connection to a store that cannot be written (a read-only file system).

    A WAL database needs its ``-shm`` file to be written even to read, so the file is opened
    as immutable (``?immutable=1``): every committed row is read, nothing is written.
    """
    from urllib.parse import quote

    wal = path.with_name(path.name + "-wal")
    if wal.exists() and wal.stat().st_size > 0:  # rows a killed writer left in its log
        raise StoreError(
            f"{path}: its write-ahead log {wal.name} holds rows that a read-only file system"
            " cannot merge into the store; copy both files somewhere writable and read the copy"
        )
    uri = f"file:{quote(str(path.resolve()))}?mode=ro&immutable=1"
    try:
        conn = sqlite3.connect(uri, uri=True, timeout=60.0, isolation_level=None)
        row = conn.execute("PRAGMA quick_check").fetchone()
    except sqlite3.DatabaseError as exc:
        raise StoreError(
            f"{path}: cannot read the store on a read-only file system ({exc})"
        ) from None
    if row is None or row[0] != "ok":
        conn.close()
        raise StoreError(f"{path}: the SQLite database is corrupt (quick_check: {row and row[0]})")
    return conn
