"""Where the pair work (one ICP task per pair) runs: one executor interface, three implementations.

:class:`Executor` is what :func:`harness.protocols.registration.run_registration` (and through it ``--compare``
and the multi-sequence runs of :mod:`harness.protocols.multi`) hands its ICP tasks to:

- ``map_unordered(fn, items)``: run ``fn(*args)`` for every argument tuple of ``items`` and yield the
  results as they finish, in whatever order that is; closing the iterator early (an error, Ctrl-C or
  SIGTERM while the results are consumed) cancels the tasks not yet started (a local pool also ends its
  worker processes at once: no process of the run outlives it);
- ``close()``: release the workers (the executor's owner calls it; a run given an executor leaves it open);
- ``description``: one phrase for the provenance and ``timings.json``.

Results never depend on the order tasks finish in: each one carries its pair's key, the resume log
(``.progress.jsonl``) gets one line per pair in the order they finish, and ``pairs.csv`` is assembled
from the pair keys in table order, so it is byte-identical for every executor and worker count
(``tests/test_executor.py``).

Implementations (:func:`make_executor`):

- :class:`InlineExecutor`: this process, one task after the other (``--workers 1``).
- :class:`LocalPool`: a ``concurrent.futures.ProcessPoolExecutor`` of ``--workers N`` processes, 'spawn'
  start (no fork of a process that has run torch / OpenMP): the default, as before this module.
- :class:`DaskExecutor`: a Dask ``distributed`` cluster (``--scheduler ADDRESS``): a running scheduler
  (``tcp://host:8786``, ``tls://...``, ``ws://...``) whose workers may sit on other machines, or
  ``local:N``, a ``LocalCluster`` of N worker processes (one thread each) started in this process.
  On connecting it waits (at most :data:`CONNECT_TIMEOUT_S`) for a worker and checks that the workers
  run the versions of the packages that decide ICP's last bits (numpy, scipy, Open3D, small_gicp, this
  package) that this process runs; a mismatch, a malformed address or an unreachable scheduler is a
  one-line :class:`~kitti_io.errors.DataError` before any work.

One Open3D thread per ICP, everywhere: :func:`harness.protocols.icp.register_icp` sets Open3D's (process-wide)
thread limit to 1 for each call and restores it after, which is exact in a pool process that runs one
task at a time. A Dask worker may run several tasks at once in threads of one process, where one
task's restore would lift another's limit; so each task on Dask goes through :func:`_one_open3d_thread`,
which sets the limit to 1 for the worker process for good before the first ICP (a later restore then
restores 1). Dask's nanny also starts its workers with ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS``
/ ``MKL_NUM_THREADS`` = 1.

Why Dask ``distributed`` and not Ray: it is a pip-only dependency (pure Python on top of tornado,
cloudpickle and msgpack; no separate runtime or object store to install and run on every machine),
it runs the very same top-level Python function (:func:`harness.protocols.pair_task.pair_task`) the local pool
runs, unchanged and with the same arguments, its ``as_completed`` / ``cancel`` mirror
``concurrent.futures`` so the resume log and the cancellation on Ctrl-C work as with the pool, a
``LocalCluster`` gives the tests (and one machine) real worker processes without any set-up, and its
model of one scheduler address that workers on any number of machines join (``dask scheduler`` on one
host, ``dask worker tcp://host:8786`` on each of the others) is exactly the one option a CLI needs.
Ray would add a large binary wheel and its own cluster runtime for no gain here: the tasks are
independent, stateless and small (a pair's crops and completions, tens of KiB).

The remote workers must run this package and its dependencies (same versions: the check above) and
can be started with ``dask worker tcp://HOST:8786 --nthreads 1`` (one thread is not required for
correctness, see above, but avoids oversubscribing cores).
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, Callable, Iterable, Iterator, Protocol, runtime_checkable

from kitti_io.errors import DataError

__all__ = ["Executor", "InlineExecutor", "LocalPool", "DaskExecutor", "FuturesExecutor", "make_executor",
           "as_executor", "describe_executor", "parse_scheduler", "CONNECT_TIMEOUT_S", "SCHEDULER_HELP"]

#: seconds to wait for a scheduler to answer and for its first worker.
CONNECT_TIMEOUT_S = 20.0
SCHEDULER_HELP = ("a dask scheduler address (tcp://HOST:PORT, tls://HOST:PORT, ws://HOST:PORT, wss://HOST:PORT) "
                  "or local:N (a dask LocalCluster of N worker processes on this machine)")
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+)(:[0-9]{1,5})?$")
_LOCAL = re.compile(r"^local:([0-9]+)$")
#: the packages whose versions decide ICP's last bits; a dask worker must run the same ones.
_VERSIONED = ("numpy", "scipy", "open3d", "open3d-cpu", "small_gicp", "vpc-harness")


@runtime_checkable
class Executor(Protocol):
    """Runs independent tasks somewhere and hands their results back as they finish."""

    description: str

    def map_unordered(self, fn: Callable[..., Any], items: Iterable[tuple]) -> Iterator[Any]:
        """``fn(*args)`` for each ``args`` of ``items``, yielded in the order they finish."""
        ...

    def close(self) -> None:
        """Release the workers (waits for running tasks; pending ones are dropped)."""
        ...


class InlineExecutor:
    """Every task in this process, in the order given."""

    description = "this process"

    def map_unordered(self, fn, items):
        for args in items:
            yield fn(*args)

    def close(self) -> None:
        pass


class FuturesExecutor:
    """Any ``concurrent.futures.Executor`` behind the :class:`Executor` interface (left open by :meth:`close`
    unless ``owned``)."""

    def __init__(self, pool, description: str | None = None, owned: bool = False):
        self.pool = pool
        self.description = description or type(pool).__name__
        self.owned = owned

    def map_unordered(self, fn, items):
        futures = []
        try:
            futures = [self.pool.submit(fn, *args) for args in items]
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        if self.owned:
            self.pool.shutdown(wait=True, cancel_futures=True)


class LocalPool(FuturesExecutor):
    """A process pool of ``workers`` processes on this machine ('spawn' start: no fork of a process that has
    run torch / OpenMP).

    No worker outlives the run: results consumed to the end leave the pool for :meth:`close`; an early
    end (an error, Ctrl-C, SIGTERM of the parent through :func:`kitti_io.errors.sigterm_as_interrupt`)
    terminates the workers at once instead of waiting for their running tasks (:meth:`terminate`), and
    every worker asks the kernel to end it when the parent dies however it dies, kill -9 included
    (:func:`_die_with_parent`). With the workers gone, multiprocessing's resource tracker, which they
    keep a pipe to, ends too.
    """

    def __init__(self, workers: int):
        self.workers = int(workers)
        super().__init__(ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                             initializer=_die_with_parent, initargs=(os.getpid(),)),
                         f"local pool of {self.workers} processes (spawn)", owned=True)

    def map_unordered(self, fn, items):
        finished = False
        try:
            yield from super().map_unordered(fn, items)
            finished = True
        finally:
            if not finished:  # closed early: the run is ending, its running tasks are not waited for
                self.terminate()

    def terminate(self) -> None:
        """End the worker processes now (running tasks are lost; their pairs were not logged, so a re-run
        registers them) and shut the pool down."""
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        for p in procs:
            with contextlib.suppress(Exception):
                p.terminate()
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(5)
        with contextlib.suppress(Exception):
            self.pool.shutdown(wait=True, cancel_futures=True)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent_pid: int) -> None:
    """Initializer of every :class:`LocalPool` worker: on Linux, have the kernel send it SIGTERM when its
    parent process ends (``prctl(PR_SET_PDEATHSIG)``), so no worker is left behind by a parent that was
    killed; a parent already gone by now ends it at once. Elsewhere nothing (the pool's own shutdown)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            return
    if os.getppid() != parent_pid:
        os._exit(1)


def parse_scheduler(address: str) -> tuple[str, int | str]:
    """``('local', N)`` for ``local:N``, ``('address', address)`` for a dask scheduler address.

    Raises:
        DataError: anything else (one line, naming the accepted forms).
    """
    text = str(address).strip()
    m = _LOCAL.match(text)
    if m:
        n = int(m.group(1))
        if n < 1:
            raise DataError(None, f"--scheduler '{address}': local:N needs N >= 1 worker processes")
        return "local", n
    m = _ADDRESS.match(text)
    if m and (m.group(3) is None or 0 < int(m.group(3)[1:]) < 65536):
        return "address", text
    raise DataError(None, f"--scheduler '{address}': expected {SCHEDULER_HELP}")


_ONE_THREAD_SET = False


def _one_open3d_thread(fn, args):
    """Run ``fn(*args)`` in a dask worker after Open3D's process-wide thread limit is set to 1 (once)."""
    global _ONE_THREAD_SET
    if not _ONE_THREAD_SET:
        from open3d import utility

        utility.set_max_threads(1)
        _ONE_THREAD_SET = True
    return fn(*args)


def _versions() -> dict[str, str | None]:
    """The installed versions of :data:`_VERSIONED` (None: not installed), in the process that calls it."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in _VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


class DaskExecutor:
    """The tasks on a Dask ``distributed`` cluster: a running scheduler, or ``local:N`` (a LocalCluster
    started here and closed by :meth:`close`)."""

    def __init__(self, scheduler: str, timeout: float | None = None):
        kind, value = parse_scheduler(scheduler)
        timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
        try:
            import distributed
        except ImportError:
            raise DataError(None, "--scheduler needs the dask distributed package "
                                  "(pip install 'distributed>=2024.8,<2027')") from None
        self.scheduler = scheduler
        self.cluster = None
        self.client = None
        try:
            if kind == "local":
                self.cluster = distributed.LocalCluster(n_workers=int(value), threads_per_worker=1, processes=True,
                                                        dashboard_address=None)
                self.client = distributed.Client(self.cluster, timeout=timeout)
                self.description = f"dask LocalCluster of {value} worker processes ({scheduler})"
            else:
                try:
                    self.client = distributed.Client(value, timeout=timeout)
                except (OSError, TimeoutError) as e:
                    raise DataError(None, f"--scheduler '{scheduler}': cannot reach the dask scheduler "
                                          f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
                try:
                    self.client.wait_for_workers(1, timeout=timeout)
                except (OSError, TimeoutError):
                    raise DataError(None, f"--scheduler '{scheduler}': the scheduler has no workers "
                                          f"(none joined within {timeout:g} s)") from None
                n = len(self.client.scheduler_info().get("workers", {}))
                self.description = f"dask scheduler {scheduler} ({n} workers at the start)"
            self._check_versions()
        except BaseException:
            self.close()
            raise

    def _check_versions(self) -> None:
        here = _versions()
        for worker, theirs in self.client.run(_versions).items():
            diff = [f"{k} {theirs.get(k)} (here {v})" for k, v in here.items() if theirs.get(k) != v]
            if diff:
                raise DataError(None, f"--scheduler '{self.scheduler}': worker {worker} runs other versions: "
                                      f"{', '.join(diff)}; results would not be bit-identical")

    def map_unordered(self, fn, items):
        from distributed import as_completed as dask_completed

        futures = []
        try:
            futures = [self.client.submit(_one_open3d_thread, fn, args, pure=False) for args in items]
            for fut in dask_completed(futures):
                yield fut.result()
        finally:
            if futures:
                self.client.cancel(futures)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None


def make_executor(workers: int, scheduler: str | None = None) -> Executor:
    """The executor of ``--workers N`` / ``--scheduler ADDRESS``: :class:`DaskExecutor` when ``scheduler``
    is given (``workers`` is then unused: the cluster's workers run the tasks), else a :class:`LocalPool`
    of ``workers`` processes. The caller closes it.

    Raises:
        DataError: a bad scheduler address, an unreachable scheduler, or workers of other versions.
    """
    if scheduler is not None:
        return DaskExecutor(scheduler)
    if int(workers) < 1:
        raise DataError(None, f"--workers must be >= 1, got {workers}")
    return LocalPool(workers)


def describe_executor(executor, workers: int = 1) -> str:
    """Where a run's pair work ran, for the provenance and ``timings.json``: ``executor``'s description, or
    (None) this process / the local pool that a run of ``workers`` makes itself."""
    if executor is not None:
        return as_executor(executor).description
    return InlineExecutor.description if workers == 1 else f"local pool of {workers} processes (spawn)"


def as_executor(executor) -> Executor:
    """``executor`` as an :class:`Executor`: one already is; a ``concurrent.futures`` executor is wrapped
    (and left open by :meth:`~FuturesExecutor.close`)."""
    if isinstance(executor, Executor):
        return executor
    if hasattr(executor, "submit"):
        return FuturesExecutor(executor)
    raise TypeError(f"not an executor: {executor!r}")
