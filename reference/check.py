"""`tracer check`: a scene judged by Embree (hits) and Mitsuba 3 (image).

For every chosen accelerator and precision it shoots the camera rays (pixel centres) plus
random secondary rays (from the camera rays' hit points into the hemisphere, from inside the
scene's bounds, and aimed at triangle edges and vertices) at the scene's triangles through the
tracer and through Embree, and, when the scene has analytic shapes, the same rays at the whole
scene through the accelerator and through the tracer's brute force (Embree has no analytic
shapes). It renders the scene with the tracer and with Mitsuba 3 and writes both images and a
labelled difference image into a folder.

Brute force and the quadrant scheme test on the order of every primitive per ray: on scenes
of more than SLOW_PRIMS primitives they are checked on a subsample of the rays (at most
SLOW_TESTS ray-primitive tests) and their images are skipped, which the report says
(`full=True` checks everything).

    result = check_scene(scene, camera, ...)      # the whole result as a dict
    print(format_report(result))                   # the printed table and verdict

The command line (arguments, exit statuses) is tracer/cli.py's `tracer check`.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from . import MissingReference
from . import compare

SLOW_ACCELS = ("brute", "quadrant")   # per-ray cost grows with the scene's primitive count
SLOW_PRIMS = 20_000                   # above this many primitives they are subsampled...
SLOW_TESTS = 200_000_000              # ...to at most this many ray-primitive tests for hits

# The tolerances, each with its reason (printed with the table; README copies them).
TOLERANCES = {
    "hit_miss": (0, "a hit/miss disagreement is a wrong answer unless it is a tie: the hit "
                    "lies within the geometric tolerance of an open border, a silhouette or "
                    "the ray interval's ends, where either answer is right"),
    "prim": (0, "a prim_id/geom_id disagreement is a wrong answer unless both hit points "
                "agree and lie on both primitives (a shared edge or vertex), or the nearer hit "
                "only touches its surface (a graze the other side may pass)"),
    "t_err": (compare.T_RTOL, "|dt| |D| |cos| / max(|O|, |P|, t|D|), the two hit points' "
                              "distance across the surface: 2e-6 is ~32 float32 ulps of the "
                              "coordinates; on the same float32-rounded inputs Embree and the "
                              "float32 tracer each err by a few ulps (measured <= 7e-7)"),
    "de2000_mean": (0.1, "mean CIEDE2000 0.1 = a tenth of a just-noticeable difference: only "
                         "isolated pixels may differ"),
    "de2000_p99": (1.0, "99th percentile 1.0: at most 1% of pixels reach a just-noticeable "
                        "difference (silhouettes and shadow edges, where Mitsuba's float32 "
                        "and its ray offsets may flip a sample)"),
}


# ---- rays --------------------------------------------------------------------------------------
def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _sphere_dirs(rng, n):
    d = rng.normal(size=(n, 3))
    return _unit(d)


def scene_extent(scene):
    """(lo, hi) of the scene's geometry in float64 (spheres included), for ray generation."""
    pts = []
    for g in scene.geometries:
        if g.kind == "sphere":
            pts += [g.center - g.radius, g.center + g.radius]
        elif g.vertices is not None and len(g.vertices):
            pts += [g.vertices.min(axis=0), g.vertices.max(axis=0)]
    if not pts:
        return np.zeros(3), np.zeros(3)
    P = np.array(pts)
    return P.min(axis=0), P.max(axis=0)


def probe_rays(scene, camera, width, height, n_secondary=4096, seed=0):
    """Rays for the hit comparison, float32-rounded and returned as float64 (both sides trace
    exactly these): the camera's pixel-centre rays, then n_secondary rays, a half from the
    camera rays' triangle hits (origin moved off the surface by 1e-4 of the scene size, toward
    the incoming ray) into the hemisphere on that side, a quarter from inside the scene's
    bounds in uniform directions, a quarter aimed at random points on triangle edges and at
    vertices. Returns (origins, directions, kinds) with kinds an array of labels."""
    from . import embree

    rng = np.random.default_rng(seed)
    O0, D0 = camera.rays(width, height, 1)
    O0, D0 = O0.reshape(-1, 3), D0.reshape(-1, 3)
    parts = [(O0, D0, "camera")]
    lo, hi = scene_extent(scene)
    size = float(np.max(hi - lo)) or 1.0
    ids, _ = embree.mesh_geometries(scene)
    tris = [(gid, scene.geometries[gid]) for gid in ids if len(scene.geometries[gid].faces)]
    n_hemi, n_box = n_secondary // 2, n_secondary // 4
    n_edge = n_secondary - n_hemi - n_box
    if tris:
        ref = embree.intersect(scene, O0, D0)
        hit = np.flatnonzero(ref.geom_id >= 0)
        if len(hit):
            pick = rng.choice(hit, size=n_hemi)
            P = O0[pick] + ref.t[pick, None] * D0[pick]
            n = _unit(ref.ng[pick])
            side = -np.sign(np.einsum("ij,ij->i", n, D0[pick]))[:, None]
            n = n * np.where(side == 0, 1.0, side)
            d = _sphere_dirs(rng, n_hemi)
            d *= np.sign(np.einsum("ij,ij->i", d, n))[:, None]
            parts.append((P + 1e-4 * size * n, d, "hemisphere"))
        else:
            n_box += n_hemi
    else:
        n_box += n_hemi + n_edge
        n_edge = 0
    pad = 0.05 * size
    parts.append((rng.uniform(lo - pad, hi + pad, size=(n_box, 3)), _sphere_dirs(rng, n_box),
                  "box"))
    if n_edge:
        counts = np.array([len(g.faces) for _, g in tris], float)
        which = rng.choice(len(tris), size=n_edge, p=counts / counts.sum())
        targets = np.empty((n_edge, 3))
        for k, (gid, g) in enumerate(tris):
            sel = np.flatnonzero(which == k)
            f = g.faces[rng.integers(0, len(g.faces), size=len(sel))]
            a = rng.integers(0, 3, size=len(sel))
            V = np.asarray(g.vertices, np.float64)          # a float32 mesh too
            va = V[f[np.arange(len(sel)), a]]
            vb = V[f[np.arange(len(sel)), (a + 1) % 3]]
            s = rng.uniform(size=(len(sel), 1))
            s[rng.uniform(size=len(sel)) < 0.25] = 0.0          # a quarter aimed at vertices
            targets[sel] = va + s * (vb - va)
        d = _sphere_dirs(rng, n_edge)
        parts.append((targets - d * rng.uniform(0.1, 1.0, size=(n_edge, 1)) * size, d, "edge"))
    O = np.concatenate([p[0] for p in parts])
    D = np.concatenate([p[1] for p in parts])
    kinds = np.concatenate([np.full(len(p[0]), p[2]) for p in parts])
    O, D = embree.round_rays(O, D)
    return O, D, kinds


# ---- the check ---------------------------------------------------------------------------------
def _time_render(fn, repeats):
    """(result, median seconds) after one untimed warm-up."""
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, float(np.median(times)) if times else math.nan


def primitive_count(scene) -> int:
    """Triangles plus analytic shapes: what brute force tests per ray."""
    return sum(len(g.faces) if g.kind == "mesh" else 1 for g in scene.geometries)


def slow_on(scene, accel, full=False) -> bool:
    """Whether `accel` is subsampled (hits) and skipped (images) on this scene."""
    return not full and accel in SLOW_ACCELS and primitive_count(scene) > SLOW_PRIMS


def ray_subset(n_rays, n_prims):
    """Evenly spread indices of at most SLOW_TESTS / n_prims rays (at least 256)."""
    m = max(256, SLOW_TESTS // max(n_prims, 1))
    return np.arange(n_rays) if m >= n_rays else np.linspace(0, n_rays - 1, m).astype(np.int64)


def check_hits(scene, O, D, accels, precisions, accel_params=None, full=False, step=None):
    """Rows of hit agreement: per accelerator and precision, against Embree on the float32
    triangles, and against brute force on the whole scene when it has analytic shapes.
    Accelerators that slow_on() the scene use ray_subset()'s rays (row["subsampled"] says so),
    as does the brute-force reference then. `step(label)` is called before each comparison."""
    from . import embree

    accel_params = accel_params or {}
    step = step or (lambda label: None)
    rows = []
    _, others = embree.mesh_geometries(scene)
    tri_scene, _ = embree.triangle_scene(scene)
    have_tris = any(len(g.faces) for g in tri_scene.geometries)
    every = np.arange(len(O))
    few = ray_subset(len(O), primitive_count(scene))
    refs = {}            # (reference, precision, subsampled) -> Hits

    def reference(kind, precision, rays):
        key = (kind, precision, len(rays))
        if key not in refs:
            if kind == "embree":
                refs[key] = embree.intersect(tri_scene, O[rays], D[rays])
            else:
                refs[key] = scene.intersect(O[rays], D[rays], accel="brute", precision=precision)
        return refs[key]

    brute_rays = few if slow_on(scene, "brute", full) else every
    for accel in accels:
        params = accel_params.get(accel, {})
        rays = few if slow_on(scene, accel, full) else every
        for precision in precisions:
            if have_tris:
                step(f"hits {accel} {precision} vs embree")
                ours = tri_scene.intersect(O[rays], D[rays], accel=accel, precision=precision,
                                           **params)
                rep = compare.hits(ours, reference("embree", precision, rays), O[rays], D[rays],
                                   scene=tri_scene)
                rows.append(dict(accel=accel, precision=precision, reference="embree",
                                 geometry="triangles", subsampled=len(rays) < len(O), **rep))
            if others and accel != "brute":
                step(f"hits {accel} {precision} vs brute")
                sub = brute_rays if len(brute_rays) < len(rays) else rays
                ours = scene.intersect(O[sub], D[sub], accel=accel, precision=precision, **params)
                rep = compare.hits(ours, reference("brute", precision, sub), O[sub], D[sub],
                                   scene=scene)
                rows.append(dict(accel=accel, precision=precision, reference="brute",
                                 geometry="all", subsampled=len(sub) < len(O), **rep))
    return rows


def check_images(scene, camera, width, height, spp, max_depth, accels, precisions, out_dir,
                 name, accel_params=None, repeats=3, step=None):
    """Rows of image agreement (one per accelerator and precision) against one Mitsuba render,
    and the paths written. `step(label)` is called before each render."""
    import tracer as tr

    from . import mitsuba as ref_mitsuba

    accel_params = accel_params or {}
    step = step or (lambda label: None)
    timing = {}
    step("image mitsuba")
    ref = ref_mitsuba.render(scene, camera, width, height, spp=spp, max_depth=max_depth,
                             timing=timing)
    mitsuba_first = timing["render"]
    mitsuba_warm = math.nan
    if ref_mitsuba.variant() != ref_mitsuba.SCALAR_VARIANT:     # JIT: time a warm run too
        ref_mitsuba.render(scene, camera, width, height, spp=spp, max_depth=max_depth,
                           timing=timing)
        mitsuba_warm = timing["render"]
    paths = {}
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        np.save(out_dir / f"{name}_mitsuba.npy", ref)
        compare.write_png(out_dir / f"{name}_mitsuba.png", compare.srgb8(ref))
        paths["mitsuba"] = str(out_dir / f"{name}_mitsuba.png")
    rows = []
    for accel in accels:
        params = accel_params.get(accel, {})
        for precision in precisions:
            step(f"image {accel} {precision}")
            img, seconds = _time_render(
                lambda: tr.render(scene, camera, width, height, spp=spp, max_depth=max_depth,
                                  accel=accel, precision=precision, progress=False, **params),
                repeats)
            metrics = compare.images(img, ref)
            row = dict(accel=accel, precision=precision, tracer_s=seconds,
                       mitsuba_s=mitsuba_first, mitsuba_warm_s=mitsuba_warm, **metrics)
            if out_dir is not None:
                stem = f"{name}_tracer_{accel}_{precision}"
                np.save(out_dir / f"{stem}.npy", img)
                compare.write_png(out_dir / f"{stem}.png", compare.srgb8(img))
                row["diff_png"] = compare.diff_image(img, ref, out_dir / f"{name}_diff_{accel}_"
                                                     f"{precision}.png")
                paths.setdefault("tracer", str(out_dir / f"{stem}.png"))
            rows.append(row)
    return rows, paths


def check_scene(scene, camera, width=64, height=48, spp=4, max_depth=5, accels=None,
                precisions=("float64",), n_rays=4096, seed=0, out_dir=None, name="scene",
                accel_params=None, images=True, repeats=3, full=False, progress=None) -> dict:
    """The whole check as a dict: settings, hit rows, image rows, `not_comparable` (why no
    image was compared, if none was), `skipped` (what slow_on() left out), failures (a list
    of messages) and ok (no failure). `accel_params`: accelerator -> its parameters.
    `progress`: a bar on stderr (None: only on a terminal)."""
    import tracer as tr
    from tqdm import tqdm

    from . import mitsuba as ref_mitsuba

    accels = list(accels or tr.accelerators())
    result = dict(name=name, width=width, height=height, spp=spp, max_depth=max_depth,
                  accels=accels, precisions=list(precisions), rays=n_rays, seed=seed)
    from . import embree
    result["analytic"] = [f"{i} ({k})" for i, k in embree.mesh_geometries(scene)[1]]
    slow = [a for a in accels if slow_on(scene, a, full)]
    images_to_do = [a for a in accels if a not in slow] if images else []
    n_steps = len(accels) * len(precisions) * (1 + bool(result["analytic"])) + \
        (1 + len(images_to_do) * len(precisions) if images_to_do else 0)
    bar = tqdm(total=n_steps, desc="tracer check", unit="step", file=sys.stderr, leave=False,
               disable=None if progress is None else not progress)

    def step(label):
        bar.set_postfix_str(label, refresh=False)
        bar.update(1)

    try:
        O, D, kinds = probe_rays(scene, camera, width, height, n_rays, seed)
        result["ray_kinds"] = {k: int(np.count_nonzero(kinds == k)) for k in np.unique(kinds)}
        n_prims = primitive_count(scene)
        n_sub = len(ray_subset(len(O), n_prims))
        rays = f"on {n_sub} of {len(O)} rays" if n_sub < len(O) else "on every ray"
        result["skipped"] = [f"{a}: the scene has {n_prims} primitives (> {SLOW_PRIMS}): hits "
                             f"checked {rays}, image skipped (--full checks everything)"
                             for a in slow]
        t0 = time.perf_counter()
        result["hits"] = check_hits(scene, O, D, accels, precisions, accel_params, full, step)
        result["hits_s"] = time.perf_counter() - t0
        bad = ref_mitsuba.unsupported_geometries(scene)
        result["not_comparable"] = [f"geometry {i} ({k}) has no Mitsuba counterpart (try "
                                    f"--tessellate N)" for i, k in bad]
        result["images"], result["paths"] = [], {}
        if images and not images_to_do:
            result["not_comparable"].append("every accelerator's image was skipped")
        elif images and not bad:
            try:
                result["images"], result["paths"] = check_images(
                    scene, camera, width, height, spp, max_depth, images_to_do, precisions,
                    out_dir, name, accel_params, repeats, step)
                result["mitsuba"] = ref_mitsuba.info()
            except MissingReference as exc:
                result["not_comparable"].append(str(exc))
    finally:
        bar.close()
    result["failures"] = failures(result)
    result["ok"] = not result["failures"]
    return result


def failures(result) -> list[str]:
    """One message per broken tolerance."""
    out = []
    for r in result["hits"]:
        tag = f"{r['accel']} {r['precision']} vs {r['reference']}"
        if r["hit_miss"] > TOLERANCES["hit_miss"][0]:
            out.append(f"{tag}: {r['hit_miss']} hit/miss disagreements ({r['cracks']} cracks), "
                       f"e.g. rays {r['examples']['hit_miss'][:5]}")
        if r["prim"] > TOLERANCES["prim"][0]:
            out.append(f"{tag}: {r['prim']} prim_id disagreements that are not ties, "
                       f"e.g. rays {r['examples']['prim'][:5]}")
        if r["t_err_max"] > TOLERANCES["t_err"][0]:
            out.append(f"{tag}: t error {r['t_err_max']:.2e} > {TOLERANCES['t_err'][0]:g} "
                       f"({r['n_t_over']} rays), e.g. rays {r['examples']['t'][:5]}")
    for r in result["images"]:
        tag = f"image {r['accel']} {r['precision']}"
        for key in ("de2000_mean", "de2000_p99"):
            if not r[key] <= TOLERANCES[key][0]:
                where = f"; see {r['diff_png']}" if r.get("diff_png") else ""
                out.append(f"{tag}: {key} {r[key]:.3f} > {TOLERANCES[key][0]:g} (worst pixel "
                           f"row, col {r['worst_pixel']}){where}")
    return out


# ---- report --------------------------------------------------------------------------------------
def _table(header, rows):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(str(h).rjust(w) for h, w in zip(header, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(str(c).rjust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def format_report(result) -> str:
    lines = [f"tracer check {result['name']}: {result['width']}x{result['height']}, "
             f"spp {result['spp']}, max_depth {result['max_depth']}, rays: " +
             ", ".join(f"{v} {k}" for k, v in result["ray_kinds"].items()) +
             f" (seed {result['seed']})"]
    if result.get("mitsuba"):
        m = result["mitsuba"]
        lines.append(f"Mitsuba {m['mitsuba']} variant {m['variant']} ({m['reason']}), "
                     f"integrator {m['integrator']}")
    if result.get("analytic"):
        lines.append(f"analytic geometries {', '.join(result['analytic'])} have no Embree "
                     f"counterpart: checked against the tracer's brute force on the whole scene")
    lines.append("")
    rows = []
    for r in result["hits"]:
        rows.append([r["accel"], r["precision"], f"{r['reference']} ({r['geometry']})",
                     f"{r['rays']}{' (subsample)' if r.get('subsampled') else ''}",
                     r["hit_miss"], r["hit_miss_ties"], r["prim"], r["prim_ties"],
                     f"{r['t_err_max']:.1e}", f"{r['t_rel_max']:.1e}",
                     "ok" if r["ok"] else "FAIL"])
    if rows:
        lines.append(_table(["accel", "precision", "reference", "rays", "hit/miss", "ties",
                             "prim_id", "ties", "t err", "t rel", ""], rows))
    rows = []
    for r in result["images"]:
        ok = r["de2000_mean"] <= TOLERANCES["de2000_mean"][0] and \
            r["de2000_p99"] <= TOLERANCES["de2000_p99"][0]
        warm = "" if math.isnan(r["mitsuba_warm_s"]) else f" / {r['mitsuba_warm_s']:.3f}"
        rows.append([r["accel"], r["precision"], f"{r['de2000_mean']:.4f}",
                     f"{r['de2000_p99']:.3f}", f"{r['max_abs']:.2e}", r["n_over"],
                     f"{r['tracer_s']:.4f}", f"{r['mitsuba_s']:.3f}{warm}", "ok" if ok else "FAIL"])
    if rows:
        lines += ["", _table(["image", "precision", "dE00 mean", "dE00 p99", "max abs",
                              f"dE00>{compare.DE_THRESHOLD:g}", "tracer s",
                              "mitsuba s (first / warm)", ""], rows)]
    for msg in result["not_comparable"]:
        lines.append(f"image: not compared: {msg}")
    for msg in result.get("skipped", []):
        lines.append(f"left out: {msg}")
    if result["paths"]:
        lines.append("images: " + ", ".join(f"{k} {v}" for k, v in result["paths"].items()) +
                     "; difference images *_diff_*.png")
    lines += ["", "tolerances:"]
    for key, (value, why) in TOLERANCES.items():
        lines.append(f"  {key} <= {value:g}: {why}")
    lines.append("")
    if result["failures"]:
        lines.append("FAILED:")
        lines += [f"  {m}" for m in result["failures"]]
    elif not result["images"]:
        lines.append("hits: all tolerances hold; image: NOT COMPARED (see above)")
    else:
        lines.append("all tolerances hold")
    return "\n".join(lines)
