"""The `tracer` command.

    tracer render SCENE.toml -o out.png [--accel NAME] [--spp N] [--size WxH] [--depth N]
                                        [--threads N] [--precision float32|float64] [--frame]
    tracer info SCENE.toml              (bounds, primitive counts, memory, accelerator build)
    tracer check SCENE.toml [--size WxH] [--spp N] [--accel NAME ...] [--precision P ...]
                            [--accel-param NAME=VALUE] [--depth N] [--rays N] [--seed S]
                            [--tessellate N] [--full] [-o DIR]
                                        (the tracer against Embree and Mitsuba: reference.check)
    tracer sweep SWEEP.toml -o OUTDIR   (tracer.sweep: a matrix of scenes x accelerators x ...)
    tracer plan SCENE.toml --max-error 1.0 -o planned.toml   (tracer.plan: the cheapest setup)
    tracer --version

`render` and `sweep` run in this process, or with --workers N / --scheduler ADDR on Dask
(tracer.distributed; render then computes bands of rows on the workers, bit-identically).
`render` takes its settings from the scene file's [render] table; options given on the command
line override them. The output format follows the suffix: .png (8-bit sRGB), .exr or .npy
(linear float radiance). A scene file that cannot be loaded exits with status 2 and a message
naming the file and key; other bad arguments exit with status 2 too. `check` exits with 0
when every tolerance holds, 1 when one is broken, 3 when the check is incomplete (a reference
package is not installed, or the image could not be compared).
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from . import __version__, distributed, sweep
from .camera import MAX_PIXELS, MAX_SPP, image_size
from .imageio import FORMATS, image_format, write_image
from .plan import add_parser as add_plan_parser
from .render import MAX_DEPTH, MIN_WEIGHT, BlackImageWarning, render
from .scene import accelerator_params, accelerators
from .sceneio import SceneFileError, load_scene
from .shapes import MAX_TRIANGLES
from .validate import arg_int

EXIT_OK = 0
EXIT_USAGE = 2     # bad arguments or a bad scene file (argparse's own status for usage errors)
EXIT_FAILURE = 1   # the render or the output file failed; `check`: a tolerance is broken
EXIT_INCOMPLETE = 3   # `check` compared no image: a reference is not installed, or not comparable
EXIT_INTERRUPTED = 130   # Ctrl-C (128 + SIGINT, as shells report it)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}")
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    try:
        return image_size(w, h)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


int_range = arg_int             # argparse types: an integer in [lo, hi]
positive_int = arg_int(1)
nonnegative_int = arg_int(0)


def square_int(text: str) -> int:
    n = positive_int(text)
    if math.isqrt(n) ** 2 != n:
        raise argparse.ArgumentTypeError(f"expected a square number of samples (1, 4, 9, ...), "
                                         f"got {text!r}")
    return n


depth = arg_int(0, MAX_DEPTH)   # max_depth: specular bounces


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tracer", description="Whitted ray tracer: render TOML scene files "
        "(format: docs/scene-format.md) and check them against Embree and Mitsuba 3.")
    parser.add_argument("--version", action="version", version=f"tracer {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    render = commands.add_parser(
        "render", help="render a scene file to an image",
        description="Render a scene file. Options override the file's [render] table.")
    render.add_argument("scene", type=Path, metavar="SCENE.toml")
    render.add_argument("-o", "--output", type=Path, metavar="OUT",
                        help="output image: " + ", ".join(f"{s} ({d})" for s, d in FORMATS.items())
                        + "; default: the scene's name with .png, in the current directory")
    render.add_argument("--accel", metavar="NAME", help="accelerator (tr.accelerators())")
    render.add_argument("--spp", type=int_range(1, MAX_SPP), metavar="N",
                        help=f"samples per pixel, a square: 1, 4, 9, 16, ... (at most {MAX_SPP})")
    render.add_argument("--size", type=parse_size, metavar="WxH",
                        help=f"image size, e.g. 640x480 (at most {MAX_PIXELS} pixels)")
    render.add_argument("--depth", type=depth, metavar="N",
                        help=f"maximum number of specular bounces (max_depth, at most {MAX_DEPTH})")
    render.add_argument("--threads", type=positive_int, metavar="N",
                        help="render threads (default and most: all cores; the image does not "
                        "depend on it)")
    render.add_argument("--precision", choices=["float32", "float64"])
    render.add_argument("--tessellate", type=int_range(1, MAX_TRIANGLES), metavar="N",
                        help="render every analytic shape as a mesh of about N triangles "
                        f"(at most {MAX_TRIANGLES})")
    render.add_argument("--frame", action="store_true",
                        help="point the camera along its viewing direction at the scene's bounds, "
                        "from just far enough to see all of it (as [camera] frame = true); a file "
                        "without lights then gets the automatic light")
    render.add_argument("--accel-param", action="append", default=[], metavar="NAME=VALUE",
                        help="an accelerator parameter, e.g. --accel-param max_depth=12 with "
                        "--accel octree (repeatable; tr.accelerator_params(name) lists them)")
    distributed.add_options(render)
    render.set_defaults(run=run_render)
    sweep.add_parser(commands)
    add_plan_parser(commands)

    info = commands.add_parser(
        "info", help="describe a scene file: bounds, primitives, memory",
        description="Load a scene file and print its bounds, its primitive counts per kind, the "
        "memory of its geometry and the build statistics of its accelerator.")
    info.add_argument("scene", type=Path, metavar="SCENE.toml")
    info.add_argument("--accel", metavar="NAME", help="accelerator to build (default: the file's)")
    info.add_argument("--precision", choices=["float32", "float64"])
    info.add_argument("--tessellate", type=int_range(1, MAX_TRIANGLES), metavar="N",
                      help="as for render")
    info.set_defaults(run=run_info)

    add_check_arguments(commands.add_parser(
        "check", help="check a scene against Embree and Mitsuba 3 (needs the [reference] extra)",
        description="Check a scene file's hits against Embree and its image against Mitsuba 3. "
        "Exit status: 0 every tolerance holds, 1 one is broken, 2 bad arguments or scene file, "
        "3 incomplete (a reference package is not installed, or no image could be compared)."))
    return parser


def add_check_arguments(check: argparse.ArgumentParser) -> None:
    check.add_argument("scene", type=Path, metavar="SCENE.toml")
    check.add_argument("--size", type=parse_size, default=(64, 48), metavar="WxH",
                       help="image size and camera-ray grid (default 64x48)")
    check.add_argument("--spp", type=square_int, default=4, metavar="N",
                       help="samples per pixel, a square (default 4)")
    check.add_argument("--accel", nargs="+", action="extend", metavar="NAME",
                       help="accelerators to check (default: all of tr.accelerators())")
    check.add_argument("--accel-param", action="append", default=[], metavar="NAME=VALUE",
                       help="an accelerator parameter, given to every checked accelerator that "
                       "has it (repeatable)")
    check.add_argument("--precision", nargs="+", action="extend",
                       choices=["float32", "float64"], help="precisions (default float64)")
    check.add_argument("--depth", type=depth, metavar="N",
                       help="max_depth (default: the scene file's)")
    check.add_argument("--rays", type=nonnegative_int, default=4096, metavar="N",
                       help="random secondary rays besides the camera rays (default 4096)")
    check.add_argument("--seed", type=int, default=0, help="seed of the random rays (default 0)")
    check.add_argument("--tessellate", type=int_range(1, MAX_TRIANGLES), metavar="N",
                       help="check the scene with every analytic shape as a mesh of about N "
                       "triangles (Mitsuba has no superellipsoids, conoids or cylindroids)")
    check.add_argument("--full", action="store_true",
                       help="check brute force and the quadrant scheme on every ray and image "
                       "even above 20000 primitives (slow)")
    check.add_argument("-o", "--output", type=Path, default=Path("check-out"), metavar="DIR",
                       help="folder for the images (default ./check-out)")
    check.set_defaults(run=run_check)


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


def check_accel_params(accels: list[str], items: list[str]) -> dict:
    """`tracer check --accel-param` strings -> {accelerator: its parameters}: each NAME=VALUE
    goes to every checked accelerator that has a parameter NAME; one that none has is an
    error."""
    params = {accel: {} for accel in accels}
    for item in items:
        name, sep, _ = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--accel-param must be NAME=VALUE, got {item!r}")
        takers = [a for a in accels if name in accelerator_params(a)]
        if not takers:
            raise ValueError(f"--accel-param {name}: no checked accelerator has it; "
                             + "; ".join(f"{a}: {', '.join(accelerator_params(a)) or 'none'}"
                                         for a in accels))
        for accel in takers:
            params[accel].update(accel_params(accel, [item]))
    return params


def output_problem(path: Path, folder: bool = False) -> str | None:
    """Why `path` cannot be written (a file, or with folder=True a folder to create), or None:
    checked before rendering so that a long render is not lost."""
    path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            return f"cannot write into {path}: it is not a folder"
        existing = next(p for p in [path, *path.parents] if p.exists())
        if not existing.is_dir():
            return f"cannot make the folder {path}: {existing} is not a folder"
    else:
        if path.is_dir():
            return f"cannot write {path}: it is a folder"
        existing = path.parent
        if not existing.is_dir():
            return f"cannot write {path}: no folder {existing}"
        if path.exists() and not os.access(path, os.W_OK):
            return f"cannot write {path}: permission denied"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"cannot write {path}: the folder {existing} is not writable"
    return None


def run_render(args) -> int:
    output = args.output or Path(args.scene.stem + ".png")
    try:
        image_format(output)
    except ValueError as exc:
        return _fail(str(exc), EXIT_USAGE)
    problem = output_problem(output)
    if problem:
        return _fail(problem, EXIT_USAGE)
    try:
        scene, camera, settings = load_scene(args.scene, tessellate=args.tessellate,
                                             frame=True if args.frame else None, size=args.size)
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
            with warnings.catch_warnings():   # warn_if_empty below says why, in more detail
                warnings.simplefilter("ignore", BlackImageWarning)
                image = render(scene, camera, settings["width"], settings["height"],
                               threads=args.threads, **kw)
    except ValueError as exc:   # a bad override (spp not a square, unknown accelerator, no Dask)
        return _fail(str(exc), EXIT_USAGE)
    seconds = time.perf_counter() - t0
    warn_if_empty(scene, camera, image, settings)
    try:
        write_image(output, image)
    except OSError as exc:
        return _fail(f"cannot write {output}: {exc.strerror or exc}", EXIT_FAILURE)

    clipped = float(np.mean(np.any(image > 1.0, axis=2))) * 100.0
    print(f"{settings['width']}x{settings['height']}, spp {settings['spp']}, "
          f"depth {settings['max_depth']}, {settings['accel']} {settings['precision']}: "
          f"{seconds:.2f} s, mean {float(image.mean()):.3f}, {clipped:.1f}% clipped -> {output}")
    return 0


def run_info(args) -> int:
    try:
        scene, camera, settings = load_scene(args.scene, tessellate=args.tessellate)
    except SceneFileError as exc:
        return _fail(str(exc), EXIT_USAGE)
    for line in describe(scene, camera, settings, args.accel or settings["accel"],
                         args.precision or settings["precision"]):
        print(line)
    return 0


def describe(scene, camera, settings, accel: str, precision: str) -> list[str]:
    """The lines `tracer info` prints."""
    def vec(v):
        return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"

    def mib(nbytes):
        return f"{nbytes} bytes" if nbytes < 2 ** 20 else f"{nbytes / 2 ** 20:.1f} MiB"

    kinds, triangles, nbytes = {}, 0, 0
    for g in scene.geometries:
        kinds[g.kind] = kinds.get(g.kind, 0) + 1
        if g.kind == "mesh":
            triangles += len(g.faces)
        nbytes += sum(a.nbytes for a in (g.vertices, g.faces, g.normals, g.params)
                      if a is not None)
    counts = ", ".join(f"{n} {kind}{'es' if kind == 'mesh' and n != 1 else 's' if n != 1 else ''}"
                       for kind, n in kinds.items()) or "none"
    lines = [f"geometries: {counts}" + (f" ({triangles} triangles)" if "mesh" in kinds else ""),
             f"lights: {len(scene.lights)}"]
    if scene.geometries:
        lo, hi = scene.bounds()
        with np.errstate(over="ignore"):
            lines.append(f"bounds: {vec(lo)} to {vec(hi)} (extent {vec(hi - lo)})")
    lines.append(f"geometry memory: {mib(nbytes)} (vertices, faces, normals, shape parameters)")
    if scene.geometries:
        stats = scene.build(accel, precision)
        lines.append(f"{accel} {precision}: {mib(int(stats['memory']))}, "
                     f"{int(stats['nodes'])} nodes, {int(stats['leaves'])} leaves, "
                     f"built in {stats['time']:.3f} s")
    lines.append(f"camera: origin {vec(camera.origin)}, target {vec(camera.target)}, "
                 f"up {vec(camera.up)}, fov {camera.fov:g}")
    lines.append(f"render: {settings['width']}x{settings['height']}, spp {settings['spp']}, "
                 f"max_depth {settings['max_depth']}, {settings['accel']} {settings['precision']}")
    return lines


def warn_if_empty(scene, camera, image, settings) -> None:
    """A warning on stderr for an all-black image: whether no camera ray hit anything (the
    camera looks away from the scene) or no light reached what they hit."""
    if np.any(image):
        return
    origins, directions = camera.rays(settings["width"], settings["height"], 1)
    hits = scene.intersect(origins.reshape(-1, 3), directions.reshape(-1, 3),
                           accel=settings["accel"], precision=settings["precision"])
    if np.all(hits.geom_id < 0):
        why = "no camera ray hits anything: the camera looks away from the scene's geometry"
    else:
        why = "no light reaches the visible surfaces (does the scene have [[lights]]?)"
    print(f"tracer: warning: the image is black: {why}", file=sys.stderr)


def run_check(args) -> int:
    """`tracer check`: reference.check (imported only now: it needs the [reference] extra,
    embreex, mitsuba and colour-science) judges the scene."""
    problem = output_problem(args.output, folder=True)
    if problem:
        return _fail(problem, EXIT_USAGE)
    try:
        scene, camera, settings = load_scene(args.scene, tessellate=args.tessellate)
    except SceneFileError as exc:
        return _fail(str(exc), EXIT_USAGE)
    valid = accelerators()
    accels = list(dict.fromkeys(args.accel or valid))
    unknown = [a for a in accels if a not in valid]
    if unknown:
        return _fail(f"unknown accelerator {', '.join(unknown)}; valid: {', '.join(valid)}",
                     EXIT_USAGE)
    try:
        params = check_accel_params(accels, args.accel_param)
        for accel in (a for a in accels if params[a]):   # a bad value: a usage error, now
            scene.build(accel, **params[accel])
    except ValueError as exc:
        return _fail(str(exc), EXIT_USAGE)
    try:
        check = reference_check()
        result = check.check_scene(
            scene, camera, *args.size, spp=args.spp,
            max_depth=settings["max_depth"] if args.depth is None else args.depth,
            accels=accels, precisions=args.precision or ["float64"], n_rays=args.rays,
            seed=args.seed, out_dir=args.output, name=args.scene.stem, accel_params=params,
            full=args.full)
    except ImportError as exc:        # reference.MissingReference is an ImportError too
        if hasattr(exc, "package"):   # it names the package and the install command
            return _fail(str(exc), EXIT_INCOMPLETE)
        return _fail(f"'tracer check' needs the reference package and its dependencies "
                     f"(missing module: {exc.name}); install them with: "
                     f"pip install '.[reference]'", EXIT_INCOMPLETE)
    print(check.format_report(result))
    if not result["ok"]:
        return EXIT_FAILURE
    return EXIT_OK if result["images"] else EXIT_INCOMPLETE


def reference_check():
    """The reference.check module: installed as tracer.reference (pip install), or the
    repository's top-level reference/ (a checkout on sys.path)."""
    for name in ("tracer.reference.check", "reference.check"):
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name not in ("tracer.reference", "reference", name):
                raise
    raise ModuleNotFoundError("no module named reference.check", name="reference.check")


def _fail(message: str, status: int) -> int:
    print(f"tracer: error: {message}", file=sys.stderr)
    return status


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        return _fail("interrupted", EXIT_INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
