"""A scene's image under every SH basis function at once: one Mitsuba render, one kernel.

What it computes
----------------
For every pixel p of a sensor, and every real SH basis function Y_k (k = l(l+1)+m, l <= l_max,
the basis of :mod:`shbake.conventions` as :func:`shbake.basis.sh_eval` evaluates it), the pixel's
value when the scene's environment is the signed radiance function

    L_k(ω) = s · Y_k(T⁻¹ ω)                                                              (1)

and every other emitter of the scene is off.  ω is the world direction a path escapes in, T the
``to_world`` of the scene's envmap emitter and s its ``scale`` (the identity and 1 when the scene
has no envmap emitter): exactly the frame and factor in which Mitsuba's envmap reads a lat-long
map (``EnvironmentMapEmitter::eval``: ``v = to_world⁻¹ · ω``, then ``direction_to_uv(v)``,
times ``scale``), and the lat-long map :func:`shbake.fit.basis_maps` writes holds Y_k at the texel
centres of ``conventions.latlong_directions``, i.e. Y_k of that v.  So the image of basis
function k is what :mod:`shbake.fit` renders as R(Y_k⁺) - R(Y_k⁻), less the bilinear
interpolation of the map (here Y_k is evaluated at the escape direction itself, so the matrix M
of :mod:`shbake.fit` is the identity) and with the whole sample budget on every k at once.  It is
Sloan, Kautz and Snyder's transfer vector [2] per pixel: the pixel under any lighting
Σ_k a_k Y_k is Σ_k a_k B_k(p) (plus what the scene's other emitters add, not rendered here).

The estimator
-------------
A path tracer [1, ch. 10; 3] with BSDF sampling only, traced as Mitsuba 3.9.1's ``path``
integrator (``src/integrators/path.cpp``) traces: the camera ray; at every surface vertex the
BSDF is sampled (``bsdf.sample`` with a default ``BSDFContext``, radiance transport; a one-sided
BSDF seen from behind returns a zero weight, as in Mitsuba) and the throughput multiplied by its
weight f·cos/pdf; a ray that leaves the scene at depth d adds

    throughput · L_k(ω)          for every k (3 AOV channels per k: RGB throughput × scalar Y_k)

Mitsuba's path integrator adds the environment both on BSDF-sampled escapes and by emitter
sampling, combined by MIS.  Emitter sampling is left out here: it is only variance reduction,
and BSDF sampling alone is unbiased for any environment (each escape's weight is the exact
f·cos/pdf).  For smooth L_k it costs little: measured on tests/test_fitbasis.py's diffuse
scenes at equal spp, a basis image's variance is 0.4-3.7x that of shbake.fit's signed pair
R(Y_k⁺) - R(Y_k⁻), which takes two renders that importance-sample the map, while the batch
renders all N images in about half the time of one such render (bench/run.py --fit).  It would
be poor for a small, bright light seen through near-delta BSDFs, which is not what a basis of
band-limited functions is.
Max depth is Mitsuba's (``max_depth`` = 1: only what the camera sees directly; 2: one bounce;
-1: unbounded, ended by Russian roulette), and so is the Russian roulette: from depth
``rr_depth`` on a path continues with probability min(0.95, max(throughput)·η²) and its
throughput is divided by it (unbiased).  ``hide_emitters``: a camera ray that leaves the scene
adds nothing, and a camera ray that meets an area emitter's shape passes through it (as
``PathIntegrator.skip_area_emitters`` describes); the pixel's alpha is Mitsuba's too (valid: the
camera saw something, or the environment is shown).  Measured against Mitsuba 3.9.1's own
renders, the pixels behind such an emitter do not agree (0.57 darker of 0.8 under a constant
sky), so :func:`shbake.fit.fit` renders a scene with an area emitter under ``hide_emitters``
through its maps route instead.  Other emitters (area, point, ...) are
never added.  Every sample is one path, so every Y_k gets all ``spp`` samples: the B_k are
correlated (the same paths), each as noisy as one render of the scene under L_k.

The film is the sensor's own (its size, its filter; the scenes use box filters, under which
Mitsuba jitters the ray in the pixel and weights every sample 1).  The sensor's ray weight is
not applied to AOVs by Mitsuba, so sensors whose ray weight is not 1 are refused (perspective,
thin-lens and orthographic cameras have weight 1 in RGB variants).

References
----------
[1] E. Veach. Robust Monte Carlo Methods for Light Transport Simulation. PhD thesis, Stanford
    1997, ch. 10 (path tracing; §10.4.1 Russian roulette) and ch. 9 (MIS, here not needed).
[2] P.-P. Sloan, J. Kautz, J. Snyder. Precomputed Radiance Transfer for Real-Time Rendering in
    Dynamic, Low-Frequency Lighting Environments. SIGGRAPH 2002, §4-5 (transfer vectors: the
    response to each SH basis function of the lighting).
[3] W. Jakob et al. Mitsuba 3, ``src/integrators/path.cpp`` (v3.9.1): the path integrator this
    one reproduces, without emitter sampling and without other emitters.
"""

from __future__ import annotations

import os
import re

import numpy as np

from . import backend
from .basis import sh_eval
from .conventions import check_l_max, n_coeffs
from .errors import InputError, UsageError

#: The seeds of one view of the fit's renders lie VIEW_STRIDE apart from the next view's.
VIEW_STRIDE = 1 << 16

#: The plugin name under which the integrator is registered with Mitsuba.
PLUGIN = "shbake_sh_basis"
#: Sensors whose sampled rays have weight 1 (Mitsuba does not weight AOVs by the ray weight).
UNIT_WEIGHT_SENSORS = ("PerspectiveCamera", "ThinLensCamera", "OrthographicCamera")
#: Mitsuba's max_depth = -1, as its integrators store it (uint32).
UNBOUNDED = 2 ** 32 - 1

_classes: dict = {}


def aov_names(l_max: int) -> list:
    """``["Y0.R", "Y0.G", "Y0.B", "Y1.R", ...]``: 3 channels per basis function, flat order k."""
    return [f"Y{k}.{c}" for k in range(n_coeffs(l_max)) for c in "RGB"]


def integrator_settings(scene, name=None) -> dict:
    """The settings of ``scene``'s integrator that :func:`render_basis` traces with.

    Parameters
    ----------
    scene : mitsuba.Scene
        A loaded scene whose integrator is Mitsuba's ``path``.
    name : str or os.PathLike, optional
        What messages call the scene (its file; Mitsuba keeps no name): default "the scene".

    Returns
    -------
    dict
        ``max_depth`` (int; -1 for unbounded), ``rr_depth`` (int), ``hide_emitters`` (bool).

    Raises
    ------
    InputError
        No integrator, or one that is not Mitsuba's ``path`` (named with its class).
    """
    integ = scene.integrator()
    where = _scene_name(scene, name)
    if integ is None:
        raise InputError(f"{where}: the scene has no integrator; the SH basis is traced as "
                         f"Mitsuba's path integrator traces it (add <integrator type=\"path\"/>)")
    kind = integ.class_name()
    if kind != "PathIntegrator":
        raise InputError(f"{where}: the scene's integrator is a {kind}; the batched SH basis "
                         f"reproduces only Mitsuba's path integrator (<integrator type=\"path\">)")
    text = str(integ)
    found = {}
    for key in ("max_depth", "rr_depth"):
        m = re.search(rf"\b{key}\s*=\s*(-?\d+)", text)
        if m is None:  # a Mitsuba whose PathIntegrator prints differently
            raise InputError(f"{where}: cannot read {key} from the scene's integrator "
                             f"({' '.join(text.split())})")
        found[key] = int(m.group(1))
    if found["max_depth"] >= UNBOUNDED:
        found["max_depth"] = -1
    found["hide_emitters"] = bool(integ.hide_emitters)
    return found


def _scene_name(scene, name=None) -> str:
    """What messages call the scene: ``name``, else its id if it has one, else 'the scene'."""
    if name is not None:
        return os.fspath(name)
    try:
        name = scene.id()
    except Exception:  # noqa: BLE001 - any Mitsuba object without an id
        name = ""
    return name or "the scene"


def environment_frame(scene, name=None):
    """(T⁻¹ as a 4x4 numpy matrix, scale) of the scene's envmap emitter; the identity and 1
    when the scene's environment is none or another kind (module docstring, eq. (1))."""
    mi = backend.mitsuba()
    env = scene.environment()
    if env is None or env.class_name() != "EnvironmentMapEmitter":
        return np.eye(4), 1.0
    params = mi.traverse(env)
    to_world = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    scale = float(np.array(params["scale"]).reshape(-1)[0])
    lin = to_world[:3, :3]
    if not np.allclose(lin.T @ lin, np.eye(3), atol=1e-4):
        # Mitsuba's envmap then reads the map at the un-normalised to_world⁻¹·ω (a distorted
        # map whose importance sampling does not match it): no function of direction to match
        raise InputError(f"{_scene_name(scene, name)}: the envmap emitter's to_world is not a "
                         f"rotation (its 3x3 part is {np.round(lin, 4).tolist()}); the SH basis "
                         f"is evaluated in the envmap's frame, which needs a rotation or "
                         f"reflection (a translation is ignored)")
    return np.linalg.inv(to_world), scale


def integrator_class():
    """The integrator class for the current Mitsuba variant (defined and registered once)."""
    mi = backend.mitsuba()
    variant = mi.variant()
    if variant in _classes:
        return _classes[variant]
    import drjit as dr

    class SHBasisIntegrator(mi.SamplingIntegrator):
        """The scene under every Y_k, l <= l_max, as 3 AOVs per k (:mod:`shbake.fitbasis`).

        Properties: ``l_max`` (int), ``max_depth`` (int, -1 unbounded), ``rr_depth`` (int),
        ``hide_emitters`` (bool), as Mitsuba's path integrator's."""

        def __init__(self, props):
            super().__init__(props)
            self.l_max = check_l_max(int(props.get("l_max", 2)), "render_basis()")
            depth = int(props.get("max_depth", -1))
            if depth < -1:
                raise UsageError(f"{PLUGIN}: max_depth={depth} must be -1 (unbounded) or >= 0")
            self.max_depth = UNBOUNDED if depth == -1 else depth
            self.rr_depth = int(props.get("rr_depth", 5))
            if self.rr_depth <= 0:
                raise UsageError(f"{PLUGIN}: rr_depth={self.rr_depth} must be > 0")
            self.hide = bool(props.get("hide_emitters", False))

        def aov_names(self):
            return aov_names(self.l_max)

        def to_string(self):
            return (f"SHBasisIntegrator[l_max = {self.l_max}, max_depth = {self.max_depth}, "
                    f"rr_depth = {self.rr_depth}, hide_emitters = {self.hide}]")

        def sample(self, scene, sampler, ray_, medium=None, active=True):
            inv, scale = environment_frame(scene)
            d, weight, valid = self._trace(scene, sampler, mi.Ray3f(ray_), mi.Bool(active))
            m = mi.ScalarMatrix3f(inv[:3, :3].tolist())
            v = m @ d  # the env-local direction of the escape (a vector: no translation)
            ys = sh_eval(v.x, v.y, v.z, self.l_max)
            w = dr.select(valid, weight * scale, 0.0)
            aovs = []
            for y in ys:
                aovs += [w.x * y, w.y * y, w.z * y]
            return mi.Spectrum(0.0), valid, aovs

        @dr.syntax
        def _trace(self, scene, sampler, ray, active):
            """The escape direction and weight of one path (zero weight: it did not escape or
            the escape does not count), and Mitsuba's valid flag (the pixel's alpha)."""
            import drjit as dr  # dr.syntax recompiles this function without the closure

            mi = backend.mitsuba()
            ctx = mi.BSDFContext()
            throughput = mi.Spectrum(1.0)
            eta = mi.Float(1.0)
            depth = mi.UInt32(0)
            prev_pdf_ok = mi.Bool(True)
            valid_ray = mi.Bool(not self.hide)
            esc_d = mi.Vector3f(0.0, 0.0, 1.0)
            esc_w = mi.Spectrum(0.0)
            if self.max_depth == 0:
                active = mi.Bool(False)
            if self.hide:
                # as path.cpp: a camera ray passes through area emitters' shapes
                si0 = scene.ray_intersect(ray, mi.RayFlags.Minimal, True, active)
                skip = active & si0.is_valid() & (si0.shape.emitter() != None)  # noqa: E711
                while skip:
                    ray = si0.spawn_ray(ray.d)
                    si0 = scene.ray_intersect(ray, mi.RayFlags.Minimal, False, skip)
                    skip &= si0.is_valid() & (si0.shape.emitter() != None)  # noqa: E711
            while active:
                # a symbolic loop: lanes whose 'active' is false keep their state
                si = scene.ray_intersect(ray, active)
                hit = si.is_valid()
                escaped = ~hit & prev_pdf_ok  # Mitsuba's envmap eval is masked by pdf > 0
                esc_d = dr.select(escaped, ray.d, esc_d)
                esc_w = dr.select(escaped, throughput, esc_w)
                active_next = (depth + 1 < self.max_depth) & hit
                bsdf = si.bsdf()
                bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(hit), sampler.next_2d(hit),
                                              hit)
                ray = si.spawn_ray(si.to_world(bs.wo))
                throughput = dr.select(active_next, throughput * bsdf_weight, throughput)
                eta = dr.select(active_next, eta * bs.eta, eta)
                valid_ray |= hit & ~mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
                prev_pdf_ok = bs.pdf > 0.0
                depth = dr.select(hit, depth + 1, depth)
                throughput_max = dr.max(throughput)
                rr_prob = dr.minimum(throughput_max * eta * eta, 0.95)
                rr_active = depth >= self.rr_depth
                rr_continue = sampler.next_1d() < rr_prob
                throughput = dr.select(rr_active, throughput * dr.rcp(rr_prob), throughput)
                active = active_next & (~rr_active | rr_continue) & (throughput_max != 0.0)
            ok = valid_ray & (dr.max(esc_w) != 0.0) & dr.all(dr.isfinite(esc_d))
            return esc_d, dr.select(ok, esc_w, 0.0), valid_ray

    mi.register_integrator(PLUGIN, lambda props: SHBasisIntegrator(props))
    _classes[variant] = SHBasisIntegrator
    return SHBasisIntegrator


def make_integrator(scene, l_max: int, name=None):
    """Our integrator with ``scene``'s path-integrator settings (:func:`integrator_settings`)."""
    mi = backend.mitsuba()
    s = integrator_settings(scene, name)
    environment_frame(scene, name)  # refused here, not inside the render
    integrator_class()
    return mi.load_dict({"type": PLUGIN, "l_max": int(l_max), "max_depth": s["max_depth"],
                         "rr_depth": s["rr_depth"], "hide_emitters": s["hide_emitters"]})


def _check_sensor(scene, i: int, name=None):
    sensors = scene.sensors()
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < len(sensors):
        raise UsageError(f"render_basis(): sensor {i!r} is not one of the scene's "
                         f"{len(sensors)} sensor(s) (0 .. {len(sensors) - 1})")
    kind = sensors[i].class_name()
    if kind not in UNIT_WEIGHT_SENSORS:
        raise InputError(f"{_scene_name(scene, name)}: sensor {i} is a {kind}; the batched SH "
                         f"basis needs a sensor whose rays have weight 1 "
                         f"({', '.join(UNIT_WEIGHT_SENSORS)})")
    return sensors[i]


@backend.serialized
def render_basis_view(scene, l_max: int, spp: int, seed: int, sensor: int = 0,
                      integrator=None, name=None) -> np.ndarray:
    """One sensor's image under every basis function (module docstring): (N, H, W, 3) float64.

    ``integrator``: one from :func:`make_integrator` (made from the scene when None)."""
    mi = backend.mitsuba()
    check_l_max(l_max, "render_basis()")
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise UsageError(f"render_basis(): spp={spp!r} must be a positive integer")
    s = _check_sensor(scene, sensor, name)
    if integrator is None:
        integrator = make_integrator(scene, l_max, name)
    n = n_coeffs(l_max)
    img = np.array(mi.render(scene, sensor=int(sensor), integrator=integrator, spp=int(spp),
                             seed=int(seed)), dtype=np.float64)
    film = s.film()
    base = 4 if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else 3
    if img.shape[-1] != base + 3 * n:
        raise InputError(f"{_scene_name(scene, name)}: sensor {sensor}'s film gives "
                         f"{img.shape[-1]} channels with {3 * n} AOVs, not {base} + {3 * n}; "
                         f"the basis needs an RGB or RGBA hdrfilm")
    h, w = img.shape[:2]
    return np.moveaxis(img[..., base:].reshape(h, w, n, 3), 2, 0)


def render_basis(scene, l_max: int, spp: int, seed: int, sensors=None,
                 name=None) -> np.ndarray:
    """The scene's image under every SH basis function, per sensor, in one render each.

    Parameters
    ----------
    scene : mitsuba.Scene
        A loaded scene whose integrator is Mitsuba's ``path`` (its max_depth, rr_depth and
        hide_emitters are used) and whose sensors have unit ray weight.
    l_max : int
        Highest band: N = (l_max+1)² basis functions.
    spp : int
        Samples per pixel (every basis function gets all of them: one path serves every k).
    seed : int
        Sampler seed, the same for every sensor (as :func:`shbake.fit` renders its views).
    sensors : sequence of int, optional
        The sensors to render (default: every sensor of the scene), all of one film size.
    name : str or os.PathLike, optional
        What messages call the scene (its file): default "the scene".

    Returns
    -------
    numpy.ndarray
        (views, N, H, W, 3) float64: ``[v, k, i, j, c]`` is pixel (row i, column j), channel c
        (R, G, B) of sensor ``sensors[v]`` when the environment is s·Y_k(T⁻¹ω) (module
        docstring, eq. (1)), k = l(l+1)+m, and no other emitter shines.

    Raises
    ------
    UsageError
        Bad l_max, spp or sensor index, or sensors of different film sizes
        (use :func:`render_basis_view` per sensor).
    InputError
        An integrator other than Mitsuba's path, a sensor without unit ray weight, a film
        that does not give RGB(A) + AOV channels.
    """
    check_l_max(l_max, "render_basis()")
    if sensors is None:
        sensors = range(len(scene.sensors()))
    sensors = list(sensors)
    sizes = {tuple(int(v) for v in _check_sensor(scene, i, name).film().crop_size())
             for i in sensors}
    if len(sizes) > 1:
        raise UsageError(f"render_basis(): the sensors' films have sizes {sorted(sizes)}; "
                         f"render_basis_view() renders one sensor at a time")
    integ = make_integrator(scene, l_max, name)
    return np.stack([render_basis_view(scene, l_max, spp, seed, i, integ, name)
                     for i in sensors])


__all__ = ["PLUGIN", "aov_names", "environment_frame", "integrator_class",
           "integrator_settings", "make_integrator", "render_basis", "render_basis_view"]


def view_seed(seed: int, view: int) -> int:
    """The sampler seed of view ``view`` in the render at ``seed``: every view its own (a
    render's seed is the same for every pixel index, so two views at one seed would share
    their sample patterns, and near-identical views their noise, which eq. (3') takes as
    independent).  The fit's renders take seeds seed .. seed + count - 1 per view, count <
    :data:`VIEW_STRIDE` (:func:`shbake.fit.fit` checks it)."""
    return int(seed) + int(view) * VIEW_STRIDE
