"""The floor under the batch throughput target: what a batch of maps costs before a bake's own work.

    python bench/floor.py MAP...             # decode every map, start Dr.Jit once
    python bench/floor.py --kernels MAP...   # and run a default bake's two kernels on each

The most favourable arrangement measured for a 2-core batch (bench/run.py times it against two
decode-only processes): one process that decodes the maps in two threads, as the decode-only
baseline decodes them (``OpenEXR.File(p).channels()``; the decoder runs without the GIL, so
the two threads keep both cores busy, as two processes do), starts Dr.Jit once (two worker
processes start it twice) and, with ``--kernels``, runs on every decoded map the two Dr.Jit
kernels a default ``bake()`` runs (:func:`shbake.project.column_sums` to l_high =
``diagnostic_order(2)`` with the bands above 2 in luminance, and :func:`shbake.diagnostics._refine`
with the seeds per channel and the steps of :func:`shbake.diagnostics.minimum`'s defaults) and
nothing else: no header checks, no diagnostics in numpy, no JSON.  A batch that bakes can only be slower than this.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import inspect
import os
import sys

#: Maps decoded ahead of the kernels (bounded memory: six 1024x512 maps are 36 MB).
AHEAD = 6


def main(argv) -> None:
    kernels = argv[:1] == ["--kernels"]
    maps = argv[1:] if kernels else argv
    import OpenEXR

    def decode(path):
        return OpenEXR.File(path).channels()["RGB"].pixels

    pending, rest = collections.deque(), iter(maps)
    with cf.ThreadPoolExecutor(2) as pool:
        for path in rest:  # the decoding starts before Dr.Jit does
            pending.append(pool.submit(decode, path))
            if len(pending) == AHEAD:
                break
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import numpy as np

        from shbake.backend import arrays, configure
        from shbake.project import column_sums
        from shbake.diagnostics import _dense, _refine, diagnostic_order, minimum

        configure(threads=1)  # the two decoding threads take the two cores
        arrays()
        defaults = inspect.signature(minimum).parameters  # what a default bake refines
        n_seeds, steps = defaults["seeds"].default, defaults["steps"].default
        seeds = np.ascontiguousarray(_dense()[:3 * n_seeds].reshape(3, n_seeds, 3))
        coeffs = np.ones((9, 3))
        while pending:
            image = pending.popleft().result()
            path = next(rest, None)
            if path is not None:
                pending.append(pool.submit(decode, path))
            if kernels:
                column_sums(np.ascontiguousarray(image, np.float32), diagnostic_order(2), 2)
                _refine(coeffs, seeds, steps)
    sys.stdout.flush()
    os._exit(0)  # as shbake's command line leaves: no interpreter teardown


if __name__ == "__main__":
    main(sys.argv[1:])
