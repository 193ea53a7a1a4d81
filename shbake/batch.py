"""Batch baking: many maps in one invocation, on local worker processes or a Dask cluster.

* One worker function, :func:`bake_file` (bake + atomic JSON write), runs everywhere: in this
  process (``jobs=1``), in ``jobs`` worker processes (forked or spawned, :func:`start_method`;
  each loads its kernels once, then bakes many maps; Dr.Jit's kernels take the map size as a parameter, so
  maps of any size share them), or on the workers of a Dask cluster (``scheduler``: an address
  such as ``tcp://host:8786``, or a ``distributed.Client``; needs the ``shbake[dask]`` extra on
  the client and the workers).  Every worker gets this process's settings by
  :mod:`shbake.parallel`'s one route.
* A file that fails, in any way, is reported and the rest still bake: every outcome, failed or
  not, comes back in input order.  Outputs are identical whatever runs them (same code, no
  atomics).
* The batch's JSON files are one set (:mod:`shbake.atomic`'s stage/commit): workers write staged
  files, and the baked ones are renamed into place together once all are done; an interrupt
  leaves the old files.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import importlib
import multiprocessing
import os
import sys
import threading
import time
import warnings

from . import baking, jsonio, parallel
from .atomic import commit, discard, fill, make_folder, stage
from .errors import InputError, OutputError, UsageError
from .settings import current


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
    lights: int = 0
    negative_e: bool = False  # bake warned E < 0 on part of the sphere


def _internal(path: str, e: BaseException) -> str:
    """The line a batch lists for a failure that is not the input's fault (a bug in shbake, a
    worker that died, memory)."""
    text = " ".join(str(e).split()) or "no message"
    return f"{path}: internal error ({type(e).__name__}: {text}); please report it"


def output_paths(paths, out_dir) -> list:
    """``out_dir/<stem>.json`` for each input; two inputs with one stem are refused."""
    outs, seen = [], {}
    for p in paths:
        stem = os.path.splitext(os.path.basename(os.fspath(p)))[0]
        if stem in seen:
            raise InputError(f"{p}: same output name as {seen[stem]} ({stem}.json in {out_dir})")
        seen[stem] = p
        outs.append(os.path.join(os.fspath(out_dir), f"{stem}.json"))
    return outs


def bake_file(path: str, output: str, options: dict, settings=None,
              staged: str | None = None) -> Outcome:
    """Bake one map and write its JSON; bad input becomes a failed Outcome, not an exception.

    Parameters
    ----------
    path : str
        The map.
    output : str
        Its JSON.
    options : dict
        Keyword arguments of :func:`shbake.bake`.
    settings : shbake.Settings, optional
        Put in force first (a worker's variant, threads and pixel limit come from here, never
        from the worker's environment).
    staged : str, optional
        Write the JSON here instead (a file :func:`shbake.atomic.stage` made for ``output``;
        :func:`bake_many` commits them together).

    Returns
    -------
    Outcome
        What happened to this file.
    """
    if settings is not None:
        parallel.in_force(settings)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:  # recorded in the JSON
            warnings.simplefilter("always")
            sh = baking.bake(path, **options)
        if staged:  # into the file the parent staged for it (it commits the batch as a set)
            fill(staged, jsonio.dumps(sh), output)
        else:
            jsonio.write_json(sh, output)
    except (InputError, OutputError, UsageError) as e:
        text = str(e).replace(staged, output) if staged else str(e)  # name the output, not its stage
        return Outcome(path=path, output=output, ok=False, error=text,
                       seconds=time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 - a batch lists any one file's failure and goes on
        return Outcome(path=path, output=output, ok=False, seconds=time.perf_counter() - t0,
                       error=_internal(path, e))
    d = sh.diagnostics
    return Outcome(path=path, output=output, ok=True, l_max=sh.l_max,
                   min_irradiance=() if d is None else d.min_irradiance,
                   truncation_rel_rmse=None if d is None else d.truncation_rel_rmse,
                   seconds=time.perf_counter() - t0, layout=sh.source.layout or "",
                   lights=len(sh.lights), negative_e=any(
                       issubclass(w.category, baking.NegativeIrradianceWarning) for w in caught))


#: What a worker imports to bake a file: pure Python and numpy, never Dr.Jit (a forked
#: process must not inherit Dr.Jit's state).
WORKER_MODULES = ("baking", "jsonio", "images", "exr", "project", "texels", "windows",
                  "diagnostics", "layouts.core", "layouts.latlong", "layouts.cube",
                  "layouts.strip", "layouts.angular")


def _preload() -> None:
    for name in WORKER_MODULES:
        importlib.import_module(f"{__package__}.{name}")
    assert "drjit" not in sys.modules, "preloading must not load Dr.Jit"


def start_method() -> str:
    """How ``jobs`` workers start: ``fork`` where that is safe, else ``spawn``.

    A forked worker inherits the imported interpreter (numpy, OpenEXR, shbake) and starts
    about 0.2 s sooner than a spawned one, which is a tenth of a 50-map batch (bench/run.py).
    It is safe only while this process has not loaded Dr.Jit (its thread pool and JIT state do
    not survive a fork) and runs no other Python thread; the command line's parent never loads
    Dr.Jit when workers bake.  Anywhere else (an API caller that has baked already, other
    threads, not Linux) workers are spawned: slower to start, same results.
    """
    if sys.platform.startswith("linux") and "drjit" not in sys.modules \
            and threading.active_count() == 1:
        return "fork"
    return "spawn"


def bake_many(paths, out_dir, jobs: int = 1, scheduler=None, options: dict | None = None,
              progress=None, settings=None) -> list:
    """Bake every map in ``paths`` into ``out_dir``, one JSON each.

    Parameters
    ----------
    paths : list
        The maps.
    out_dir : str or os.PathLike
        The output folder (created if its parent exists); ``<stem>.json`` per map.
    jobs : int
        Local worker processes (1: this process); capped at the number of inputs and of cores.
    scheduler : str or distributed.Client, optional
        Bake on a Dask cluster instead (needs ``shbake[dask]``).
    options : dict, optional
        Keyword arguments of :func:`shbake.bake`.
    progress : callable, optional
        ``progress(outcome)`` as each file finishes (in completion order).
    settings : shbake.Settings, optional
        The settings every worker bakes with (default: this process's, :func:`shbake.settings.current`).

    Returns
    -------
    list of Outcome
        One per map, in input order; a failed file is an Outcome with ``ok`` False.

    Raises
    ------
    InputError
        Two inputs with one output name.
    UsageError
        A bad ``jobs``, or Dask missing for ``scheduler``.
    OutputError
        The output folder cannot be created.
    """
    options = dict(options or {})
    settings = settings or current()
    paths = [os.fspath(p) for p in paths]
    outs = output_paths(paths, out_dir)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UsageError(f"bake_many(): jobs must be an integer >= 1, got {jobs!r}")
    make_folder(out_dir)  # only once the arguments are known good: nothing left behind
    done = progress or (lambda _: None)
    jobs = min(jobs, len(paths), os.cpu_count() or 1)  # no idle workers: capped at inputs and cores
    # the batch is one set: every JSON goes to a staged file, and the baked ones are renamed
    # into place together at the end; an interrupt or a crash leaves the old files, all of them
    staged = []
    try:
        for o in outs:
            staged.append(stage(o, ".json"))
        results = _bake_all(paths, outs, staged, options, jobs, scheduler, done, settings)
        for r, tmp in zip(results, staged):
            if r.ok:
                commit(tmp, r.output)
    finally:
        for tmp in staged:
            discard(tmp)  # the failed ones' (and, on an interrupt, all)
    return results


def _bake_all(paths, outs, staged, options, jobs, scheduler, done, settings) -> list:
    """The outcomes of every file, baked into its staged file (in input order)."""
    if scheduler is not None:
        return _on_dask(paths, outs, staged, options, scheduler, done, settings)
    if jobs == 1:
        results = []
        for p, o, t in zip(paths, outs, staged):
            results.append(bake_file(p, o, options, settings, t))
            done(results[-1])
        return results
    ctx = multiprocessing.get_context(start_method())
    if ctx.get_start_method() == "fork":
        _preload()  # forked workers inherit these imports instead of each importing them
    for stream in (sys.stdout, sys.stderr):  # a forked child would write buffered text again
        stream.flush()
    results = [None] * len(paths)
    worker = parallel.share(settings, jobs)  # each of jobs workers on its share of the cores
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=parallel.init_worker,
                                initargs=(worker,)) as pool:
        futures = {pool.submit(bake_file, p, o, options, worker, t): k
                   for k, (p, o, t) in enumerate(zip(paths, outs, staged))}
        try:
            for f in cf.as_completed(futures):
                k = futures[f]
                try:
                    results[k] = f.result()
                except Exception as e:  # noqa: BLE001 - a worker killed (memory) or broken
                    results[k] = Outcome(path=paths[k], output=outs[k], ok=False,
                                         error=_internal(paths[k], e))
                done(results[k])
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return results


def _on_dask(paths, outs, staged, options, scheduler, done, settings) -> list:
    n = len(paths)
    with parallel.dask_client(scheduler) as (client, as_completed):
        slots = parallel.host_slots(client)
        # settings=None: parallel.dask_task has put them in force, with the worker's share
        futures = client.map(parallel.dask_task, [settings] * n, [slots] * n, [bake_file] * n,
                             paths, outs, [options] * n, [None] * n, staged, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        results = [None] * len(paths)
        for f in as_completed(futures):
            k = index[f.key]
            try:
                results[k] = f.result()
            except Exception as e:  # noqa: BLE001 - a worker lost, a task that cannot run
                results[k] = Outcome(path=paths[k], output=outs[k], ok=False,
                                     error=_internal(paths[k], e))
            done(results[k])
        return results
