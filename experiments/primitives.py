"""The paper's section 3 and its 54x: six spheres as analytic primitives against the same
spheres as about 400 polygons each (2400 in all), traced by brute force, the octree and the
others; then image quality against Mitsuba 3's render of the analytic spheres, a picture of
the faceting, and a sweep of polygons per sphere (about 20 to 20,000): render time against
image error.

    python -m experiments primitives [--quick]

The paper (section 3): "with the octree and polygons the estimated time is 3800 min; with the
canonical method and the spheres themselves as primitives, 70 min: about 54 times less".
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tracer as tr
from tracer.imageio import write_image

from .common import (TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, interleaved_medians,
                     log_axes, plot_pareto_series, primitive_count, progress, project, pyplot, ray_columns,
                     read_results_csv, reference_renderer, round_ratios, six_spheres, subset, whitted_rays,
                     with_plane, write_results, save_figure)

NAME = "primitives"
PAPER_MIN = {("polygons", "octree"): 3800.0, ("analytic", "brute"): 70.0}   # estimated minutes
PAPER_RATIO = 3800.0 / 70.0
ACCELS = ["brute", "octree", "bvh", "grid", "quadrant"]

QUICK = dict(tessellate=400, width=96, height=72, max_depth=5, repeats=5, min_time=0.2,
             check_rays=1500, quality_size=(160, 120), quality_spp=4,
             sweep=[20, 80, 400, 2000, 20000], sweep_accels=["bvh", "octree"], sweep_repeats=1,
             quality=True)
FULL = dict(tessellate=400, width=240, height=180, max_depth=5, repeats=5, min_time=0.3,
            check_rays=8000, quality_size=(320, 240), quality_spp=4,
            sweep=[20, 50, 100, 200, 400, 1000, 2000, 5000, 20000], sweep_accels=["bvh", "octree"],
            sweep_repeats=3, quality=True)


def timing_table(cfg):
    """Rows: (primitive kind, accelerator) -> render time and the ratios."""
    kinds = {"analytic": six_spheres(None), "polygons": six_spheres(cfg["tessellate"])}
    w, h, depth = cfg["width"], cfg["height"], cfg["max_depth"]
    rows, fns, first, images = [], {}, {}, {}
    for kind, (scene, camera, _) in progress(kinds.items(), desc="primitives: check, render", unit="scene"):
        O, D, _ = whitted_rays(scene, camera, w, h)
        pick = subset(len(O), cfg["check_rays"], seed=1)
        check = BruteCheck(scene, O[pick], D[pick])
        for accel in ACCELS:
            key = f"{kind}/{accel}"
            p = with_plane(accel, {}, camera)     # the quadrant scheme: the plane facing the camera
            disagree = check.label(accel, **p)
            build = scene.build(accel, **p)
            fns[key] = (lambda stats=None, s=scene, c=camera, a=accel, p=p:
                        tr.render(s, c, w, h, max_depth=depth, accel=a, stats=stats,
                                  threads=TIMING_THREADS, progress=False, **p))
            images[key], first[key], stats = first_render(fns[key])
            rc = ray_columns(stats)
            rows.append(dict(primitive=kind, accel=accel, plane=p.get("plane", ""),
                             primitives=primitive_count(scene),
                             build_s=build["time"], rays=rc["rays"],
                             prims_tested_per_ray=rc["prims_tested_per_ray"],
                             hit_disagreements=disagree))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc="primitives: timing",
                                min_time=cfg["min_time"], first=first)
    base = times["analytic/brute"]
    for r in rows:
        key = f"{r['primitive']}/{r['accel']}"
        r["render_s"] = times[key]
        r["wall_s"] = times.wall[key]
        r["time_over_brute_analytic"] = r["render_s"] / base
        same_kind = times[f"{r['primitive']}/brute"]
        r["speedup_over_brute_same_primitive"] = same_kind / r["render_s"]
        r["paper_minutes"] = PAPER_MIN.get((r["primitive"], r["accel"]), "")
        r["wrong_pixels_vs_brute"] = int(np.count_nonzero(
            np.any(np.abs(images[key] - images[f"{r['primitive']}/brute"]) > 1e-6, axis=-1)))
    t = {f"{r['primitive']}/{r['accel']}": r["render_s"] for r in rows}
    tests = {f"{r['primitive']}/{r['accel']}": r["prims_tested_per_ray"] * r["rays"] for r in rows}
    spread = round_ratios(times, "polygons/octree", "analytic/brute")
    ratios = [dict(comparison="octree + polygons / brute force + analytic spheres (the paper's 54x)",
                   ours=t["polygons/octree"] / t["analytic/brute"], paper=PAPER_RATIO,
                   lo=spread["lo"], hi=spread["hi"],
                   sample_s=min(times[k] * times.loops[k] for k in ("polygons/octree", "analytic/brute")),
                   ours_tests=tests["polygons/octree"] / tests["analytic/brute"]),
              dict(comparison="brute force: polygons / analytic", ours=t["polygons/brute"] / t["analytic/brute"],
                   paper=""),
              dict(comparison="octree: polygons / analytic", ours=t["polygons/octree"] / t["analytic/octree"],
                   paper=""),
              dict(comparison="bvh: polygons / analytic", ours=t["polygons/bvh"] / t["analytic/bvh"], paper=""),
              dict(comparison="bvh + polygons / brute force + analytic",
                   ours=t["polygons/bvh"] / t["analytic/brute"], paper=""),
              dict(comparison="brute force + polygons / octree + polygons (the octree's own speedup)",
                   ours=t["polygons/brute"] / t["polygons/octree"], paper=4.5,
                   ours_tests=tests["polygons/brute"] / tests["polygons/octree"]),
              dict(comparison="brute force: polygons / analytic, divided by the paper's 4.5x octree speedup "
                              "(the 54x predicted for an octree as fast as the paper's)",
                   ours=t["polygons/brute"] / t["analytic/brute"] / 4.5, paper=PAPER_RATIO)]
    return rows, ratios


def measured_weak_octree(out_dir):
    """The section-3 ratio octree_strength measured at the octree setting closest to the paper's
    4.5x (the first such row of that table), as a dict, or None when it has not been run."""
    rows = read_results_csv("octree_strength", out_dir) or []
    rows = [r for r in rows if r.get("section", "").startswith("The section-3 ratio")
            and r.get("setting", "").startswith("near")]
    return rows[0] if rows else None


def _crop_box(camera, w, h, center, radius):
    """Pixel box (r0, r1, c0, c1) around a sphere's image."""
    cx, cy = project(camera, w, h, center)
    _, ey = project(camera, w, h, np.asarray(center) + np.array([0.0, radius, 0.0]))
    half = max(4, int(1.35 * abs(cy - ey)))
    r0, c0 = max(0, int(cy) - half), max(0, int(cx) - half)
    return r0, min(h, int(cy) + half), c0, min(w, int(cx) + half)


def quality(cfg, out_dir):
    """Image error of each kind against Mitsuba's analytic render; the faceting figure; the
    sweep of polygons per sphere. Returns (quality rows, sweep rows, note)."""
    if not cfg["quality"]:
        return [], [], "Image quality not measured (quality=False)."
    refs, why = reference_renderer()
    if refs is None:
        return [], [], f"Image quality skipped: no Mitsuba reference ({why})."
    mitsuba, compare = refs
    qw, qh = cfg["quality_size"]
    spp, depth = cfg["quality_spp"], cfg["max_depth"]
    analytic, camera, _ = six_spheres(None)
    t0 = time.perf_counter()
    ref = mitsuba.render(analytic, camera, qw, qh, spp, depth)
    t_ref = time.perf_counter() - t0

    def ours(scene):
        return tr.render(scene, camera, qw, qh, spp=spp, max_depth=depth, min_weight=0.0,
                         progress=False)

    flat_scene = six_spheres(cfg["tessellate"])[0]
    per = len(flat_scene.geometries[1].faces)
    flat, smooth = f"{per} polygons per sphere, flat", f"{per} polygons per sphere, smooth normals"
    scenes = {"analytic": analytic, flat: flat_scene,
              smooth: six_spheres(cfg["tessellate"], smooth=True)[0]}
    rows, imgs = [], {}
    for kind, scene in scenes.items():
        imgs[kind] = ours(scene)
        m = compare.images(imgs[kind], ref)
        rows.append(dict(image=f"tracer, {kind}", primitives=primitive_count(scene),
                         de2000_mean=m["de2000_mean"], de2000_p99=m["de2000_p99"],
                         de2000_max=m["de2000_max"], pixels_over_1=m["n_over"], max_abs=m["max_abs"]))
    mesh_scene = scenes[flat]
    mref = mitsuba.render(mesh_scene, camera, qw, qh, spp, depth)
    m = compare.images(mref, ref)
    rows.append(dict(image=f"Mitsuba, {flat}",
                     primitives=primitive_count(mesh_scene), de2000_mean=m["de2000_mean"],
                     de2000_p99=m["de2000_p99"], de2000_max=m["de2000_max"],
                     pixels_over_1=m["n_over"], max_abs=m["max_abs"]))
    _faceting_figure(analytic, camera, qw, qh, ref, imgs, compare, flat, smooth, out_dir)

    # The sweep: polygons per sphere against time and error.
    sweep = []
    for n in progress(cfg["sweep"], desc="primitives: sweep", unit="level"):
        scene = six_spheres(n)[0]
        per_sphere = len(scene.geometries[1].faces) if scene.geometries[1].kind == "mesh" else 1
        O, D, _ = whitted_rays(scene, camera, 16, 12)
        check = BruteCheck(scene, O, D)
        img = ours(scene)
        m = compare.images(img, ref)
        fns = {a: (lambda a=a: tr.render(scene, camera, qw, qh, spp=spp, max_depth=depth, accel=a,
                                         threads=TIMING_THREADS, min_weight=0.0, progress=False))
               for a in cfg["sweep_accels"]}
        times = interleaved_medians(fns, repeats=cfg["sweep_repeats"], warmup=1, desc=f"{n} polygons")
        for a in cfg["sweep_accels"]:
            sweep.append(dict(polygons_per_sphere=per_sphere, primitives=primitive_count(scene),
                              accel=a, render_s=times[a], de2000_mean=m["de2000_mean"],
                              de2000_p99=m["de2000_p99"], pixels_over_1=m["n_over"],
                              hit_disagreements=check.label(a)))
    a_fns = {a: (lambda a=a: tr.render(analytic, camera, qw, qh, spp=spp, max_depth=depth, accel=a,
                                       threads=TIMING_THREADS, min_weight=0.0, progress=False))
             for a in ["brute"] + cfg["sweep_accels"]}
    a_times = interleaved_medians(a_fns, repeats=cfg["sweep_repeats"], warmup=1, desc="analytic")
    m = compare.images(imgs["analytic"], ref)
    O, D, _ = whitted_rays(analytic, camera, 16, 12)
    check = BruteCheck(analytic, O, D)
    for a, t in a_times.items():
        sweep.append(dict(polygons_per_sphere="analytic", primitives=primitive_count(analytic), accel=a,
                          render_s=t, de2000_mean=m["de2000_mean"], de2000_p99=m["de2000_p99"],
                          pixels_over_1=m["n_over"], hit_disagreements=check.label(a)))
    _sweep_figure(sweep, out_dir / f"{NAME}_sweep.png", cfg)
    note = (f"Mitsuba reference: {mitsuba.variant()}, {qw}x{qh}, {spp} spp, max_depth {depth}, "
            f"{t_ref:.1f} s (first call, JIT included).")
    return rows, sweep, note


def _faceting_figure(analytic, camera, w, h, ref, imgs, compare, flat, smooth, out_dir):
    plt = pyplot()
    # The blue diffuse sphere (front left) shows the facets' flat shading best.
    g = analytic.geometries[4]
    r0, r1, c0, c1 = _crop_box(camera, w, h, g.center, g.radius)
    panels = [("Mitsuba, analytic (reference)", compare.srgb8(ref)),
              ("tracer, analytic", compare.srgb8(imgs["analytic"])),
              (f"tracer, {flat}", compare.srgb8(imgs[flat])),
              (f"tracer, {smooth}", compare.srgb8(imgs[smooth]))]
    de = compare.delta_e_2000(imgs[flat], ref)
    fig, axes = plt.subplots(2, 5, figsize=(15, 6.4), gridspec_kw=dict(height_ratios=[1, 1]))
    for ax, (title, img) in zip(axes[0], panels):
        ax.imshow(img)
        ax.add_patch(plt.Rectangle((c0, r0), c1 - c0, r1 - r0, fill=False, ec="w", lw=1))
        ax.set_title(title, fontsize=8)
    im = axes[0][4].imshow(de, cmap="magma", vmin=0, vmax=10)
    axes[0][4].set_title("CIEDE2000: flat polygons vs reference", fontsize=8)
    fig.colorbar(im, ax=axes[0][4], fraction=0.046)
    for ax, (title, img) in zip(axes[1], panels):
        ax.imshow(img[r0:r1, c0:c1], interpolation="nearest")
        ax.set_title("crop: " + title, fontsize=8)
    axes[1][4].imshow(de[r0:r1, c0:c1], cmap="magma", vmin=0, vmax=10, interpolation="nearest")
    axes[1][4].set_title("crop: CIEDE2000", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Faceting: intensity jumps at the polygons' edges and vertices (paper, section 3)", fontsize=10)
    save_figure(fig, out_dir / f"{NAME}_faceting.png", dpi=100)
    write_image(out_dir / f"{NAME}_polygons.png", imgs[flat])
    write_image(out_dir / f"{NAME}_analytic.png", imgs["analytic"])


def _sweep_figure(sweep, path, cfg):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5))
    series = []
    for i, a in enumerate(cfg["sweep_accels"]):
        pts = [r for r in sweep if r["accel"] == a and r["polygons_per_sphere"] != "analytic"]
        series.append(([r["render_s"] for r in pts], [r["de2000_mean"] for r in pts],
                       [r["polygons_per_sphere"] for r in pts], f"C{i}", f"{a}, polygons"))
    plot_pareto_series(ax, series, front_label="Pareto front of the polygon renders")
    markers = {"brute": "*", "bvh": "P", "octree": "X"}
    for i, r in enumerate(r for r in sweep if r["polygons_per_sphere"] == "analytic"):
        ax.scatter([r["render_s"]], [r["de2000_mean"]], marker=markers.get(r["accel"], "D"), s=110,
                   color="k" if r["accel"] == "brute" else f"C{cfg['sweep_accels'].index(r['accel'])}",
                   edgecolors="k", label=f"{r['accel']}, analytic spheres", zorder=5)
    log_axes(ax)
    ax.set_xlabel("render time (CPU s, one thread)")
    ax.set_ylabel("CIEDE2000 mean against Mitsuba's analytic render")
    ax.set_title("Polygons per sphere (labels): render time against image error", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, ratios = timing_table(cfg)
    qrows, sweep, note = quality(cfg, out_dir)
    ours = ratios[0]["ours"]
    poly = next(r for r in rows if r["primitive"] == "polygons")
    weak = measured_weak_octree(out_dir)
    if weak:
        ratios.append(dict(comparison=f"the 54x measured with an octree as weak as the paper's (max_objects="
                                      f"{weak['max_objects']}, max_depth={weak['max_depth']}: "
                                      f"{float(weak['octree_speedup_time']):.1f}x over brute force), in time "
                                      f"(octree_strength.md)", ours=float(weak["ratio_time"]), paper=PAPER_RATIO))
        ratios.append(dict(comparison="the same, in primitive tests (octree_strength.md)",
                           ours=float(weak["ratio_tests"]), paper=PAPER_RATIO))
        weak_text = (f"{float(weak['ratio_time']):.0f}x in time and {float(weak['ratio_tests']):.0f}x in tests "
                     f"measured with an octree as weak as the paper's (octree_strength)")
    else:
        weak_text = (f"{ratios[6]['ours']:.0f}x predicted for an octree only 4.5x faster than brute force; "
                     f"octree_strength not run")
    headline = (f"octree + {poly['primitives'] - 2} polygons takes {ours:.1f}x the time of brute force "
                f"+ 6 analytic spheres (paper: 3800 min / 70 min = {PAPER_RATIO:.0f}x; {weak_text})")
    if qrows:
        headline += (f"; CIEDE2000 mean vs Mitsuba: analytic {qrows[0]['de2000_mean']:.3f}, "
                     f"polygons {qrows[1]['de2000_mean']:.2f}")
    poly = next(r for r in rows if r["primitive"] == "polygons")
    text = f"""
Scene: experiments/scenes/six_spheres.toml: six spheres of radius 0.55 (four diffuse, one
mirror, one glass) on a floor of two triangles, two point lights; *analytic* = the spheres as
spheres, *polygons* = each sphere a mesh of {(poly['primitives'] - 2) // 6} triangles, flat
shaded (the paper's "about 400 polygons" for a reasonable sphere; 2400 for the six). Timing
renders: {cfg['width']}x{cfg['height']}, 1 spp, max_depth={cfg['max_depth']}, the renderer's default
adaptive depth control (min_weight=1e-4), float64. {TIMING_NOTE} Medians of {cfg['repeats']}
interleaved rounds after an untimed render; every configuration's hits were first checked
against brute force on {cfg['check_rays']} of its render's rays (`hit_disagreements`), and its
image against brute force's (`wrong_pixels_vs_brute`).

In the second table `ours` is the ratio of times, `lo`..`hi` its lowest and highest
interleaved round, `sample_s` the shortest timed sample, `ours_tests` the same ratio in
primitive tests (deterministic: the ratio on a machine where intersection tests dominate).

The paper's times were *estimates* for its 1989 machine and scene (not stated); only their
ratio (54x) is comparable. Ours is much smaller because our octree is much faster than the
paper's: over 2400 polygons it tests a few dozen triangles per ray, {ratios[5]['ours']:.0f}x fewer
seconds than brute force where the paper's octree gained 4.5x. Brute force itself pays
{ratios[1]['ours']:.0f}x for the polygons; divided by the paper's 4.5x, that predicts
{ratios[6]['ours']:.0f}x. Measured, not predicted: {weak_text} (the last rows of the second
table; octree_strength.md sweeps the octree's max_objects and max_depth to find such settings).

Image quality: renders at {cfg['quality_size'][0]}x{cfg['quality_size'][1]}, {cfg['quality_spp']} spp,
max_depth={cfg['max_depth']},
min_weight=0 (the whole ray tree, as Mitsuba's Whitted integrator traces it), against
Mitsuba 3's render of the analytic spheres with the same sample positions. {note} The
sweep's renders are timed at those settings (bvh and octree, one thread), each scene's
accelerators first checked against brute force on the rays of a 16x12 render
(`hit_disagreements`).

![faceting](primitives_faceting.png)
![sweep](primitives_sweep.png)
"""
    cols = ["primitive", "accel", "plane", "primitives", "build_s", "rays", "prims_tested_per_ray", "render_s",
            "wall_s", "time_over_brute_analytic", "speedup_over_brute_same_primitive", "paper_minutes",
            "hit_disagreements", "wrong_pixels_vs_brute"]
    sections = [("Render time by primitive and accelerator", rows, cols),
                ("The paper's comparison and the others", ratios,
                 ["comparison", "ours", "lo", "hi", "sample_s", "ours_tests", "paper"])]
    if qrows:
        sections.append(("Image quality against Mitsuba's analytic render", qrows,
                         ["image", "primitives", "de2000_mean", "de2000_p99", "de2000_max",
                          "pixels_over_1", "max_abs"]))
        sections.append(("Polygons per sphere: render time against image error", sweep,
                         ["polygons_per_sphere", "primitives", "accel", "render_s", "de2000_mean",
                          "de2000_p99", "pixels_over_1", "hit_disagreements"]))
    params = dict(quick=quick, scene="experiments/scenes/six_spheres.toml", **cfg)
    write_results(NAME, "Analytic spheres against polygons (paper section 3, the 54x)", params, sections,
                  text=text, out_dir=out_dir, headline=headline)
