"""tr.render: the Whitted renderer of the C core (DESIGN.md section 4)."""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

from . import _core
from .camera import Camera, image_size
from .materials import pack
from .scene import Scene, _precision, _threads
from .validate import real_number

RAY_TYPES = ("primary", "shadow", "reflected", "refracted")
class BlackImageWarning(UserWarning):
    """tr.render made an all-black image: no camera ray reached a lit surface."""


MIN_WEIGHT = 1e-4   # default adaptive depth control; see render()
MAX_DEPTH = _core.MAX_DEPTH   # most specular bounces (each is a C stack frame; tr_render.c)


def check_max_depth(max_depth) -> int:
    """max_depth as an int in [0, MAX_DEPTH]; ValueError naming it otherwise."""
    ok = isinstance(max_depth, (int, np.integer)) and not isinstance(max_depth, bool)
    if not ok or not 0 <= max_depth <= MAX_DEPTH:
        raise ValueError(f"max_depth must be an integer in [0, {MAX_DEPTH}], got {max_depth!r}")
    return int(max_depth)


def _scene_tables(scene: Scene):
    """The C core's material table (one row per geometry: code, r, g, b, ior) and light table
    (px, py, pz, Ir, Ig, Ib). The material table is kept on the scene while its geometries
    hold the same materials (frozen values; a geometry given another material makes a new
    table): packing it in Python took 0.9 ms a render at 1000 geometries, more than the
    whole of a small render."""
    materials = [g.material for g in scene._geoms]
    kept = scene.__dict__.get("_material_table")
    if kept is None or kept[0] != materials:       # item by item: `is`, then the frozen values
        mats = np.array([[code, *rgb, ior] for code, rgb, ior in map(pack, materials)],
                        dtype=np.float64).reshape(-1, 5)
        kept = (materials, np.ascontiguousarray(mats))
        scene.__dict__["_material_table"] = kept
    lights = np.array([[*p, *i] for p, i in scene.lights], dtype=np.float64).reshape(-1, 6)
    return kept[1], np.ascontiguousarray(lights)


def render(scene: Scene, camera: Camera, width: int, height: int, spp: int = 1, max_depth: int = 5,
           accel: str = "bvh", precision: str = "float64", threads=None, progress=None,
           stats: dict | None = None, min_weight: float = MIN_WEIGHT, accel_params: dict | None = None,
           rows: tuple[int, int] | None = None, **more_accel_params) -> np.ndarray:
    """Render a (height, width, 3) float32 linear-RGB radiance image.

    Accelerator parameters go as keywords (accel="grid", resolution=32) or, for one whose name
    is also render's (the octree's max_depth), in accel_params={"max_depth": 12}.

    max_depth: specular bounces, 0 to MAX_DEPTH (1000).
    threads: None (all cores) or a positive integer, capped at os.cpu_count().
    Ctrl-C stops the render within a fraction of a second (KeyboardInterrupt).
    progress: None (a bar only when the render takes more than ~2 s), True or False.
    stats: pass a dict to receive ray counts by type (primary, shadow, reflected, refracted,
    pruned) and traversal counters (nodes_visited, cells_visited, prims_tested).
    min_weight: adaptive depth control (Hall & Greenberg 1983): a specular branch whose path
    throughput falls below it is not traced (it could add at most min_weight times its
    radiance). 0 traces the whole ray tree up to max_depth, as Mitsuba's Whitted integrator.
    rows: (y0, y1) renders only rows y0 .. y1 - 1 of the image and returns that (y1 - y0, width,
    3) band; every pixel depends on its own position only, so bands (tracer.distributed renders
    them on workers) stacked in order are bit-identical to the whole image."""
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a tr.Camera, got {camera!r}")
    width, height = image_size(width, height, spp)     # before the image is allocated
    y_first, y_end = (0, height) if rows is None else rows
    if not (int(y_first) == y_first and int(y_end) == y_end and 0 <= y_first < y_end <= height):
        raise ValueError(f"rows must be (y0, y1) with 0 <= y0 < y1 <= height ({height}), got {rows!r}")
    y_first, y_end = int(y_first), int(y_end)
    max_depth = check_max_depth(max_depth)
    min_weight = real_number("min_weight", min_weight)
    if not (min_weight >= 0 and np.isfinite(min_weight)):
        raise ValueError(f"min_weight must be a finite number >= 0, got {min_weight!r}")
    bits = _precision(precision)
    nthreads = _threads(threads)
    both = sorted(set(accel_params or {}) & set(more_accel_params))
    if both:
        raise ValueError(f"accelerator parameter {both[0]!r} given twice (keyword and accel_params)")
    with scene._lock:       # one state of the scene, though another thread may add to it
        core, cap = scene._prepared(accel, bits, {**(accel_params or {}), **more_accel_params}, nthreads)
        mats, lights = _scene_tables(scene)
    f, r, u = camera.frame()
    th = math.tan(math.radians(camera.fov) / 2.0)     # as Camera.rays computes it
    cam = np.ascontiguousarray(np.concatenate([camera.origin, f, r, u, [th]]), np.float64)
    image = np.zeros((y_end - y_first, width, 3), dtype=np.float32)    # the rows asked for only
    totals = {}

    def run(y0, y1):
        s = _core.render(core, cap, cam, mats, lights, width, height, int(spp), max_depth,
                         min_weight, y0, y1, nthreads, image[y0 - y_first:y1 - y_first])
        for k, v in s.items():
            totals[k] = totals.get(k, 0) + v

    # Render in bands of rows so that a progress bar can follow long renders.
    t0 = time.perf_counter()
    band = max(1, min(height, 16))
    bar = None
    y = y_first
    try:
        while y < y_end:
            y1 = min(y_end, y + band)
            run(y, y1)
            y = y1
            elapsed = time.perf_counter() - t0
            if bar is None and y < y_end and progress is not False and (progress or elapsed > 0.5):
                est = elapsed / (y - y_first) * (y_end - y_first)
                if progress or est > 2.0:
                    bar = _bar(y_end - y_first, y - y_first)
            if bar is not None:
                bar.update(y1 - y_first - bar.n)
    finally:                # Ctrl-C too: the bar's line is cleared
        if bar is not None:
            bar.close()
    if stats is not None:
        stats.update(totals)
        stats["time"] = time.perf_counter() - t0
    if rows is None and not image.any():
        warnings.warn("the image is black: no camera ray reached a lit surface (does the camera "
                      "look at the scene, e.g. tr.Camera.framing(scene), and does it have lights?)",
                      BlackImageWarning, stacklevel=2)
    return image


def _bar(total, done):
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional for the tracer itself
        return None
    return tqdm(total=total, initial=done, unit="row", desc="render", leave=False)
