"""The ``shbake`` command line: a thin shell over the :mod:`shbake` API.

Exit status: 0 success; 2 bad usage or bad input (one line on stderr naming the file and the
problem, no traceback unless ``--debug``, no output file left behind); 3 the backend cannot
run here (e.g. an unsupported libLLVM); 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings

EXIT_USAGE = 2
EXIT_BACKEND = 3
EXIT_INTERRUPT = 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _lmax(text: str) -> int:
    from shbake.conventions import L_MAX_LIMIT

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--lmax must be an integer in [0, {L_MAX_LIMIT}], got {text!r}") from None
    if not 0 <= value <= L_MAX_LIMIT:
        raise argparse.ArgumentTypeError(f"--lmax must be in [0, {L_MAX_LIMIT}], got {value}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"--clamp must be a positive finite number, got {text!r}")
    return value


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT, e.g. 256x128, got {text!r}") from None
    if w < 1 or h < 2 or w * h > 1 << 26:
        raise argparse.ArgumentTypeError(f"--size must be at least 1x2 and at most 2^26 pixels, got {text!r}")
    return w, h


def _floats(n: int, what: str):
    def parse(text: str):
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) != n or not all(map(__import__("math").isfinite, vals)):
            raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers, got {text!r}")
        return vals
    return parse


def _add_rotation_args(p, required: bool) -> None:
    g = p.add_argument_group("rotation (as Mitsuba's envmap to_world; values may start with '-', "
                             "as in --matrix -0.5,... or --matrix=-0.5,...)")
    g.add_argument("--axis", type=_floats(3, "--axis"), metavar="X,Y,Z",
                   help="rotation axis (normalized), with --angle")
    g.add_argument("--angle", type=float, metavar="DEG", help="rotation angle in degrees about --axis")
    g.add_argument("--euler-zyz", type=_floats(3, "--euler-zyz"), metavar="A,B,G",
                   help="R = Rz(A)·Ry(B)·Rz(G), degrees")
    g.add_argument("--matrix", type=_floats(9, "--matrix"), metavar="R00,...,R22",
                   help="row-major 3x3 rotation (orthonormal, det +1, to 1e-4)")
    p.set_defaults(rotation_required=required)


def _rotation(args, parser):
    """The rotation the arguments ask for, or None; usage errors exit 2 in one line."""
    from shbake.errors import InputError
    from shbake.rotate import axis_angle, check_rotation, euler_zyz_to_matrix

    given = [n for n in ("axis", "euler_zyz", "matrix") if getattr(args, n) is not None]
    if len(given) > 1:
        parser.error("give one of --axis/--angle, --euler-zyz, --matrix")
    if (args.axis is None) != (args.angle is None):
        parser.error("--axis and --angle go together")
    if not given:
        if args.rotation_required:
            parser.error("give a rotation: --axis X,Y,Z --angle DEG, --euler-zyz A,B,G or --matrix R00,...,R22")
        return None
    try:
        if args.axis is not None:
            return axis_angle(args.axis, args.angle)
        if args.euler_zyz is not None:
            return euler_zyz_to_matrix(*args.euler_zyz)
        return check_rotation(__import__("numpy").array(args.matrix).reshape(3, 3), "--matrix")
    except ValueError as e:
        raise InputError(str(e)) from None


def _check_output(path: str | None) -> None:
    """Fail before any work if an output cannot be written (missing folder, no permission)."""
    from shbake.atomic import check_writable

    if path is not None:
        check_writable(path)


def cmd_bake_many(args) -> int:
    from shbake import batch
    from shbake.atomic import make_folder

    if args.irradiance_map:
        args.parser.error("--irradiance-map takes one input")
    if _rotation(args, args.parser) is not None:
        args.parser.error("rotation options take one input (rotate the JSON files afterwards)")
    if not args.output:
        args.parser.error("several inputs need -o OUTPUT_FOLDER")
    make_folder(args.output)  # several inputs write one JSON each there
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        tqdm.monitor_interval = 0  # no monitor thread: workers can then be forked (batch.start_method)
        bar = tqdm(total=len(args.input), desc="maps", unit="map", leave=False)
    options = {"l_max": args.lmax, "window": args.window, "layer": args.layer, "nan": args.nan,
               "clamp": args.clamp, "clamp_negative": args.clamp_negative,
               "max_pixels": args.max_pixels, "layout": args.layout, "flip": args.flip,
               "mirror": args.mirror}
    results = batch.bake_many(args.input, args.output, jobs=args.jobs, scheduler=args.scheduler,
                              options=options, progress=(lambda r: bar.update(1)) if bar else None)
    if bar is not None:
        bar.close()
    if not args.quiet:
        sys.stdout.write(batch.summary(results))
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"shbake bake: error: {r.error}", file=sys.stderr)
    return 1 if failed else 0


def cmd_bake(args) -> int:
    import shbake
    from shbake import formats

    faces = args.layout == "faces"
    if faces and len(args.input) != 6:
        args.parser.error(f"--layout faces takes 6 inputs (+X -X +Y -Y +Z -Z), got {len(args.input)}")
    if faces and (args.jobs != 1 or args.scheduler):
        args.parser.error("--layout faces bakes one map; --jobs and --scheduler are for several maps")
    if (len(args.input) > 1 and not faces) or args.jobs != 1 or args.scheduler:
        return cmd_bake_many(args)
    args.input = args.input if faces else args.input[0] if args.input else None
    rot = _rotation(args, args.parser)
    for out in (args.output, args.irradiance_map):
        _check_output(out)
    sh = shbake.bake(args.input, l_max=args.lmax, window=args.window, layer=args.layer, nan=args.nan,
                     clamp=args.clamp, clamp_negative=args.clamp_negative,
                     max_pixels=args.max_pixels, layout=args.layout, flip=args.flip,
                     mirror=args.mirror)
    if rot is not None:
        sh = sh.rotated(rot)
    import contextlib

    from shbake.atomic import atomic_path

    # Both outputs are staged in temporary files and renamed together at the end, so an
    # interrupt leaves either both new files or neither.
    with contextlib.ExitStack() as stage:
        if args.irradiance_map:
            w, h = args.size
            tmp = stage.enter_context(atomic_path(args.irradiance_map, suffix=".exr"))
            shbake.write_exr(tmp, sh.irradiance_map(w, h))
        if args.output:
            tmp = stage.enter_context(atomic_path(args.output))
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(formats.dumps(sh))
    _commit()
    src = dict(sh.source)
    chose = f", layout {src['layout']} (auto)" if src.get("layout_chosen") == "auto" else ""
    if args.output:
        if not args.quiet:
            print(f"shbake: wrote {args.output} (l_max {sh.l_max}, {shbake.n_coeffs(sh.l_max)} "
                  f"RGB coefficients{chose})", file=sys.stderr)
    else:
        if chose and not args.quiet:
            print(f"shbake: {chose[2:]}", file=sys.stderr)
        sys.stdout.write(formats.table(sh))
    return 0


def cmd_rotate(args) -> int:
    from shbake import formats

    rot = _rotation(args, args.parser)
    _check_output(args.output)
    sh = formats.read_json(args.input).rotated(rot)
    formats.write_json(sh, args.output)
    if not args.quiet:
        print(f"shbake: wrote {args.output} (l_max {sh.l_max}, rotated)", file=sys.stderr)
    return 0


def cmd_compare(args) -> int:
    import json

    from shbake.render import DEFAULT_SCENE

    from shbake.compare import compare, write_report

    if args.spp < 2 or args.passes < 2 or args.spp % args.passes:
        args.parser.error(f"--spp ({args.spp}) must be a multiple of --passes ({args.passes}) >= 2")
    if args.size < 8:
        args.parser.error(f"--size must be at least 8, got {args.size}")
    rep = compare(args.input, scene=args.scene or DEFAULT_SCENE, l_max=args.lmax, spp=args.spp, size=args.size,
                  passes=args.passes, seed=args.seed, quiet=args.quiet)
    write_report(rep, args.output)
    m = rep.metrics
    if not args.quiet:
        keys = ("rel_rmse", "noise_rel_rmse", "excess_rel_rmse", "predicted_truncation_rel_rmse",
                "predicted_truncation_rel_rmse_sphere", "max_rel_err", "pixels")
        print(json.dumps({k: m[k] for k in keys}, indent=1))
        print(f"shbake: wrote {args.output}/ (groundtruth.exr, sh.exr, error.exr, sheet.png, "
              f"metrics.json)", file=sys.stderr)
    if args.tol is not None and m["excess_rel_rmse"] > args.tol:
        print(f"shbake compare: FAIL: SH error beyond noise {m['excess_rel_rmse']:.4g} > --tol "
              f"{args.tol:g} (rel_rmse {m['rel_rmse']:.4g}, noise {m['noise_rel_rmse']:.4g})",
              file=sys.stderr)
        return 1
    return 0


def cmd_diff(args) -> int:
    import shbake
    from shbake.imagediff import DEFAULT_TOL, mask_from_image, metric, passes

    a, b = (shbake.read_exr(p, any_aspect=True).image for p in (args.image, args.reference))
    mask = mask_from_image(shbake.read_exr(args.mask, any_aspect=True).image) if args.mask else None
    if mask is not None and mask.shape != a.shape[:2]:
        from shbake.errors import InputError

        raise InputError(f"{args.mask}: mask is {mask.shape[1]}x{mask.shape[0]}, images are "
                         f"{a.shape[1]}x{a.shape[0]}")
    value = metric(a, b, args.metric, mask)
    tol = DEFAULT_TOL[args.metric] if args.tol is None else args.tol
    ok = passes(value, args.metric, tol)
    if args.diff_image:
        _check_output(args.diff_image)
        shbake.write_exr(args.diff_image, a - b)
    print(f"{args.metric} {value:.6g} ({'<=' if args.metric != 'psnr' else '>='} {tol:g}): "
          f"{'pass' if ok else 'FAIL'}")
    return 0 if ok else 1


def cmd_probe(args) -> int:
    from shbake import formats
    from shbake.probe import bake_probe

    _check_output(args.output)
    p = bake_probe(args.scene, args.at, spp=args.spp, l_max=args.lmax, height=args.height,
                   batches=args.batches, seed=args.seed)
    if p.inside:
        print(f"shbake probe: warning: {args.at} looks inside geometry ({100 * p.backface_fraction:.0f}% "
              f"of rays hit back faces)", file=sys.stderr)
    if args.output:
        formats.write_json(p.sh, args.output)
        if not args.quiet:
            l00 = float(abs(p.sh.radiance[0]).max())
            rel = f"max std_error / |L00| = {p.std_error.max() / l00:.2g}" if l00 > 0 else \
                "no light reaches this point (L00 = 0)"
            print(f"shbake: wrote {args.output} (l_max {p.sh.l_max}, {rel})", file=sys.stderr)
    else:
        sys.stdout.write(formats.table(p.sh))
    return 0


def cmd_grid(args) -> int:
    from shbake.probe import bake_grid, save_grid

    _check_output(args.output)
    g = bake_grid(args.scene, args.bbox, res=tuple(int(v) for v in args.res), spp=args.spp,
                  l_max=args.lmax, height=args.height, batches=args.batches, seed=args.seed,
                  quiet=args.quiet, scheduler=args.scheduler)
    save_grid(g, args.output)
    if not args.quiet:
        print(f"shbake: wrote {args.output} ({g.res[0]}x{g.res[1]}x{g.res[2]} probes, "
              f"{int(g.inside.sum())} inside geometry, l_max {g.l_max})", file=sys.stderr)
    return 0


def _add_layout_args(p) -> None:
    p.add_argument("--layout", default="auto",
                   choices=("auto", "latlong", "hcross", "vcross", "faces", "angular"),
                   help="how the image holds the sphere: auto (default: 2:1 lat-long, 4:3 hcross, "
                        "3:4 vcross), faces (six files px nx py ny pz nz), angular (Debevec)")
    p.add_argument("--flip", action="store_true",
                   help="cube faces are stored bottom row first")


def cmd_convert(args) -> int:
    from shbake import layouts

    if args.layout != "faces" and len(args.input) != 1:
        args.parser.error("convert takes one input (six with --layout faces)")
    if args.to != "faces":
        _check_output(args.output)
    info = layouts.convert(args.input if args.layout == "faces" else args.input[0], args.to,
                           args.output, size=args.size, layout=args.layout, layer=args.layer,
                           flip=args.flip)
    _commit()
    if not args.quiet:
        print(f"shbake: wrote {args.output} ({info['from']} -> {info['to']}, size {info['size']}, "
              f"{info['pixel_type']})", file=sys.stderr)
    return 0


def _add_probe_args(p) -> None:
    p.add_argument("scene", help="Mitsuba scene XML (its own integrator is used)")
    p.add_argument("--lmax", type=_lmax, default=2, help="highest band (default 2)")
    p.add_argument("--height", type=int, default=64, help="capture map height (width 2x; default 64)")
    p.add_argument("--batches", type=int, default=16, help="independent batches for std_error (default 16)")
    p.add_argument("--seed", type=int, default=0)


def cmd_info(args) -> int:
    from shbake import formats
    from shbake import window as win
    from shbake.irradiance import a_hat_per_index

    sh = formats.read_json(args.input)
    d = dict(sh.diagnostics) if sh.diagnostics is not None else None
    if d is None:  # e.g. written by another tool: what the coefficients alone can tell
        mins, dirs, neg = win.minimum(sh.radiance * a_hat_per_index(sh.l_max)[:, None])
        d = {"min_irradiance": mins, "min_direction": dirs, "negative_fraction": neg,
             "truncation_rel_rmse": None, "window": {"type": "unknown"}}
    w = d.get("window") or {}
    lines = [f"{args.input}: {formats.table(sh).splitlines()[0].split(': ', 1)[1]}",
             f"  source: {dict(sh.source).get('path') or dict(sh.source).get('name') or dict(sh.source).get('scene', '?')}",
             "  units: radiance = the map's; irradiance E(n) = integral L max(0, n.w) dw; diffuse: albedo*E/pi",
             "  min E (R, G, B): " + ", ".join(f"{v:.6g}" for v in d["min_irradiance"])
             + f" at direction {tuple(round(x, 4) for x in d['min_direction'][1])} (G)",
             "  sphere fraction with E < 0 (R, G, B): " + ", ".join(f"{100 * v:.2f}%" for v in d["negative_fraction"]),
             "  truncation error of E (RMS over the sphere / mean E): " + (
                 f"{100 * d['truncation_rel_rmse']:.3g}% (bands {sh.l_max + 1}..{d.get('l_high')})"
                 if d.get("truncation_rel_rmse") is not None else "unknown (no higher bands recorded)"),
             f"  window: {w.get('type', 'none')}" + (
                 f" ({w['spec']}, weights {', '.join(f'{x:.4g}' for x in w['weights'])}; costs "
                 f"{100 * w['cost_rel_rmse']:.3g}% RMS of E)" if "weights" in w else "")]
    if sh.std_error is not None:
        lines.append(f"  std_error: max {sh.std_error.max():.3g} (|L00| {abs(sh.radiance[0]).max():.4g})")
    print("\n".join(lines))
    return 0


def cmd_export(args) -> int:
    from shbake import export, formats

    _check_output(args.output)
    sh = formats.read_json(args.input)
    export.write(sh, args.to, args.output, frame=args.frame, mirror=args.mirror)
    if not args.quiet:
        print(f"shbake: wrote {args.output} ({args.to}, frame "
              f"{args.frame or export.DEFAULT_FRAME[args.to]})", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from shbake import __version__

    p = _Parser(prog="shbake", description="Spherical-harmonic irradiance baking on Mitsuba 3.")
    p.add_argument("--version", action="version", version=f"shbake {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    b = sub.add_parser("bake", help="project an EXR environment (or the default sky) onto SH",
                       description="Project an EXR environment onto real SH exactly: a lat-long "
                                   "map read as Mitsuba's envmap reads it, a cube map (cross or "
                                   "six faces) or an angular map, texel by texel. Without INPUT: "
                                   "the built-in default sky (Mitsuba's sunsky).")
    b.add_argument("input", nargs="*", help="EXR (2:1 lat-long, 4:3/3:4 cross, or see --layout); "
                                            "omit for the default sky; several: one JSON each "
                                            "in the -o folder; six with --layout faces")
    b.add_argument("-o", "--output", help="write the coefficients as JSON (shbake.sh/1) here "
                                          "(a folder for several inputs); without it, print a table")
    b.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="bake several inputs in N worker processes (default 1)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="bake several inputs on a Dask cluster (tcp://host:8786; pip install 'shbake[dask]')")
    b.add_argument("--lmax", type=_lmax, default=2, help="highest band (default 2: 9 coefficients)")
    b.add_argument("--irradiance-map", metavar="EXR", help="also write E(n) as a lat-long EXR")
    b.add_argument("--size", type=_size, default=(256, 128), metavar="WxH",
                   help="size of --irradiance-map (default 256x128)")
    b.add_argument("--window", default="none", metavar="W",
                   help="deringing: none (default), hann, lanczos, sloan:<lambda>, auto (the weakest "
                        "window with E >= 0 everywhere)")
    b.add_argument("--layer", metavar="NAME", help="EXR layer to read (e.g. diffuse for diffuse.R/G/B)")
    b.add_argument("--nan", choices=("refuse", "zero"), default="refuse",
                   help="NaN/Inf pixels: refuse the map (default) or set them to 0")
    b.add_argument("--clamp", type=_positive, metavar="MAX", help="limit pixel values (and +Inf) to MAX")
    b.add_argument("--clamp-negative", action="store_true", help="set negative pixel values to 0")
    b.add_argument("--max-pixels", type=int, metavar="N",
                   help="refuse larger maps (default $SHBAKE_MAX_PIXELS or 2^27)")
    _add_layout_args(b)
    b.add_argument("--mirror", choices=("x", "y", "z"),
                   help="the file's directions are mirrored in this axis (cmgen's default cube "
                        "output: x; a left-handed D3D cube: z)")
    b.set_defaults(func=cmd_bake, parser=b)
    _add_rotation_args(b, required=False)

    r = sub.add_parser("rotate", help="rotate a coefficient file (no re-projection)",
                       description="Rotate shbake.sh/1 coefficients by R, giving the lighting "
                                   "f'(w) = f(R^-1 w): the same as Mitsuba's envmap with "
                                   "to_world = R.")
    r.add_argument("input", help="coefficient JSON (shbake.sh/1)")
    r.add_argument("-o", "--output", required=True, help="rotated coefficient JSON")
    r.set_defaults(func=cmd_rotate, parser=r)
    _add_rotation_args(r, required=True)

    c = sub.add_parser("compare", help="Mitsuba ground truth vs SH reconstruction, with a report",
                       description="Render a diffuse convex object lit by the map (Mitsuba, direct "
                                   "lighting only) and compare it with the SH irradiance shading "
                                   "of the same pixels. Writes groundtruth.exr, sh.exr, error.exr, "
                                   "sheet.png, metrics.json.")
    c.add_argument("input", nargs="?", help="lat-long EXR (2:1); omit for the default sky")
    c.add_argument("-o", "--output", required=True, help="report folder")
    c.add_argument("--scene", default=None, help="Mitsuba scene XML using $envmap, $spp, $size "
                                                 "(default scenes/sphere.xml)")
    c.add_argument("--lmax", type=_lmax, default=2, help="SH order to test (default 2)")
    c.add_argument("--spp", type=int, default=256, help="samples per pixel (default 256)")
    c.add_argument("--size", type=int, default=128, help="image width and height (default 128)")
    c.add_argument("--passes", type=int, default=8, help="independent passes for the noise (default 8)")
    c.add_argument("--seed", type=int, default=0, help="seed of the first pass (default 0)")
    c.add_argument("--tol", type=float, help="fail (exit 1) if the SH error beyond noise exceeds this")
    c.set_defaults(func=cmd_compare, parser=c)

    d = sub.add_parser("diff", help="image regression check: exit 0 pass, 1 fail",
                       description="Compare IMAGE against REFERENCE on luminance. rel-rmse and "
                                   "max-rel pass at or below --tol, psnr at or above.")
    d.add_argument("image")
    d.add_argument("reference")
    d.add_argument("--metric", choices=("rel-rmse", "psnr", "max-rel"), default="rel-rmse")
    d.add_argument("--tol", type=float, help="threshold (default 0.01, 40 dB, 0.05)")
    d.add_argument("--mask", help="EXR whose pixels with luminance > 0.5 are compared")
    d.add_argument("--diff-image", metavar="EXR", help="write IMAGE - REFERENCE here")
    d.set_defaults(func=cmd_diff, parser=d)

    pr = sub.add_parser("probe", help="SH of the radiance Mitsuba renders at a point in a scene",
                        description="Capture the incident radiance at a point through the "
                                    "scene's integrator and project it exactly; the JSON has "
                                    "std_error for every coefficient.")
    _add_probe_args(pr)
    pr.add_argument("--at", type=_floats(3, "--at"), required=True, metavar="X,Y,Z")
    pr.add_argument("--spp", type=int, default=256, help="rays per capture texel (default 256)")
    pr.add_argument("-o", "--output", help="probe JSON; without it, print a table")
    pr.set_defaults(func=cmd_probe, parser=pr)

    gr = sub.add_parser("grid", help="a regular 3D grid of probes, saved as .npz",
                        description="Bake probes on a regular grid over a box (vectorized over "
                                    "probes); probes inside geometry are flagged.")
    _add_probe_args(gr)
    gr.add_argument("--bbox", type=_floats(6, "--bbox"), required=True, metavar="X0,Y0,Z0,X1,Y1,Z1")
    gr.add_argument("--res", type=_floats(3, "--res"), default=[4, 4, 4], metavar="NX,NY,NZ")
    gr.add_argument("--spp", type=int, default=64, help="rays per capture texel (default 64)")
    gr.add_argument("-o", "--output", required=True, help="grid file (.npz)")
    gr.add_argument("--scheduler", metavar="ADDRESS",
                    help="trace the grid's batches of rays on a Dask cluster (tcp://host:8786); "
                         "its workers must read SCENE at the same path (pip install 'shbake[dask]')")
    gr.set_defaults(func=cmd_grid, parser=gr)

    cv_ = sub.add_parser("convert", help="convert an environment between layouts",
                         description="Resample an environment into another layout (bilinear, "
                                     "supersampled when shrinking); chromaticities, pixel type "
                                     "and header attributes are kept; the output is atomic.")
    cv_.add_argument("input", nargs="+", help="EXR (six files with --layout faces)")
    cv_.add_argument("--to", required=True, choices=("latlong", "hcross", "vcross", "faces", "angular"))
    cv_.add_argument("-o", "--output", required=True,
                     help="output EXR (a folder for --to faces: px.exr ... nz.exr)")
    cv_.add_argument("--size", type=int, metavar="N",
                     help="face size (cube layouts), height (latlong) or diameter (angular); "
                          "default: about as many pixels as the input")
    cv_.add_argument("--layer", metavar="NAME", help="EXR layer to read")
    _add_layout_args(cv_)
    cv_.set_defaults(func=cmd_convert, parser=cv_)

    inf = sub.add_parser("info", help="conventions and diagnostics of a coefficient file",
                         description="Print a shbake.sh/1 file's conventions, l_max, minimum "
                                     "irradiance, negative fraction, truncation error and window.")
    inf.add_argument("input", help="coefficient JSON (shbake.sh/1)")
    inf.set_defaults(func=cmd_info, parser=inf)

    ex = sub.add_parser("export", help="write 9-term irradiance for an engine",
                        description="Write the coefficients in a target's own convention "
                                    "(see README: one table of targets, frames and units).")
    ex.add_argument("input", help="coefficient JSON (shbake.sh/1)")
    ex.add_argument("--to", required=True, choices=("gltf", "threejs", "babylon", "filament", "unity",
                                                     "glsl", "hlsl"))
    ex.add_argument("-o", "--output", required=True)
    ex.add_argument("--frame", choices=("y-up", "y-up-left", "z-up"),
                    help="target frame (default: the target's own; see README)")
    ex.add_argument("--mirror", choices=("x", "y", "z"), help="mirror one more axis")
    ex.set_defaults(func=cmd_export, parser=ex)

    for sp in (b, r, c, d, pr, gr, cv_, inf, ex):
        sp.add_argument("--variant", choices=("auto", "llvm_ad_rgb", "cuda_ad_rgb"),
                        help="Dr.Jit/Mitsuba variant (default: $SHBAKE_VARIANT or auto: CUDA "
                             "where Dr.Jit finds a GPU, else LLVM)")
        sp.add_argument("-q", "--quiet", action="store_true", help="print only errors")
        sp.add_argument("--debug", action="store_true", help="show tracebacks")
    return p


_interrupted = False
_deferred = True  # until the C extensions a command needs are loaded, and again once committed
_committed = False


def _on_signal(signum, frame):
    """SIGINT/SIGTERM: remember it, then unwind (atomic outputs clean up their temp files).

    While extensions load (drjit, mitsuba) the signal is only remembered: raising inside a C
    extension's initialization crashed the process here (SIGSEGV)."""
    global _interrupted
    _interrupted = True
    if not _deferred:
        raise KeyboardInterrupt


def _commit() -> None:
    """The command's outputs are in place: from now on a signal no longer changes the outcome
    (a SIGINT that came after the last rename turned a complete bake into exit -2 here)."""
    global _deferred, _committed
    _deferred = True
    _committed = True


NEEDS_DRJIT = {"bake", "rotate", "compare", "probe", "grid", "info", "export", "diff", "convert"}
NEEDS_MITSUBA = {"compare", "probe", "grid"}


def _load_extensions(args) -> None:
    """Load what the command will need while signals are deferred, then let them through."""
    global _deferred

    from shbake import backend

    workers = getattr(args, "scheduler", None) or getattr(args, "jobs", 1) != 1
    if args.command in NEEDS_DRJIT and not workers:  # with workers, only they bake
        if args.command in NEEDS_MITSUBA or (args.command == "bake" and not args.input):
            backend.mitsuba()  # the variant's extension too (after the libLLVM checks)
        else:
            backend.arrays()
    _deferred = False
    if _interrupted:
        raise KeyboardInterrupt


VECTOR_OPTIONS = ("--at", "--bbox", "--axis", "--matrix", "--euler-zyz")


def _join_negative_values(argv: list) -> list:
    """``--at -0.4,0,1`` → ``--at=-0.4,0,1``: argparse would take '-0.4,0,1' for an option."""
    out, k = [], 0
    while k < len(argv):
        a = argv[k]
        if a in VECTOR_OPTIONS and k + 1 < len(argv) and argv[k + 1][:1] == "-" \
                and argv[k + 1][1:2].isdigit() | (argv[k + 1][1:2] == "."):
            out.append(f"{a}={argv[k + 1]}")
            k += 2
            continue
        out.append(a)
        k += 1
    return out


def main(argv=None) -> int:
    # First of all, so that an interrupt during start-up is handled like any other.  An
    # interrupt inside a C extension's initialization can surface as another exception, so the
    # flag, not the exception type, decides.
    global _interrupted, _deferred, _committed
    _interrupted, _deferred, _committed = False, True, False
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        rc = _main(argv)
    except BaseException:
        if not _interrupted:
            raise
        rc = EXIT_INTERRUPT
    if _interrupted and not _committed:
        print("shbake: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    return rc


def _main(argv=None) -> int:
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    from shbake.backend import BackendError, set_variant
    from shbake.errors import InputError, OutputError

    try:
        if args.variant:
            set_variant(args.variant)
        _load_extensions(args)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rc = args.func(args)
        _commit()
        for w in caught:
            if not args.quiet:
                print(f"shbake {args.command}: warning: {w.message}", file=sys.stderr)
        return rc
    except (InputError, OutputError, ValueError) as e:  # ValueError: an API boundary check
        if args.debug:
            raise
        print(f"shbake {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BackendError as e:
        if args.debug:
            raise
        print(f"shbake {args.command}: error: {e}", file=sys.stderr)
        # Leave without interpreter teardown: once, a process whose Dr.Jit had rejected its
        # libLLVM hung at exit.  Nothing is left to clean up (outputs are atomic).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_BACKEND)
    except KeyboardInterrupt:
        return EXIT_INTERRUPT


if __name__ == "__main__":
    sys.exit(main())
