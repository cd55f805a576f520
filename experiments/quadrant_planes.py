"""The quadrant scheme's projection plane: xy, yz, zx and the perspective reading "screen".

    python -m experiments quadrant_planes [--quick] [--workers N | --scheduler ADDR]

The paper splits "the area the objects occupy on the projection plane", the screen. The
accelerator takes the plane as a parameter: a coordinate plane (xy, yz, zx), or plane="screen",
the camera's screen seen from its eye (tracer/csrc/accel_quadrant.c, docs/accelerators.md).
The experiments use one rule (experiments.common.quadrant_plane): the coordinate plane most
nearly facing the camera. This table gives, on two scenes, the speedup over brute force in time
and in primitive tests of every plane, and marks the one the rule picks.

One task per scene (common.run_tasks): brute force and the four planes rendered side by side.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, host,
                     interleaved_medians, paper_polygon_scene, primitive_count,
                     pyplot, quadrant_plane, ray_columns, round_ratios,
                     run_task_rows, save_figure, screen_params,
                     short_sample_caveat, subset, whitted_rays, write_results,
                     wrong_pixels)

NAME = "quadrant_planes"
PLANES = ("xy", "yz", "zx", "screen")
SCENES = ("paper scene", "six spheres")
PAPER = 1.5     # section 2.3: the quadrant scheme made the tracer about 1.5x faster

QUICK = dict(tessellate=400, width=48, height=36, ray_depth=5, repeats=5, min_time=MIN_SAMPLE_S, check_rays=500)
FULL = dict(tessellate=400, width=160, height=120, ray_depth=5, repeats=5, min_time=MIN_SAMPLE_S,
            check_rays=2000)


def plane_params(plane: str, camera) -> dict:
    return screen_params(camera) if plane == "screen" else dict(plane=plane)


def scene_task(cfg, scene_name):
    """Brute force and the quadrant scheme on every plane, on one scene: checks, counters, then
    interleaved timed renders. One row per plane."""
    scene, camera = paper_polygon_scene(scene_name, cfg["tessellate"])
    w, h, depth = cfg["width"], cfg["height"], cfg["ray_depth"]
    O, D, kinds = whitted_rays(scene, camera, w, h)
    check = BruteCheck(scene, *(a[subset(len(O), cfg["check_rays"], seed=1)] for a in (O, D)))
    primary = kinds == "primary"
    runs = {"brute": ("brute", {})} | {pl: ("quadrant", plane_params(pl, camera)) for pl in PLANES}
    fns, first, counters, images, meta = {}, {}, {}, {}, {}
    for key, (accel, p) in runs.items():
        build = scene.build(accel, **p)
        fns[key] = (lambda stats=None, a=accel, p=p: tr.render(
            scene, camera, w, h, max_depth=depth, accel=a, stats=stats, threads=TIMING_THREADS,
            progress=False, **p))
        images[key], first[key], stats = first_render(fns[key])
        counters[key] = dict(ray_columns(stats), tests=int(stats.get("prims_tested", 0)))
        hp = scene.intersect(O[primary], D[primary], accel=accel, stats=True, **p)
        meta[key] = dict(refs=int(build.get("refs", 0)), hit_disagreements=check.label(accel, **p),
                         primary_tests_per_ray=float(np.mean(hp.prims_tested)),
                         primary_cells_per_ray=float(np.mean(hp.cells_visited)))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=scene_name,
                                min_time=cfg["min_time"], first=first)
    rule = quadrant_plane(camera)
    rows = []
    for pl in PLANES:
        c, sp = counters[pl], round_ratios(times, "brute", pl)
        rows.append(dict(scene=scene_name, primitives=primitive_count(scene), plane=pl,
                         rule="yes" if pl == rule else "", refs=meta[pl]["refs"],
                         prims_tested_per_ray=c["prims_tested_per_ray"],
                         cells_visited_per_ray=c["cells_visited_per_ray"],
                         primary_tests_per_ray=meta[pl]["primary_tests_per_ray"],
                         primary_cells_per_ray=meta[pl]["primary_cells_per_ray"],
                         speedup_tests=counters["brute"]["tests"] / max(c["tests"], 1),
                         render_s=times[pl], speedup_time=sp["median"], speedup_lo=sp["lo"], speedup_hi=sp["hi"],
                         sample_s=min(times[k] * times.loops[k] for k in (pl, "brute")),
                         hit_disagreements=meta[pl]["hit_disagreements"],
                         wrong_pixels=wrong_pixels(images[pl], images["brute"]), host=host()))
    return rows


def plot(rows, path):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(PLANES))
    for ax, (measure, label) in zip(axes, (("time", "speedup in time"), ("tests", "speedup in tests per ray"))):
        for i, scene in enumerate(SCENES):
            pts = [next(r for r in rows if r["scene"] == scene and r["plane"] == pl) for pl in PLANES]
            y = [r[f"speedup_{measure}"] for r in pts]
            kw = {}
            if measure == "time":
                kw["yerr"] = [[r["speedup_time"] - r["speedup_lo"] for r in pts],
                              [r["speedup_hi"] - r["speedup_time"] for r in pts]]
            bars = ax.bar(x + (i - 0.5) * 0.38, y, 0.38, color=f"C{i}", label=scene, **kw)
            for b, r in zip(bars, pts):
                if r["rule"]:
                    b.set_hatch("//")
        ax.axhline(PAPER, color="C3", ls="--", lw=1, label=f"paper: {PAPER}x")
        ax.set_xticks(x)
        ax.set_xticklabels(PLANES)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel("over brute force")
    axes[0].legend(fontsize=8)
    fig.suptitle("Quadrant scheme by projection plane (hatched: the plane the experiments' rule picks)",
                 fontsize=10)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = run_task_rows(ex, [(scene_task, (cfg, s)) for s in SCENES], desc=NAME)
    plot(rows, out_dir / f"{NAME}.png")
    parts = []
    for scene in SCENES:
        rs = [r for r in rows if r["scene"] == scene]
        rule = next(r for r in rs if r["rule"])
        best = max(rs, key=lambda r: r["speedup_tests"])
        scr = next(r for r in rs if r["plane"] == "screen")
        parts.append(f"{scene}: the rule's {rule['plane']} {rule['speedup_time']:.2f}x in time "
                     f"({rule['speedup_tests']:.2f}x in tests), screen {scr['speedup_time']:.2f}x "
                     f"({scr['speedup_tests']:.2f}x), fewest tests on {best['plane']}")
    caveat = short_sample_caveat(r["sample_s"] for r in rows)
    headline = "; ".join(parts) + f" (paper: {PAPER}x){caveat}"
    text = f"""
The rule every experiment uses for the quadrant scheme (experiments.common.quadrant_plane): the
coordinate plane most nearly facing the camera (`rule` = yes). plane="screen" splits the
camera's screen as seen from the eye (four wedges through the eye; each camera ray stays in
one: `primary_cells_per_ray` is at most 1, 0 for the camera rays that miss the world box);
docs/accelerators.md has the details.

Scenes: the paper scene (tracer.shapes.paper_scene, about {cfg['tessellate']} triangles a shape) and
the six spheres of experiments/scenes/six_spheres.toml as meshes of about {cfg['tessellate']}
triangles. Renders: {cfg['width']}x{cfg['height']}, 1 spp, Whitted to depth {cfg['ray_depth']}, one
thread. {TIMING_NOTE} `speedup_time`: median over {cfg['repeats']} interleaved rounds of brute
force's time / the plane's in that round (`speedup_lo`..`speedup_hi` the lowest and highest
round; a render faster than {cfg['min_time']} s repeats within its sample; `sample_s` the shortest
sample). `speedup_tests`: brute force's primitive tests / the plane's over the render
(deterministic). `primary_*`: camera rays only. `refs`: references stored in the four cells.
Every plane's hits were checked against brute force on {cfg['check_rays']} of the render's rays
(`hit_disagreements`) and its image against brute force's (`wrong_pixels`).

![planes](quadrant_planes.png)
"""
    cols = ["scene", "primitives", "plane", "rule", "refs", "prims_tested_per_ray", "cells_visited_per_ray",
            "primary_tests_per_ray", "primary_cells_per_ray", "speedup_tests", "render_s", "speedup_time",
            "speedup_lo", "speedup_hi", "sample_s", "hit_disagreements", "wrong_pixels"]
    write_results(NAME, "The quadrant scheme's projection plane", dict(quick=quick, **cfg),
                  [("Speedup over brute force by projection plane", rows, cols)], text=text, out_dir=out_dir,
                  headline=headline)
