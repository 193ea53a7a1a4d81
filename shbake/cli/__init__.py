"""The ``shbake`` command line: parsing and printing only, over the :mod:`shbake` API.

Choices and validators come from the library (:mod:`shbake.cli.options`, which reads the
registries), report text from :mod:`shbake.cli.report`, signal handling from
:mod:`shbake.signals`, and explicit settings (variant, threads, pixel limit) go to
:func:`shbake.configure`.

Exit status: 0 success; 1 a failed check (``diff``, ``compare --tol``, a batch with failed
files), an internal error (a bug: the traceback is printed with a request to report it) or a
closed output pipe (quietly: ``shbake info x | head -1``);
2 bad usage or bad input (one line on stderr naming the file or option and the problem, no
traceback unless ``--debug``, no output file left behind); 3 the backend cannot run here (e.g.
an unsupported libLLVM); 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import traceback
import warnings

from . import options as opt
from .. import signals
from .._version import __version__
from ..errors import BUG_REPORT, InputError, OutputError, UsageError
from ..streams import input_name, stream_kind

EXIT_FAIL = 1
EXIT_USAGE = 2
EXIT_BACKEND = 3
EXIT_INTERRUPT = 130


#: The library's parameters and the options that set them: the library names a parameter as
#: ``name=`` in its messages (``spp=255 must be a multiple of passes=8``), and :func:`flagged`
#: says it in this command line's terms (``--spp 255 must be a multiple of --passes 8``).
PARAMETER_FLAGS = {
    "l_max": "--lmax", "spp": "--spp", "passes": "--passes", "size": "--size",
    "layout": "--layout", "flip": "--flip", "mirror": "--mirror", "max_pixels": "--max-pixels",
    "clamp_negative": "--clamp-negative", "clamp": "--clamp", "nan": "--nan", "layer": "--layer",
    "metric": "--metric", "tol": "--tol", "diff_image": "--diff-image", "map_path": "--map",
    "specular_size": "--specular-size", "height": "--height", "batches": "--batches",
    "res": "--res", "threads": "--threads", "variant": "--variant", "scheduler": "--scheduler",
    "window": "--window", "lights": "--lights", "frame": "--frame", "seed": "--seed",
    "to": "--to", "irradiance_map": "--irradiance-map", "bbox": "--bbox", "jobs": "--jobs", "output": "-o",
    "skip_unchanged": "--skip-unchanged", "summary": "--summary",
    "noise": "--noise", "irradiance_size": "--irradiance-size", "format": "--format",
    "engines": "--for", "samples": "--samples", "env": "--env", "max_depth": "--max-depth",
    "cell_checks": "--cell-checks",
    "images": "--image", "mask": "--mask", "regularize": "--regularize", "prior": "--prior", "rcond": "--rcond",
    "free_scale": "--free-scale", "basis": "--basis",
}
_PARAMETER = re.compile(r"\b(" + "|".join(sorted(PARAMETER_FLAGS, key=len, reverse=True))
                        + r")=(True\b| ?)")


#: Values the command line has a flag of their own for (``--sun`` is ``--lights 1``), and the
#: commands that do not have that flag.
VALUE_FLAGS = {"lights=1": "--sun"}
VALUE_FLAGS_NOT_IN = {"lights=1": ("fit",)}
_VALUE = re.compile(r"\b(" + "|".join(re.escape(k) for k in VALUE_FLAGS) + r")(?![\w.])")


_CALL = re.compile(r"^[A-Za-z_][\w.]*\(\): ")


def flagged(message: str, command: str | None = None) -> str:
    """A library message in the command line's terms: ``name=True`` becomes the flag alone,
    ``name=value`` the flag and the value (:data:`PARAMETER_FLAGS`), or a flag of its own
    (:data:`VALUE_FLAGS`, where ``command`` has it)."""
    message = _CALL.sub("", message)  # "bake_probe(): ": the command line names its command
    message = _VALUE.sub(lambda m: m.group(1) if command in VALUE_FLAGS_NOT_IN.get(m.group(1), ())
                         else VALUE_FLAGS[m.group(1)], message)
    flags = _PARAMETER.sub(lambda m: PARAMETER_FLAGS[m.group(1)]
                           + ("" if m.group(2) == "True" else " "), message)
    # "give map_path=" at the end, "(set specular_size=)": the flag alone, no space after it
    return re.sub(r"(-[\w-]+) (?=[)\],;]|$)", r"\1", flags)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line, and takes no abbreviated option (a
    typo such as --light must not run as --lights)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _t(parse):
    """An argparse type from a library parser (UsageError → argparse's one-line error)."""
    def convert(text):
        try:
            return parse(text)
        except UsageError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def _say(args, line: str | None) -> None:
    if line and not args.quiet:
        print(line, file=sys.stderr)


def _rotation(args, required: bool):
    return opt.rotation(args.axis, args.angle, args.euler_zyz, args.matrix, required=required)


#: ``-o -``: the output goes to stdout (and nothing else does).
STDOUT = "-"


def _check_output(*paths, inputs=(), names=None) -> None:
    """Fail before any work if an output cannot be written (a folder that cannot be made, no
    permission, not a regular file), is also an input, or shares its path with another
    output; ``-o -`` (stdout) is not a file."""
    from ..atomic import check_distinct, check_writable

    names = names or ["-o", "--irradiance-map", "--diff-image"][:len(paths)]
    pairs = [(n, None if p == STDOUT else p) for n, p in zip(names, paths)]
    for group in ([dict(pairs)] if len(dict(pairs)) == len(pairs) else [dict([p]) for p in pairs]):
        check_distinct(group, inputs)  # one option's several outputs are distinct by their names
    paths = [p for _, p in pairs]
    for path in paths:
        if path is not None:
            check_writable(path)


def _shown(out):
    """How a message names an output: ``-o -`` is stdout."""
    return "stdout" if out == STDOUT else out


def _output(args, inputs, extension: str):
    """The one output path of a one-input command's ``-o`` (:func:`shbake.atomic.output_paths`:
    a folder receives ``<stem><extension>``); ``-`` and None as they are."""
    from ..atomic import output_paths

    if args.output in (None, STDOUT):
        return args.output
    return output_paths(inputs, args.output, extension)[0]


def _export_options(args) -> dict | None:
    """``bake --to``'s keyword arguments of :func:`shbake.export.export` (None without it)."""
    if not getattr(args, "to", None):
        if any(getattr(args, k, None) is not None for k in ("frame", "map", "specular_size")):
            raise UsageError("--frame, --map and --specular-size go with --to")
        return None
    if not args.output:
        raise UsageError("--to writes a file: give -o FILE, -o FOLDER/ or -o - (stdout)")
    from .. import export

    t = export.check_options(args.to, args.map, args.specular_size)  # before any work
    if t.prepare is not None and args.map is None and any(
            stream_kind(p) is not None for p in (args.input or [])):
        raise UsageError(f"--to {args.to} reads the map again for its images, and "
                         f"{input_name(args.input[0])} can be read only once: bake the map from "
                         f"a file, or give --map")
    return {"to": args.to, "frame": args.frame, "specular_size": args.specular_size}


# ----------------------------------------------------------------------------------------------
# Commands
# ----------------------------------------------------------------------------------------------
def _bake_options(args) -> dict:
    return {"l_max": args.lmax, "window": args.window, "layer": args.layer, "nan": args.nan,
            "clamp": args.clamp, "clamp_negative": args.clamp_negative,
            "max_pixels": args.max_pixels, "layout": args.layout, "flip": args.flip,
            "mirror": args.mirror, "lights": args.lights}


def cmd_bake_many(args, inputs, export) -> int:
    from .. import batch
    from . import report

    bar = progress = None
    if not args.quiet and sys.stderr.isatty():  # on a terminal: a bar, and each row as it ends
        from tqdm import tqdm

        tqdm.monitor_interval = 0  # no monitor thread: workers can then be forked (batch.start_method)
        lit = args.lights > 0
        bar = tqdm(total=len(inputs), desc="maps", unit="map", leave=False, file=sys.stderr)
        bar.write(report.batch_header(lit), file=sys.stderr)

        def progress(r):
            bar.write(report.batch_row(r, lit), file=sys.stderr)
            bar.update(1)
    try:
        results = batch.bake_many(inputs, args.output, jobs=args.jobs, scheduler=args.scheduler,
                                  options=_bake_options(args), progress=progress,
                                  skip_unchanged=args.skip_unchanged, summary=args.summary,
                                  export=export)
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:  # the record, in input order, whatever stderr is
        sys.stdout.write(report.batch_summary(results))
    _say(args, report.skipped_message(results))
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"shbake bake: error: {flagged(r.error)}", file=sys.stderr)
    return EXIT_FAIL if failed else 0


def cmd_bake(args) -> int:
    from ..inputs import plan

    rot = _rotation(args, required=False)
    to = _export_options(args)
    ext = ".json"
    if to:
        from .. import export

        ext = export.target(args.to).extension
    todo = plan(args.input, args.layout, jobs=args.jobs, scheduler=args.scheduler,
                output=args.output, irradiance_map=args.irradiance_map, rotation=rot,
                skip_unchanged=args.skip_unchanged, summary=args.summary,
                extension=ext, map_path=args.map)
    if todo.batch:
        return cmd_bake_many(args, todo.source, to)
    from ..baking import bake, write_outputs
    from . import report

    out = todo.outputs[0] if todo.outputs else None
    _check_output(out, args.irradiance_map, inputs=args.input)
    if args.irradiance_map:
        from ..images import format_for_output
        from ..settings import check_pixels

        format_for_output(args.irradiance_map, "irradiance_map")
        check_pixels(args.size[0] * args.size[1], f"--size {args.size[0]}x{args.size[1]}: an "
                                                  f"irradiance map")
    sh = bake(todo.source, **_bake_options(args))
    if rot is not None:
        sh = sh.rotated(rot)
    text = None
    if to or out == STDOUT:
        from .. import export, jsonio

        text = export.export(sh, **to, map_path=args.map) if to else jsonio.dumps(sh)
    write_outputs(sh, None if out == STDOUT else out, args.irradiance_map, args.size, text)
    signals.commit()
    if to:
        from .. import export

        _say(args, report.export_message(args.to, export.placement(sh, args.to, args.frame)[1],
                                         _shown(out), len(sh.lights)))
    else:
        _say(args, report.bake_message(sh, _shown(out)))
    if out == STDOUT:
        sys.stdout.write(text)
    elif not out:
        sys.stdout.write(report.table(sh))
    return 0


def cmd_rotate(args) -> int:
    from .. import jsonio
    from . import report

    rot = _rotation(args, required=True)
    out = _output(args, [args.input], ".json")
    _check_output(out, inputs=[args.input])
    sh = jsonio.read_json(args.input).rotated(rot)
    if out == STDOUT:
        sys.stdout.write(jsonio.dumps(sh))
    else:
        jsonio.write_json(sh, out)
    _say(args, report.rotate_message(sh, _shown(out)))
    return 0


def cmd_compare(args) -> int:
    from ..compare import check_report_folder, compare, write_report
    from . import report

    check_report_folder(args.output)  # before the render, not after it
    rep = compare(args.input, scene=args.scene, l_max=args.lmax, spp=args.spp, size=args.size,
                  passes=args.passes, seed=args.seed, quiet=args.quiet, lights=args.lights)
    write_report(rep, args.output)
    if not args.quiet:
        sys.stdout.write(report.compare_summary(rep.metrics))
    _say(args, report.compare_written(args.output, rep.files()))
    fail = None if args.tol is None else report.compare_failure(rep.metrics, args.tol)
    if fail:
        print(fail, file=sys.stderr)
        return EXIT_FAIL
    return 0


def cmd_diff(args) -> int:
    from ..imagediff import diff_files
    from . import report

    result = diff_files(args.image, args.reference, args.metric, args.mask, args.diff_image,
                        tol=args.tol, noise=args.noise)
    print(report.diff_line(result))
    return 0 if result.passed else EXIT_FAIL


def cmd_probe(args) -> int:
    from .. import jsonio
    from ..probes import bake_probe
    from . import report

    out = _output(args, [args.scene], ".json")
    _check_output(out, inputs=[args.scene] + ([args.env] if args.env else []))
    p = bake_probe(args.scene, args.at, spp=args.spp, l_max=args.lmax, height=args.height,
                   batches=args.batches, seed=args.seed, env=args.env, max_depth=args.max_depth)
    if out and out != STDOUT:
        jsonio.write_json(p.sh, out)
    for line in report.probe_messages(p, out and _shown(out)):
        print(line, file=sys.stderr) if "warning" in line else _say(args, line)
    if out == STDOUT:
        sys.stdout.write(jsonio.dumps(p.sh))
    elif not out:
        sys.stdout.write(report.table(p.sh))
    return 0


def cmd_grid(args) -> int:
    from .. import volumes
    from ..probes import bake_grid, save_grid
    from . import report

    res = tuple(int(v) for v in args.res)
    volume = volumes.target(args.to) if args.to else None
    out = _output(args, [args.scene], volume.extension if volume else ".npz")
    if out == STDOUT:
        raise UsageError("-o -: a grid is a binary .npz file, not text for stdout; give -o "
                         "FILE.npz")
    _check_output(out, inputs=[args.scene] + ([args.env] if args.env else []))
    if volume is not None:
        volumes.check(res, args.to)  # the volume's limits, before any ray
    g = bake_grid(args.scene, args.bbox, res=res, spp=args.spp,
                  l_max=args.lmax, height=args.height, batches=args.batches, seed=args.seed,
                  quiet=args.quiet, scheduler=args.scheduler, env=args.env,
                  max_depth=args.max_depth, cell_checks=args.cell_checks,
                  dilate=not args.no_dilate)
    if volume is None:
        save_grid(g, out)
        _say(args, report.grid_message(g, out))
    else:
        volumes.write_grid(g, args.to, out, dilate=not args.no_dilate)
        _say(args, report.volume_message(args.to, g, _shown(out)))
    return 0


def cmd_convert(args) -> int:
    from .. import layouts
    from ..inputs import convert_plan, files_per_map
    from . import report

    jobs = convert_plan(args.input, args.to, args.output, args.layout)
    if files_per_map(args.to) == 1:  # several files go into a folder, made by the layout
        outs = [out for _, out in jobs]
        _check_output(*outs, inputs=args.input, names=["-o"] * len(outs))
    infos = layouts.convert_many(jobs, args.to, size=args.size, layout=args.layout,
                                 layer=args.layer, flip=args.flip)
    signals.commit()
    for (_, out), info in zip(jobs, infos):
        _say(args, report.convert_message(info, out))
    return 0


def cmd_info(args) -> int:
    from ..filekind import read_any
    from ..result import SH
    from . import report

    what = read_any(args.input)  # by content: coefficients or a probe grid
    text = report.info_text if isinstance(what, SH) else report.grid_info_text
    sys.stdout.write(text(what, input_name(args.input)))
    return 0


def _grid_inputs(paths) -> list:
    """Which of ``export``'s inputs are probe grids (told by content; streams are coefficients)."""
    from ..filekind import kind

    return [p for p in paths if stream_kind(p) is None and os.path.isfile(p) and kind(p) == "grid"]


def _export_grids(args) -> int:
    """``shbake export grid.npz --to T``: each grid as target T's probe volume."""
    from .. import volumes
    from ..atomic import output_paths
    from ..probes import load_grid
    from . import report

    if len(_grid_inputs(args.input)) != len(args.input):
        raise UsageError("export takes coefficient files or probe grids, not both at once")
    given = [f for f, k in (("--frame", "frame"), ("--mirror", "mirror"), ("--map", "map"),
                            ("--specular-size", "specular_size")) if getattr(args, k) is not None]
    if given:
        raise UsageError(f"{', '.join(given)}: a probe grid is written in its target's own "
                         f"frame and holds no images")
    t = volumes.target(args.to)
    outs = output_paths(args.input, args.output, t.extension)
    if outs == [STDOUT] or STDOUT in outs:
        outs = [STDOUT]
    _check_output(*[o for o in outs if o != STDOUT], inputs=args.input,
                  names=["-o"] * len([o for o in outs if o != STDOUT]))
    grids = [load_grid(p) for p in args.input]
    for g, p in zip(grids, args.input):
        volumes.check(g.res, args.to, input_name(p))  # every limit before the first file
    grids = [volumes.prepared(g, dilate=not args.no_dilate) for g in grids]
    if outs == [STDOUT]:
        text = volumes.export_grid(grids[0], args.to, dilate=not args.no_dilate)
        if isinstance(text, bytes):
            raise UsageError(f"-o -: the {args.to} volume is a binary file, not text for "
                             f"stdout; give -o FILE{t.extension}")
        sys.stdout.write(text)
        return 0
    volumes.write_grids(list(zip(grids, outs)), args.to, dilate=not args.no_dilate)
    for g, out in zip(grids, outs):
        _say(args, report.volume_message(args.to, g, _shown(out)))
    return 0


def cmd_export(args) -> int:
    from .. import export, jsonio
    from . import report

    if _grid_inputs(args.input):
        return _export_grids(args)
    if args.to not in export.TARGETS:
        export.target(args.to)  # coefficients: names the SH targets
    if args.no_dilate:
        raise UsageError("--no-dilate goes with a probe grid, not coefficients")
    outs = export.outputs(args.input, args.to, args.output, args.map)
    _check_output(*outs, inputs=[*args.input, args.map], names=["-o"] * len(outs))
    shs = [jsonio.read_json(p) for p in args.input]
    kwargs = dict(frame=args.frame, mirror=args.mirror, map_path=args.map,
                  specular_size=args.specular_size)
    if outs == [STDOUT]:
        text = export.export(shs[0], args.to, **kwargs)
    else:
        export.write_many(list(zip(shs, outs)), args.to, **kwargs)
    for sh, out in zip(shs, outs):
        _say(args, report.export_message(args.to, export.placement(sh, args.to, args.frame,
                                                                    args.mirror)[1],
                                         _shown(out), len(sh.lights)))
    if outs == [STDOUT]:
        sys.stdout.write(text)
    return 0


# ----------------------------------------------------------------------------------------------
# The parser
# ----------------------------------------------------------------------------------------------
def _add_rotation_args(p) -> None:
    g = p.add_argument_group("rotation (as Mitsuba's envmap to_world; values may start with '-', "
                             "as in --matrix -0.5,... or --matrix=-0.5,...)")
    g.add_argument("--axis", type=_t(opt.floats(3, "--axis")), metavar="X,Y,Z",
                   help="rotation axis (normalized), with --angle")
    g.add_argument("--angle", type=float, metavar="DEG", help="rotation angle in degrees about --axis")
    g.add_argument("--euler-zyz", type=_t(opt.floats(3, "--euler-zyz")), metavar="A,B,G",
                   help="R = Rz(A)·Ry(B)·Rz(G), degrees")
    g.add_argument("--matrix", type=_t(opt.floats(9, "--matrix")), metavar="R00,...,R22",
                   help="row-major 3x3 rotation (orthonormal, det +1, to 1e-4)")


def _add_layout_args(p) -> None:
    p.add_argument("--layout", default="auto", choices=("auto",) + opt.layouts(),
                   help=f"how the image holds the sphere: auto (default: OpenEXR's envmap "
                        f"attribute, else the shape), {opt.layout_help()}")
    p.add_argument("--flip", action="store_true", help="cube faces are stored bottom row first")


def _add_probe_args(p) -> None:
    p.add_argument("scene", help="Mitsuba scene XML (its own integrator and emitters are used) "
                                 "or glTF 2.0 file (.gltf, .glb; told by content)")
    p.add_argument("--env", metavar="MAP", help="a glTF scene's environment: a lat-long map "
                                                "(default: none); not with an XML scene")
    p.add_argument("--max-depth", type=_t(opt.count("--max-depth", 1)), default=None,
                   help="a glTF scene's path integrator max_depth (default 8); not with an XML "
                        "scene")
    p.add_argument("--lmax", type=_t(opt.l_max), default=2, help="highest band (default 2)")
    p.add_argument("--height", type=_t(opt.count("--height", 3)), default=64,
                   help="capture map height (width 2x; default 64)")
    p.add_argument("--batches", type=_t(opt.count("--batches", 2)), default=16,
                   help="independent batches for std_error (default 16)")
    p.add_argument("--seed", type=_t(opt.seed), default=0, help=f"0 to {opt.SEED_MAX} (default 0)")


def _add_lights_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lights", type=_t(opt.lights), default=0, metavar="N",
                   help=f"take up to N compact bright lights out of the map as directional lights "
                        f"plus SH of the rest ({opt.lights_help()}; default 0), each only where "
                        f"it lowers the predicted error of E")
    g.add_argument("--sun", dest="lights", action="store_const", const=1,
                   help="the same as --lights 1: the sun as a directional light")


def _bake_args(b) -> None:
    b.add_argument("input", nargs="*", help=f"image file ({opt.read_formats()}); omit for the default sky; "
                                            "several: one file each in the -o folder; six with "
                                            "--layout faces")
    b.add_argument("-o", "--output", help=f"write the coefficients as JSON (shbake.sh/1) here, "
                                          f"or with --to the target's file; {OUTPUT_HELP}; '-': "
                                          f"to stdout (one input); without it, print a table")
    b.add_argument("--jobs", type=_t(opt.count("--jobs")), metavar="N",
                   help="bake several inputs in N worker processes (default 1; not with "
                        "--scheduler)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="bake several inputs on a Dask cluster (tcp://host:8786; pip install "
                        "'shbake[dask]'); waits $SHBAKE_CONNECT_TIMEOUT seconds (default 10) "
                        "for it to answer")
    b.add_argument("--skip-unchanged", action="store_true",
                   help="several inputs: leave alone every JSON whose input bytes and options "
                        "are those it was baked from (fingerprints in OUTPUT/"
                        ".shbake-fingerprints); a JSON a bake gives the same bytes is never "
                        "rewritten anyway")
    b.add_argument("--summary", metavar="FILE", help="several inputs: also write the batch's "
                                                     "table as FILE.csv or FILE.json")
    b.add_argument("--lmax", type=_t(opt.l_max), default=2, help="highest band (default 2: 9 coefficients)")
    b.add_argument("--irradiance-map", metavar="IMAGE",
                   help=f"also write E(n) as a lat-long image ({opt.image_help()})")
    b.add_argument("--size", type=_t(opt.image_size), default=(256, 128), metavar="WxH",
                   help="size of --irradiance-map (default 256x128)")
    b.add_argument("--window", type=_t(opt.window), default="none", metavar="W",
                   help=f"deringing: {opt.window_help()} (default none; auto: the weakest window "
                        f"with E >= 0 everywhere)")
    b.add_argument("--layer", metavar="NAME", help="EXR layer to read (e.g. diffuse for diffuse.R/G/B)")
    b.add_argument("--nan", choices=opt.nan_policies(), default="refuse",
                   help="NaN/Inf pixels: refuse the map (default) or set them to 0")
    b.add_argument("--clamp", type=_t(opt.positive("--clamp")), metavar="MAX",
                   help="limit pixel values (and +Inf) to MAX")
    b.add_argument("--clamp-negative", action="store_true", help="set negative pixel values to 0")
    _add_layout_args(b)
    b.add_argument("--mirror", choices=opt.mirror_axes(),
                   help="the file's directions are mirrored in this axis (cmgen's default cube "
                        "output: x; a left-handed D3D cube: z)")
    _add_lights_args(b)
    _add_rotation_args(b)
    g = b.add_argument_group("engine file (as shbake export writes it from the baked JSON)")
    g.add_argument("--to", metavar="TARGET",
                   help="write this export target's file instead of the JSON (the targets of "
                        "shbake export --help: gltf, threejs, unity, ...); a folder -o gets "
                        "<stem><the target's extension> per map")
    _add_export_args(g)


def _add_export_args(g, mirror: bool = False) -> None:
    """The export options ``export`` and ``bake --to`` share (``bake``'s --mirror is its own:
    the input file's mirror, applied before the export, as ``bake --mirror`` then ``export``)."""
    g.add_argument("--frame", choices=opt.frames(),
                   help="world axes in this frame, instead of lining up with how the engine "
                        "shows the source file (the default; see docs/engines.md)")
    if mirror:
        g.add_argument("--mirror", choices=opt.mirror_axes(), help="mirror one more axis")
    g.add_argument("--map", metavar="IMAGE",
                   help="gltf: the map its specular cube is made from (default: the file the "
                        "coefficients were baked from; one input only)")
    g.add_argument("--specular-size", type=_t(opt.count("--specular-size", 2)), metavar="N",
                   help="gltf: face size of the specular cube's mip 0, a power of two >= 32 "
                        "(default: about the map's face size, at most 256)")


#: How every command's -o takes a folder (shbake.atomic.output_paths).
OUTPUT_HELP = ("a folder (ending in /, or existing) gets <stem><extension> per input; missing "
               "folders are made")


def _rotate_args(r) -> None:
    r.add_argument("input", help="coefficient JSON (shbake.sh/1)")
    r.add_argument("-o", "--output", required=True,
                   help=f"rotated coefficient JSON ({OUTPUT_HELP}; '-': to stdout)")
    _add_rotation_args(r)


def _compare_args(c) -> None:
    c.add_argument("input", nargs="?", help="lat-long map (2:1); omit for the default sky")
    c.add_argument("-o", "--output", required=True, help="report folder (made if missing)")
    c.add_argument("--scene", default=None, help="Mitsuba scene XML using $envmap, $spp, $size "
                                                 "(default: shbake's sphere.xml), or a glTF 2.0 "
                                                 "file with a perspective camera, lit by the map")
    c.add_argument("--lmax", type=_t(opt.l_max), default=2, help="SH order to test (default 2)")
    c.add_argument("--spp", type=_t(opt.count("--spp", 2)), default=256,
                   help="samples per pixel (default 256)")
    c.add_argument("--size", type=_t(opt.count("--size", 8)), default=128,
                   help="image width and height (default 128)")
    c.add_argument("--passes", type=_t(opt.count("--passes", 2)), default=8,
                   help="independent passes for the noise (default 8)")
    c.add_argument("--seed", type=_t(opt.seed), default=0,
                   help=f"seed of the first pass, 0 to {opt.SEED_MAX} (default 0)")
    c.add_argument("--tol", type=_t(opt.positive("--tol")),
                   help="fail (exit 1) if the SH error beyond noise exceeds this")
    _add_lights_args(c)


def _diff_args(d) -> None:
    d.add_argument("image")
    d.add_argument("reference")
    d.add_argument("--metric", choices=opt.metrics(), default="rel-rmse")
    d.add_argument("--tol", type=_t(opt.tolerance), help="threshold (default 0.01, 40 dB, 0.05)")
    d.add_argument("--mask", help="EXR whose pixels with luminance > 0.5 are compared")
    d.add_argument("--diff-image", metavar="IMAGE",
                   help=f"write IMAGE - REFERENCE here ({opt.image_help()}; a .png shows "
                        f"|IMAGE - REFERENCE|)")
    d.add_argument("--noise", type=_t(opt.noise), metavar="X",
                   help="rel-rmse: IMAGE's relative RMS Monte-Carlo noise, sqrt(mean pixel "
                        "variance of luminance) / mean luminance (default: the "
                        "shbake_noise_rel_rmse an EXR records; REFERENCE without one is "
                        "taken to be as noisy as IMAGE); then the error beyond the noise of "
                        "both, and the mean shift, are judged against --tol (docs/guide.md)")


def _probe_args(pr) -> None:
    _add_probe_args(pr)
    pr.add_argument("--at", type=_t(opt.floats(3, "--at")), required=True, metavar="X,Y,Z")
    pr.add_argument("--spp", type=_t(opt.count("--spp", 2)), default=256,
                    help="rays per capture texel (default 256)")
    pr.add_argument("-o", "--output", help=f"probe JSON ({OUTPUT_HELP}; '-': to stdout); "
                                           f"without it, print a table")


def _grid_args(gr) -> None:
    _add_probe_args(gr)
    gr.add_argument("--bbox", type=_t(opt.floats(6, "--bbox")), required=True,
                    metavar="X0,Y0,Z0,X1,Y1,Z1")
    gr.add_argument("--res", type=_t(opt.integers(3, "--res")), default=[4, 4, 4],
                    metavar="NX,NY,NZ")
    gr.add_argument("--spp", type=_t(opt.count("--spp", 2)), default=64,
                    help="rays per capture texel (default 64)")
    gr.add_argument("-o", "--output", required=True,
                    help=f"grid file (.npz), or with --to the volume's file; {OUTPUT_HELP}")
    gr.add_argument("--to", choices=opt.volumes(),
                    help="write the probe volume an engine loads instead of the .npz "
                         "(docs/engines.md: probe volumes)")
    gr.add_argument("--cell-checks", type=_t(opt.count("--cell-checks", 0)), default=8,
                    metavar="N", help="also trace probes at up to N cell centres, the reference "
                                      "of the interpolation error `info` reports (default 8)")
    _add_dilate_arg(gr)
    gr.add_argument("--scheduler", metavar="ADDRESS",
                    help="trace the grid's batches of rays on a Dask cluster (tcp://host:8786); "
                         "its workers must read SCENE at the same path (pip install 'shbake[dask]')")


def _convert_args(cv_) -> None:
    cv_.add_argument("input", nargs="+", help="image file (six with --layout faces); several: "
                                              "one output each in the -o folder")
    cv_.add_argument("--to", required=True, choices=opt.layouts())
    cv_.add_argument("-o", "--output", required=True,
                     help=f"output image ({opt.image_help()}); {OUTPUT_HELP} (each keeps its "
                          f"own .exr or .hdr); for --to faces a folder: px.exr ... nz.exr")
    cv_.add_argument("--size", type=_t(opt.convert_size), metavar="N|WxH",
                     help="face size (cube layouts), height (latlong, always 2:1) or diameter "
                          "(angular), or the written image's WxH (latlong 256x128 = 128, "
                          "hcross 1024x768 = 256); default: about as many pixels as the input")
    cv_.add_argument("--layer", metavar="NAME", help="EXR layer to read")
    _add_layout_args(cv_)


def _info_args(inf) -> None:
    inf.add_argument("input", help="coefficient JSON (shbake.sh/1) or probe grid (.npz), told "
                                   "apart by content")


def _add_dilate_arg(p) -> None:
    p.add_argument("--no-dilate", action="store_true",
                   help="keep the probes inside or on geometry as traced (default: replace each "
                        "by the mean of its valid neighbours, recorded per probe)")


def _export_args(ex) -> None:
    ex.add_argument("input", nargs="+", help="coefficient JSON (shbake.sh/1) or probe grid "
                                             "(.npz, told by content); several: one file "
                                             "each in the -o folder")
    ex.add_argument("--to", required=True, choices=opt.export_targets(),
                    help="coefficients: an export target; a probe grid: a probe-volume target "
                         "(docs/engines.md)")
    _add_dilate_arg(ex)
    ex.add_argument("-o", "--output", required=True,
                    help=f"the target's file; {OUTPUT_HELP}; '-': to stdout (one input)")
    _add_export_args(ex, mirror=True)


def _common_args(sp) -> None:
    sp.add_argument("--variant", choices=opt.variants(),
                    help="Dr.Jit/Mitsuba variant, for this process and every worker "
                         "(default: $SHBAKE_VARIANT or auto: CUDA where Dr.Jit finds a GPU, "
                         "else LLVM)")
    sp.add_argument("--threads", type=_t(opt.threads), metavar="N",
                    help=f"decode and kernel threads, at most {opt.max_threads_help()} (default: "
                         f"all cores; $SHBAKE_THREADS)")
    sp.add_argument("--max-pixels", type=_t(opt.count("--max-pixels")), metavar="N",
                    help="refuse larger maps (default $SHBAKE_MAX_PIXELS or 2^27)")
    sp.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    sp.add_argument("--debug", action="store_true", help="show tracebacks")


#: Every command: (name, help, description, handler, its arguments); :func:`build_parser`
#: adds the arguments of the command being run only.
_COMMANDS = (
    ("bake", "project an environment map (or the default sky) onto SH",
     "Project an environment map onto real SH exactly, texel by texel, in any layout (lat-long "
     "read as Mitsuba's envmap reads it, cube maps, angular maps) from EXR, Radiance HDR, DDS "
     "or KTX files. Without INPUT: the built-in default sky (Mitsuba's sunsky).",
     cmd_bake, _bake_args),
    ("rotate", "rotate a coefficient file (no re-projection)",
     "Rotate shbake.sh/1 coefficients by R, giving the lighting f'(w) = f(R^-1 w): the same as "
     "Mitsuba's envmap with to_world = R.",
     cmd_rotate, _rotate_args),
    ("compare", "Mitsuba ground truth vs SH reconstruction, with a report",
     "Render a diffuse convex object lit by the map (Mitsuba, direct lighting only) and compare "
     "it with the SH irradiance shading of the same pixels. Writes groundtruth.exr, sh.exr "
     "(and sh_lights.exr with --sun/--lights), error.exr, mask.exr (the pixels the metrics use: "
     "diff --mask), sheet.png, metrics.json.",
     cmd_compare, _compare_args),
    ("diff", "image regression check: exit 0 pass, 1 fail",
     "Compare IMAGE against REFERENCE on luminance. rel-rmse and max-rel pass at or below "
     "--tol, psnr at or above. With a noise (--noise, or recorded in the EXRs, as compare's "
     "groundtruth.exr records it), rel-rmse judges the error beyond the two images' noise "
     "and their mean shift, allowing for the sampling spread of the noise.",
     cmd_diff, _diff_args),
    ("probe", "SH of the radiance Mitsuba renders at a point in a scene",
     "Capture the incident radiance at a point through the scene's integrator and project it "
     "exactly; the JSON has std_error for every coefficient.",
     cmd_probe, _probe_args),
    ("grid", "a regular 3D grid of probes: .npz, or a probe volume with --to",
     "Bake probes on a regular grid over a box (vectorized over probes); probes inside geometry "
     "are flagged.",
     cmd_grid, _grid_args),
    ("convert", "convert an environment between layouts",
     "Resample an environment into another layout (bilinear, supersampled when shrinking); "
     "chromaticities, pixel type and header attributes are kept; the output is atomic.",
     cmd_convert, _convert_args),
    ("info", "conventions and diagnostics of a coefficient file or grid",
     "Print a shbake.sh/1 file's conventions, l_max, minimum irradiance, negative fraction, "
     "truncation error, window and lights; or a probe grid's (.npz) layout and truncation.",
     cmd_info, _info_args),
    ("export", "coefficients (or a grid's probe volume) in an engine's file",
     "Write the coefficients in a target's own convention (docs/engines.md: the targets, their "
     "frames, units and how to load each file).",
     cmd_export, _export_args),
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser (its choices come from the library).

    With ``command`` only that command's arguments are added, so only the registries it needs
    are imported (``shbake bake`` does not load the export targets); None adds every command's
    (``shbake --help``, the docs)."""
    p = _Parser(prog="shbake", description="Spherical-harmonic irradiance baking on Mitsuba 3.")
    p.add_argument("--version", action="version", version=f"shbake {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    p.commands = {}  # name -> its parser: an unknown option is reported in the command's name
    for name, help_, description, func, add_arguments in _COMMANDS:
        sp = sub.add_parser(name, help=help_, description=description)
        sp.set_defaults(func=func)
        p.commands[name] = sp
        if command in (None, name):
            add_arguments(sp)
            _common_args(sp)
    return p


def _preflight(args) -> None:
    """What options must hold together, checked before anything is loaded, read or made (the
    library checks them again where they are used): a --scheduler address's form, --jobs with
    --scheduler, a capture's --spp/--batches/--height, compare's --spp/--passes/--size/--seed,
    --specular-size against the pixel limit."""
    streams = [p for k in ("input", "image", "reference", "map", "mask")
               for p in ([getattr(args, k, None)] if not isinstance(getattr(args, k, None), list)
                         else getattr(args, k)) if p is not None and stream_kind(p) is not None]
    for p in set(streams):
        if streams.count(p) > 1:
            raise UsageError(f"{input_name(p)} is given {streams.count(p)} times: it can be read "
                             f"only once ({stream_kind(p)}); save it to a file to use it again")
    if getattr(args, "scheduler", None) is not None:
        from ..parallel import check_address

        check_address(args.scheduler)
    if hasattr(args, "jobs"):
        if args.jobs is not None and args.scheduler is not None:
            raise UsageError("--jobs and --scheduler do not go together: with --scheduler the "
                             "cluster's workers bake")
        args.jobs = 1 if args.jobs is None else args.jobs
    if getattr(args, "specular_size", None) is not None and getattr(args, "to", None):
        from ..export.specular import check_size

        check_size(args.specular_size)
    if args.command in ("probe", "grid"):
        from ..probes.capture import check_capture

        check_capture(args.spp, args.batches, args.height, f"{args.command}()")
    if args.command == "compare":
        from ..compare import check_render

        check_render(args.spp, args.passes, args.size)
        if args.seed + args.passes - 1 > opt.SEED_MAX:
            raise UsageError(f"--seed {args.seed} with --passes {args.passes}: the passes take "
                             f"seeds {args.seed} to {args.seed + args.passes - 1}, over "
                             f"{opt.SEED_MAX}")


NEEDS_DRJIT = {"bake", "rotate", "compare", "probe", "grid", "info", "export", "diff", "convert"}
NEEDS_MITSUBA = {"compare", "probe", "grid"}


# ----------------------------------------------------------------------------------------------
# shbake ibl: each engine's image-based lighting files (shbake.ibl), one block with its parser
# ----------------------------------------------------------------------------------------------


def cmd_ibl(args) -> int:
    from .. import ibl
    from . import report

    bar = progress = None
    if not args.quiet and sys.stderr.isatty():  # on a terminal: a bar over the GGX samples
        from tqdm import tqdm

        bar = tqdm(total=1, desc="prefilter", unit="sample", unit_scale=True, leave=False,
                   file=sys.stderr)

        def progress(done, total):
            bar.total = total
            bar.update(done - bar.n)
    try:
        written = ibl.write(args.input, args.output, args.engines, specular_size=args.specular_size,
                            irradiance_size=args.irradiance_size, l_max=args.lmax,
                            format=args.format, lights=args.lights, layout=args.layout,
                            flip=args.flip, layer=args.layer, samples=args.samples,
                            progress=progress)
    finally:
        if bar is not None:
            bar.close()
    signals.commit()
    for engine, paths in written.items():
        _say(args, report.ibl_written(engine, paths))
    return 0


def _ibl_args(i) -> None:
    from .. import ibl
    from ..ibl import ktx2

    i.add_argument("input", nargs="?", help=f"environment map ({opt.read_formats()}; any layout); omit "
                                            "for the default sky")
    i.add_argument("-o", "--output", required=True,
                   help="a folder (ending in /): it gets one folder per engine")
    i.add_argument("--for", dest="engines", choices=("all",) + ibl.names(), default="all",
                   help="the engine whose files to write (default all; docs/engines.md: each "
                        "file and how to load it)")
    i.add_argument("--specular-size", type=_t(opt.count("--specular-size", 2)), metavar="N",
                   help="face size of the specular mip 0, a power of two in [32, 2048] "
                        "(default: about the map's face size, at most 512)")
    i.add_argument("--irradiance-size", type=_t(opt.count("--irradiance-size")), metavar="N",
                   default=32, help="face size of a Lambertian irradiance cube (default 32)")
    i.add_argument("--lmax", type=_t(opt.l_max), default=2,
                   help="band limit of the irradiance cube's and the engines' SH (default 2)")
    i.add_argument("--format", choices=tuple(ktx2.FORMATS), default=ktx2.DEFAULT_FORMAT,
                   help="KTX 2.0 texel format: " + ", ".join(
                       f"{f.name} (VK_FORMAT_{f.vk_name})" for f in ktx2.FORMATS.values()))
    i.add_argument("--samples", type=_t(opt.count("--samples")), metavar="N", default=4096,
                   help="GGX samples per texel of a specular mip, 1 to 2^25 (default 4096; a "
                        "mip takes at most 2^25 in all)")
    i.add_argument("--layer", metavar="NAME", help="EXR layer to read")
    _add_layout_args(i)
    _add_lights_args(i)


_COMMANDS += (("ibl", "image-based lighting files engines load (KTX2 cubes, Babylon .env)",
               "Bake an environment map into each engine's image-based lighting: GGX specular "
               "cube mip chains at the roughness each engine's shader reads each mip at, a "
               "Lambertian irradiance cube where the engine reads one, Babylon's .env, and "
               "with --sun the lights taken out of the cubes as analytic lights "
               "(docs/engines.md).", cmd_ibl, _ibl_args),)
NEEDS_DRJIT.add("ibl")


# ----------------------------------------------------------------------------------------------
# shbake fit: the environment lighting fitted to images of a known scene (shbake.fit)
# ----------------------------------------------------------------------------------------------


def cmd_fit(args) -> int:
    from .. import fit
    from . import report

    if args.output == STDOUT:
        raise UsageError("-o -: give a file; the fit's file is large (its covariance)")
    if args.sheet is not None and (args.sheet == STDOUT
                                   or not args.sheet.lower().endswith(".png")):
        raise UsageError(f"--sheet {args.sheet}: the sheet is a PNG file; name it *.png")
    out = _output(args, [args.scene], ".json")  # a folder receives <scene stem>.json
    _check_output(out, args.sheet, inputs=[args.scene, *args.image, *(args.mask or [])]
                  + ([args.prior] if args.prior else []), names=["-o", "--sheet"])
    mask = args.mask[0] if args.mask and len(args.mask) == 1 else args.mask
    result = fit.fit(args.scene, args.image, l_max=args.lmax, mask=mask, spp=args.spp,
                     passes=args.passes, seed=args.seed, regularize=args.regularize,
                     prior=args.prior, rcond=args.rcond, lights=args.lights,
                     max_depth=args.max_depth, free_scale=args.free_scale, basis=args.basis)
    fit.write_fit(result, out)
    if args.sheet is not None:
        fit.write_sheet(result, args.sheet)
    for line in report.fit_lines(result, out):
        _say(args, line)
    if args.sheet is not None:
        _say(args, f"shbake: wrote {args.sheet} (input | refit | residual, one row per image)")
    return 0


def _fit_lights(value: str) -> int:
    if value.strip() not in ("0", "1"):
        raise UsageError(f"--lights {value}: must be 0 or 1 (one directional light)")
    return int(value)


def _fit_args(f) -> None:
    from .. import fit

    f.add_argument("scene", help="Mitsuba scene XML whose environment is an envmap emitter "
                                 "reading $envmap, with one sensor per image, in order; or a "
                                 "glTF 2.0 file (.gltf, .glb; told by content) whose perspective "
                                 "cameras, in its node order, are the sensors")
    f.add_argument("--image", action="append", required=True, metavar="IMAGE",
                   help="an image of the scene, one per sensor (glTF camera) in the scene's "
                        "order; repeat for each: EXR or HDR (linear), or an 8- or 16-bit sRGB "
                        "PNG or JPEG (decoded to linear; its saturated pixels are left out)")
    f.add_argument("--max-depth", type=_t(opt.count("--max-depth", 1)), default=None,
                   help="a glTF scene's path integrator max_depth (default 8); not with an XML "
                        "scene")
    f.add_argument("--mask", action="append", metavar="IMAGE",
                   help="an image whose pixels with luminance > 0.5 are fitted (as diff "
                        "--mask): once for every image, or once per --image, in order")
    f.add_argument("--lmax", type=_t(opt.l_max_upto(fit.FIT_L_MAX)), default=2,
                   help=f"SH order fitted, at most {fit.FIT_L_MAX} (default 2)")
    f.add_argument("-o", "--output", required=True,
                   help="coefficient JSON (shbake.sh/1, with the fit's covariance, residuals "
                        "and singular values under 'fit')")
    f.add_argument("--sheet", metavar="PNG",
                   help="also write a sheet: one row per image, input | refit render (the "
                        "scene under the fitted lighting) | signed residual")
    f.add_argument("--spp", type=_t(opt.count("--spp", 2)), default=None,
                   help=f"samples per pixel of every basis render (default {fit.SPP_BATCHED} "
                        f"with the batched basis, {fit.SPP_MAPS} with --basis maps)")
    f.add_argument("--basis", choices=fit.BASIS_ROUTES, default="auto",
                   help="how the basis images are rendered: batched (one render per pass "
                        "gives all, traced as Mitsuba's path integrator), maps (each basis "
                        "function's positive and negative part as an envmap through the "
                        "scene's own integrator), auto (batched with a path integrator; the "
                        "default)")
    f.add_argument("--passes", type=_t(opt.count("--passes", 2)), default=4,
                   help="independent passes of the basis renders, for the noise (default 4)")
    f.add_argument("--seed", type=_t(opt.seed), default=0,
                   help=f"seed of the first basis render, 0 to {opt.SEED_MAX} (default 0)")
    f.add_argument("--regularize", type=_t(opt.non_negative("--regularize")), default=0.0,
                   metavar="LAMBDA",
                   help="Tikhonov regularisation toward --prior (default: a flat sky of the "
                        "fitted mean), relative to the data term's mean diagonal (default: none)")
    f.add_argument("--prior", metavar="JSON",
                   help="with --regularize: the coefficient file the fit is pulled toward")
    f.add_argument("--rcond", type=_t(opt.positive("--rcond")), default=fit.RCOND,
                   help=f"relative singular value below which a direction of the coefficients "
                        f"is reported unconstrained (default {fit.RCOND})")
    f.add_argument("--lights", type=_t(_fit_lights), default=0, metavar="N",
                   help="0, or 1: fit a directional light (a sun) alongside the SH; written as "
                        "the file's light, so exports carry it (default 0)")
    f.add_argument("--free-scale", action="store_true",
                   help="the scene's albedos are known up to one global factor: fit it too "
                        "where the images constrain it (a path integrator of max_depth <= 5; "
                        "not with --lights or --regularize)")


_COMMANDS += (("fit", "environment lighting fitted to images of a known scene",
               "Fit SH environment lighting to images of a scene whose geometry and materials "
               "are known (Mitsuba XML or glTF): the scene is rendered under every basis "
               "function (in one batched render per pass with a path integrator), and the "
               "images' pixels are a linear least-squares problem corrected for the basis "
               "renders' noise. Writes the coefficients with their covariance, each image's residual "
               "and the design matrix's singular values (docs/guide.md).", cmd_fit, _fit_args),)
NEEDS_DRJIT.add("fit")
NEEDS_MITSUBA.add("fit")


def _load_extensions(args) -> None:
    """Load what the command will need while signals are deferred, then let them through."""
    from .. import backend

    workers = getattr(args, "scheduler", None) or getattr(args, "jobs", 1) != 1
    if args.command in NEEDS_DRJIT and not workers:  # with workers, only they bake
        if args.command in NEEDS_MITSUBA or (args.command == "bake" and not args.input):
            backend.mitsuba()  # the variant's extension too (after the libLLVM checks)
        elif args.command != "bake":  # bake() loads Dr.Jit while its file decodes
            backend.arrays()
    signals.current.go_live()


def main(argv=None) -> int:
    """Run the command line; returns the exit status (module docstring)."""
    # First of all, so that an interrupt during start-up is handled like any other.  An
    # interrupt inside a C extension's initialization can surface as another exception, so the
    # flag, not the exception type, decides.
    state = signals.start()
    try:
        rc = _main(argv)
    except BaseException:
        if not state.interrupted:
            raise
        rc = EXIT_INTERRUPT
    if state.interrupted and not state.committed:
        print("shbake: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    return rc


def run() -> None:
    """The console script (``shbake``, ``python -m shbake``, ``cli.py``): :func:`main`, then
    exit without interpreter teardown, as mypy's ``hard_exit`` does.

    Every output is committed and closed when :func:`main` returns, so teardown only frees
    memory the OS takes back anyway; tearing down Dr.Jit and LLVM took 75-125 ms at the end of
    every ``shbake bake`` (a tenth of a 4096×2048 one).  Dr.Jit writes its kernel cache when it
    compiles, not at exit.  In-process callers of :func:`main` (tests, scripts) are unaffected,
    and under a profiler or tracer (``python -m cProfile``, coverage, a debugger) the process
    exits normally, so that their output is written at exit.
    """
    try:
        rc = main()
    except SystemExit as e:  # argparse: --help, --version, usage errors
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if e.code is not None and not isinstance(e.code, int):
            print(e.code, file=sys.stderr)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:  # a closed pipe (``shbake info x | head -1``): what was read was read
        rc = rc or EXIT_FAIL
    if sys.gettrace() is not None or sys.getprofile() is not None:
        sys.exit(rc)  # a profiler's or coverage's results are written at exit
    os._exit(rc)


def _main(argv=None) -> int:
    from ..backend import BackendError

    argv = opt.join_negative_values(list(sys.argv[1:] if argv is None else argv))
    names = {c[0] for c in _COMMANDS}
    parser = build_parser(argv[0] if argv and argv[0] in names else None)
    if argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version"):
        parser.error(f"unrecognized option {argv[0]}: a command comes first "
                     f"({', '.join(c[0] for c in _COMMANDS)})")
    args, extra = parser.parse_known_args(argv)
    if extra:  # as parse_args would, but in the command's name ("shbake ibl: error: ...")
        parser.commands.get(args.command, parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    try:
        from ..backend import configure

        configure(variant=args.variant, threads=args.threads, max_pixels=args.max_pixels)
        if getattr(args, "max_pixels", None) is not None:
            args.max_pixels = None  # in force through the settings
        _preflight(args)
        _load_extensions(args)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rc = args.func(args)
        signals.commit()
        for w in caught:
            if not args.quiet:
                print(f"shbake {args.command}: warning: {flagged(str(w.message), args.command)}",
                      file=sys.stderr)
        return rc
    except (InputError, UsageError, OutputError) as e:
        if args.debug:
            raise
        print(f"shbake {args.command}: error: {flagged(str(e), args.command)}", file=sys.stderr)
        return EXIT_USAGE
    except BackendError as e:
        if args.debug:
            raise
        print(f"shbake {args.command}: error: {flagged(str(e), args.command)}", file=sys.stderr)
        # The console script leaves without interpreter teardown (run()): once, a process
        # whose Dr.Jit had rejected its libLLVM hung at exit.  Outputs are atomic.
        return EXIT_BACKEND
    except KeyboardInterrupt:
        return EXIT_INTERRUPT
    except BrokenPipeError:  # the reader left (``shbake info x | head -1``): not a bug; quiet,
        # as the tools it is piped into are, and stdout pointed away so no later flush fails
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAIL
    except Exception:  # a broken internal contract: a bug, never the user's input
        if signals.current.interrupted:  # an interrupt inside a kernel surfaces as another
            return EXIT_INTERRUPT  # exception (Dr.Jit's RuntimeError): the flag decides
        traceback.print_exc()
        print(f"shbake {args.command}: internal error: {BUG_REPORT}", file=sys.stderr)
        return EXIT_FAIL


if __name__ == "__main__":
    run()
