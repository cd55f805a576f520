"""Rays per second of the core: every registered accelerator, float32 and float64, against Embree.

Scene: a UV sphere of about 80,000 triangles (radius 1). Ray sets: (a) coherent, the pinhole
camera rays of a square image from z = 3 with tan(fov/2) = 0.25 (every ray hits, as in
notes/embreex.md), (b) random, origins uniform in the sphere's box with uniform directions.
All rates are single-threaded and measured in the same run on the same rays (Embree gets the
same float32-rounded rays); the accelerators whose cost grows with N (common.SPECIAL: brute
force, the quadrant scheme) run a subset of the rays. Then the builds and the 2-thread scaling.
Every configuration's hits are checked against brute force on a subset. Timings are
interleaved: each round runs every configuration once (common.interleaved_medians), all in one
task per ray set (common.run_tasks). The BVH has one row per instruction set this CPU supports
(`isa`: TR_ISA, tracer/csrc/tr_isa.c); the other accelerators do not use the SIMD kernels.

Then the mesh set (issue 15): a UV sphere, a random soup, a heightfield terrain, long thin
slivers, a noisy sphere, many small separate objects and a mesh written to an OBJ file and
loaded back as a user would (tracer.meshio.load_mesh), each at several sizes: the BVH's rates
(closest hit and any hit, per instruction set in float32, the widest in float64) against
Embree's on coherent and random rays, build time and memory against Embree's, and the growth
exponent of the per-ray cost with N; plots of throughput against N."""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

import tracer as tr
from tracer import _core

from .common import (MIN_SAMPLE_S, BruteCheck, config, configurations, host, interleaved_medians, log_axes,
                     paper_scene, pyplot, rate_spread, round_ratios, run_tasks, save_figure, six_spheres, special,
                     whitted_rays, write_results)


def embree_run(V, F, O, D):
    """A callable that traces the rays with Embree (raw embreex, full hit record), or None."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        return None
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, V.astype(np.float32), F.astype(np.int32))
    O32, D32 = np.ascontiguousarray(O, np.float32), np.ascontiguousarray(D, np.float32)
    scene.run(O32[:1], D32[:1])             # commit before timing
    return lambda: scene.run(O32, D32, output=1)


PRECISIONS = ("float32", "float64")
N_TRI = 80_000


def sizes(quick: bool) -> dict:
    side = 141 if quick else 707              # 19,881 or 500,000 primary rays
    # Every timing: median and spread over at least 5 interleaved rounds; the headline's pair in
    # samples of at least MIN_SAMPLE_S, the others of at least min_time (mesh set: mesh_min_time).
    return dict(side=side, n_random=side * side, repeats=5 if quick else 9, min_time=0.0 if quick else 0.1,
                n_brute=250 if quick else 2000,
                # the mesh set: triangle counts, rays per set, rounds
                mesh_sizes=(1_000, 10_000, 100_000) if quick else (1_000, 10_000, 100_000, 1_000_000),
                mesh_rays=5_000 if quick else 100_000, mesh_repeats=5, mesh_min_time=0.0 if quick else 0.05,
                # the render against the raw queries on its ray mix
                render_size=(96, 72) if quick else (320, 240), render_min_time=0.05 if quick else MIN_SAMPLE_S)


class isa_env:
    """TR_ISA set to `isa` inside the block (None: unset, the widest), restored after."""
    def __init__(self, isa):
        self.isa = isa

    def __enter__(self):
        self.old = os.environ.get("TR_ISA")
        if self.isa is None:
            os.environ.pop("TR_ISA", None)
        else:
            os.environ["TR_ISA"] = self.isa

    def __exit__(self, *exc):
        if self.old is None:
            os.environ.pop("TR_ISA", None)
        else:
            os.environ["TR_ISA"] = self.old


def accel_isas(accel):
    """The instruction sets an accelerator has rows for: every supported one for the BVH, [""]
    (not applicable) for the others."""
    return _core.isas() if accel == "bvh" else [""]


def _scene():
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0, tessellate=N_TRI)
    return scene


def _rays(cfg, kind):
    """The float32-rounded rays of a set (everyone, Embree included, gets the same)."""
    if kind == "coherent":
        cam = tr.Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 2 * math.degrees(math.atan(0.25)))
        O, D = (a.reshape(-1, 3) for a in cam.rays(cfg["side"], cfg["side"]))
    else:
        rng = np.random.default_rng(1)
        O = rng.uniform(-1, 1, (cfg["n_random"], 3))
        D = rng.normal(size=(cfg["n_random"], 3))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
    return O.astype(np.float32).astype(float), D.astype(np.float32).astype(float)


def _timed_rays(cfg, accel, o, d):
    """Accelerators whose cost grows with N (common.SPECIAL linear) run the first n_brute rays."""
    return (o[:cfg["n_brute"]], d[:cfg["n_brute"]]) if special(accel, "linear") else (o, d)


def timing_task(cfg, kind, accels):
    """One ray set: every accelerator x precision (x instruction set for the BVH; one and two
    threads) and Embree, timed side by side in this one task (the ratios to Embree divide them).
    One row per accelerator x precision (x isa), and Embree's."""
    o, d = _rays(cfg, kind)
    fns, n_rays = {}, {}
    for accel in accels:
        ot, dt = _timed_rays(cfg, accel, o, d)
        for isa in accel_isas(accel):
            scene = _scene()        # its own scene per set: a scene keeps the BVH it built
            with isa_env(isa or None):
                for precision in PRECISIONS:
                    scene.build(accel, precision=precision)
                    n_rays[(accel, isa, precision)] = len(ot)
                    # Two threads only where the rays are many enough to share.
                    for threads in ((1,) if special(accel, "linear") else (1, 2)):
                        fns[(accel, isa, precision, threads)] = (
                            lambda a=accel, p=precision, k=threads, ot=ot, dt=dt, sc=scene:
                            sc.intersect(ot, dt, accel=a, precision=p, threads=k))
    V, F = _scene().mesh(0)
    embree = embree_run(V, F, o, d)
    if embree is not None:
        fns["embree"] = embree
    # Wall times: process CPU time would also count the threads Embree's runtime (TBB) keeps
    # spinning after its calls, charged to whatever runs next. The headline's pair (the widest
    # BVH in float32, one thread, and Embree) in samples of at least MIN_SAMPLE_S, the other
    # configurations in samples of at least cfg["min_time"].
    headline = {("bvh", _core.isas()[-1], "float32", 1), "embree"}
    tm = interleaved_medians(fns, cfg["repeats"], desc=f"bench_core {kind}", clock="wall",
                             min_time={k: MIN_SAMPLE_S if k in headline else cfg["min_time"] for k in fns})
    rows = []
    for (accel, isa, precision), n in n_rays.items():
        one, two = (accel, isa, precision, 1), (accel, isa, precision, 2)
        r1 = rate_spread(n, tm, one, wall=True)
        r2 = rate_spread(n, tm, two, wall=True) if two in fns else None
        ratio = round_ratios(tm, "embree", one, wall=True) if embree is not None else None
        rows.append({"rays": kind, "accel": accel, "isa": isa, "precision": precision, "rays_timed": n,
                     "Mrays_s": r1["median"] / 1e6, "Mrays_s_lo": r1["lo"] / 1e6, "Mrays_s_hi": r1["hi"] / 1e6,
                     "sample_s": r1["sample_s"],
                     "Mrays_s_2threads": r2["median"] / 1e6 if r2 else "",
                     "spread_2threads_pct": 100 * (r2["hi"] - r2["lo"]) / r2["median"] if r2 else "",
                     "scaling_2threads": round_ratios(tm, one, two, wall=True)["median"] if r2 else "",
                     # rays per second over Embree's = Embree's time per ray over ours, round by round
                     **({"over_embree": ratio["median"] * n / len(o), "over_embree_lo": ratio["lo"] * n / len(o),
                         "over_embree_hi": ratio["hi"] * n / len(o)} if ratio else
                        {"over_embree": float("nan"), "over_embree_lo": "", "over_embree_hi": ""}),
                     "host": host()})
    if embree is not None:
        r = rate_spread(len(o), tm, "embree", wall=True)
        rows.append({"rays": kind, "accel": "embree", "isa": "", "precision": "float32", "rays_timed": len(o),
                     "Mrays_s": r["median"] / 1e6, "Mrays_s_lo": r["lo"] / 1e6, "Mrays_s_hi": r["hi"] / 1e6,
                     "sample_s": r["sample_s"], "Mrays_s_2threads": "", "spread_2threads_pct": "",
                     "scaling_2threads": "", "over_embree": 1.0, "over_embree_lo": "", "over_embree_hi": "",
                     "host": host()})
    return rows


def check_task(cfg, precision, accels):
    """One precision: every accelerator's build and its hits on the first n_brute rays of each
    set against brute force's."""
    scene = _scene()
    sets = {kind: tuple(a[:cfg["n_brute"]] for a in _rays(cfg, kind)) for kind in ("coherent", "random")}
    checks = {kind: BruteCheck(scene, o, d) for kind, (o, d) in sets.items()}
    rows = []
    for accel in accels:
        st = scene.build(accel, precision=precision)
        row = {"accel": accel, "precision": precision, "primitives": len(scene.mesh(0)[1]),
               "build_s": st["time"],
               "nodes": int(st.get("nodes", 0)), "leaves": int(st.get("leaves", 0)),
               "max_depth": int(st.get("max_depth", 0)), "memory_MB": st.get("memory", 0) / 2**20}
        for kind, check in checks.items():
            row[f"{kind}_disagreements_vs_brute"] = check.label(accel, precision)
        rows.append(row)
    return rows


# ---- the mesh set -------------------------------------------------------------------------------
def _uv_sphere(n, rng):
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, tessellate=n)
    return [s.mesh(0)]


def _soup(n, rng):
    """n small triangles at uniform random places in the unit cube, of edge about the mean gap."""
    c = rng.uniform(-1, 1, (n, 1, 3))
    V = (c + rng.normal(scale=0.5 * n ** (-1 / 3), size=(n, 3, 3))).reshape(-1, 3)
    return [(V, np.arange(3 * n).reshape(n, 3))]


def _grid_faces(k):
    i = np.arange(k - 1)
    a = (i[:, None] * k + i[None, :]).ravel()
    return np.concatenate([np.stack([a, a + 1, a + k], 1), np.stack([a + 1, a + k + 1, a + k], 1)])


def _terrain(n, rng):
    """A heightfield over [-1, 1]^2: sines of several scales plus noise, 2 (k - 1)^2 ~ n triangles."""
    k = max(2, int(round(math.sqrt(n / 2))) + 1)
    x, y = np.meshgrid(np.linspace(-1, 1, k), np.linspace(-1, 1, k), indexing="ij")
    z = (0.2 * np.sin(3 * x) * np.cos(2 * y) + 0.05 * np.sin(17 * x + 5 * y)
         + 0.01 * rng.standard_normal(x.shape))
    return [(np.stack([x, y, z], -1).reshape(-1, 3), _grid_faces(k))]


def _slivers(n, rng):
    """n long thin triangles (aspect 1000) in random directions in the cube, of length 8 mean
    gaps (at most 0.5), so that each crosses a few dozen neighbours' boxes at every size."""
    length = min(0.5, 8 * n ** (-1 / 3))
    a = rng.uniform(-1, 1, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = np.cross(d, rng.normal(size=(n, 3)))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    V = np.stack([a, a + length * d, a + 0.5 * length * d + 1e-3 * length * w], 1).reshape(-1, 3)
    return [(V, np.arange(3 * n).reshape(n, 3))]


def _noisy_sphere(n, rng):
    """A UV sphere with 1 % radial noise per vertex, like a scanned surface."""
    (V, F), = _uv_sphere(n, rng)
    return [(V * (1 + 0.01 * rng.standard_normal((len(V), 1))), F)]


def _many_objects(n, rng):
    """n / 200 separate small spheres (about 200 triangles each), each its own mesh."""
    (V, F), = _uv_sphere(200, rng)
    m = max(1, n // len(F))
    centres = rng.uniform(-1, 1, (m, 3))
    radii = rng.uniform(0.3, 1.0, (m, 1)) * 0.5 * m ** (-1 / 3)
    return [(c + r * V, F) for c, r in zip(centres, radii)]


def _torus(n):
    """A torus (radii 0.7 and 0.3) of about n triangles."""
    k = max(3, int(round(math.sqrt(n / 2))))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, k, endpoint=False), np.linspace(0, 2 * np.pi, k, endpoint=False),
                       indexing="ij")
    V = np.stack([(0.7 + 0.3 * np.cos(v)) * np.cos(u), (0.7 + 0.3 * np.cos(v)) * np.sin(u), 0.3 * np.sin(v)], -1)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    a, b, c, d = i * k + j, ((i + 1) % k) * k + j, i * k + (j + 1) % k, ((i + 1) % k) * k + (j + 1) % k
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return V.reshape(-1, 3), F


def write_obj(path, V, F):
    """A Wavefront OBJ file of the mesh (1-based faces)."""
    with open(path, "w") as f:
        np.savetxt(f, V, fmt="v %.9g %.9g %.9g")
        np.savetxt(f, F + 1, fmt="f %d %d %d")


def _from_file(n, rng, tmp_dir=None):
    """A torus written to an OBJ file and loaded back with tracer.meshio.load_mesh."""
    import tempfile

    from tracer.meshio import load_mesh
    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = Path(d) / "torus.obj"
        write_obj(path, *_torus(n))
        return [load_mesh(path)]


MESHES = {"uv_sphere": _uv_sphere, "soup": _soup, "terrain": _terrain, "slivers": _slivers,
          "noisy_sphere": _noisy_sphere, "many_objects": _many_objects, "obj_file": _from_file}


def _status(key):
    """A /proc/self/status entry in bytes (VmRSS: resident now, VmHWM: the peak)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))


def _heap_trim():
    """glibc's malloc_trim(0): freed heap pages go back to the system (elsewhere: nothing)."""
    import ctypes
    import ctypes.util
    try:
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def memory_child(mesh, n, engine, precision):
    """In a fresh process (python -c): the resident set growth over setting up one engine's
    scene and accelerator for the mesh, kept and peak, printed as JSON. The mesh arrays exist
    before the measurement, in the precision of the query (float32 for Embree and a float32
    BVH, which keeps a float32 mesh in float32: Scene.add_mesh); /proc/self/clear_refs
    restarts the peak there."""
    import json
    parts = MESHES[mesh](n, np.random.default_rng(n))
    V = np.concatenate([p[0] for p in parts])
    F = np.concatenate([p[1] + off for p, off in zip(parts, np.cumsum([0] + [len(p[0]) for p in parts[:-1]]))])
    V32, F32 = V.astype(np.float32), F.astype(np.int32)
    if precision == "float32":
        parts = [(pv.astype(np.float32), pf) for pv, pf in parts]
    # Memory freed while making the mesh (an OBJ's parse) goes back first, not during the
    # build, where it would count as negative growth (the obj_file row once said -51 B/tri).
    _heap_trim()
    before = _status("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    if engine == "embree":
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
        keep = rtcore_scene.EmbreeScene()
        TriangleMesh(keep, V32, F32)
        keep.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    else:
        keep = tr.Scene()
        for pv, pf in parts:
            keep.add_mesh(pv, pf)         # the scene holds the arrays it was given
        keep.build("bvh", precision=precision)
    print(json.dumps({"kept": _status("VmRSS") - before, "peak": _status("VmHWM") - before, "triangles": len(F)}))


# The scenes of the render-vs-raw rows: the paper's own two, their shapes as meshes (the BVH's
# triangle path), Whitted to depth 5.
RENDER_SCENES = {"paper scene, 400 triangles a shape": lambda: paper_scene(400)[:2],
                 "six spheres, 400 polygons each": lambda: six_spheres(400)[:2]}


def render_task(cfg, name):
    """A Whitted render's rays per second against the same BVH's raw queries on the render's
    own ray mix (issue 15: at least 0.8x). The raw cost of a ray of each type is timed on the
    first two generations of the render's rays (whitted_rays: camera rays and their reflections
    by scene.intersect, shadow rays by scene.occluded to the light), interleaved with the
    render, one thread, float64 (the render's precision); the raw time of the render's mix is
    the sum over its ray types of its count times that cost (refracted rays cost what
    reflected ones do; whitted_rays reflects at every hit, the render at mirrors and glass
    only, so this is each type's cost per ray, not the very rays; a type the first two
    generations lack costs what a camera ray does). ratio = raw time / render time: the share
    of the render that is the queries; the rest is ray generation, shading and the spawning
    of secondary rays."""
    scene, camera = RENDER_SCENES[name]()
    w, h = cfg["render_size"]
    scene.build("bvh", threads=1)
    O, D, kinds = whitted_rays(scene, camera, w, h)
    stats = {}
    tr.render(scene, camera, w, h, max_depth=5, threads=1, stats=stats, progress=False)
    sets = {k: (O[kinds == k], D[kinds == k]) for k in ("primary", "shadow", "reflected")}
    sets = {k: v for k, v in sets.items() if len(v[0])}
    query = {"primary": lambda o, d: scene.intersect(o, d, threads=1),
             "shadow": lambda o, d: scene.occluded(o, d, tfar=1.0, threads=1),
             "reflected": lambda o, d: scene.intersect(o, d, threads=1)}
    fns = {"render": lambda: tr.render(scene, camera, w, h, max_depth=5, threads=1, progress=False),
           **{k: (lambda k=k: query[k](*sets[k])) for k in sets}}
    times = interleaved_medians(fns, repeats=cfg["mesh_repeats"], desc=f"render {name}",
                                min_time=cfg["render_min_time"])
    count = {"primary": stats["primary"], "shadow": stats["shadow"],
             "reflected": stats["reflected"] + stats["refracted"]}
    timed = {k: k if k in sets else "primary" for k in count}
    per_ray = {k: np.asarray(times.samples[timed[k]]) / len(sets[timed[k]][0]) for k in count}
    raw = sum(count[k] * per_ray[k] for k in count)           # per round
    ratio = raw / np.asarray(times.samples["render"])
    rays = sum(count.values())
    return [dict(scene=name, size=f"{w}x{h}", rays=rays, **{f"{k}_rays": v for k, v in count.items()},
                 render_Mrays_s=rays / times["render"] / 1e6,
                 raw_Mrays_s=rays / float(np.median(raw)) / 1e6,
                 render_over_raw=float(np.median(ratio)), render_over_raw_lo=float(ratio.min()),
                 render_over_raw_hi=float(ratio.max()), rounds=len(ratio),
                 sample_s=float(times.shortest), host=host())]


def memory_rows(mesh, n):
    """memory_child for the BVH (float32, float64) and Embree, each in its own process."""
    import json
    import subprocess
    import sys
    rows = []
    for engine, precision in (("bvh", "float32"), ("bvh", "float64"), ("embree", "float32")):
        code = f"from experiments.bench_core import memory_child; memory_child({mesh!r}, {n}, {engine!r}, {precision!r})"
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800,
                             cwd=Path(__file__).resolve().parent.parent)
        if run.returncode != 0:
            if engine == "embree" and "embreex" in run.stderr:
                continue                   # embreex not installed
            raise RuntimeError(f"bench_core memory_child {mesh} {n} {engine}: {run.stderr[-1500:]}")
        m = json.loads(run.stdout.strip().splitlines()[-1])
        rows.append({"mesh": mesh, "triangles": m["triangles"], "engine": engine, "precision": precision,
                     "isa": _core.isa() if engine == "bvh" else "",
                     "rss_kept_B_per_tri": m["kept"] / m["triangles"], "rss_peak_B_per_tri": m["peak"] / m["triangles"]})
    return rows


def _mesh_rays(V, n, kind, rng):
    lo, hi = V.min(0), V.max(0)
    c, ext = 0.5 * (lo + hi), float(np.max(hi - lo))
    if kind == "coherent":                     # a pinhole camera outside the box, seeing all of it
        side = max(1, int(math.sqrt(n)))
        eye = c + np.array([0.3, 0.4, 1.5]) * ext
        cam = tr.Camera(tuple(eye), tuple(c), (0, 1, 0), 40.0)
        O, D = (a.reshape(-1, 3) for a in cam.rays(side, side))
    else:                                      # origins uniform in the box, uniform directions
        O = rng.uniform(lo, hi, (n, 3))
        D = rng.normal(size=(n, 3))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
    return O.astype(np.float32).astype(float), D.astype(np.float32).astype(float)


def mesh_task(cfg, mesh, n):
    """One mesh at one size: the BVH (every instruction set in float32, the widest in float64)
    and Embree, closest hit and any hit on both ray sets, interleaved; builds and memory."""
    rng = np.random.default_rng(n)
    parts = MESHES[mesh](n, rng)
    V = np.concatenate([p[0] for p in parts])
    F = np.concatenate([p[1] + off for p, off in zip(parts, np.cumsum([0] + [len(p[0]) for p in parts[:-1]]))])
    sets = {kind: _mesh_rays(V, cfg["mesh_rays"], kind, rng) for kind in ("coherent", "random")}
    isas = _core.isas()
    configs = [(isa, "float32") for isa in isas] + [(isas[-1], "float64")]
    fns, builds = {}, []
    for isa, precision in configs:
        scene = tr.Scene()
        for pv, pf in parts:
            scene.add_mesh(pv, pf)
        t0 = time.perf_counter()
        with isa_env(isa):
            st = scene.build("bvh", precision=precision)
        builds.append({"mesh": mesh, "triangles": len(F), "engine": "bvh", "isa": isa, "precision": precision,
                       "build_s": time.perf_counter() - t0, "memory_stat_B_per_tri": st["memory"] / len(F),
                       "build_memory_stat_B_per_tri": st["build_memory"] / len(F)})
        for kind, (o, d) in sets.items():
            fns[("bvh", isa, precision, kind, "closest")] = (
                lambda sc=scene, o=o, d=d, p=precision: sc.intersect(o, d, accel="bvh", precision=p, threads=1))
            fns[("bvh", isa, precision, kind, "any")] = (
                lambda sc=scene, o=o, d=d, p=precision: sc.occluded(o, d, accel="bvh", precision=p, threads=1))
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        rtcore_scene = None
    if rtcore_scene is not None:
        V32, F32 = V.astype(np.float32), F.astype(np.int32)
        t0 = time.perf_counter()
        es = rtcore_scene.EmbreeScene()
        TriangleMesh(es, V32, F32)
        es.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))       # the commit
        builds.append({"mesh": mesh, "triangles": len(F), "engine": "embree", "isa": "", "precision": "float32",
                       "build_s": time.perf_counter() - t0, "memory_stat_B_per_tri": "",
                       "build_memory_stat_B_per_tri": ""})
        for kind, (o, d) in sets.items():
            o32, d32 = np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)
            fns[("embree", "", "float32", kind, "closest")] = lambda o32=o32, d32=d32: es.run(o32, d32, output=1)
            fns[("embree", "", "float32", kind, "any")] = (
                lambda o32=o32, d32=d32: es.run(o32, d32, query="OCCLUDED"))
    tm = interleaved_medians(fns, cfg["mesh_repeats"], desc=f"bench_core {mesh} {n}", clock="wall",
                             min_time=cfg["mesh_min_time"])
    rows = []
    for key in fns:
        engine, isa, precision, kind, query = key
        e = ("embree", "", "float32", kind, query)
        r = rate_spread(len(sets[kind][0]), tm, key, wall=True)
        ratio = round_ratios(tm, e, key, wall=True) if e in fns else None
        rows.append({"mesh": mesh, "triangles": len(F), "rays": kind, "query": query, "engine": engine,
                     "isa": isa, "precision": precision, "Mrays_s": r["median"] / 1e6, "Mrays_s_lo": r["lo"] / 1e6,
                     "Mrays_s_hi": r["hi"] / 1e6, "sample_s": r["sample_s"],
                     "ns_per_ray": tm.wall[key] / len(sets[kind][0]) * 1e9,
                     "over_embree": ratio["median"] if ratio else float("nan"),
                     "over_embree_lo": ratio["lo"] if ratio else "", "over_embree_hi": ratio["hi"] if ratio else "",
                     "host": host()})
    return rows, builds


def growth_rows(rows):
    """The exponent b of ns per ray ~ N^b, fitted over the sizes, per mesh x ray set x query for
    the widest float32 BVH and Embree."""
    out = []
    isa = _core.isas()[-1]
    keys = sorted({(r["mesh"], r["rays"], r["query"]) for r in rows})
    for mesh, kind, query in keys:
        row = {"mesh": mesh, "rays": kind, "query": query}
        for name, engine, eisa in (("bvh", "bvh", isa), ("embree", "embree", "")):
            pts = sorted((r["triangles"], r["ns_per_ray"]) for r in rows
                         if (r["mesh"], r["rays"], r["query"], r["engine"], r["isa"], r["precision"])
                         == (mesh, kind, query, engine, eisa, "float32"))
            row[f"{name}_exponent"] = (float(np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0])
                                       if len(pts) >= 2 else "")
        out.append(row)
    return out


def plot_mesh_set(rows, path):
    """Throughput against N per mesh: the widest float32 BVH (solid) and Embree (dashed), per
    ray set, closest hit."""
    plt = pyplot()
    isa = _core.isas()[-1]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, kind in zip(axes, ("coherent", "random")):
        for i, mesh in enumerate(MESHES):
            for engine, eisa, style in (("bvh", isa, "-"), ("embree", "", "--")):
                pts = sorted((r["triangles"], r["Mrays_s"]) for r in rows
                             if (r["mesh"], r["rays"], r["query"], r["engine"], r["isa"], r["precision"])
                             == (mesh, kind, "closest", engine, eisa, "float32"))
                if pts:
                    ax.plot(*zip(*pts), style, marker="o", ms=3, color=f"C{i}",
                            label=f"{mesh}" if engine == "bvh" else None)
        ax.set_title(f"{kind} rays, closest hit")
        ax.set_xlabel("triangles")
        log_axes(ax)
    axes[0].set_ylabel("Mrays/s, one thread")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"solid: the BVH ({isa}, float32), dashed: Embree", fontsize=10)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, sizes(True), sizes(False), overrides)
    accels = [a for a, _ in configurations(sweep=False)]
    mesh_jobs = [(mesh, n) for mesh in MESHES for n in cfg["mesh_sizes"]]
    tasks = ([(timing_task, (cfg, kind, accels)) for kind in ("coherent", "random")]
             + [(check_task, (cfg, precision, accels)) for precision in PRECISIONS]
             + [(mesh_task, (cfg, mesh, n)) for mesh, n in mesh_jobs])
    tasks += [(render_task, (cfg, name)) for name in RENDER_SCENES]
    if sys.platform.startswith("linux"):     # /proc/self: the memory at the largest size
        tasks += [(memory_rows, (mesh, max(cfg["mesh_sizes"]))) for mesh in MESHES]
    out = run_tasks(ex, tasks, desc="bench_core")
    first_mem = 4 + len(mesh_jobs) + len(RENDER_SCENES)
    render_rows = [r for rows in out[4 + len(mesh_jobs):first_mem] for r in rows]
    mem_rows = [r for rows in out[first_mem:] for r in rows]
    out = out[:4 + len(mesh_jobs)]
    mesh_rows = [r for rows, _ in out[4:] for r in rows]
    mesh_builds = [b for _, builds in out[4:] for b in builds]
    growth = growth_rows(mesh_rows)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_mesh_set(mesh_rows, out_dir / "bench_core_meshes.png")
    rows = out[0] + out[1]
    checks = {(r["accel"], r["precision"]): r for r in out[2] + out[3]}
    for r in rows:
        c = checks.get((r["accel"], r["precision"]))
        r["disagreements_vs_brute"] = c[f"{r['rays']}_disagreements_vs_brute"] if c else ""
    build_rows = [{k: v for k, v in r.items() if "disagreements" not in k} for r in out[2] + out[3]]
    has_embree = any(r["accel"] == "embree" for r in rows)
    linear = [a for a in accels if special(a, "linear")]
    text = (f"UV sphere of {build_rows[0]['primitives']} triangles; coherent = {cfg['side']}x{cfg['side']} pinhole "
            f"rays from z = 3 (tan(fov/2) = 0.25, all hit); random = {cfg['n_random']} rays from "
            "uniform points in the box [-1, 1]^3 in uniform directions. Every registered accelerator "
            "in both precisions, single-threaded unless stated; medians of wall time of "
            f"{cfg['repeats']} rounds after a warm-up, every configuration (and Embree) timed in turn "
            "in each round, in one task per ray set, with the spread: `Mrays_s_lo`..`Mrays_s_hi` the "
            "slowest and fastest round, `spread_2threads_pct` the same as a percentage of the median, "
            "`over_embree_lo`..`_hi` the ratio's lowest and highest round (both from the same round). "
            f"Each sample (`sample_s`, the shortest) repeats its query for at least {MIN_SAMPLE_S} s for "
            f"the headline's pair (the widest BVH in float32, one thread, and Embree) and at least "
            f"{cfg['min_time']} s for the others; "
            f"{' and '.join(linear)} (cost growing with N) on the first {cfg['n_brute']} rays of each "
            "set (`rays_timed`), one thread. `over_embree` = the rate (rays per second) over "
            "Embree's on the same ray set in the same task. Embree (embreex 4.4, robust mode, one "
            "`run(output=1)` call) gets the same float32 rays. `disagreements_vs_brute`: hits "
            f"against brute force on the first {cfg['n_brute']} rays of the set. `isa`: the BVH's "
            "instruction set (TR_ISA; every one this CPU supports).\n\n"
            f"Mesh set: {', '.join(MESHES)} at {', '.join(f'{n:,}' for n in cfg['mesh_sizes'])} triangles "
            f"(about: the generators round); {cfg['mesh_rays']} coherent (pinhole camera outside the box) and "
            f"{cfg['mesh_rays']} random rays (origins in the box) per mesh, float32-rounded, one thread, "
            f"medians of wall time of {cfg['mesh_repeats']} interleaved rounds in one task per mesh and size "
            f"(spread: the slowest and fastest round; samples of at least {cfg['mesh_min_time']} s, "
            "`sample_s` the shortest: the calls of one round, no headline comes from them), "
            "closest hit (Embree: run(output=1)) and any hit (Embree: OCCLUDED). `over_embree` divides by "
            "Embree's rate on the same rays and query. Build: wall time of scene.build (C scene and BVH) "
            "against Embree's scene set-up and commit, with the BVH's `memory` and `build_memory` stats "
            "per triangle. Memory (Linux, at the largest size): in a fresh process per engine, the "
            "resident set growth over making the scene and its accelerator (tracer: Scene, add_mesh, "
            "build; Embree: scene, mesh, commit) from arrays that already exist, kept and at its peak, "
            "per triangle. Growth: the exponent b of ns per ray "
            "~ N^b over the sizes (widest float32 BVH, Embree). Plot: bench_core_meshes.png.\n\n"
            f"Render against raw queries ({', '.join(RENDER_SCENES)}; {cfg['render_size'][0]}x"
            f"{cfg['render_size'][1]}, Whitted to depth 5, the BVH in float64, one thread): a render's rays "
            "of every type per second (`render_Mrays_s`) against the same BVH's scene.intersect and "
            "scene.occluded on the render's own mix of ray types (`raw_Mrays_s`: each type's cost per ray "
            "timed on the render's first two generations, camera rays, their shadow rays and their "
            "reflections, interleaved with the render; refracted rays at the reflected rays' cost). "
            "`render_over_raw` = raw time / render time, round by round: the share of the render that "
            "is the queries (ray generation, shading and spawning are the rest); the issue's target is "
            f"0.8. Samples of at least {cfg['render_min_time']} s.")
    if not has_embree:
        text += "\n\nEmbree: embreex is not installed, so its row is missing (over_embree is nan)."
    r0 = next((r for r in rows if r["accel"] == "bvh" and r["rays"] == "coherent" and r["isa"] == _core.isa()
               and r["precision"] == "float32"), None)
    headline = ""
    if r0 is not None:
        headline = (f"BVH {r0['Mrays_s']:.2f} Mrays/s ({r0['Mrays_s_lo']:.2f}..{r0['Mrays_s_hi']:.2f}) "
                    "single-threaded on coherent rays (float32)")
        if has_embree:
            headline += f", {r0['over_embree']:.2f}x ({r0['over_embree_lo']:.2f}..{r0['over_embree_hi']:.2f}) Embree's rate"
    write_results("bench_core", "Core throughput: every accelerator against Embree",
                  {"triangles": build_rows[0]["primitives"], "coherent_rays": cfg["side"] ** 2,
                   "random_rays": cfg["n_random"], "repeats": cfg["repeats"], "min_time": cfg["min_time"],
                   "brute_rays": cfg["n_brute"], "mesh_sizes": list(cfg["mesh_sizes"]), "mesh_rays": cfg["mesh_rays"],
                   "mesh_repeats": cfg["mesh_repeats"], "mesh_min_time": cfg["mesh_min_time"], "quick": quick},
                  [("Rays per second", rows, list(rows[0])),
                   ("Build", build_rows, list(build_rows[0])),
                   ("Mesh set: rays per second", mesh_rows, list(mesh_rows[0])),
                   ("Mesh set: build", mesh_builds, list(mesh_builds[0])),
                   *([("Mesh set: memory", mem_rows, list(mem_rows[0]))] if mem_rows else []),
                   ("Render against raw queries", render_rows, list(render_rows[0])),
                   ("Mesh set: growth of the per-ray cost", growth, list(growth[0]))],
                  text=text, out_dir=out_dir, headline=headline)
