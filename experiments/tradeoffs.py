"""What a user trades for speed, each as a table and plots with the Pareto fronts marked, error
against time and against a deterministic cost (rays traced, primitive tests per ray):
float32 against float64; the octree's max_objects and max_depth; the paper's stop rule against
the exact one; the tessellation level; samples per pixel; and the ray tree's depth with the
renderer's adaptive depth control (min_weight).

    python -m experiments tradeoffs [--quick] [--workers N | --scheduler ADDR]

float32 against float64 covers every registered accelerator (common.configurations); the stop
rule every one that has one. Each part is a task on the executor (common.run_tasks).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, TIMING_NOTE, TIMING_THREADS, BruteCheck, analytic_scene, config,
                     configurations, host, image_error, interleaved_medians, log_axes, paper_scene,
                     plot_pareto_series, primitive_count, progress, pyplot, ray_columns, round_ratios, run_tasks,
                     save_figure, six_spheres, special, subset, whitted_rays, with_plane, write_results,
                     wrong_pixels)

NAME = "tradeoffs"
QUICK = dict(tessellate=400, ray_size=(64, 48), repeats=3, min_time=0.05, check_rays=1000,
             brute_rays=1000,
             max_objects=[1, 4, 8, 16, 64], max_depths=[4, 6, 8, 10],
             stop_max_objects=[1, 8, 32], render_size=(80, 60), stop_min_time=0.05, stop_repeats=7,
             tess_levels=[20, 100, 400, 2000, 10000], image_size=(96, 72), image_spp=4,
             spp=[1, 4, 9, 16, 25], spp_reference=144, depths=[1, 2, 3, 5, 8],
             min_weights=[0.0, 1e-4, 1e-2, 0.1], depth_reference=16)
FULL = dict(tessellate=400, ray_size=(160, 120), repeats=5, min_time=0.2, check_rays=4000,
            brute_rays=4000,
            max_objects=[1, 2, 4, 8, 16, 32, 64, 128], max_depths=[3, 4, 6, 8, 10, 12, 14],
            stop_max_objects=[1, 2, 8, 32, 128], render_size=(160, 120), stop_min_time=0.15, stop_repeats=9,
            tess_levels=[20, 50, 100, 200, 400, 1000, 2000, 5000, 20000], image_size=(200, 150),
            image_spp=4, spp=[1, 4, 9, 16, 25, 36, 64], spp_reference=400,
            depths=[1, 2, 3, 4, 5, 6, 8, 10], min_weights=[0.0, 1e-4, 1e-3, 1e-2, 0.1, 0.3],
            depth_reference=20)


def _hosted(rows):
    """The rows, each naming the machine it was timed on."""
    for r in rows:
        r["host"] = host()
    return rows


def _render(scene, camera, size, **kw):
    return tr.render(scene, camera, size[0], size[1], threads=TIMING_THREADS, progress=False, **kw)


COSTS = ("rays", "prims_tested_per_ray", "nodes_visited_per_ray", "cells_visited_per_ray")


def _costs(stats) -> dict:
    """The deterministic cost of a render (its stats): rays traced and the traversal counters
    per ray (ray_columns)."""
    return {k: v for k, v in ray_columns(stats).items() if k in COSTS}


def _query_costs(hits) -> dict:
    """The traversal counters per ray of a closest-hit query run with stats=True."""
    return {f"{k}_per_ray": float(getattr(hits, k).mean()) if len(hits.t) else 0.0
            for k in ("prims_tested", "nodes_visited", "cells_visited")}


# ---- float32 against float64 ----------------------------------------------------------------
def precision(cfg):
    """Query time and hit error of each accelerator in both precisions, against Embree (same
    float32 triangles and rays) and against float64 brute force."""
    from reference import compare, embree
    from reference.check import probe_rays
    base, camera, label = paper_scene(cfg["tessellate"])
    scene, _ = embree.triangle_scene(base)          # float32-rounded vertices: what Embree sees
    # The validation's rays (float32-rounded): camera rays, rays leaving hit points (offset by
    # 1e-4 of the scene, so that neither precision's offset rule is favoured), rays inside the
    # scene's box and rays aimed at triangle edges and vertices.
    w, h = cfg["ray_size"]
    O, D, _ = probe_rays(scene, camera, w, h, n_secondary=2 * w * h, seed=0)
    ref_embree = embree.intersect(scene, O, D)
    sub = subset(len(O), cfg["brute_rays"], seed=4)
    ref64 = scene.intersect(O, D, accel="brute", precision="float64")
    rows, fns = [], {}
    accels = [(a, with_plane(a, p, camera)) for a, p in configurations(sweep=False)]
    for accel, params in accels:
        for prec in ("float32", "float64"):
            linear = special(accel, "linear")
            o, d = (O[sub], D[sub]) if linear else (O, D)
            got = scene.intersect(o, d, accel=accel, precision=prec, stats=True, **params)
            idx = sub if linear else slice(None)
            e = compare.hits(got, _take(ref_embree, idx), o, d, scene=scene)
            f = compare.hits(got, _take(ref64, idx), o, d, scene=scene)
            same = (got.geom_id == ref64.geom_id[idx]) & (got.prim_id == ref64.prim_id[idx]) & (got.geom_id >= 0)
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.abs(got.t[same] - ref64.t[idx][same]) / ref64.t[idx][same]
            rel = rel[np.isfinite(rel)]
            key = f"{accel} {prec}"
            fns[key] = (lambda a=accel, p=prec, o=o, d=d, kw=params:
                        scene.intersect(o, d, accel=a, precision=p, threads=TIMING_THREADS, **kw))
            rows.append(dict(accel=accel, plane=params.get("plane", ""), precision=prec, rays=len(o),
                             vs_embree_hit_miss=e["hit_miss"], vs_embree_prim=e["prim"],
                             vs_embree_ties=e["hit_miss_ties"] + e["prim_ties"],
                             vs_embree_t_err_max=e["t_err_max"],
                             vs_float64_hit_miss=f["hit_miss"], vs_float64_prim=f["prim"],
                             vs_float64_ties=f["hit_miss_ties"] + f["prim_ties"],
                             vs_float64_t_rel_median=float(np.median(rel)) if len(rel) else 0.0,
                             vs_float64_t_rel_max=float(rel.max()) if len(rel) else 0.0,
                             **_query_costs(got)))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc="tradeoffs: precision",
                                min_time=cfg["min_time"])
    for r in rows:
        r["us_per_ray"] = times[f"{r['accel']} {r['precision']}"] / r["rays"] * 1e6
    for accel, _ in accels:
        t32 = next(r for r in rows if r["accel"] == accel and r["precision"] == "float32")["us_per_ray"]
        t64 = next(r for r in rows if r["accel"] == accel and r["precision"] == "float64")["us_per_ray"]
        for r in rows:
            if r["accel"] == accel:
                r["float64_over_float32_time"] = t64 / t32
    # Whole renders in both precisions: time and the image difference.
    imgs, rfns, costs = {}, {}, {}
    for prec in ("float32", "float64"):
        st = {}
        imgs[prec] = _render(base, camera, cfg["render_size"], precision=prec, stats=st)
        costs[prec] = _costs(st)
        rfns[prec] = (lambda p=prec: _render(base, camera, cfg["render_size"], precision=p))
    rt = interleaved_medians(rfns, repeats=cfg["repeats"], warmup=0, desc="tradeoffs: precision renders",
                             min_time=cfg["min_time"])
    err = image_error(imgs["float32"], imgs["float64"])
    render_rows = [dict(precision=p, render_s=rt[p], wrong_pixels_vs_float64=wrong_pixels(imgs[p], imgs["float64"]),
                        de2000_mean_vs_float64=err["de2000_mean"] if p == "float32" else 0.0,
                        de2000_p99_vs_float64=err["de2000_p99"] if p == "float32" else 0.0,
                        **costs[p])
                   for p in ("float32", "float64")]
    return _hosted(rows), _hosted(render_rows), label


def precision_task(cfg):
    """precision(cfg) and "", or empty tables and the reason when the reference extra
    (Embree) is missing."""
    try:
        return (*precision(cfg), "")
    except ImportError as exc:
        return [], [], "", str(exc)


def _take(h, idx):
    class H:
        pass
    out = H()
    for k in ("t", "geom_id", "prim_id", "u", "v", "ng"):
        setattr(out, k, getattr(h, k)[idx])
    return out


def plot_precision(rows, path):
    """Error against time per query (top) and against primitive tests per ray (bottom, the
    deterministic cost), both precisions, each panel with its Pareto front."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.6))
    for col, key, ylabel, floor in (
            (0, "vs_embree_t_err_max", "largest hit-point error against Embree\n"
             "(across the surface, relative to the coordinates)", 1e-17),
            (1, "vs_float64_t_rel_max", "largest relative t error against float64 brute force\n"
             "(rays hitting the same triangle; float64 rows: 0, drawn at 1e-16)", 1e-16)):
        for ax, xkey, xlabel in ((axes[0][col], "us_per_ray", "time per closest-hit query (us, one thread)"),
                                 (axes[1][col], "prims_tested_per_ray", "primitive tests per ray")):
            series = []
            for i, prec in enumerate(("float32", "float64")):
                pts = [r for r in rows if r["precision"] == prec]
                series.append(([r[xkey] for r in pts], [max(r[key], floor) for r in pts],
                               [r["accel"] for r in pts], f"C{i}", prec))
            plot_pareto_series(ax, series)
            log_axes(ax)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    axes[0][0].set_title("against Embree (float32 itself: it bounds the error from below)", fontsize=9)
    axes[0][1].set_title("against the tracer's float64", fontsize=9)
    fig.suptitle("float32 against float64: error against time (top) and against tests per ray "
                 "(bottom); ringed: Pareto front", fontsize=10)
    save_figure(fig, path)


# ---- octree max_objects and max_depth ---------------------------------------------------------
def octree_params(cfg):
    scene, camera, _ = paper_scene(cfg["tessellate"])
    O, D, _ = whitted_rays(scene, camera, *cfg["ray_size"])
    pick = subset(len(O), cfg["check_rays"], seed=5)
    check = BruteCheck(scene, O[pick], D[pick])
    rows, fns = [], {}
    combos = [(m, d) for d in cfg["max_depths"] for m in cfg["max_objects"]]
    for m, d in progress(combos, desc="tradeoffs: octree builds", unit="tree"):
        builds = [scene.build("octree", max_objects=m, max_depth=d) for _ in range(3)]
        st = builds[-1]
        h = scene.intersect(O, D, accel="octree", max_objects=m, max_depth=d, stats=True)
        key = f"{m}/{d}"
        fns[key] = (lambda m=m, d=d: scene.intersect(O, D, accel="octree", max_objects=m, max_depth=d,
                                                     threads=TIMING_THREADS))
        rows.append(dict(max_objects=m, max_depth=d, build_s=float(np.median([b["time"] for b in builds])),
                         memory_KB=st["memory"] / 1024, nodes=int(st["nodes"]), leaves=int(st["leaves"]),
                         deepest_leaf=int(st["max_depth"]), refs_per_object=st["refs"] / primitive_count(scene),
                         splits_rejected=int(st.get("splits_rejected", 0)),
                         budget_exhausted=int(st.get("budget_exhausted", 0)),
                         prims_tested_per_ray=float(h.prims_tested.mean()),
                         cells_visited_per_ray=float(h.cells_visited.mean()),
                         hit_disagreements=check.label("octree", max_objects=m, max_depth=d)))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc="tradeoffs: octree queries",
                                min_time=cfg["min_time"])
    for r in rows:
        r["us_per_ray"] = times[f"{r['max_objects']}/{r['max_depth']}"] / len(O) * 1e6
    return _hosted(rows), len(O), primitive_count(scene)


def plot_octree(rows, path):
    """Query time against memory and build time, and the deterministic primitive tests per
    ray against memory, each with its Pareto front."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8))
    depths = sorted(set(r["max_depth"] for r in rows))
    for ax, xkey, ykey, xlabel, ylabel in (
            (axes[0], "memory_KB", "us_per_ray", "memory (KB)", "time per closest-hit query (us)"),
            (axes[1], "build_s", "us_per_ray", "build time (s)", "time per closest-hit query (us)"),
            (axes[2], "memory_KB", "prims_tested_per_ray", "memory (KB)", "primitive tests per ray")):
        series = []
        for i, d in enumerate(depths):
            pts = [r for r in rows if r["max_depth"] == d]
            series.append(([r[xkey] for r in pts], [r[ykey] for r in pts],
                           [r["max_objects"] for r in pts], f"C{i}", f"max_depth={d}"))
        plot_pareto_series(ax, series)
        log_axes(ax)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Octree: max_objects (labels) and max_depth (colours); ringed: Pareto front", fontsize=10)
    save_figure(fig, path)


# ---- stop rule --------------------------------------------------------------------------------
STOP_SCENES = {"paper scene, polygons": lambda cfg: paper_scene(cfg["tessellate"])[:2],
               "six spheres, polygons": lambda cfg: six_spheres(cfg["tessellate"])[:2],
               "six spheres, analytic": lambda cfg: six_spheres(None)[:2]}


def stop_rule_scene(cfg, sname):
    """One scene of the stop-rule table: every registered accelerator with a stop rule (the
    octree at each of stop_max_objects), rendered under both rules, timed side by side."""
    scene, camera = STOP_SCENES[sname](cfg)
    configs = []
    for a in tr.accelerators():
        if "stop_rule" in tr.accelerator_params(a):
            configs += ([(a, dict(max_objects=m)) for m in cfg["stop_max_objects"]] if a == "octree"
                        else [(a, with_plane(a, {}, camera))])      # the quadrant: the plane facing the camera
    rows = []
    O, D, _ = whitted_rays(scene, camera, *cfg["ray_size"])
    check = BruteCheck(scene, O, D)
    fns, imgs, tests, per_ray = {}, {}, {}, {}
    for accel, p in configs:
        for rule in ("exact", "paper"):
            key = (accel, tuple(p.items()), rule)
            st = {}
            imgs[key] = _render(scene, camera, cfg["render_size"], accel=accel, stop_rule=rule, stats=st, **p)
            tests[key] = int(st["prims_tested"])
            per_ray[key] = _costs(st)
            fns[key] = (lambda a=accel, p=p, rule=rule:
                        _render(scene, camera, cfg["render_size"], accel=a, stop_rule=rule, **p))
    times = interleaved_medians(fns, repeats=cfg["stop_repeats"], warmup=0, desc=sname,
                                min_time=cfg["stop_min_time"])
    for accel, p in configs:
        k = tuple(p.items())
        te, tp = times[(accel, k, "exact")], times[(accel, k, "paper")]
        r = round_ratios(times, (accel, k, "paper"), (accel, k, "exact"))
        lo, hi = 100 * (1 - r["hi"]), 100 * (1 - r["lo"])
        short = min(times[key] * times.loops[key] for key in ((accel, k, "exact"), (accel, k, "paper")))
        rows.append(dict(scene=sname, accel=accel, plane=p.get("plane", ""), max_objects=p.get("max_objects", ""),
                         exact_s=te, paper_s=tp, time_saved_pct=100 * (1 - r["median"]),
                         time_saved_lo=lo, time_saved_hi=hi, sample_s=short,
                         time_verdict=("not measured long enough" if short < MIN_SAMPLE_S else
                                       "not distinguishable" if lo <= 0 <= hi else
                                       "saves time" if lo > 0 else "costs time"),
                         tests_saved_pct=100 * (1 - tests[(accel, k, "paper")] / max(tests[(accel, k, "exact")], 1)),
                         rays_traced=per_ray[(accel, k, "exact")]["rays"],
                         exact_tests_per_ray=per_ray[(accel, k, "exact")]["prims_tested_per_ray"],
                         paper_tests_per_ray=per_ray[(accel, k, "paper")]["prims_tested_per_ray"],
                         wrong_rays=check.count(accel, stop_rule="paper", **p), rays=len(O),
                         wrong_pixels=wrong_pixels(imgs[(accel, k, "paper")], imgs[(accel, k, "exact")]),
                         pixels=cfg["render_size"][0] * cfg["render_size"][1],
                         exact_wrong_rays=check.count(accel, stop_rule="exact", **p), host=host()))
    return rows


def plot_stop(rows, path):
    """Per scene, one line per structure: its render time under the exact rule and under the
    paper's, joined, with the paper rule's wrong pixels written beside it (one row each, so
    that no label runs into another)."""
    plt = pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    n = max(sum(r["scene"] == s for r in rows) for s in scenes)
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 1.2 + 0.42 * n), squeeze=False)
    for ax, sname in zip(axes[0], scenes):
        pts = [r for r in rows if r["scene"] == sname]
        names = [f"{r['accel']}{' ' + str(r['max_objects']) if r['max_objects'] != '' else ''}" for r in pts]
        y = np.arange(len(pts))
        for yi, r in zip(y, pts):
            ax.plot([r["exact_s"], r["paper_s"]], [yi, yi], color="0.6", lw=1, zorder=1)
            ax.annotate(f"{r['wrong_pixels']} px wrong", (max(r["exact_s"], r["paper_s"]), yi),
                        textcoords="offset points", xytext=(6, -3), fontsize=7,
                        color="C3" if r["wrong_pixels"] else "0.3")
        ax.scatter([r["exact_s"] for r in pts], y, color="C0", s=22, zorder=3, label="stop_rule='exact'")
        ax.scatter([r["paper_s"] for r in pts], y, color="C3", s=22, zorder=3, label="stop_rule='paper'")
        ax.set_yticks(y)
        ax.set_yticklabels(names, fontsize=8)
        ax.set_ylim(len(pts) - 0.5, -0.5)
        log_axes(ax, y=False)
        lo, hi = ax.get_xlim()
        ax.set_xlim(lo, hi * (hi / lo) ** 0.35)          # room for the labels on the right
        log_axes(ax, y=False)
        ax.set_xlabel("render time (CPU s, one thread)")
        ax.set_title(sname, fontsize=9)
        ax.grid(True, axis="x", which="both", alpha=0.3)
    # One legend for all panels, below them, where no point is.
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=2, frameon=False)
    fig.suptitle("The paper's stop rule against the exact one: render time, and the pixels it gets wrong",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- tessellation, spp, depth ------------------------------------------------------------------
def _check(scene, camera):
    """Brute force's hits on the first two ray generations of a 16x12 render of the scene."""
    O, D, _ = whitted_rays(scene, camera, 16, 12)
    return BruteCheck(scene, O, D)


def tessellation(cfg):
    analytic, camera, label, tessellate = analytic_scene()
    size, spp = cfg["image_size"], cfg["image_spp"]
    ref = _render(analytic, camera, size, spp=spp, accel="bvh")
    rows = []
    fns_a = {a: (lambda a=a: _render(analytic, camera, size, spp=spp, accel=a)) for a in ("brute", "bvh", "octree")}
    ta = interleaved_medians(fns_a, repeats=cfg["repeats"], warmup=1, desc="analytic", min_time=cfg["min_time"])
    for a, t in ta.items():
        rows.append(dict(triangles_per_shape="analytic", primitives=primitive_count(analytic), accel=a,
                         render_s=t, **_render_costs(analytic, camera, size, spp=spp, accel=a),
                         de2000_mean=0.0, de2000_p99=0.0, rmse=0.0))
    check = _check(analytic, camera)
    for r in rows:
        r["hit_disagreements"] = check.label(r["accel"])
    for n in progress(cfg["tess_levels"], desc="tradeoffs: tessellation", unit="level"):
        scene = tessellate(n)
        check = _check(scene, camera)
        err = image_error(_render(scene, camera, size, spp=spp, accel="bvh"), ref)
        fns = {a: (lambda a=a: _render(scene, camera, size, spp=spp, accel=a)) for a in ("bvh", "octree")}
        t = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc=f"{n}/shape", min_time=cfg["min_time"])
        for a in ("bvh", "octree"):
            rows.append(dict(triangles_per_shape=n, primitives=primitive_count(scene), accel=a, render_s=t[a],
                             **_render_costs(scene, camera, size, spp=spp, accel=a),
                             de2000_mean=err["de2000_mean"], de2000_p99=err["de2000_p99"], rmse=err["rmse"],
                             hit_disagreements=check.label(a)))
    return _hosted(rows), label


def _render_costs(scene, camera, size, **kw) -> dict:
    st = {}
    _render(scene, camera, size, stats=st, **kw)
    return _costs(st)


def spp_sweep(cfg):
    scene, camera, label, _ = analytic_scene()
    size = cfg["image_size"]
    ref = _render(scene, camera, size, spp=cfg["spp_reference"], accel="bvh")
    fns = {s: (lambda s=s: _render(scene, camera, size, spp=s, accel="bvh")) for s in cfg["spp"]}
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc="tradeoffs: spp", min_time=cfg["min_time"])
    rows = []
    check = _check(scene, camera).label("bvh")
    for s in cfg["spp"]:
        st = {}
        err = image_error(_render(scene, camera, size, spp=s, accel="bvh", stats=st), ref)
        rows.append(dict(spp=s, render_s=times[s], **_costs(st), **err, hit_disagreements=check))
    return _hosted(rows), label


def depth_sweep(cfg):
    """max_depth and min_weight (adaptive depth control) against a deep, unpruned reference,
    on the six spheres (a mirror and a glass sphere make the ray tree branch)."""
    scene, camera, _ = six_spheres(None)
    size = cfg["image_size"]
    ref = _render(scene, camera, size, max_depth=cfg["depth_reference"], min_weight=0.0, accel="bvh")
    fns, stats = {}, {}
    for d in cfg["depths"]:
        for w in cfg["min_weights"]:
            fns[(d, w)] = (lambda d=d, w=w: _render(scene, camera, size, max_depth=d, min_weight=w, accel="bvh"))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc="tradeoffs: depth",
                                min_time=cfg["min_time"])
    rows = []
    check = _check(scene, camera).label("bvh")
    for (d, w), t in times.items():
        st = {}
        img = _render(scene, camera, size, max_depth=d, min_weight=w, accel="bvh", stats=st)
        rows.append(dict(max_depth=d, min_weight=w, render_s=t, **_costs(st), pruned=int(st.get("pruned", 0)),
                         **image_error(img, ref), hit_disagreements=check))
    return _hosted(rows)


def plot_images(sets, path):
    """Three panels of time against CIEDE2000 mean, each with its Pareto front."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.8))
    tess, spp, depth = sets
    series = []
    for i, a in enumerate(("bvh", "octree")):
        pts = [r for r in tess if r["accel"] == a and r["triangles_per_shape"] != "analytic"]
        series.append(([r["render_s"] for r in pts], [r["de2000_mean"] for r in pts],
                       [r["triangles_per_shape"] for r in pts], f"C{i}", f"{a}, triangles per shape"))
    plot_pareto_series(axes[0], series)
    for k, r in enumerate(r for r in tess if r["triangles_per_shape"] == "analytic"):
        axes[0].axvline(r["render_s"], color=f"C{k + 2}", ls=":", lw=1.2,
                        label=f"analytic, {r['accel']} (error 0)")
    axes[0].set_title("tessellation level (reference: the analytic render)", fontsize=9)
    plot_pareto_series(axes[1], [([r["render_s"] for r in spp], [r["de2000_mean"] for r in spp],
                                  [r["spp"] for r in spp], "C0", "spp")])
    axes[1].set_title("samples per pixel (reference: a high-spp render)", fontsize=9)
    by_weight = [[r for r in depth if r["min_weight"] == w] for w in sorted(set(r["min_weight"] for r in depth))]
    plot_pareto_series(axes[2], [([r["render_s"] for r in pts], [max(r["de2000_mean"], 1e-6) for r in pts], None,
                                  f"C{i}", f"min_weight={pts[0]['min_weight']:g}") for i, pts in enumerate(by_weight)])
    # The min_weight series nearly coincide at the same depth: each series writes its depth
    # labels on its own side of the points (right/left, above/below), so that none overlap; the
    # depths of one series that give the same image (pruning stopped the tree) in about the same
    # time (within 5 %) share one label.
    sides = [(5, 3, "left", "bottom"), (-5, -3, "right", "top"), (5, -3, "left", "top"), (-5, 3, "right", "bottom")]
    for i, pts in enumerate(by_weight):
        dx, dy, ha, va = sides[i % len(sides)]
        groups = []
        for r in pts:
            g = next((g for g in groups if g[0]["de2000_mean"] == r["de2000_mean"]
                      and abs(r["render_s"] / g[0]["render_s"] - 1) < 0.05), None)
            if g is None:
                groups.append([r])
            else:
                g.append(r)
        for group in groups:
            xy = (group[0]["render_s"], max(group[0]["de2000_mean"], 1e-6))
            axes[2].annotate(", ".join(str(r["max_depth"]) for r in group), xy, textcoords="offset points",
                             xytext=(dx, dy), ha=ha, va=va, fontsize=7, color=f"C{i}")
    axes[2].set_title("max_depth (labels) and min_weight (reference: depth 16+, no pruning)", fontsize=9)
    for ax in axes:
        log_axes(ax)
        ax.set_xlabel("render time (CPU s, one thread)")
        ax.set_ylabel("CIEDE2000 mean against the reference")
        ax.grid(True, which="both", alpha=0.3)
        # Below the axes, not over the points.
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    save_figure(fig, path)


def plot_images_cost(sets, path):
    """The three panels of plot_images on deterministic cost axes: CIEDE2000 mean against
    primitive tests per ray (tessellation) and against rays traced (spp, depth)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.8))
    tess, spp, depth = sets
    plot_pareto_series(axes[0], [
        ([r["prims_tested_per_ray"] for r in pts], [r["de2000_mean"] for r in pts],
         [r["triangles_per_shape"] for r in pts], f"C{i}", f"{a}, triangles per shape")
        for i, a in enumerate(("bvh", "octree"))
        for pts in [[r for r in tess if r["accel"] == a and r["triangles_per_shape"] != "analytic"]]])
    for k, r in enumerate(r for r in tess if r["triangles_per_shape"] == "analytic"):
        axes[0].axvline(r["prims_tested_per_ray"], color=f"C{k + 2}", ls=":", lw=1.2,
                        label=f"analytic, {r['accel']} (error 0)")
    axes[0].set_xlabel("primitive tests per ray (an analytic test costs more than a triangle's)")
    axes[0].set_title("tessellation level (front: the meshes)", fontsize=9)
    plot_pareto_series(axes[1], [([r["rays"] for r in spp], [r["de2000_mean"] for r in spp],
                                  [r["spp"] for r in spp], "C0", "spp")])
    axes[1].set_xlabel("rays traced")
    axes[1].set_title("samples per pixel", fontsize=9)
    weights = sorted(set(r["min_weight"] for r in depth))
    plot_pareto_series(axes[2], [
        ([r["rays"] for r in pts], [max(r["de2000_mean"], 1e-6) for r in pts],
         [r["max_depth"] for r in pts], f"C{i}", f"min_weight={w:g}")
        for i, w in enumerate(weights) for pts in [[r for r in depth if r["min_weight"] == w]]])
    axes[2].set_xlabel("rays traced")
    axes[2].set_title("max_depth (labels) and min_weight", fontsize=9)
    for ax in axes:
        log_axes(ax)
        ax.set_ylabel("CIEDE2000 mean against the reference")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.suptitle("Error against deterministic cost (the same renders as the time plot); ringed: "
                 "Pareto front", fontsize=10)
    save_figure(fig, path)


def plot_stop_tests(rows, path):
    """Per scene, wrong pixels against primitive tests per ray, every structure under both
    rules (the exact rule's points at 0 wrong pixels), with the Pareto front."""
    plt = pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4.4), squeeze=False)
    for ax, sname in zip(axes[0], scenes):
        pts = [r for r in rows if r["scene"] == sname]
        names = {}                       # coinciding points share one label
        for r in pts:
            key = (r["paper_tests_per_ray"], r["wrong_pixels"])
            name = f"{r['accel']}{' ' + str(r['max_objects']) if r['max_objects'] != '' else ''}"
            names[key] = f"{names[key]}, {name}" if key in names else name
        labels, seen = [], set()
        for r in pts:
            key = (r["paper_tests_per_ray"], r["wrong_pixels"])
            labels.append("" if key in seen else names[key])
            seen.add(key)
        plot_pareto_series(ax, [
            ([r["exact_tests_per_ray"] for r in pts], [0] * len(pts), None, "C0", "stop_rule='exact'"),
            ([r["paper_tests_per_ray"] for r in pts], [r["wrong_pixels"] for r in pts], labels, "C3",
             "stop_rule='paper'")])
        log_axes(ax, y=False)
        ax.set_yscale("symlog", linthresh=1)
        ax.set_ylim(-0.3, 3 * max(r["wrong_pixels"] for r in pts) + 3)
        ax.set_xlabel("primitive tests per ray")
        ax.set_ylabel("pixels that differ from the exact rule's image")
        ax.set_title(sname, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("The paper's stop rule: wrong pixels against the tests it saves (deterministic); "
                 "ringed: Pareto front", fontsize=10)
    save_figure(fig, path)


def _fronts(rows, y, **axes):
    """For each cost axis name=column, `pareto_<name>` = yes on the rows no other row beats on
    both that cost and y (both minimised)."""
    from .common import pareto_mask
    for name, x in axes.items():
        mask = pareto_mask([r[x] for r in rows], [r[y] for r in rows])
        for r, m in zip(rows, mask):
            r[f"pareto_{name}"] = "yes" if m else ""


def _stop_front(rows):
    """Per scene, the Pareto fronts of (time, wrong pixels) and (tests per ray, wrong pixels)
    over every structure under both rules: `pareto_time` and `pareto_tests` name the rules
    whose point is on them."""
    from .common import pareto_mask
    for sname in dict.fromkeys(r["scene"] for r in rows):
        pts = [r for r in rows if r["scene"] == sname]
        y = [0] * len(pts) + [r["wrong_pixels"] for r in pts]
        for name, exact, paper in (("time", "exact_s", "paper_s"),
                                   ("tests", "exact_tests_per_ray", "paper_tests_per_ray")):
            mask = pareto_mask([r[exact] for r in pts] + [r[paper] for r in pts], y)
            for i, r in enumerate(pts):
                r[f"pareto_{name}"] = " ".join(rule for rule, m in (("exact", mask[i]),
                                                                   ("paper", mask[len(pts) + i])) if m)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sections, notes = [], []
    # Each part a task (each scene of the stop rule its own); times compared in a table are
    # measured in the same task.
    tasks = ([(precision_task, (cfg,)), (octree_params, (cfg,))]
             + [(stop_rule_scene, (cfg, sname)) for sname in STOP_SCENES]
             + [(tessellation, (cfg,)), (spp_sweep, (cfg,)), (depth_sweep, (cfg,))])
    out = run_tasks(ex, tasks, desc="tradeoffs")
    (prec, prec_render, plabel, skipped), (octs, n_rays, n_prims) = out[0], out[1]
    stops = [r for part in out[2:2 + len(STOP_SCENES)] for r in part]
    (tess, tlabel), (spp, slabel), depth = out[2 + len(STOP_SCENES):]
    if skipped:
        notes.append(f"float32 against float64 skipped: {skipped}")
    if prec:
        _fronts(prec, "vs_embree_t_err_max", time="us_per_ray", tests="prims_tested_per_ray")
        _fronts(prec_render, "de2000_mean_vs_float64", time="render_s", tests="prims_tested_per_ray")
        plot_precision(prec, out_dir / f"{NAME}_precision.png")
        sections.append(("float32 against float64: queries", prec, list(prec[0])))
        sections.append(("float32 against float64: renders", prec_render, list(prec_render[0])))
    _fronts(octs, "memory_KB", time="us_per_ray", tests="prims_tested_per_ray")
    plot_octree(octs, out_dir / f"{NAME}_octree.png")
    sections.append(("Octree max_objects and max_depth", octs, list(octs[0])))
    _stop_front(stops)
    plot_stop(stops, out_dir / f"{NAME}_stop_rule.png")
    plot_stop_tests(stops, out_dir / f"{NAME}_stop_rule_tests.png")
    sections.append(("Stop rule: paper against exact", stops, list(stops[0])))
    _fronts(tess, "de2000_mean", time="render_s")
    meshes = [r for r in tess if r["triangles_per_shape"] != "analytic"]
    _fronts(meshes, "de2000_mean", tests="prims_tested_per_ray")
    for r in tess:
        r.setdefault("pareto_tests", "")     # the analytic rows: another kind of test
    _fronts(spp, "de2000_mean", time="render_s", rays="rays")
    _fronts(depth, "de2000_mean", time="render_s", rays="rays")
    plot_images((tess, spp, depth), out_dir / f"{NAME}_images.png")
    plot_images_cost((tess, spp, depth), out_dir / f"{NAME}_images_cost.png")
    sections += [("Tessellation level", tess, list(tess[0])), ("Samples per pixel", spp, list(spp[0])),
                 ("Depth of the ray tree and adaptive depth control (min_weight)", depth, list(depth[0]))]

    best_oct = min(octs, key=lambda r: r["us_per_ray"])
    default = next((r for r in octs if r["max_objects"] == 8 and r["max_depth"] == 10), None)
    saved = [r["time_saved_pct"] for r in stops]
    tests_saved = [r["tests_saved_pct"] for r in stops]
    decided = [r for r in stops if r["time_verdict"] in ("saves time", "costs time")]
    p32 = {r["accel"]: r for r in prec if r["precision"] == "float32"}
    headline = ""
    if p32:
        headline += f"float64 costs {p32['bvh']['float64_over_float32_time']:.2f}x float32 (BVH queries); "
    if default is None or default is best_oct:
        headline += (f"octree fastest at max_objects={best_oct['max_objects']}, "
                     f"max_depth={best_oct['max_depth']}{' (the defaults)' if default is best_oct else ''}; ")
    else:
        headline += (f"octree fastest at max_objects={best_oct['max_objects']}, max_depth={best_oct['max_depth']} "
                     f"({default['us_per_ray'] / best_oct['us_per_ray']:.2f}x faster than the defaults, "
                     f"{best_oct['memory_KB'] / default['memory_KB']:.1f}x their memory); ")
    headline += (f"the paper's stop rule saves {np.median(tests_saved):.0f}% of the primitive tests (median; "
                 f"{min(tests_saved):.0f}..{max(tests_saved):.0f}%) for up to "
                 f"{max(r['wrong_pixels'] for r in stops)} wrong pixels of {stops[0]['pixels']}; its time saving "
                 + (f"is decided in {len(decided)} of {len(stops)} rows (median there "
                    f"{np.median([r['time_saved_pct'] for r in decided]):.0f}%)" if decided else
                    f"is not distinguishable from noise in any row (median {np.median(saved):.0f}%)"))
    text = f"""
Every table gives each point's cost twice: its time, and a deterministic cost that does not
depend on the machine's load: `rays` (rays traced by the render's stats) and the traversal
counters per ray (`prims_tested_per_ray`, `nodes_visited_per_ray` for a BVH,
`cells_visited_per_ray` for an octree or grid). Each table marks a Pareto front on each cost
axis: `pareto_time` = yes where no other row is both faster and better, `pareto_tests` (or
`pareto_rays`) the same with tests per ray (or rays) as the cost; the plots ring the same
points, error against time beside error against the deterministic cost. A primitive test's
cost depends on the primitive (an analytic superellipsoid's root finder against a
triangle's edge tests): tests per ray compare like with like only among meshes.
{TIMING_NOTE} Medians of {cfg['repeats']} interleaved rounds
({cfg['stop_repeats']} for the stop rule, whose differences are small).

- **float32 against float64** ({plabel}; the scene's triangles rounded to float32 and the
  rays rounded to float32, so that
  Embree, which is float32 only, sees exactly what the tracer sees). `vs_embree_*`: hit/miss and
  primitive disagreements that are not ties on shared edges (reference.compare.hits), and the
  largest hit-point distance across the surface relative to the coordinates; `vs_float64_*`:
  the same against the tracer's float64 brute force, with the relative t error of rays that
  hit the same primitive. Rays: those of the validation (reference.check.probe_rays: camera
  rays, rays leaving hit points from 1e-4 of the scene's size off the surface, rays inside
  the scene's box, rays aimed at edges and vertices), not the renderer's own secondary rays,
  whose offset is sized for the precision that spawned them. Brute force runs
  {cfg['brute_rays']} of the rays. Then whole renders in
  both precisions ({cfg['render_size'][0]}x{cfg['render_size'][1]}): time and the image difference.
  [plot](tradeoffs_precision.png)
- **Octree max_objects and max_depth** ({n_prims} triangles, {n_rays} rays): build time (median
  of 3 builds), memory (the tracer's count: nodes and references), query time, tests and leaves
  per ray; every tree is checked against brute force on {cfg['check_rays']} rays.
  [plot](tradeoffs_octree.png)
- **Stop rule**: the same structure rendered ({cfg['render_size'][0]}x{cfg['render_size'][1]}) with
  stop_rule="exact" and "paper"; `wrong_rays` = rays of the render's first two generations whose
  hit differs from brute force's under the paper's rule, `wrong_pixels` = pixels that differ
  from the exact rule's image; `pareto_time` (`pareto_tests`) = the rules whose (time, wrong
  pixels) ((tests per ray, wrong pixels)) point is on the scene's Pareto front.
  `tests_saved_pct` (deterministic) is the share of primitive tests the paper's rule saves; `time_saved_pct` the time saved, median of the rounds, with its spread
  `time_saved_lo`..`time_saved_hi`; `time_verdict` says "not distinguishable" when the spread
  contains 0, "not measured long enough" when a sample lasted under 0.2 s. Savings of a few
  percent either way are this machine's noise: the
  octrees of 32 and 128 objects per leaf over the 8 analytic primitives are the same single
  leaf, and both rules do the same work there. `exact_tests_per_ray` and `paper_tests_per_ray`:
  primitive tests per ray of the render under each rule (deterministic), with `rays_traced` (the
  same under both rules up to the rays whose hits change). [plot](tradeoffs_stop_rule.png),
  [on tests per ray](tradeoffs_stop_rule_tests.png)
- **Tessellation level** ({tlabel}): each shape as a mesh of about N triangles, rendered
  ({cfg['image_size'][0]}x{cfg['image_size'][1]}, {cfg['image_spp']} spp) against the tracer's analytic render
  with the same samples (Mitsuba has no superellipsoids; primitives.md compares the spheres
  against Mitsuba); `pareto_tests` is the front of the meshes (an analytic shape's test is
  another, costlier, kind). Under the BVH the tests per ray hardly change with N: what a
  finer mesh costs is memory traffic and build, which the counters do not see and the time
  does. [plot](tradeoffs_images.png),
  [on tests per ray and rays](tradeoffs_images_cost.png)
- **Samples per pixel** ({slabel}): against a {cfg['spp_reference']}-spp render of the tracer.
- **Depth and min_weight**: the six spheres (a mirror and a glass sphere), max_depth and the
  adaptive depth control min_weight (a specular branch whose throughput falls below it is not
  traced; default 1e-4) against a max_depth={cfg['depth_reference']}, min_weight=0 render.
- The scenes of the last three are first checked against brute force on the first two ray
  generations of a 16x12 render (`hit_disagreements`).

{chr(10).join('- ' + n for n in notes)}

![precision](tradeoffs_precision.png)
![octree](tradeoffs_octree.png)
![stop rule](tradeoffs_stop_rule.png)
![stop rule on tests per ray](tradeoffs_stop_rule_tests.png)
![images](tradeoffs_images.png)
![images on tests per ray and rays](tradeoffs_images_cost.png)
"""
    params = dict(quick=quick, **cfg)
    write_results(NAME, "Trade-offs: what the user gives up for speed", params, sections,
                  text=text, out_dir=out_dir, headline=headline)
