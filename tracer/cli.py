"""The `tracer` command.

    tracer render SCENE.toml -o out.png [--accel NAME] [--spp N] [--size WxH] [--depth N]
                                        [--threads N] [--precision float32|float64]
    tracer check SCENE.toml ...         (reference.check: the tracer against Embree and Mitsuba)
    tracer sweep SWEEP.toml -o OUTDIR   (tracer.sweep: a matrix of scenes x accelerators x ...)
    tracer plan SCENE.toml --max-error 1.0 -o planned.toml   (tracer.plan: the cheapest setup)

`render` and `sweep` run in this process, or with --workers N / --scheduler ADDR on Dask
(tracer.distributed; render then computes bands of rows on the workers, bit-identically).

`render` takes its settings from the scene file's [render] table; options given on the command
line override them. The output format follows the suffix: .png (8-bit sRGB), .exr or .npy
(linear float radiance). A scene file that cannot be loaded exits with status 2 and a message
naming the file and key; other bad arguments exit with status 2 too.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

from . import distributed, sweep
from .imageio import FORMATS, image_format, write_image
from .plan import add_parser as add_plan_parser
from .render import MIN_WEIGHT, render
from .scene import accelerator_params
from .sceneio import SceneFileError, load_scene

EXIT_USAGE = 2     # bad arguments or a bad scene file (argparse's own status for usage errors)
EXIT_FAILURE = 1   # the render or the output file failed


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}")
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return w, h


def positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


def nonnegative_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return n


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tracer", description="Whitted ray tracer: render TOML scene files "
        "(format: docs/scene-format.md) and check them against Embree and Mitsuba 3.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    render = commands.add_parser(
        "render", help="render a scene file to an image",
        description="Render a scene file. Options override the file's [render] table.")
    render.add_argument("scene", type=Path, metavar="SCENE.toml")
    render.add_argument("-o", "--output", type=Path, metavar="OUT",
                        help="output image: " + ", ".join(f"{s} ({d})" for s, d in FORMATS.items())
                        + "; default: the scene's name with .png, in the current directory")
    render.add_argument("--accel", metavar="NAME", help="accelerator (tr.accelerators())")
    render.add_argument("--spp", type=positive_int, metavar="N",
                        help="samples per pixel, a square: 1, 4, 9, 16, ...")
    render.add_argument("--size", type=parse_size, metavar="WxH", help="image size, e.g. 640x480")
    render.add_argument("--depth", type=nonnegative_int, metavar="N",
                        help="maximum number of specular bounces (max_depth)")
    render.add_argument("--threads", type=positive_int, metavar="N",
                        help="render threads (default: all cores; the image does not depend on it)")
    render.add_argument("--precision", choices=["float32", "float64"])
    render.add_argument("--tessellate", type=positive_int, metavar="N",
                        help="render every analytic shape as a mesh of about N triangles")
    render.add_argument("--accel-param", action="append", default=[], metavar="NAME=VALUE",
                        help="an accelerator parameter, e.g. --accel-param max_depth=12 with "
                        "--accel octree (repeatable; tr.accelerator_params(name) lists them)")
    distributed.add_options(render)
    render.set_defaults(run=run_render)
    sweep.add_parser(commands)
    add_plan_parser(commands)

    # `check` belongs to reference/check.py, which parses its own arguments (see main()).
    commands.add_parser(
        "check", add_help=False,
        help="check a scene against Embree and Mitsuba 3 (needs the [reference] extra)")
    return parser


def accel_params(accel: str, items: list[str]) -> dict:
    """NAME=VALUE strings -> the accelerator's parameters, as numbers where it wants numbers.
    (Unknown names pass through, for the core's error that lists the valid ones.)"""
    defs = accelerator_params(accel)
    convert = {"int": (int, "an integer"), "real": (float, "a number")}
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--accel-param must be NAME=VALUE, got {item!r}")
        kind = defs[name]["type"] if name in defs else None
        if kind in convert:
            to, what = convert[kind]
            try:
                value = to(value)
            except ValueError:
                raise ValueError(f"--accel-param {name} must be {what}, got {value!r}") from None
        params[name] = value
    return params


def run_render(args) -> int:
    output = args.output or Path(args.scene.stem + ".png")
    try:
        image_format(output)
    except ValueError as exc:
        return _fail(str(exc), EXIT_USAGE)
    try:
        scene, camera, settings = load_scene(args.scene, tessellate=args.tessellate)
    except SceneFileError as exc:
        return _fail(str(exc), EXIT_USAGE)

    # Command-line options override the scene file's [render] table; its accel_params hold
    # only for its own accelerator.
    file_params = settings.pop("accel_params", {})
    if args.accel not in (None, settings["accel"]):
        file_params = {}
    overrides = {"accel": args.accel, "spp": args.spp, "max_depth": args.depth,
                 "precision": args.precision}
    settings.update({k: v for k, v in overrides.items() if v is not None})
    if args.size is not None:
        settings["width"], settings["height"] = args.size

    t0 = time.perf_counter()
    try:
        params = {**file_params, **accel_params(settings["accel"], args.accel_param)}
        kw = dict(spp=settings["spp"], max_depth=settings["max_depth"], accel=settings["accel"],
                  precision=settings["precision"], accel_params=params,
                  min_weight=settings.get("min_weight", MIN_WEIGHT))
        if args.workers or args.scheduler:      # bands of rows on Dask workers
            with distributed.executor(args.workers, args.scheduler) as ex:
                image = distributed.render_tiles(ex, scene, camera, settings["width"],
                                                 settings["height"], threads=args.threads or 1,
                                                 **kw)
        else:
            image = render(scene, camera, settings["width"], settings["height"],
                           threads=args.threads, **kw)
    except ValueError as exc:   # a bad override (spp not a square, unknown accelerator, no Dask)
        return _fail(str(exc), EXIT_USAGE)
    seconds = time.perf_counter() - t0
    try:
        write_image(output, image)
    except OSError as exc:
        return _fail(f"cannot write {output}: {exc.strerror or exc}", EXIT_FAILURE)

    clipped = float(np.mean(np.any(image > 1.0, axis=2))) * 100.0
    print(f"{settings['width']}x{settings['height']}, spp {settings['spp']}, "
          f"depth {settings['max_depth']}, {settings['accel']} {settings['precision']}: "
          f"{seconds:.2f} s, mean {float(image.mean()):.3f}, {clipped:.1f}% clipped -> {output}")
    return 0


def run_check(argv: list[str]) -> int:
    """Hand `tracer check ARGS` to reference.check.main(ARGS), imported only now, since the
    reference package needs the [reference] extra (embreex, mitsuba, colour-science)."""
    try:
        check = importlib.import_module("reference.check")
        status = check.main(argv)
    except ModuleNotFoundError as exc:
        return _fail(f"'tracer check' needs the reference package and its dependencies "
                     f"(missing module: {exc.name}); install them with: "
                     f"pip install -e '.[reference]'", EXIT_FAILURE)
    return int(status or 0)


def _fail(message: str, status: int) -> int:
    print(f"tracer: error: {message}", file=sys.stderr)
    return status


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # reference.check parses its own options: pass everything after `check` through unchanged.
    if argv and argv[0] == "check":
        return run_check(argv[1:])
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
