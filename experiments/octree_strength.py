"""How strong the paper's octree was, and the 54x measured with an octree that weak.

    python -m experiments octree_strength [--quick] [--workers N | --scheduler ADDR]

The paper's octree was about 4.5x faster than brute force (section 2.3); ours, at its defaults,
is far faster, so the section-3 ratio (octree + 2400 polygons against brute force + 6 analytic
spheres, the paper's 54x) comes out much smaller. This sweep weakens the octree through its
two build limits, max_objects (a leaf holding more splits; 1 up to N, N = no split at all) and
max_depth (1 up to 10), on two polygon scenes: the paper scene (tracer.shapes.paper_scene,
about 400 triangles a shape) and the paper's own six spheres at about 400 polygons each. Each
setting's speedup over brute force is given in time, in primitive tests per ray and beside it
the cells (leaf octants) visited per ray; the settings about 4.5x faster than brute force
(within a factor BAND of it) are marked. At those settings the section-3 ratio is then
measured: octree (that setting) + the six polygon spheres against brute force + the six
analytic spheres, rendered side by side in one task, in time and in tests.

Tasks (common.run_tasks): one per scene and max_depth (brute force and every max_objects at
that depth, interleaved: the speedups divide times of the same task), then one per marked
setting for the ratio.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, host,
                     interleaved_medians, log_axes, paper_polygon_scene,
                     primitive_count, pyplot, ray_columns, round_ratios,
                     run_task_rows, run_tasks, save_figure, short_sample_caveat, subset,
                     whitted_rays, write_results, wrong_pixels)

NAME = "octree_strength"
PAPER_SPEEDUP = 4.5             # section 2.3
PAPER_RATIO = 3800.0 / 70.0     # section 3: 3800 min / 70 min
BAND = 1.25                     # "about 4.5x": 4.5 / 1.25 .. 4.5 * 1.25
DEFAULT = (8, 10)               # the octree's defaults (max_objects, max_depth)
SCENES = ("paper scene", "six spheres")

QUICK = dict(tessellate=400, width=48, height=36, ray_depth=5, max_objects=[8, 256],
             max_depths=[2, 10], repeats=5, min_time=MIN_SAMPLE_S, check_rays=500, ratio_settings=2)
FULL = dict(tessellate=400, width=160, height=120, ray_depth=5,
            max_objects=[1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, "N"], max_depths=list(range(1, 11)),
            repeats=5, min_time=MIN_SAMPLE_S, check_rays=2000, ratio_settings=6)


def _render(scene, camera, cfg, accel, params, stats=None):
    return tr.render(scene, camera, cfg["width"], cfg["height"], max_depth=cfg["ray_depth"], accel=accel,
                     accel_params=params, stats=stats, threads=TIMING_THREADS, progress=False)


def _leaf_limit(value, n: int) -> int:
    return n if value == "N" else int(value)


def sweep_task(cfg, scene_name, max_depth):
    """Brute force and the octree at every max_objects for one max_depth on one scene: checks,
    counters from an untimed render, then interleaved timed renders. One row per setting."""
    scene, camera = paper_polygon_scene(scene_name, cfg["tessellate"])
    n = primitive_count(scene)
    O, D, _ = whitted_rays(scene, camera, cfg["width"], cfg["height"])
    check = BruteCheck(scene, *(a[subset(len(O), cfg["check_rays"], seed=1)] for a in (O, D)))
    configs = {"brute": ("brute", {})}
    for m in cfg["max_objects"]:
        configs[f"{_leaf_limit(m, n)}"] = ("octree", dict(max_objects=_leaf_limit(m, n), max_depth=max_depth))
    fns, first, counters, images, meta = {}, {}, {}, {}, {}
    for key, (accel, p) in configs.items():
        build = scene.build(accel, **p)
        fns[key] = (lambda stats=None, a=accel, p=p: _render(scene, camera, cfg, a, p, stats))
        images[key], first[key], stats = first_render(fns[key])
        counters[key] = dict(ray_columns(stats), tests=int(stats.get("prims_tested", 0)))
        meta[key] = dict(build_s=build["time"], leaves=int(build.get("leaves", 0)),
                         hit_disagreements=check.label(accel, **p))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=f"{scene_name}, depth {max_depth}",
                                min_time=cfg["min_time"], first=first)
    b = counters["brute"]
    rows = []
    for key, (accel, p) in configs.items():
        if accel == "brute":
            continue
        c, sp = counters[key], round_ratios(times, "brute", key)
        rows.append(dict(scene=scene_name, primitives=n, max_objects=p["max_objects"], max_depth=max_depth,
                         leaves=meta[key]["leaves"], build_s=meta[key]["build_s"], rays=c["rays"],
                         prims_tested_per_ray=c["prims_tested_per_ray"],
                         cells_visited_per_ray=c["cells_visited_per_ray"],
                         brute_tests_per_ray=b["prims_tested_per_ray"],
                         speedup_tests=b["tests"] / max(c["tests"], 1),
                         render_s=times[key], brute_s=times["brute"],
                         speedup_time=sp["median"], speedup_lo=sp["lo"], speedup_hi=sp["hi"],
                         sample_s=min(times[k] * times.loops[k] for k in (key, "brute")),
                         hit_disagreements=meta[key]["hit_disagreements"],
                         wrong_pixels=wrong_pixels(images[key], images["brute"]), host=host()))
    return rows


def near(s: float) -> bool:
    return PAPER_SPEEDUP / BAND <= s <= PAPER_SPEEDUP * BAND


def mark(rows):
    """near_4_5x = the measures (time, tests) in which a setting is about 4.5x faster."""
    for r in rows:
        r["near_4_5x"] = ", ".join(k for k in ("time", "tests") if near(r[f"speedup_{k}"]))


def pick_settings(rows, k: int):
    """Up to k (max_objects, max_depth) settings marked near 4.5x on either scene, closest first
    (the smallest |log(speedup / 4.5)| over the marked measures)."""
    best = {}
    for r in rows:
        for m in ("time", "tests"):
            if near(r[f"speedup_{m}"]):
                d = abs(np.log(r[f"speedup_{m}"] / PAPER_SPEEDUP))
                key = (r["max_objects"], r["max_depth"])
                best[key] = min(best.get(key, np.inf), d)
    return [key for key, _ in sorted(best.items(), key=lambda kv: kv[1])[:k]]


def ratio_task(cfg, max_objects, max_depth, why):
    """The section-3 ratio at one octree setting, measured: the six spheres as polygons under
    that octree, as polygons under brute force, and analytic under brute force, interleaved."""
    analytic, camera = paper_polygon_scene("six spheres", None)
    polys, _ = paper_polygon_scene("six spheres", cfg["tessellate"])
    p = dict(max_objects=max_objects, max_depth=max_depth)
    runs = {"analytic/brute": (analytic, "brute", {}), "polygons/brute": (polys, "brute", {}),
            "polygons/octree": (polys, "octree", p)}
    fns, first, tests, images = {}, {}, {}, {}
    for key, (scene, accel, q) in runs.items():
        scene.build(accel, **q)
        fns[key] = (lambda stats=None, s=scene, a=accel, q=q: _render(s, camera, cfg, a, q, stats))
        images[key], first[key], stats = first_render(fns[key])
        tests[key] = int(stats.get("prims_tested", 0))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=f"ratio {max_objects}/{max_depth}",
                                min_time=cfg["min_time"], first=first)
    ratio = round_ratios(times, "polygons/octree", "analytic/brute")
    own = round_ratios(times, "polygons/brute", "polygons/octree")
    return dict(setting=why, max_objects=max_objects, max_depth=max_depth, polygons=primitive_count(polys) - 2,
                octree_speedup_time=own["median"],
                octree_speedup_tests=tests["polygons/brute"] / max(tests["polygons/octree"], 1),
                ratio_time=ratio["median"], ratio_lo=ratio["lo"], ratio_hi=ratio["hi"],
                ratio_tests=tests["polygons/octree"] / max(tests["analytic/brute"], 1),
                paper_ratio=PAPER_RATIO, octree_s=times["polygons/octree"], analytic_brute_s=times["analytic/brute"],
                sample_s=min(times[k] * times.loops[k] for k in times),
                wrong_pixels_octree=wrong_pixels(images["polygons/octree"], images["polygons/brute"]),
                host=host())


def plot_sweep(rows, path):
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True)
    depths = sorted({r["max_depth"] for r in rows})
    cmap = plt.get_cmap("viridis")
    for i, scene in enumerate(SCENES):
        for j, (measure, label) in enumerate((("time", "speedup in time"), ("tests", "speedup in tests per ray"))):
            ax = axes[i][j]
            ax.axhspan(PAPER_SPEEDUP / BAND, PAPER_SPEEDUP * BAND, color="C3", alpha=0.15, lw=0)
            ax.axhline(PAPER_SPEEDUP, color="C3", ls="--", lw=1)
            for k, d in enumerate(depths):
                pts = sorted((r for r in rows if r["scene"] == scene and r["max_depth"] == d),
                             key=lambda r: r["max_objects"])
                if not pts:
                    continue
                x = [r["max_objects"] for r in pts]
                y = [r[f"speedup_{measure}"] for r in pts]
                ax.plot(x, y, "o-", ms=3, color=cmap(k / max(len(depths) - 1, 1)), label=f"max_depth={d}")
                if measure == "time":
                    ax.fill_between(x, [r["speedup_lo"] for r in pts], [r["speedup_hi"] for r in pts],
                                    color=cmap(k / max(len(depths) - 1, 1)), alpha=0.15, lw=0)
            log_axes(ax)
            ax.set_title(f"{scene} ({pts[0]['primitives'] if pts else '?'} polygons): {label}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            if i == 1:
                ax.set_xlabel("max_objects (the largest: N, the root never splits, when swept)")
            if j == 0:
                ax.set_ylabel("speedup over brute force")
    axes[0][1].legend(fontsize=7, ncol=2, loc="upper right")
    fig.suptitle(f"Octree strength: the shaded band is the paper's {PAPER_SPEEDUP}x "
                 f"(/{BAND}..x{BAND}); time bands: lowest..highest round", fontsize=10)
    save_figure(fig, path)


def plot_ratio(ratios, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.4))
    x = np.arange(len(ratios))
    ax.bar(x - 0.2, [r["ratio_time"] for r in ratios], 0.4, color="C0", label="in time (median; bar: spread)",
           yerr=[[r["ratio_time"] - r["ratio_lo"] for r in ratios], [r["ratio_hi"] - r["ratio_time"] for r in ratios]])
    ax.bar(x + 0.2, [r["ratio_tests"] for r in ratios], 0.4, color="C2", label="in primitive tests")
    ax.axhline(PAPER_RATIO, color="C3", ls="--", lw=1, label=f"paper: {PAPER_RATIO:.0f}x")
    ax.set_xticks(x)
    ax.set_xticklabels([f"max_objects={r['max_objects']}\nmax_depth={r['max_depth']}\n"
                        f"(octree {r['octree_speedup_time']:.1f}x)" for r in ratios], fontsize=8)
    ax.set_ylabel("octree + polygons / brute force + analytic spheres")
    ax.set_title("The paper's 54x, measured at the octree settings about 4.5x faster than brute force",
                 fontsize=10)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = [(sweep_task, (cfg, s, d)) for s in SCENES for d in cfg["max_depths"]]
    rows = run_task_rows(ex, tasks, desc="octree_strength: sweep")
    mark(rows)
    settings = [(m, d, "near 4.5x: " + "; ".join(f"{r['scene']} in {r['near_4_5x']}" for r in rows
                                                 if (r["max_objects"], r["max_depth"]) == (m, d) and r["near_4_5x"]))
                for m, d in pick_settings(rows, cfg["ratio_settings"])] + [(*DEFAULT, "the defaults")]
    ratios = run_tasks(ex, [(ratio_task, (cfg, m, d, why)) for m, d, why in settings], desc="octree_strength: 54x")
    plot_sweep(rows, out_dir / f"{NAME}.png")
    if ratios:
        plot_ratio(ratios, out_dir / f"{NAME}_ratio.png")
    default = {r["scene"]: r for r in rows if (r["max_objects"], r["max_depth"]) == DEFAULT}
    caveat = short_sample_caveat([r["sample_s"] for r in rows] + [r["sample_s"] for r in ratios])
    weak = [r for r in ratios if r["setting"].startswith("near")]
    if weak:
        r0 = weak[0]
        headline = (f"with an octree about as weak as the paper's (max_objects={r0['max_objects']}, "
                    f"max_depth={r0['max_depth']}: {r0['octree_speedup_tests']:.1f}x fewer tests and "
                    f"{r0['octree_speedup_time']:.1f}x less time than brute force on the six polygon spheres), "
                    f"octree + {r0['polygons']} polygons / brute force + 6 analytic spheres = "
                    f"{r0['ratio_time']:.0f}x in time ({r0['ratio_lo']:.0f}..{r0['ratio_hi']:.0f}) and "
                    f"{r0['ratio_tests']:.0f}x in tests, measured (paper: {PAPER_RATIO:.0f}x){caveat}")
    else:
        headline = f"no setting swept is within {BAND}x of the paper's 4.5x; the 54x was not measured{caveat}"
    if default:
        headline += (f"; at the defaults {DEFAULT} the octree is " + ", ".join(
            f"{r['speedup_time']:.0f}x faster ({s})" for s, r in default.items())
            + f" and the ratio {ratios[-1]['ratio_time']:.0f}x")
    text = f"""
Scenes: the paper scene (tracer.shapes.paper_scene, each shape about {cfg['tessellate']} triangles)
and the six spheres of experiments/scenes/six_spheres.toml, each a mesh of about
{cfg['tessellate']} triangles (flat); max_objects=N is the scene's primitive count (the root never
splits: one leaf, brute force plus the octree's overhead). Renders: {cfg['width']}x{cfg['height']},
1 spp, Whitted to depth {cfg['ray_depth']}, one thread. {TIMING_NOTE} `speedup_time` is the median
over {cfg['repeats']} interleaved rounds of brute force's time / the octree's in that round (every
setting of one scene and max_depth and brute force in one task, a configuration faster than
{cfg['min_time']} s rendering several times per sample); `speedup_lo`..`speedup_hi` the lowest and
highest round; `sample_s` the shortest timed sample. `speedup_tests` = brute force's primitive tests
/ the octree's over the whole render (deterministic; the speedup on a machine where intersection
tests dominate, as in 1989). `cells_visited_per_ray`: leaf octants entered per ray.
`near_4_5x` names the measures in which a setting is within {BAND}x of the paper's 4.5x.

Every setting's hits were checked against brute force on {cfg['check_rays']} of its render's rays
(`hit_disagreements`) and its image against brute force's (`wrong_pixels`).

The section-3 ratio (second table) is measured at the {len(weak)} marked settings closest to 4.5x and
at the octree's defaults {DEFAULT}:
the six spheres as {cfg['tessellate']}-triangle meshes under the octree at that setting against the
six analytic spheres under brute force, rendered side by side in one task; `ratio_time` is the
median of the rounds' ratios (`ratio_lo`..`ratio_hi` the spread), `ratio_tests` the ratio of
primitive tests (a sphere test and a triangle test counted alike, as the paper's argument does).
The octree's own speedup on those polygons is measured again in the same task.

![sweep](octree_strength.png)
![ratio](octree_strength_ratio.png)
"""
    cols = ["scene", "primitives", "max_objects", "max_depth", "leaves", "build_s", "prims_tested_per_ray",
            "cells_visited_per_ray", "speedup_tests", "render_s", "speedup_time", "speedup_lo", "speedup_hi",
            "sample_s", "near_4_5x", "hit_disagreements", "wrong_pixels"]
    rcols = ["setting", "max_objects", "max_depth", "polygons", "octree_speedup_time", "octree_speedup_tests",
             "ratio_time", "ratio_lo", "ratio_hi", "ratio_tests", "paper_ratio", "octree_s", "analytic_brute_s",
             "sample_s", "wrong_pixels_octree"]
    params = dict(quick=quick, **cfg, band=BAND)
    write_results(NAME, "Octree strength: the paper's 4.5x octree and the 54x measured with it", params,
                  [("Octree settings against brute force", rows, cols),
                   ("The section-3 ratio measured at the settings near 4.5x and at the defaults", ratios, rcols)],
                  text=text, out_dir=out_dir, headline=headline)
