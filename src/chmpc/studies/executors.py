"""Where tasks run: serially, on a local process pool, or on a Dask cluster."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Iterable, Iterator

from chmpc.errors import ChmpcError, ConfigurationError
from chmpc.studies.plan import default_workers
from chmpc.studies.records import TaskRecord
from chmpc.studies.store import worker_id
from chmpc.studies.worker import run_chunk

__all__ = []


def _ping() -> str:
    return worker_id()


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT in this process while the block runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


#: The thread counts of the BLAS / OpenMP libraries NumPy and SciPy may load.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def one_blas_thread():
    """Processes spawned while the block runs start with one BLAS thread each.

    The pool runs one worker per core and each worker's products are small (dense MPC QPs), so
    a BLAS library's own threads only compete with the other workers for the cores: measured
    on this project's 2-core machine under load, a 200 x 200 Cholesky took about 100 ms with
    OpenBLAS's two threads against 0.16 ms with one (``bench/bench_tail_cache.py``); a
    two-worker sweep (``bench/bench_sweep.py --quick --only pool``) took 3.8 s with one thread
    per worker against 4.0 s with two on the quiet machine, and 3.7-3.9 s against 4.5-7.7 s
    while other jobs ran.
    A variable the environment already sets is left as it is (as Dask's workers do, whose
    nanny sets the same variables to 1).  Spawned children copy the environment when they
    start, so it is set only for the block and restored after it.
    """
    added = [v for v in BLAS_THREAD_VARIABLES if v not in os.environ]
    for v in added:
        os.environ[v] = "1"
    try:
        yield
    finally:
        for v in added:
            os.environ.pop(v, None)


def _worker_init(parent: int) -> None:
    """Process-pool worker set-up: leave Ctrl-C to the main process; exit if it dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="chmpc-parent-watch").start()


class _Executor:
    """Runs payloads and yields ``(task index, TaskRecord)`` as tasks finish."""

    name = "serial"
    workers = 1

    def start(self) -> None:
        """Start the workers (and wait until they are up)."""

    def run(self, payloads: Iterable[tuple[int, dict]]) -> Iterator[tuple[int, TaskRecord]]:
        """Yield results in the order they finish."""
        for i, p in payloads:
            yield i, run_chunk(p)

    def close(self, cancel: bool = False) -> None:
        """Stop the workers (``cancel``: do not wait for running tasks)."""


class _ProcessExecutor(_Executor):
    name = "process pool"

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        # The workers are spawned by the first submit.  They inherit an ignored SIGINT, so a
        # Ctrl-C that reaches the whole process group while a worker is still importing does
        # not interrupt it there (with a traceback); the main process handles Ctrl-C.  (A
        # Ctrl-C within this short start is lost.)
        with _sigint_ignored(), one_blas_thread():
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=ctx,
                initializer=_worker_init,
                initargs=(os.getpid(),),
            )
            futs = [self._pool.submit(_ping) for _ in range(self.workers)]
        for f in futs:
            f.result()

    def run(self, payloads):
        assert self._pool is not None
        it = iter(payloads)
        inflight: dict[cf.Future, int] = {}
        window = 2 * self.workers
        for i, p in it:
            inflight[self._pool.submit(run_chunk, p)] = i
            if len(inflight) >= window:
                break
        while inflight:
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for f in done:
                i = inflight.pop(f)
                rec = f.result()
                nxt = next(it, None)
                if nxt is not None:
                    inflight[self._pool.submit(run_chunk, nxt[1])] = nxt[0]
                yield i, rec

    def close(self, cancel: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if cancel:
            procs = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # the workers this executor started
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=5)
        else:
            pool.shutdown(wait=True)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _scheduler_address(address: str) -> tuple[str, str, int | None]:
    """``(scheme, host, port)`` of a Dask scheduler address, or a ConfigurationError."""
    try:
        from distributed.comm import registry
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError:
        raise ConfigurationError(
            "--dask: needs the distributed package (pip install 'dask[distributed]')"
        ) from None
    hint = "expected 'local' or a scheduler address such as tcp://host:8786"
    try:
        scheme, loc = parse_address(address)
        registry.get_backend(scheme)
        if scheme not in ("tcp", "tls", "ws", "wss"):
            return scheme, loc, None
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise ConfigurationError(f"--dask: {address!r}: {_one_line(exc)} ({hint})") from None
    if not host or not 0 < int(port) < 65536:
        raise ConfigurationError(f"--dask: {address!r}: no host or a bad port ({hint})")
    return scheme, host, int(port)


def _probe(address: str, host: str, port: int, timeout: float = 5.0) -> None:
    """Fail at once, with one line, where nothing accepts connections at ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ChmpcError(
            f"--dask: cannot reach the scheduler at {address} ({why}); is it running? Start"
            f" one with 'dask scheduler', or use --dask local"
        ) from None


class _DaskExecutor(_Executor):
    name = "dask"

    def __init__(self, address: str, workers: int | None, processes: bool = True):
        self._where = None if address == "local" else _scheduler_address(address)
        self.address = address
        self.workers = workers or default_workers()
        self.processes = processes
        self._client = None
        self._cluster = None

    def start(self) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigurationError(
                "--dask: needs the distributed package (pip install 'dask[distributed]')"
            ) from None
        import logging

        if self.address == "local":
            self.name = "dask LocalCluster"
            self._cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=self.processes,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = Client(self._cluster)
        else:
            self.name = f"dask {self.address}"
            scheme, host, port = self._where
            if port is not None:
                _probe(self.address, host, port)
            try:
                self._client = Client(self.address, timeout="15s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ChmpcError(
                    f"--dask: cannot connect to the scheduler at {self.address} ({_one_line(exc)})"
                ) from None
            try:
                self._client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                self.close()
                raise ChmpcError(
                    f"--dask: the scheduler at {self.address} has no workers (start some with"
                    f" 'dask worker {self.address}')"
                ) from None
            self.workers = max(1, sum(self._client.nthreads().values()))
        # import chmpc on every worker now, so that the first tasks do not pay for it
        self._client.run(_ping)

    def run(self, payloads):
        from distributed import as_completed

        client = self._client
        it = iter(payloads)
        futs = {}
        window = 2 * max(1, self.workers)
        for i, p in it:
            futs[client.submit(run_chunk, p, pure=False)] = i
            if len(futs) >= window:
                break
        ac = as_completed(list(futs))
        self._futures = futs
        for f in ac:
            i = futs.pop(f)
            rec = f.result()
            nxt = next(it, None)
            if nxt is not None:
                nf = client.submit(run_chunk, nxt[1], pure=False)
                futs[nf] = nxt[0]
                ac.add(nf)
            yield i, rec

    def close(self, cancel: bool = False) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            if cancel:
                try:
                    client.cancel(list(getattr(self, "_futures", {})))
                except Exception:  # noqa: BLE001 - best effort while shutting down
                    pass
            client.close()
        if cluster is not None:
            cluster.close()


#: About how long a local process pool takes to start (``spawn``: each worker imports chmpc,
#: NumPy, SciPy and the solvers), in seconds: ``bench/bench_executor_choice.py`` measures it
#: beside the serial time of the example sweeps (4.8-7.8 s on 2 shared cores, docs/sweeps.md).
POOL_STARTUP_S = 6.0


def pool_pays(serial_seconds: float, workers: int, startup: float | None = None) -> bool:
    """Whether a pool of ``workers`` beats running ``serial_seconds`` of work in this process.

    The pool finishes after about ``startup + serial_seconds / workers``; it pays where that is
    less than ``serial_seconds``, i.e. ``serial_seconds > startup * workers / (workers - 1)``.

    Parameters
    ----------
    serial_seconds : float
        Estimated time of the remaining work run serially.
    workers : int
        Pool size.
    startup : float, optional
        The pool's start-up (default :data:`POOL_STARTUP_S`).

    Returns
    -------
    bool
    """
    if workers < 2:
        return False
    s = POOL_STARTUP_S if startup is None else startup
    return serial_seconds > s * workers / (workers - 1)


class _AutoExecutor(_Executor):
    """The default: the first tasks run here; a pool starts for the rest only where it pays.

    The smaller time per point of the first two tasks (the first one pays for building the
    scenario and the QP; on a busy machine either may stall), times the points left, estimates the serial time of the rest (:func:`pool_pays`
    decides).  ``name``, ``workers`` and ``note`` say afterwards what
    ran; ``late_startup`` is the pool's start-up inside :meth:`run`.
    """

    def __init__(self, workers: int, sizes: list[int]):
        self.pool_workers = workers
        self.sizes = sizes
        self.note = ""
        self.late_startup = 0.0
        self._pool: _ProcessExecutor | None = None

    def run(self, payloads):
        it = iter(payloads)
        per_point, probed = math.inf, 0
        for i, p in it:  # the first task pays the build-up (scenario, QP); a busy machine
            t0 = time.perf_counter()  # may stall one: the faster of the first two decides
            yield i, run_chunk(p)
            per_point = min(per_point, (time.perf_counter() - t0) / max(1, self.sizes[probed]))
            probed += 1
            if probed == min(2, len(self.sizes)):
                break
        rest = per_point * sum(self.sizes[probed:])
        if not pool_pays(rest, self.pool_workers):
            self.note = (
                f"serial: about {rest:.2g} s of work left after {probed} task(s), too little for"
                f" a process pool's start-up of about {POOL_STARTUP_S:g} s to pay (--workers N"
                " forces a pool)"
            )
            for i, p in it:
                yield i, run_chunk(p)
            return
        t1 = time.perf_counter()
        self._pool = _ProcessExecutor(self.pool_workers)
        self._pool.start()
        self.late_startup = time.perf_counter() - t1
        self.name, self.workers = self._pool.name, self._pool.workers
        self.note = (
            f"process pool: about {rest:.2g} s of work left after {probed} task(s) run here"
        )
        yield from self._pool.run(it)

    def close(self, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.close(cancel)
            self._pool = None


def check_executor_args(dask: str | None, workers: int | None, chunk: int | None = None) -> None:
    """Raise on a bad ``--workers``, ``--dask`` or ``--chunk``.

    An empty ``--dask`` address ran the process pool; a ``--chunk`` beyond the most points of a
    sweep (``1e20``) overflowed SQLite.
    """
    from chmpc.studies.spec import max_points

    if workers is not None and workers < 1:
        raise ConfigurationError(f"--workers: must be >= 1, got {workers}")
    if chunk is not None and not 1 <= chunk <= max_points():
        raise ConfigurationError(
            f"--chunk: must be between 1 and {max_points()} (the most points of a sweep), got"
            f" {chunk:.3g}"
        )
    if dask is not None and not (isinstance(dask, str) and dask.strip()):
        raise ConfigurationError(
            f"--dask: expected a scheduler address (tcp://host:8786) or 'local', got {dask!r}"
        )


def _executor(
    dask: str | None,
    workers: int | None,
    n_tasks: int,
    dask_processes: bool,
    sizes: list[int] | None = None,
) -> _Executor:
    """The executor of a run: Dask, a pool of ``workers``, serial, or (default) the choice.

    ``sizes``: the points of each task; with ``workers=None`` (and no Dask) the run starts
    serially and takes a pool only where it pays (:class:`_AutoExecutor`).
    """
    check_executor_args(dask, workers)
    if dask:
        return _DaskExecutor(dask, workers, dask_processes)
    w = default_workers() if workers is None else workers
    w = min(w, max(1, n_tasks))
    if w <= 1:
        return _Executor()
    if workers is None and sizes is not None:
        return _AutoExecutor(w, sizes)
    return _ProcessExecutor(w)
