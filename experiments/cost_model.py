"""A cost model of this machine's renders, fitted on the counters every render has, and what
the speedups would be on a machine where intersection tests dominate (as in 1989).

    python -m experiments cost_model [--quick] [--workers N | --scheduler ADDR]

Per accelerator: time = d + a * rays + sum over primitive kinds of b_kind * tests_kind
+ (c + c2 * log2 N) * nodes, with rays, primitive tests and nodes visited the render's own
counters (tr.render stats), N the scene's primitive count (a node costs c2 more with every
doubling of the scene: see doublings) and d the fixed cost of one render (argument checks, the image's allocation, a call
into the core for every band of 16 rows; the headline gives its fitted value: 20-40 us in
two quick runs, since the caller renders without a hand-over to a worker thread, which
made it about 0.2 ms). Each scene holds primitives of one kind (triangles, spheres or
superellipsoids), so its tests are all of that kind. The coefficients are fitted by non-negative least squares
on relative errors, brute force's first: an accelerator's cost per ray is at least brute
force's (the camera ray and the shading are the same code). Held out of the fit are whole
scenes: of each kind, the scenes whose primitive count lies between two fitted ones (the 2nd,
4th, ... by primitive count, never the last), all their sizes; the target is a prediction
error under 10 % on them.

The time a row is fitted on is the quietest of its interleaved rounds (render_min_s): on this
shared machine another job's load slows a round (by up to 1.8x, measured, in CPU time too: the
cores and caches are shared), never speeds it up; the median and the spread are in the table.
The machine's speed also drifts over a run, which interleaving within one scene's renders cannot
undo: with one task per scene, in one full run every accelerator of the first two tasks measured
8-21 % slower than the model, brute force included; so every round spans every scene (below).
Tried and dropped: fitting on times scaled by a reference render
that every task timed in its rounds (brute force, 30 spheres, 32x24, 0.3 ms): its own spread
between tasks (0.82-1.24) was larger than the drift, and one run's worst held-out error went
from 7.7 % unscaled to 14.7 %.

b_kind of brute force is the cost of one intersection test of that kind on this machine.
Beside every time speedup over brute force stands its machine-independent twin, the speedup in
primitive tests: on a machine where the tests dominate the time, it is the speedup.

One task (common.run_tasks) times every scene's renders, every accelerator at every size, in
one interleaved measurement: a cost model is of one machine, and every round spans every scene,
so that the machine's drift in speed reaches every row alike.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

import tracer as tr

from .common import (MIN_SAMPLE_S, short_sample_caveat, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, first_render, host,
                     interleaved_medians, log_axes, progress, paper_scene, primitive_count, pyplot, ray_columns,
                     round_ratios, run_task_rows, save_figure, six_spheres, subset, whitted_rays, with_plane,
                     write_results)

NAME = "cost_model"
KINDS = ("triangle", "sphere", "superellipsoid")
ACCELS = ("brute", "octree", "bvh", "grid", "quadrant")
TARGET = 0.10       # held-out prediction error the model should stay under
# The accelerators whose leaves test one primitive at a time through the same prim_intersect as
# brute force (plus a mailbox): a test costs them at least brute force's b_kind. (The BVH tests
# triangles four or eight to a SIMD leaf, so its b_triangle may be lower.)
SCALAR_TESTS = ("octree", "grid", "quadrant")


# The exponents (e1, e2) the superellipsoid scenes cycle through. A superellipsoid's test costs
# what its root finder needs, which its exponents set: brute force 21-44 ns a test on 50 equal
# shapes, from (2, 0.3) to (0.3, 0.3); the octree's time per test 73-181 ns. With exponents
# drawn at random per shape, each scene's visible shapes made another mix, so "a
# superellipsoid test" cost another amount in each (the held-out scene 20-25 % off under the
# octree); with one cycle of pairs in every scene, b_superellipsoid is the cost of that mix.
SE_EXPONENTS = ((0.3, 0.3), (0.6, 1.4), (1.0, 1.0), (2.0, 2.0), (0.3, 2.0), (2.0, 0.3))


def _random_shapes(kind: str, n: int):
    """n random spheres or superellipsoids (exponents from SE_EXPONENTS in turn) in a 4-unit
    cube, no floor (one kind only)."""
    rng = np.random.default_rng(n)
    scene = tr.Scene()
    r = 0.6 / n ** (1 / 3)
    for i, c in enumerate(rng.uniform(-2, 2, (n, 3))):
        if kind == "sphere":
            scene.add_sphere(c, r * rng.uniform(0.5, 1.5))
        else:
            e1, e2 = SE_EXPONENTS[i % len(SE_EXPONENTS)]
            scene.add_superellipsoid(c, r * rng.uniform(0.5, 1.5, 3), e1=e1, e2=e2)
    scene.add_point_light((4, 6, 5), 110)
    return scene, tr.Camera((0, 1, 8), (0, 0, 0), (0, 1, 0), 40)


# name -> (kind, builder). Every scene is rendered at the same sizes: the octree's cost per
# node falls with the image size (coherent neighbouring rays: 35 -> 24 ns from 48x36 to 192x144
# on the paper scene, which no counter records), so scenes fitted at one size predicted another
# scene's renders at a larger one 23 % high (the 400-polygon scenes had been rendered at half
# the sides). The model's d assumes a render's fixed cost does not depend on the scene: it did,
# until tr.render kept the material table (packing it in Python took 0.9 ms a render at 1000
# geometries, so a 48x36 render of 1000 spheres was predicted 16-36 % low); a 4x3 render now
# costs 0.09-0.2 ms on every scene here (render.py, _scene_tables).
SCENES = {
    "paper scene, 50 triangles a shape": ("triangle", lambda: paper_scene(50)[:2]),
    "six spheres, 100 polygons each": ("triangle", lambda: six_spheres(100)[:2]),
    "six spheres, 400 polygons each": ("triangle", lambda: six_spheres(400)[:2]),
    "paper scene, 400 triangles a shape": ("triangle", lambda: paper_scene(400)[:2]),
    "30 spheres": ("sphere", lambda: _random_shapes("sphere", 30)),
    "100 spheres": ("sphere", lambda: _random_shapes("sphere", 100)),
    "300 spheres": ("sphere", lambda: _random_shapes("sphere", 300)),
    "1000 spheres": ("sphere", lambda: _random_shapes("sphere", 1000)),
    "20 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 20)),
    "50 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 50)),
    "100 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 100)),
    "200 superellipsoids": ("superellipsoid", lambda: _random_shapes("superellipsoid", 200)),
}
QUICK = dict(scenes=["paper scene, 50 triangles a shape", "six spheres, 100 polygons each",
                     "six spheres, 400 polygons each", "30 spheres", "100 spheres", "300 spheres",
                     "20 superellipsoids", "50 superellipsoids", "100 superellipsoids"],
             sizes=[(48, 36), (96, 72)], max_depth=5, repeats=5, min_time=0.04, check_rays=300)
# Full runs take the quietest of 9 rounds: with 5, a task whose rounds lay 45-56 % apart left
# the worst accelerator's held-out error at 10.2-12.2 % in two of four runs (7.7-8.7 % in the
# other two); with 9, 9.0 % and 6.3 % in two runs (about 9 min each instead of 5).
FULL = dict(scenes=list(SCENES), sizes=[(48, 36), (96, 72), (160, 120)], max_depth=5, repeats=9,
            min_time=1.1 * MIN_SAMPLE_S, check_rays=1000)     # 1.1: a quiet round's sample stays over 0.2 s


def scene_renders(cfg, name):
    """Every accelerator at every size on one scene: the render functions to time (key "scene:
    accel WxH"), each one's first render's seconds, and its row's counters and the check of its
    hits against brute force."""
    kind, make = SCENES[name]
    scene, camera = make()
    sizes = cfg["sizes"]
    O, D, _ = whitted_rays(scene, camera, *sizes[-1])
    check = BruteCheck(scene, *(a[subset(len(O), cfg["check_rays"], seed=1)] for a in (O, D)))
    fns, first, meta = {}, {}, {}
    for accel in ACCELS:
        p = with_plane(accel, {}, camera)
        scene.build(accel, **p)
        agree = check.label(accel, **p)
        for w, h in sizes:
            key = f"{name}: {accel} {w}x{h}"
            fns[key] = (lambda stats=None, a=accel, w=w, h=h, p=p: tr.render(
                scene, camera, w, h, max_depth=cfg["max_depth"], accel=a, stats=stats,
                threads=TIMING_THREADS, progress=False, **p))
            _, cold_s, stats = first_render(fns[key])
            first[key] = 0.8 * cold_s           # slack: a warm call is faster than this cold one
            rc = ray_columns(stats)
            meta[key] = dict(scene=name, kind=kind, primitives=primitive_count(scene), accel=accel,
                             plane=p.get("plane", ""), size=f"{w}x{h}", rays=rc["rays"],
                             tests=int(stats["prims_tested"]), nodes=int(stats["nodes_visited"]),
                             cells=int(stats["cells_visited"]), hit_disagreements=agree)
    return fns, first, meta


def model_task(cfg):
    """Every scene's renders, timed in one interleaved measurement: each round renders every
    scene with every accelerator at every size, so that the machine's drift in speed over the
    run reaches every row alike (one task per scene let it reach the scenes unequally: in one
    full run every accelerator of the first two tasks measured 8-21 % slower than the model,
    brute force included). A cost model is of one machine, so its renders are one task, whatever
    the executor. One row per (scene, accelerator, size)."""
    fns, first, meta = {}, {}, {}
    for name in progress(cfg["scenes"], desc=f"{NAME}: scenes", unit="scene"):
        f, c, m = scene_renders(cfg, name)
        fns.update(f); first.update(c); meta.update(m)
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=0, desc=f"{NAME}: rounds",
                                min_time=cfg["min_time"], first=first)
    rows = []
    for k in fns:
        s = np.asarray(times.samples[k])
        brute = f"{meta[k]['scene']}: brute {meta[k]['size']}"
        rows.append(dict(meta[k], render_s=times[k], render_min_s=float(s.min()), render_max_s=float(s.max()),
                         sample_s=float(s.min()) * times.loops[k], rounds=len(s),
                         speedup=round_ratios(times, brute, k), host=host()))
    return rows


def features(r, accel: str) -> np.ndarray:
    """1 (a render), rays, tests of each kind, nodes and nodes x log2(primitives) (brute force
    visits none: no c, c2)."""
    x = [1.0, r["rays"]] + [r["tests"] if r["kind"] == k else 0 for k in KINDS]
    return np.array(x + ([] if accel == "brute" else [r["nodes"], r["nodes"] * doublings(r)]), float)


def doublings(r) -> float:
    """log2 of a row's primitive count: a node's cost grows by c2 with every doubling of the
    scene (a larger structure, further from the core in the caches; in the octree, more levels
    between neighbouring cells). With a cost per node alone, every held-out scene of the
    octree lay between fitted ones of fewer and more primitives and was predicted too slow
    (all nine held-out renders of one full run +0 to +21 %, mean 12.0 %); with c2, 7.7 % on
    those rows and 7.9-9.9 % on four quick runs' (11.8-12.1 % and 10.0 % without)."""
    return float(np.log2(max(r["primitives"], 2)))


COEFFICIENTS = (["d_us_per_render", "a_ns_per_ray"] + [f"b_ns_per_{k}_test" for k in KINDS]
                + ["c_ns_per_node", "c2_ns_per_node_per_doubling"])
UNITS = [1e6, 1e9, 1e9, 1e9, 1e9, 1e9, 1e9]     # seconds -> the unit of each coefficient's name


def held_out_scenes(rows) -> set:
    """Of each kind, the scenes held out of the fit: sorted by primitive count, the 2nd, 4th, ...
    but never the last (each lies between two fitted scenes of its kind)."""
    out = set()
    for kind in KINDS:
        scenes = sorted({(r["primitives"], r["scene"]) for r in rows if r["kind"] == kind})
        out |= {s for i, (_, s) in enumerate(scenes) if i % 2 == 1 and i < len(scenes) - 1}
    return out


def _nnls_relative(X, t, low):
    """Coefficients >= low minimising the relative errors of X @ beta against t (NNLS on the
    excess over low); a column no row uses keeps its lower bound."""
    from scipy.optimize import nnls
    keep = np.any(X > 0, axis=0)
    beta = np.array(low, float)
    beta[keep] += nnls(X[:, keep] / t[:, None], (t - X @ beta) / t)[0]
    return beta


def fit(rows):
    """Per accelerator: the coefficients fitted on the rows of the scenes not held out (NNLS on
    relative errors of render_min_s), and every row's prediction and error. Brute force is
    fitted first: an accelerator's cost per ray is at least brute force's (the camera ray and
    the shading are the same code; an accelerator adds its own set-up of a ray), and so is a
    test of the SCALAR_TESTS accelerators (the same test; without the bound the fit traded the
    octree's tests, which correlate with its nodes, for nodes: 1 ns a triangle test, 24 % off on
    a held-out scene)."""
    held_scenes = held_out_scenes(rows)
    models, brute = {}, np.zeros(len(COEFFICIENTS))
    for accel in ACCELS:
        rs = [r for r in rows if r["accel"] == accel]
        for r in rs:
            r["held_out"] = "yes" if r["scene"] in held_scenes else ""
        train = [r for r in rs if not r["held_out"]]
        X = np.array([features(r, accel) for r in train])
        t = np.array([r["render_min_s"] for r in train])
        low = np.zeros(X.shape[1])
        low[1] = brute[1]
        if accel in SCALAR_TESTS:
            low[2:2 + len(KINDS)] = brute[2:2 + len(KINDS)]
        beta = _nnls_relative(X, t, low)
        if accel == "brute":
            brute[:len(beta)] = beta
        for r in rs:
            r["predicted_s"] = float(features(r, accel) @ beta)
            r["error"] = r["predicted_s"] / r["render_min_s"] - 1
        held = [abs(r["error"]) for r in rs if r["held_out"]]
        models[accel] = dict(accel=accel, **{n: u * b for n, u, b in zip(COEFFICIENTS, UNITS, beta)},
                             fit_rows=len(train), fit_error_mean=float(np.mean([abs(r["error"]) for r in train])),
                             held_out_rows=len(held), held_out_error_mean=float(np.mean(held)) if held else np.nan,
                             held_out_error_max=float(np.max(held)) if held else np.nan)
    return models


def _pixels(size: str) -> int:
    w, h = size.split("x")
    return int(w) * int(h)


def breakdown(rows, models):
    """Per render at each scene's largest size: the model's split of its time into the fixed
    cost of a render, rays (ray set-up and shading), intersection tests and nodes (traversal),
    as fractions of the predicted time."""
    out = []
    big = {}
    for r in rows:
        big[r["scene"]] = max(big.get(r["scene"], r["size"]), r["size"], key=_pixels)
    for r in rows:
        if r["size"] != big[r["scene"]]:
            continue
        m = models[r["accel"]]
        x = features(r, r["accel"])
        term = x * np.array([m[n] / u for n, u in zip(COEFFICIENTS[:len(x)], UNITS)])   # seconds
        tests = 2 + len(KINDS)
        parts = dict(fixed=term[0], rays=term[1], tests=term[2:tests].sum(), nodes=term[tests:].sum())
        total = sum(parts.values()) or 1.0
        out.append(dict(scene=r["scene"], accel=r["accel"], size=r["size"], render_min_s=r["render_min_s"],
                        predicted_s=r["predicted_s"], **{f"{k}_share": v / total for k, v in parts.items()}))
    return out


BREAKDOWN = (("fixed", "0.6", "fixed cost of a render"), ("rays", "C0", "rays: set-up and shading"),
             ("tests", "C3", "intersection tests"), ("nodes", "C2", "traversal: nodes"))


def plot_breakdown(parts, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 0.8 + 0.22 * len(parts)))
    y = np.arange(len(parts))
    left = np.zeros(len(parts))
    for k, color, label in BREAKDOWN:
        share = np.array([p[f"{k}_share"] for p in parts])
        ax.barh(y, share, left=left, color=color, label=label)
        left += share
    ax.set_yticks(y)
    ax.set_yticklabels([f"{p['scene']} {p['size']}, {p['accel']}" for p in parts], fontsize=7)
    ax.set_ylim(len(parts) - 0.5, -0.5)
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of the modelled render time (each scene's largest size)")
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=4, frameon=False)
    ax.set_title("Where the time goes, by the cost model", fontsize=10, pad=20)
    save_figure(fig, path, dpi=100)       # at 110 dpi tight_layout cuts the longest labels


def speedups(rows):
    """Per scene and size, every accelerator's speedup over brute force in time (the median of
    the rounds' ratios, and their lowest and highest) and in tests."""
    out = []
    for r in rows:
        if r["accel"] == "brute":
            continue
        sp = r["speedup"]
        out.append(dict(scene=r["scene"], kind=r["kind"], size=r["size"], accel=r["accel"], plane=r["plane"],
                        speedup_time=sp["median"], speedup_time_lo=sp["lo"], speedup_time_hi=sp["hi"],
                        speedup_tests=next(b["tests"] for b in rows if b["accel"] == "brute" and
                                           b["scene"] == r["scene"] and b["size"] == r["size"]) / max(r["tests"], 1),
                        tests_per_ray=r["tests"] / r["rays"], nodes_per_ray=r["nodes"] / r["rays"]))
    return out


def plot(rows, path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    for i, accel in enumerate(ACCELS):
        for held, marker in (("", "o"), ("yes", "^")):
            pts = [r for r in rows if r["accel"] == accel and r["held_out"] == held]
            ax.scatter([r["render_min_s"] for r in pts], [r["predicted_s"] for r in pts], marker=marker, s=24,
                       color=f"C{i}", label=f"{accel}{', held out' if held else ''}",
                       facecolors="none" if held else None)
    lo = min(min(r["render_min_s"], r["predicted_s"]) for r in rows if r["predicted_s"] > 0)
    hi = max(max(r["render_min_s"], r["predicted_s"]) for r in rows)
    xs = np.array([lo, hi])
    ax.plot(xs, xs, "k-", lw=0.8)
    ax.fill_between(xs, xs * (1 - TARGET), xs * (1 + TARGET), color="0.85", label=f"+-{TARGET:.0%}")
    log_axes(ax)
    ax.set_xlabel("measured render time (CPU s, one thread, quietest round)")
    ax.set_ylabel("predicted by the cost model (s)")
    ax.set_title("Cost model: fitted scenes (filled) and held-out scenes (open)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path)


def headline_text(models, rows) -> str:
    """The held-out error of every accelerator against the target, the accelerators that miss it
    and the worst held-out scene of each, and brute force's cost of one test per kind."""
    missed = [m for m in models.values() if not m["held_out_error_mean"] <= TARGET]
    why = []
    for m in missed:
        worst = max((r for r in rows if r["accel"] == m["accel"] and r["held_out"]), key=lambda r: abs(r["error"]))
        spread = worst["render_max_s"] / worst["render_min_s"] - 1
        cause = ("more than its rounds' spread: that scene's costs per test or node differ from the fitted "
                 "scenes'" if abs(worst["error"]) > spread else "within its rounds' spread: noise")
        why.append(f"{m['accel']} (worst: {worst['scene']} {worst['size']}, {worst['error']:+.0%}, its rounds "
                   f"{spread:.0%} apart, {cause}; fitted rows {m['fit_error_mean']:.0%} off)")
    b = models["brute"]
    return ("held-out prediction error (whole scenes held out of the fit), mean over each accelerator's held-out "
            "renders: " + ", ".join(f"{a} {m['held_out_error_mean']:.1%}" for a, m in models.items())
            + f" (target {TARGET:.0%}: " + ("met by every accelerator" if not missed else
                                            "not met by " + ", ".join(why)) + "); "
            f"one test costs {b['b_ns_per_triangle_test']:.0f} ns (triangle), {b['b_ns_per_sphere_test']:.0f} ns "
            f"(sphere), {b['b_ns_per_superellipsoid_test']:.0f} ns (superellipsoid), a render "
            f"{b['d_us_per_render']:.0f} us fixed{short_sample_caveat(r['sample_s'] for r in rows)}")


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    unknown = [s for s in cfg["scenes"] if s not in SCENES]
    if unknown:
        raise ValueError(f"scenes: unknown scene(s) {', '.join(map(repr, unknown))}; valid: {', '.join(SCENES)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = run_task_rows(ex, [(model_task, (cfg,))], desc=NAME)
    models = fit(rows)
    sp = speedups(rows)
    plot(rows, out_dir / f"{NAME}.png")
    parts = breakdown(rows, models)
    plot_breakdown(parts, out_dir / f"{NAME}_breakdown.png")
    held = sorted(held_out_scenes(rows))
    # c = 0 beside c2 > 0 shares its counter with c2: a node's whole cost is c2 * log2 N.
    zeros = [f"{a} {n}" for a, m in models.items() for n in COEFFICIENTS[1:]
             if n in m and m[n] == 0 and any(r["accel"] == a and features(r, a)[COEFFICIENTS.index(n)] > 0
                                             for r in rows if not r["held_out"])
             and not (n == "c_ns_per_node" and m["c2_ns_per_node_per_doubling"] > 0)]
    by_doublings = [a for a, m in models.items() if m.get("c_ns_per_node") == 0
                    and m.get("c2_ns_per_node_per_doubling", 0) > 0]
    text = f"""
Model, per accelerator: time = d + a * rays + b_triangle * triangle tests + b_sphere * sphere
tests + b_superellipsoid * superellipsoid tests + (c + c2 * log2 N) * nodes visited (brute
force: no c, c2), the counts being the render's own counters (rays of every kind,
`prims_tested`, `nodes_visited`), N the scene's primitive count, d the fixed cost of one render
(argument checks, the image's allocation, a call into the core for every band of 16 rows). `a`
also carries the shading of a ray, `c` the traversal of a node, and `c2` what a node costs more
with every doubling of the scene (a larger structure, further out in the caches; in the
octree, more levels between neighbouring cells): with `c` alone, every held-out scene of the
octree, each between a fitted scene of fewer primitives and one of more, was predicted too
slow (mean 12.0 % in one full run, 10.0-12.1 % in four quick ones; 7.7 % and 7.9-9.9 % with
`c2`). Each scene has primitives of one kind only. Fitted by non-negative least squares on
the relative error, on the scenes not held out; brute force first, and an accelerator's `a` is
at least brute force's (the camera ray and the shading are the same code; an accelerator adds
its own set-up of a ray), and so is the cost of a test for the accelerators that test one
primitive at a time through brute force's test ({', '.join(SCALAR_TESTS)}). Held out, with all their sizes: of each kind,
the scenes whose primitive count lies between two fitted ones ({'; '.join(held) or 'none'}).
The model is fitted on, and its error measured against, `render_min_s`: the quietest of the
interleaved rounds. On this shared machine another job's load slows a round, in CPU time too
(the cores and caches are shared), and never speeds one up; the median (`render_s`) and the
slowest round (`render_max_s`) are beside it.

Scenes: {', '.join(cfg['scenes'])}; sizes {', '.join(f'{w}x{h}' for w, h in cfg['sizes'])}, the same for every scene
(the octree's cost per node falls with the image size, as neighbouring rays grow coherent, and
no counter records that); Whitted to depth {cfg['max_depth']}; the quadrant scheme on the plane facing the camera.
{TIMING_NOTE} {cfg['repeats']} interleaved rounds (`sample_s` the quietest timed sample, at least
{cfg['min_time']} s when the calibration held). Every accelerator's hits were checked against brute
force on {cfg['check_rays']} rays of the largest render (`hit_disagreements`).

The speedups table gives, for every scene, size and accelerator, the speedup over brute force in
time on this machine (the median of the rounds' ratios, with the lowest and highest round) and
in primitive tests (`speedup_tests`): on a machine where intersection tests dominate, as the
paper's did, the speedup is the test ratio.

The breakdown table splits every render at its scene's largest size into the model's four
terms: the fixed cost, rays (ray set-up and shading), intersection tests and nodes (traversal),
as shares of the predicted time. Coefficients the fit set to 0 although their counter is not:
{', '.join(zeros) or 'none'}. Such a counter grows in step with another in the fitted scenes
(tests with nodes visited), so the fit cannot tell their costs apart and gives the other the
whole; in the breakdown, read the two shares as one. A node's whole cost is `c2 * log2 N`
(`c` = 0) for: {', '.join(by_doublings) or 'none'}.

![model](cost_model.png)
![breakdown](cost_model_breakdown.png)
"""
    mcols = ["accel"] + COEFFICIENTS + ["fit_rows", "fit_error_mean", "held_out_rows", "held_out_error_mean",
                                        "held_out_error_max"]
    rcols = ["scene", "kind", "primitives", "accel", "plane", "size", "rays", "tests", "nodes", "cells", "render_min_s",
             "render_s", "render_max_s", "sample_s", "predicted_s", "error", "held_out", "hit_disagreements"]
    scols = ["scene", "kind", "size", "accel", "plane", "tests_per_ray", "nodes_per_ray", "speedup_time",
             "speedup_time_lo", "speedup_time_hi", "speedup_tests"]
    bcols = ["scene", "accel", "size", "render_min_s", "predicted_s"] + [f"{k}_share" for k, _, _ in BREAKDOWN]
    write_results(NAME, "A cost model of the renders: time from rays, tests and nodes", dict(quick=quick, **cfg),
                  [("Models (coefficients in us and ns)", list(models.values()), mcols),
                   ("Speedups over brute force in time and in tests", sp, scols),
                   ("Time breakdown by the model (each scene's largest size)", parts, bcols),
                   ("Renders (fit and held out)", [{k: v for k, v in r.items() if k != "speedup"} for r in rows],
                    rcols)],
                  text=text, out_dir=out_dir, headline=headline_text(models, rows))
