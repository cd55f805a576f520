"""The paper's Graph 1 as speedups, on two scenes: the quadrant scheme's and the octree's
speedup over brute force against the number of polygons, on the paper scene and on the
paper's own six spheres, with the paper's 1.5x and 4.5x marked.

    python -m experiments graph1 [--quick] [--workers N | --scheduler ADDR]

Each scene is tessellated at several levels; at each, the render size is chosen so that brute
force's render takes at least `brute_s` seconds (1 s in the full run), and brute force, the
quadrant scheme (on the plane the experiments' rule picks) and the octree (defaults) render
side by side, in one task per scene and level. Speedups are given in time (median and spread
of the interleaved rounds) and in primitive tests.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, host,
                     interleaved_medians, log_axes, paper_polygon_scene,
                     primitive_count, pyplot, ray_columns, round_ratios,
                     run_task_rows, save_figure, short_sample_caveat, subset,
                     whitted_rays, with_plane, write_results, wrong_pixels)

NAME = "graph1"
PAPER = {"quadrant": 1.5, "octree": 4.5}        # section 2.3
SCENES = ("paper scene", "six spheres")
ACCELS = ("brute", "quadrant", "octree")

QUICK = dict(levels=[50, 400], brute_s=MIN_SAMPLE_S, max_width=160, ray_depth=5, repeats=5,
             min_time=MIN_SAMPLE_S, check_rays=500)
FULL = dict(levels=[20, 50, 100, 200, 400, 1000, 2000], brute_s=1.0, max_width=640, ray_depth=5, repeats=5,
            min_time=MIN_SAMPLE_S, check_rays=2000)


def _render(scene, camera, size, cfg, accel, p, stats=None):
    return tr.render(scene, camera, size[0], size[1], max_depth=cfg["ray_depth"], accel=accel, stats=stats,
                     threads=TIMING_THREADS, progress=False, **p)


def size_for(scene, camera, cfg):
    """The smallest 4:3 size (at most max_width wide) at which brute force takes brute_s,
    scaled from a 32x24 render (time grows with the pixels)."""
    c0 = time.process_time()
    _render(scene, camera, (32, 24), cfg, "brute", {})
    t0 = max(time.process_time() - c0, 1e-6)
    w = int(np.clip(np.ceil(32 * np.sqrt(1.1 * cfg["brute_s"] / t0) / 4) * 4, 32, cfg["max_width"]))
    return w, w * 3 // 4


def level_task(cfg, scene_name, level):
    scene, camera = paper_polygon_scene(scene_name, level)
    size = size_for(scene, camera, cfg)
    O, D, _ = whitted_rays(scene, camera, *size)
    check = BruteCheck(scene, *(a[subset(len(O), cfg["check_rays"], seed=1)] for a in (O, D)))
    fns, first, counters, images, params = {}, {}, {}, {}, {}
    for accel in ACCELS:
        p = params[accel] = with_plane(accel, {}, camera)
        scene.build(accel, **p)
        fns[accel] = (lambda stats=None, a=accel, p=p: _render(scene, camera, size, cfg, a, p, stats))
        images[accel], first[accel], stats = first_render(fns[accel])
        counters[accel] = dict(ray_columns(stats), tests=int(stats["prims_tested"]))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=f"{scene_name}, {level}",
                                min_time=cfg["min_time"], first=first)
    rows = []
    for accel in ACCELS[1:]:
        sp = round_ratios(times, "brute", accel)
        rows.append(dict(scene=scene_name, per_shape=level, primitives=primitive_count(scene), accel=accel,
                         plane=params[accel].get("plane", ""), size=f"{size[0]}x{size[1]}",
                         brute_s=times["brute"], render_s=times[accel], speedup_time=sp["median"],
                         speedup_lo=sp["lo"], speedup_hi=sp["hi"],
                         speedup_tests=counters["brute"]["tests"] / max(counters[accel]["tests"], 1),
                         tests_per_ray=counters[accel]["prims_tested_per_ray"], paper=PAPER[accel],
                         sample_s=min(times[k] * times.loops[k] for k in ("brute", accel)),
                         hit_disagreements=check.label(accel, **params[accel]),
                         wrong_pixels=wrong_pixels(images[accel], images["brute"]), host=host()))
    return rows


def plot(rows, path):
    plt = pyplot()
    fig, axes = plt.subplots(1, len(SCENES), figsize=(11, 4.5), squeeze=False)
    for ax, scene in zip(axes[0], SCENES):
        for i, accel in enumerate(ACCELS[1:]):
            pts = sorted((r for r in rows if r["scene"] == scene and r["accel"] == accel),
                         key=lambda r: r["primitives"])
            x = [r["primitives"] for r in pts]
            ax.plot(x, [r["speedup_time"] for r in pts], "o-", color=f"C{i}", label=f"{accel}, time")
            ax.fill_between(x, [r["speedup_lo"] for r in pts], [r["speedup_hi"] for r in pts], color=f"C{i}",
                            alpha=0.2, lw=0)
            ax.plot(x, [r["speedup_tests"] for r in pts], "s--", ms=4, color=f"C{i}", label=f"{accel}, tests")
            ax.axhline(PAPER[accel], color=f"C{i}", ls=":", lw=1.2, label=f"paper: {accel} {PAPER[accel]}x")
        log_axes(ax)
        ax.set_xlabel("polygons")
        ax.set_ylabel("speedup over brute force")
        ax.set_title(scene, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Graph 1 as speedups (band: the spread of the interleaved rounds)", fontsize=10)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = [(level_task, (cfg, s, n)) for s in SCENES for n in cfg["levels"]]
    rows = run_task_rows(ex, tasks, desc=NAME)
    plot(rows, out_dir / f"{NAME}.png")
    parts = []
    for scene in SCENES:
        for accel in ACCELS[1:]:
            rs = sorted((r for r in rows if r["scene"] == scene and r["accel"] == accel), key=lambda r: r["primitives"])
            parts.append(f"{scene}, {accel}: {rs[0]['speedup_time']:.1f}x..{rs[-1]['speedup_time']:.1f}x in time "
                         f"({rs[0]['speedup_tests']:.1f}x..{rs[-1]['speedup_tests']:.1f}x in tests) over "
                         f"{rs[0]['primitives']}..{rs[-1]['primitives']} polygons")
    caveat = short_sample_caveat(r["sample_s"] for r in rows)
    headline = "; ".join(parts) + f" (paper: quadrant 1.5x, octree 4.5x){caveat}"
    text = f"""
Scenes: the paper scene (tracer.shapes.paper_scene) and the six spheres of
experiments/scenes/six_spheres.toml, each shape a mesh of `per_shape` triangles (levels
{', '.join(map(str, cfg['levels']))}). At each level the render size (`size`) is the smallest 4:3
size, at most {cfg['max_width']} wide, at which brute force takes at least {cfg['brute_s']} s
(estimated from a 32x24 render; `brute_s` is the measured time). Whitted to depth {cfg['ray_depth']},
1 spp, one thread. {TIMING_NOTE} `speedup_time`: median of {cfg['repeats']} interleaved rounds of
brute force's time / the scheme's in that round (`speedup_lo`..`speedup_hi`: lowest and highest
round); `speedup_tests`: brute force's primitive tests / the scheme's (the speedup on a machine
where tests dominate, as in 1989). The quadrant scheme projects on the plane the experiments'
rule picks (`plane`); the octree runs at its defaults. Every scheme's hits were checked against
brute force on {cfg['check_rays']} rays (`hit_disagreements`) and its image against brute force's.

![graph 1](graph1.png)
"""
    cols = ["scene", "per_shape", "primitives", "accel", "plane", "size", "brute_s", "render_s", "speedup_time",
            "speedup_lo", "speedup_hi", "speedup_tests", "tests_per_ray", "paper", "sample_s", "hit_disagreements",
            "wrong_pixels"]
    write_results(NAME, "Graph 1 as speedups against the number of polygons, on two scenes",
                  dict(quick=quick, **cfg), [("Speedup over brute force by tessellation level", rows, cols)],
                  text=text, out_dir=out_dir, headline=headline)
