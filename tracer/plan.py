"""tracer plan: the cheapest configuration of a scene that meets an accuracy target, verified.

    plan = tr.plan(scene, camera, 320, 240, max_error=1.0, metric="de2000_mean")
    print(plan.table()); plan.met, plan.measured_error, plan.speedup

    tracer plan SCENE.toml --max-error 1.0 [--metric de2000_mean|de2000_p99|hit_rate]
                           [--budget-s 60] -o planned.toml

The search (docs/plan.md):
1. The reference: every shape analytic, float64, the scene's max_depth with min_weight = 0 (the
   whole ray tree; depth 0 when no surface is a mirror or glass), at the full size and at a
   proxy size (about 1/16 of the pixels, within 40x30..80x60).
2. Knobs, each probed alone against the reference on the proxy, using their monotone ladders
   (error rises as depth, min_weight, spp and precision are cut and falls with N): max_depth,
   min_weight, precision and spp (when the scene leaves it free) bisected for the last rung
   within the target; per analytic shape a tessellation of N triangles (N on a geometric
   ladder, flat or smooth normals), walked from coarse up, skipped when the coarsest mesh saves
   no time. A shape's cost is probed apart: its primary rays against it alone, analytic and as
   each mesh, scaled by the rays per pixel the render's counters give.
3. A greedy walk: take the knob move with the best time saved per error added while the sum of
   the errors stays within margin x max_error, rendering each new state on the proxy (a move
   the proxy shows over the margin is undone). The states rendered are the time/error front.
4. The accelerator (then the fastest one's main parameters) is timed on the chosen state: it
   changes no pixel. Times are CPU seconds of the process (CLOCK).
5. Verification at the full size against the reference; on a miss the walk steps back.
Errors: CIEDE2000 of the clipped display colours (mean or 99th percentile), or hit_rate: the
percentage of pixel centres whose first hit is another geometry than the reference's.
"""
from __future__ import annotations

import json
import math
import os
import re
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .materials import Glass, Mirror
from .render import render
from .scene import Scene, accelerator_params, accelerators

METRICS = ("de2000_mean", "de2000_p99", "hit_rate")
LADDER = (100, 400, 1600, 6400, 25600)          # triangles per tessellated shape (x4 steps)
MIN_WEIGHTS = (1e-4, 1e-3, 1e-2, 0.05)
SPP_LEVELS = (9, 4, 1)                           # when the scene leaves spp free (reference 16)
FREE_SPP_REFERENCE = 16
PROBE_RAYS = (2_000, 100_000)  # rays per shape-cost probe: enough for PROBE_S, within these
PROBE_S = 0.01            # seconds the analytic shape's timing should last
PROBE_ROUNDS = 3          # rounds of a probe; the fastest (load only adds time; the analytic
                          # shape is timed once per shape)
PROXY_FRACTION = 1 / 16   # the proxy's share of the full size's pixels ...
PROXY_PIXELS = (1200, 4800)   # ... kept within these bounds (about 40x30 to 80x60)
PROXY_REPEATS = 2         # a proxy's time: the best of this many renders
FULL_REPEAT_S = 1.0       # a full-size render shorter than this is timed twice (best of 2)
MESH_MARGIN = 0.1         # a mesh replaces an analytic shape only when >10 % cheaper to trace
# Analytic shapes whose test (a closed form: one quadratic) costs no more than a triangle's: a
# mesh of one saves time only if its traversal does fewer tests or node visits per ray.
CLOSED_FORM = ("sphere",)
# The accelerators' main parameters tried on the chosen state (others: their defaults).
ACCEL_GRID = {"bvh": [{"leaf_size": n} for n in (2, 4, 8)],
              "grid": [{"resolution": r} for r in (0, 32, 64)],
              "octree": [{"max_objects": n} for n in (4, 8, 16)],
              "quadrant": [{}], "brute": [{}]}
SLOW_ACCEL_PRIMS = 64                            # brute and quadrant only below this count
# Renders, builds and probes are timed in CPU seconds of the process: the work, which on a
# shared machine the other jobs' load does not inflate (wall time does). The budget is wall time.
CLOCK = time.process_time
COMPETITIVE = 1.25        # an accelerator within this factor of the best is timed again


# ---- CIEDE2000 (numpy; tests/test_plan.py checks it against colour-science) ------------------
def _xy_to_xyz(x, y):
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


_D65 = _xy_to_xyz(0.3127, 0.3290)
# IEC 61966-2-1's matrix, to four decimals as the standard (and colour-science) gives it.
SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722],
                        [0.0193, 0.1192, 0.9505]])


def linear_srgb_to_lab(image) -> np.ndarray:
    """CIE Lab (D65) of linear sRGB clipped to [0, 1], as reference.compare computes it."""
    xyz = np.clip(np.asarray(image, np.float64)[..., :3], 0.0, 1.0) @ SRGB_TO_XYZ.T
    t = xyz / _D65
    eps, kappa = 216.0 / 24389.0, 24389.0 / 27.0
    f = np.where(t > eps, np.cbrt(t), (kappa * t + 16.0) / 116.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]),
                     200.0 * (f[..., 1] - f[..., 2])], axis=-1)


def ciede2000(lab1, lab2) -> np.ndarray:
    """CIEDE2000 colour difference of Lab arrays (..., 3) (Sharma, Wu & Dalal 2005)."""
    L1, a1, b1 = np.moveaxis(np.asarray(lab1, np.float64), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab2, np.float64), -1, 0)
    c7 = ((np.hypot(a1, b1) + np.hypot(a2, b2)) / 2.0) ** 7
    g = 0.5 * (1.0 - np.sqrt(c7 / (c7 + 25.0 ** 7)))
    a1p, a2p = (1.0 + g) * a1, (1.0 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360.0
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360.0
    chroma0 = c1p * c2p == 0
    dh = h2p - h1p
    dh = np.where(dh > 180.0, dh - 360.0, np.where(dh < -180.0, dh + 360.0, dh))
    dh = np.where(chroma0, 0.0, dh)
    dL, dC = L2 - L1, c2p - c1p
    dH = 2.0 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2.0))
    Lm, Cm, hs = (L1 + L2) / 2.0, (c1p + c2p) / 2.0, h1p + h2p
    hm = np.where(np.abs(h1p - h2p) <= 180.0, hs / 2.0,
                  np.where(hs < 360.0, (hs + 360.0) / 2.0, (hs - 360.0) / 2.0))
    hm = np.where(chroma0, hs, hm)
    T = (1.0 - 0.17 * np.cos(np.radians(hm - 30.0)) + 0.24 * np.cos(np.radians(2.0 * hm))
         + 0.32 * np.cos(np.radians(3.0 * hm + 6.0)) - 0.20 * np.cos(np.radians(4.0 * hm - 63.0)))
    d_theta = 30.0 * np.exp(-(((hm - 275.0) / 25.0) ** 2))
    rc = 2.0 * np.sqrt(Cm ** 7 / (Cm ** 7 + 25.0 ** 7))
    sl = 1.0 + 0.015 * (Lm - 50.0) ** 2 / np.sqrt(20.0 + (Lm - 50.0) ** 2)
    sc, sh = 1.0 + 0.045 * Cm, 1.0 + 0.015 * Cm * T
    rt = -np.sin(np.radians(2.0 * d_theta)) * rc
    return np.sqrt((dL / sl) ** 2 + (dC / sc) ** 2 + (dH / sh) ** 2 + rt * (dC / sc) * (dH / sh))


def delta_e_2000(image, reference) -> np.ndarray:
    """(H, W) CIEDE2000 between two linear sRGB images."""
    return ciede2000(linear_srgb_to_lab(image), linear_srgb_to_lab(reference))


# ---- configurations ----------------------------------------------------------------------
def is_specular(scene: Scene) -> bool:
    return any(isinstance(g.material, (Mirror, Glass)) for g in scene.geometries)


def variant(scene: Scene, shapes: dict) -> Scene:
    """The scene with the geometries in `shapes` (geom id -> (N, smooth)) tessellated; geometry
    ids and materials are kept."""
    out = Scene()
    for position, intensity in scene.lights:
        out.add_point_light(position, intensity)
    for gid, g in enumerate(scene.geometries):
        if gid not in shapes:
            out._add(g)
        elif g.kind == "sphere":
            out.add_sphere(g.center, g.radius, material=g.material, tessellate=shapes[gid][0],
                           smooth=shapes[gid][1])
        else:
            closure = "closed" if g.kind == "superellipsoid" else "patch"
            out._add_shape(g.kind, g.shape, g.material, shapes[gid][0], shapes[gid][1], closure)
    return out


def tessellable(scene: Scene) -> list[int]:
    """Geometry ids of analytic shapes (which keep what they need to be tessellated)."""
    return [i for i, g in enumerate(scene.geometries)
            if g.kind == "sphere" or (g.kind != "mesh" and g.shape is not None)]


def describe(cfg: dict, reference: dict | None = None) -> str:
    """A short label: the settings that differ from the reference (all when it is None)."""
    parts = []
    for gid, (n, smooth) in sorted(cfg["shapes"].items()):
        parts.append(f"g{gid}:N{n}{'s' if smooth else 'f'}")
    for key in ("precision", "max_depth", "min_weight", "spp", "accel"):
        if reference is None or cfg[key] != reference[key]:
            value = cfg[key]
            parts.append(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}")
    params = cfg["accel_params"]
    if params and (reference is None or params != reference["accel_params"]):
        parts.append(",".join(f"{k}={v}" for k, v in params.items()))
    return " ".join(parts) or "reference"


def config_key(cfg: dict) -> tuple:
    """A hashable form of a configuration."""
    return (tuple(sorted(cfg["shapes"].items())), cfg["precision"], cfg["max_depth"],
            cfg["min_weight"], cfg["spp"], cfg["accel"], tuple(sorted(cfg["accel_params"].items())))


# ---- the plan ----------------------------------------------------------------------------
@dataclass
class Plan:
    metric: str
    max_error: float
    width: int
    height: int
    proxy_size: tuple
    reference: dict                   # the reference configuration
    config: dict                      # the chosen configuration
    choices: list                     # [(knob, reference setting, chosen setting)]
    predicted_error: float
    predicted_time: float             # seconds at the full size, from the proxy
    measured_error: float | None      # verified at the full size (None: not verified)
    measured_time: float | None
    reference_time: float
    met: bool
    message: str
    front: list = field(default_factory=list)     # proxy states: label, error, time, on_front
    revert: list = field(default_factory=list)    # each choice reverted: knob, error, time
    renders: dict = field(default_factory=dict)   # full, proxy, probes; seconds, cpu_seconds
    verified: list = field(default_factory=list)  # every full-size check: label, error, time
    image: np.ndarray | None = None               # the verified render
    reference_image: np.ndarray | None = None

    @property
    def search_cost(self) -> float:
        """The search's CPU time in reference renders."""
        return self.renders.get("cpu_seconds", 0.0) / self.reference_time

    @property
    def speedup(self) -> float | None:
        t = self.measured_time or self.predicted_time
        return self.reference_time / t if t else None

    def table(self) -> str:
        u = "%" if self.metric == "hit_rate" else ""
        lines = [f"plan ({self.metric} <= {self.max_error:g}{u}, {self.width}x{self.height}, "
                 f"proxy {self.proxy_size[0]}x{self.proxy_size[1]}):",
                 f"  chosen: {describe(self.config, self.reference)}"]
        for knob, ref, chosen in self.choices:
            lines.append(f"    {knob}: {ref} -> {chosen}")
        me = "not verified" if self.measured_error is None else f"{self.measured_error:.3g}"
        mt = "-" if self.measured_time is None else f"{self.measured_time:.3g} s"
        sp = f"{self.speedup:.2f}x" if self.speedup else "-"
        r = self.renders
        lines += [f"  error: predicted {self.predicted_error:.3g}, measured {me}",
                  f"  time (CPU):  predicted {self.predicted_time:.3g} s, measured {mt} "
                  f"(reference {self.reference_time:.3g} s, speedup {sp})",
                  f"  search: {r.get('full', 0)} full renders, {r.get('proxy', 0)} proxy renders, "
                  f"{r.get('probes', 0)} shape probes; {r.get('cpu_seconds', 0):.3g} CPU s = "
                  f"{self.search_cost:.1f} reference renders ({r.get('seconds', 0):.3g} s wall)",
                  "", "  front (proxy; CPU time predicted at the full size):",
                  f"    {'error':>9} {'time_s':>9}  configuration"]
        for p in self.front:
            if p["on_front"]:
                lines.append(f"    {p['error']:9.3g} {p['time']:9.3g}  {p['label']}")
        if self.revert:
            lines += ["", "  each choice reverted to the reference setting (proxy):",
                      f"    {'error':>9} {'time_s':>9}  reverted"]
            for r in self.revert:
                lines.append(f"    {r['error']:9.3g} {r['time']:9.3g}  {r['knob']}")
        lines += ["", f"  {self.message}"]
        return "\n".join(lines)


class _Search:
    """The renders of one plan, counted, with the reference images they compare against."""

    def __init__(self, scene, camera, width, height, metric, threads, deadline):
        self.scene, self.camera, self.metric, self.threads = scene, camera, metric, threads
        self.deadline = deadline
        self.full = (int(width), int(height))
        self.proxy = proxy_size(width, height)
        self.counts = {"full": 0, "proxy": 0, "probes": 0}
        self.scenes, self.builds = {}, {}
        self.reference = {}          # size -> (image, geom ids)
        self.measured = {}           # (size, config_key) -> (repeats, measure's result)
        self.camera_rays = {}        # size -> primary rays
        self.analytic_s = {}         # geom id -> probe samples of the analytic shape (s per ray)
        self.probe_rays = {}         # geom id -> rays per probe
        self.mesh_s = {}             # (geom id, N) -> the mesh's probe seconds per ray (None:
                                     # decided by the counters)

    def scene_for(self, cfg) -> Scene:
        key = tuple(sorted(cfg["shapes"].items()))
        if key not in self.scenes:
            self.scenes[key] = variant(self.scene, cfg["shapes"])
        return self.scenes[key]

    def run(self, cfg, size, repeats=None):
        """(image, stats, build seconds, render seconds: the best of `repeats` renders; default
        PROXY_REPEATS at the proxy size; at the full size 2 when the first render is shorter
        than FULL_REPEAT_S, else 1)."""
        scene = self.scene_for(cfg)
        key = (tuple(sorted(cfg["shapes"].items())), cfg["accel"],
               tuple(sorted(cfg["accel_params"].items())), cfg["precision"])
        if key not in self.builds:       # the structure's build time counts in every estimate
            t0 = CLOCK()
            scene.build(cfg["accel"], cfg["precision"], **cfg["accel_params"])
            self.builds[key] = CLOCK() - t0
        build = self.builds[key]
        seconds = []
        full = size == self.full
        while len(seconds) < (repeats or (2 if full else PROXY_REPEATS)):
            if full and not repeats and seconds and seconds[0] >= FULL_REPEAT_S:
                break
            stats, t0 = {}, CLOCK()
            image = render(scene, self.camera, *size, spp=cfg["spp"], max_depth=cfg["max_depth"],
                           accel=cfg["accel"], precision=cfg["precision"],
                           min_weight=cfg["min_weight"], accel_params=cfg["accel_params"],
                           threads=self.threads, progress=False, stats=stats)
            seconds.append(CLOCK() - t0)
        self.counts["full" if full else "proxy"] += 1
        self.last_build, self.last_seconds = build, min(seconds)
        return image, stats, build, min(seconds)

    def rays(self, size):
        """The camera's primary rays (pixel centres) at a size, (N, 3) each, computed once."""
        if size not in self.camera_rays:
            O, D = self.camera.rays(*size)
            self.camera_rays[size] = O.reshape(-1, 3), D.reshape(-1, 3)
        return self.camera_rays[size]

    def geom_ids(self, cfg, size):
        O, D = self.rays(size)
        hits = self.scene_for(cfg).intersect(O, D, accel=cfg["accel"], precision=cfg["precision"],
                                             threads=self.threads, **cfg["accel_params"])
        return hits.geom_id

    def error(self, cfg, image, size) -> float:
        ref_image, ref_ids = self.reference[size]
        if self.metric == "hit_rate":
            return 100.0 * float(np.mean(self.geom_ids(cfg, size) != ref_ids))
        de = delta_e_2000(image, ref_image)
        return float(de.mean() if self.metric == "de2000_mean" else np.percentile(de, 99))

    def set_reference(self, cfg, size):
        image, stats, build, seconds = self.run(cfg, size)
        ids = self.geom_ids(cfg, size) if self.metric == "hit_rate" else None
        self.reference[size] = (image, ids)
        return image, stats, build + seconds

    def measure(self, cfg, size=None, repeats=None):
        """(error, seconds, image) of cfg; at the proxy size the seconds are predicted for the
        full size: build time + render time x the ratio of pixels. A proxy state already
        rendered (as often, for as long) is not rendered again."""
        size = size or self.proxy
        key = (size, config_key(cfg))
        n = repeats or (PROXY_REPEATS if size == self.proxy else 0)
        if size == self.proxy and key in self.measured and self.measured[key][0] >= n:
            return self.measured[key][1]
        image, _, build, seconds = self.run(cfg, size, repeats)
        scale = (self.full[0] * self.full[1]) / (size[0] * size[1])
        out = self.error(cfg, image, size), build + seconds * scale, image
        self.measured[key] = (n, out)
        return out

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline

    def probe(self, gid, n, rays) -> float:
        """Predicted full-size seconds that geometry gid saves (< 0: costs) as a mesh of about n
        triangles: the reference's primary rays that hit it (tiled to enough rays that the
        analytic shape's timing lasts about PROBE_S), traced against it alone, analytic and as
        the mesh (bvh), PROBE_ROUNDS times each, the fastest (the machine's load only adds
        time), x `rays`, the render's rays per pixel.
        The analytic shape is timed once (its first probe, interleaved with that mesh); smooth
        and flat normals share one probe (the same triangles: normals change the shading, not
        the tests). A mesh must beat the analytic shape by more than MESH_MARGIN to count as
        saving anything: where an expression exists it is kept unless the mesh is clearly
        cheaper (timings within that margin are noise here). A CLOSED_FORM shape (a sphere) is
        decided by the counters alone when the mesh's traversal does at least as many primitive
        tests and node visits per ray: then the mesh cannot be cheaper, and timing could only
        add noise."""
        hit = self.ref_ids_full == gid
        if not hit.any():
            return 0.0
        if (gid, n) not in self.mesh_s:
            O, D = self.rays(self.full)
            O, D = O[hit], D[hit]
            analytic = Scene()
            analytic._add(self.scene.geometries[gid])
            mesh = variant(analytic, {0: (n, False)})
            for alone in (analytic, mesh):
                alone.build("bvh")
            closed_form = self.scene.geometries[gid].kind in CLOSED_FORM
            if closed_form and _no_fewer_steps(mesh, analytic, O, D):
                self.counts["probes"] += 1
                self.mesh_s[(gid, n)] = None       # decided by the counters: saves nothing
                return 0.0
            if gid not in self.analytic_s:     # size the probe: one pilot pass
                t0 = CLOCK()
                analytic.intersect(O, D, accel="bvh", threads=self.threads)
                per_ray = (CLOCK() - t0) / len(O)
                self.probe_rays[gid] = int(np.clip(PROBE_S / max(per_ray, 1e-9), *PROBE_RAYS))
            reps = -(-self.probe_rays[gid] // len(O))
            O, D = np.tile(O, (reps, 1)), np.tile(D, (reps, 1))
            shapes = [("mesh", mesh)] + ([] if gid in self.analytic_s else [("analytic", analytic)])
            samples = {"analytic": self.analytic_s.setdefault(gid, []), "mesh": []}
            for _ in range(PROBE_ROUNDS):
                for name, alone in shapes:
                    t0 = CLOCK()
                    alone.intersect(O, D, accel="bvh", threads=self.threads)
                    samples[name].append((CLOCK() - t0) / len(O))
            self.mesh_s[(gid, n)] = min(samples["mesh"])
            self.counts["probes"] += 1
        if self.mesh_s[(gid, n)] is None:
            return 0.0
        t_analytic, t_mesh = min(self.analytic_s[gid]), self.mesh_s[(gid, n)]
        if t_mesh > (1 - MESH_MARGIN) * t_analytic:
            t_mesh = max(t_mesh, t_analytic)      # not clearly cheaper: saves nothing
        return (t_analytic - t_mesh) * int(hit.sum()) * rays


def _no_fewer_steps(mesh: Scene, analytic: Scene, O, D) -> bool:
    """Whether the mesh's BVH does at least as many primitive tests and node visits per ray as
    the analytic shape's, on these rays (deterministic counters)."""
    a = analytic.intersect(O, D, accel="bvh", stats=True)
    m = mesh.intersect(O, D, accel="bvh", stats=True)
    return (m.prims_tested.mean() >= a.prims_tested.mean()
            and m.nodes_visited.mean() >= a.nodes_visited.mean())


def proxy_size(width: int, height: int) -> tuple[int, int]:
    """The proxy: the full size divided by an integer k (the same camera, so a silhouette's
    error covers the same share of the pixels), about PROXY_FRACTION of the pixels within
    PROXY_PIXELS: one proxy render costs a small, roughly fixed share of the reference."""
    pixels = width * height
    target = min(max(pixels * PROXY_FRACTION, PROXY_PIXELS[0]), PROXY_PIXELS[1])
    k = max(1, round(math.sqrt(pixels / target)))
    return max(8, round(width / k)), max(8, round(height / k))


def _check_args(scene, camera, width, height, max_error, metric, budget_s, margin, spp):
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a tr.Scene, got {scene!r}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a tr.Camera, got {camera!r}")
    for name, value in (("width", width), ("height", height)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {metric!r}")
    if not (isinstance(max_error, (int, float)) and math.isfinite(max_error) and max_error >= 0):
        raise ValueError(f"max_error must be a finite number >= 0, got {max_error!r}")
    if not (isinstance(budget_s, (int, float)) and budget_s >= 0):
        raise ValueError(f"budget_s must be a number of seconds >= 0, got {budget_s!r}")
    if not 0 < margin <= 1:
        raise ValueError(f"margin must be in (0, 1], got {margin!r}")
    if spp is not None and (int(spp) != spp or spp < 1 or math.isqrt(int(spp)) ** 2 != spp):
        raise ValueError(f"spp must be None (free) or a square number, got {spp!r}")


def plan(scene: Scene, camera: Camera, width: int, height: int, max_error: float = 1.0,
         metric: str = "de2000_mean", budget_s: float = 60.0, spp: int | None = None,
         max_depth: int = 5, margin: float = 0.8, threads=None, accels=None,
         log=None) -> Plan:
    """The cheapest configuration found whose error against the full-accuracy reference is at
    most max_error (docs/plan.md). spp=None leaves spp free (reference 16, tried 9, 4, 1);
    max_depth: the deepest tree the scene needs, used when a surface is a mirror or glass;
    margin: the search keeps its proxy errors within margin x max_error; budget_s: the
    search's wall-time budget (when it runs out the plan stops, unverified or unmet);
    accels: the accelerators to time (default: all). log: a function taking progress lines."""
    _check_args(scene, camera, width, height, max_error, metric, budget_s, margin, spp)
    say = log or (lambda line: None)
    t_start, cpu_start = time.perf_counter(), CLOCK()
    s = _Search(scene, camera, width, height, metric, threads, t_start + budget_s)
    depth_ref = int(max_depth) if is_specular(scene) else 0
    ref = dict(shapes={}, precision="float64", max_depth=depth_ref, min_weight=0.0,
               spp=FREE_SPP_REFERENCE if spp is None else int(spp), accel="bvh", accel_params={})

    # 1. The reference, at both sizes.
    ref_full, _, t_ref = s.set_reference(ref, s.full)
    _, proxy_stats, _ = s.set_reference(ref, s.proxy)
    t_proxy = s.last_build + s.last_seconds * (width * height) / (s.proxy[0] * s.proxy[1])
    say(f"reference: {describe(ref, None)}, {t_ref:.3g} s at {width}x{height}")
    rays = sum(proxy_stats.get(k, 0) for k in ("primary", "shadow", "reflected", "refracted"))
    rays_per_pixel = rays / (s.proxy[0] * s.proxy[1])   # all rays of a pixel's samples
    s.ref_ids_full = s.geom_ids(ref, s.full)

    # 2. Knobs: levels [(setting, cfg update, proxy error alone, predicted time alone)].
    ref_err, ref_time = 0.0, t_proxy
    knobs = {}

    def probe_levels(name, settings, make):
        """settings[0] is the reference's; the error rises along the ladder (monotone), so
        bisect for the last rung within max_error: about log2(len) proxy renders."""
        measured = {0: (ref_err, ref_time)}
        lo, hi = 0, len(settings)
        while hi - lo > 1 and not s.out_of_time():
            mid = (lo + hi) // 2
            err, t, _ = s.measure({**ref, **make(settings[mid])})
            measured[mid] = (err, t)
            lo, hi = (mid, hi) if err <= max_error else (lo, mid)
        knobs[name] = [(settings[i], make(settings[i]), *measured[i]) for i in sorted(measured)]

    if depth_ref > 0:
        probe_levels("max_depth", list(range(depth_ref, -1, -1)), lambda d: {"max_depth": d})
        probe_levels("min_weight", [0.0, *MIN_WEIGHTS], lambda w: {"min_weight": w})
    probe_levels("precision", ["float64", "float32"], lambda p: {"precision": p})
    if spp is None:
        probe_levels("spp", [FREE_SPP_REFERENCE, *SPP_LEVELS], lambda n: {"spp": n})
    for gid in tessellable(scene):
        if s.out_of_time():
            break
        levels = [("analytic", {}, ref_err, ref_time)]
        ladder = LADDER
        for smooth in (True, False):            # flat only up to where smooth stopped
            for k, n in enumerate(ladder):
                if s.out_of_time():
                    break
                saved = s.probe(gid, n, rays_per_pixel)
                if saved <= 0:                   # finer meshes cost more: none saves time
                    ladder = ladder[:k]
                    break
                shapes = {gid: (n, smooth)}
                err, _, _ = s.measure({**ref, "shapes": shapes}, repeats=1)   # time: probed
                levels.append((f"N={n} {'smooth' if smooth else 'flat'}", {"shapes": shapes},
                               err, ref_time - saved))
                if err <= max_error / 4:         # finer meshes cost more and gain little
                    ladder = ladder[:k + 1]
                    break
        knobs[f"shape {gid} ({scene.geometries[gid].kind})"] = levels

    # 3. The greedy walk from the reference.
    def compose(state):
        cfg = {**ref, "shapes": {}}
        for name, i in state.items():
            upd = knobs[name][i][1]
            cfg = {**cfg, **{k: v for k, v in upd.items() if k != "shapes"}}
            cfg["shapes"] = {**cfg["shapes"], **upd.get("shapes", {})}
        return cfg

    state = {name: 0 for name in knobs}
    points = [dict(label="reference", error=ref_err, time=ref_time, state=dict(state), cfg=ref)]
    path = [0]                       # indices into points of the accepted states
    banned = set()
    while not s.out_of_time():
        spent = sum(knobs[n][i][2] for n, i in state.items())   # errors alone, summed
        best = None
        for name, levels in knobs.items():
            cur = levels[state[name]]
            for i, lv in enumerate(levels):
                saving, added = cur[3] - lv[3], max(lv[2] - cur[2], 0.0)
                if saving <= 0 or (name, i) in banned or spent + added > margin * max_error:
                    continue
                score = saving / (added + 1e-6 * max(max_error, 1e-3))
                if best is None or score > best[0]:
                    best = (score, name, i)
        if best is None:
            break
        _, name, i = best
        trial = {**state, name: i}
        cfg = compose(trial)
        err, t, _ = s.measure(cfg)
        points.append(dict(label=describe(cfg, ref), error=err, time=t, state=trial, cfg=cfg))
        if err <= margin * max_error:
            state = trial
            path.append(len(points) - 1)
            say(f"  take {name} = {knobs[name][i][0]}: proxy error {err:.3g}, {t:.3g} s")
        else:
            banned.add((name, i))
            say(f"  skip {name} = {knobs[name][i][0]}: proxy error {err:.3g} over the margin")

    # 4. Pick the fastest accepted state, then its accelerator.
    order = sorted(path, key=lambda j: points[j]["time"])
    chosen = points[order[0]]
    cfg = chosen["cfg"]
    n_prims = sum(len(g.faces) if g.kind == "mesh" else 1 for g in s.scene_for(cfg).geometries)
    best_t, best_cfg = chosen["time"], cfg

    def time_accel(accel, params):
        nonlocal best_t, best_cfg
        defaults = accelerator_params(accel)
        params = {k: v for k, v in params.items() if k in defaults and v != defaults[k]["default"]}
        trial = {**cfg, "accel": accel, "accel_params": params}
        if trial == cfg or s.out_of_time():
            return
        err, t, _ = s.measure(trial, repeats=1)      # the image: the same as cfg's
        if t < COMPETITIVE * best_t:                  # close: the best of two
            _, _, build, seconds = s.run(trial, s.proxy, 1)
            t = min(t, build + seconds * (width * height) / (s.proxy[0] * s.proxy[1]))
        points.append(dict(label=describe(trial, ref), error=err, time=t, state=None, cfg=trial))
        if err <= margin * max_error and t < best_t:
            best_t, best_cfg = t, trial

    # Each accelerator at its defaults, then the main parameters of the fastest only.
    for accel in (accels or accelerators()):
        if not (accel in ("brute", "quadrant") and n_prims > SLOW_ACCEL_PRIMS):
            time_accel(accel, {})
    fastest = best_cfg["accel"]
    for params in ACCEL_GRID.get(fastest, [{}]):
        time_accel(fastest, params)
    cfg = best_cfg
    mask = _pareto([p["error"] for p in points], [p["time"] for p in points])
    front = [dict(label=p["label"], error=p["error"], time=p["time"], on_front=bool(m))
             for p, m in zip(points, mask)]
    pred_err, pred_time = next((p["error"], p["time"]) for p in points if p["cfg"] is cfg)

    # 5. Verification at the full size; on a miss, step back along the walk.
    measured_err = measured_time = image = None
    verified = []
    candidates = [cfg] + [points[j]["cfg"] for j in reversed(path) if points[j]["cfg"] is not cfg]
    met = False
    for cand in candidates:
        if s.out_of_time():
            break
        err, t, img = s.measure(cand, s.full)
        verified.append(dict(label=describe(cand, ref), error=err, time=t))
        if measured_err is None or err <= max_error or err < measured_err:   # the best so far
            measured_err, measured_time, image, cfg = err, t, img, cand
        if err <= max_error:
            met = True
            break
        say(f"  verified {describe(cand, ref)}: error {err:.3g} misses {max_error:g}; "
            "stepping back")
    if cfg is not best_cfg:
        pred_err, pred_time = next(((p["error"], p["time"]) for p in points if p["cfg"] is cfg),
                                   (pred_err, pred_time))

    # The revert table: each choice back at its reference setting (proxy).
    choices, revert = _choices(cfg, ref, scene), []
    for knob, _, _ in choices:
        if s.out_of_time():
            break
        back = _revert(cfg, ref, knob)
        err, t, _ = s.measure(back)
        revert.append(dict(knob=knob, error=err, time=t))

    seconds, cpu_seconds = time.perf_counter() - t_start, CLOCK() - cpu_start
    unit = "%" if metric == "hit_rate" else ""
    if met:
        message = (f"verified: {metric} {measured_err:.3g}{unit} <= {max_error:g}{unit} "
                   f"(predicted {pred_err:.3g}), {measured_time:.3g} s against the reference's "
                   f"{t_ref:.3g} s")
    else:
        found = ("not verified" if measured_err is None
                 else f"verified {metric} {measured_err:.3g}{unit}")
        message = (f"the target {metric} <= {max_error:g}{unit} was not met within the budget of "
                   f"{budget_s:g} s (the search took {seconds:.3g} s); best configuration found: "
                   f"{describe(cfg, ref)}, proxy {metric} {pred_err:.3g}{unit}, {found}")
    return Plan(metric=metric, max_error=float(max_error), width=int(width), height=int(height),
                proxy_size=s.proxy, reference=ref, config=cfg, choices=choices,
                predicted_error=pred_err, predicted_time=pred_time, measured_error=measured_err,
                measured_time=measured_time, reference_time=t_ref, met=met, message=message,
                front=front, revert=revert,
                renders={**s.counts, "seconds": seconds, "cpu_seconds": cpu_seconds},
                verified=verified, image=image, reference_image=ref_full)


def _pareto(err, t) -> list[bool]:
    err, t = np.asarray(err, float), np.asarray(t, float)
    return [not np.any((err <= err[i]) & (t <= t[i]) & ((err < err[i]) | (t < t[i])))
            for i in range(len(err))]


def _choices(cfg, ref, scene) -> list:
    out = []
    for gid, (n, smooth) in sorted(cfg["shapes"].items()):
        out.append((f"shape {gid} ({scene.geometries[gid].kind})", "analytic",
                    f"N={n} {'smooth' if smooth else 'flat'}"))
    for key in ("max_depth", "min_weight", "precision", "spp", "accel", "accel_params"):
        if cfg[key] != ref[key]:
            out.append((key, ref[key], cfg[key]))
    return out


def _revert(cfg, ref, knob) -> dict:
    if knob.startswith("shape "):
        gid = int(knob.split()[1])
        return {**cfg, "shapes": {g: v for g, v in cfg["shapes"].items() if g != gid}}
    if knob == "accel":
        return {**cfg, "accel": ref["accel"], "accel_params": ref["accel_params"]}
    return {**cfg, knob: ref[knob]}


# ---- the planned scene file --------------------------------------------------------------
_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"cannot write {v!r} to TOML")


def _table(header: str, table: dict) -> list[str]:
    return [header] + [f"{_key(k)} = {_value(v)}" for k, v in table.items()] + [""]


def planned_toml(p: Plan, source, out_path) -> str:
    """The scene file `source` with the plan's choices: [render] settings and per-shape
    tessellate/smooth keys. Mesh files are named relative to out_path's directory."""
    from .sceneio import SHAPES
    source, out_path = Path(source), Path(out_path)
    data = tomllib.loads(source.read_text(encoding="utf-8"))
    entries = [(sec, i) for sec in data if sec in SHAPES for i in range(len(data[sec]))]
    for gid, (n, smooth) in p.config["shapes"].items():
        sec, i = entries[gid]
        data[sec][i] = {**data[sec][i], "tessellate": int(n), "smooth": bool(smooth)}
    for e in data.get("meshes", []):
        if "file" in e:
            target = (source.parent / e["file"]).resolve()
            e["file"] = os.path.relpath(target, out_path.resolve().parent)
    c = p.config
    rnd = {**data.get("render", {}), "width": p.width, "height": p.height, "spp": c["spp"],
           "max_depth": c["max_depth"], "min_weight": float(c["min_weight"]), "accel": c["accel"],
           "precision": c["precision"]}
    if c["accel_params"]:
        rnd["accel_params"] = dict(c["accel_params"])
    else:
        rnd.pop("accel_params", None)
    data = {"render": rnd, **{k: v for k, v in data.items() if k != "render"}}
    ver = "not verified" if p.measured_error is None else f"verified {p.measured_error:.4g}"
    lines = [f"# Planned by `tracer plan` from {source.name}: {p.metric} <= {p.max_error:g} "
             f"({ver}; predicted {p.predicted_error:.4g}).",
             "# Choices (reference -> chosen):"]
    lines += [f"#   {knob}: {a} -> {b}" for knob, a, b in p.choices] or ["#   none"]
    lines.append("")
    for name, value in data.items():
        if name == "materials":
            for mname, m in value.items():
                lines += _table(f"[materials.{_key(mname)}]", m)
        elif isinstance(value, list):
            for e in value:
                lines += _table(f"[[{name}]]", e)
        else:
            lines += _table(f"[{name}]", value)
    return "\n".join(lines)


def plot_front(p: Plan, path) -> bool:
    """The front as a PNG (error against predicted time); False when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 4))
    pts = p.front
    ax.scatter([q["time"] for q in pts], [q["error"] for q in pts], s=14, color="0.6",
               label="states rendered (proxy)")
    fr = sorted((q for q in pts if q["on_front"]), key=lambda q: q["time"])
    ax.step([q["time"] for q in fr], [q["error"] for q in fr], where="post", color="k",
            label="Pareto front")
    ax.axhline(p.max_error, color="r", lw=0.8, ls="--", label="target")
    if p.measured_error is not None:
        ax.scatter([p.measured_time], [p.measured_error], marker="*", s=120, color="C1",
                   label="verified choice")
    ax.set_xscale("log")
    ax.set_xlabel("CPU time at the full size, s (predicted; log scale)")
    ax.set_ylabel(p.metric)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ---- the command -------------------------------------------------------------------------
def add_parser(commands) -> None:
    from .cli import positive_int, parse_size
    p = commands.add_parser(
        "plan", help="the cheapest configuration of a scene within an error target",
        description="Search representation, accelerator, precision, depth and spp for the "
        "cheapest configuration whose error against the full-accuracy reference is within "
        "--max-error; verify it at the full size (docs/plan.md). Exit status 1 if it misses.")
    p.add_argument("scene", type=Path, metavar="SCENE.toml")
    p.add_argument("--max-error", type=float, default=1.0, metavar="E",
                   help="the target (CIEDE2000, or percent of pixels for hit_rate; default 1)")
    p.add_argument("--metric", choices=METRICS, default="de2000_mean")
    p.add_argument("--budget-s", type=float, default=60.0, metavar="S",
                   help="wall-time budget of the search (default 60)")
    p.add_argument("--size", type=parse_size, metavar="WxH",
                   help="image size (default: the file's)")
    p.add_argument("--threads", type=positive_int, metavar="N")
    p.add_argument("-o", "--output", type=Path, metavar="OUT.toml",
                   help="the planned scene file (default: SCENE.planned.toml here)")
    p.add_argument("--plot", type=Path, metavar="FRONT.png",
                   help="plot of the front (default: beside the output, .png)")
    p.set_defaults(run=run_plan)


def run_plan(args) -> int:
    from .cli import EXIT_FAILURE, EXIT_USAGE, _fail
    from .sceneio import SceneFileError, load_scene
    output = args.output or Path(args.scene.stem + ".planned.toml")
    try:
        scene, camera, settings = load_scene(args.scene)
        free_spp = "spp" not in tomllib.loads(args.scene.read_text("utf-8")).get("render", {})
    except SceneFileError as exc:
        return _fail(str(exc), EXIT_USAGE)
    w, h = args.size or (settings["width"], settings["height"])
    try:
        p = plan(scene, camera, w, h, max_error=args.max_error, metric=args.metric,
                 budget_s=args.budget_s, spp=None if free_spp else settings["spp"],
                 max_depth=settings["max_depth"], threads=args.threads, log=print)
    except ValueError as exc:
        return _fail(str(exc), EXIT_USAGE)
    print(p.table())
    try:
        output.write_text(planned_toml(p, args.scene, output))
    except OSError as exc:
        return _fail(f"cannot write {output}: {exc.strerror or exc}", EXIT_FAILURE)
    plot = args.plot or output.with_suffix(".png")
    print(f"planned scene -> {output}; front plot -> {plot}" if plot_front(p, plot)
          else f"planned scene -> {output} (no plot: matplotlib is not installed)")
    if not p.met:
        print(f"tracer: error: {p.message}", file=sys.stderr)
        return EXIT_FAILURE
    return 0
