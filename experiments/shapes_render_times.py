"""The paper's kind of scene (tracer.shapes.paper_scene: six superellipsoids of varied
exponents, a conoid and a cylindroid on a floor) rendered with analytic shapes and with every
shape tessellated into N triangles: render time side by side, and the image's distance from
the analytic render.

    python -m experiments.shapes_render_times [--quick]

Writes results/shapes_render_times.md and .csv. Every configuration's hits are first checked
against brute force on a subset of the render's first two ray generations.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import tracer as tr
from tracer.shapes import paper_scene

from .common import (MIN_SAMPLE_S, RESULTS, TIMING_NOTE, TIMING_THREADS, BruteCheck, config,
                     interleaved_medians, primitive_count, round_ratios, subset, whitted_rays, write_results)

NAME = "shapes_render_times"
QUICK = dict(width=160, height=120, spp=1, max_depth=5, counts=[100, 400, 1600], accels=["bvh"],
             repeats=5, min_time=MIN_SAMPLE_S, check_rays=2000)
FULL = dict(width=320, height=240, spp=1, max_depth=5, counts=[100, 400, 1600, 6400],
            accels=["bvh", "octree", "grid"], repeats=5, min_time=0.3, check_rays=8000)


def run(quick: bool = False, out_dir: Path = RESULTS, **overrides) -> Path:
    cfg = config(quick, QUICK, FULL, overrides)
    w, h = cfg["width"], cfg["height"]
    kinds = {"analytic": None, **{f"N={n}": n for n in cfg["counts"]}}
    scenes = {k: paper_scene(tessellate=n) for k, n in kinds.items()}
    camera = scenes["analytic"][1]
    fns, checks, images = {}, {}, {}
    for kind, (scene, _) in scenes.items():
        O, D, _ = whitted_rays(scene, camera, w, h)
        pick = subset(len(O), cfg["check_rays"], seed=1)
        check = BruteCheck(scene, O[pick], D[pick])
        accels = (["brute"] if kind == "analytic" else []) + cfg["accels"]
        for accel in accels:
            key = (kind, accel)
            checks[key] = check.label(accel)
            scene.build(accel)       # built before timing: render time only
            render = (lambda s=scene, a=accel: tr.render(s, camera, w, h, spp=cfg["spp"],
                                                         max_depth=cfg["max_depth"], accel=a,
                                                         threads=TIMING_THREADS, progress=False))
            fns[key] = render
            images[key] = render()
    times = interleaved_medians({f"{k}/{a}": f for (k, a), f in fns.items()}, repeats=cfg["repeats"],
                                desc=NAME, min_time=cfg["min_time"])
    ref_img = images[("analytic", "bvh")]
    base = times["analytic/bvh"]
    rows = []
    for (kind, accel) in fns:
        scene = scenes[kind][0]
        img = images[(kind, accel)]
        key = f"{kind}/{accel}"
        sp, ratio = times.spread(key), round_ratios(times, key, "analytic/bvh")
        rows.append(dict(shapes=kind, accel=accel, primitives=primitive_count(scene),
                         brute_check=checks[(kind, accel)], render_s=sp["median"], render_s_lo=sp["lo"],
                         render_s_hi=sp["hi"], sample_s=times.sample_s[key],
                         ratio_to_analytic_bvh=ratio["median"], ratio_lo=ratio["lo"], ratio_hi=ratio["hi"],
                         image_rmse=float(np.sqrt(np.mean((img.astype(np.float64) - ref_img) ** 2))),
                         image_max_abs=float(np.abs(img.astype(np.float64) - ref_img).max())))
    tess = [r for r in rows if r["shapes"] != "analytic" and r["accel"] == "bvh"]
    lo, hi = min(tess, key=lambda r: r["ratio_to_analytic_bvh"]), max(tess, key=lambda r: r["ratio_to_analytic_bvh"])
    text = f"""
Render of tracer.shapes.paper_scene at {w}x{h}, spp={cfg['spp']}, max_depth={cfg['max_depth']},
float64; `N=n` replaces each of the 8 shapes by a mesh of about n triangles (flat normals; the
floor is 2 triangles throughout). render_s is the median of {cfg['repeats']} interleaved rounds
(the structure built beforehand), render_s_lo..render_s_hi the fastest and slowest round; each
round's sample repeats the render for at least {cfg['min_time']} s (`sample_s`, the shortest).
ratio_to_analytic_bvh is taken round by round against the analytic BVH render of the same round
(median, ratio_lo..ratio_hi). image_rmse and image_max_abs compare linear radiance with the
analytic BVH render. brute_check: rays (of the render's first two generations) whose closest hit
differs from brute force's, out of those checked. {TIMING_NOTE}
"""
    return write_results(NAME, "The paper scene: analytic shapes against tessellations", cfg,
                         [("", rows, ["shapes", "accel", "primitives", "brute_check", "render_s", "render_s_lo",
                                      "render_s_hi", "sample_s", "ratio_to_analytic_bvh", "ratio_lo", "ratio_hi",
                                      "image_rmse", "image_max_abs"])],
                         text=text, out_dir=out_dir,
                         headline=f"with a BVH the tessellated paper scene ({cfg['counts'][0]}.."
                                  f"{cfg['counts'][-1]} triangles per shape) takes "
                                  f"{lo['ratio_to_analytic_bvh']:.2f}x ({lo['ratio_lo']:.2f}..{lo['ratio_hi']:.2f}) to "
                                  f"{hi['ratio_to_analytic_bvh']:.2f}x ({hi['ratio_lo']:.2f}..{hi['ratio_hi']:.2f}) "
                                  f"the analytic render's time ({base:.3g} s)")


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))
