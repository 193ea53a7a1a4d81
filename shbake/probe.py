"""Scene probes: SH of the radiance Mitsuba renders at points inside a scene, and probe grids.

Capture.  From a point x, rays go out through the scene's own integrator
(``integrator.sample``: its interreflections, area lights, envmaps, any emitter).  They form a
lat-long map in Mitsuba's mapping (:mod:`shbake.conventions`): each texel receives ``spp`` rays
whose directions are uniform in solid angle over the texel's footprint
(``conventions.sample_footprint``, stratified in φ), so a texel holds an unbiased estimate of
the radiance averaged over its footprint.  That map goes through the same exact projection as
environment maps (:func:`shbake.project.project_latlong`), so there is one projection path. The
box average and bilinear reconstruction smooth the radiance by about a texel. At the default
128×64 capture this moves E by < 0.1 % for a soft 14° light and about 0.13 % for a 6° one
(second order: 4× less per doubling of the height).

Error bars.  The rays of each texel are split into ``batches`` independent groups; each gives a
lat-long map and a coefficient set.  ``std_error`` is their standard deviation over √batches
(the estimate of the mean's standard error; with 16 batches it is itself uncertain by ~18 %).

Speed.  Radiance is summed per texel in the tracing kernel, never multiplied by a basis function
before evaluation (which would re-run the path tracer once per coefficient).  Sums are Dr.Jit
``block_sum`` in evaluated mode: deterministic, no atomics.  A grid traces its probes in large
batches of rays, not one probe at a time.

Inside geometry.  A probe is flagged when more than half of 512 rays in evenly spread
directions hit the back side of a surface: from inside a closed object every ray does.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from . import backend
from . import conventions as cv
from .errors import InputError, UsageError
from .project import project_latlong
from .result import SH

#: Default capture map height (width = 2 × height): see the module docstring for its bias.
CAPTURE_HEIGHT = 64
#: Rays per kernel launch (bounds memory: 12 bytes of radiance per ray).
CHUNK_RAYS = 1 << 22
INSIDE_RAYS = 512
INSIDE_FRACTION = 0.5


@dataclasses.dataclass(frozen=True, eq=False)
class Probe:
    """One probe: its SH with standard errors, where it is, and its independent batches.

    Parameters
    ----------
    sh : SH
        The mean of the batches, with ``std_error``.
    position : tuple
        The point (x, y, z).
    batches : numpy.ndarray
        (B, N, 3) coefficient sets of the independent batches.
    backface_fraction : float
        Share of evenly spread rays that hit a back face (``inside`` above 0.5).
    """

    sh: SH
    position: tuple
    batches: np.ndarray  # (B, N, 3) coefficient sets of the independent batches
    backface_fraction: float

    @property
    def inside(self) -> bool:
        return self.backface_fraction > INSIDE_FRACTION

    @property
    def std_error(self) -> np.ndarray:
        return self.sh.std_error

    def irradiance_at(self, normals) -> np.ndarray:
        """Irradiance E(n) of the probe at unit normals.

        Parameters
        ----------
        normals : array_like
            Normals (..., 3), normalized here.

        Returns
        -------
        numpy.ndarray
            (..., 3) float64.

        Raises
        ------
        InputError
            Zero or non-finite normals, or a last axis that is not 3.
        """
        return self.sh.irradiance_at(normals)

    def irradiance_std_error(self, normals) -> np.ndarray:
        """The standard error of E(n), propagated exactly from the batches (correlations included), at unit normals.

        Parameters
        ----------
        normals : array_like
            Normals (..., 3), normalized here.

        Returns
        -------
        numpy.ndarray
            (..., 3) float64.

        Raises
        ------
        InputError
            Zero or non-finite normals, or a last axis that is not 3.
        """
        from .irradiance import irradiance_coeffs
        from .reconstruct import as_directions, eval_sh

        n = as_directions(normals, "Probe.irradiance_std_error()")
        per = np.stack([eval_sh(irradiance_coeffs(b), n) for b in self.batches])
        return per.std(axis=0, ddof=1) / math.sqrt(len(self.batches))


def _load(scene):
    """(mi.Scene, its name) from a path or an already loaded scene, which must have an
    integrator (probes trace the scene's own)."""
    if isinstance(scene, (str, os.PathLike)):
        from .render import load_file

        sc, name = load_file(scene), os.fspath(scene)
    else:
        sc, name = scene, getattr(scene, "id", lambda: "scene")()
    return _with_integrator(sc, name), name


def _with_integrator(sc, name: str):
    if sc.integrator() is None:
        raise InputError(f"{name}: the scene has no <integrator> element; probes trace the "
                         f"scene's own integrator (add e.g. <integrator type=\"path\"/>)")
    return sc


def _chunks(n_maps: int, rays_per_map: int) -> list:
    """(first, count) runs of whole maps, at most CHUNK_RAYS rays each (one map if it is larger).

    The sampler is seeded per chunk, so every runner (this process, Dask workers) must trace
    these same chunks to trace the same rays: the split depends on the capture settings only,
    never on the number of probes or of workers."""
    per = max(1, CHUNK_RAYS // rays_per_map)
    return [(f, min(per, n_maps - f)) for f in range(0, n_maps, per)]


@backend.serialized
def _capture(scene, positions: np.ndarray, spp: int, height: int, batches: int, seed: int,
             first: int, count: int) -> np.ndarray:
    """Lat-long captures, (count, H, W, 3) float64 texel means, of maps first..first+count-1
    (map m = batch m % batches of probe m // batches), in one launch."""
    mi = backend.mitsuba()
    import drjit as dr

    width = 2 * height
    per_b = spp // batches
    texels = width * height
    rays_per_map = texels * per_b
    integrator = scene.integrator()
    pos = np.ascontiguousarray(positions, dtype=np.float32)
    px, py, pz = (mi.Float(np.ascontiguousarray(pos[:, k])) for k in range(3))
    sampler = mi.load_dict({"type": "independent"})
    n = count * rays_per_map
    idx = dr.arange(mi.UInt32, n)
    s = idx % per_b
    t = (idx // per_b) % texels
    m = dr.opaque(mi.UInt32, first) + idx // rays_per_map
    probe = m // batches
    i, j = t % width, t // width
    sampler.seed(seed * 1_000_003 + first, n)
    xi = sampler.next_2d()
    xu = (mi.Float(s) + xi.x) / per_b  # stratified in φ within the texel
    d = mi.Vector3f(*cv.sample_footprint(mi.Float(i), mi.Float(j), width, height, xu, xi.y))
    o = mi.Point3f(dr.gather(mi.Float, px, probe), dr.gather(mi.Float, py, probe),
                   dr.gather(mi.Float, pz, probe))
    ray = mi.RayDifferential3f(o, d)
    radiance, _, _ = integrator.sample(scene, sampler, ray)
    dr.eval(radiance)
    sums = [dr.block_sum(radiance[c], per_b, mode="evaluated") for c in range(3)]
    dr.eval(*sums)
    block = np.stack([np.asarray(v, dtype=np.float64) for v in sums], -1) / per_b
    return block.reshape(count, height, width, 3)


def _chunk_coefficients(scene, positions, spp, height, batches, seed, l_max, first, count):
    """SH of one chunk's capture maps, (count, N, 3): what a local run and a Dask task compute."""
    caps = _capture(scene, positions, spp, height, batches, seed, first, count)
    return project_latlong(caps.astype(np.float32), l_max)


_SCENES: dict = {}


def _worker_scene(path: str):
    """A scene file loaded once per worker process (and again if the file changes)."""
    st = os.stat(path) if os.path.exists(path) else None
    key = (os.path.realpath(path), st and (st.st_mtime_ns, st.st_size))
    with backend.LOCK:
        if key not in _SCENES:
            from .render import load_file

            _SCENES.clear()
            _SCENES[key] = _with_integrator(load_file(path), path)
        return _SCENES[key]


def _in_force(settings) -> None:
    """A Dask task's first step: the client's settings (variant, threads, pixel limit)."""
    from .backend import configure
    from .settings import current

    if current() != settings:
        configure(settings)


def _remote_chunk(path, positions, spp, height, batches, seed, l_max, first, count, settings):
    _in_force(settings)
    return _chunk_coefficients(_worker_scene(path), positions, spp, height, batches, seed,
                               l_max, first, count)


def _remote_backface(path, positions, settings):
    _in_force(settings)
    return backface_fractions(_worker_scene(path), positions)


def _coefficients(scene, positions, spp, height, batches, seed, l_max, scheduler=None,
                  progress=None):
    """Every batch map of every probe projected, (P, B, N, 3), and the probes' back-face
    fractions (P,).  ``scene`` is an ``mi.Scene`` (local) or, with ``scheduler``, a path."""
    rays_per_map = 2 * height * height * (spp // batches)
    chunks = _chunks(len(positions) * batches, rays_per_map)
    out = np.empty((len(positions) * batches, cv.n_coeffs(l_max), 3))
    done = progress or (lambda rays: None)
    if scheduler is None:
        for first, count in chunks:
            out[first:first + count] = _chunk_coefficients(scene, positions, spp, height, batches,
                                                           seed, l_max, first, count)
            done(count * rays_per_map)
        back = backface_fractions(scene, positions)
    else:
        from .batch import dask_client

        with dask_client(scheduler) as (client, as_completed):
            from .settings import current

            settings = current()
            futures = {client.submit(_remote_chunk, scene, positions, spp, height, batches, seed, l_max,
                                     first, count, settings, pure=False): (first, count)
                       for first, count in chunks}
            back_f = client.submit(_remote_backface, scene, positions, settings, pure=False)
            for f in as_completed(list(futures)):
                first, count = futures[f]
                out[first:first + count] = f.result()
                done(count * rays_per_map)
            back = back_f.result()
    return out.reshape(len(positions), batches, -1, 3), back


@backend.serialized
def backface_fractions(scene, positions: np.ndarray) -> np.ndarray:
    """Fraction of INSIDE_RAYS evenly spread rays from each point that hit a back face."""
    mi = backend.mitsuba()
    import drjit as dr

    from .diagnostics import fibonacci_sphere

    dirs = fibonacci_sphere(INSIDE_RAYS)
    p = np.repeat(np.asarray(positions, np.float64), INSIDE_RAYS, axis=0)
    d = np.tile(dirs, (len(positions), 1))
    ray = mi.Ray3f(mi.Point3f(p.T.astype(np.float32)), mi.Vector3f(d.T.astype(np.float32)))
    si = scene.ray_intersect(ray)
    back = si.is_valid() & (dr.dot(si.n, ray.d) > 0)
    frac = np.asarray(mi.Float(back), dtype=np.float64).reshape(len(positions), INSIDE_RAYS)
    return frac.mean(axis=1)


def _check(spp: int, batches: int, height: int, where: str) -> None:
    if batches < 2 or spp < batches or spp % batches:
        raise UsageError(f"{where}: spp must be a multiple of batches ({batches}) and at least "
                         f"{batches}, got {spp}")
    if height < cv.MIN_ROWS:
        raise UsageError(f"{where}: capture height must be >= {cv.MIN_ROWS}, got {height}")
    from .settings import check_pixels

    # one capture map's rays are traced in one launch (_capture): the memory that grows
    check_pixels(2 * height * height * (spp // batches),
                 f"--height {height}, --spp {spp}, --batches {batches}: one capture map of "
                 f"{2 * height}x{height} texels x {spp // batches} rays", unit="rays")


def _probes_from_coefficients(coeffs, positions, back, meta, l_max: int,
                              diagnostics: bool = True) -> list:
    """Probes to ``l_max`` from the (P, B, N_high, 3) coefficient sets of their independent
    batches, projected to l_high = :func:`shbake.diagnostics.diagnostic_order` as ``bake()`` does.
    With ``diagnostics`` each probe gets bake()'s diagnostics, its truncation figure with the
    batches' noise taken out (:func:`shbake.diagnostics.noisy_truncation`); a grid, which keeps only
    that figure, asks for none."""
    from . import diagnostics as dg

    n = cv.n_coeffs(l_max)
    out = []
    for p in range(coeffs.shape[0]):
        per_high = coeffs[p].astype(np.float64)
        per = per_high[:, :n]
        mean = per.mean(axis=0)
        se = per.std(axis=0, ddof=1) / math.sqrt(per.shape[0])
        diag = dg.diagnose(per_high.mean(axis=0), l_max) if diagnostics else None
        if diag is not None and diag["l_high"] > l_max:
            trunc, noise = dg.noisy_truncation(per_high, l_max)
            diag.update(truncation_rel_rmse=trunc, truncation_noise_rel_rmse=noise,
                        truncation_estimator="bands l_max+1..l_high of the batches' mean, their "
                                             "variance taken out (shbake.diagnostics.noisy_truncation)")
        src = dict(meta, position=[float(v) for v in positions[p]],
                   backface_fraction=float(back[p]), inside=bool(back[p] > INSIDE_FRACTION))
        out.append(Probe(sh=SH(radiance=mean, std_error=se, source=src, diagnostics=diag),
                         position=tuple(float(v) for v in positions[p]), batches=per,
                         backface_fraction=float(back[p])))
    return out


def bake_probe(scene, position, spp: int = 256, l_max: int = 2, height: int = CAPTURE_HEIGHT,
               batches: int = 16, seed: int = 0) -> Probe:
    """SH of the radiance arriving at a point in a scene, with standard errors.

    Rays leave ``position`` through the scene's own integrator into a lat-long capture that goes
    through the exact projection (module docstring).

    Parameters
    ----------
    scene : str, os.PathLike or mitsuba.Scene
        A scene file or a loaded scene.
    position : array_like
        The point (3,).
    spp : int
        Rays per capture texel (``2·height²·spp`` rays in all), a multiple of ``batches``.
    l_max : int
        Highest band.
    height : int
        Capture map height (width 2×), >= 3.
    batches : int
        Independent batches for ``std_error`` (>= 2).
    seed : int
        Sampler seed.

    Returns
    -------
    Probe
        The probe (``sh`` with ``std_error``, its batches, the back-face fraction).

    Raises
    ------
    InputError
        A scene Mitsuba cannot load.
    UsageError
        Bad spp, batches, height or l_max.
    """
    l_max = cv.check_l_max(l_max, "bake_probe()")
    _check(spp, batches, height, "bake_probe()")
    sc, name = _load(scene)
    pos = np.asarray(position, dtype=np.float64).reshape(1, 3)
    coeffs, back = _coefficients(sc, pos, spp, height, batches, seed, _l_high(l_max))
    meta = {"scene": name, "spp": spp, "capture": [2 * height, height], "batches": batches,
            "seed": seed, "projection": "exact-bilinear", "variant": backend.variant()}
    return _probes_from_coefficients(coeffs, pos, back, meta, l_max)[0]


def _l_high(l_max: int) -> int:
    """The order probes are projected to for their truncation figure (as ``bake()``)."""
    from .diagnostics import diagnostic_order

    return diagnostic_order(l_max)


@backend.serialized
def measure_irradiance(scene, point, normals, spp: int = 1 << 16, seed: int = 7):
    """Mitsuba's own estimate of E(x, n) = ∫ L(x, ω) max(0, n·ω) dω, with no SH.

    ``spp`` cosine-weighted rays per normal through the scene's integrator (E = π · mean L): the
    independent reference for probes.

    Parameters
    ----------
    scene : str, os.PathLike or mitsuba.Scene
        A scene file or loaded scene.
    point : array_like
        The point (3,).
    normals : array_like
        Unit normals (M, 3) (normalized here).
    spp : int
        Rays per normal.
    seed : int
        Sampler seed.

    Returns
    -------
    tuple of numpy.ndarray
        (E, standard error), each (M, 3).

    Raises
    ------
    InputError
        Zero or non-finite normals, or a scene Mitsuba cannot load.
    """
    mi = backend.mitsuba()
    import drjit as dr

    from .reconstruct import as_directions

    sc, _ = _load(scene)
    ns = as_directions(normals, "measure_irradiance()").reshape(-1, 3)
    k = len(ns)
    n = k * spp
    idx = dr.arange(mi.UInt32, n)
    which = idx // spp
    nx, ny, nz = (mi.Float(np.ascontiguousarray(ns[:, a].astype(np.float32))) for a in range(3))
    normal = mi.Vector3f(dr.gather(mi.Float, nx, which), dr.gather(mi.Float, ny, which),
                         dr.gather(mi.Float, nz, which))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    local = mi.warp.square_to_cosine_hemisphere(sampler.next_2d())
    d = mi.Frame3f(normal).to_world(local)
    o = mi.Point3f(*(float(v) for v in np.asarray(point, float).ravel()))
    radiance, _, _ = sc.integrator().sample(sc, sampler, mi.RayDifferential3f(o, d))
    dr.eval(radiance)
    lum = np.stack([np.asarray(radiance[c], dtype=np.float64) for c in range(3)], -1).reshape(k, spp, 3)
    return math.pi * lum.mean(axis=1), math.pi * lum.std(axis=1, ddof=1) / math.sqrt(spp)


@dataclasses.dataclass(frozen=True, eq=False)
class ProbeGrid:
    """Probes on a regular grid over a box.

    Parameters
    ----------
    bbox : tuple
        (x0, y0, z0, x1, y1, z1).
    res : tuple
        (nx, ny, nz).
    radiance : numpy.ndarray
        (nx, ny, nz, N, 3) radiance coefficients.
    std_error : numpy.ndarray
        Their standard errors, same shape.
    inside : numpy.ndarray
        (nx, ny, nz) bool: probes inside geometry (skipped by :meth:`irradiance`).
    meta : dict
        Capture settings and provenance (saved as JSON by :func:`save_grid`; ``l_high``: the
        order the truncation figures come from).
    truncation : numpy.ndarray, optional
        (nx, ny, nz) each probe's truncation error of E (RMS over the sphere / mean E, bands
        l_max+1..l_high, noise taken out: :func:`shbake.diagnostics.noisy_truncation`); NaN where
        no light reaches a probe; None for grids saved without it.
    truncation_noise : numpy.ndarray, optional
        (nx, ny, nz) the noise's share of the plain figure, same bands.
    """

    bbox: tuple
    res: tuple
    radiance: np.ndarray
    std_error: np.ndarray
    inside: np.ndarray
    meta: dict
    truncation: np.ndarray | None = None
    truncation_noise: np.ndarray | None = None

    @property
    def l_max(self) -> int:
        return math.isqrt(self.radiance.shape[-2]) - 1

    def positions(self) -> np.ndarray:
        """The probe positions: the bbox corners and evenly spaced points between.

        Returns
        -------
        numpy.ndarray
            (nx, ny, nz, 3).

        Raises
        ------
        None
            Computed from bbox and res.
        """
        return grid_positions(self.bbox, self.res)

    def irradiance(self, points, normals) -> np.ndarray:
        """E at points for normals: trilinear in space between the probes, SH in direction.

        Probes flagged inside geometry are skipped and the weights renormalized.

        Parameters
        ----------
        points : array_like
            (M, 3) points.
        normals : array_like
            (M, 3) normals (normalized here).

        Returns
        -------
        numpy.ndarray
            (M, 3); NaN where all 8 surrounding probes are flagged or the point is outside the bbox.

        Raises
        ------
        InputError
            Zero or non-finite normals.
        UsageError
            Points and normals of different shapes.
        """
        from .irradiance import irradiance_coeffs
        from .reconstruct import as_directions, basis_matrix

        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = as_directions(normals, "ProbeGrid.irradiance()").reshape(-1, 3)
        if p.shape != n.shape:
            raise UsageError(f"ProbeGrid.irradiance(): points and normals must have the same "
                             f"shape, got {p.shape} and {n.shape}")
        lo, hi = np.array(self.bbox[:3]), np.array(self.bbox[3:])
        res = np.array(self.res)
        f = (p - lo) / np.where(hi > lo, hi - lo, 1.0) * np.maximum(res - 1, 1)
        outside = np.any((f < -1e-9) | (f > np.maximum(res - 1, 0) + 1e-9), axis=1)
        f = np.clip(f, 0, np.maximum(res - 1, 0))
        i0 = np.minimum(np.floor(f).astype(int), np.maximum(res - 2, 0))
        t = f - i0
        coeffs = np.zeros((len(p),) + self.radiance.shape[-2:])
        wsum = np.zeros(len(p))
        valid = ~self.inside
        for corner in range(8):
            off = np.array([(corner >> a) & 1 for a in range(3)])
            idx = np.minimum(i0 + off, res - 1)
            w = np.prod(np.where(off, t, 1 - t), axis=1) * valid[idx[:, 0], idx[:, 1], idx[:, 2]]
            coeffs += w[:, None, None] * self.radiance[idx[:, 0], idx[:, 1], idx[:, 2]]
            wsum += w
        with np.errstate(invalid="ignore", divide="ignore"):
            coeffs /= wsum[:, None, None]
        e_coeffs = irradiance_coeffs(np.moveaxis(coeffs, 0, 1))  # (N, M, 3)
        y = basis_matrix(n, self.l_max)  # (M, N)
        e = np.einsum("mk,kmc->mc", y, e_coeffs)
        e[(wsum <= 0) | outside] = np.nan
        return e

    def probe(self, ix: int, iy: int, iz: int) -> SH:
        """The SH of one probe of the grid.

        Parameters
        ----------
        ix, iy, iz : int
            Its indices.

        Returns
        -------
        SH
            Its coefficients with ``std_error``, its position in ``source`` and its
            diagnostics (the grid's truncation figure of this probe).

        Raises
        ------
        IndexError
            Indices outside the grid.
        """
        from .diagnostics import diagnose

        diag = diagnose(self.radiance[ix, iy, iz], self.l_max)
        if self.truncation is not None:
            t, noise = (float(a[ix, iy, iz]) for a in (self.truncation, self.truncation_noise))
            diag.update(truncation_rel_rmse=None if math.isnan(t) else t,
                        truncation_noise_rel_rmse=None if math.isnan(noise) else noise,
                        l_high=self.meta.get("l_high"))
        return SH(radiance=self.radiance[ix, iy, iz], std_error=self.std_error[ix, iy, iz],
                  source=dict(self.meta, position=self.positions()[ix, iy, iz].tolist()),
                  diagnostics=diag)


def grid_positions(bbox, res) -> np.ndarray:
    """(nx, ny, nz, 3) probe positions: the bbox corners and evenly spaced points between."""
    lo, hi = np.asarray(bbox[:3], float), np.asarray(bbox[3:], float)
    axes = [np.linspace(lo[a], hi[a], res[a]) if res[a] > 1 else np.array([(lo[a] + hi[a]) / 2])
            for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1)


def bake_grid(scene, bbox, res=(4, 4, 4), spp: int = 64, l_max: int = 2,
              height: int = CAPTURE_HEIGHT, batches: int = 16, seed: int = 0,
              quiet: bool = True, scheduler=None) -> ProbeGrid:
    """Probes on a regular grid over a box, traced in large vectorized batches of rays.

    Parameters
    ----------
    scene : str, os.PathLike or mitsuba.Scene
        A scene file or loaded scene (a path the workers can read, with ``scheduler``).
    bbox : sequence of float
        (x0, y0, z0, x1, y1, z1).
    res : sequence of int
        Probes per axis (nx, ny, nz).
    spp : int
        Rays per capture texel, a multiple of ``batches``.
    l_max : int
        Highest band.
    height : int
        Capture map height.
    batches : int
        Independent batches per probe.
    seed : int
        Sampler seed.
    quiet : bool
        No progress bar.
    scheduler : str or distributed.Client, optional
        Trace the chunks of rays on a Dask cluster: identical to a local run (same chunks and
        seeds); the workers get this process's settings.

    Returns
    -------
    ProbeGrid
        Radiance, standard errors and inside flags of every probe.

    Raises
    ------
    InputError
        A missing or unloadable scene.
    UsageError
        A bad bbox, res, spp, batches, height or l_max, or a loaded scene with a scheduler.
    """
    l_max = cv.check_l_max(l_max, "bake_grid()")
    _check(spp, batches, height, "bake_grid()")
    bbox = tuple(float(v) for v in bbox)
    res = tuple(int(v) for v in res)
    if len(bbox) != 6 or any(bbox[a + 3] < bbox[a] for a in range(3)):
        raise UsageError(f"bake_grid(): bbox must be x0,y0,z0,x1,y1,z1 with x0<=x1 etc., got {bbox}")
    if len(res) != 3 or min(res) < 1:
        raise UsageError(f"bake_grid(): res must be 3 positive integers, got {res}")
    from .settings import check_pixels

    n_probes = res[0] * res[1] * res[2]
    # the (probes, batches, N, 3) coefficient sets are held until the standard errors
    n_high = cv.n_coeffs(_l_high(l_max))
    check_pixels(n_probes * batches * n_high,
                 f"--res {','.join(map(str, res))}: {n_probes:,} probes x {batches} batches x "
                 f"{n_high} coefficients (to l {_l_high(l_max)}, for the truncation figure)",
                 unit="RGB values")
    if scheduler is None:
        sc, name = _load(scene)
    elif isinstance(scene, (str, os.PathLike)):
        name, sc = os.fspath(scene), os.path.abspath(os.fspath(scene))  # the workers load sc
        if not os.path.isfile(sc):
            raise InputError(f"{os.fspath(scene)}: no such scene file")
    else:
        raise UsageError(f"bake_grid(): with a scheduler, scene must be a path the workers can "
                         f"read, got {type(scene).__name__}")
    pos = grid_positions(bbox, res).reshape(-1, 3)
    from .render import _bar

    total = len(pos) * 2 * height * height * spp
    bar = _bar(total, "probes", quiet)
    coeffs, back = _coefficients(sc, pos, spp, height, batches, seed, _l_high(l_max), scheduler=scheduler,
                                 progress=(lambda k: bar.update(k)) if bar is not None else None)
    if bar is not None:
        bar.close()
    meta = {"scene": name, "spp": spp, "capture": [2 * height, height], "batches": batches,
            "seed": seed, "projection": "exact-bilinear", "variant": backend.variant()}
    probes = _probes_from_coefficients(coeffs, pos, back, meta, l_max, diagnostics=False)
    shape = res + (cv.n_coeffs(l_max), 3)
    from .diagnostics import noisy_truncation

    figures = np.full((len(coeffs), 2), np.nan)  # (P, 2): truncation, its noise (NaN: none)
    if _l_high(l_max) > l_max:
        for p, c in enumerate(coeffs):
            figures[p] = [np.nan if v is None else v for v in noisy_truncation(c.astype(np.float64), l_max)]

    return ProbeGrid(bbox=bbox, res=res,
                     radiance=np.stack([p.sh.radiance for p in probes]).reshape(shape),
                     std_error=np.stack([p.sh.std_error for p in probes]).reshape(shape),
                     inside=np.array([p.inside for p in probes]).reshape(res),
                     meta=dict(meta, backface_fraction=back.reshape(res).tolist(),
                               l_high=_l_high(l_max)),
                     truncation=figures[:, 0].reshape(res),
                     truncation_noise=figures[:, 1].reshape(res))


GRID_FORMAT = "shbake.grid/1"


def save_grid(grid: ProbeGrid, path) -> None:
    """Write a grid as ``.npz`` atomically: radiance, std_error, inside, positions and ``meta``
    (JSON: format, frame, basis, order, l_max, bbox, res, spp, capture, ...).

    Parameters
    ----------
    grid : ProbeGrid
        The grid.
    path : str or os.PathLike
        The output file.

    Raises
    ------
    OutputError
        The file cannot be written.
    """
    import json

    from .atomic import atomic_path

    meta = dict(grid.meta, format=GRID_FORMAT, frame=cv.FRAME, basis=cv.BASIS, order=cv.ORDER,
                l_max=grid.l_max, bbox=list(grid.bbox), res=list(grid.res))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            extra = {} if grid.truncation is None else {
                "truncation_rel_rmse": grid.truncation,
                "truncation_noise_rel_rmse": grid.truncation_noise}
            np.savez_compressed(fh, radiance=grid.radiance, std_error=grid.std_error,
                                inside=grid.inside, positions=grid.positions(),
                                meta=np.array(json.dumps(meta)), **extra)


def load_grid(path) -> ProbeGrid:
    """Read a grid written by :func:`save_grid`.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.npz`` file.

    Returns
    -------
    ProbeGrid
        The grid.

    Raises
    ------
    InputError
        A missing file, or one that is not a shbake probe grid (named).
    """
    import json

    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("radiance", "std_error", "inside")}
            for k in ("truncation_rel_rmse", "truncation_noise_rel_rmse"):
                arrays[k] = z[k].astype(np.float64) if k in z.files else None
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except Exception as e:
        raise InputError(f"{path}: not a shbake probe grid ({type(e).__name__}: {e})") from None
    if meta.get("format") != GRID_FORMAT:
        raise InputError(f"{path}: 'format' must be {GRID_FORMAT!r}, got {meta.get('format')!r}")
    res, n = tuple(meta["res"]), cv.n_coeffs(meta["l_max"])
    if arrays["radiance"].shape != res + (n, 3) or arrays["inside"].shape != res or any(
            arrays[k] is not None and arrays[k].shape != res
            for k in ("truncation_rel_rmse", "truncation_noise_rel_rmse")):
        raise InputError(f"{path}: arrays do not match res {res} and l_max {meta['l_max']}")
    keep = {k: v for k, v in meta.items() if k not in ("bbox", "res", "l_max", "format")}
    return ProbeGrid(bbox=tuple(meta["bbox"]), res=res, radiance=arrays["radiance"],
                     std_error=arrays["std_error"], inside=arrays["inside"].astype(bool), meta=keep,
                     truncation=arrays["truncation_rel_rmse"],
                     truncation_noise=arrays["truncation_noise_rel_rmse"])
