"""Batch baking: many maps in one invocation, on local worker processes or a Dask cluster.

* One worker function, :func:`bake_file` (bake + atomic JSON write), runs everywhere: in this
  process (``jobs=1``), in ``jobs`` worker processes (forked or spawned, :func:`start_method`;
  each loads its kernels once, then bakes many maps; Dr.Jit's kernels take the map size as a parameter, so
  maps of any size share them), or on the workers of a Dask cluster (``scheduler``: an address
  such as ``tcp://host:8786``, or a ``distributed.Client``; needs the ``shbake[dask]`` extra on
  the client and the workers).
* A file that fails is reported and the rest still bake: every outcome, failed or not, comes
  back in input order.  Outputs are identical whatever runs them (same code, no atomics).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time


@dataclasses.dataclass(frozen=True)
class Outcome:
    path: str
    output: str
    ok: bool
    error: str = ""
    l_max: int = 0
    min_irradiance: tuple = ()
    truncation_rel_rmse: float | None = None
    seconds: float = 0.0
    layout: str = ""


def output_paths(paths, out_dir) -> list:
    """``out_dir/<stem>.json`` for each input; two inputs with one stem are refused."""
    from .errors import InputError

    outs, seen = [], {}
    for p in paths:
        stem = os.path.splitext(os.path.basename(os.fspath(p)))[0]
        if stem in seen:
            raise InputError(f"{p}: same output name as {seen[stem]} ({stem}.json in {out_dir})")
        seen[stem] = p
        outs.append(os.path.join(os.fspath(out_dir), f"{stem}.json"))
    return outs


def bake_file(path: str, output: str, options: dict) -> Outcome:
    """Bake one map and write its JSON; bad input becomes a failed Outcome, not an exception."""
    import warnings

    from . import formats
    from .bake import bake
    from .errors import InputError, OutputError

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # per-file warnings are recorded in the JSON
            sh = bake(path, **options)
        formats.write_json(sh, output)
    except (InputError, OutputError, ValueError) as e:
        return Outcome(path=path, output=output, ok=False, error=str(e),
                       seconds=time.perf_counter() - t0)
    d = dict(sh.diagnostics or {})
    return Outcome(path=path, output=output, ok=True, l_max=sh.l_max,
                   min_irradiance=tuple(d.get("min_irradiance", ())),
                   truncation_rel_rmse=d.get("truncation_rel_rmse"),
                   seconds=time.perf_counter() - t0, layout=dict(sh.source).get("layout", ""))


def _init_worker(variant: str, threads: int) -> None:
    """Each of ``jobs`` workers on ``jobs`` cores uses ``threads`` threads (decode and kernels),
    so workers do not fight over cores.  A forked worker drops the parent's signal handlers
    (the command line's defer interrupts): a worker stops at once, like a spawned one."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.environ["SHBAKE_VARIANT"] = variant
    os.environ["SHBAKE_THREADS"] = str(threads)


def start_method() -> str:
    """How ``jobs`` workers start: ``fork`` where that is safe, else ``spawn``.

    A forked worker inherits the imported interpreter (numpy, OpenEXR, shbake) and starts
    about 0.2 s sooner than a spawned one, which is a tenth of a 50-map batch (bench/run.py).
    It is safe only while this process has not loaded Dr.Jit (its thread pool and JIT state do
    not survive a fork) and runs no other Python thread; the command line's parent never loads
    Dr.Jit when workers bake.  Anywhere else (an API caller that has baked already, other
    threads, not Linux) workers are spawned: slower to start, same results.
    """
    import sys
    import threading

    if sys.platform.startswith("linux") and "drjit" not in sys.modules \
            and threading.active_count() == 1:
        return "fork"
    return "spawn"


def bake_many(paths, out_dir, jobs: int = 1, scheduler=None, options: dict | None = None,
              progress=None) -> list:
    """Bake every map in ``paths`` into ``out_dir``; returns their :class:`Outcome` in order.

    ``progress(outcome)`` is called as each file finishes (in completion order).
    """
    from . import backend
    from .atomic import make_folder

    options = dict(options or {})
    paths = [os.fspath(p) for p in paths]
    outs = output_paths(paths, out_dir)
    make_folder(out_dir)
    done = progress or (lambda outcome: None)
    if jobs < 1:
        raise ValueError(f"bake_many(): jobs must be >= 1, got {jobs}")
    if scheduler is not None:
        return _on_dask(paths, outs, options, scheduler, done)
    if jobs == 1:
        results = []
        for p, o in zip(paths, outs):
            results.append(bake_file(p, o, options))
            done(results[-1])
        return results
    import concurrent.futures as cf
    import multiprocessing
    import sys

    ctx = multiprocessing.get_context(start_method())
    for stream in (sys.stdout, sys.stderr):  # a forked child would write buffered text again
        stream.flush()
    results = [None] * len(paths)
    variant = os.environ.get("SHBAKE_VARIANT", backend.DEFAULT_VARIANT)  # resolved by workers
    threads = max(1, (os.cpu_count() or 1) // jobs)
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker,
                                initargs=(variant, threads)) as pool:
        futures = {pool.submit(bake_file, p, o, options): k for k, (p, o) in enumerate(zip(paths, outs))}
        try:
            for f in cf.as_completed(futures):
                results[futures[f]] = f.result()
                done(results[futures[f]])
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return results


@contextlib.contextmanager
def dask_client(scheduler):
    """(client, as_completed) for a Dask address or an existing ``distributed.Client``; a
    client made here is closed on leaving."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("--scheduler needs Dask: pip install 'shbake[dask]'") from None
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    try:
        yield client, as_completed
    finally:
        if client is not scheduler:
            client.close()


def _on_dask(paths, outs, options, scheduler, done) -> list:
    with dask_client(scheduler) as (client, as_completed):
        futures = client.map(bake_file, paths, outs, [options] * len(paths), pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        results = [None] * len(paths)
        for f in as_completed(futures):
            results[index[f.key]] = f.result()
            done(results[index[f.key]])
        return results


def summary(results) -> str:
    """The table printed after a batch."""
    rows = [f"{'file':<40} {'status':<7} {'layout':<8} {'l_max':>5} {'min E (G)':>12} {'trunc.':>8} "
            f"{'time':>7}"]
    for r in results:
        name = r.path if len(r.path) <= 40 else "…" + r.path[-39:]
        if r.ok:
            e = f"{r.min_irradiance[1]:.4g}" if len(r.min_irradiance) > 1 else "-"
            t = f"{100 * r.truncation_rel_rmse:.2f}%" if r.truncation_rel_rmse is not None else "-"
            rows.append(f"{name:<40} {'ok':<7} {r.layout:<8} {r.l_max:>5} {e:>12} {t:>8} "
                        f"{r.seconds:>6.2f}s")
        else:
            rows.append(f"{name:<40} {'FAILED':<7} {r.error}")
    ok = sum(r.ok for r in results)
    rows.append(f"{len(results)} maps: {ok} baked, {len(results) - ok} failed")
    return "\n".join(rows) + "\n"
