"""Cube maps (crosses, faces) and angular maps: the face convention pinned texel by texel,
exact per-texel integration against an independent dense reference, and consistency of the
same lighting stored in every layout (converted by shbake convert)."""

import math
import os

import numpy as np
import pytest

import shbake
from shbake import conventions as cv
from shbake import layouts
from shbake.basis import sh_eval_np
from shbake.texels import nodes_per_texel, project_angular, project_cube
from tests.helpers import run_cli, sun_map, write_exr

# The OpenGL 4.6 cube map table (§8.13, Table 8.19), written out literally: per face, the
# direction (not normalized) as a function of sc = 2s - 1 and tc = 2t - 1 (s by column, t by row
# with row 0 at the top of the file).
GL_TABLE = {
    "+X": lambda sc, tc: (1.0, -tc, -sc),
    "-X": lambda sc, tc: (-1.0, -tc, sc),
    "+Y": lambda sc, tc: (sc, 1.0, tc),
    "-Y": lambda sc, tc: (sc, -1.0, -tc),
    "+Z": lambda sc, tc: (sc, -tc, 1.0),
    "-Z": lambda sc, tc: (-sc, -tc, -1.0),
}


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _l1_direction(coeffs):
    """Direction of the l = 1 band: Y_1 = ½√(3/π) (-y, z, -x) in flat order 1, 2, 3."""
    c = coeffs[:, 1] if coeffs.ndim == 2 else coeffs
    return _unit([-c[3], -c[1], c[2]])


@pytest.mark.parametrize("face", range(6))
def test_each_face_pinned_by_a_single_bright_texel(face):
    """One bright texel near a corner of each face (n = 16): the baked l = 1 band points at
    the direction the OpenGL table gives for that texel, within the texel's own size."""
    n, i, j = 16, 2, 13  # column 2, row 13: sc < 0, tc > 0, so a swapped or mirrored axis shows
    faces = np.zeros((6, n, n, 3), np.float32)
    faces[face, j, i] = 1000.0
    sc, tc = (2 * i + 1) / n - 1, (2 * j + 1) / n - 1
    want = _unit(GL_TABLE[cv.CUBE_FACES[face]](sc, tc))
    got = _l1_direction(shbake.bake(faces, l_max=1, diagnostics=False).radiance)
    assert np.degrees(np.arccos(np.clip(got @ want, -1, 1))) < 0.5
    # and the mapping functions agree with the literal table, both ways
    assert np.allclose(cv.cube_to_dir(face, sc, tc), want, atol=1e-12)
    f, s2, t2 = cv.dir_to_cube(*want)
    assert (f, round(float(s2), 12), round(float(t2), 12)) == (face, round(sc, 12), round(tc, 12))


@pytest.mark.parametrize("layout", ["hcross", "vcross"])
def test_crosses_fold_into_a_cube_without_seams(layout):
    """Neighbouring pixels of a cross that lie in two faces point in neighbouring directions
    (within 2.5 texels): a face put in the wrong cell, or unrotated, breaks this."""
    n = 8
    (cw, ch), cells = cv.CROSSES[layout]
    dirs = np.full((ch * n, cw * n, 3), np.nan)
    centres = cv.cube_texel_centres(n)
    for f, (col, row, rot) in enumerate(cells):
        sc, tc = np.meshgrid(centres, centres)
        d = cv.cube_to_dir(f, sc, tc)
        dirs[row * n:(row + 1) * n, col * n:(col + 1) * n] = d[::-1, ::-1] if rot else d
    step = 2.5 * (2.0 / n)
    pairs = 0
    for a, b in ((dirs[:, :-1], dirs[:, 1:]), (dirs[:-1], dirs[1:])):
        ok = ~np.isnan(a[..., 0]) & ~np.isnan(b[..., 0])
        ang = np.arccos(np.clip(np.sum(a[ok] * b[ok], -1), -1, 1))
        assert ang.max() < step
        pairs += ok.sum()
    assert pairs == 2 * 6 * n * (n - 1) + (5 if layout == "hcross" else 5) * n


# The cross layouts, written out literally: face → (column, row) in faces, and whether the
# face is stored rotated by 180°.
CROSS_CELLS = {
    "hcross": {"+Y": (1, 0, False), "-X": (0, 1, False), "+Z": (1, 1, False), "+X": (2, 1, False),
               "-Z": (3, 1, False), "-Y": (1, 2, False)},
    "vcross": {"+Y": (1, 0, False), "-X": (0, 1, False), "+Z": (1, 1, False), "+X": (2, 1, False),
               "-Y": (1, 2, False), "-Z": (1, 3, True)},
}


@pytest.mark.parametrize("layout", ["hcross", "vcross"])
@pytest.mark.parametrize("face", cv.CUBE_FACES)
def test_cross_cells_pinned_by_a_single_bright_pixel(layout, face):
    """A bright pixel in each cell of a cross image bakes to the direction of the face texel the
    literal layout puts there (a rotated cell reverses both its rows and its columns)."""
    n, c, r = 8, 1, 6  # pixel within the cell
    col, row, rotated = CROSS_CELLS[layout][face]
    w, h = (4 * n, 3 * n) if layout == "hcross" else (3 * n, 4 * n)
    img = np.zeros((h, w, 3), np.float32)
    img[row * n + r, col * n + c] = 1000.0
    i, j = (n - 1 - c, n - 1 - r) if rotated else (c, r)
    want = _unit(GL_TABLE[face]((2 * i + 1) / n - 1, (2 * j + 1) / n - 1))
    got = _l1_direction(shbake.bake(img, l_max=1, diagnostics=False).radiance)
    assert np.degrees(np.arccos(np.clip(got @ want, -1, 1))) < 0.5


def test_texel_solid_angles_closed_form():
    for n in (1, 3, 16):
        om = cv.cube_texel_solid_angles(n)
        assert abs(6 * om.sum() - 4 * math.pi) < 1e-12
        assert np.allclose(om, om[::-1]) and np.allclose(om, om.T)
    # one texel against brute-force integration of dω = dsc dtc / ρ³
    n, i, j = 8, 1, 6
    x, w = np.polynomial.legendre.leggauss(64)
    a0, b0 = 2 * i / n - 1, 2 * j / n - 1
    sc, tc = np.meshgrid(a0 + (x + 1) / n, b0 + (x + 1) / n)
    brute = np.sum(np.outer(w, w) / n ** 2 / (1 + sc ** 2 + tc ** 2) ** 1.5)
    assert abs(cv.cube_texel_solid_angles(n)[j, i] - brute) < 1e-14


def _dense_cube_reference(faces, l_max, per_texel=24):
    """Σ over all six faces, evaluated directly (no face symmetry, no band matrices), of
    L · ∫ Y dω over each texel, in the *equi-angular* parametrization α = atan(sc), β = atan(tc)
    (dω = dα dβ / (ρ³ cos²α cos²β)), per_texel² Gauss nodes per texel, numpy float64."""
    n = faces.shape[1]
    x, w = np.polynomial.legendre.leggauss(per_texel)
    out = np.zeros((cv.n_coeffs(l_max), 3))
    edges = np.arctan(np.linspace(-1, 1, n + 1))
    for f in range(6):
        for j in range(n):
            b0, b1 = edges[j], edges[j + 1]
            beta = b0 + (x + 1) / 2 * (b1 - b0)
            for i in range(n):
                a0, a1 = edges[i], edges[i + 1]
                alpha = a0 + (x + 1) / 2 * (a1 - a0)
                al, be = np.meshgrid(alpha, beta)
                sc, tc = np.tan(al), np.tan(be)
                rho = np.sqrt(1 + sc ** 2 + tc ** 2)
                jac = 1 / (rho ** 3 * np.cos(al) ** 2 * np.cos(be) ** 2)
                ww = np.outer(w, w) * (a1 - a0) * (b1 - b0) / 4 * jac
                d = np.stack([_unit(GL_TABLE[cv.CUBE_FACES[f]](s, t)) for s, t in
                              zip(sc.ravel(), tc.ravel())])
                t_k = sh_eval_np(d, l_max).T @ ww.ravel()
                out += np.outer(t_k, faces[f, j, i])
    return out


@pytest.mark.parametrize("n,l_max", [(2, 6), (5, 4)])
def test_cube_projection_matches_a_dense_reference(rng, n, l_max):
    """Random cube maps: every coefficient within 1e-4·|L00| of the dense reference (the
    issue's bound); measured about 1e-12, the reference's own float64 error."""
    faces = rng.uniform(0, 1, (6, n, n, 3)).astype(np.float32)
    got = project_cube(faces, l_max)
    ref = _dense_cube_reference(faces.astype(np.float64), l_max)
    assert np.abs(got - ref).max() < 1e-9 * np.abs(ref[0]).max()


def test_cube_constant_prefix_and_parity(rng):
    c = project_cube(np.full((6, 7, 7, 3), 2.0, np.float32), 6)
    assert abs(c[0, 0] - 2 * math.sqrt(4 * math.pi)) < 1e-12 and np.abs(c[1:]).max() < 1e-12
    faces = rng.uniform(0, 1, (6, 12, 12, 3)).astype(np.float32)
    hi, lo = project_cube(faces, 6), project_cube(faces, 3)
    # lower l_max is a prefix, to rounding (each l_max has its own rule: nodes_per_texel)
    assert np.abs(hi[: cv.n_coeffs(3)] - lo).max() < 1e-12
    # antipodal map (d → -d swaps +X/-X etc. with each face mirrored in both axes): odd bands flip
    # (from the table: -d on an X or Z face is the opposite face with its rows reversed; on a
    # Y face, with its columns reversed)
    anti = faces[[1, 0, 3, 2, 5, 4]].copy()
    anti[[0, 1, 4, 5]] = anti[[0, 1, 4, 5]][:, ::-1]
    anti[[2, 3]] = anti[[2, 3]][:, :, ::-1]
    odd = cv.band_of_index(6) % 2 == 1
    assert np.allclose(project_cube(anti, 6), np.where(odd[:, None], -hi, hi), atol=1e-12)


@pytest.mark.slow
def test_nodes_per_texel_converge(rng):
    """The chosen rule agrees with twice the nodes (the fit behind nodes_per_texel)."""
    from shbake.texels import CUBE_FACE, _integrate

    for n, l_max in ((1, 2), (4, 8), (64, 16)):
        q = nodes_per_texel(n, l_max)
        a, wa = _integrate(CUBE_FACE, n, l_max, q, 0, 1, n)
        b, wb = _integrate(CUBE_FACE, n, l_max, min(2 * q, 48), 0, 1, n)
        assert np.abs(a - b).max() < 1e-10


@pytest.mark.slow
def test_angular_map_mapping_and_outside_pixels(rng):
    """Centre is +z, up in the image is +y, right is +x, halfway to the rim is the horizon;
    pixels outside the circle are ignored (here NaN)."""
    n = 33
    for (col, row), want in (((16, 16), (0, 0, 1)), ((16, 8), (0, 1, 0)), ((24, 16), (1, 0, 0)),
                             ((8, 16), (-1, 0, 0))):
        img = np.zeros((n, n, 3), np.float32)
        img[row, col] = 1000.0
        got = _l1_direction(shbake.bake(img, layout="angular", l_max=1, diagnostics=False).radiance)
        u, v = cv.angular_pixel_uv(n)
        assert np.allclose(cv.angular_to_dir(u[col], v[row]), _unit(cv.angular_to_dir(u[col], v[row])))
        assert got @ _unit(want) > math.cos(math.radians(6)), (col, row, got)
    img = rng.uniform(0, 1, (n, n, 3)).astype(np.float32)
    out = layouts.outside_mask(n)
    junk = img.copy()
    junk[out] = np.nan
    a = shbake.bake(img, layout="angular", l_max=3).radiance
    b = shbake.bake(junk, layout="angular", l_max=3).radiance
    assert np.array_equal(a, b)
    # a constant map: the disc's pixels cover 4π up to the slivers of pixels whose centre is
    # outside and the rim's kink (measured 3.4e-4 at n = 16, 1.5e-5 at n = 128)
    for n, tol in ((16, 5e-4), (128, 3e-5)):
        c = project_angular(np.ones((n, n, 3), np.float32), 2)
        assert abs(c[0, 0] / math.sqrt(4 * math.pi) - 1) < tol and np.abs(c[1:]).max() < 10 * tol


def test_mirror_and_flip_conventions(rng):
    img = sun_map(16)
    # mirror x of a lat-long map is its columns reversed (u → 1 - u), exactly
    assert np.allclose(shbake.bake(img, mirror="x").radiance, shbake.bake(img[:, ::-1]).radiance,
                       atol=1e-6)
    faces = rng.uniform(0, 1, (6, 8, 8, 3)).astype(np.float32)
    assert np.array_equal(shbake.bake(faces[:, ::-1], flip=True).radiance, shbake.bake(faces).radiance)
    with pytest.raises(ValueError, match="flip=True applies to cube layouts"):
        shbake.bake(img, flip=True)
    with pytest.raises(ValueError, match="mirror must be one of x, y, z, got .w."):
        shbake.bake(img, mirror="w")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """One lat-long sky (512×256, sun 45° up, σ = 0.25 rad) converted to every layout by
    `shbake convert`, at a little above the source's texel density."""
    d = tmp_path_factory.mktemp("layouts")
    src = write_exr(d / "ll.exr", {"RGB": sun_map(256, sun=(0.5, 0.5, 0.7))})
    sizes = {"hcross": 256, "vcross": 256, "faces": 256, "angular": 640, "latlong": 256}
    for to, size in sizes.items():
        out = d / ("faces" if to == "faces" else f"{to}.exr")
        r = run_cli("convert", src, "--to", to, "-o", out, "--size", size, "-q")
        assert r.returncode == 0, r.stderr
    return d


@pytest.mark.slow
def test_every_layout_bakes_to_the_same_coefficients(converted):
    """The same lighting as lat-long, crosses, six faces and angular: coefficients (l_max 4)
    within the conversion's own resampling error of the source's.  That error is measured by
    its fall with the target size: for faces 6.6e-4, 1.5e-4, 1.8e-5 of |L00| at N = 64, 128,
    256, for angular maps 2.2e-3, 5.0e-4, 7.1e-5 at 160, 320, 640 (the rim squeezes the far
    hemisphere).  The bounds are 3× the values at the sizes used here."""
    ref = shbake.bake(str(converted / "ll.exr"), l_max=4).radiance
    scale = np.abs(ref[0]).max()
    faces = [str(converted / "faces" / f"{f}.exr") for f in cv.CUBE_FILES]
    got = {"hcross": shbake.bake(str(converted / "hcross.exr"), l_max=4),
           "vcross": shbake.bake(str(converted / "vcross.exr"), l_max=4),
           "faces": shbake.bake(faces, layout="faces", l_max=4),
           "angular": shbake.bake(str(converted / "angular.exr"), layout="angular", l_max=4),
           "latlong": shbake.bake(str(converted / "latlong.exr"), l_max=4)}
    errs = {k: np.abs(v.radiance - ref).max() / scale for k, v in got.items()}
    for k in ("hcross", "vcross", "faces"):
        assert errs[k] < 6e-5, errs
    assert errs["angular"] < 2.2e-4, errs
    assert errs["latlong"] < 1e-6, errs  # same size: the resampling is the identity
    assert got["hcross"].source.layout == "hcross" and got["hcross"].source.layout_chosen == "auto"
    assert got["hcross"].source.projection == "exact-texel"


def test_convert_keeps_chromaticities_pixel_type_and_attributes(tmp_path):
    import OpenEXR

    rec2020 = (0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290)
    src = write_exr(tmp_path / "w.exr", {"RGB": sun_map(32).astype(np.float16)},
                    header={"chromaticities": rec2020, "owner": "shbake test"})
    out = tmp_path / "c.exr"
    r = run_cli("convert", src, "--to", "hcross", "-o", out, "--size", "16")
    assert r.returncode == 0, r.stderr
    assert "latlong -> hcross, size 16, float16" in r.stderr
    with OpenEXR.File(str(out)) as f:
        h, px = dict(f.header()), f.channels()["RGB"].pixels.copy()  # the binding clears them on close
    assert tuple(round(float(c), 4) for c in h["chromaticities"]) == rec2020
    assert h["owner"] == "shbake test" and px.dtype == np.float16 and px.shape == (48, 64, 3)
    # the converted file bakes (converted to Rec.709 on reading) like its source
    a, b = shbake.bake(src, l_max=1).radiance, shbake.bake(str(out), l_max=1).radiance
    assert np.abs(a - b).max() < 2e-2 * np.abs(a[0]).max()  # 16-texel faces from a 64×32 map


@pytest.mark.slow
def test_layout_errors_are_one_line(tmp_path):
    sq = write_exr(tmp_path / "sq.exr", {"RGB": np.ones((8, 8, 3), np.float32)})
    r = run_cli("bake", sq, "-o", tmp_path / "o.json")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "sq.exr: cannot tell the layout of a 8x8 image (square" in r.stderr
    assert f"choose one with --layout {'|'.join(shbake.layouts.names())}" in r.stderr  # the registry
    odd = write_exr(tmp_path / "odd.exr", {"RGB": np.ones((9, 10, 3), np.float32)})
    r = run_cli("bake", odd, "--layout", "hcross", "-o", tmp_path / "o.json")
    assert r.returncode == 2 and "a hcross is 4N x 3N pixels (N the face size), got 10x9" in r.stderr
    r = run_cli("bake", odd, "--layout", "vcross", "-o", tmp_path / "o.json")
    assert r.returncode == 2 and "a vcross is 3N x 4N pixels (N the face size), got 10x9" in r.stderr
    r = run_cli("bake", sq, sq, "--layout", "faces", "-o", tmp_path / "o.json")
    assert r.returncode == 2 and "--layout faces takes 6 inputs" in r.stderr
    r = run_cli("bake", *[sq] * 6, "--layout", "faces", "--jobs", "2", "-o", tmp_path / "o.json")
    assert r.returncode == 2 and "--layout faces bakes one map" in r.stderr
    with pytest.raises(shbake.InputError, match="no input file"):
        shbake.bake([])
    big = write_exr(tmp_path / "big.exr", {"RGB": np.ones((16, 16, 3), np.float32)})
    r = run_cli("bake", *[sq] * 3, big, sq, sq, "--layout", "faces", "-o", tmp_path / "o.json")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"big.exr: 16x16, but {sq} is 8x8: the six faces must be one size" in r.stderr
    assert not (tmp_path / "o.json").exists()
    r = run_cli("bake", sq, "--layout", "angular", "-o", tmp_path / "a.json")
    assert r.returncode == 0 and "wrote" in r.stderr and "(auto)" not in r.stderr  # chosen, not guessed
    assert os.path.exists(tmp_path / "a.json")
    cross = write_exr(tmp_path / "x.exr", {"RGB": np.ones((6, 8, 3), np.float32)})
    r = run_cli("bake", cross, "-o", tmp_path / "x.json")
    assert r.returncode == 0 and "layout hcross (auto)" in r.stderr


def test_convert_supersamples_when_shrinking_and_writes_atomically(tmp_path):
    """Columns alternating 0 and 2 (period 2 texels) shrunk to 8-px faces: supersampling
    (16×16 here) averages them to 1 within 0.05 (measured 0.03; point samples are 0..2).  An output folder
    that cannot be made (a file there) is one error line and no file; --to faces leaves six faces and nothing else."""
    img = np.zeros((256, 512, 3), np.float32)
    img[:, ::2] = 2.0
    src = write_exr(tmp_path / "stripes.exr", {"RGB": img})
    env = layouts.open(src)
    cross = layouts.resample(env, "hcross", 8)
    faces = layouts.faces_from_cross(cross, "hcross")
    assert abs(faces.mean() - 1) < 0.01 and np.abs(faces - 1).max() < 0.05
    (tmp_path / "nope").write_text("a file, not a folder")
    r = run_cli("convert", src, "--to", "hcross", "-o", tmp_path / "nope" / "x.exr")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is not a folder" in r.stderr
    assert (tmp_path / "nope").read_text() == "a file, not a folder"
    r = run_cli("convert", src, "--to", "faces", "-o", tmp_path / "f", "--size", "4", "-q")
    assert r.returncode == 0 and sorted(os.listdir(tmp_path / "f")) == sorted(f"{f}.exr" for f in cv.CUBE_FILES)


def test_batch_of_crosses_and_compare_refuses_them(tmp_path):
    """Several crosses bake in one batch (layout auto per file); compare, which renders with
    Mitsuba's lat-long envmap, refuses a cross with the conversion to run."""
    env = layouts.from_image(sun_map(32), "latlong")
    paths = []
    for k, to in enumerate(("hcross", "vcross")):
        paths.append(write_exr(tmp_path / f"c{k}.exr", {"RGB": layouts.resample(env, to, 16)}))
    r = run_cli("bake", *paths, "-o", f"{tmp_path}/out/", "--jobs", "2")
    assert r.returncode == 0 and "2 maps: 2 baked, 0 failed" in r.stdout, r.stderr
    assert [ln.split()[2] for ln in r.stdout.splitlines()[1:3]] == ["hcross", "vcross"]
    a, b = (shbake.read_json(tmp_path / "out" / f"c{k}.json") for k in (0, 1))
    assert a.source.layout == "hcross" and b.source.layout == "vcross"
    assert np.abs(a.radiance - b.radiance).max() < 1e-6 * np.abs(a.radiance[0]).max()
    r = run_cli("compare", paths[0], "-o", tmp_path / "rep")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "compare renders with Mitsuba's envmap, which is lat-long; this is a hcross map" in r.stderr


def test_convert_from_faces_round_trip(tmp_path):
    """faces → hcross → faces through the command line returns the same texels (a cube to a
    cube of the same size samples every texel at its centre)."""
    env = layouts.from_image(sun_map(32), "latlong")
    faces = layouts.resample(env, "faces", 8)
    paths = [write_exr(tmp_path / f"{n}.exr", {"RGB": f}) for n, f in zip(cv.CUBE_FILES, faces)]
    r = run_cli("convert", *paths, "--layout", "faces", "--to", "hcross", "-o", tmp_path / "x.exr", "-q")
    assert r.returncode == 0, r.stderr
    r = run_cli("convert", tmp_path / "x.exr", "--to", "faces", "-o", tmp_path / "back", "-q")
    assert r.returncode == 0, r.stderr
    back = np.stack([shbake.read_exr(tmp_path / "back" / f"{n}.exr").pixels
                     for n in cv.CUBE_FILES])
    assert np.allclose(back, faces, rtol=1e-6, atol=1e-7)
    r = run_cli("convert", *paths[:2], "--to", "hcross", "-o", tmp_path / "y.exr")
    assert r.returncode == 2 and "several inputs need -o OUTPUT_FOLDER" in r.stderr
    r = run_cli("convert", *paths[:2], "--layout", "faces", "--to", "hcross", "-o", tmp_path / "y.exr")
    assert r.returncode == 2 and "--layout faces takes 6 inputs" in r.stderr


def test_convert_size_as_the_written_images_shape(tmp_path):
    """convert --size takes the image's WxH where it is one of the target's shapes (a
    lat-long 256x128 is --size 128, an hcross 128x96 --size 32, a strip 16x96 --size 16), and
    refuses one no image of the target has, before any file is written."""
    from shbake.layouts.core import size_of

    assert [size_of(t, s) for t, s in (("latlong", (256, 128)), ("hcross", (128, 96)),
                                      ("vcross", (96, 128)), ("strip", (16, 96)),
                                      ("angular", (64, 64)), ("faces", (8, 8)))] == \
        [128, 32, 32, 16, 64, 8]
    src = write_exr(tmp_path / "m.exr", {"RGB": sun_map(16)})
    r = run_cli("convert", src, "--to", "hcross", "--size", "128x96", "-o", tmp_path / "c.exr")
    assert r.returncode == 0, r.stderr
    assert shbake.read_exr(tmp_path / "c.exr").pixels.shape == (96, 128, 3)
    r = run_cli("convert", src, "--to", "latlong", "--size", "300x128", "-o", tmp_path / "x.exr")
    assert r.returncode == 2 and "--size 300x128 is no latlong image's shape" in r.stderr
    assert not (tmp_path / "x.exr").exists()
