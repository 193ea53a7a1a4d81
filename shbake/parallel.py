"""Settings on workers: the one route by which a parent's :class:`~shbake.settings.Settings`
(variant, threads, pixel limit) reach ``jobs`` worker processes and Dask workers, for batch
baking (:mod:`shbake.batch`) and probe grids (:mod:`shbake.probes.distribute`) alike.

* A worker never reads its environment for these (``SHBAKE_VARIANT`` may say otherwise there):
  every worker process and every Dask task calls :func:`in_force` with the parent's settings
  before it bakes or traces (:mod:`shbake.settings`' contract; tests/test_house.py checks it).
* Settings without a thread count get a share of the host's cores: ``jobs`` workers split
  this machine's cores (:func:`share`), and a Dask task gets its host's cores divided among the
  tasks that host's workers run at once (:func:`task_threads`), so workers do not fight over
  cores.
* :func:`dask_client` connects to a Dask scheduler (an address or a ``distributed.Client``);
  :func:`dask_task` is what every task submitted through it runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal

from .backend import configure
from .errors import UsageError
from .settings import current


def in_force(settings) -> None:
    """Put the parent's settings in force in this worker (nothing to do when they already are).

    Parameters
    ----------
    settings : shbake.Settings
        The parent's settings: variant, threads and pixel limit.

    Raises
    ------
    BackendError
        Another variant after this worker's first kernel.
    """
    if current() != settings:
        configure(settings)


def init_worker(settings) -> None:
    """The initializer of ``jobs`` worker processes: the parent's settings in force
    (:func:`in_force`).  A forked worker also drops the parent's signal handlers (the command
    line's defer interrupts): a worker stops at once, like a spawned one."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    in_force(settings)


def _cores_per_task(tasks: int, cpus: int | None = None) -> int:
    """``cpus`` (default: this host's cores) divided among ``tasks`` that run at once, >= 1."""
    return max(1, (cpus or os.cpu_count() or 1) // max(1, tasks))


def share(settings, tasks: int):
    """``settings`` with a thread count for one of ``tasks`` local workers that run at once:
    theirs, or this machine's cores divided among the workers."""
    return settings if settings.threads else dataclasses.replace(
        settings, threads=_cores_per_task(tasks))


def _host(address: str) -> str:
    """The host of a Dask address: ``tcp://10.0.0.5:40123`` → ``10.0.0.5``."""
    return address.rsplit("://", 1)[-1].rsplit(":", 1)[0]


def task_threads(slots_by_host: dict, address: str, cpus: int | None = None) -> int:
    """Kernel and decode threads for one Dask task on the worker at ``address``: its host's
    cores shared among the tasks that host's workers run at once (``slots_by_host``: the sum of
    their ``nthreads``), as ``jobs`` workers share this machine's cores.  A 2-worker, 1-thread
    LocalCluster on 2 cores took 1.3x as long with every task on all cores."""
    return _cores_per_task(slots_by_host.get(_host(address), 1), cpus)


def host_slots(client) -> dict:
    """{host: tasks its workers run at once} (the sum of their ``nthreads``) of a Dask client's
    cluster, for :func:`task_threads`."""
    slots = {}
    for address, worker in client.scheduler_info()["workers"].items():
        slots[_host(address)] = slots.get(_host(address), 0) + int(worker.get("nthreads", 1))
    return slots


def dask_task(settings, slots_by_host: dict, fn, *args):
    """``fn(*args)`` as a Dask task: first the client's settings in force on the worker, with
    the worker's share of its host's cores where they name no thread count."""
    from distributed import get_worker

    if settings.threads is None:
        settings = dataclasses.replace(
            settings, threads=task_threads(slots_by_host, get_worker().address))
    in_force(settings)
    return fn(*args)


@contextlib.contextmanager
def dask_client(scheduler):
    """(client, as_completed) for a Dask address or an existing ``distributed.Client``; a
    client made here is closed on leaving.

    Raises
    ------
    UsageError
        Dask is not installed (the ``shbake[dask]`` extra).
    """
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UsageError(f"scheduler={scheduler!r} needs Dask: pip install 'shbake[dask]'") from None
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        yield client, as_completed
    finally:
        if client is not scheduler:
            client.close()
