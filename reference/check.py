"""`tracer check`: a scene file judged by Embree (hits) and Mitsuba 3 (image).

    tracer check SCENE.toml [--size WxH] [--spp N] [--accel NAME ...] [--precision P ...]
                            [--depth N] [--rays N] [--seed S] [-o DIR]

For every chosen accelerator and precision it shoots the camera rays (pixel centres) plus
random secondary rays (from the camera rays' hit points into the hemisphere, from inside the
scene's bounds, and aimed at triangle edges and vertices) at the scene's triangles through the
tracer and through Embree, and, when the scene has analytic shapes, the same rays at the whole
scene through the accelerator and through the tracer's brute force (Embree has no analytic
shapes). It renders the scene with the tracer and with Mitsuba 3, writes both images and a
difference image into DIR, prints one table with the tolerances and their reasons, and exits
with status 1 when a tolerance is broken (2 for a bad scene file or bad arguments).

From Python: `check_scene(scene, camera, ...)` returns the whole result as a dict;
`format_report(result)` is the printed text; `add_arguments(parser)` adds the options to an
argparse parser, and `main(argv)` takes a list of strings or a parsed Namespace.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from tracer.cli import depth, nonnegative_int, parse_size   # the argument types of `tracer render`

from . import MissingReference
from . import compare

EXIT_OK, EXIT_TOLERANCE, EXIT_USAGE = 0, 1, 2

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
            va = g.vertices[f[np.arange(len(sel)), a]]
            vb = g.vertices[f[np.arange(len(sel)), (a + 1) % 3]]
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


def check_hits(scene, O, D, accels, precisions, accel_params=None):
    """Rows of hit agreement: per accelerator and precision, against Embree on the float32
    triangles, and against brute force on the whole scene when it has analytic shapes."""
    from . import embree

    accel_params = accel_params or {}
    rows = []
    _, others = embree.mesh_geometries(scene)
    tri_scene, _ = embree.triangle_scene(scene)
    have_tris = any(len(g.faces) for g in tri_scene.geometries)
    ref_tri = embree.intersect(tri_scene, O, D) if have_tris else None
    ref_brute = {}
    for accel in accels:
        params = accel_params.get(accel, {})
        for precision in precisions:
            if have_tris:
                ours = tri_scene.intersect(O, D, accel=accel, precision=precision, **params)
                rep = compare.hits(ours, ref_tri, O, D, scene=tri_scene)
                rows.append(dict(accel=accel, precision=precision, reference="embree",
                                 geometry="triangles", **rep))
            if others and accel != "brute":
                if precision not in ref_brute:
                    ref_brute[precision] = scene.intersect(O, D, accel="brute", precision=precision)
                ours = scene.intersect(O, D, accel=accel, precision=precision, **params)
                rep = compare.hits(ours, ref_brute[precision], O, D, scene=scene)
                rows.append(dict(accel=accel, precision=precision, reference="brute",
                                 geometry="all", **rep))
    return rows


def check_images(scene, camera, width, height, spp, max_depth, accels, precisions, out_dir,
                 name, accel_params=None, repeats=3):
    """Rows of image agreement (one per accelerator and precision) against one Mitsuba render,
    and the paths written."""
    import tracer as tr

    from . import mitsuba as ref_mitsuba

    accel_params = accel_params or {}
    timing = {}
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
                accel_params=None, images=True, repeats=3) -> dict:
    """The whole check as a dict: settings, hit rows, image rows, failures (a list of
    messages) and ok."""
    import tracer as tr

    from . import mitsuba as ref_mitsuba

    accels = list(accels or tr.accelerators())
    result = dict(name=name, width=width, height=height, spp=spp, max_depth=max_depth,
                  accels=accels, precisions=list(precisions), rays=n_rays, seed=seed)
    from . import embree
    result["analytic"] = [f"{i} ({k})" for i, k in embree.mesh_geometries(scene)[1]]
    O, D, kinds = probe_rays(scene, camera, width, height, n_rays, seed)
    result["ray_kinds"] = {k: int(np.count_nonzero(kinds == k)) for k in np.unique(kinds)}
    t0 = time.perf_counter()
    result["hits"] = check_hits(scene, O, D, accels, precisions, accel_params)
    result["hits_s"] = time.perf_counter() - t0
    bad = ref_mitsuba.unsupported_geometries(scene)
    result["not_comparable"] = [f"geometry {i} ({k}) has no Mitsuba counterpart" for i, k in bad]
    result["images"], result["paths"] = [], {}
    if images and not bad:
        result["images"], result["paths"] = check_images(
            scene, camera, width, height, spp, max_depth, accels, precisions, out_dir, name,
            accel_params, repeats)
        result["mitsuba"] = ref_mitsuba.info()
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
        rows.append([r["accel"], r["precision"], f"{r['reference']} ({r['geometry']})", r["rays"],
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
        lines.append(f"image: not comparable: {msg}")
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
    else:
        lines.append("all tolerances hold")
    return "\n".join(lines)


# ---- command line --------------------------------------------------------------------------------
def _spp(text):
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1 or math.isqrt(n) ** 2 != n:
        raise argparse.ArgumentTypeError(f"expected a square number of samples (1, 4, 9, ...), "
                                         f"got {text!r}")
    return n


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add `tracer check`'s arguments to an argparse parser (or subparser)."""
    parser.add_argument("scene", type=Path, metavar="SCENE.toml")
    parser.add_argument("--size", type=parse_size, default=(64, 48), metavar="WxH",
                        help="image size and camera-ray grid (default 64x48)")
    parser.add_argument("--spp", type=_spp, default=4, metavar="N",
                        help="samples per pixel, a square (default 4)")
    parser.add_argument("--accel", nargs="+", action="extend", metavar="NAME",
                        help="accelerators to check (default: all of tr.accelerators())")
    parser.add_argument("--precision", nargs="+", action="extend",
                        choices=["float32", "float64"], help="precisions (default float64)")
    parser.add_argument("--depth", type=depth, metavar="N",
                        help="max_depth (default: the scene file's)")
    parser.add_argument("--rays", type=nonnegative_int, default=4096, metavar="N",
                        help="random secondary rays besides the camera rays (default 4096)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random rays (default 0)")
    parser.add_argument("--tessellate", type=nonnegative_int, metavar="N",
                        help="check the scene with every analytic shape as a mesh of about N "
                             "triangles (Mitsuba has no superellipsoids, conoids or cylindroids)")
    parser.add_argument("-o", "--output", type=Path, default=Path("check-out"), metavar="DIR",
                        help="folder for the images (default ./check-out)")
    return parser


def build_parser() -> argparse.ArgumentParser:
    return add_arguments(argparse.ArgumentParser(
        prog="tracer check", description="Check a scene file's hits against Embree and its "
        "image against Mitsuba 3; exit status 1 when a tolerance is broken."))


def main(argv=None) -> int:
    """Run `tracer check`; argv is a list of strings (default sys.argv[1:]) or a Namespace."""
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    import tracer as tr
    from tracer.sceneio import SceneFileError, load_scene

    try:
        scene, camera, settings = load_scene(args.scene, tessellate=getattr(args, "tessellate", None) or None)
    except SceneFileError as exc:
        print(f"tracer check: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    accels = list(getattr(args, "accel", None) or tr.accelerators())
    unknown = [a for a in accels if a not in tr.accelerators()]
    if unknown:
        print(f"tracer check: error: unknown accelerator {', '.join(unknown)}; valid: "
              f"{', '.join(tr.accelerators())}", file=sys.stderr)
        return EXIT_USAGE
    width, height = getattr(args, "size", None) or (64, 48)
    depth = getattr(args, "depth", None)
    try:
        result = check_scene(scene, camera, width, height, spp=getattr(args, "spp", None) or 4,
                             max_depth=settings["max_depth"] if depth is None else depth,
                             accels=accels,
                             precisions=getattr(args, "precision", None) or ["float64"],
                             n_rays=getattr(args, "rays", 4096), seed=getattr(args, "seed", 0),
                             out_dir=getattr(args, "output", None) or Path("check-out"),
                             name=Path(args.scene).stem)
    except MissingReference as exc:
        print(f"tracer check: error: {exc}", file=sys.stderr)
        return EXIT_TOLERANCE
    print(format_report(result))
    return EXIT_OK if result["ok"] else EXIT_TOLERANCE


if __name__ == "__main__":
    sys.exit(main())
