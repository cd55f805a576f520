"""Rays per second of the core: brute force and the BVH, float32 and float64, against Embree.

Scene: a UV sphere of about 80,000 triangles (radius 1). Ray sets: (a) coherent, the pinhole
camera rays of a square image from z = 3 with tan(fov/2) = 0.25 (every ray hits, as in
notes/embreex.md), (b) random, origins uniform in the sphere's box with uniform directions.
All rates are single-threaded and measured in the same run on the same rays (Embree gets the
same float32-rounded rays); brute force runs a subset of the rays (it tests every triangle).
Then the BVH build time and the 2-thread scaling. Every timed configuration's hits are
checked against brute force on a subset. Timings are interleaved: each round runs every
configuration once (common.interleaved_medians)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import tracer as tr

from .common import hit_disagreements, interleaved_medians, median_time, write_results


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


def run(quick: bool, out_dir: Path) -> None:
    n_tri = 80_000
    side = 400 if quick else 707              # 160,000 or 500,000 primary rays
    n_random = side * side
    repeats = 5 if quick else 9
    n_brute = 500 if quick else 2000

    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0, tessellate=n_tri)
    V, F = scene.mesh(0)
    cam = tr.Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), 2 * math.degrees(math.atan(0.25)))
    O, D = (a.reshape(-1, 3) for a in cam.rays(side, side))
    rng = np.random.default_rng(1)
    O2 = rng.uniform(-1, 1, (n_random, 3))
    D2 = rng.normal(size=(n_random, 3))
    D2 /= np.linalg.norm(D2, axis=1, keepdims=True)
    # Everyone gets the same float32-rounded rays (Embree's inputs).
    rays = {"coherent": (O.astype(np.float32).astype(float), D.astype(np.float32).astype(float)),
            "random": (O2.astype(np.float32).astype(float), D2.astype(np.float32).astype(float))}

    build_rows = []
    for precision in ("float32", "float64"):
        st = scene.build("bvh", precision=precision)
        build_rows.append({"precision": precision, "build_s": st["time"], "nodes": int(st["nodes"]),
                           "leaves": int(st["leaves"]), "max_depth": int(st["max_depth"]),
                           "memory_MB": st["memory"] / 2**20})
    rows, embree_rows = [], []
    for name, (o, d) in rays.items():
        # Every configuration timed side by side, round after round (interleaved_medians), so a
        # change of the machine's load shifts all of them alike.
        fns = {}
        for precision in ("float32", "float64"):
            for threads in (1, 2):
                fns[(precision, threads)] = (lambda p=precision, k=threads:
                                             scene.intersect(o, d, accel="bvh", precision=p, threads=k))
        embree = embree_run(V, F, o, d)
        if embree is not None:
            fns["embree"] = embree
        # Wall times: process CPU time would also count the threads Embree's runtime (TBB) keeps
        # spinning after its calls, charged to whatever runs next.
        tm = interleaved_medians(fns, repeats, desc=f"bench_core {name}").wall
        for precision in ("float32", "float64"):
            check = hit_disagreements(scene, o[:n_brute], d[:n_brute], "bvh", precision)
            ob, db = o[:n_brute], d[:n_brute]
            t_brute = median_time(lambda: scene.intersect(ob, db, accel="brute", precision=precision, threads=1),
                                  1, warmup=0)
            t1, t2 = tm[(precision, 1)], tm[(precision, 2)]
            rows.append({"rays": name, "precision": precision, "n_rays": len(o),
                         "brute_Mrays_s": n_brute / t_brute / 1e6,
                         "bvh_Mrays_s": len(o) / t1 / 1e6,
                         "bvh_2threads_Mrays_s": len(o) / t2 / 1e6,
                         "scaling_2threads": t1 / t2,
                         "bvh_over_brute": (len(o) / t1) / (n_brute / t_brute),
                         "disagreements_vs_brute": f"{check}/{n_brute}"})
        if embree is not None:
            embree_rows.append({"rays": name, "embree_Mrays_s": len(o) / tm["embree"] / 1e6,
                                "bvh_float32_over_embree": tm["embree"] / tm[("float32", 1)],
                                "bvh_float64_over_embree": tm["embree"] / tm[("float64", 1)]})
    text = (f"UV sphere of {len(F)} triangles; coherent = {side}x{side} pinhole rays from z = 3 "
            f"(tan(fov/2) = 0.25, all hit); random = {n_random} rays from uniform points in the box "
            f"[-1, 1]^3 in uniform directions. Single-threaded unless stated; medians of {repeats} "
            f"rounds after a warm-up, every configuration (and Embree) timed in turn in each round; "
            "medians of wall time; brute "
            f"force on the first {n_brute} rays of each set. Embree (embreex 4.4, robust mode, one "
            "`run(output=1)` call) gets the same float32 rays.")
    if not embree_rows:
        text += "\n\nEmbree: embreex is not installed, so its column is missing."
    write_results("bench_core", "Core throughput: brute force, BVH and Embree",
                  {"triangles": len(F), "coherent_rays": side * side, "random_rays": n_random,
                   "repeats": repeats, "brute_rays": n_brute, "quick": quick},
                  [("Rays per second", rows, list(rows[0])),
                   ("Against Embree (same rays, one thread each)", embree_rows,
                    ["rays", "embree_Mrays_s", "bvh_float32_over_embree", "bvh_float64_over_embree"]),
                   ("BVH build", build_rows, list(build_rows[0]))],
                  text=text, out_dir=out_dir)
