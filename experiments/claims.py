"""Every quantitative or testable statement of the paper, one row each: what the paper says,
what we measured (the experiment and its numbers) and a verdict computed from the numbers.

    python -m experiments claims [--quick] [--workers N | --scheduler ADDR]

Reads results/speedup.csv, results/primitives.csv and results/quadrant_table.md (running those
experiments first when a file is missing) and measures the rest here: the octants a ray
crosses, the paper's stop rule, the children's object counts, the cost's growth with
resolution and with depth (on the six spheres and a mirror box), and path finding over
analytic primitives, each a task on the executor (common.run_tasks); the stop rule for every registered accelerator that has one.

Verdicts follow fixed rules written beside each claim in `CLAIMS` below: "holds", "does not
hold", or "holds only when ...", never chosen by hand.
"""
from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

import tracer as tr

from tracer.sceneio import load_scene

from .common import (MIN_SAMPLE_S, SCENES, TIMING_NOTE, TIMING_THREADS, BruteCheck, config, host, interleaved_medians,
                     round_ratios,
                     paper_scene, primitive_count, pyplot, read_results_csv, run_tasks, save_figure,
                     six_spheres, whitted_rays, with_plane, write_results, wrong_pixels)

NAME = "claims"
QUICK = dict(tessellate=400, width=64, height=48, max_depth=5, probe_rays=20000, repeats=5,
             min_time=MIN_SAMPLE_S, res_size=(48, 36), res_repeats=5, res_min_time=MIN_SAMPLE_S,
             depths=[1, 2, 3, 5, 8], n_spheres=[8, 100, 1000], literal_max_depth=8, kind_size=(40, 30))
FULL = dict(tessellate=400, width=160, height=120, max_depth=5, probe_rays=100000, repeats=5,
            min_time=0.3, res_size=(64, 48), res_repeats=9, res_min_time=0.5,
            depths=[1, 2, 3, 5, 8, 12], n_spheres=[8, 100, 1000, 10000], literal_max_depth=10,
            kind_size=(96, 72))


# ---- inputs from the other experiments ------------------------------------------------------
def _needed(name, out_dir, quick, ex=None):
    """Rows of results/NAME.csv, running the experiment first if the file is missing (on the
    executor ex when it takes one)."""
    rows = read_results_csv(name, out_dir)
    if rows is None:
        kw = {"ex": ex} if ex is not None else {}
        importlib.import_module(f"experiments.{name}").run(quick=quick, out_dir=out_dir, **kw)
        rows = read_results_csv(name, out_dir)
    return rows


def _source(name, out_dir) -> str:
    """'results/NAME.md (commit X, date Y)' from the file's header."""
    path = Path(out_dir) / name
    if not path.exists():
        return f"{name} (missing)"
    head = path.read_text().splitlines()[:8]
    commit = next((ln.split(":", 1)[1].strip() for ln in head if ln.startswith("- commit")), "?")
    date = next((ln.split(":", 1)[1].strip() for ln in head if ln.startswith("- date")), "?")
    return f"[{name}]({name}) (commit {commit}, {date})"


def quadrant_table_counts(out_dir, quick):
    """The Results table of results/quadrant_table.md: {(finder, reading, pretest): counts}."""
    path = Path(out_dir) / "quadrant_table.md"
    if not path.exists():
        importlib.import_module("experiments.quadrant_table").run(quick=quick, out_dir=out_dir)
    lines = path.read_text().splitlines()
    start = lines.index("## Results")
    table = [ln for ln in lines[start + 1:] if ln.startswith("|")]
    head = [c.strip() for c in table[0].strip("|").split("|")]
    out = {}
    for ln in table[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if len(cells) != len(head):
            break
        out[tuple(cells[:3])] = {h: int(c) for h, c in zip(head[3:], cells[3:])}
    return out


def _f(row, key):
    return float(row[key])


def _opt(row, key):
    """float(row[key]), or None when the column is missing or empty."""
    v = row.get(key, "")
    return float(v) if v not in ("", None) else None


# ---- measurements here ----------------------------------------------------------------------
def octants(cfg):
    """Sibling octants entered per parent and leaves per ray, on the render's rays (the walk
    stops at the hit) and on the build-time probe (whole lines through the tree)."""
    scene, camera, label = paper_scene(cfg["tessellate"])
    O, D, _ = whitted_rays(scene, camera, cfg["width"], cfg["height"])
    out = {}
    for name, params in (("octree (defaults)", {}), ("octree, one level (max_depth=1)", {"max_depth": 1})):
        h = scene.intersect(O, D, accel="octree", stats=True, **params)
        st = scene.build("octree", probe_rays=cfg["probe_rays"], **params)
        out[name] = dict(max_siblings=np.bincount(h.max_siblings, minlength=5),
                         leaves=h.cells_visited.copy(), probe=st, rays=len(O))
    return out, label


STOP_SCENES = {"paper scene, polygons": lambda cfg: paper_scene(cfg["tessellate"])[:2],
               "six spheres, analytic": lambda cfg: six_spheres(None)[:2],
               "six spheres, polygons": lambda cfg: six_spheres(cfg["tessellate"])[:2]}


def stop_rule(cfg, sname):
    """On one scene: rays that get another object than brute force's, and pixels that change,
    under stop_rule="paper", for every registered accelerator that has a stop rule."""
    scene, camera = STOP_SCENES[sname](cfg)
    accels = [a for a in tr.accelerators() if "stop_rule" in tr.accelerator_params(a)]
    rows = []
    w, h = cfg["width"], cfg["height"]
    O, D, _ = whitted_rays(scene, camera, w, h)
    check = BruteCheck(scene, O, D)
    # The octree at its defaults and at max_objects=1 (one object a leaf, as tradeoffs sweeps it):
    # the paper's rule costs most where the leaves are smallest.
    configs = [(a, q) for a in accels for q in ([{}, {"max_objects": 1}] if a == "octree" else [{}])]
    for accel, q in configs:
        p = with_plane(accel, q, camera)        # the quadrant scheme: the plane facing the camera
        imgs = {rule: tr.render(scene, camera, w, h, max_depth=cfg["max_depth"], accel=accel,
                                stop_rule=rule, progress=False, **p) for rule in ("exact", "paper")}
        rows.append(dict(scene=sname, accel=accel, plane=p.get("plane", ""), max_objects=p.get("max_objects", ""),
                         rays=len(O),
                         wrong_rays_exact=check.count(accel, stop_rule="exact", **p),
                         wrong_rays_paper=check.count(accel, stop_rule="paper", **p),
                         pixels=w * h, wrong_pixels_paper=wrong_pixels(imgs["paper"], imgs["exact"])))
    return rows


def literal_octree(scene, max_objects=8, max_depth=8, node_cap=400_000):
    """The paper's octree rule taken literally ("a leaf over max_objects splits into eight and
    its objects go to every child they overlap"; no refusals), on the bounding boxes of the
    scene's triangles, as the tracer's build tests overlap (closed, boxes padded by 64 ulps).
    Returns counts over all splits: how many, and in how many some child holds as many objects
    as its parent (the paper: 'each child necessarily holds fewer')."""
    lo, hi = [], []
    for g in scene.geometries:
        if g.kind != "mesh":
            raise ValueError("literal_octree needs a scene of triangle meshes")
        T = g.vertices[g.faces]
        lo.append(T.min(axis=1))
        hi.append(T.max(axis=1))
    lo, hi = np.concatenate(lo), np.concatenate(hi)
    pad = 64 * np.finfo(float).eps * max(np.abs(lo).max(), np.abs(hi).max())
    lo, hi = lo - pad, hi + pad
    stack = [(lo.min(axis=0) - pad, hi.max(axis=0) + pad, np.arange(len(lo)), 0)]
    splits = same = children = same_children = zooms = nodes = 0
    truncated = False
    while stack:
        blo, bhi, idx, depth = stack.pop()
        nodes += 1
        if len(idx) <= max_objects or depth >= max_depth:
            continue
        if nodes > node_cap:
            truncated = True
            break
        mid = 0.5 * (blo + bhi)
        counts = []
        for o in range(8):
            bits = np.array([(o >> k) & 1 for k in range(3)], bool)
            clo, chi = np.where(bits, mid, blo), np.where(bits, bhi, mid)
            inside = idx[np.all(lo[idx] <= chi, axis=1) & np.all(hi[idx] >= clo, axis=1)]
            counts.append(len(inside))
            if len(inside):
                stack.append((clo, chi, inside, depth + 1))
        splits += 1
        nonempty = [c for c in counts if c]
        children += len(nonempty)
        same_children += sum(c == len(idx) for c in nonempty)
        same += any(c == len(idx) for c in counts)
        zooms += len(nonempty) == 1
    return dict(splits=splits, splits_with_a_child_as_full=same, zooms=zooms, children=children,
                children_as_full=same_children, nodes=nodes, truncated=truncated)


def children(cfg):
    out = {}
    for name, scene in (("paper scene, polygons", paper_scene(cfg["tessellate"])[0]),
                        ("six spheres, polygons", six_spheres(cfg["tessellate"])[0])):
        lit = literal_octree(scene, max_objects=8, max_depth=cfg["literal_max_depth"])
        st = scene.build("octree")
        out[name] = dict(literal=lit, build=st, primitives=primitive_count(scene))
    return out


def resolution(cfg):
    """Brute force's render time and primitive tests at two resolutions (the paper: 'time
    proportional to the resolution'), on the six spheres as polygons, side by side."""
    scene, camera, _ = six_spheres(100)
    w, h = cfg["res_size"]
    sizes = [(w, h), (2 * w, 2 * h)]
    fns, tests = {}, {}
    for a, b in sizes:
        st = {}
        tr.render(scene, camera, a, b, max_depth=cfg["max_depth"], accel="brute", stats=st, progress=False)
        tests[f"{a}x{b}"] = int(st["prims_tested"])
        fns[f"{a}x{b}"] = (lambda a=a, b=b: tr.render(scene, camera, a, b, max_depth=cfg["max_depth"],
                                                      accel="brute", threads=TIMING_THREADS, progress=False))
    times = interleaved_medians(fns, repeats=cfg["res_repeats"], warmup=1, desc="claims: resolution",
                                min_time=cfg["res_min_time"])
    (w0, h0), (w1, h1) = sizes
    return dict(sizes=sizes, primitives=primitive_count(scene), sample_s=times.shortest,
                time=round_ratios(times, f"{w1}x{h1}", f"{w0}x{h0}"),
                tests=tests[f"{w1}x{h1}"] / tests[f"{w0}x{h0}"])


DEPTH_SCENES = {"six spheres, polygons": lambda: six_spheres(100)[:2],
                "mirror box, polygons": lambda: load_scene(SCENES / "mirror_box.toml", tessellate=100)[:2]}


def depth_growth(cfg, sname):
    """Brute force on one scene at every max_depth of cfg["depths"] (min_weight=0: no pruning):
    the rays spawned and the primitive tests (deterministic), and the render times side by
    side. The exponents are fitted on log-log axes against the levels of the ray tree
    (max_depth + 1: the camera rays and max_depth generations after them)."""
    scene, camera = DEPTH_SCENES[sname]()
    w, h = cfg["res_size"]
    depths = cfg["depths"]
    rays, tests = {}, {}
    for d in depths:
        st = {}
        tr.render(scene, camera, w, h, max_depth=d, accel="brute", stats=st, progress=False, min_weight=0.0)
        rays[d] = sum(int(st[k]) for k in ("primary", "shadow", "reflected", "refracted"))
        tests[d] = int(st["prims_tested"])
    fns = {d: (lambda d=d: tr.render(scene, camera, w, h, max_depth=d, accel="brute", threads=TIMING_THREADS,
                                     progress=False, min_weight=0.0)) for d in depths}
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc=f"claims: depth, {sname}",
                                min_time=cfg["min_time"])
    levels = np.log(np.asarray(depths, float) + 1)
    d0, d1 = min(depths), max(depths)
    return dict(scene=sname, primitives=primitive_count(scene), depths=list(depths), rays=rays, tests=tests,
                times={d: times[d] for d in depths}, sample_s=times.shortest,
                tests_exponent=float(np.polyfit(levels, np.log([tests[d] for d in depths]), 1)[0]),
                time_exponent=float(np.polyfit(levels, np.log([times[d] for d in depths]), 1)[0]),
                time=round_ratios(times, d1, d0), levels_ratio=(d1 + 1) / (d0 + 1))


KINDS = ("sphere", "superellipsoid", "conoid", "cylindroid")


def kind_scene(kind: str, tessellate=None, shapes: bool = True):
    """Nine shapes of one kind in a 3x3 grid on a floor of two triangles (shapes=False: the
    floor alone), analytic or each a mesh of about `tessellate` triangles; (scene, camera)."""
    s = tr.Scene()
    s.add_mesh([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]], [[0, 1, 2], [0, 2, 3]])
    for i, (x, y) in enumerate([(x, y) for y in (-2.2, 0.0, 2.2) for x in (-2.2, 0.0, 2.2)] if shapes else []):
        if kind == "sphere":
            s.add_sphere((x, y, 0.8), 0.8, tessellate=tessellate)
        elif kind == "superellipsoid":
            s.add_superellipsoid((x, y, 0.8), (0.8, 0.8, 0.8), e1=(0.3, 1.0, 2.0)[i % 3], e2=(0.3, 1.0, 2.0)[i // 3],
                                 tessellate=tessellate)
        elif kind == "conoid":
            s.add_conoid((x, y, 0.0), width=1.8, depth=1.6, height=1.0, tessellate=tessellate)
        else:
            s.add_cylindroid((x, y, 0.0), width=1.8, depth=1.6, height=1.0, height2=0.6, tessellate=tessellate)
    s.add_point_light((-3.0, -6.0, 8.0), (160.0, 160.0, 160.0))
    return s, tr.Camera((0.0, -7.5, 5.5), (0.0, 0.0, 0.6), (0.0, 0.0, 1.0), 45)


def analytic_vs_tessellated(cfg, kind):
    """One primitive kind: render times of the analytic shapes and of their tessellations
    under brute force, the BVH and the octree (interleaved); and the cost of one test of the
    kind and of one triangle test, in the same rounds: brute force's time on the camera rays of
    the analytic (or tessellated) scene less that on the floor alone, per test more."""
    w, h = cfg["kind_size"]
    analytic, camera = kind_scene(kind)
    tess, _ = kind_scene(kind, cfg["tessellate"])
    floor, _ = kind_scene(kind, shapes=False)
    O, D = (a.reshape(-1, 3) for a in camera.rays(w, h, 1))
    fns, tests = {}, {}
    for name, scene in (("analytic", analytic), ("tessellated", tess)):
        for accel in ("brute", "bvh", "octree"):
            st = {}
            tr.render(scene, camera, w, h, max_depth=cfg["max_depth"], accel=accel, stats=st, progress=False)
            tests[f"{name}/{accel}"] = int(st["prims_tested"])
            fns[f"{name}/{accel}"] = (lambda s=scene, a=accel: tr.render(s, camera, w, h, max_depth=cfg["max_depth"],
                                                                         accel=a, threads=TIMING_THREADS,
                                                                         progress=False))
    for name, scene in (("query/shapes", analytic), ("query/triangles", tess), ("query/floor", floor)):
        tests[name] = int(np.sum(scene.intersect(O, D, accel="brute", stats=True).prims_tested))
        fns[name] = (lambda s=scene: s.intersect(O, D, accel="brute", threads=TIMING_THREADS))
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc=kind, min_time=cfg["min_time"])
    out = dict(kind=kind, triangles_per_shape=len(tess.geometries[1].faces), sample_s=times.shortest, host=host())
    for accel in ("brute", "bvh", "octree"):
        r = round_ratios(times, f"tessellated/{accel}", f"analytic/{accel}")
        out.update({f"{accel}_tess_over_analytic": r["median"], f"{accel}_lo": r["lo"], f"{accel}_hi": r["hi"],
                    f"{accel}_tests_ratio": tests[f"tessellated/{accel}"] / max(tests[f"analytic/{accel}"], 1)})
    # ns per test in each round (the samples of one round side by side), and the ratio of the
    # kind's test to a triangle's round by round.
    floor_s = np.asarray(times.samples["query/floor"])
    ns = {n: 1e9 * (np.asarray(times.samples[f"query/{n}"]) - floor_s) / max(tests[f"query/{n}"] - tests["query/floor"], 1)
          for n in ("shapes", "triangles")}
    ratio = ns["shapes"] / np.maximum(ns["triangles"], 1e-12)
    out.update(ns_per_test=float(np.median(ns["shapes"])), ns_per_triangle_test=float(np.median(ns["triangles"])),
               test_cost_ratio=float(np.median(ratio)), test_cost_ratio_lo=float(ratio.min()),
               test_cost_ratio_hi=float(ratio.max()))
    return out


def analytic_paths(cfg, n):
    """Path finding over analytic primitives (the paper's conclusion): brute force, the octree
    and the BVH on N random analytic spheres (their times side by side in this one task)."""
    if n == 8:
        scene, camera, _ = six_spheres(None)
    else:
        rng = np.random.default_rng(n)
        scene = tr.Scene()
        r = 0.6 / n ** (1 / 3)
        for c in rng.uniform(-2, 2, (n, 3)):
            scene.add_sphere(c, r * rng.uniform(0.5, 1.5))
        scene.add_point_light((4, 6, 5), 110)
        camera = tr.Camera((0, 1, 8), (0, 0, 0), (0, 1, 0), 40)
    w, h = cfg["res_size"]
    O, D, _ = whitted_rays(scene, camera, w, h)
    check = BruteCheck(scene, O, D)
    tests = {}
    for a in ("brute", "octree", "bvh"):
        st = {}
        tr.render(scene, camera, w, h, max_depth=cfg["max_depth"], accel=a, stats=st, progress=False)
        tests[a] = int(st["prims_tested"])
    fns = {a: (lambda a=a: tr.render(scene, camera, w, h, max_depth=cfg["max_depth"], accel=a,
                                     threads=TIMING_THREADS, progress=False))
           for a in ("brute", "octree", "bvh")}
    times = interleaved_medians(fns, repeats=cfg["repeats"], warmup=1, desc=f"{n} spheres",
                                min_time=cfg["min_time"])
    sp = round_ratios(times, "brute", "octree")
    return dict(primitives=primitive_count(scene), brute_s=times["brute"], octree_s=times["octree"],
                bvh_s=times["bvh"], octree_speedup=sp["median"],
                octree_speedup_lo=sp["lo"], octree_speedup_hi=sp["hi"], sample_s=times.shortest,
                octree_speedup_tests=tests["brute"] / max(tests["octree"], 1),
                bvh_speedup=round_ratios(times, "brute", "bvh")["median"],
                bvh_speedup_tests=tests["brute"] / max(tests["bvh"], 1),
                hit_disagreements=f"{check.count('octree')}+{check.count('bvh')}/{len(O)}", host=host())


# ---- verdicts -------------------------------------------------------------------------------
# A time ratio whose median lies within 25 % of 1 is "about the same": on this shared machine
# the median of one such ratio moved by 15 % between runs (the sphere's BVH, 0.90..1.16).
SAME_TIME = 1.25


def ratio_side(median, lo, hi, same=SAME_TIME) -> str:
    """Where a time ratio lies against 1: "above" (its whole spread [lo, hi] above 1 and the
    median beyond `same`), "below" (likewise), "same" (the median within a factor `same` of
    1), or "nd" (not distinguishable: the spread straddles 1)."""
    if 1 / same <= median <= same:
        return "same"
    if lo > 1:
        return "above"
    if hi < 1:
        return "below"
    return "nd"


def timing_verdict(lo, hi, edges, sample_s=None) -> str:
    """"" when a timed ratio's spread [lo, hi] (the lowest and highest of its interleaved
    rounds) decides against every verdict threshold in edges; else why it cannot: its samples
    were shorter than MIN_SAMPLE_S, or the spread straddles a threshold."""
    if sample_s is not None and sample_s < MIN_SAMPLE_S:
        return f"not measured long enough: samples of {sample_s:.2g} s < {MIN_SAMPLE_S} s"
    if lo is not None and hi is not None:
        for e in edges:
            if lo <= e <= hi:
                return f"not distinguishable: the rounds' spread {lo:.3g}..{hi:.3g} straddles {e:.3g}"
    return ""


def verdict_class(verdict: str) -> str:
    """The verdict without the measured numbers that follow a colon or a parenthesis: "holds",
    "holds only as a lower bound", "not distinguishable", ..."""
    return verdict.split(":")[0].split(" (")[0].strip()


def speedup_verdict(ours, paper, lo=None, hi=None, sample_s=None):
    """Within a factor 1.5 of the paper's figure: holds; faster than brute force by more: holds
    only as a lower bound; otherwise does not hold. With the spread of the rounds (lo, hi) and
    the shortest sample: "not distinguishable" when the spread straddles either edge of the
    band, "not measured long enough" when a sample was shorter than MIN_SAMPLE_S."""
    why = timing_verdict(lo, hi, (paper / 1.5, paper * 1.5), sample_s)
    if why:
        return why
    if paper / 1.5 <= ours <= paper * 1.5:
        return "holds"
    if ours > paper * 1.5:
        return f"holds only as a lower bound: ours is {ours / paper:.1f}x the paper's figure"
    return "does not hold" if ours < 1 else f"does not hold: only {ours:.2f}x"


def plot_octants(oct_data, path):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, (name, d) in enumerate(oct_data.items()):
        ms = d["max_siblings"]
        axes[0].bar(np.arange(5) + (i - 0.5) * 0.38, ms / ms.sum(), width=0.38, label=name, color=f"C{i}")
        leaves = d["leaves"]
        bins = np.arange(0, max(leaves.max(), 4) + 2) - 0.5
        axes[1].hist(leaves, bins=bins, density=True, histtype="step", lw=1.5, color=f"C{i}", label=name)
    axes[0].axvline(3.5, color="k", ls="--", lw=1)
    axes[0].annotate("paper: at most 3", (3.45, axes[0].get_ylim()[1] * 0.9), ha="right", fontsize=8)
    axes[0].set_xlabel("most sibling octants entered under one parent, per ray")
    axes[0].set_ylabel("fraction of rays")
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("leaf octants entered per ray")
    axes[1].set_ylabel("fraction of rays")
    axes[1].set_yscale("log")
    axes[1].axvline(3, color="k", ls="--", lw=1)
    axes[1].legend(fontsize=8)
    fig.suptitle("'At most three octants are crossed by a ray' (paper 2.2), measured on a render's rays",
                 fontsize=10)
    save_figure(fig, path)


def run(quick: bool, out_dir: Path, ex=None, **overrides) -> None:
    cfg = config(quick, QUICK, FULL, overrides)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sp = _needed("speedup", out_dir, quick, ex)
    pr = _needed("primitives", out_dir, quick)
    qt = quadrant_table_counts(out_dir, quick)
    g1 = [r for r in (read_results_csv("graph1", out_dir) or []) if r.get("section", "").startswith("Speedup")]
    # Each measurement a task (each stop-rule scene and each sphere count its own); times that
    # are divided by each other are measured in the same task.
    tasks = ([(octants, (cfg,)), (children, (cfg,)), (resolution, (cfg,))]
             + [(depth_growth, (cfg, sname)) for sname in DEPTH_SCENES]
             + [(stop_rule, (cfg, sname)) for sname in STOP_SCENES]
             + [(analytic_paths, (cfg, n)) for n in cfg["n_spheres"]]
             + [(analytic_vs_tessellated, (cfg, k)) for k in KINDS])
    out = run_tasks(ex, tasks, desc="claims")
    (oct_data, scene_label), kids, res = out[:3]
    out = out[3:]
    depth, out = out[:len(DEPTH_SCENES)], out[len(DEPTH_SCENES):]
    stops = [r for part in out[:len(STOP_SCENES)] for r in part]
    spheres = out[len(STOP_SCENES):len(STOP_SCENES) + len(cfg["n_spheres"])]
    per_kind = out[-len(KINDS):]
    plot_octants(oct_data, out_dir / f"{NAME}_octants.png")

    src_sp, src_pr = _source("speedup.md", out_dir), _source("primitives.md", out_dir)
    src_qt = _source("quadrant_table.md", out_dir)
    rows = []

    def claim(section, paper, measured, verdict, source):
        rows.append(dict(paper_section=section, paper_says=paper, measured=measured, verdict=verdict,
                         source=source))

    # 1, 2. The speedups of section 2.3.
    table = [r for r in sp if r["section"].startswith("Schemes")]
    scale = [r for r in sp if r["section"].startswith("Scaling")]
    by = {r["scheme"]: r for r in table}
    from .speedup import crossover
    scale_f = [dict(primitives=float(r["primitives"]), speedup=float(r["speedup"]), scheme=r["scheme"],
                    us_per_ray=float(r["us_per_ray"])) for r in scale]
    for accel, scheme, paper in (("quadrant", "quadrant (exact)", 1.5), ("octree", "octree (exact, graph)", 4.5)):
        r = by[scheme]
        ours = _f(r, "speedup")
        lo, hi, sample_s = (_opt(r, k) for k in ("speedup_lo", "speedup_hi", "sample_s"))
        tests = _opt(r, "speedup_tests")
        others = ", ".join(f"{n} {_f(x, 'speedup'):.2f}x" for n, x in by.items()
                           if n.startswith(accel) and n != scheme)
        n_at = crossover(scale_f, scheme, paper)
        at = f"; the ratio equals {paper}x at N ~ {n_at:.0f} primitives" if n_at else ""
        # Decided in primitive tests (deterministic; the speedup on a machine where the tests
        # dominate, as the paper's did); the verdict in time on this machine is quoted beside it.
        v_time = speedup_verdict(ours, paper, lo, hi, sample_s)
        verdict = speedup_verdict(tests, paper) if tests is not None else v_time
        # The second scene: graph1's six spheres at about 400 polygons each, when it has run.
        six = sorted((g for g in g1 if g["scene"] == "six spheres" and g["accel"] == accel),
                     key=lambda g: abs(float(g["per_shape"]) - 400))[:1]
        second = ""
        if six:
            g = six[0]
            v2 = speedup_verdict(_f(g, "speedup_tests"), paper)
            v2_time = speedup_verdict(_f(g, "speedup_time"), paper, _f(g, "speedup_lo"), _f(g, "speedup_hi"),
                                      _f(g, "sample_s"))
            second = (f"; six spheres ({g['primitives']} polygons, {g['size']}, graph1.md): "
                      f"{_f(g, 'speedup_time'):.2f}x in time ({_f(g, 'speedup_lo'):.2f}..{_f(g, 'speedup_hi'):.2f}; "
                      f"{verdict_class(v2_time)}), {_f(g, 'speedup_tests'):.2f}x in tests")
            if verdict_class(v2) != verdict_class(verdict):
                verdict = f"{verdict_class(verdict)} on the paper scene, {verdict_class(v2)} on the six spheres"
        verdict += f" (in primitive tests; in time on this machine, paper scene: {verdict_class(v_time)})"
        claim("2.3", f"the {'quadrant' if accel == 'quadrant' else 'octant'} scheme makes the tracer about "
              f"{paper}x faster than the canonical method",
              f"paper scene: {ours:.2f}x in time on {r['primitives']} polygons (render, same run"
              + (f"; rounds {lo:.2f}..{hi:.2f}; {tests:.2f}x in primitive tests" if tests is not None else "")
              + f"; plane {r.get('plane') or '-'}; {others}); hit disagreements {r['hit_disagreements']}{at}{second}",
              verdict, src_sp + ("; [graph1.md](graph1.md)" if six else ""))

    # 3. The 54x of section 3.
    ratios = [r for r in pr if r["section"].startswith("The paper's comparison")]
    ours54 = float(ratios[0]["ours"])
    lo54, hi54, s54 = (_opt(ratios[0], k) for k in ("lo", "hi", "sample_s"))
    tests54 = _opt(ratios[0], "ours_tests")
    predicted = next((float(r["ours"]) for r in ratios if "predicted" in r["comparison"]), float("nan"))
    weak = next((r for r in ratios if "measured with an octree as weak" in r["comparison"]), None)
    weak_tests = next((r for r in ratios if r["comparison"].startswith("the same, in primitive tests")), None)
    if weak:    # octree_strength measured the ratio at an octree about 4.5x faster than brute force
        weak_v, weak_what = float(weak["ours"]), "measured in time"
        weak_text = f"{weak['comparison']}: {weak_v:.0f}x"
        if weak_tests:      # decided in tests (deterministic), as the speedups of section 2.3
            weak_v, weak_what = float(weak_tests["ours"]), "measured in primitive tests"
            weak_text += f", in primitive tests {weak_v:.0f}x"
    else:
        weak_v, weak_what = predicted, "predicted"
        weak_text = (f"brute force's polygons / analytic ratio divided by the paper's 4.5x octree speedup: "
                     f"{predicted:.0f}x")
    v54_time = speedup_verdict(ours54, 3800 / 70, lo54, hi54, s54)
    v54 = speedup_verdict(tests54, 3800 / 70) if tests54 is not None else v54_time
    claim("3", "spheres as primitives with the canonical method take 70 min, 2400 polygons with the "
          "octree 3800 min: about 54x less",
          f"octree + polygons / brute force + analytic spheres = {ours54:.1f}x in time"
          + (f" (rounds {lo54:.1f}..{hi54:.1f}), {tests54:.1f}x in primitive tests" if tests54 is not None else "")
          + f"; {weak_text}",
          (f"holds only for an octree as weak as the paper's: {weak_v:.0f}x {weak_what}; at the octree's "
           f"defaults {verdict_class(v54)}" if speedup_verdict(weak_v, 3800 / 70) == "holds" and v54 != "holds"
           else v54)
          + (f" (in primitive tests; in time on this machine, at the defaults: {verdict_class(v54_time)})"
             if tests54 is not None else ""),
          src_pr)

    # 4. At most three octants.
    d = oct_data["octree (defaults)"]
    d1 = oct_data["octree, one level (max_depth=1)"]
    ms, ms1 = d["max_siblings"], d1["max_siblings"]
    frac4, frac4_1 = ms[4] / ms.sum(), ms1[4] / ms1.sum()
    probe = d["probe"]
    leaves = d["leaves"]
    over3 = np.count_nonzero(leaves > 3) / len(leaves)
    holds = ms[4] == 0 and probe.get("probe_max_siblings", 0) <= 3
    claim("2.2", "the octant/face graph means a ray crosses at most three octants",
          f"render rays ({d['rays']}): {100 * frac4:.1f}% enter 4 sibling octants under some parent "
          f"(one-level octree: {100 * frac4_1:.1f}%); build probe of {int(probe['probe_rays'])} lines: "
          f"max {int(probe['probe_max_siblings'])} siblings, {int(probe['probe_rays_4_siblings'])} lines cross 4; "
          f"leaves per ray: mean {leaves.mean():.1f}, max {leaves.max()}, {100 * over3:.0f}% of rays enter more than 3",
          "holds" if holds else "does not hold: a line crosses each of the 3 mid-planes at most once, so up to "
                                "4 of the 8 children of one node, and many leaves over the whole tree",
          "here; [claims_octants.png](claims_octants.png)")

    # 5. Stop at the first octant (and quadrant) with a hit.
    for accel in ("octree", "quadrant"):
        rs = [r for r in stops if r["accel"] == accel]
        wrong = sum(r["wrong_rays_paper"] for r in rs)
        parts = "; ".join(f"{r['scene']}{', max_objects=' + str(r['max_objects']) if r['max_objects'] else ''}: "
                          f"{r['wrong_rays_paper']}/{r['rays']} rays, {r['wrong_pixels_paper']}/{r['pixels']} pixels"
                          for r in rs)
        exact_wrong = sum(r["wrong_rays_exact"] for r in rs)
        wrong_px = sum(r["wrong_pixels_paper"] for r in rs)
        verdict = ("holds" if wrong == 0 and wrong_px == 0 else
                   "holds only when no object stored in an earlier cell is hit beyond that cell, "
                   "ahead of a nearer object of a later cell: otherwise it returns the farther object "
                   f"({wrong} rays, {wrong_px} pixels here)")
        claim("2.1, 2.2", f"once an object in one {accel == 'octree' and 'octant' or 'quadrant'} of the list "
              "is hit, the remaining ones need not be tested",
              f"stop_rule='paper' against brute force: {parts} (stop_rule='exact': {exact_wrong} wrong rays)",
              verdict, "here")

    # 6. Each child octant holds fewer objects than its parent.
    parts, fails = [], 0
    for name, k in kids.items():
        lit, st = k["literal"], k["build"]
        fails += lit["splits_with_a_child_as_full"]
        parts.append(f"{name} ({k['primitives']} triangles): the literal rule (max_objects=8, "
                     f"max_depth={cfg['literal_max_depth']}) makes {lit['splits']} splits, in "
                     f"{lit['splits_with_a_child_as_full']} of them a child holds all of the parent's "
                     f"objects ({lit['zooms']} of these put everything in one child); the tracer's build "
                     f"refused {int(st.get('splits_rejected', 0))} split attempts for this reason")
    claim("2.2", "the subdivision and the per-octant maximum ensure each child octant holds fewer "
          "objects than its parent", "; ".join(parts),
          "holds" if fails == 0 else "does not hold: objects that overlap a child entirely (or meet "
          "at a point, as at a mesh vertex or pole) all go to that child; only max_depth stops it",
          "here")

    # 7. Few objects per octant with a maximum far below the scene's count.
    st = kids["paper scene, polygons"]["build"]
    mean_leaf = st["refs"] / max(st["leaves"], 1)
    claim("2.2", "with a maximum per octant far below the scene's object count, each octant holds few objects",
          f"paper scene ({kids['paper scene, polygons']['primitives']} triangles), max_objects=8: "
          f"{mean_leaf:.1f} objects per leaf on average, the fullest leaf {int(st['max_leaf_objects'])}, "
          f"{int(st['leaves'])} leaves, {st['refs'] / kids['paper scene, polygons']['primitives']:.1f} "
          "references per object",
          "holds" if mean_leaf <= 8 and st["max_leaf_objects"] <= 8 else
          "holds only on average: leaves whose split is refused (objects meeting at a point) keep more "
          "than the maximum", "here")

    # 8. Time proportional to the number of objects (canonical method).
    brute_pts = [r for r in scale_f if r["scheme"] == "brute"]
    xs, ys = np.log([r["primitives"] for r in brute_pts]), np.log([r["us_per_ray"] for r in brute_pts])
    slope = float(np.polyfit(xs, ys, 1)[0]) if len(brute_pts) >= 2 else float("nan")
    # The slope's spread: fitted through the rounds' extremes, the fastest round at small N and
    # the slowest at large N, and the reverse.
    raw = [r for r in scale if r["scheme"] == "brute"]
    lo_hi = [(_opt(r, "us_per_ray_lo"), _opt(r, "us_per_ray_hi")) for r in raw]
    s_lo = s_hi = samples = None
    if len(raw) >= 2 and all(a is not None for pair in lo_hi for a in pair):
        small = xs <= np.median(xs)
        s_lo = float(np.polyfit(xs, np.log([hi if sm else lo for (lo, hi), sm in zip(lo_hi, small)]), 1)[0])
        s_hi = float(np.polyfit(xs, np.log([lo if sm else hi for (lo, hi), sm in zip(lo_hi, small)]), 1)[0])
        samples = min(float(r["sample_s"]) for r in raw)
    claim("2, 3", "the canonical method's time is proportional to the number of objects",
          f"brute force, time per ray ~ N^{slope:.2f} over N = {int(min(r['primitives'] for r in brute_pts))}.."
          f"{int(max(r['primitives'] for r in brute_pts))} (fitted on log-log axes"
          + (f"; through the rounds' extremes {s_lo:.2f}..{s_hi:.2f})" if s_lo is not None else ")"),
          timing_verdict(s_lo, s_hi, (0.85, 1.15), samples)
          or ("holds" if abs(slope - 1) <= 0.15 else f"does not hold: exponent {slope:.2f}"), src_sp)

    # 9. Proportional to resolution and to the depth of the ray tree: decided in primitive
    # tests (deterministic), the verdict in time on this machine quoted beside.
    (w0, h0), (w1, h1) = res["sizes"]
    px = (w1 * h1) / (w0 * h0)
    rt = res["time"]
    v_time = (timing_verdict(rt["lo"], rt["hi"], (0.8 * px, 1.2 * px), res["sample_s"])
              or ("holds" if abs(rt["median"] / px - 1) <= 0.2 else "does not hold"))
    claim("2", "the method's time is proportional to the resolution",
          f"brute force, six spheres as {res['primitives']} polygons: {w1}x{h1} takes {res['tests']:.2f}x the "
          f"primitive tests and {rt['median']:.2f}x the time of {w0}x{h0} (rounds {rt['lo']:.2f}..{rt['hi']:.2f}; "
          f"{px:.0f}x the pixels)",
          ("holds" if abs(res["tests"] / px - 1) <= 0.2 else
           f"does not hold: {res['tests']:.2f}x the tests for {px:.0f}x the pixels")
          + f" (in primitive tests; in time on this machine: {verdict_class(v_time)})", "here")
    d0, d1_ = min(cfg["depths"]), max(cfg["depths"])
    parts, holds_in, fails_in, in_time = [], [], [], []
    for g in depth:
        gt = g["time"]
        parts.append(f"{g['scene']} ({g['primitives']} primitives): max_depth {d1_} against {d0} spawns "
                     f"{g['rays'][d1_] / g['rays'][d0]:.2f}x the rays, {g['tests'][d1_] / g['tests'][d0]:.2f}x "
                     f"the tests, {gt['median']:.2f}x the time (rounds {gt['lo']:.2f}..{gt['hi']:.2f}) for "
                     f"{g['levels_ratio']:.1f}x the levels; tests ~ levels^{g['tests_exponent']:.2f}, time ~ "
                     f"levels^{g['time_exponent']:.2f}; per depth: "
                     + ", ".join(f"{k}: {g['times'][k] * 1e3:.0f} ms" for k in cfg["depths"]))
        (holds_in if abs(g["tests_exponent"] - 1) <= 0.15 else fails_in).append(g)
        v = (timing_verdict(gt["lo"], gt["hi"], (0.8 * g["levels_ratio"], 1.2 * g["levels_ratio"]), g["sample_s"])
             or ("holds" if abs(gt["median"] / g["levels_ratio"] - 1) <= 0.2 else "does not hold"))
        in_time.append(f"{g['scene']}: {verdict_class(v)}")

    def exps(gs):
        return ", ".join(f"{g['scene']}: levels^{g['tests_exponent']:.2f}" for g in gs)
    verdict = ("holds" if not fails_in else
               f"does not hold: the tests grow with the rays actually spawned, which end at misses and diffuse "
               f"surfaces ({exps(fails_in)})" if not holds_in else
               f"holds only where nearly every ray meets a mirror ({exps(holds_in)}): where rays end at misses "
               f"and diffuse surfaces the cost grows with the rays actually spawned ({exps(fails_in)})")
    claim("2", "the method's time is proportional to the depth of the ray tree",
          "brute force, min_weight=0 (no pruning), levels = max_depth + 1; " + "; ".join(parts),
          verdict + f" (in primitive tests; in time on this machine: {'; '.join(in_time)})",
          "here; experiments/scenes/mirror_box.toml")

    # 10. Analytic primitives give better images.
    q = [r for r in pr if r["section"].startswith("Image quality")]
    if q:
        a = next(r for r in q if r["image"] == "tracer, analytic")
        p = next(r for r in q if r["image"].startswith("tracer") and r["image"].endswith("flat"))
        s = next((r for r in q if r["image"].endswith("smooth normals")), None)
        ea, ep = float(a["de2000_mean"]), float(p["de2000_mean"])
        claim("3", "images are much better with the analytic primitive: polygons show intensity "
              "differences at vertices and edges",
              f"CIEDE2000 against Mitsuba's analytic render: analytic mean {ea:.3f} / p99 {float(a['de2000_p99']):.3f}; "
              f"{p['image'][len('tracer, '):]} mean {ep:.2f} / p99 {float(p['de2000_p99']):.1f}"
              + (f"; with smooth normals mean {float(s['de2000_mean']):.2f} / p99 {float(s['de2000_p99']):.1f}"
                 if s else ""),
              "holds" if ea < ep else "does not hold", src_pr + "; [primitives_faceting.png](primitives_faceting.png)")
        sweep = [r for r in pr if r["section"].startswith("Polygons per sphere")
                 and r["polygons_per_sphere"] != "analytic"]
        seen = {}
        for r in sweep:
            seen.setdefault(int(r["polygons_per_sphere"]), r)
        pts = sorted(seen.items())
        good = [n for n, r in pts if float(r["de2000_mean"]) <= 1.0]
        good99 = [n for n, r in pts if float(r["de2000_p99"]) <= 1.0]
        near = min(pts, key=lambda kv: abs(kv[0] - 400))
        claim("3", "about 400 polygons give a reasonable description of a sphere",
              f"at {near[0]} polygons per sphere: CIEDE2000 mean {float(near[1]['de2000_mean']):.2f}, p99 "
              f"{float(near[1]['de2000_p99']):.1f}; mean <= 1 (about one just-noticeable difference) from "
              f"{min(good) if good else 'none'} polygons; p99 <= 1 from {min(good99) if good99 else 'none of'} "
              f"(sweep {pts[0][0]}..{pts[-1][0]})",
              ("holds on average only: the image is within a just-noticeable difference on average, "
               "but silhouettes and highlights stay visibly wrong" if float(near[1]["de2000_mean"]) <= 1 and
               float(near[1]["de2000_p99"]) > 1 else
               "holds" if float(near[1]["de2000_p99"]) <= 1 else "does not hold: the mean error exceeds 1"),
              src_pr + "; [primitives_sweep.png](primitives_sweep.png)")

    # 11. The quadrant decision table of 2.1.1.
    printed = {k: v for k, v in qt.items() if k[0].startswith("paper")}
    done = qt.get(next(k for k in qt if k[0].startswith("completed")))
    total = sum(next(iter(printed.values())).values())
    harmful = {k: v["wrong order"] + v["missing quadrant"] for k, v in printed.items()}
    no_answer = {k: v["no answer"] for k, v in printed.items()}
    extra = {k: v["extra quadrant"] for k, v in printed.items()}
    best = min(printed, key=lambda k: (harmful[k], no_answer[k], extra[k]))
    claim("2.1.1", "the decision table gives the quadrants a ray from quadrant 0 crosses, in order of proximity",
          f"{total} rays in exact arithmetic, 4 readings of the printed table: wrong order or missing quadrant "
          f"{max(harmful.values())}; no answer (empty rows) {min(no_answer.values())}..{max(no_answer.values())}; "
          f"extra quadrant never reached {min(extra.values())}..{max(extra.values())} (least with t, q = "
          f"crossings {best[1]!r} reading, pre-test {best[2]!r}); the completed table: "
          f"{done['exact']} exact, {done['no answer']} no answer",
          ("holds only when t and q are read as crossings ahead of the ray and rays parallel to NS or WE get "
           "the rows the printed table leaves empty" if max(harmful.values()) == 0 and max(no_answer.values()) > 0
           else "holds" if max(harmful.values()) == 0 else "does not hold: it loses quadrants"), src_qt)

    # 12. Path finding over analytic primitives (the conclusion's future work): decided in
    # primitive tests, the verdict in time on this machine quoted beside.
    small, large = spheres[0], spheres[-1]

    def paths_verdict(key):
        if large[key] <= 1:
            return "does not hold"
        if small[key] > 1:
            return "holds"
        return (f"holds only when there are many objects: with {small['primitives']} primitives brute force "
                f"is the cheapest; with {large['primitives']} the octree is {large[key]:.0f}x cheaper")
    # In time the verdict turns on whether the octree beats brute force (1x) at the smallest and
    # largest N, so each spread must lie on one side of 1.
    v_time = next(filter(None, (timing_verdict(r["octree_speedup_lo"], r["octree_speedup_hi"], (1.0,),
                                               r["sample_s"]) for r in (small, large))), "") \
        or paths_verdict("octree_speedup")
    claim("4", "combining path finding with analytic primitives should accelerate the method further",
          "; ".join(f"{r['primitives']} analytic primitives: octree {r['octree_speedup_tests']:.2f}x in tests, "
                    f"{r['octree_speedup']:.2f}x in time ({r['octree_speedup_lo']:.2f}..{r['octree_speedup_hi']:.2f}), "
                    f"BVH {r['bvh_speedup_tests']:.2f}x in tests, {r['bvh_speedup']:.2f}x in time over brute force"
                    for r in spheres),
          paths_verdict("octree_speedup_tests") + f" (in primitive tests; in time on this machine: "
          f"{verdict_class(v_time)})", "here")

    # 13. Analytic primitives beat their tessellations, per kind (section 3 for the sphere): a
    # claim about time (a test of an analytic shape costs more than a triangle's, so the tests
    # do not decide it). Per accelerator: faster when the whole spread lies above 1 and the
    # median beyond SAME_TIME; slower likewise below; "about the same" when the median lies
    # within SAME_TIME of 1 (a ratio near 1 would otherwise flip from run to run); else not
    # distinguishable. The verdict: holds when faster under every accelerator, holds only
    # under some when faster under some (named after the colon, with the others).
    accels = ("brute", "bvh", "octree")
    for r in per_kind:
        side = {a: ratio_side(r[f"{a}_tess_over_analytic"], r[f"{a}_lo"], r[f"{a}_hi"]) for a in accels}
        faster, slower, same, nd = ([a for a in accels if side[a] == k] for k in ("above", "below", "same", "nd"))
        rest = "; ".join(([f"under {', '.join(slower)} the mesh is faster"] if slower else [])
                         + ([f"under {', '.join(same)} about the same (within {100 * (SAME_TIME - 1):.0f} %)"]
                            if same else [])
                         + ([f"under {', '.join(nd)} not distinguishable (the spread straddles 1)"] if nd else []))
        verdict = (timing_verdict(None, None, (), r["sample_s"]) or
                   ("holds" if len(faster) == len(accels) else
                    f"holds only under some accelerators: faster under {', '.join(faster)}; {rest}" if faster else
                    f"does not hold: {rest}" if not nd else
                    f"not distinguishable: {rest}"))
        claim("3", f"analytic primitives render faster than their tessellation ({r['kind']}s)",
              f"nine {r['kind']}s against meshes of {r['triangles_per_shape']} triangles each: the mesh takes "
              + ", ".join(f"{r[f'{a}_tess_over_analytic']:.2f}x ({r[f'{a}_lo']:.2f}..{r[f'{a}_hi']:.2f}) the time under "
                          f"{a}, {r[f'{a}_tests_ratio']:.1f}x the tests" for a in accels),
              verdict, "here")

    # 14. The cost of one intersection test per kind (the 54x counts tests as if alike), against a
    # triangle test measured in the same rounds; "about as much": within 1.5x.
    within = [r["kind"] for r in per_kind if r["test_cost_ratio_hi"] <= 1.5]
    above = [r["kind"] for r in per_kind if r["test_cost_ratio_lo"] > 1.5]
    nd = [r["kind"] for r in per_kind if r["kind"] not in within + above]
    rest = "; ".join(([f"{', '.join(within)} within 1.5x"] if within else [])
                     + ([f"{', '.join(nd)} not distinguishable (the spread straddles 1.5x)"] if nd else []))
    claim("3", "an intersection test with an analytic primitive costs about as much as one with a polygon "
          "(the comparison of section 3 counts tests)",
          "brute force, camera rays, time per test beyond the floor's, against a triangle test in the same rounds: "
          + "; ".join(f"{r['kind']} {r['ns_per_test']:.0f} ns = {r['test_cost_ratio']:.1f}x a triangle's "
                      f"{r['ns_per_triangle_test']:.0f} ns ({r['test_cost_ratio_lo']:.1f}..{r['test_cost_ratio_hi']:.1f})"
                      for r in per_kind),
          timing_verdict(None, None, (), min(r["sample_s"] for r in per_kind)) or
          ("holds" if len(within) == len(per_kind) else
           "does not hold: every analytic test costs more than 1.5 triangle tests" if len(above) == len(per_kind) else
           f"does not hold for {', '.join(above)}: a test costs more than 1.5 triangle tests; {rest}" if above else
           f"holds for {', '.join(within)}: {rest}" if within else
           "not distinguishable: every spread straddles 1.5x"), "here")

    n_hold = sum(verdict_class(r["verdict"]) == "holds" for r in rows)
    n_not = sum(r["verdict"].startswith("does not hold") for r in rows)
    n_open = sum(verdict_class(r["verdict"]) in ("not distinguishable", "not measured long enough") for r in rows)
    headline = (f"{len(rows)} claims: {n_hold} hold, {len(rows) - n_hold - n_not - n_open} hold only under "
                f"conditions, {n_not} do not hold, {n_open} not decided by the timings; "
                f"{100 * frac4:.0f}% of rays enter 4 sibling octants (paper: at most 3)")
    text = f"""
Scene for the measurements made here: {scene_label} (octants, stop rule, children), plus the
six spheres (experiments/scenes/six_spheres.toml) analytic and as polygons, and for the depth
of the ray tree a mirror-heavy scene (experiments/scenes/mirror_box.toml: a closed box of
mirrors with mirror and diffuse spheres, where nearly every ray spawns a reflection); rays =
the first two generations of a {cfg['width']}x{cfg['height']} render (camera rays, shadow rays,
mirror reflections from every hit). {TIMING_NOTE}

Verdict rules. Speedups: *holds* within a factor 1.5 of the paper's figure, *holds only as a
lower bound* when ours is larger still, else *does not hold*. Deterministic counts decide
wherever they exist: the speedups of section 2.3, the 54x, path finding and the growth with
resolution and depth are judged in primitive tests (the cost on a machine where the tests
dominate, as the paper's did), with the verdict in time on this machine quoted beside in
parentheses; the stop rules by wrong rays and pixels. Counts that the paper says are bounded
or zero (octants, wrong rays, children not smaller): *holds* only if never exceeded.
Proportionality: *holds* when the exponent is within 0.15 of 1 (the depth: tests against the
levels of the ray tree, max_depth + 1) or the ratio within 20% of the proportional one.
Images: *holds* when the analytic render's CIEDE2000 to the reference is the smaller. Claims
that only time can decide (analytic shapes against their tessellations, the cost of one test;
the time of the canonical method against N) and every verdict in time (timing_verdict): each
timed sample lasts at least {MIN_SAMPLE_S} s (the render repeats within it), a ratio is taken
round by round over at least 5 interleaved rounds, and it decides only when its whole spread
(lowest..highest round) lies on one side of the threshold: "not distinguishable" otherwise.
Analytic against tessellated, per accelerator: faster (or slower) only when, besides, the
median is more than {100 * (SAME_TIME - 1):.0f} % from 1; a median within it is "about the same",
so that a ratio near 1 does not flip the verdict from run to run.

Sources: {src_sp}, {src_pr}, {src_qt}.

![octants](claims_octants.png)
"""
    stop_cols = ["scene", "accel", "plane", "max_objects", "rays", "wrong_rays_exact", "wrong_rays_paper", "pixels",
                 "wrong_pixels_paper"]
    oct_rows = []
    for name, dd in oct_data.items():
        ms_ = dd["max_siblings"]
        lv = dd["leaves"]
        oct_rows.append(dict(tree=name, rays=dd["rays"], **{f"siblings_{k}": int(ms_[k]) for k in range(5)},
                             leaves_mean=float(lv.mean()), leaves_p99=float(np.percentile(lv, 99)),
                             leaves_max=int(lv.max()), probe_lines=int(dd["probe"]["probe_rays"]),
                             probe_max_siblings=int(dd["probe"]["probe_max_siblings"]),
                             probe_lines_4_siblings=int(dd["probe"]["probe_rays_4_siblings"]),
                             probe_leaves_mean=dd["probe"]["probe_mean_leaves"],
                             probe_leaves_max=int(dd["probe"]["probe_max_leaves"])))
    kid_rows = [dict(scene=n, primitives=k["primitives"], **k["literal"],
                     tracer_splits_rejected=int(k["build"].get("splits_rejected", 0)),
                     tracer_nodes=int(k["build"]["nodes"])) for n, k in kids.items()]
    params = dict(quick=quick, **cfg)
    write_results(NAME, "The paper's claims, measured", params,
                  [("Claims", rows, ["paper_section", "paper_says", "measured", "verdict", "source"]),
                   ("Octants per ray (claim 'at most three')", oct_rows, list(oct_rows[0])),
                   ("The paper's stop rule", stops, stop_cols),
                   ("Children against parents (the literal rule, and the tracer's build)", kid_rows, list(kid_rows[0])),
                   ("Path finding over analytic spheres", spheres, list(spheres[0])),
                   ("Analytic shapes against their tessellations, per kind", per_kind, list(per_kind[0]))],
                  text=text, out_dir=out_dir, headline=headline)
