"""Dask clusters for ``--cluster``: start or connect, submit, collect with progress.

``--cluster`` takes

- ``local`` (the default whenever ``--workers K`` with ``K > 1`` is given): a
  :class:`dask.distributed.LocalCluster` of ``K`` worker processes, one thread
  each, started in this process and stopped at the end;
- ``tcp://HOST:PORT``: a running scheduler, started with ``dask scheduler``
  and fed by ``dask worker tcp://HOST:PORT --nthreads 1`` on each machine.

Without it (or with ``--workers 1``) everything runs in one process.

Every task starts solver subprocesses of its own (the time limits and the crash
isolation of :mod:`qpbench.bench.worker` and :func:`qpbench.loop.compare.run_config`),
so a Dask worker process must be allowed to have children: the local cluster
is started with ``distributed.worker.daemon = False``, and a task running in a
daemonic worker (``dask worker`` without ``DASK_DISTRIBUTED__WORKER__DAEMON=False``)
clears that flag itself (:func:`allow_children`).

Only the client writes results: tasks return rows, and the caller appends them
to its journal as the futures complete (:class:`TaskQueue`, :func:`map_tasks`).
Paths in tasks are used as they are on the client, so the dump directories (and, for a sweep, the
scenario folders) must be visible at the same path on every worker (a shared
file system, or the same checkout on every machine).

``dask[distributed]`` is the ``cluster`` extra of the package; without it,
``--cluster`` is one line naming the extra.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from qpbench.errors import QPBenchError

logger = logging.getLogger(__name__)

LOCAL = "local"
#: Seconds to wait for a remote scheduler to answer, and for its first worker.
CONNECT_TIMEOUT = 30.0
#: Times the scheduler retries a task whose worker died, before giving up.
ALLOWED_FAILURES = 3


class ClusterError(QPBenchError):
    """``--cluster`` cannot be used: Dask is missing, or the scheduler does not answer."""


def require_dask() -> None:
    """Raise :class:`ClusterError` naming the ``cluster`` extra if Dask is missing."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError as exc:
        raise ClusterError(
            f"--cluster needs dask.distributed ({exc.name or exc} is missing); "
            "install it with: pip install 'qpbench[cluster]'"
        ) from None


def resolve(cluster: str | None, workers: int | None) -> str | None:
    """The cluster spec that ``--cluster`` / ``--workers`` mean, or None for one process.

    Parameters
    ----------
    cluster
        ``local``, ``tcp://HOST:PORT`` or None.
    workers
        Worker processes of a local cluster (None: the number of cores).

    Raises
    ------
    ClusterError
        On a spec that is neither ``local`` nor a scheduler address.
    """
    if cluster is None:
        return LOCAL if workers is not None and workers > 1 else None
    if cluster == LOCAL:
        return cluster
    scheme, sep, rest = cluster.partition("://")
    if not sep:
        raise ClusterError(f"--cluster must be 'local' or tcp://HOST:PORT, got {cluster!r}")
    if scheme not in SCHEMES:
        raise ClusterError(
            f"--cluster {cluster!r}: unknown address scheme {scheme!r} "
            f"(known: {', '.join(SCHEMES)}; e.g. tcp://HOST:PORT)"
        )
    host, colon, port = rest.rpartition(":") if ":" in rest else (rest, "", "")
    if not host or (colon and not (port.isdigit() and 0 < int(port) < 65536)):
        raise ClusterError(f"--cluster {cluster!r}: expected {scheme}://HOST:PORT")
    return cluster


#: The address schemes of a Dask scheduler that ``--cluster`` takes.
SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


@dataclass
class Cluster:
    """An open connection to a Dask cluster.

    Attributes
    ----------
    client
        The :class:`dask.distributed.Client`.
    address
        Scheduler address (``tcp://…``); another client may connect to it.
    dashboard
        Dashboard URL, or "" if the scheduler has none.
    local
        Whether this process started the cluster.
    """

    client: Any
    address: str
    dashboard: str
    local: bool

    @property
    def n_workers(self) -> int:
        """Workers connected now."""
        return len(self.client.scheduler_info(n_workers=-1).get("workers", {}))


#: Dask settings for a local cluster: its diagnostics sample every 1-100 ms, and on a
#: machine whose cores all run solves that CPU is taken from the timed solves. An idle
#: 2-worker cluster used 13 % of a core with the defaults and 2.5 % with these
#: (psutil CPU times over 20 s); none of them changes how tasks are scheduled.
QUIET_DASK: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,  # statistical profiler, every 10 ms
    "distributed.admin.system-monitor.gil.enabled": False,  # GIL polling, every 1 ms
    "distributed.admin.tick.interval": "500ms",  # event-loop health check, 20 ms
    "distributed.admin.tick.limit": "30s",  # (warn only on long blocks)
    "distributed.admin.system-monitor.interval": "2s",  # CPU/memory/net sample, 500 ms
    "distributed.admin.system-monitor.disk": False,  # host-wide disk counters
    "distributed.worker.memory.monitor-interval": "1s",  # nanny memory check, 100 ms
    "distributed.client.scheduler-info-interval": "5s",  # client refresh, 2 s
    "distributed.deploy.cluster-repr-interval": "5s",  # widget refresh, 500 ms
}


def _dask_env(settings: dict[str, Any]) -> dict[str, str]:
    """``settings`` as ``DASK_…`` environment variables (for worker processes)."""
    return {
        "DASK_" + key.upper().replace(".", "__").replace("-", "_"): str(value)
        for key, value in settings.items()
    }


def _start_local(workers: int | None) -> Any:
    import dask
    from dask.distributed import LocalCluster

    cores = os.cpu_count() or 1
    n = workers or cores
    if n > cores:  # more timed solver processes than cores would time the load, not the solvers
        logger.warning("--workers %d: this host has %d cores; starting %d workers", n, cores, cores)
        n = cores
    env = _worker_env()
    with (
        dask.config.set(
            {
                "distributed.worker.daemon": False,
                "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                "distributed.worker.multiprocessing-method": "forkserver",
                **QUIET_DASK,
            }
        ),
        _environ(env),
    ):
        _preload_task_modules()
        return LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            env=env,
        )


#: Modules that the tasks run, imported once by the fork server that starts a local
#: cluster's worker processes, so that each worker does not import them again.
TASK_MODULES = ("qpbench.bench.distributed", "qpbench.bench.beyond", "qpbench.loop.distributed")


def _preload_task_modules() -> None:
    """Add :data:`TASK_MODULES` to the fork server's preload list (Dask sets the rest).

    Local worker processes are forked from one server process that has imported
    Dask, NumPy, pandas and these modules: a worker starts in 0.1 s instead of
    importing them (2-4 s each), and it stops at once. The server starts with the
    worker environment (:func:`_environ`), so its BLAS has one thread as the
    workers' should.
    """
    import multiprocessing.forkserver as forkserver

    from distributed.utils import get_mp_context

    ctx = get_mp_context()  # sets Dask's own preload list, once per process
    current = list(getattr(forkserver._forkserver, "_preload_modules", []))
    ctx.set_forkserver_preload([*current, *(m for m in TASK_MODULES if m not in current)])


@contextlib.contextmanager
def _environ(env: dict[str, str]) -> Iterator[None]:
    """``os.environ`` updated with ``env`` inside the block, restored after it."""
    saved = {key: os.environ.get(key) for key in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _worker_env() -> dict[str, str]:
    """Environment for local worker processes: this process's ``PYTHONPATH``, one BLAS thread."""
    env = {
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        **_dask_env(QUIET_DASK),
        "DASK_LOGGING__DISTRIBUTED": logging.getLevelName(
            max(logging.WARNING, logging.getLogger().level)
        ).lower(),
    }
    if "PYTHONPATH" in os.environ:
        env["PYTHONPATH"] = os.environ["PYTHONPATH"]
    return env


#: Scheduler addresses of the local clusters this process has open.
_STARTED_HERE: set[str] = set()


def as_asked(address: str | None) -> str | None:
    """``local`` for a local cluster this process started, else ``address`` itself.

    For command lines recorded with results: a local cluster's ``tcp://`` address
    is transient and would not start one again.
    """
    return LOCAL if address in _STARTED_HERE else address


@contextlib.contextmanager
def open_cluster(spec: str, workers: int | None = None) -> Iterator[Cluster]:
    """Start (``local``) or connect to (``tcp://…``) a cluster; close it at the end.

    Parameters
    ----------
    spec
        ``local`` or a scheduler address.
    workers
        Worker processes of a local cluster (ignored for an address).

    Raises
    ------
    ClusterError
        If Dask is missing or the scheduler does not answer within
        :data:`CONNECT_TIMEOUT` s.
    """
    require_dask()
    from dask.distributed import Client

    # Dask logs every connection at INFO; show that only with -v.
    logging.getLogger("distributed").setLevel(max(logging.WARNING, logging.getLogger().level))

    import dask

    local = None
    try:
        if spec == LOCAL:
            local = _start_local(workers)
            with dask.config.set(QUIET_DASK):
                client = Client(local)
            address = local.scheduler_address
            _STARTED_HERE.add(address)
        else:
            try:
                with dask.config.set(QUIET_DASK):
                    client = Client(spec, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise ClusterError(f"cannot reach the Dask scheduler at {spec}: {exc}") from None
            address = spec
        try:
            dashboard = client.dashboard_link or ""
        except Exception:  # no bokeh on the scheduler: no dashboard
            dashboard = ""
        try:
            yield Cluster(client, address, dashboard, local is not None)
        finally:
            with contextlib.suppress(Exception):
                client.close()
    finally:
        if local is not None:
            _STARTED_HERE.discard(local.scheduler_address)
            with contextlib.suppress(Exception):
                local.close()


#: Environment variables that Dask sets for its worker processes and that solver
#: subprocesses must not inherit. ``MALLOC_TRIM_THRESHOLD_=65536`` (Dask's
#: ``distributed.nanny.pre-spawn-environ``) makes glibc hand freed memory back to
#: the OS at once; a solver subprocess that inherited it spent 3-4× the system
#: time of one started by a serial run, and the same 300 fig1 steps took 22 % longer.
WORKER_ONLY_ENVIRON = ("MALLOC_TRIM_THRESHOLD_",)


def allow_children() -> None:
    """Let this (Dask worker) process start solver subprocesses, as a serial run does.

    ``multiprocessing`` refuses children in a daemonic process; a task needs
    them for the solver isolation. The flag only matters at the worker's own
    exit (its children are then not joined), and every child of a task is
    bounded in time or ends when its pipe to the task closes. The variables of
    :data:`WORKER_ONLY_ENVIRON` are removed from this process's environment, so
    that children start in the environment of a serial run and their timings
    compare (the worker itself read them at its start and keeps their effect).
    """
    process = multiprocessing.current_process()
    if process.daemon:
        process._config["daemon"] = False  # type: ignore[attr-defined]
    for name in WORKER_ONLY_ENVIRON:
        os.environ.pop(name, None)


@dataclass
class Done:
    """A finished task: the key given at submission and its result, or the error."""

    key: Any
    result: Any = None
    error: BaseException | None = None


class TaskQueue:
    """Tasks on a cluster, collected in completion order; more may be added meanwhile.

    Parameters
    ----------
    cluster
        Where to run.
    name
        Prefix of the Dask task keys (shown on the dashboard).

    Iterating yields a :class:`Done` per task, in completion order, until no
    task is left (tasks submitted during the iteration included). A task that
    raised, or whose workers died more than :data:`ALLOWED_FAILURES` times
    (``KilledWorker``), has ``error`` set: the caller records its rows as
    failures. :meth:`close` (also on leaving a ``with`` block, e.g. on Ctrl-C)
    cancels what has not finished.
    """

    def __init__(self, cluster: Cluster, name: str) -> None:
        from dask.distributed import as_completed

        self.cluster = cluster
        self.name = name
        self._pending = as_completed()
        self._keys: dict[Any, Any] = {}
        self._count = 0
        self._tag = uuid.uuid4().hex[:8]

    def __enter__(self) -> TaskQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def submit(self, key: Any, function: Callable[..., Any], *args: Any, priority: int = 0) -> None:
        """Run ``function(*args)`` (a module-level function); ``key`` comes back in :class:`Done`.

        Tasks of a higher ``priority`` start first.
        """
        self._count += 1
        future = self.cluster.client.submit(
            function,
            *args,
            key=f"{self.name}-{self._count}-{self._tag}",
            pure=False,
            priority=priority,
        )
        self._keys[future] = key
        self._pending.add(future)

    def __len__(self) -> int:
        return len(self._keys)

    def __iter__(self) -> Iterator[Done]:
        for future in self._pending:
            key = self._keys.pop(future)
            try:
                done = Done(key, result=future.result())
            except Exception as exc:  # KilledWorker, or the task raised
                logger.warning("task %s failed: %s: %s", future.key, type(exc).__name__, exc)
                done = Done(key, error=exc)
            future.release()
            yield done

    def close(self) -> None:
        """Cancel the tasks not finished yet."""
        if self._keys:
            with contextlib.suppress(Exception):
                self.cluster.client.cancel(list(self._keys))
            self._keys.clear()


def map_tasks(
    spec: str | None,
    workers: int | None,
    name: str,
    function: Callable[..., Any],
    tasks: list[tuple[Any, tuple[Any, ...]]],
) -> Iterator[Done]:
    """``function(*args)`` for each ``(key, args)``: on a cluster, or here in order.

    Parameters
    ----------
    spec
        ``local``, a scheduler address, or None (this process, in order; an
        exception then propagates).
    workers
        Worker processes of a local cluster.
    name
        Prefix of the Dask task keys.
    function
        A module-level function.
    tasks
        ``(key, args)`` pairs.

    Yields
    ------
    Done
        In completion order (see :class:`TaskQueue`).
    """
    if spec is None:
        for key, args in tasks:
            yield Done(key, result=function(*args))
        return
    with open_cluster(spec, workers) as c, TaskQueue(c, name) as queue:
        logger.info("cluster %s: %d workers, dashboard %s", c.address, c.n_workers, c.dashboard)
        for key, args in tasks:
            queue.submit(key, function, *args)
        yield from queue
