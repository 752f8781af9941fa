"""Scale-out: independent tasks in local processes or on a Ray cluster (``--workers N`` / ``--ray ADDRESS``).

One home for how the commands spread work: ``pz-eval``, ``pz-leaderboard`` and ``pz-study`` hand
:func:`run_tasks` a picklable function and its tasks; ``pz-train --ray`` connects with
:func:`connect` and leaves collection to TorchRL's ``RayCollector``. Ray is optional
(``pip install "mixedautonomy[ray]"``) and is imported only when an address is given; nothing here
runs at import time.

Every task runs in its own worker process (a local process pool, or a Ray worker), which owns its
env and so its libsumo simulation. What travels to a Ray worker is the task's arguments (pickled)
and nothing else: the workers import the installed package, no shared filesystem is needed.
"""

from __future__ import annotations

import logging
import multiprocessing
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

RAY_HELP = 'install it with: pip install -c requirements/lock.txt "mixedautonomy[ray]"'


class ScaleOutError(RuntimeError):
    """``--ray`` cannot be used: Ray is not installed, or no cluster answers at the address."""


@dataclass(frozen=True)
class Outcome:
    """One task's result: ``value`` (what the task function returned) or ``error`` (why it has none:
    its exception, a worker process that died, or a timeout, after its retries)."""

    index: int
    value: Any = None
    error: str | None = None
    attempts: int = 1


def import_ray():
    """The ``ray`` module, or :class:`ScaleOutError` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise ScaleOutError(f"--ray needs Ray, which is not installed here; {RAY_HELP}") from exc
    return ray


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` (a Ray head's GCS port, 6379 by default) -> (host, port); ValueError names the problem."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--ray {address!r}: give 'auto' or HOST:PORT of a Ray head (e.g. 10.0.0.5:6379)")
    return host, int(port)


def connect(address: str, *, num_cpus: int | None = None, timeout_s: float = 5.0) -> str:
    """Connect this process to a Ray cluster (once; later calls reuse the connection); return its address.

    ``address``: ``"auto"`` joins a running cluster (``RAY_ADDRESS`` or one started on this machine
    with ``ray start --head``) and otherwise starts a local one with ``num_cpus`` CPUs (default: all);
    ``HOST:PORT`` joins that cluster, whose port must answer within ``timeout_s`` seconds, or
    :class:`ScaleOutError` names the address.
    """
    ray = import_ray()
    if ray.is_initialized():
        return ray.get_runtime_context().gcs_address
    opts = dict(include_dashboard=False, logging_level=logging.WARNING, configure_logging=True)
    if address == "auto":
        try:
            ray.init(address="auto", **opts)
        except ConnectionError:
            log.info("no running Ray cluster found: starting a local one")
            ray.init(num_cpus=num_cpus, **opts)
    else:
        try:
            host, port = parse_address(address)
        except ValueError as exc:
            raise ScaleOutError(str(exc)) from None
        problem = probe_gcs(host, port, timeout_s)
        if problem:
            raise ScaleOutError(f"--ray {address}: no Ray cluster answers at {host}:{port} within {timeout_s:g} s "
                                f"({problem}); start one there with `ray start --head --port {port}`, or use "
                                "--ray auto for a local cluster")
        try:
            ray.init(address=f"{host}:{port}", **opts)
        except ConnectionError as exc:
            raise ScaleOutError(f"--ray {address}: {exc}") from None
    return ray.get_runtime_context().gcs_address


def probe_gcs(host: str, port: int, timeout_s: float) -> str | None:
    """None if a Ray head's GCS answers at host:port, else what went wrong. A TCP connection (within
    ``timeout_s`` seconds) and then one GCS request (the cluster id): an open port alone may be a
    proxy or another service, where ``ray.init`` would retry for about 25 s."""
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        return f"{type(exc).__name__}: {exc}"
    from ray._raylet import GcsClient

    try:
        GcsClient(address=f"{host}:{port}").cluster_id  # noqa: B018 - the request is the check
    except Exception as exc:  # noqa: BLE001 - any failure means: not a Ray head
        return f"not a Ray head: {type(exc).__name__}: {exc}"
    return None


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (at least 1)."""
    ray = import_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], *, workers: int = 1, ray: str | None = None,
              retries: int = 1, timeout_s: float | None = None) -> Iterator[Outcome]:
    """Run ``fn(task)`` for every task; yield each :class:`Outcome` as it finishes (in any order).

    ``ray=None``: ``workers`` local processes (1: in this process). ``ray=ADDRESS``: Ray tasks of one
    CPU each, as many in flight as the cluster has CPUs; a task whose worker dies or that runs past
    ``timeout_s`` seconds is run again up to ``retries`` times, then reported as an error. An
    exception raised by ``fn`` is reported at once (it would raise again). Closing the iterator early
    cancels the tasks not yet finished. ``fn`` must be importable (a module-level function).
    """
    if ray is not None:
        connect(ray)
        yield from _ray_tasks(fn, tasks, retries, timeout_s)
    elif workers <= 1:
        for i, task in enumerate(tasks):
            try:
                yield Outcome(i, fn(task))
            except Exception as exc:  # noqa: BLE001 - reported as the task's outcome
                yield Outcome(i, error=f"{type(exc).__name__}: {exc}")
    else:
        yield from _local_tasks(fn, tasks, workers)


def _local_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], workers: int) -> Iterator[Outcome]:
    pool = ProcessPoolExecutor(min(workers, max(1, len(tasks))), mp_context=multiprocessing.get_context("spawn"))
    futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
    try:
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    yield Outcome(futures[future], future.result())
                except Exception as exc:  # noqa: BLE001 - e.g. BrokenProcessPool
                    yield Outcome(futures[future], error=f"{type(exc).__name__}: {exc}")
    finally:
        for future in futures:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], retries: int,
               timeout_s: float | None) -> Iterator[Outcome]:
    ray = import_ray()
    from ray.exceptions import GetTimeoutError, RayTaskError

    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    queue = list(range(len(tasks)))
    attempts = [0] * len(tasks)
    running: dict[Any, tuple[int, float]] = {}
    width = cluster_cpus()
    try:
        while queue or running:
            while queue and len(running) < width:
                i = queue.pop(0)
                attempts[i] += 1
                running[remote.remote(tasks[i])] = (i, time.monotonic())
            ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            for ref in ready:
                i, _ = running.pop(ref)
                try:
                    yield Outcome(i, ray.get(ref), attempts=attempts[i])
                except RayTaskError as exc:  # fn raised: it would raise again
                    yield Outcome(i, error=f"{type(exc.cause).__name__}: {exc.cause}", attempts=attempts[i])
                except (GetTimeoutError, ray.exceptions.RayError) as exc:  # the worker died
                    yield from _again(i, f"its Ray worker failed ({type(exc).__name__})", queue, attempts, retries)
            now = time.monotonic()
            for ref, (i, start) in list(running.items()):
                if timeout_s is not None and now - start > timeout_s:
                    ray.cancel(ref, force=True)
                    running.pop(ref)
                    yield from _again(i, f"it ran past {timeout_s:g} s", queue, attempts, retries)
    finally:
        for ref in running:
            ray.cancel(ref, force=True)


def _again(i: int, why: str, queue: list[int], attempts: list[int], retries: int) -> Iterator[Outcome]:
    """Queue task ``i`` again if it has retries left, else yield its failure."""
    if attempts[i] <= retries:
        log.warning("task %d: %s; running it again (attempt %d of %d)", i, why, attempts[i] + 1, retries + 1)
        queue.insert(0, i)
    else:
        yield Outcome(i, error=f"{why}, {attempts[i]} time(s)", attempts=attempts[i])

