"""The albedo known up to one global scale (shbake.fit(free_scale=True), shbake/fitscale.py).

The images are Mitsuba renders (fixed seeds, 24x24) of test_fit's diffuse sphere lit by its
analytic sky (bands l <= 2: the exact bake's 9 coefficients are the whole lighting), rendered
with albedos 0.8 times those the fitted scene gives (s_true = 0.8).  Every tolerance is stated
against the noise the fit reports; the measured figures are in each test's docstring.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import shbake
from shbake import backend, fitbasis, fitscale
from shbake.render import load_file
from tests.helpers import run_cli
from tests.test_fit import analytic_sky, make_views, scene_xml
from tests.test_fit_lights import PLANE

SIZE = 24
GIVEN = "0.8, 0.7, 0.6"
TRUE = "0.64, 0.56, 0.48"  # 0.8 x GIVEN
S_TRUE = 0.8


def xml(views, albedo=GIVEN, hide=True, fov=34, depth=2, extra="") -> str:
    """test_fit's scene_xml with the sphere's albedo, hide_emitters, fov and max_depth set."""
    t = scene_xml(views, SIZE, extra).replace(f'value="{GIVEN}"', f'value="{albedo}"')
    t = t.replace('<boolean name="hide_emitters" value="true"/>',
                  f'<boolean name="hide_emitters" value="{str(hide).lower()}"/>')
    t = t.replace('<float name="fov" value="34"/>', f'<float name="fov" value="{fov}"/>')
    return t.replace('<integer name="max_depth" value="2"/>',
                     f'<integer name="max_depth" value="{depth}"/>')


def scenes(folder, views, spp: int, **kw):
    """(the scene as given, the images of the true one (albedo 0.8x), the exact bake)."""
    os.makedirs(folder, exist_ok=True)
    truth, given = os.path.join(folder, "truth.xml"), os.path.join(folder, "given.xml")
    plane = kw.pop("plane", False)
    with open(truth, "w", encoding="utf-8") as f:
        f.write(xml(views, TRUE, extra=PLANE.replace("0.5, 0.5, 0.5", "0.4, 0.4, 0.4")
                    if plane else "", **kw))
    with open(given, "w", encoding="utf-8") as f:
        f.write(xml(views, GIVEN, extra=PLANE if plane else "", **kw))
    sky = os.path.join(folder, "sky.exr")
    shbake.write_exr(sky, analytic_sky())
    mi = backend.mitsuba()
    sc = load_file(truth, envmap=sky)
    paths = []
    for i in range(len(views)):
        img = np.array(mi.render(sc, sensor=i, spp=spp, seed=1000 + i), dtype=np.float32)
        paths.append(os.path.join(folder, f"view{i}.exr"))
        shbake.write_exr(paths[-1], img[..., :3])
    return given, paths, shbake.bake(sky, l_max=2)


@pytest.fixture(scope="module")
def visible(tmp_path_factory):
    """Three views at a 60° field of view, the environment shown around the sphere."""
    return scenes(str(tmp_path_factory.mktemp("visible")), ["+z", "-z", "+x"], 128, hide=False,
                  fov=60)


def test_a_visible_environment_fixes_the_scale(visible):
    """The background pins the lighting, the sphere then its albedo: ŝ within 4 of its
    reported standard errors of 0.8, every coefficient within 4σ of the exact bake.  Measured
    (basis 128 spp in 4 passes): ŝ = 0.7986 ± 0.0015 (z -0.92) at seed 0, 0.8001 ± 0.0016
    (z 0.06) at seed 100; the largest coefficient |z| 1.7 and 2.1.  The control, the same fit
    with the albedo taken as given: L00 is 0.86-0.89 of the truth (the sphere's pixels want
    0.8, the background's 1), z -29 to -38, far outside the bound."""
    given, paths, ref = visible
    r = shbake.fit(given, paths, l_max=2, spp=128, passes=4, seed=0, free_scale=True)
    assert r.scale.reason is None and r.scale.relative_singular_value > 0.1, r.scale
    assert abs(r.scale.value - S_TRUE) < 4 * r.scale.std_error, r.scale
    assert r.scale.std_error < 0.01, r.scale
    z = (r.sh.radiance - ref.radiance) / r.sh.std_error
    assert np.abs(z).max() < 4, z
    assert len(r.scale.parameters) == 1 and r.scale.parameters[0].endswith("reflectance.value")
    plain = shbake.fit(given, paths, l_max=2, spp=128, passes=4, seed=0)
    z0 = (plain.sh.radiance[0] - ref.radiance[0]) / plain.sh.std_error[0]
    assert (z0 < -10).all(), z0
    assert (plain.sh.radiance[0] / ref.radiance[0] < 0.92).all()


def test_the_command_line_reports_the_fitted_scale(visible, tmp_path):
    given, paths, _ = visible
    out = tmp_path / "fit.json"
    args = [a for p in paths for a in ("--image", p)]
    r = run_cli("fit", given, *args, "--spp", "128", "--free-scale", "-o", out)
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stderr.splitlines() if "albedo scale:" in x]
    assert len(line) == 1 and line[0].strip().startswith("albedo scale: 0.7") \
        and line[0].endswith("(fitted)"), r.stderr
    data = json.loads(out.read_text())["fit"]["albedo_scale"]
    assert abs(data["value"] - S_TRUE) < 4 * data["std_error"] and data["reason"] is None


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    return make_views(str(tmp_path_factory.mktemp("hidden")), ["+z", "-z"], spp=64, size=SIZE)


def test_one_bounce_with_the_environment_hidden_is_unconstrained(hidden, tmp_path):
    """max_depth 2, no background, no other emitter: B(s) = s B(1) sample by sample (the
    common seeds), so the s column lies in the basis's span exactly (relative singular value
    0.0 measured): reported unconstrained, and the coefficients and covariance are the plain
    fit's (equal to the last bit measured; asked 1e-9 relative)."""
    scene, _, paths = hidden
    r = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=0, free_scale=True)
    p = shbake.fit(scene, paths, l_max=2, spp=64, passes=4, seed=0)
    assert r.scale.value is None and r.scale.std_error is None
    assert r.scale.reason == fitscale.ONE_BOUNCE and r.scale.relative_singular_value < 1e-3
    scale = np.abs(p.sh.radiance).max()
    assert np.abs(r.sh.radiance - p.sh.radiance).max() <= 1e-9 * scale
    assert np.allclose(r.covariance, p.covariance, rtol=1e-9, atol=0)
    out = tmp_path / "fit.json"
    c = run_cli("fit", scene, *[a for q in paths for a in ("--image", q)], "--free-scale",
                "-o", out)
    assert c.returncode == 0, c.stderr
    assert ("albedo scale: not constrained by these images (one bounce and the environment "
            "hidden): the coefficients are for the albedo as given, times 1/s") in c.stderr
    assert json.loads(out.read_text())["fit"]["albedo_scale"]["value"] is None


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    """The sphere on test_fit_lights' PLANE (both albedos 0.8x in the images), max_depth 3,
    the environment hidden, five views."""
    return scenes(str(tmp_path_factory.mktemp("plane")), ["+z", "+x", "-z", "-x", "+y"], 128,
                  depth=3, plane=True)


def test_interreflection_constrains_the_scale_weakly(plane):
    """With the environment hidden, only the second bounce (sphere <-> plane, degree 2 in s)
    tells the albedo's scale from the lighting's: the s column's part outside the basis's span
    is 0.032-0.034 of the largest singular value (three basis seeds), over fitscale.SCALE_RCOND
    (0.01), so s is fitted: ŝ is within 4σ of 0.8 and σ is about 4%: measured 0.847 ± 0.035,
    0.799 ± 0.036, 0.773 ± 0.031 at seeds 0, 100, 200 (largest coefficient |z| 1.2-2.1)."""
    given, paths, ref = plane
    w = shbake.fit(given, paths, l_max=2, spp=128, passes=4, seed=0, free_scale=True)
    assert 0.01 < w.scale.relative_singular_value < 0.1, w.scale
    assert len(w.scale.parameters) == 2  # the sphere's and the plane's reflectance
    assert abs(w.scale.value - S_TRUE) < 4 * w.scale.std_error, w.scale
    assert 0.01 < w.scale.std_error < 0.1, w.scale
    z = (w.sh.radiance - ref.radiance) / w.sh.std_error
    assert np.abs(z).max() < 4, z


@pytest.mark.parametrize("bsdf", ["diffuse", "principled"])
def test_the_polynomial_in_s_is_exact(plane, tmp_path, bsdf):
    """B(0.5) and F(0.5) interpolated from the nodes s = 0, 1, 2 equal a direct render with the
    albedos scaled by 0.5 at the same seeds: with common random numbers and no Russian
    roulette (max_depth 3 < rr_depth 5) every sample is itself the polynomial, so the
    difference is float rounding: RMS 4e-9 (diffuse) and 7e-9 (principled base_color, roughness
    0.6) measured for the basis, against a pass-to-pass noise of 0.011-0.013; asked below 1e-5
    of it.  F (a point light, Mitsuba's own path integrator) likewise."""
    given = plane[0]
    text = open(given, encoding="utf-8").read()
    if bsdf == "principled":
        text = text.replace(f'<bsdf type="diffuse"><rgb name="reflectance" value="{GIVEN}"/>',
                            f'<bsdf type="principled"><rgb name="base_color" value="{GIVEN}"/>'
                            f'<float name="roughness" value="0.6"/>')
    text = text.replace("</scene>", '<emitter type="point"><point name="position" x="1.5" '
                                    'y="1.5" z="2"/><rgb name="intensity" value="8"/>'
                                    '</emitter></scene>')
    path = tmp_path / "s.xml"
    path.write_text(text, encoding="utf-8")
    mi = backend.mitsuba()
    sc = load_file(str(path), envmap=os.path.join(os.path.dirname(given), "sky.exr"))
    albedo = fitscale.Albedo(mi, sc, path)
    assert any(k.endswith("base_color.value" if bsdf == "principled" else "reflectance.value")
               for k in albedo.keys)
    integ = fitbasis.make_integrator(sc, 2)
    nodes = fitscale.nodes_of(3)
    b, f = fitscale.render_nodes(mi, sc, albedo, nodes, 2, 2, 32, [7, 8], [9, 10], integ, path)
    w = fitscale.lagrange(nodes, 0.5)[0]
    bd, fd = fitscale.render_nodes(mi, sc, albedo, np.array([0.5]), 2, 2, 32, [7, 8], [9, 10],
                                   integ, path)
    for interp, direct in ((fitscale.at(b, w), bd[0]), (fitscale.at(f, w), fd[0])):
        noise = np.sqrt(((direct[0] - direct[1]) ** 2).mean() / 2)
        diff = np.sqrt(((interp - direct) ** 2).mean())
        assert noise > 0 and diff < 1e-5 * noise, (diff, noise)
    # the albedo is left as given
    assert np.allclose(np.array(albedo.params[albedo.keys[0]]).reshape(-1), [0.8, 0.7, 0.6], atol=1e-6)


def test_lagrange_weights_are_exact_at_the_nodes():
    nodes = fitscale.nodes_of(4)
    w, dw = fitscale.lagrange(nodes, 1.0)
    assert w.tolist() == [0.0, 1.0, 0.0, 0.0]
    x = 0.37
    vals = np.array([1 + 2 * t - t ** 3 for t in nodes])
    w, dw = fitscale.lagrange(nodes, x)
    assert abs(w @ vals - (1 + 2 * x - x ** 3)) < 1e-12
    assert abs(dw @ vals - (2 - 3 * x * x)) < 1e-12


def _bad(tmp_path, hidden, text=None, *extra):
    scene, _, paths = hidden
    if text is not None:
        scene = tmp_path / "bad.xml"
        scene.write_text(text, encoding="utf-8")
    out = tmp_path / "fit.json"
    r = run_cli("fit", scene, *[a for q in paths for a in ("--image", q)], "--free-scale",
                *extra, "-o", out)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()
    return r.stderr


def test_bad_input_is_one_line_and_exit_2(hidden, tmp_path):
    views = ["+z", "-z"]
    metal = xml(views).replace(f'<bsdf type="diffuse"><rgb name="reflectance" value="{GIVEN}"/>'
                               f'</bsdf>', '<bsdf type="conductor"/>')
    assert "--free-scale found no albedo parameter" in _bad(tmp_path, hidden, metal)
    assert "max_depth at most 5" in _bad(tmp_path, hidden, xml(views, depth=-1))
    assert "not unbounded (-1)" in _bad(tmp_path, hidden, xml(views, depth=-1))
    assert "not 6" in _bad(tmp_path, hidden, xml(views, depth=6))
    assert "--free-scale is fitted without a light (--lights 0)" in _bad(tmp_path, hidden, None, "--lights", "1")
    assert "--free-scale is not fitted with --regularize" in _bad(tmp_path, hidden, None, "--regularize", "0.1")
    direct = xml(views).replace('<integrator type="path">', '<integrator type="direct">') \
        .replace('<integer name="max_depth" value="2"/><boolean name="hide_emitters" '
                 'value="true"/>', '')
    assert "needs the batched basis" in _bad(tmp_path, hidden, direct)
    scene, _, paths = hidden
    with pytest.raises(shbake.UsageError, match=r"free_scale=True needs basis='batched'"):
        shbake.fit(scene, paths, free_scale=True, basis="maps")
    with pytest.raises(shbake.UsageError, match=r"free_scale=1 must be True or False"):
        shbake.fit(scene, paths, free_scale=1)
