"""Splitting a probe capture into chunks of rays, traced here or on a Dask cluster.

The maps of all probes (``batches`` per probe) are traced in runs of whole maps of at most
:data:`CHUNK_RAYS` rays (:func:`chunks`), each one launch of
:func:`shbake.probes.capture.capture_maps` seeded by its first map, so a Dask cluster's workers
trace exactly the rays this process would and the results are identical bit for bit.  Dask
tasks get the client's settings by :mod:`shbake.parallel`'s one route (:func:`shbake.parallel.dask_task`)
and load the scene once per worker (:func:`shbake.render.load_once`).
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv
from .. import parallel
from ..render import load_once
from ..settings import current
from .capture import backface_fractions, chunk_coefficients

#: Rays per kernel launch (bounds memory: 12 bytes of radiance per ray).
CHUNK_RAYS = 1 << 22


def chunks(n_maps: int, rays_per_map: int) -> list:
    """(first, count) runs of whole maps, at most CHUNK_RAYS rays each (one map if it is larger).

    The sampler is seeded per chunk, so every runner (this process, Dask workers) must trace
    these same chunks to trace the same rays: the split depends on the capture settings only,
    never on the number of probes or of workers."""
    per = max(1, CHUNK_RAYS // rays_per_map)
    return [(f, min(per, n_maps - f)) for f in range(0, n_maps, per)]


def _remote_chunk(path, positions, spp, height, batches, seed, l_max, first, count):
    """:func:`~shbake.probes.capture.chunk_coefficients` on a Dask worker (run by
    :func:`shbake.parallel.dask_task`, which put the client's settings in force)."""
    return chunk_coefficients(load_once(path), positions, spp, height, batches, seed,
                              l_max, first, count)


def _remote_backface(path, positions):
    """:func:`~shbake.probes.capture.backface_fractions` on a Dask worker."""
    return backface_fractions(load_once(path), positions)


def coefficients(scene, positions, spp, height, batches, seed, l_max, scheduler=None,
                 progress=None):
    """Every batch map of every probe projected, (P, B, N, 3), and the probes' back-face
    fractions (P,).  ``scene`` is an ``mi.Scene`` (local) or, with ``scheduler``, a path."""
    rays_per_map = 2 * height * height * (spp // batches)
    runs = chunks(len(positions) * batches, rays_per_map)
    out = np.empty((len(positions) * batches, cv.n_coeffs(l_max), 3))
    done = progress or (lambda _: None)
    if scheduler is None:
        for first, count in runs:
            out[first:first + count] = chunk_coefficients(scene, positions, spp, height, batches,
                                                          seed, l_max, first, count)
            done(count * rays_per_map)
        back = backface_fractions(scene, positions)
    else:
        with parallel.dask_client(scheduler) as (client, as_completed):
            task = (parallel.dask_task, current(), parallel.host_slots(client))
            futures = {client.submit(*task, _remote_chunk, scene, positions, spp, height, batches,
                                     seed, l_max, first, count, pure=False): (first, count)
                       for first, count in runs}
            back_f = client.submit(*task, _remote_backface, scene, positions, pure=False)
            for f in as_completed(list(futures)):
                first, count = futures[f]
                out[first:first + count] = f.result()
                done(count * rays_per_map)
            back = back_f.result()
    return out.reshape(len(positions), batches, -1, 3), back
