"""What every experiment shares: the results header, Markdown + CSV tables, timing by median
of repeats, the check of hits against brute force before a configuration is timed, and
progress bars that Ctrl-C can stop cleanly."""
from __future__ import annotations

import csv
import datetime
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
SCENES = Path(__file__).resolve().parent / "scenes"
HEADLINE = "**Headline:** "     # the line of a results file that results/README.md quotes


def commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10)
        # results/ itself does not count: a run rewrites it file by file.
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)results"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def command() -> str:
    argv = sys.argv[:]
    prog = "-m experiments" if argv and argv[0].endswith("__main__.py") else shlex.quote(argv[0] if argv else "")
    return " ".join(["python", prog] + [shlex.quote(a) for a in argv[1:]])


def header(title: str, params: dict) -> str:
    """The block every results file starts with."""
    lines = [f"# {title}", "",
             f"- command: `{command()}`",
             f"- commit: {commit()}",
             f"- machine: {machine()}",
             f"- date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
             "- parameters: " + ", ".join(f"{k}={v}" for k, v in params.items()), ""]
    return "\n".join(lines)


def fmt(value) -> str:
    if isinstance(value, (float, np.floating)):
        if value == 0 or not np.isfinite(value):
            return str(float(value))
        a = abs(value)
        return f"{value:.3g}" if a < 1e-2 or a >= 1e5 else f"{value:.3f}".rstrip("0").rstrip(".")
    return str(value)


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |")
    return "\n".join(out) + "\n"


def write_results(name: str, title: str, params: dict, sections: list[tuple[str, list[dict], list[str]]],
                  text: str = "", out_dir: Path | None = None, csv_rows: list[dict] | None = None,
                  headline: str = "") -> Path:
    """results/NAME.md (header, headline, text, one table per section) and results/NAME.csv (the
    rows of all sections, or csv_rows), each headed by the command, commit, machine, date,
    parameters. The headline is the line results/README.md (experiments/index.py) quotes."""
    out_dir = Path(out_dir or RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = [header(title, params)]
    if headline:
        md.append(f"{HEADLINE}{headline}\n")
    if text:
        md.append(text.strip() + "\n")
    for heading, rows, columns in sections:
        if heading:
            md.append(f"## {heading}\n")
        md.append(markdown_table(rows, columns))
    path = out_dir / f"{name}.md"
    path.write_text("\n".join(md))
    rows = csv_rows if csv_rows is not None else [dict(section=h, **r) for h, rs, _ in sections for r in rs]
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        for line in header(title, params).splitlines():
            if line.strip():
                f.write("# " + line.lstrip("# ") + "\n")
        keys = list(dict.fromkeys(k for r in rows for k in r))
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt(v) if isinstance(v, float) else v for k, v in r.items()})
    return path


def median_time(fn, repeats: int = 3, warmup: int = 1) -> float:
    """Median wall time of fn() over `repeats` runs after `warmup` untimed runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def hit_disagreements(scene, origins, directions, accel, precision="float64", rtol=1e-9, ref=None,
                      **params) -> int:
    """Rays whose closest hit differs from brute force's: hit/miss, or another primitive at
    another distance (a tie at one point on a shared edge is not a disagreement). `ref`: brute
    force's hits on these rays, when the caller already has them."""
    if ref is None:
        ref = scene.intersect(origins, directions, accel="brute", precision=precision)
    got = scene.intersect(origins, directions, accel=accel, precision=precision, **params)
    hit_r, hit_g = ref.geom_id >= 0, got.geom_id >= 0
    differ = hit_r != hit_g
    both = hit_r & hit_g
    other = both & ((ref.geom_id != got.geom_id) | (ref.prim_id != got.prim_id))
    with np.errstate(invalid="ignore"):      # inf - inf on rays both sides miss
        gap = np.abs(got.t - ref.t) > rtol * np.maximum(np.abs(ref.t), 1e-300)
    return int(np.count_nonzero(differ | (other & gap)))


def progress(iterable, **kw):
    """tqdm when it is installed, the plain iterable otherwise, and in worker processes (a
    Dask worker's bars would interleave with the others'; the runner's bar counts the tasks)."""
    import multiprocessing
    try:
        from tqdm import tqdm
    except ImportError:
        return iterable
    if multiprocessing.parent_process() is not None:
        return iterable
    return tqdm(iterable, leave=False, **kw)


# ---- timing side by side ---------------------------------------------------------------------
TIMING_THREADS = 1      # timed renders and queries run on one thread: the machine is shared
TIMING_NOTE = ("Times are CPU seconds of the process (time.process_time) of single-threaded runs: "
               "on this shared machine wall time also counts the other jobs' use of the cores.")


class Timings(dict):
    """name -> median seconds of CPU time of this process; `.wall` the wall-clock medians,
    `.loops` the calls per round, `.samples` name -> the CPU seconds of one call in each round
    (in round order: sample i of every name comes from the same round), `.wall_samples` the
    same in wall time, `.sample_s` name -> its shortest counted sample (seconds of one round's
    calls, on the clock that was calibrated), `.shortest` the shortest of all."""
    wall: dict
    loops: dict
    samples: dict
    wall_samples: dict
    sample_s: dict
    shortest: float

    def spread(self, name, wall: bool = False) -> dict:
        """One name's time per call: the median and the spread (lowest and highest round)."""
        v = np.asarray((self.wall_samples if wall else self.samples)[name])
        return dict(median=float(np.median(v)), lo=float(v.min()), hi=float(v.max()), rounds=len(v))


def first_render(render):
    """render(stats) called once and timed in CPU seconds: (its result, the seconds, the stats).
    The same `render`, called with no arguments, is then the function interleaved_medians
    times, with these seconds as its `first` sample, so the first and the timed renders cannot
    differ."""
    stats = {}
    c0 = time.process_time()
    out = render(stats)
    return out, time.process_time() - c0, stats


def interleaved_medians(fns: dict, repeats: int = 3, warmup: int = 1, desc: str = "timing",
                        min_time: float | dict = 0.0, first: dict | None = None, clock: str = "cpu") -> Timings:
    """Median time of one call of each fn() in `fns` (name -> callable), measured side by side:
    after `warmup` untimed rounds, `repeats` rounds that each run every fn in turn, so a change
    of the machine's load hits all configurations alike. A fn faster than `min_time` seconds
    (one number for all, or name -> seconds, 0 for a name left out) runs several times per
    round (as many as fit in 1.1 min_time, judged from the warm-up or from `first`, name ->
    seconds of a call the caller already timed) and the round counts the mean; a sample that
    still falls short of its min_time sets more calls (1.25 min_time's worth) and is taken
    again at once, in the same round, so that every counted sample lasts its min_time
    (`.sample_s`, `.shortest`). The times are the process's CPU time (time.process_time: the work
    done, whatever else the shared machine runs; with one thread it is the wall time of an
    idle machine), and min_time is judged on it; with clock="wall", on the wall time (for
    libraries whose idle threads spin, as Embree's do). The wall-clock medians are in `.wall`."""
    if clock not in ("cpu", "wall"):
        raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
    names = list(fns)
    need = {n: float(min_time.get(n, 0.0) if isinstance(min_time, dict) else min_time) for n in names}
    now = time.process_time if clock == "cpu" else time.perf_counter
    first = dict(first or {})
    for _ in range(warmup):
        for n in names:
            c0 = now()
            fns[n]()
            first.setdefault(n, now() - c0)
    loops = {n: max(1, int(np.ceil(1.1 * need[n] / max(first.get(n, 1.1 * need[n]), 1e-6)))) if need[n] > 0 else 1
             for n in names}
    cpu = {n: [] for n in names}
    wall = {n: [] for n in names}
    bar = progress(range(repeats), desc=desc, unit="round")
    shortest = {n: float("inf") for n in names}
    for _ in range(repeats):
        for n in names:
            # A sample shorter than its min_time (the first call was slower than the warm
            # ones, or the load changed): more calls, and this sample is taken again at once, so
            # every counted sample lasts min_time (after 10 tries, a safety net against a load
            # that keeps changing, it counts: `.sample_s` tells).
            for attempt in range(10):
                w0, c0 = time.perf_counter(), time.process_time()
                for _ in range(loops[n]):
                    fns[n]()
                c, w = time.process_time() - c0, time.perf_counter() - w0
                judged = c if clock == "cpu" else w
                if judged >= need[n] or attempt == 9:
                    break
                loops[n] = int(np.ceil(loops[n] * 1.25 * need[n] / max(judged, 1e-9)))
            cpu[n].append(c / loops[n])
            wall[n].append(w / loops[n])
            shortest[n] = min(shortest[n], judged)
        if hasattr(bar, "update"):
            bar.update(1)
    if hasattr(bar, "close"):
        bar.close()
    out = Timings({n: float(np.median(v)) for n, v in cpu.items()})
    out.wall = {n: float(np.median(v)) for n, v in wall.items()}
    out.loops = loops
    out.samples = cpu
    out.wall_samples = wall
    out.sample_s = shortest if repeats > 0 else {n: 0.0 for n in names}
    out.shortest = min(out.sample_s.values(), default=0.0)
    return out


def rate_spread(n: float, times: Timings, name, wall: bool = False) -> dict:
    """n / time (a rate: rays per second and the like) from an interleaved measurement: the
    median and the spread, the slowest round's rate (lo) and the fastest's (hi), with the
    sample length (seconds of one round's calls) of this name."""
    sp = times.spread(name, wall=wall)
    return dict(median=n / sp["median"], lo=n / sp["hi"], hi=n / sp["lo"], sample_s=times.sample_s[name])


# ---- rays ------------------------------------------------------------------------------------
def whitted_rays(scene, camera, width: int, height: int, accel: str = "bvh", precision: str = "float64"):
    """The first two generations of a Whitted render's rays, for hit checks and query timing:
    the camera's pixel-centre rays, then from every hit a shadow ray toward each light (the
    direction is the light's offset, so t <= 1 is the segment) and the mirror reflection,
    both starting at the renderer's offset origin (scene.spawn). Returns (O, D, kinds)."""
    O0, D0 = (a.reshape(-1, 3) for a in camera.rays(width, height, 1))
    h = scene.intersect(O0, D0, accel=accel, precision=precision)
    hit = np.flatnonzero(h.geom_id >= 0)
    parts = [(O0, D0, "primary")]
    if len(hit):
        Oh, Dh = O0[hit], D0[hit]
        P = Oh + h.t[hit, None] * Dh
        n = h.ng[hit] / np.linalg.norm(h.ng[hit], axis=1, keepdims=True)
        R = Dh - 2 * np.einsum("ij,ij->i", Dh, n)[:, None] * n
        for pos, _ in scene.lights:
            L = np.asarray(pos)[None, :] - P
            S = scene.spawn(Oh, Dh, L, accel=accel, precision=precision)
            parts.append((S, L, "shadow"))
        S = scene.spawn(Oh, Dh, R, accel=accel, precision=precision)
        parts.append((S, R, "reflected"))
    O = np.concatenate([p[0] for p in parts])
    D = np.concatenate([p[1] for p in parts])
    kinds = np.concatenate([np.full(len(p[0]), p[2]) for p in parts])
    ok = np.all(np.isfinite(O), axis=1)
    return O[ok], D[ok], kinds[ok]


def subset(n_total: int, n: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of a fixed random subset of n of n_total items (all when n >= n_total)."""
    if n >= n_total:
        return np.arange(n_total)
    return np.sort(np.random.default_rng(seed).choice(n_total, size=n, replace=False))


class BruteCheck:
    """The check every timed configuration passes first: its closest hits on a fixed ray set
    against brute force's (computed once per precision). `count(...)` returns the number of
    disagreeing rays (hit_disagreements); `label(...)` "k/n" for a table."""

    def __init__(self, scene, origins, directions):
        self.scene, self.O, self.D = scene, origins, directions
        self._ref = {}

    def count(self, accel: str, precision: str = "float64", **params) -> int:
        if precision not in self._ref:
            self._ref[precision] = self.scene.intersect(self.O, self.D, accel="brute", precision=precision)
        if accel == "brute":
            return 0
        return hit_disagreements(self.scene, self.O, self.D, accel, precision,
                                 ref=self._ref[precision], **params)

    def label(self, accel: str, precision: str = "float64", **params) -> str:
        return f"{self.count(accel, precision, **params)}/{len(self.O)}"


def ray_columns(stats: dict) -> dict:
    """Ray counts by type and the traversal counters per ray of a tr.render stats dict."""
    rays = sum(int(stats.get(k, 0)) for k in ("primary", "shadow", "reflected", "refracted"))
    out = {k: int(stats.get(k, 0)) for k in ("primary", "shadow", "reflected", "refracted")}
    out["rays"] = rays
    for k in ("prims_tested", "cells_visited", "nodes_visited"):
        out[f"{k}_per_ray"] = stats.get(k, 0) / max(rays, 1)
    return out


def wrong_pixels(image, reference, atol: float = 1e-6) -> int:
    """Pixels where some channel differs from the reference by more than atol."""
    return int(np.count_nonzero(np.any(np.abs(np.asarray(image, np.float64) -
                                              np.asarray(reference, np.float64)) > atol, axis=-1)))


# ---- scenes ----------------------------------------------------------------------------------
def primitive_count(scene) -> int:
    """Triangles of the meshes plus one per analytic shape."""
    return sum(len(g.faces) if g.kind == "mesh" else 1 for g in scene.geometries)


def paper_scene(tessellate: int | None = None):
    """(scene, camera, label): the paper's kind of scene (tracer.shapes.paper_scene:
    superellipsoids of varied exponents, a conoid and a cylindroid on a floor), analytic or
    with each shape a mesh of about `tessellate` triangles."""
    from tracer.shapes import paper_scene as make
    scene, camera = make(tessellate=tessellate)
    return scene, camera, "tracer.shapes.paper_scene" + (f"(tessellate={tessellate})" if tessellate else "()")


def paper_polygon_scene(name: str, tessellate: int | None):
    """(scene, camera) of "paper scene" or "six spheres", as polygons (about `tessellate`
    triangles per shape) or analytic (None): the two scenes the reproduction sweeps run on."""
    if name == "paper scene":
        scene, camera, _ = paper_scene(tessellate)
    else:
        scene, camera, _ = six_spheres(tessellate)
    return scene, camera


def six_spheres(tessellate: int | None = None, smooth: bool = False):
    """(scene, camera, settings) of experiments/scenes/six_spheres.toml: the six analytic
    spheres on their floor, or each sphere a mesh of about `tessellate` triangles
    (add_sphere(tessellate=...); smooth=True: with the sphere's own vertex normals)."""
    import tracer as tr
    from tracer.sceneio import load_scene

    scene, camera, settings = load_scene(SCENES / "six_spheres.toml")
    if tessellate is None:
        return scene, camera, settings
    out = tr.Scene()
    for g in scene.geometries:
        if g.kind == "sphere":
            out.add_sphere(g.center, g.radius, material=g.material, tessellate=int(tessellate), smooth=smooth)
        else:
            out.add_mesh(g.vertices, g.faces, material=g.material, smooth=g.smooth)
    for p, i in scene.lights:
        out.add_point_light(p, i)
    return out, camera, settings


def describe_scene(scene) -> str:
    kinds = {}
    for g in scene.geometries:
        kinds[g.kind] = kinds.get(g.kind, 0) + 1
    return ", ".join(f"{n} {k}{'es' if k == 'mesh' and n > 1 else 's' if n > 1 else ''}"
                     for k, n in kinds.items()) + f"; {primitive_count(scene)} primitives"


# ---- plots -----------------------------------------------------------------------------------
def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path, dpi: int = 110) -> None:
    """Lay out, write and close a matplotlib figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


def pareto_mask(x, y) -> np.ndarray:
    """True for the points no other point beats on both x and y (both minimised)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.ones(len(x), bool)
    for i in range(len(x)):
        dominated = (x <= x[i]) & (y <= y[i]) & ((x < x[i]) | (y < y[i]))
        keep[i] = not dominated.any()
    return keep


def plot_pareto_series(ax, series, front_label="Pareto front"):
    """Several series [(x, y, labels, color, legend label)] on one axes, with the Pareto front
    (both minimised) of all their points together: a step line, its points ringed. Returns the
    front's mask over the concatenated points."""
    xs = np.concatenate([np.asarray(s[0], float) for s in series])
    ys = np.concatenate([np.asarray(s[1], float) for s in series])
    mask = pareto_mask(xs, ys)
    for x, y, labels, color, label in series:
        ax.scatter(x, y, color=color, s=22, label=label, zorder=3)
        if labels is not None:
            for xi, yi, t in zip(x, y, labels):
                ax.annotate(str(t), (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=7)
    order = np.argsort(xs[mask])
    fx, fy = xs[mask][order], ys[mask][order]
    ax.step(fx, fy, where="post", color="k", lw=1.0, alpha=0.6, zorder=2)
    ax.scatter(fx, fy, facecolors="none", edgecolors="k", s=90, lw=1.0, zorder=4, label=front_label)
    return mask


# ---- configuration and reading back -----------------------------------------------------------
def config(quick: bool, quick_cfg: dict, full_cfg: dict, overrides: dict) -> dict:
    """The experiment's parameters: the quick or full set, updated with overrides (tests pass
    tiny sizes); an unknown override is an error naming the valid keys."""
    cfg = dict(quick_cfg if quick else full_cfg)
    bad = sorted(set(overrides) - set(cfg))
    if bad:
        raise ValueError(f"unknown parameter(s) {', '.join(bad)}; valid: {', '.join(cfg)}")
    cfg.update(overrides)
    return cfg


def read_results_csv(name: str, out_dir: Path | None = None) -> list[dict] | None:
    """The rows of results/NAME.csv (header lines skipped), or None when it does not exist."""
    path = Path(out_dir or RESULTS) / f"{name}.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        lines = [line for line in f if not line.startswith("#")]
    return list(csv.DictReader(lines))


def quadrant_plane(camera) -> str:
    """The quadrant scheme's projection plane for a camera: the coordinate plane most nearly
    facing it (the paper splits the area the objects occupy on the projection plane)."""
    f, _, _ = camera.frame()
    return {0: "yz", 1: "zx", 2: "xy"}[int(np.argmax(np.abs(f)))]


def screen_params(camera) -> dict:
    """The quadrant scheme's parameters for plane="screen": the camera's eye, viewing direction
    and up direction (tracer/csrc/accel_quadrant.c splits the screen seen from the eye)."""
    f, _, u = camera.frame()
    out = dict(plane="screen")
    for name, vec in (("eye", camera.origin), ("forward", f), ("up", u)):
        out.update({f"{name}_{c}": float(x) for c, x in zip("xyz", vec)})
    return out


def config_label(accel: str, params: dict) -> str:
    """'octree (paper, graph)' style names for tables and plots."""
    shown = [str(v) for k, v in params.items() if k not in ("plane",)]
    return accel + (f" ({', '.join(shown)})" if shown else "")


def project(camera, width: int, height: int, point) -> tuple[float, float]:
    """(column, row) in pixels where a world point appears (tr.Camera's pinhole model)."""
    import math
    f, r, u = camera.frame()
    d = np.asarray(point, float) - np.asarray(camera.origin)
    z = d @ f
    th = math.tan(math.radians(camera.fov) / 2.0)
    x, y = (d @ r) / (z * th * width / height), (d @ u) / (z * th)
    return (x + 1) * width / 2, (1 - y) * height / 2


def reference_renderer():
    """reference.mitsuba and reference.compare, or (None, reason) when the reference extra or a
    working Mitsuba is missing (the experiments then skip their image-quality parts)."""
    try:
        from reference import compare, mitsuba
        mitsuba.variant()
        compare.delta_e_2000(np.zeros((1, 1, 3)), np.zeros((1, 1, 3)))
    except Exception as exc:  # noqa: BLE001 - any failure means: no reference images
        return None, f"{type(exc).__name__}: {exc}"
    return (mitsuba, compare), ""


def image_error(image, reference) -> dict:
    """de2000_mean and de2000_p99 (reference.compare, colour-science; NaN without it) and the
    RMS error of linear radiance of an image against a reference."""
    out = dict(rmse=float(np.sqrt(np.mean((np.asarray(image, np.float64) - np.asarray(reference, np.float64)) ** 2))))
    try:
        from reference import compare
        m = compare.images(image, reference)
        out.update(de2000_mean=m["de2000_mean"], de2000_p99=m["de2000_p99"], pixels_over_1=m["n_over"])
    except ImportError:
        out.update(de2000_mean=float("nan"), de2000_p99=float("nan"), pixels_over_1=-1)
    return out


def analytic_scene():
    """(scene, camera, label, tessellate) for the image trade-offs: the analytic paper scene,
    and tessellate(n) -> the same scene with each shape a mesh of about n triangles."""
    scene, camera, label = paper_scene(None)
    return scene, camera, label, lambda n: paper_scene(n)[0]


def log_axes(ax, x: bool = True, y: bool = True):
    """Log scales, without the crowded minor tick labels when an axis spans more than a
    decade, and with a few plainly written ticks when it spans less (where matplotlib would
    label every minor tick in scientific notation, and the labels run into each other).
    Call after plotting."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter
    for on, axis, scale, lim in ((x, ax.xaxis, ax.set_xscale, ax.get_xlim),
                                 (y, ax.yaxis, ax.set_yscale, ax.get_ylim)):
        if on:
            scale("log")
            lo, hi = lim()
            if lo > 0 and hi / lo > 10:
                axis.set_minor_formatter(NullFormatter())
            elif lo > 0:
                axis.set_major_locator(MaxNLocator(nbins=4))
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.4g}"))
                axis.set_minor_formatter(NullFormatter())


# ---- every registered accelerator, and the few special cases -----------------------------------
# The experiments loop over tr.accelerators(): an accelerator added to the registry (in C, or
# from Python with tr.register_accelerator) gets its rows at its defaults with no change here.
# This table holds only what differs:
#   sweep: parameters an experiment runs at every listed value (all combinations), not just
#          the default;
#   camera_plane: the accelerator takes the projection plane facing the camera (quadrant_plane);
#   linear: its cost per ray grows with the number of primitives, so the timings at large N run
#           it on a subset of the rays.
SPECIAL = {
    "brute": dict(linear=True),
    "quadrant": dict(camera_plane=True, linear=True, sweep={"stop_rule": ["exact", "paper"]}),
    "octree": dict(sweep={"stop_rule": ["exact", "paper"], "traversal": ["graph", "parametric"]}),
}


def special(accel: str, key: str, default=None):
    """The SPECIAL entry `key` of an accelerator (default when it has none)."""
    return SPECIAL.get(accel, {}).get(key, default)


def configurations(fixed: dict | None = None, sweep: bool = True) -> list[tuple[str, dict]]:
    """(accel, params) for every registered accelerator, brute force first: the defaults, or
    with sweep, every combination of its SPECIAL sweep values (the first one named varying
    fastest), the parameters in the registry's order. `fixed`: parameter -> value for
    every accelerator that has that parameter (it is then not swept)."""
    import itertools

    import tracer as tr
    names = ["brute"] + [a for a in tr.accelerators() if a != "brute"]
    out = []
    for accel in names:
        own = list(tr.accelerator_params(accel))
        fix = {k: v for k, v in (fixed or {}).items() if k in own}
        axes = {k: v for k, v in (special(accel, "sweep", {}) if sweep else {}).items() if k not in fix}
        for combo in itertools.product(*reversed(list(axes.values()))):
            params = dict(fix, **dict(zip(reversed(list(axes)), combo)))
            out.append((accel, {k: params[k] for k in own if k in params}))
    return out


def with_plane(accel: str, params: dict, camera) -> dict:
    """The parameters as passed: an accelerator with camera_plane gets the camera's plane."""
    return dict(params, plane=quadrant_plane(camera)) if special(accel, "camera_plane") else dict(params)


# ---- where the configurations run (tracer.distributed) -----------------------------------------
def _apply(fn, args):
    return fn(*args)


def run_tasks(ex, tasks: list, desc: str = "tasks") -> list:
    """The results of fn(*args) for every (fn, args) in tasks, in the order given, computed by
    the executor `ex` (tracer.distributed: in this process when None, else on Dask workers).
    fn must be a module-level function (it is pickled by name). A task that failed raises its
    exception here, naming the task."""
    from tracer.distributed import Failed, InProcess
    ex = ex or InProcess()
    out = [None] * len(tasks)
    for i, res in progress(ex.run(_apply, list(tasks)), total=len(tasks), desc=desc, unit="task"):
        if isinstance(res, Failed):
            fn, args = tasks[i]
            raise RuntimeError(f"{desc}: task {fn.__name__} failed: {res}") from res.exc
        out[i] = res
    return out


def run_task_rows(ex, tasks: list, desc: str = "tasks") -> list:
    """run_tasks for tasks that each return a list of rows: all the rows, in task order."""
    return [row for rows in run_tasks(ex, tasks, desc) for row in rows]


def host() -> str:
    """The machine a task ran on (timing rows name it)."""
    import socket
    return socket.gethostname()


# ---- timing hygiene ------------------------------------------------------------------------------
MIN_SAMPLE_S = 0.2      # no headline time from a sample shorter than this


def round_ratios(times: Timings, num: str, den: str, wall: bool = False) -> dict:
    """The ratio times[num] / times[den] of an interleaved measurement, round by round (both
    from the same round): its median, and its spread as the lowest and highest round (in wall
    time with wall=True)."""
    samples = times.wall_samples if wall else times.samples
    r = np.asarray(samples[num]) / np.maximum(np.asarray(samples[den]), 1e-12)
    return dict(median=float(np.median(r)), lo=float(r.min()), hi=float(r.max()), rounds=len(r))


def short_sample_caveat(samples_s) -> str:
    """" (samples of X s < 0.2 s: indicative)" for a headline whose shortest timed sample is
    under MIN_SAMPLE_S, else ""."""
    short = min(samples_s)
    return "" if short >= MIN_SAMPLE_S else f" (samples of {short:.2g} s < {MIN_SAMPLE_S} s: indicative)"


def spread_verdict(lo: float, hi: float, threshold: float, above: str, below: str,
                   shortest_s: float | None = None) -> str:
    """`above` when a measured ratio's whole spread [lo, hi] lies above threshold, `below` when
    it lies below, "not distinguishable" when the spread straddles it; and "not measured long
    enough" when the shortest timed sample (shortest_s) is under MIN_SAMPLE_S."""
    if shortest_s is not None and shortest_s < MIN_SAMPLE_S:
        return f"not measured long enough (samples of {shortest_s:.2g} s < {MIN_SAMPLE_S} s)"
    if lo > threshold:
        return above
    if hi < threshold:
        return below
    return "not distinguishable"
