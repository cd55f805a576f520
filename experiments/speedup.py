"""The paper's Graph 1 and its 1.5x / 4.5x (section 2.3): the paper's kind of scene as polygons,
rendered Whitted-style by brute force (the paper's "canonical" method), the quadrant scheme,
the octree (both stop rules, both traversals), and beside them every other registered
accelerator (a uniform grid, a BVH, and any added one: common.configurations).

    python -m experiments speedup [--quick] [--workers N | --scheduler ADDR]

Each scheme's checks and build, part 1's interleaved renders and each size of part 2 are
tasks on the executor (common.run_tasks); times that are divided by each other are measured in
the same task.

Part 1 (results/speedup.md, speedup.png): one render per scheme at a stated resolution and
depth, with Havran-style columns (build, rays by type, primitives tested and cells visited per
ray, render time, speedup over brute force measured in the same run, hit disagreements with
brute force on a fixed subset of the render's rays, pixels that differ from brute force's
image). Part 2 (speedup_scaling.png): the same schemes on the same scene tessellated from
about 1e2 to 1e5 primitives, time per closest-hit query against N on log-log axes; brute
force and the quadrant scheme, whose cost grows with N, are timed on a subset of the rays.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import tracer as tr

from .common import (TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, config_label, configurations,
                     describe_scene, host, interleaved_medians, paper_scene, primitive_count, progress,
                     pyplot, quadrant_plane, ray_columns, run_tasks, save_figure, special, subset,
                     whitted_rays, with_plane, write_results, wrong_pixels)

NAME = "speedup"
PAPER = {"quadrant": 1.5, "octree": 4.5}      # section 2.3: "approximately 1.5 and 4.5 times"

# Part 1: every registered accelerator, with the parameters common.SPECIAL sweeps (the stop
# rules, the octree's traversals); part 2 leaves out the paper stop rule (it changes answers,
# not the growth with N) and times the accelerators SPECIAL marks linear on a ray subset.
def schemes():
    return configurations()


def scaling_schemes():
    return configurations(fixed={"stop_rule": "exact"})


QUICK = dict(tessellate=400, width=96, height=72, max_depth=5, repeats=5, check_rays=2000,
             scaling_n=[100, 1000, 10000, 100000], scaling_size=(48, 36),
             scaling_budget=2e7, scaling_repeats=5, scaling_check=300, min_time=0.2)
FULL = dict(tessellate=400, width=320, height=240, max_depth=5, repeats=5, check_rays=8000,
            scaling_n=[100, 300, 1000, 3000, 10000, 30000, 100000], scaling_size=(80, 60),
            scaling_budget=1e8, scaling_repeats=5, scaling_check=1000, min_time=0.3)


def _check_rays(cfg):
    """The paper scene, its camera and the brute-force check on a fixed subset of the first
    two ray generations of the render (the same in every task)."""
    scene, camera, label = paper_scene(cfg["tessellate"])
    O, D, _ = whitted_rays(scene, camera, cfg["width"], cfg["height"])
    pick = subset(len(O), cfg["check_rays"], seed=1)
    return scene, camera, label, BruteCheck(scene, O[pick], D[pick])


def scheme_task(cfg, accel, params):
    """Part 1, one scheme's deterministic columns: hits against brute force and the build."""
    scene, camera, _, check = _check_rays(cfg)
    p = with_plane(accel, params, camera)
    disagree = check.label(accel, **p)
    build = scene.build(accel, **p)
    return dict(scheme=config_label(accel, params), accel=accel, plane=p.get("plane", ""),
                stop_rule=params.get("stop_rule", ""),
                traversal=params.get("traversal", ""), primitives=primitive_count(scene),
                build_s=build["time"], nodes=int(build.get("nodes", 0)),
                leaves=int(build.get("leaves", 0)), memory_KB=build.get("memory", 0) / 1024,
                hit_disagreements=disagree)


def timing_task(cfg, configs):
    """Part 1, the renders of every scheme in one task (their times form the speedups): an
    untimed render each (the image and the ray counters), then interleaved timed rounds."""
    scene, camera, _ = paper_scene(cfg["tessellate"])
    w, h, depth = cfg["width"], cfg["height"], cfg["max_depth"]
    fns, images, first, counters = {}, {}, {}, {}
    for accel, params in progress(configs, desc="speedup: render", unit="scheme"):
        p = with_plane(accel, params, camera)
        name = config_label(accel, params)
        scene.build(accel, **p)                  # built before, so that no timing includes it
        fns[name] = (lambda stats=None, a=accel, p=p: tr.render(
            scene, camera, w, h, max_depth=depth, accel=a, stats=stats, threads=TIMING_THREADS,
            progress=False, **p))
        images[name], first[name], stats = first_render(fns[name])
        counters[name] = ray_columns(stats)
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc="speedup: timing",
                                min_time=cfg["min_time"], first=first)
    return dict(cpu=dict(times), wall=times.wall, loops=times.loops, samples=times.samples, images=images,
                counters=counters, host=host())


def render_table(cfg, scheme_rows, timing):
    """Part 1: rows of the scheme table, from the schemes' tasks and the timing task."""
    t_brute = timing["cpu"][config_label("brute", {})]
    ref_img = timing["images"][config_label("brute", {})]
    rows = []
    for r in scheme_rows:
        name = r["scheme"]
        r = dict(r, **timing["counters"][name])
        r["hit_disagreements"] = r.pop("hit_disagreements")
        r["render_s"] = timing["cpu"][name]
        r["wall_s"] = timing["wall"][name]
        r["timed_renders"] = cfg["repeats"] * timing["loops"][name]
        r["speedup"] = t_brute / r["render_s"]
        # The spread: brute force's time / the scheme's, round by round (lowest and highest).
        per_round = np.asarray(timing["samples"][config_label("brute", {})]) / np.asarray(timing["samples"][name])
        r["speedup_lo"], r["speedup_hi"] = float(per_round.min()), float(per_round.max())
        r["sample_s"] = min(timing["cpu"][k] * timing["loops"][k] for k in (name, config_label("brute", {})))
        # The machine-independent twin: brute force's primitive tests / the scheme's.
        brute_c = timing["counters"][config_label("brute", {})]
        r["speedup_tests"] = (brute_c["prims_tested_per_ray"] * brute_c["rays"]
                              / max(r["prims_tested_per_ray"] * r["rays"], 1e-12))
        r["paper_speedup"] = PAPER.get(r["accel"], "")
        r["wrong_pixels"] = wrong_pixels(timing["images"][name], ref_img)
        r["host"] = timing["host"]
        rows.append(r)
    return rows


def scaling_task(cfg, n_target, configs):
    """Part 2 at one size: time per closest-hit query of every scheme (interleaved, in this one
    task: the speedups divide them), one row per scheme."""
    sw, sh = cfg["scaling_size"]
    probe, camera, _ = paper_scene(4)
    n_shapes = sum(1 for g in probe.geometries) - 1          # all but the floor
    per_shape = max(8, int(round((n_target - 2) / max(n_shapes, 1))))
    scene, camera, _ = paper_scene(per_shape)
    n = primitive_count(scene)
    O, D, _ = whitted_rays(scene, camera, sw, sh)
    pick = subset(len(O), cfg["scaling_check"], seed=2)
    check = BruteCheck(scene, O[pick], D[pick])
    n_sub = int(np.clip(cfg["scaling_budget"] / n, 200, len(O)))
    sub = subset(len(O), n_sub, seed=3)
    fns, meta = {}, {}
    for accel, params in configs:
        p = with_plane(accel, params, camera)
        name = config_label(accel, params)
        build = scene.build(accel, **p)
        o, d = (O[sub], D[sub]) if special(accel, "linear") else (O, D)
        fns[name] = (lambda a=accel, p=p, o=o, d=d:
                     scene.intersect(o, d, accel=a, threads=TIMING_THREADS, **p))
        meta[name] = dict(accel=accel, build_s=build["time"], rays_timed=len(o),
                          hit_disagreements=check.label(accel, **p))
    times = interleaved_medians(fns, repeats=cfg["scaling_repeats"], warmup=1,
                                desc=f"N={n}", min_time=cfg["min_time"])
    t_brute = times[config_label("brute", {})] / meta[config_label("brute", {})]["rays_timed"]
    rows = []
    for name, t in times.items():
        m = meta[name]
        per_ray = t / m["rays_timed"]
        rows.append(dict(primitives=n, triangles_per_shape=per_shape, scheme=name,
                         accel=m["accel"], build_s=m["build_s"], rays=len(O),
                         rays_timed=m["rays_timed"], us_per_ray=per_ray * 1e6,
                         us_per_ray_lo=min(times.samples[name]) / m["rays_timed"] * 1e6,
                         us_per_ray_hi=max(times.samples[name]) / m["rays_timed"] * 1e6,
                         sample_s=t * times.loops[name],
                         speedup=t_brute / per_ray, hit_disagreements=m["hit_disagreements"],
                         host=host()))
    return rows


def tables(cfg, ex=None):
    """Both parts as tasks on the executor (None: in this process): one per scheme (hits,
    build), one timing task for part 1, one per size for part 2. Returns (rows, scaling rows,
    scene description, scene label, quadrant plane)."""
    configs, scaling = schemes(), scaling_schemes()
    tasks = ([(scheme_task, (cfg, a, p)) for a, p in configs] + [(timing_task, (cfg, configs))]
             + [(scaling_task, (cfg, n, scaling)) for n in cfg["scaling_n"]])
    out = run_tasks(ex, tasks, desc="speedup")
    k = len(configs)
    rows = render_table(cfg, out[:k], out[k])
    scale = [r for part in out[k + 1:] for r in part]
    scene, camera, label = paper_scene(cfg["tessellate"])
    return rows, scale, describe_scene(scene), label, quadrant_plane(camera)


def slopes(rows) -> dict:
    """Exponent a of time per ray ~ N^a, fitted on log-log axes, per scheme."""
    out = {}
    for name in dict.fromkeys(r["scheme"] for r in rows):
        pts = [(r["primitives"], r["us_per_ray"]) for r in rows if r["scheme"] == name]
        if len(pts) >= 2:
            x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            out[name] = float(np.polyfit(x, y, 1)[0])
    return out


def crossover(rows, accel_name: str, target: float) -> float | None:
    """N at which the scheme's speedup over brute force equals target (log-log interpolation
    between measured points), None when it never crosses within the measured range."""
    pts = sorted((r["primitives"], r["speedup"]) for r in rows if r["scheme"] == accel_name)
    for (n0, s0), (n1, s1) in zip(pts, pts[1:]):
        if (s0 - target) * (s1 - target) <= 0 and s0 != s1:
            f = (np.log(target) - np.log(s0)) / (np.log(s1) - np.log(s0))
            return float(np.exp(np.log(n0) + f * (np.log(n1) - np.log(n0))))
    return None


def plot_bars(rows, path, cfg):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.6))
    names = [r["scheme"] for r in rows]
    times = [r["render_s"] for r in rows]
    colors = ["0.35" if r["accel"] == "brute" else "C1" if r["accel"] == "quadrant" else
              "C0" if r["accel"] == "octree" else "C2" for r in rows]
    x = np.arange(len(rows))
    ax.bar(x, times, color=colors)
    for xi, r in zip(x, rows):
        ax.annotate(f"{r['speedup']:.1f}x", (xi, r["render_s"]), ha="center", va="bottom", fontsize=8)
    t_brute = rows[0]["render_s"]
    for accel, s in PAPER.items():
        ax.axhline(t_brute / s, color="C1" if accel == "quadrant" else "C0", ls="--", lw=1)
        ax.annotate(f"paper: {accel} {s}x faster than brute force", (len(rows) - 0.5, t_brute / s),
                    ha="right", va="bottom", fontsize=8, color="C1" if accel == "quadrant" else "C0")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("render time (CPU s, one thread, log scale)")
    ax.set_title(f"Graph 1 again: {rows[0]['primitives']} polygons, {cfg['width']}x{cfg['height']}, "
                 f"depth {cfg['max_depth']} (labels: speedup over brute force)", fontsize=10)
    save_figure(fig, path)


def plot_scaling(rows, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.8))
    k = slopes(rows)
    for i, name in enumerate(dict.fromkeys(r["scheme"] for r in rows)):
        pts = [r for r in rows if r["scheme"] == name]
        sub = " (ray subset)" if special(pts[0]["accel"], "linear") else ""
        ax.loglog([r["primitives"] for r in pts], [r["us_per_ray"] for r in pts], "o-",
                  color=f"C{i}", label=f"{name}{sub}: ~N^{k.get(name, float('nan')):.2f}")
    ax.set_xlabel("primitives N (triangles)")
    ax.set_ylabel("time per closest-hit query (us, one thread)")
    ax.set_title("Scaling with the number of primitives", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, scale, scene_text, label, plane = tables(cfg, ex)
    plot_bars(rows, out_dir / f"{NAME}.png", cfg)
    plot_scaling(scale, out_dir / f"{NAME}_scaling.png")

    by = {r["scheme"]: r for r in rows}
    q = by[config_label("quadrant", {"stop_rule": "exact"})]
    o = by[config_label("octree", {"stop_rule": "exact", "traversal": "graph"})]
    b = by[config_label("bvh", {})]
    k = slopes(scale)
    oct_name = config_label("octree", {"stop_rule": "exact", "traversal": "graph"})
    quad_name = config_label("quadrant", {"stop_rule": "exact"})
    n_oct = crossover(scale, oct_name, PAPER["octree"])
    n_quad = crossover(scale, quad_name, PAPER["quadrant"])
    headline = (f"quadrant {q['speedup']:.2f}x and octree {o['speedup']:.1f}x faster than brute force "
                f"(paper: 1.5x and 4.5x), BVH {b['speedup']:.0f}x, on {q['primitives']} polygons; "
                f"brute force time per ray ~ N^{k.get(config_label('brute', {}), float('nan')):.2f}")
    linear = sorted({r["accel"] for r in scale if special(r["accel"], "linear")})
    fmt_n = (lambda v: f"N ~ {v:.0f}" if v else "not within the measured range")
    text = f"""
Scene: {label}: {scene_text}. Render: {cfg['width']}x{cfg['height']} pixels, 1 sample per
pixel, Whitted with max_depth={cfg['max_depth']} (and the renderer's default adaptive depth
control min_weight=1e-4, which prunes specular branches whose weight falls below it; the
`pruned` count is in the CSV), float64. {TIMING_NOTE} Render times are medians of
{cfg['repeats']} interleaved rounds (every scheme in turn in each round; a scheme faster than
{cfg['min_time']} s renders several times per round, `timed_renders` in all) after an untimed
render that also gave the ray counts; speedup = brute force's median / the scheme's, in the
same run (`speedup_lo`..`speedup_hi`: the lowest and highest round's ratio; `sample_s`: the
shortest timed sample); `speedup_tests` = brute force's primitive tests / the scheme's (the
machine-independent twin); `wall_s` is the wall-clock median.
Build times are apart (not in render_s). The quadrant scheme projects on the
`{plane}` plane (the one facing the camera).

Checks: `hit_disagreements` = rays of a fixed random subset of the render's first two ray
generations (camera rays, shadow rays toward each light, mirror reflections from every hit;
{cfg['check_rays']} rays) whose closest hit differs from brute force's; `wrong_pixels` =
pixels of the image that differ from brute force's image by more than 1e-6. Both are zero for
every correct scheme; the paper's stop rule may make them non-zero.

Per-ray counters (`*_per_ray`) are totals over all rays of the render (shadow rays are
any-hit queries) divided by the number of rays. For the octree `cells` are leaf octants and
`nodes` every octant entered; for the quadrant scheme cells are quadrants.

The paper's speedups (1.5x, 4.5x) were for scenes, a resolution and a machine it does not
state. Scaling (below, and speedup_scaling.png) shows how the ratio depends on N: the octree
(graph walk) is {PAPER['octree']}x faster than brute force at {fmt_n(n_oct)}, the quadrant scheme
{PAPER['quadrant']}x at {fmt_n(n_quad)}.

Scaling: the same scene with each shape tessellated more finely; rays = the first two
generations of a {cfg['scaling_size'][0]}x{cfg['scaling_size'][1]} render, traced as closest-hit
queries on one thread; times (CPU) are medians of {cfg['scaling_repeats']} interleaved rounds after a
warm-up. {' and '.join(linear)} run a fixed random subset of the rays
(`rays_timed`, about {cfg['scaling_budget']:.0e} ray-primitive tests), the others all of them.
Fitted exponents (time per ray ~ N^a): {', '.join(f'{n}: {a:.2f}' for n, a in k.items())}.

![Graph 1](speedup.png)
![scaling](speedup_scaling.png)
"""
    cols = ["scheme", "plane", "primitives", "build_s", "nodes", "leaves", "memory_KB", "primary", "shadow",
            "reflected", "refracted", "prims_tested_per_ray", "cells_visited_per_ray",
            "nodes_visited_per_ray", "render_s", "wall_s", "timed_renders", "speedup", "speedup_lo", "speedup_hi",
            "sample_s", "speedup_tests", "paper_speedup",
            "hit_disagreements", "wrong_pixels", "host"]
    scale_cols = ["primitives", "scheme", "build_s", "rays", "rays_timed", "us_per_ray", "us_per_ray_lo",
                  "us_per_ray_hi", "sample_s", "speedup",
                  "hit_disagreements", "host"]
    params = dict(quick=quick, scene=label, **{k: v for k, v in cfg.items()})
    write_results(NAME, "Speedup of the paper's schemes over brute force (paper 2.3, Graph 1)", params,
                  [("Schemes on the paper's scene as polygons", rows, cols),
                   ("Scaling with the number of primitives", scale, scale_cols)],
                  text=text, out_dir=out_dir, headline=headline)
