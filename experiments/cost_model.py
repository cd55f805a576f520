"""A cost model of this machine's renders, fitted on the counters every render has, and what
the speedups would be on a machine where intersection tests dominate (as in 1989).

    python -m experiments cost_model [--quick] [--workers N | --scheduler ADDR]

Per accelerator: time = a * rays + sum over primitive kinds of b_kind * tests_kind + c * nodes,
with rays, primitive tests and nodes visited the render's own counters (tr.render stats). Each
scene holds primitives of one kind (triangles, spheres or superellipsoids), so its tests are
all of that kind. The coefficients are fitted by non-negative least squares on relative
errors, on two thirds of the configurations (scene x resolution), and the model is checked on
the third held out of the fit: the target is a prediction error under 10 %.

b_kind of brute force is the cost of one intersection test of that kind on this machine.
Beside every time speedup over brute force stands its machine-independent twin, the speedup in
primitive tests: on a machine where the tests dominate the time, it is the speedup.

One task per scene (common.run_tasks): every accelerator at both resolutions, interleaved.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, short_sample_caveat, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, host,
                     interleaved_medians, log_axes, paper_scene, primitive_count, pyplot, ray_columns,
                     run_tasks, save_figure, six_spheres, subset, whitted_rays, with_plane, write_results)

NAME = "cost_model"
KINDS = ("triangle", "sphere", "superellipsoid")
ACCELS = ("brute", "octree", "bvh", "grid", "quadrant")
TARGET = 0.10       # held-out prediction error the model should stay under


def _random_shapes(kind: str, n: int):
    """n random spheres or superellipsoids in a 4-unit cube, no floor (one kind only)."""
    rng = np.random.default_rng(n)
    scene = tr.Scene()
    r = 0.6 / n ** (1 / 3)
    for c in rng.uniform(-2, 2, (n, 3)):
        if kind == "sphere":
            scene.add_sphere(c, r * rng.uniform(0.5, 1.5))
        else:
            scene.add_superellipsoid(c, r * rng.uniform(0.5, 1.5, 3), e1=float(rng.uniform(0.3, 2.0)),
                                     e2=float(rng.uniform(0.3, 2.0)))
    scene.add_point_light((4, 6, 5), 110)
    return scene, tr.Camera((0, 1, 8), (0, 0, 0), (0, 1, 0), 40)


SCENES = {   # name -> (kind, builder)
    "paper scene, 50 triangles a shape": ("triangle", lambda: paper_scene(50)[:2]),
    "paper scene, 400 triangles a shape": ("triangle", lambda: paper_scene(400)[:2]),
    "six spheres, 100 polygons each": ("triangle", lambda: six_spheres(100)[:2]),
    "six spheres, 400 polygons each": ("triangle", lambda: six_spheres(400)[:2]),
    "30 spheres": ("sphere", lambda: _random_shapes("sphere", 30)),
    "300 spheres": ("sphere", lambda: _random_shapes("sphere", 300)),
    "20 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 20)),
    "100 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 100)),
}
QUICK = dict(scenes=["paper scene, 50 triangles a shape", "six spheres, 400 polygons each", "30 spheres",
                     "300 spheres", "20 superellipsoids", "100 superellipsoids"],
             sizes=[(24, 18), (40, 30)], max_depth=5, repeats=3, min_time=0.1, check_rays=300)
FULL = dict(scenes=list(SCENES), sizes=[(32, 24), (64, 48), (96, 72)], max_depth=5, repeats=5,
            min_time=MIN_SAMPLE_S, check_rays=1000)


def scene_task(cfg, name):
    """Every accelerator at every size on one scene: counters, the check against brute force,
    and interleaved timed renders. One row per (accelerator, size)."""
    kind, make = SCENES[name]
    scene, camera = make()
    O, D, _ = whitted_rays(scene, camera, *cfg["sizes"][-1])
    check = BruteCheck(scene, *(a[subset(len(O), cfg["check_rays"], seed=1)] for a in (O, D)))
    fns, first, meta = {}, {}, {}
    for accel in ACCELS:
        p = with_plane(accel, {}, camera)
        scene.build(accel, **p)
        agree = check.label(accel, **p)
        for w, h in cfg["sizes"]:
            key = f"{accel} {w}x{h}"
            stats = {}
            c0 = time.process_time()
            tr.render(scene, camera, w, h, max_depth=cfg["max_depth"], accel=accel, stats=stats,
                      threads=TIMING_THREADS, progress=False, **p)
            first[key] = time.process_time() - c0
            rc = ray_columns(stats)
            meta[key] = dict(scene=name, kind=kind, primitives=primitive_count(scene), accel=accel,
                             plane=p.get("plane", ""), size=f"{w}x{h}", rays=rc["rays"],
                             tests=int(stats["prims_tested"]), nodes=int(stats["nodes_visited"]),
                             hit_disagreements=agree)
            fns[key] = (lambda a=accel, w=w, h=h, p=p: tr.render(scene, camera, w, h, max_depth=cfg["max_depth"],
                                                               accel=a, threads=TIMING_THREADS, progress=False, **p))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=name, min_time=cfg["min_time"],
                                first=first)
    return [dict(meta[k], render_s=times[k], sample_s=times[k] * times.loops[k], host=host()) for k in fns]


def features(r, accel: str) -> np.ndarray:
    """rays, tests of each kind, nodes (brute force visits none: no c)."""
    x = [r["rays"]] + [r["tests"] if r["kind"] == k else 0 for k in KINDS]
    return np.array(x + ([] if accel == "brute" else [r["nodes"]]), float)


def fit(rows):
    """Per accelerator: the coefficients fitted on the rows not held out (NNLS on relative
    errors), and every row's prediction. Rows are held out by a fixed rule: every third of an
    accelerator's rows in (scene, size) order, the second of every three."""
    from scipy.optimize import nnls
    models = {}
    for accel in ACCELS:
        rs = [r for r in rows if r["accel"] == accel]
        for i, r in enumerate(rs):
            r["held_out"] = "yes" if i % 3 == 1 else ""
        train = [r for r in rs if not r["held_out"]]
        X = np.array([features(r, accel) for r in train])
        t = np.array([r["render_s"] for r in train])
        keep = np.any(X > 0, axis=0)              # a kind no training scene has: no coefficient
        beta = np.zeros(X.shape[1])
        beta[keep] = nnls(X[:, keep] / t[:, None], np.ones(len(t)))[0]
        for r in rs:
            r["predicted_s"] = float(features(r, accel) @ beta)
            r["error"] = r["predicted_s"] / r["render_s"] - 1
        held = [abs(r["error"]) for r in rs if r["held_out"]]
        names = ["a_ns_per_ray"] + [f"b_ns_per_{k}_test" for k in KINDS] + ([] if accel == "brute"
                                                                             else ["c_ns_per_node"])
        models[accel] = dict(accel=accel, **{n: 1e9 * b for n, b in zip(names, beta)},
                             fit_rows=len(train), fit_error_mean=float(np.mean([abs(r["error"]) for r in train])),
                             held_out_rows=len(held), held_out_error_mean=float(np.mean(held)) if held else np.nan,
                             held_out_error_max=float(np.max(held)) if held else np.nan)
    return models


def breakdown(rows, models):
    """Per render at the largest size: the model's split of its time into rays (ray set-up and
    shading), intersection tests and nodes (traversal), as fractions of the predicted time."""
    out = []
    big = max(rows, key=lambda r: int(r["size"].split("x")[0]))["size"]
    for r in rows:
        if r["size"] != big:
            continue
        m = models[r["accel"]]
        parts = dict(rays=m["a_ns_per_ray"] * r["rays"],
                     tests=m[f"b_ns_per_{r['kind']}_test"] * r["tests"],
                     nodes=m.get("c_ns_per_node", 0.0) * r["nodes"])
        total = sum(parts.values()) or 1.0
        out.append(dict(scene=r["scene"], accel=r["accel"], size=r["size"], render_s=r["render_s"],
                        predicted_s=r["predicted_s"], **{f"{k}_share": v / total for k, v in parts.items()}))
    return out


def plot_breakdown(parts, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 0.8 + 0.22 * len(parts)))
    y = np.arange(len(parts))
    left = np.zeros(len(parts))
    for k, color, label in (("rays", "C0", "rays: set-up and shading"), ("tests", "C3", "intersection tests"),
                            ("nodes", "C2", "traversal: nodes")):
        share = np.array([p[f"{k}_share"] for p in parts])
        ax.barh(y, share, left=left, color=color, label=label)
        left += share
    ax.set_yticks(y)
    ax.set_yticklabels([f"{p['scene']}, {p['accel']}" for p in parts], fontsize=7)
    ax.set_ylim(len(parts) - 0.5, -0.5)
    ax.set_xlim(0, 1)
    ax.set_xlabel(f"share of the modelled render time ({parts[0]['size'] if parts else ''})")
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
    ax.set_title("Where the time goes, by the cost model", fontsize=10, pad=20)
    save_figure(fig, path)


def speedups(rows):
    """Per scene and size, every accelerator's speedup over brute force in time and in tests."""
    out = []
    brute = {(r["scene"], r["size"]): r for r in rows if r["accel"] == "brute"}
    for r in rows:
        if r["accel"] == "brute":
            continue
        b = brute[(r["scene"], r["size"])]
        out.append(dict(scene=r["scene"], kind=r["kind"], size=r["size"], accel=r["accel"], plane=r["plane"],
                        speedup_time=b["render_s"] / r["render_s"], speedup_tests=b["tests"] / max(r["tests"], 1),
                        tests_per_ray=r["tests"] / r["rays"], nodes_per_ray=r["nodes"] / r["rays"]))
    return out


def plot(rows, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    for i, accel in enumerate(ACCELS):
        for held, marker in (("", "o"), ("yes", "^")):
            pts = [r for r in rows if r["accel"] == accel and r["held_out"] == held]
            ax.scatter([r["render_s"] for r in pts], [r["predicted_s"] for r in pts], marker=marker, s=24,
                       color=f"C{i}", label=f"{accel}{', held out' if held else ''}",
                       facecolors="none" if held else None)
    lo = min(min(r["render_s"], r["predicted_s"]) for r in rows if r["predicted_s"] > 0)
    hi = max(max(r["render_s"], r["predicted_s"]) for r in rows)
    xs = np.array([lo, hi])
    ax.plot(xs, xs, "k-", lw=0.8)
    ax.fill_between(xs, xs * (1 - TARGET), xs * (1 + TARGET), color="0.85", label=f"+-{TARGET:.0%}")
    log_axes(ax)
    ax.set_xlabel("measured render time (CPU s, one thread)")
    ax.set_ylabel("predicted by the cost model (s)")
    ax.set_title("Cost model: fitted rows (filled) and held-out rows (open)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [r for part in run_tasks(ex, [(scene_task, (cfg, s)) for s in cfg["scenes"]], desc=NAME) for r in part]
    models = fit(rows)
    sp = speedups(rows)
    plot(rows, out_dir / f"{NAME}.png")
    parts = breakdown(rows, models)
    plot_breakdown(parts, out_dir / f"{NAME}_breakdown.png")
    worst = max(models.values(), key=lambda m: m["held_out_error_mean"])
    b = models["brute"]
    caveat = short_sample_caveat(r["sample_s"] for r in rows)
    headline = (f"held-out prediction error, mean over each accelerator's held-out renders: "
                + ", ".join(f"{a} {m['held_out_error_mean']:.0%}" for a, m in models.items())
                + f" (target {TARGET:.0%}: "
                + ("met" if worst["held_out_error_mean"] <= TARGET else f"not met by {worst['accel']}") + "); "
                f"one test costs {b['b_ns_per_triangle_test']:.0f} ns (triangle), {b['b_ns_per_sphere_test']:.0f} ns "
                f"(sphere), {b['b_ns_per_superellipsoid_test']:.0f} ns (superellipsoid){caveat}")
    text = f"""
Model, per accelerator: time = a * rays + b_triangle * triangle tests + b_sphere * sphere tests
+ b_superellipsoid * superellipsoid tests + c * nodes visited (brute force: no c), the counts
being the render's own counters (rays of every kind, `prims_tested`, `nodes_visited`). Each
scene has primitives of one kind only. Fitted by non-negative least squares on the relative
error, on the rows without `held_out`; one row in three of an accelerator (in scene, size
order, the second of every three) is held out and predicted. `a` also carries the shading of a
ray, `c` the traversal of a node.

Scenes: {', '.join(cfg['scenes'])}; sizes {', '.join(f'{w}x{h}' for w, h in cfg['sizes'])}; Whitted to depth
{cfg['max_depth']}; the quadrant scheme on the plane facing the camera. {TIMING_NOTE} Medians of
{cfg['repeats']} interleaved rounds (`sample_s` the timed sample, at least {cfg['min_time']} s when the
calibration held). Every accelerator's hits were checked against brute force on {cfg['check_rays']}
rays of the larger render (`hit_disagreements`).

The speedups table gives, for every scene, size and accelerator, the speedup over brute force in
time on this machine and in primitive tests (`speedup_tests`): on a machine where intersection
tests dominate, as the paper's did, the speedup is the test ratio.

The breakdown table splits every render at the largest size into the model's three terms:
rays (ray set-up and shading), intersection tests and nodes (traversal), as shares of the
predicted time.

![model](cost_model.png)
![breakdown](cost_model_breakdown.png)
"""
    mcols = ["accel", "a_ns_per_ray"] + [f"b_ns_per_{k}_test" for k in KINDS] + [
        "c_ns_per_node", "fit_rows", "fit_error_mean", "held_out_rows", "held_out_error_mean", "held_out_error_max"]
    rcols = ["scene", "kind", "primitives", "accel", "plane", "size", "rays", "tests", "nodes", "render_s",
             "sample_s", "predicted_s", "error", "held_out", "hit_disagreements"]
    scols = ["scene", "kind", "size", "accel", "plane", "tests_per_ray", "nodes_per_ray", "speedup_time",
             "speedup_tests"]
    write_results(NAME, "A cost model of the renders: time from rays, tests and nodes", dict(quick=quick, **cfg),
                  [("Models (coefficients in ns)", list(models.values()), mcols),
                   ("Speedups over brute force in time and in tests", sp, scols),
                   ("Time breakdown by the model (largest size)", parts,
                    ["scene", "accel", "size", "render_s", "predicted_s", "rays_share", "tests_share", "nodes_share"]),
                   ("Renders (fit and held out)", rows, rcols)],
                  text=text, out_dir=out_dir, headline=headline)
