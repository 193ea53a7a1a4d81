"""Lighting fitted from images of a glTF 2.0 scene (shbake.fit with a .gltf/.glb scene,
shbake/fitscene.py): its perspective cameras are the sensors, in the node traversal order, each
of its image's size.

The scene is test_fit's floating sphere (radius 1, base colour 0.8, 0.7, 0.6, seen from +z and
-z at 3.6, 34° field of view, 32x32) as a glTF file: a UV sphere of 2208 triangles with smooth
normals, metallic 0, roughness 1 (Mitsuba's principled BSDF, gltfscene's material), two camera
nodes.  The images are renders of that glTF scene through ``load_gltf`` itself, lit by
test_fit.analytic_sky (band-limited to l <= 2, so the exact bake's 9 coefficients are the whole
lighting), 64 spp at fixed seeds; the fit renders its basis at 64 spp in 4 passes, path
max_depth 2 (the convex sphere has no interreflection: 2 is every path there is).

Tolerances are 4 of the fit's reported standard errors: with 27 coefficients a Gaussian error
passes all of them with probability ~0.998 (the sandwich standard error is itself uncertain,
which the 4σ bound absorbs; the seeds are fixed).  Over five sets of image and basis seeds the
largest |z| was 1.5-3.1 (weighted least squares, which shbake.fit no longer uses); the seeds
used here give 1.38.  The environment is not hidden in a
glTF scene (fitscene's docstring): the corners of each image see the sky directly and are
fitted too.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pygltflib
import pytest

import shbake
from shbake import backend, gltfscene
from tests.helpers import run_cli
from tests.test_fit import VIEWS, analytic_sky
from tests.test_gltf_scenes import Writer

SIZE = 32
ALBEDO = (0.8, 0.7, 0.6)
FOV_DEG = 34.0
DEPTH = 2
#: Image seeds and spp; the fit's basis seed and spp.
IMAGE_SEED, IMAGE_SPP, FIT_SEED, FIT_SPP = 1000, 64, 0, 64


def uv_sphere(n_lat: int = 24, n_lon: int = 48):
    """A unit UV sphere: vertices (also its normals) and triangles wound counter-clockwise
    seen from outside (glTF's front face); the poles' degenerate triangles left out."""
    th = np.linspace(0, math.pi, n_lat + 1)
    ph = np.linspace(0, 2 * math.pi, n_lon + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3)

    def at(i, j):
        return i * (n_lon + 1) + j

    tri = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)
            if i > 0:
                tri.append([a, b, d])
            if i < n_lat - 1:
                tri.append([b, c, d])
    tri = np.array(tri)
    q = v[tri]
    outward = np.einsum("ij,ij->i", np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), q.mean(1))
    assert (outward > 0).all()
    return v, tri


def sphere_gltf(path, base=ALBEDO, cameras=("+z", "-z"), aspect=None, ortho=False) -> str:
    """The sphere with one camera node per view (camera 0 shared), in that order."""
    w = Writer()
    v, f = uv_sphere()
    w.node(mesh=w.mesh(v, f, w.material(base), normals=v))
    w.g.cameras = [pygltflib.Camera(type="perspective", perspective=pygltflib.Perspective(
        yfov=math.radians(FOV_DEG), znear=0.1, aspectRatio=aspect))]
    if ortho:
        w.g.cameras.append(pygltflib.Camera(type="orthographic", orthographic=pygltflib.Orthographic(
            xmag=1.5, ymag=1.5, znear=0.1, zfar=10)))
        w.node(camera=1, translation=[3.6, 0, 0], rotation=[0, math.sqrt(0.5), 0, math.sqrt(0.5)])
    # glTF's camera looks along its -Z: at +z untransformed, at -z turned 180° about +Y
    turn = {"+z": None, "-z": [0, 1, 0, 0]}
    for view in cameras:
        origin = [float(c) for c in VIEWS[view][0].split(",")]
        w.node(camera=0, translation=origin, rotation=turn[view])
    return w.save(path)


def write_obj(path, v, f) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.writelines(f"v {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n" for p in v)
        fh.writelines(f"vn {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n" for p in v)
        fh.writelines(f"f {a}//{a} {b}//{b} {c}//{c}\n" for a, b, c in f + 1)


def sphere_xml(path, obj: str, views=("+z", "-z")) -> str:
    """The same scene written by hand as Mitsuba XML: the same triangles (an OBJ), the
    principled BSDF gltfscene makes of the material, ``lookat`` sensors (so the glTF camera's
    node transform and axis flip are checked against Mitsuba's own convention), the path
    integrator of max_depth DEPTH, the environment not hidden."""
    sensors = "".join(f"""
    <sensor type="perspective">
        <float name="fov" value="{FOV_DEG}"/><string name="fov_axis" value="y"/>
        <transform name="to_world"><lookat origin="{VIEWS[v][0]}" target="0, 0, 0"
            up="{VIEWS[v][1]}"/></transform>
        <film type="hdrfilm"><integer name="width" value="{SIZE}"/>
            <integer name="height" value="{SIZE}"/><string name="pixel_format" value="rgba"/>
            <rfilter type="box"/></film>
    </sensor>""" for v in views)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"""<scene version="3.0.0">
    <default name="envmap" value="env.exr"/>
    <integrator type="path"><integer name="max_depth" value="{DEPTH}"/></integrator>{sensors}
    <emitter type="envmap"><string name="filename" value="$envmap"/></emitter>
    <shape type="obj">
        <string name="filename" value="{obj}"/>
        <bsdf type="principled"><rgb name="base_color" value="{', '.join(map(str, ALBEDO))}"/>
            <float name="metallic" value="0"/><float name="roughness" value="1"/></bsdf>
    </shape>
</scene>
""")
    return str(path)


def render_views(gltf: str, env, spp: int = IMAGE_SPP, seed: int = IMAGE_SEED, size=SIZE):
    """Every camera of the glTF scene rendered through load_gltf (seeds seed, seed+1, ...)."""
    mi = backend.mitsuba()
    n = len(gltfscene.cameras(gltf))
    sc = gltfscene.load_gltf(gltf, env_image=env, max_depth=DEPTH, spp=1, films=[(size, size)] * n)
    return [np.array(mi.render(sc, sensor=i, spp=spp, seed=seed + i), dtype=np.float32)[..., :3]
            for i in range(n)]


def covered(size: int = SIZE) -> np.ndarray:
    """(size, size) bool: the pixels the sphere covers whole from 3.6 away (every corner of
    the pixel within its silhouette, asin(1/3.6) from the view axis)."""
    t = np.tan(math.radians(FOV_DEG / 2))
    edge = np.abs((np.arange(size) + 0.5) / size * 2 - 1) + 1 / size  # the far corner
    r = np.hypot(edge[:, None], edge[None, :]) * t
    return np.arctan(r) < math.asin(1 / 3.6)


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    """(folder, glTF path, image paths, the fit, the exact bake of the sky, the mask of the
    pixels the sphere covers whole)."""
    folder = tmp_path_factory.mktemp("gltf_fit")
    gl = sphere_gltf(folder / "sphere.gltf")
    paths = []
    for i, img in enumerate(render_views(gl, analytic_sky())):
        paths.append(str(folder / f"view{i}.exr"))
        shbake.write_exr(paths[-1], img)
    result = shbake.fit(gl, paths, l_max=2, spp=FIT_SPP, passes=4, seed=FIT_SEED,
                        max_depth=DEPTH)
    return folder, gl, paths, result, shbake.bake(analytic_sky(), l_max=2), covered()


def test_cameras_come_in_node_traversal_order(tmp_path):
    """Depth first, pre-order, children in their listed order: a camera on a child comes
    right after its parent's, before the next root's."""
    w = Writer()
    w.g.cameras = [pygltflib.Camera(type="perspective", perspective=pygltflib.Perspective(
        yfov=0.5, znear=0.1))]
    a = w.node(camera=0, translation=[1, 0, 0])
    w.node(camera=0, translation=[3, 0, 0])  # a second root
    w.node(parent=a, camera=0, translation=[1, 0, 0])  # a's child: world x = 2
    w.node(parent=a, camera=0, translation=[0, 5, 0])  # its second child
    gl = w.save(tmp_path / "order.gltf")
    cams = gltfscene.cameras(gl)
    assert [c.node for c in cams] == [0, 2, 3, 1]
    assert [tuple(c.world[:3, 3]) for c in cams] == [(1, 0, 0), (2, 0, 0), (1, 5, 0), (3, 0, 0)]
    # the sensors follow it, each of its own film size
    sc = gltfscene.load_gltf(gl, spp=1, films=[(8, 4), (6, 6), (4, 8), (2, 2)])
    got = [(tuple(int(v) for v in s.film().size()),
            tuple(float(x) for x in np.array(s.world_transform().matrix)[:3, 3].ravel()))
           for s in sc.sensors()]
    assert got == [((8, 4), (1, 0, 0)), ((6, 6), (2, 0, 0)), ((4, 8), (1, 5, 0)),
                   ((2, 2), (3, 0, 0))], got


def test_fit_of_a_gltf_scene_matches_the_exact_bake(sphere):
    """Every radiance coefficient within 4 reported standard errors of shbake.bake(sky)
    (measured: largest |z| 1.38); the standard errors within 3% of L00 (measured: at most
    2.3%, in L2,2, x² - y², which two views along z see least; ordinary least squares gives the
    sky seen directly in the corners, noiseless in both the images and the basis, no more weight
    than the sphere's pixels); every pixel of both views is fitted (the sphere and the sky
    around it)."""
    _, _, _, result, ref, _ = sphere
    z = (result.sh.radiance - ref.radiance) / result.sh.std_error
    assert np.abs(z).max() < 4, z
    rel = result.sh.std_error / ref.radiance[0]
    print(f"se/L00 max {rel.max():.4f} at {np.unravel_index(rel.argmax(), rel.shape)}; "
          f"|z| max {np.abs(z).max():.2f}")
    assert (rel <= 0.03).all(), rel
    assert result.pixels == (SIZE * SIZE,) * 2
    assert all(0 < r < 0.15 for r in result.residual), result.residual  # 0.076, 0.084


def test_the_same_scene_as_xml_gives_the_same_fit(sphere):
    """The same images fitted with the scene written by hand as XML (the same mesh as an
    OBJ, ``lookat`` sensors) agree with the glTF fit within 4·sqrt(se₁² + se₂²) (measured:
    largest |z| 0.63; the fits share their images, so the bound is conservative).  It has
    power: the images mirrored left-right (what a camera axis flipped in gltfscene would do)
    moved L1,1 by 2400 combined standard errors when tried."""
    folder, gl, paths, result, _, _ = sphere
    v, f = uv_sphere()
    write_obj(folder / "sphere.obj", v, f)
    xml = sphere_xml(folder / "sphere.xml", "sphere.obj")
    other = shbake.fit(xml, paths, l_max=2, spp=FIT_SPP, passes=4, seed=500)
    bound = 4 * np.sqrt(result.sh.std_error ** 2 + other.sh.std_error ** 2)
    diff = np.abs(result.sh.radiance - other.sh.radiance)
    assert (diff < bound).all(), diff / bound


def test_a_brighter_base_colour_is_far_outside_the_bound(sphere):
    """The control: the same images fitted with a glTF whose base colour is 10% brighter than
    the one rendered.  On every pixel L00 falls to 0.903-0.904 of the bake, 34 standard errors
    off (the sky seen directly in the corners holds it back only a little): the 4σ bound of
    the test above fails.  On the pixels the sphere covers whole (``mask=``), L00 falls by the
    10%: 0.911 of the bake (1/1.1 = 0.909; the principled BSDF's specular part does not scale
    with the base colour), 11.5 standard errors off."""
    folder, gl, paths, _, ref, sphere_only = sphere
    bright = sphere_gltf(folder / "bright.gltf", base=tuple(1.1 * c for c in ALBEDO))
    fits = {(g, mask is None): shbake.fit(g, paths, l_max=2, spp=FIT_SPP, passes=4,
                                          seed=FIT_SEED, max_depth=DEPTH, mask=mask)
            for g in (gl, bright) for mask in ((None, sphere_only) if g == bright
                                                 else (sphere_only,))}
    for every in (True, False):
        wrong = fits[bright, every]
        z = (wrong.sh.radiance - ref.radiance) / wrong.sh.std_error
        assert (np.abs(z[0]) > 8).all(), z[0]
    ratio = fits[bright, False].sh.radiance[0] / fits[gl, False].sh.radiance[0]
    assert np.allclose(ratio, 1 / 1.1, atol=0.01), ratio


def test_the_command_line_fits_a_glb(sphere, tmp_path):
    """``shbake fit scene.glb --image ... --max-depth``: the same file, as GLB."""
    _, _, paths, result, _, _ = sphere
    glb = sphere_gltf(tmp_path / "sphere.glb")
    out = tmp_path / "fit.json"
    r = run_cli("fit", glb, "--image", paths[0], "--image", paths[1], "--lmax", "2", "--spp",
                str(FIT_SPP), "--seed", str(FIT_SEED), "--max-depth", str(DEPTH), "-o", out)
    assert r.returncode == 0, r.stderr
    sh = shbake.read_json(out)
    # the same renders at the same seeds: the same fit (to float rounding)
    assert np.allclose(sh.radiance, result.sh.radiance, rtol=1e-5, atol=1e-7)


def _bad(tmp_path, *args):
    out = tmp_path / "never.json"
    r = run_cli("fit", *args, "--lmax", "1", "--spp", "4", "--passes", "2", "-o", out)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert not out.exists()
    return lines[0]


def test_bad_input_is_one_line_and_exit_2(sphere, tmp_path):
    _, _, paths, _, _, _ = sphere
    img = ["--image", paths[0]]
    one = sphere_gltf(tmp_path / "one.gltf", cameras=("+z",))
    line = _bad(tmp_path, one, *img, "--image", paths[1])
    assert "the scene has 1 camera(s) and --image has 2" in line, line
    w = Writer()
    v, f = uv_sphere(6, 12)
    w.node(mesh=w.mesh(v, f, w.material()))
    nocam = w.save(tmp_path / "nocam.gltf")
    assert "has no perspective camera" in _bad(tmp_path, nocam, *img)
    ortho = sphere_gltf(tmp_path / "ortho.gltf", cameras=("+z",), ortho=True)
    line = _bad(tmp_path, ortho, *img, *img)
    assert "cameras[1] (nodes[1]) is orthographic" in line, line
    wide = sphere_gltf(tmp_path / "wide.gltf", cameras=("+z",), aspect=1.5)
    line = _bad(tmp_path, wide, *img)
    assert paths[0] in line and "= 1 is not the aspectRatio 1.5" in line and "camera 0" in line \
        and "cameras[0]" in line, line
    near = sphere_gltf(tmp_path / "near.gltf", cameras=("+z",), aspect=1.009)
    assert shbake.fit(near, paths[:1], l_max=0, spp=2, passes=2).pixels  # within 1%: fitted
    xml = sphere_xml(tmp_path / "s.xml", "s.obj", views=("+z",))
    line = _bad(tmp_path, xml, *img, "--max-depth", "3")
    assert "--max-depth is for glTF scenes" in line, line
