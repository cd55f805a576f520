"""Rays per second of the core: every registered accelerator, float32 and float64, against Embree.

Scene: a UV sphere of about 80,000 triangles (radius 1). Ray sets: (a) coherent, the pinhole
camera rays of a square image from z = 3 with tan(fov/2) = 0.25 (every ray hits, as in
notes/embreex.md), (b) random, origins uniform in the sphere's box with uniform directions.
All rates are single-threaded and measured in the same run on the same rays (Embree gets the
same float32-rounded rays); the accelerators whose cost grows with N (common.SPECIAL: brute
force, the quadrant scheme) run a subset of the rays. Then the builds and the 2-thread scaling.
Every configuration's hits are checked against brute force on a subset. Timings are
interleaved: each round runs every configuration once (common.interleaved_medians), all in one
task per ray set (common.run_tasks)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import tracer as tr

from .common import (BruteCheck, config, configurations, host, interleaved_medians, run_tasks, special,
                     write_results)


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
    side = 400 if quick else 707              # 160,000 or 500,000 primary rays
    return dict(side=side, n_random=side * side, repeats=5 if quick else 9,
                n_brute=500 if quick else 2000)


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
    """One ray set: every accelerator x precision (one and two threads) and Embree, timed side
    by side in this one task (the ratios to Embree divide them). One row per accelerator x
    precision, and Embree's."""
    scene = _scene()
    o, d = _rays(cfg, kind)
    fns, n_rays = {}, {}
    for accel in accels:
        ot, dt = _timed_rays(cfg, accel, o, d)
        for precision in PRECISIONS:
            scene.build(accel, precision=precision)
            n_rays[(accel, precision)] = len(ot)
            # Two threads only where the rays are many enough to share.
            for threads in ((1,) if special(accel, "linear") else (1, 2)):
                fns[(accel, precision, threads)] = (
                    lambda a=accel, p=precision, k=threads, ot=ot, dt=dt:
                    scene.intersect(ot, dt, accel=a, precision=p, threads=k))
    V, F = scene.mesh(0)
    embree = embree_run(V, F, o, d)
    if embree is not None:
        fns["embree"] = embree
    # Wall times: process CPU time would also count the threads Embree's runtime (TBB) keeps
    # spinning after its calls, charged to whatever runs next.
    tm = interleaved_medians(fns, cfg["repeats"], desc=f"bench_core {kind}").wall
    embree_rate = len(o) / tm["embree"] if embree is not None else float("nan")
    rows = []
    for (accel, precision), n in n_rays.items():
        t1, t2 = tm[(accel, precision, 1)], tm.get((accel, precision, 2))
        rows.append({"rays": kind, "accel": accel, "precision": precision, "rays_timed": n,
                     "Mrays_s": n / t1 / 1e6,
                     "Mrays_s_2threads": n / t2 / 1e6 if t2 else "",
                     "scaling_2threads": t1 / t2 if t2 else "",
                     "over_embree": n / t1 / embree_rate, "host": host()})
    if embree is not None:
        rows.append({"rays": kind, "accel": "embree", "precision": "float32", "rays_timed": len(o),
                     "Mrays_s": embree_rate / 1e6, "Mrays_s_2threads": "", "scaling_2threads": "",
                     "over_embree": 1.0, "host": host()})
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


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, sizes(True), sizes(False), overrides)
    accels = [a for a, _ in configurations(sweep=False)]
    tasks = ([(timing_task, (cfg, kind, accels)) for kind in ("coherent", "random")]
             + [(check_task, (cfg, precision, accels)) for precision in PRECISIONS])
    out = run_tasks(ex, tasks, desc="bench_core")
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
            "in each round, in one task per ray set; "
            f"{' and '.join(linear)} (cost growing with N) on the first {cfg['n_brute']} rays of each "
            "set (`rays_timed`), one thread. `over_embree` = the rate (rays per second) over "
            "Embree's on the same ray set in the same task. Embree (embreex 4.4, robust mode, one "
            "`run(output=1)` call) gets the same float32 rays. `disagreements_vs_brute`: hits "
            f"against brute force on the first {cfg['n_brute']} rays of the set.")
    if not has_embree:
        text += "\n\nEmbree: embreex is not installed, so its row is missing (over_embree is nan)."
    r0 = next((r for r in rows if r["accel"] == "bvh" and r["rays"] == "coherent"
               and r["precision"] == "float32"), None)
    headline = ""
    if r0 is not None:
        headline = f"BVH {r0['Mrays_s']:.2f} Mrays/s single-threaded on coherent rays (float32)"
        if has_embree:
            headline += f", {r0['over_embree']:.2f}x Embree's rate"
    write_results("bench_core", "Core throughput: every accelerator against Embree",
                  {"triangles": build_rows[0]["primitives"], "coherent_rays": cfg["side"] ** 2,
                   "random_rays": cfg["n_random"], "repeats": cfg["repeats"], "brute_rays": cfg["n_brute"],
                   "quick": quick},
                  [("Rays per second", rows, list(rows[0])),
                   ("Build", build_rows, list(build_rows[0]))],
                  text=text, out_dir=out_dir, headline=headline)
