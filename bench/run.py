"""shbake benchmarks: every figure is a ratio against a baseline timed in the same run.

    python bench/run.py            # full: 1024×512 and 4096×2048 maps, 5 repeats (about 8 min on 2 cores)
    python bench/run.py --quick    # 1024×512 and 2048×1024, 3 repeats (about 2 min)
    python bench/run.py --ibl      # only the image-based-lighting rows (printed; saved with --out)
    python bench/run.py --gltf     # only the glTF capture row (printed)
    python bench/run.py --fit      # only the lighting-fit rows: the fit, the batched basis
    python bench/run.py --grid     # only the 16x8x16 grid of the glTF room (printed, a progress bar)

Prints one table (work, shbake time, baseline, baseline time, ratio) and saves the raw numbers
to ``bench/results/<date>.json``; ``bench/readme_table.py`` makes the README's table from it.
Times are the median of the repeats after one warm-up run (which also fills Dr.Jit's kernel
cache), so they measure steady-state work, not compilation; the rows with a target
time the work and its baselines alternately (:func:`alternated`), so that the shared machine's
drift hits both.

Test maps: ``../shared/hdri/forest.exr`` upsampled (with 2 % multiplicative noise so ZIP cannot
exploit repeated pixels) where that file exists, otherwise a synthetic sky with noise; written
ZIP-compressed, float32, to a temporary folder.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import shbake  # noqa: E402
from shbake.project import project_latlong, project_latlong_reference  # noqa: E402

SHARED_MAP = os.path.join(ROOT, "..", "shared", "hdri", "forest.exr")


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (kernel compilation / cache load, page cache)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def alternated(fns, repeats: int) -> tuple:
    """The median time of each of ``fns``, called in turn ``repeats`` times after one warm-up
    each: on a shared machine, drift then hits the work and its baselines alike (the
    rows whose targets are ratios of them)."""
    for f in fns:
        f()
    times = [[] for _ in fns]
    for _ in range(repeats):
        for f, ts in zip(fns, times):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
    return tuple(statistics.median(ts) for ts in times)


def paired(fn, base, repeats: int) -> tuple:
    """(median time of fn, median time of base), called alternately (:func:`alternated`)."""
    return alternated((fn, base), repeats)


def make_map(height: int, rng) -> np.ndarray:
    width = 2 * height
    if os.path.exists(SHARED_MAP):
        base = shbake.read_exr(SHARED_MAP).pixels
        rows = (np.arange(height) * base.shape[0]) // height
        cols = (np.arange(width) * base.shape[1]) // width
        img = base[rows][:, cols]
    else:
        v = np.linspace(0, 1, height)[:, None, None]
        img = np.broadcast_to(np.array([0.4, 0.6, 1.0]) * (1.2 - v) * 2, (height, width, 3))
    img = img * rng.uniform(0.98, 1.02, img.shape)
    return np.ascontiguousarray(img, dtype=np.float32)


def write_zip(path: str, img: np.ndarray) -> str:
    shbake.write_exr(path, img, compression="ZIP")
    return path


def decode_only(path: str) -> np.ndarray:
    import OpenEXR

    return OpenEXR.File(path).channels()["RGB"].pixels


def dr_eval(x):
    """Evaluate ``x`` and wait for it: on the LLVM backend ``dr.eval`` only schedules a kernel
    that is already compiled (a cached 1 M-sample render "took" 23 ms), so a baseline timed
    without ``dr.sync_thread`` would time the launch, not the work."""
    import drjit as dr

    dr.eval(x)
    dr.sync_thread()
    return x


#: The environment of every process the bench starts (set in main()).  Where the machine sets
#: PYTHONDONTWRITEBYTECODE (this one does), a process would compile shbake's ~20 modules from
#: source at every start (~0.13 s here) while the decode-only baseline imports none of them; an
#: installed wheel has its bytecode, so the processes get a bytecode cache of their own in the
#: bench's temporary folder (PYTHONPYCACHEPREFIX), filled by the warm-up runs.
SUB_ENV = dict(os.environ)


def run_subprocess(args, env=None) -> None:
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env or SUB_ENV)


def run_parallel(commands) -> None:
    """Start every command at once and wait for all (the two-process baselines)."""
    procs = [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=SUB_ENV)
             for c in commands]
    for p in procs:
        if p.wait():
            raise subprocess.CalledProcessError(p.returncode, p.args)


def peer_pyshtools(img: np.ndarray, l_max: int):
    """The peer row: pyshtools' SHExpandDH (Driscoll-Healy quadrature) of the same lighting, or
    None where pyshtools is not installed (``pip install pyshtools``).

    pyshtools is given the map's own radiance function (Mitsuba's bilinear interpolant) at its
    DH nodes (n × 2n, colatitude π j / n from +z, longitude 2π i / 2n from +x), its setup not
    timed; its real orthonormal basis with csphase=-1 is shbake's (checked here at random
    directions, as a function of the unit vector), while its grid puts colatitude and longitude
    about z where shbake's maps put them about y: d_shbake = M d_pyshtools for the same pixel,
    so its coefficients come back into shbake's frame through :func:`shbake.frames.transform`.  Returns (time function, coefficients in shbake's frame).
    """
    try:
        import pyshtools
    except ImportError:
        return None
    from shbake import frames
    from shbake.conventions import latlong_lookup, sh_index
    from shbake.reconstruct import basis_matrix

    m = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    d = np.random.default_rng(5).normal(size=(16, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lat, lon = np.degrees(np.arcsin(d[:, 2])), np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    for l in range(l_max + 1):
        for mm in range(-l, l + 1):
            c = np.zeros((2, l_max + 1, l_max + 1))
            c[0 if mm >= 0 else 1, l, abs(mm)] = 1.0
            theirs = [pyshtools.expand.MakeGridPoint(c, a, b, norm=4, csphase=-1) for a, b in zip(lat, lon)]
            assert np.allclose(theirs, basis_matrix(d, l_max)[:, sh_index(l, mm)], atol=1e-12)
    n = img.shape[0]
    th, ph = np.pi * np.arange(n) / n, np.pi * np.arange(2 * n) / n
    t, p = np.meshgrid(th, ph, indexing="ij")
    dp = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)
    grid = [np.ascontiguousarray(g) for g in np.moveaxis(latlong_lookup(img, *np.moveaxis(dp @ m.T, -1, 0)), -1, 0)]

    def run():
        return [pyshtools.expand.SHExpandDH(g, norm=4, sampling=2, csphase=-1, lmax_calc=l_max) for g in grid]

    flat = np.zeros(((l_max + 1) ** 2, 3))
    for ch, cilm in enumerate(run()):
        for l in range(l_max + 1):
            for mm in range(-l, l + 1):
                flat[sh_index(l, mm), ch] = cilm[0 if mm >= 0 else 1, l, abs(mm)]
    return run, frames.transform(flat, m)


def gltf_room(path: str) -> str:
    """The Cornell-box-like room of ``scenes/cbox.xml`` as a glTF 2.0 file (pygltflib's
    writer): five walls, the square emissive lamp (KHR_materials_emissive_strength) and a
    perspective camera where cbox.xml's is."""
    import pygltflib as g

    blob, views, accs, meshes, nodes, mats = bytearray(), [], [], [], [], []

    def acc(arr, kind, ctype, target):
        data = np.ascontiguousarray(arr).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        extra = dict(min=arr.min(0).tolist(), max=arr.max(0).tolist()) if kind == "VEC3" else {}
        accs.append(g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(arr),
                               type=kind, **extra))
        return len(accs) - 1

    def quad(corners, mat):
        c = np.asarray(corners, np.float32)
        idx = np.array([0, 1, 2, 0, 2, 3], np.uint32)
        p = acc(c, "VEC3", g.FLOAT, 34962)
        meshes.append(g.Mesh(primitives=[g.Primitive(attributes=g.Attributes(POSITION=p),
                                                     indices=acc(idx, "SCALAR", g.UNSIGNED_INT, 34963),
                                                     material=mat)]))
        nodes.append(g.Node(mesh=len(meshes) - 1))

    for rgb in ((0.73, 0.73, 0.70), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)):
        mats.append(g.Material(pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=list(rgb) + [1], metallicFactor=0, roughnessFactor=1)))
    mats.append(g.Material(emissiveFactor=[1, 12 / 17, 4 / 17], extensions={
        "KHR_materials_emissive_strength": {"emissiveStrength": 17 * 683}}))
    quad([[-1, -1, 1], [1, -1, 1], [1, -1, -1], [-1, -1, -1]], 0)  # floor, facing +y
    quad([[-1, 1, -1], [1, 1, -1], [1, 1, 1], [-1, 1, 1]], 0)      # ceiling, facing -y
    quad([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1]], 0)  # back, facing +z
    quad([[-1, -1, 1], [-1, -1, -1], [-1, 1, -1], [-1, 1, 1]], 1)  # left (red), facing +x
    quad([[1, -1, -1], [1, -1, 1], [1, 1, 1], [1, 1, -1]], 2)      # right (green), facing -x
    s = 0.25
    quad([[-s, 0.99, -s], [s, 0.99, -s], [s, 0.99, s], [-s, 0.99, s]], 3)  # lamp, facing -y
    nodes.append(g.Node(camera=0, translation=[0, 0, 3.9]))
    doc = g.GLTF2(asset=g.Asset(version="2.0"), scene=0,
                  scenes=[g.Scene(nodes=list(range(len(nodes))))], nodes=nodes, meshes=meshes,
                  materials=mats, accessors=accs, bufferViews=views,
                  buffers=[g.Buffer(byteLength=len(blob))],
                  cameras=[g.Camera(type="perspective", perspective=g.Perspective(
                      yfov=float(np.radians(40)), znear=0.01))],
                  extensionsUsed=["KHR_materials_emissive_strength"])
    doc.set_binary_blob(bytes(blob))
    doc.save_binary(path)
    return path


def gltf_rows(tmp: str, reps: int) -> list:
    """Probe capture in the glTF room (:func:`gltf_room`) against ``mi.render`` of the same
    loaded scene through its camera: rays per second against samples per second, measured as
    the Cornell box's capture row is.  Target: ratio >= 0.85."""
    from shbake.gltfscene import load_gltf
    from shbake.probes import bake_probe

    mi = shbake.backend.mitsuba()
    scene = load_gltf(gltf_room(os.path.join(tmp, "cbox.glb")), spp=64, size=128)
    probe_rays = 2 * 64 * 64 * 64  # capture 128x64, 64 rays per texel
    render_samples = 128 * 128 * 64
    t_probe, t_rend = paired(lambda: bake_probe(scene, (0.1, 0.0, 0.2), spp=64, l_max=2),
                             lambda: np.asarray(mi.render(scene, spp=64)), reps)  # waits
    ratio = (probe_rays / t_probe) / (render_samples / t_rend)
    return [{"work": "probe capture, glTF room, depth 8 (rays/s)", "shbake_s": t_probe,
             "baseline": "mi.render, same glTF scene (samples/s)", "baseline_s": t_rend,
             "ratio": ratio, "note": f"{probe_rays / t_probe / 1e6:.2f} M rays/s vs "
                                     f"{render_samples / t_rend / 1e6:.2f} M samples/s; target "
                                     f"ratio >= 0.85"}]


def fit_scene(path: str, size: int) -> str:
    """A diffuse sphere (scenes/sphere.xml's) seen from four sides around it at size², one
    sensor each."""
    sensors = "".join(f"""
    <sensor type="perspective"><float name="fov" value="34"/>
        <transform name="to_world"><lookat origin="{o}" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="64"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{size}"/><integer name="height"
            value="{size}"/><string name="pixel_format" value="rgba"/><rfilter type="box"/></film>
    </sensor>""" for o in ("0, 0.6, 3.6", "3.6, 0.6, 0", "0, 0.6, -3.6", "-3.6, 0.6, 0"))
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"""<scene version="3.0.0"><default name="envmap" value="env.exr"/>
    <integrator type="path"><integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/></integrator>{sensors}
    <emitter type="envmap"><string name="filename" value="$envmap"/></emitter>
    <shape type="sphere"><bsdf type="diffuse"><rgb name="reflectance" value="0.8"/></bsdf></shape>
</scene>
""")
    return path


def fit_rows(tmp: str, reps: int) -> list:
    """A 9-coefficient fit (l_max 2) to 4 views at 128² with the default settings (the batched
    basis, 256 spp in 4 passes), against one 64-spp render of those 4 views (mi.render of each
    sensor, to numpy so the kernel has finished); target: the fit costs at most 20 such renders
    (ratio >= 0.05).  Beside it, the same fit at l_max 4 (25 coefficients: the batch grows by
    its output channels, not by renders) and with basis="maps" (the signed envmaps through
    Mitsuba's own integrator, 17 renders per pass at its default 64 spp in all)."""
    from shbake.render import load_file

    mi = shbake.backend.mitsuba()
    scene = fit_scene(os.path.join(tmp, "views.xml"), 128)
    d = shbake.latlong_directions(128, 64)
    sky = ((1 + 0.35 * d[..., 1:2] + 0.2 * d[..., 0:1]) * np.array([1.0, 0.9, 0.7])).astype(np.float32)
    sky_path = os.path.join(tmp, "sky.exr")
    shbake.write_exr(sky_path, sky)
    sc = load_file(scene, envmap=sky_path)
    images = []
    for i in range(4):
        images.append(os.path.join(tmp, f"view{i}.exr"))
        shbake.write_exr(images[-1], np.asarray(mi.render(sc, sensor=i, spp=64, seed=100 + i),
                                                dtype=np.float32)[..., :3])
    rows = []
    for work, kwargs in (
            ("fit: 9 coefficients from 4 views at 128^2 (batched basis, 256 spp, 4 passes)",
             {"l_max": 2}),
            ("fit: 25 coefficients (l_max 4), the same views and basis", {"l_max": 4}),
            ("fit: 9 coefficients, basis='maps' (17 signed envmaps, 64 spp, 4 passes)",
             {"l_max": 2, "basis": "maps"})):
        t_fit, t_render = paired(lambda: shbake.fit(scene, images, **kwargs),
                                 lambda: [np.asarray(mi.render(sc, sensor=i, spp=64))
                                          for i in range(4)], reps)
        rows.append({"work": work, "shbake_s": t_fit,
                     "baseline": "one 64-spp render of the 4 views (mi.render)",
                     "baseline_s": t_render, "ratio": t_render / t_fit,
                     "note": f"the fit costs {t_fit / t_render:.1f} renders of the views; "
                             f"target <= 20 renders (ratio >= 0.05)"})
    return rows


def basis_rows(tmp: str, reps: int) -> list:
    """The batched basis (:func:`shbake.fitbasis.render_basis`: the 9 basis images of l_max 2,
    4 views at 128², one 64-spp render of each view) against what :func:`shbake.fit` renders
    for the same basis: the 4 views under its 17 signed basis environments (Y_00 has no
    negative part), 64 spp each (mi.render, scenes loaded beforehand, to numpy).  Every basis
    image of the batch has all 64 samples too; ideal ratio 17 (one render instead of 17)."""
    from shbake import fitbasis
    from shbake.fit import basis_maps
    from shbake.render import load_file

    mi = shbake.backend.mitsuba()
    scene = fit_scene(os.path.join(tmp, "basis_views.xml"), 128)
    ys = basis_maps(2)
    scenes = []
    for k in range(ys.shape[0]):
        for sign in (1.0, -1.0):
            part = np.maximum(0.0, sign * ys[k])
            if not (part > 0).any():
                continue
            env = os.path.join(tmp, f"basis{k}{'p' if sign > 0 else 'n'}.exr")
            shbake.write_exr(env, np.repeat(part[..., None], 3, -1).astype(np.float32))
            scenes.append(load_file(scene, envmap=env))
    sc = scenes[0]
    t_batch, t_maps = paired(lambda: fitbasis.render_basis(sc, 2, 64, 0),
                             lambda: [np.asarray(mi.render(s, sensor=i, spp=64))
                                      for s in scenes for i in range(4)], reps)
    return [{"work": "batched SH basis: 9 basis images of 4 views at 128^2, 64 spp "
                     "(fitbasis.render_basis)", "shbake_s": t_batch,
             "baseline": f"the fit's {len(scenes)} signed basis envmaps, 64 spp each (mi.render)",
             "baseline_s": t_maps, "ratio": t_maps / t_batch,
             "note": f"one batched render costs {t_batch / t_maps * len(scenes):.2f} of the "
                     f"{len(scenes)} renders; ideal ratio {len(scenes)}"}]


#: The grid row's probes and capture: 256 rays per probe, read literally.  A probe's rays are
#: a 2h x h lat-long capture with spp rays a texel, split into batches >= 2 (its error bar), so
#: 2 h^2 spp = 256 takes (h, spp) = (8, 2) or (4, 8): height 8 is the finer map (the capture's
#: box-average bias falls 4x per doubling of the height) at the fewest rays a texel that still
#: give two batches.
GRID_RES = (16, 8, 16)
GRID_BBOX = (-0.9, -0.9, -0.9, 0.9, 0.9, 0.9)
GRID_HEIGHT, GRID_SPP, GRID_BATCHES = 8, 2, 2


def grid_rows(tmp: str, reps: int, quiet: bool = False) -> list:
    """A 16x8x16 probe grid of the glTF room (:func:`gltf_room`) at 256 rays per probe
    (:data:`GRID_HEIGHT`, :data:`GRID_SPP`), the command's defaults otherwise (l_max 2, 8
    cell-centre checks, dilation): its wall time, one run after a warm-up on a 2x2x2 grid (the
    kernels compile once), with ``bake_grid``'s progress bar (tqdm, on a terminal only); against
    ``mi.render`` of the same loaded scene as rays per second against samples per second."""
    from shbake.gltfscene import load_gltf
    from shbake.probes import bake_grid

    mi = shbake.backend.mitsuba()
    scene = load_gltf(gltf_room(os.path.join(tmp, "cbox.glb")), spp=64, size=128)
    kw = dict(spp=GRID_SPP, height=GRID_HEIGHT, batches=GRID_BATCHES, seed=0)
    bake_grid(scene, GRID_BBOX, res=(2, 2, 2), cell_checks=1, **kw)  # warm-up
    t0 = time.perf_counter()
    grid = bake_grid(scene, GRID_BBOX, res=GRID_RES, quiet=quiet, **kw)
    t_grid = time.perf_counter() - t0
    t_rend = timed(lambda: np.asarray(mi.render(scene, spp=64)), reps)
    n_probes = int(np.prod(GRID_RES)) + len(grid.cells.positions)
    per_probe = 2 * GRID_HEIGHT * GRID_HEIGHT * GRID_SPP
    rays = n_probes * per_probe
    render_samples = 128 * 128 * 64
    # the other reading, 256 rays a texel of the default 128x64 capture (2.1 M rays a probe,
    # over an hour here): timed at spp 2 and extrapolated linearly in the rays
    t0 = time.perf_counter()
    bake_grid(scene, GRID_BBOX, res=GRID_RES, quiet=quiet, spp=2, batches=2, seed=0)
    t_low = time.perf_counter() - t0
    low_rays = n_probes * 2 * 64 * 64 * 2
    full = t_low * 128  # spp 256 / spp 2, the rays' share of the time (the rest is not scaled)
    rows = [{"work": "grid 16x8x16, glTF room, 256 rays/probe (rays/s)", "shbake_s": t_grid,
             "baseline": "mi.render, same glTF scene (samples/s)", "baseline_s": t_rend,
             "ratio": (rays / t_grid) / (render_samples / t_rend),
             "note": f"wall {t_grid:.2f} s for {np.prod(GRID_RES)} probes + "
                     f"{len(grid.cells.positions)} cell checks; capture {2 * GRID_HEIGHT}x"
                     f"{GRID_HEIGHT}, spp {GRID_SPP}, {GRID_BATCHES} batches = {per_probe} rays "
                     f"a probe (256 exactly: height 8 is the finest map with 2 rays a texel, the "
                     f"fewest for 2 batches), plus 512 inside-test rays a probe; "
                     f"{rays / t_grid / 1e6:.2f} M capture rays/s vs "
                     f"{render_samples / t_rend / 1e6:.2f} M samples/s"}]
    rows.append({"work": "grid 16x8x16, glTF room, 128x64 capture at spp 2 (rays/s)",
                 "shbake_s": t_low, "baseline": "mi.render, same glTF scene (samples/s)",
                 "baseline_s": t_rend, "ratio": (low_rays / t_low) / (render_samples / t_rend),
                 "note": f"wall {t_low:.1f} s, {low_rays / t_low / 1e6:.2f} M capture rays/s; "
                         f"at 256 rays a texel (2.1 M a probe) extrapolated, not run: about "
                         f"{full / 60:.0f} min (128x this time)"})
    return rows


def ibl_rows(big: int, rng) -> list:
    """``shbake ibl``'s cost: a full 512² GGX chain (Bevy's roughnesses, log2 512 + 1 = 10 mips,
    4096 samples a texel, at most 2^25 a mip) of a 2·big × big map, each mip timed, against the
    default bake of the same map in the same run.  One timed run after a small warm-up (the
    kernels compile once): the chain takes tens of seconds."""
    from shbake.export import specular
    from shbake.ibl import ENGINES
    from shbake.ibl import core as ibl_core

    img = make_map(big, rng)
    env = shbake.load(img)
    bevy = ENGINES["bevy"]
    m = np.asarray(bevy.lookup)
    specular.chain(shbake.load(img[::16, ::16].copy()), 32, m, bevy.alphas(6))  # warm-up
    plan = specular.chain_plan(img[..., 0].size, 512, bevy.alphas(10), ibl_core.SAMPLES, ibl_core.BUDGET)
    ends = np.cumsum([6 * n * n * per for n, _, per in plan])
    stamps = []
    t0 = time.perf_counter()

    def progress(done, total):
        while len(stamps) < len(ends) and done >= ends[len(stamps)]:
            stamps.append(time.perf_counter() - t0)

    specular.chain(env, 512, m, bevy.alphas(10), samples=ibl_core.SAMPLES, progress=progress,
                   budget=ibl_core.BUDGET)
    t_chain = time.perf_counter() - t0
    per_mip = np.diff([0.0] + stamps)
    t_bake = timed(lambda: shbake.bake(img), 3)
    note = ("per mip (face: s) " + ", ".join(f"{n}: {t:.1f}" for (n, _, _), t in zip(plan, per_mip))
            + "; target <= 120 s for 4096x2048 -> 512")
    return [{"work": f"ibl: 512^2 GGX chain (10 mips) of a {2 * big}x{big} map", "shbake_s": t_chain,
             "baseline": "default bake() of the same map", "baseline_s": t_bake,
             "ratio": t_bake / t_chain, "note": note}]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller maps, fewer repeats (< 1 min)")
    ap.add_argument("--out", help="results JSON (default bench/results/<date>.json)")
    ap.add_argument("--ibl", action="store_true", help="only the image-based-lighting rows")
    ap.add_argument("--gltf", action="store_true", help="only the glTF capture row (printed)")
    ap.add_argument("--fit", action="store_true",
                    help="only the lighting-fit rows: the fit, the batched basis (printed)")
    ap.add_argument("--grid", action="store_true",
                    help="only the 16x8x16 grid of the glTF room (printed; a progress bar on a terminal)")
    args = ap.parse_args(argv)
    import warnings

    warnings.simplefilter("ignore", shbake.NegativePixelsWarning)  # the noisy test maps dip below 0
    reps = 3 if args.quick else 5
    big = 1024 if args.quick else 2048
    rng = np.random.default_rng(1)
    rows = []

    def row(work, ours, base_name, base, note=""):
        rows.append({"work": work, "shbake_s": ours, "baseline": base_name, "baseline_s": base,
                     "ratio": base / ours, "note": note})

    if args.gltf:
        with tempfile.TemporaryDirectory() as tmp:
            for r in gltf_rows(tmp, reps):
                print(f"{r['work']}: {r['shbake_s'] * 1e3:.1f} ms; {r['baseline']}: "
                      f"{r['baseline_s'] * 1e3:.1f} ms; ratio {r['ratio']:.2f}; {r['note']}")
        return 0

    if args.fit:
        with tempfile.TemporaryDirectory() as tmp:
            for r in fit_rows(tmp, reps) + basis_rows(tmp, reps):
                print(f"{r['work']}: {r['shbake_s']:.2f} s; {r['baseline']}: "
                      f"{r['baseline_s']:.3f} s; ratio {r['ratio']:.3f}; {r['note']}")
        return 0

    if args.grid:
        with tempfile.TemporaryDirectory() as tmp:
            for r in grid_rows(tmp, reps):
                print(f"{r['work']}: {r['shbake_s']:.2f} s; {r['baseline']}: "
                      f"{r['baseline_s'] * 1e3:.1f} ms; ratio {r['ratio']:.2f}; {r['note']}")
        return 0

    if args.ibl:
        rows = ibl_rows(big, rng)
        for r in rows:
            print(f"{r['work']}: {r['shbake_s']:.1f} s; {r['baseline']}: {r['baseline_s']:.2f} s; "
                  f"{r['note']}")
        if args.out:
            with open(args.out, "w") as fh:
                json.dump({"quick": args.quick, "rows": rows}, fh, indent=1)
        return 0

    with tempfile.TemporaryDirectory() as tmp:
        SUB_ENV.pop("PYTHONDONTWRITEBYTECODE", None)
        SUB_ENV["PYTHONPYCACHEPREFIX"] = os.path.join(tmp, "pycache")
        for h in (512, big):
            img = make_map(h, rng)
            size = f"{2 * h}x{h}"
            t_dr = timed(lambda: project_latlong(img, 2), reps)
            t_np = timed(lambda: project_latlong_reference(img, 2), max(1, reps // 2))
            t_sum = timed(lambda: img.sum(), reps)
            row(f"exact projection {size}, l_max 2", t_dr, "numpy float64, same exact projection",
                t_np, "ratio = speed-up; target >= 20x at 4096x2048")
            row(f"exact projection {size}, l_max 2", t_dr, "np.sum over the array (memory floor)",
                t_sum, "ratio < 1: shbake is this many floors")
        t8 = timed(lambda: project_latlong(img, 8), reps)
        row(f"exact projection {2 * big}x{big}, l_max 8", t8, "same at l_max 2",
            timed(lambda: project_latlong(img, 2), reps), "cost of 81 vs 9 coefficients")

        for l in (2, 8):
            t_bake, t_sum = paired(lambda: shbake.bake(img, l_max=l),
                                   lambda: img.sum(), 2 * reps)
            row(f"default bake(array) {2 * big}x{big}, l_max {l} (diagnostics on)", t_bake,
                "np.sum over the array (alternated with it)", t_sum,
                "target: <= 3x (l_max 2), <= 4x (l_max 8) one np.sum pass")
        small1k = make_map(512, rng)
        path1k = write_zip(os.path.join(tmp, "map1k.exr"), small1k)
        t_bake1k, t_dec1k = paired(lambda: shbake.bake(path1k, l_max=2), lambda: decode_only(path1k),
                                   3 * reps)
        row("default bake() of a ZIP 1024x512 EXR, in process", t_bake1k,
            "decoding it alone (alternated with it)", t_dec1k, "target: <= 1.3x the decode")
        peer = peer_pyshtools(small1k, 2)
        if peer is not None:
            run_peer, theirs = peer
            exact = project_latlong_reference(small1k, 2)
            ours = project_latlong(small1k, 2)
            scale = float(np.abs(exact[0]).max())
            err_p, err_o = (float(np.abs(c - exact).max()) / scale for c in (theirs, ours))
            row("exact projection 1024x512, l_max 2 (peer)", timed(lambda: project_latlong(small1k, 2), reps),
                "pyshtools SHExpandDH, the map at its DH nodes", timed(run_peer, reps),
                f"max error / |L00| against the exact projection: shbake {err_o:.1e}, pyshtools "
                f"{err_p:.1e} ({err_p / err_o:.0f}x)")
        else:
            print("(peer row skipped: pip install pyshtools)")

        path = write_zip(os.path.join(tmp, "map.exr"), img)
        t_bake, t_dec = paired(lambda: shbake.bake(path, l_max=2), lambda: decode_only(path), reps)
        row(f"bake() of a ZIP {2 * big}x{big} EXR, in process", t_bake, "decoding it alone",
            t_dec, "ratio >= 1/1.5 = 0.67 means bake <= 1.5x decode (target)")

        # the same lighting as a cube map (hcross, faces of about the same texel count)
        from shbake import layouts

        n_face = 256 if args.quick else 512
        small = make_map(512, rng)  # upsampled (1 sample a texel): quick to make
        cross = layouts.resample(layouts.from_image(small, "latlong"), "hcross", n_face)
        cpath = write_zip(os.path.join(tmp, "cross.exr"), cross)
        t0 = time.perf_counter()
        shbake.bake(cpath, l_max=2)  # the first bake at this face size builds its texel table
        t_cube_first = time.perf_counter() - t0
        t_cube = timed(lambda: shbake.bake(cpath, l_max=2), reps)
        row(f"bake() of a ZIP hcross EXR, 6x{n_face}^2 faces, in process", t_cube,
            "decoding it alone", timed(lambda: decode_only(cpath), reps),
            "exact per-texel projection to l_high 8 (the texel table is cached after the warm-up)")
        row(f"first bake() of that hcross file (builds the {n_face}^2 texel table)", t_cube_first,
            "the later bakes of it", t_cube, "ratio < 1: the first bake at a face size costs 1/ratio times a later one")

        cli = [sys.executable, os.path.join(ROOT, "cli.py"), "bake", path, "-q",
               "-o", os.path.join(tmp, "out.json")]
        dec = [sys.executable, "-c", f"import OpenEXR; OpenEXR.File({path!r}).channels()"]
        t_cli, t_cdec = paired(lambda: run_subprocess(cli), lambda: run_subprocess(dec), reps)
        row("`shbake bake` of the same file, new process", t_cli,
            "python -c 'decode it' (new process, alternated)", t_cdec,
            "target: <= 1.25x; end to end, interpreter and imports included")
        # VmHWM (peak RSS of this address space; ru_maxrss would inherit the parent's peak
        # across fork/exec), in kB, before and after the work.  The base is taken after a bake
        # of a 64x32 map, which pays the fixed JIT cost (LLVM, the thread pool, the kernels:
        # they take the map size as a parameter, so a 4k bake reuses them): the memory target counts
        # the peak above "the decoded image plus the fixed JIT cost".
        mem = ("import re, sys, warnings; sys.path.insert(0, {root!r}); import numpy as np; "
               "import shbake, OpenEXR; "
               "import shbake.baking, shbake.project, shbake.layouts.latlong, shbake.exr; "
               "rss = lambda: int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read())[1]); "
               "fixed = rss(); shbake.bake(np.ones((32, 64, 3), np.float32)); base = rss(); "
               "{work}; print(base, rss(), base - fixed)")
        peaks, fixed = {}, 0.0
        for name, work in (("decode", f"OpenEXR.File({path!r}).channels()"),
                           ("bake", f"shbake.bake({path!r})")):
            r = subprocess.run([sys.executable, "-c", mem.format(root=ROOT, work=work)],
                               capture_output=True, text=True, check=True, env=SUB_ENV)
            base, peak, jit = map(int, r.stdout.split())
            peaks[name], fixed = (peak - base) * 1024.0, max(fixed, jit * 1024.0)
        decoded = img.nbytes
        rows.append({"work": f"peak memory of bake() {2 * big}x{big}, above the fixed JIT cost",
                     "shbake_s": peaks["bake"], "baseline": "decoding alone",
                     "baseline_s": peaks["decode"], "ratio": peaks["decode"] / peaks["bake"],
                     "note": f"bytes, not seconds; bake = {peaks['bake'] / decoded:.2f}x the "
                             f"decoded image ({decoded / 2**20:.0f} MiB) above the fixed JIT cost "
                             f"({fixed / 2**20:.0f} MiB, a 64x32 bake first); target: <= 1.3x",
                     "unit": "bytes", "decoded_bytes": decoded, "fixed_jit_bytes": fixed})

        from shbake.frames import rotate_coeffs

        rot = shbake.axis_angle([0.3, 1.0, -0.2], 40.0)
        small = make_map(512, rng)
        t_reproj = timed(lambda: project_latlong(small, 2), reps)
        sets = rng.normal(size=(100_000, 9, 3))
        flat = np.ascontiguousarray(sets.transpose(1, 0, 2).reshape(9, -1))  # (9, 3e5 channels)
        t_one_r = timed(lambda: rotate_coeffs(flat, rot), reps)
        row("rotate 1e5 coefficient sets (l_max 2), one R", t_one_r,
            "re-project one 1024x512 map (l_max 2)", t_reproj, "ratio = maps re-projected per batch")
        rots = np.stack([shbake.axis_angle(a, 37.0) for a in rng.normal(size=(100_000, 3))])
        t_many = timed(lambda: rotate_coeffs(sets, rots), max(1, reps // 2))
        row("rotate 1e5 sets (l_max 2), 1e5 different R", t_many,
            "re-project one 1024x512 map (l_max 2)", t_reproj)
        c16 = rng.normal(size=(289, 3))
        fresh = iter([shbake.axis_angle(a, 40.0) for a in rng.normal(size=(4 * reps + 8, 3))])
        t16 = timed(lambda: rotate_coeffs(c16, next(fresh)), reps)  # a new R each call: uncached
        row("rotate one set at l_max 16", t16, "re-project one 1024x512 map (l_max 16)",
            timed(lambda: project_latlong(small, 16), reps))

        from shbake.compare import compare
        from shbake.render import DEFAULT_SCENE, load_scene, render_passes

        sky = make_map(128, rng)
        rep = {}
        sc = load_scene(DEFAULT_SCENE, sky, 256, 128)
        t_cmp, t_render = paired(lambda: rep.update(compare(sky, l_max=2, spp=256, size=128).metrics),
                                 lambda: render_passes(sc, 256, 8), reps)
        split = rep["timings"]
        row("compare 128x128, 256 spp, l_max 2 (whole)", t_cmp, "the beauty render alone",
            t_render, "target: compare <= 1.25x the render (ratio >= 0.8); split: "
            + ", ".join(f"{k[:-2]} {v * 1e3:.0f} ms" for k, v in split.items()))

        from shbake.probes import bake_grid, bake_probe

        mi = shbake.backend.mitsuba()
        cbox = os.path.join(ROOT, "scenes", "cbox.xml")
        cscene = mi.load_file(cbox, size="128")
        probe_rays = 2 * 64 * 64 * 64  # capture 128x64, 64 rays per texel
        t_probe = timed(lambda: bake_probe(cscene, (0.1, 0.0, 0.2), spp=64, l_max=2), reps)
        render_samples = 128 * 128 * 64
        t_rend = timed(lambda: dr_eval(mi.render(cscene, spp=64)), reps)
        rows.append({"work": "probe capture, Cornell box, depth 8 (rays/s)",
                     "shbake_s": t_probe, "baseline": "mi.render, same scene (samples/s)",
                     "baseline_s": t_rend, "ratio": (probe_rays / t_probe) / (render_samples / t_rend),
                     "note": f"{probe_rays / t_probe / 1e6:.2f} M rays/s vs "
                             f"{render_samples / t_rend / 1e6:.2f} M samples/s; ratio = rate vs rate"})
        t_grid = timed(lambda: bake_grid(cscene, (-0.5,) * 3 + (0.5,) * 3, res=(3, 3, 3), spp=16), reps)
        grid_rays = 27 * 2 * 64 * 64 * 16
        rows.append({"work": "grid 3x3x3 capture (rays/s)", "shbake_s": t_grid,
                     "baseline": "mi.render, same scene (samples/s)", "baseline_s": t_rend,
                     "ratio": (grid_rays / t_grid) / (render_samples / t_rend),
                     "note": f"{grid_rays / t_grid / 1e6:.2f} M rays/s"})
        rows.extend(gltf_rows(tmp, reps))
        rows.extend(grid_rows(tmp, reps))
        rows.extend(fit_rows(tmp, reps))
        rows.extend(basis_rows(tmp, reps))

        n_maps = 12 if args.quick else 50
        mdir = os.path.join(tmp, "maps")
        os.makedirs(mdir)
        small = make_map(512, rng)
        for k in range(n_maps):  # distinct maps: each rolled, so no two files are the same
            write_zip(os.path.join(mdir, f"m{k:02d}.exr"), np.ascontiguousarray(np.roll(small, 7 * k, axis=1)))
        maps = sorted(os.path.join(mdir, f) for f in os.listdir(mdir))

        def batch(jobs):
            out = os.path.join(tmp, f"out{jobs}", "")  # a folder: the trailing separator
            run_subprocess([sys.executable, os.path.join(ROOT, "cli.py"), "bake", *maps, "-o", out,
                            "--jobs", str(jobs), "-q"])

        halves = [maps[0::2], maps[1::2]]
        dec2 = [[sys.executable, "-c", "import sys, OpenEXR\nfor p in sys.argv[1:]: OpenEXR.File(p).channels()",
                 *h] for h in halves]
        # the floor under point 4 (bench/floor.py): the same maps decoded in one process with a
        # single Dr.Jit start, with and without the default bake's two kernels, and nothing
        # else; in the same alternation, so that all four share the decode-only pair's times
        floor = [sys.executable, os.path.join(ROOT, "bench", "floor.py")]
        t1, t2, t_dec2, t_fk, t_fs = alternated(
            (lambda: batch(1), lambda: batch(2), lambda: run_parallel(dec2),
             lambda: run_parallel([floor + ["--kernels", *maps]]), lambda: run_parallel([floor + maps])),
            reps)
        row(f"`shbake bake` {n_maps} maps 1024x512, --jobs 2", t2, "--jobs 1", t1,
            "ratio = speed-up of 2 processes on 2 cores; target >= 1.6x (50 maps)")
        mb = sum(os.path.getsize(m_) for m_ in maps) / 1e6
        row(f"`shbake bake` {n_maps} maps, --jobs 2 (throughput)", t2,
            "2 decode-only processes, half the maps each (alternated)", t_dec2,
            f"target: >= 0.85; {n_maps / t2:.1f} maps/s, {mb / t2:.1f} MB/s against "
            f"{n_maps / t_dec2:.1f} maps/s, {mb / t_dec2:.1f} MB/s")
        row(f"floor: {n_maps} maps decoded, one Dr.Jit start, a bake's two kernels", t_fk,
            "2 decode-only processes, half the maps each (alternated)", t_dec2,
            "the batch target: a batch that bakes is slower than this (no header checks, "
            "diagnostics or JSON)")
        row(f"floor: {n_maps} maps decoded, one Dr.Jit start, no kernels", t_fs,
            "2 decode-only processes, half the maps each (alternated)", t_dec2,
            "decoding in 2 threads of one process, plus starting shbake and Dr.Jit")
        try:
            import distributed
        except ImportError:
            distributed = None
            print("(Dask row skipped: pip install 'shbake[dask]')")
        if distributed is not None:
            from shbake.batch import bake_many

            with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                          dashboard_address=None) as cluster, \
                    distributed.Client(cluster) as client:
                outd = os.path.join(tmp, "dask")
                t_dask, t_dec2d = paired(lambda: bake_many(maps, outd, scheduler=client),
                                         lambda: run_parallel(dec2), reps)
            row(f"bake_many {n_maps} maps on a Dask LocalCluster (2 workers)", t_dask,
                "2 decode-only processes, half the maps each (alternated)", t_dec2d,
                f"target: >= 0.85; {n_maps / t_dask:.1f} maps/s, {mb / t_dask:.1f} MB/s (warm cluster) "
                f"against {n_maps / t_dec2d:.1f} maps/s")

        one = [sys.executable, os.path.join(ROOT, "cli.py"), "bake", maps[0], "-q", "-o",
               os.path.join(tmp, "one.json")]

        def cold():  # an empty Dr.Jit kernel cache: a fresh HOME (the cache is ~/.drjit)
            home = tempfile.mkdtemp(dir=tmp)
            run_subprocess(one, env=dict(SUB_ENV, HOME=home))

        row("first bake in a new process, empty kernel cache", timed(cold, 1),
            "the same with a warm cache", timed(lambda: run_subprocess(one), reps),
            "ratio < 1: the share of a cold start that is kernel compilation")

        rows.extend(ibl_rows(big, rng))

        ver = [sys.executable, os.path.join(ROOT, "cli.py"), "--version"]
        row("cold start: `shbake --version`", timed(lambda: run_subprocess(ver), reps),
            "python -c pass", timed(lambda: run_subprocess([sys.executable, "-c", "pass"]), reps))

    print(f"{'work':<46} {'shbake':>9}  {'baseline':<40} {'time':>9} {'ratio':>8}  "
          f"(ratio = baseline / shbake; x = shbake / baseline)")
    for r in rows:
        if "rays/s" in r["work"]:
            print(f"{r['work']:<46} {r['shbake_s'] * 1e3:>7.1f}ms  {r['baseline']:<40} "
                  f"{r['baseline_s'] * 1e3:>7.1f}ms {r['ratio']:>8.2f}  {r['note']}")
            continue
        if r.get("unit") == "bytes":
            print(f"{r['work']:<46} {r['shbake_s'] / 2**20:>6.0f}MiB  {r['baseline']:<40} "
                  f"{r['baseline_s'] / 2**20:>6.0f}MiB {r['ratio']:>8.2f}  {r['note']}")
            continue
        print(f"{r['work']:<46} {r['shbake_s'] * 1e3:>7.1f}ms  {r['baseline']:<40} "
              f"{r['baseline_s'] * 1e3:>7.1f}ms {r['ratio']:>8.2f}  x{1 / r['ratio']:.2f}  {r['note']}")
    machine = {"platform": platform.platform(), "python": platform.python_version(),
               "cpus": os.cpu_count(), "variant": shbake.variant(),
               "shared_map": os.path.exists(SHARED_MAP)}
    out = args.out or os.path.join(ROOT, "bench", "results",
                                   f"{datetime.date.today().isoformat()}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"machine": machine, "quick": args.quick, "repeats": reps, "rows": rows}, fh,
                  indent=1)
    print(f"\nmachine: {machine}\nsaved {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
