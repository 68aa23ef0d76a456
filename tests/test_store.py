"""Tests of the SQLite results store (``chmpc.studies.store``).

Ground truths: the standard library's ``sqlite3`` read directly (WAL mode, one transaction per
task), hand-made foreign and corrupt files, and round trips of hand-written results.
"""

from __future__ import annotations

import csv
import math
import sqlite3
import sys

import pytest

from chmpc.cli.main import main as sweep_main
from chmpc.errors import ChmpcError
from chmpc.studies.records import PointResult, PointTiming, TaskRecord
from chmpc.studies.store import ResultStore, StoreError


def _result(i: int, **kw) -> PointResult:
    base = dict(
        key=f"k{i:03d}",
        idx=i,
        N=10,
        M=3,
        gamma=None if i % 2 else 0.5,
        x0=(0.1 * i, -0.2, 1e-17, 3.0),
        status="ok" if i % 3 else "infeasible",
        converged=bool(i % 3),
        T=i,
        J=1.0 / (i + 1),
        V_N0=None if i % 3 == 0 else 0.5,
        min_barrier=-0.25,
        failure_step=None if i % 3 else 0,
        solves=i + 1,
        cert_beta=float("nan"),  # stored as NULL
        cert_alpha=-math.inf,
        cert_theorem_applies=False,
        state_beta_row=2,
    )
    base.update(kw)
    return PointResult(**base)


def _record(results) -> TaskRecord:
    return TaskRecord(
        list(results),
        [PointTiming(r.key, 0.01, 0.005) for r in results],
        "1@test",
        0.1,
        0.01,
        0.0,
        0.1,
    )


@pytest.fixture
def store_path(tmp_path):
    return tmp_path / "sweep.db"


def test_new_store_is_wal_and_records_meta(store_path):
    with ResultStore.open(store_path, "h" * 64, {"name": "demo", "points": "3"}) as st:
        meta = st.meta()
    assert meta["format"] == "chmpc-sweep-store"
    assert meta["spec_hash"] == "h" * 64
    assert meta["name"] == "demo"
    con = sqlite3.connect(store_path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"meta", "results", "timings", "tasks", "runs"} <= tables
    con.close()


def test_round_trip_and_types(store_path):
    rs = [_result(i) for i in range(6)]
    with ResultStore.open(store_path, "h" * 64) as st:
        run = st.start_run("serial", 1, 3, 6)
        assert st.add_task(_record(rs[:3]), run, 0) == 3
        assert st.add_task(_record(rs[3:]), run, 1) == 3
        # a key that is stored already is left as it is
        assert st.add_task(_record([_result(0, J=99.0)]), run, 2) == 0
        st.finish_run(run, "complete")
        back = st.results()
        assert st.done_keys() == {r.key for r in rs}
        runs = st.runs()
    assert [r.key for r in back] == [r.key for r in rs]
    for a, b in zip(back, rs, strict=True):
        assert a.x0 == b.x0  # floats round-trip exactly through the JSON column
        assert a.J == b.J and a.gamma == b.gamma and a.V_N0 == b.V_N0
        assert a.converged is b.converged and isinstance(a.converged, bool)
        assert a.cert_beta is None  # NaN is stored as NULL
        assert a.cert_alpha == -math.inf
        assert a.cert_theorem_applies is False
    assert runs[0]["status"] == "complete" and runs[0]["computed"] == 6


def test_a_schema_3_store_is_upgraded_and_keeps_its_points(store_path):
    """Schema 4 added the per-inequality and state-entry columns; a schema-3 store gets them."""
    rs = [_result(i) for i in range(4)]
    with ResultStore.open(store_path, "h" * 64) as st:
        st.add_task(_record(rs), st.start_run("serial", 1, 1, 4), 0)
    con = sqlite3.connect(store_path)  # make it the store an older chmpc wrote
    for col in ("cert_sharp_alpha", "cert_sharp_bound", "cert_sharp_M_eff", "state_entries"):
        con.execute(f"ALTER TABLE results DROP COLUMN {col}")
    con.execute("UPDATE meta SET value = '3' WHERE key = 'schema'")
    con.commit()
    con.close()
    with ResultStore.open(store_path, "h" * 64) as st:
        assert st.meta()["schema"] == "4"
        back = st.results()
    assert [(r.key, r.J) for r in back] == [(r.key, r.J) for r in rs]
    assert all(r.cert_sharp_alpha is None and r.state_entries is None for r in back)


def test_each_task_is_committed_when_added(store_path):
    """Another connection sees a task as soon as add_task returns (no later commit needed)."""
    st = ResultStore.open(store_path, "h" * 64)
    run = st.start_run("serial", 1, 2, 4)
    st.add_task(_record([_result(0), _result(1)]), run, 0)
    other = sqlite3.connect(store_path)
    assert other.execute("SELECT COUNT(*) FROM results").fetchone()[0] == 2
    assert other.execute("SELECT COUNT(*) FROM timings").fetchone()[0] == 2
    other.close()
    st.close()


class _InterruptAfterBegin:
    """A connection proxy that raises KeyboardInterrupt right after ``BEGIN`` (a Ctrl-C there)."""

    def __init__(self, conn):
        self._conn = conn

    def execute(self, sql, *args):
        out = self._conn.execute(sql, *args)
        if sql.startswith("BEGIN"):
            raise KeyboardInterrupt
        return out

    def __getattr__(self, name):
        return getattr(self._conn, name)


def test_an_interrupt_inside_a_task_commit_still_records_the_run(store_path):
    """Ctrl-C between BEGIN and the first insert: the task is rolled back, the run's end kept."""
    with ResultStore.open(store_path, "h" * 64, {"name": "demo", "points": "2"}) as st:
        run = st.start_run("serial", 1, 1, 2)
        st.add_task(_record([_result(0)]), run, 0)
        real = st._conn
        st._conn = _InterruptAfterBegin(real)
        with pytest.raises(KeyboardInterrupt):
            st.add_task(_record([_result(1)]), run, 1)
        st._conn = real
        st.finish_run(run, "interrupted")
    with ResultStore.open_existing(store_path) as st:
        assert [r["status"] for r in st.runs()] == ["interrupted"]
        assert st.count() == 1


def test_reopen_same_sweep_and_other_sweep(store_path):
    ResultStore.open(store_path, "a" * 64).close()
    ResultStore.open(store_path, "a" * 64).close()  # same sweep: fine
    with pytest.raises(StoreError, match="another sweep") as exc:
        ResultStore.open(store_path, "b" * 64)
    assert str(store_path) in str(exc.value)
    assert isinstance(exc.value, ChmpcError)


def test_foreign_sqlite_database(store_path):
    con = sqlite3.connect(store_path)
    con.execute("CREATE TABLE customers (id INTEGER, name TEXT)")
    con.commit()
    con.close()
    for opener in (
        lambda: ResultStore.open(store_path, "a" * 64),
        lambda: ResultStore.open_existing(store_path),
    ):
        with pytest.raises(StoreError, match="not a chmpc results store") as exc:
            opener()
        assert str(store_path) in str(exc.value)


def test_sqlite_with_other_meta_table(store_path):
    con = sqlite3.connect(store_path)
    con.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    con.execute("INSERT INTO meta VALUES ('format', 'something-else')")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="not a chmpc results store"):
        ResultStore.open(store_path, "a" * 64)


def test_garbage_file(store_path):
    store_path.write_bytes(b"this is not a database\n" * 100)
    with pytest.raises(StoreError, match="not an SQLite database") as exc:
        ResultStore.open(store_path, "a" * 64)
    assert str(store_path) in str(exc.value)
    with pytest.raises(StoreError, match="not an SQLite database"):
        ResultStore.open_existing(store_path)
    assert store_path.read_bytes().startswith(b"this is not")  # left untouched


@pytest.mark.parametrize("damage", ["pages", "truncated", "header"])
def test_corrupt_sqlite_file(store_path, damage):
    with ResultStore.open(store_path, "a" * 64) as st:
        run = st.start_run("serial", 1, 50, 50)
        st.add_task(_record([_result(i) for i in range(50)]), run, 0)
    con = sqlite3.connect(store_path)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    data = store_path.read_bytes()
    assert len(data) > 8192
    if damage == "pages":
        data = data[:4096] + b"\xde\xad\xbe\xef" * 1024 + data[8192:]
    elif damage == "truncated":
        data = data[:5000]
    else:
        data = data[:16] + b"\xff" * 84 + data[100:]
    store_path.write_bytes(data)
    with pytest.raises(StoreError, match="corrupt") as exc:
        ResultStore.open_existing(store_path)
    assert str(store_path) in str(exc.value)
    with pytest.raises(StoreError, match="corrupt"):
        ResultStore.open(store_path, "a" * 64)


def test_missing_store_for_reading(tmp_path):
    with pytest.raises(StoreError, match="no such results store"):
        ResultStore.open_existing(tmp_path / "nope.db")
    assert not (tmp_path / "nope.db").exists()


def test_summary_and_exports(store_path, tmp_path):
    with ResultStore.open(
        store_path,
        "a" * 64,
        {"name": "demo", "points": "8", "state_names": '["px","py","vx","vy"]'},
    ) as st:
        run = st.start_run("serial", 1, 6, 6)
        st.add_task(_record([_result(i) for i in range(6)]), run, 0)
        summ = st.summary()
        text = summ.format()
        csv_path = st.export_csv(tmp_path / "out" / "r.csv")
    assert summ.points_done == 6 and summ.points_total == 8
    assert summ.status_counts == {"ok": 4, "infeasible": 2}
    assert "6 of 8 points done" in text and "resume" in text
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) == 6
    assert {"x0_px", "x0_py", "x0_vx", "x0_vy"} <= set(rows[0])
    assert float(rows[1]["x0_px"]) == pytest.approx(0.1)
    assert rows[0]["gamma"] == "0.5" and rows[1]["gamma"] == ""


def test_parquet_export(store_path, tmp_path):
    why = "the Parquet export needs pandas and pyarrow: pip install -e '.[test-all]' (CI has them)"
    pd = pytest.importorskip("pandas", reason=why)
    pytest.importorskip("pyarrow", reason=why)
    with ResultStore.open(store_path, "a" * 64) as st:
        run = st.start_run("serial", 1, 4, 4)
        st.add_task(_record([_result(i) for i in range(4)]), run, 0)
        p = st.export_parquet(tmp_path / "r.parquet")
    df = pd.read_parquet(p)
    assert len(df) == 4 and list(df["idx"]) == [0, 1, 2, 3]


def test_parquet_without_pyarrow(store_path, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # makes "import pyarrow" fail
    with ResultStore.open(store_path, "a" * 64) as st:
        with pytest.raises(ChmpcError, match="pip install pandas pyarrow"):
            st.export_parquet(tmp_path / "r.parquet")


def test_cli_parquet_without_pyarrow_says_so_before_the_summary(store_path, tmp_path, capsys):
    with ResultStore.open(store_path, "a" * 64, {"name": "demo", "points": "3"}) as st:
        st.add_task(_record([_result(1)]), st.start_run("serial", 1, 1, 1), 0)
    saved = sys.modules.get("pyarrow")
    sys.modules["pyarrow"] = None  # makes "import pyarrow" fail
    try:
        rc = sweep_main(["results", str(store_path), "--parquet", str(tmp_path / "r.parquet")])
    finally:
        if saved is None:
            sys.modules.pop("pyarrow", None)
        else:
            sys.modules["pyarrow"] = saved
    out, err = capsys.readouterr()
    assert rc == 2 and "pip install pandas pyarrow" in err and out == ""


def test_cli_json_and_csv_need_an_existing_folder_and_are_checked_first(tmp_path, capsys):
    """--json into a missing folder (it created /nonexistent/dir) or /proc: an error at once."""
    for target, message in (
        (tmp_path / "missing" / "r.json", "does not exist (chmpc creates --out folders only)"),
        (tmp_path, "is a folder, expected a file"),
    ):
        rc = sweep_main(["simulate", "paper", "-N", "6", "-M", "1", "--json", str(target)])
        out, err = capsys.readouterr()
        assert rc == 2 and "--json: " in err and message in err and out == ""
    assert not (tmp_path / "missing").exists()


def test_cli_results(store_path, tmp_path, capsys):
    with ResultStore.open(store_path, "a" * 64, {"name": "demo", "points": "3"}) as st:
        run = st.start_run("serial", 1, 3, 3)
        st.add_task(_record([_result(i) for i in range(3)]), run, 0)
    out_csv = tmp_path / "x.csv"
    assert sweep_main(["results", str(store_path), "--csv", str(out_csv)]) == 0
    text = capsys.readouterr().out
    assert "3 of 3 points done (complete)" in text
    assert out_csv.is_file()
    bad = tmp_path / "bad.db"
    bad.write_text("garbage")
    assert sweep_main(["results", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("chmpc: error:") and str(bad) in err and len(err.splitlines()) == 1


# ---------------------------------------------------------------------------------------------
# one writer at a time
# ---------------------------------------------------------------------------------------------


def test_a_second_writer_gets_a_clear_error(store_path):
    first = ResultStore.open(store_path, "a" * 64)
    with pytest.raises(StoreError, match="another process is writing") as exc:
        ResultStore.open(store_path, "a" * 64)
    assert str(store_path) in str(exc.value) and "--wait" in str(exc.value)
    with ResultStore.open_existing(store_path) as reader:  # readers need no lock
        assert reader.count() == 0
    first.close()
    ResultStore.open(store_path, "a" * 64).close()  # free again once the first is closed


def test_a_failed_open_releases_the_lock(store_path):
    ResultStore.open(store_path, "a" * 64).close()
    with pytest.raises(StoreError, match="another sweep"):
        ResultStore.open(store_path, "b" * 64)
    ResultStore.open(store_path, "a" * 64).close()


def _hold_lock(path, ready, release):
    st = ResultStore.open(path, "a" * 64)
    ready.set()
    release.wait(30)
    st.add_task(_record([_result(0), _result(1)]), st.start_run("serial", 1, 2, 2), 0)
    st.close()


def test_a_waiting_writer_gets_the_store_when_the_first_is_done(store_path):
    import multiprocessing
    import threading

    ctx = multiprocessing.get_context("fork")
    ready, release = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_hold_lock, args=(store_path, ready, release))
    proc.start()
    try:
        assert ready.wait(30)
        with pytest.raises(StoreError, match=r"still writing to this store after 0\.2 s"):
            ResultStore.open(store_path, "a" * 64, wait=0.2)
        waited = []
        threading.Timer(0.3, release.set).start()
        with ResultStore.open(store_path, "a" * 64, wait=None, on_wait=waited.append) as st:
            assert st.count() == 2  # it sees everything the first writer committed
        assert len(waited) == 1 and str(waited[0]).endswith(".db.lock")
    finally:
        release.set()
        proc.join(30)
    assert proc.exitcode == 0


def _open_at_once(path, barrier, wait, out):
    barrier.wait(30)
    try:
        ResultStore.open(path, "a" * 64, wait=wait).close()
        out.put("ok")
    except StoreError as exc:
        out.put(
            "StoreError: another process is writing" if "another process" in str(exc) else str(exc)
        )
    except Exception as exc:  # noqa: BLE001 - what the test looks for
        out.put(f"{type(exc).__name__}: {exc}")


@pytest.mark.parametrize("wait", [None, 0.0])
def test_writers_that_start_at_the_same_moment_on_a_new_store(tmp_path, wait):
    """No 'table meta already exists': the lock is taken before the store is created."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    path = tmp_path / "new.db"
    n = 4
    barrier, out = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_open_at_once, args=(path, barrier, wait, out)) for _ in range(n)]
    for p in procs:
        p.start()
    got = sorted(out.get(timeout=60) for _ in procs)
    for p in procs:
        p.join(30)
    allowed = {"ok"} if wait is None else {"ok", "StoreError: another process is writing"}
    assert set(got) <= allowed, got
    assert "ok" in got
    with ResultStore.open_existing(path) as st:
        assert st.meta()["spec_hash"] == "a" * 64


def test_a_store_on_a_read_only_file_system_is_read(store_path, monkeypatch, capsys):
    """It was reported as 'corrupt or unreadable' (a WAL store needs its -shm file written)."""
    import os

    import chmpc.studies.store as store_mod

    with ResultStore.open(store_path, "a" * 64, {"name": "demo", "points": "3"}) as st:
        st.add_task(_record([_result(1), _result(2)]), st.start_run("serial", 1, 1, 2), 0)
    real = os.access
    monkeypatch.setattr(
        store_mod.os, "access", lambda p, mode: False if mode == os.W_OK else real(p, mode)
    )
    with ResultStore.open_existing(store_path) as st:
        assert [r.key for r in st.results()] == ["k001", "k002"]
    assert sweep_main(["results", str(store_path)]) == 0
    assert "demo" in capsys.readouterr().out
