"""results/stability.md and .csv: numerical stability at the extremes (issue 7).

    python -m experiments stability [--quick]

One row per hard case: what is measured, the tracer in float32 and float64, Embree (float32,
triangles only) and Mitsuba 3 (images; its analytic spheres through `ray_intersect`) where the
case applies, the error of t in ulps against a high-precision reference where there is one,
and a verdict. docs/stability.md says what each case means; tests/test_stability.py runs the
same cases (our columns only, small sizes) as parametrised tests.

High-precision reference. Every system is judged on the inputs it actually computes with: the
scene and the rays rounded to its precision, directions normalised as the tracer's ray set-up
does (tr_query.c ray_init), so a reported error is the error of the intersection routine, not
of rounding the inputs. Triangles: t, the barycentrics and hit/miss in exact rational
arithmetic (fractions.Fraction); spheres: mpmath at 50 digits. Errors in ulps are |t - t_ref|
over the spacing of the system's own floating-point type at t_ref (float32 for Embree and
Mitsuba). Hit/miss is compared outside a band of BAND_ULPS ulps around the silhouette or edge,
where the exact answer on rounded inputs is decided by the last bits.

Verdicts: `pass` when our value is within the row's limit (stated in the row) in both
precisions, else `FAIL`; then, per reference, whether our float32 (the reference's own
precision) beats, matches or trails it: lower is better everywhere; `matches` means within
10 % or the row's absolute tolerance.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

import tracer as tr
from tracer.shapes import icosphere

NAME = "stability"
SEED = 7
BAND_ULPS = 64
FAR = np.array([148376.0, 1234.0, -223423.0])      # Embree's verify.cpp WatertightTest
EMBREE_ALLOWED = 2e-5                                # Embree allows 0.002 % failures
PRECISIONS = ("float32", "float64")
REAL = {"float32": np.float32, "float64": np.float64}


# ---- geometry ---------------------------------------------------------------------------------
def unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):     # rows of misses are NaN anyway
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ball_points(rng, n, center, radius):
    """n points uniform in a ball."""
    return (np.asarray(center, float) + radius * unit(rng.normal(size=(n, 3)))
            * rng.uniform(0, 1, (n, 1)) ** (1 / 3))


def rounded(a, precision):
    """a as the given precision stores it, back in float64."""
    return np.asarray(a, float).astype(REAL[precision]).astype(np.float64)


def kernel_rays(O, D, precision):
    """The rays the tracer's kernels see (tr_query.c ray_init): origins rounded to `real`,
    directions normalised in double after scaling by the largest component, then rounded;
    and the direction lengths l (kernel t = API t * l)."""
    O = np.asarray(O, float)
    D = np.asarray(D, float)
    m = np.max(np.abs(D), axis=1, keepdims=True)
    s = D / m
    q = np.sqrt(s[:, 0] * s[:, 0] + s[:, 1] * s[:, 1] + s[:, 2] * s[:, 2])[:, None]
    return rounded(O, precision), rounded(s / q, precision), (m * q)[:, 0]


def ulps(t, t_ref, precision):
    """|t - t_ref| in ulps of the precision at t_ref (only where both are finite)."""
    t, t_ref = np.asarray(t, float), np.asarray(t_ref, float)
    ok = np.isfinite(t) & np.isfinite(t_ref)
    sp = np.spacing(np.abs(t_ref[ok]).astype(REAL[precision])).astype(float)
    return np.abs(t[ok] - t_ref[ok]) / sp


def winding_numbers(P, V, F):
    """Generalised winding number of a closed mesh at points P (van Oosterom & Strackee solid
    angles, float64): 1 inside, 0 outside, 1/2 on the surface."""
    w = np.zeros(len(P))
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    for i0 in range(0, len(P), 512):
        p = P[i0:i0 + 512, None, :]
        a, b, c = A[None] - p, B[None] - p, C[None] - p
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ijk,ijk->ij", a, b) * lc
               + np.einsum("ijk,ijk->ij", b, c) * la + np.einsum("ijk,ijk->ij", c, a) * lb)
        w[i0:i0 + 512] = np.sum(2 * np.arctan2(det, den), axis=1) / (4 * np.pi)
    return w


# ---- exact and high-precision references --------------------------------------------------------
def _fr(x):
    return Fraction(float(x))


def ref_triangle(O, D, v0, v1, v2):
    """Exact (rational) hit of rays with one triangle, on exactly these float inputs. Returns
    t (inf on a miss or behind the origin) and the distance of the hit to the triangle's border
    in barycentric units (min(b0, b1, b2), negative outside; nan when the ray is parallel)."""
    v = [[_fr(x) for x in p] for p in (v0, v1, v2)]
    e1 = [v[1][k] - v[0][k] for k in range(3)]
    e2 = [v[2][k] - v[0][k] for k in range(3)]
    n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]]
    nn = sum(x * x for x in n)
    t_out = np.full(len(O), np.inf)
    b_out = np.full(len(O), np.nan)
    if nn == 0:
        return t_out, np.full(len(O), -1.0)
    for i in range(len(O)):
        o = [_fr(x) for x in O[i]]
        d = [_fr(x) for x in D[i]]
        den = sum(n[k] * d[k] for k in range(3))
        if den == 0:
            continue
        t = sum(n[k] * (v[0][k] - o[k]) for k in range(3)) / den
        p = [o[k] + t * d[k] - v[0][k] for k in range(3)]
        # barycentrics from p = b1 e1 + b2 e2 (projected on the normal's frame)
        c1 = [p[1] * e2[2] - p[2] * e2[1], p[2] * e2[0] - p[0] * e2[2], p[0] * e2[1] - p[1] * e2[0]]
        c2 = [e1[1] * p[2] - e1[2] * p[1], e1[2] * p[0] - e1[0] * p[2], e1[0] * p[1] - e1[1] * p[0]]
        b1 = sum(c1[k] * n[k] for k in range(3)) / nn
        b2 = sum(c2[k] * n[k] for k in range(3)) / nn
        bmin = min(1 - b1 - b2, b1, b2)
        b_out[i] = float(bmin)
        if bmin >= 0 and t >= 0:
            t_out[i] = float(t)
    return t_out, b_out


def ref_sphere(O, D, c, r, digits=50):
    """Nearest t >= 0 of rays with a sphere (mpmath), on exactly these float inputs, and the
    signed relative distance of the ray's line to the silhouette, (dist - r) / r."""
    import mpmath as mp
    mp.mp.dps = digits
    cc = [mp.mpf(float(x)) for x in c]
    rr = mp.mpf(float(r))
    t_out = np.full(len(O), np.inf)
    g_out = np.zeros(len(O))
    for i in range(len(O)):
        f = [mp.mpf(float(O[i, k])) - cc[k] for k in range(3)]
        d = [mp.mpf(float(D[i, k])) for k in range(3)]
        a = sum(x * x for x in d)
        b = sum(f[k] * d[k] for k in range(3))
        ff = sum(x * x for x in f)
        perp2 = ff - b * b / a
        g_out[i] = float((mp.sqrt(max(perp2, 0)) - rr) / rr)
        disc = b * b - a * (ff - rr * rr)
        if disc < 0:
            continue
        s = mp.sqrt(disc)
        t0, t1 = (-b - s) / a, (-b + s) / a
        if t0 >= 0:
            t_out[i] = float(t0)
        elif t1 >= 0:
            t_out[i] = float(t1)
    return t_out, g_out


# ---- the references' own queries ------------------------------------------------------------------
def _have(module):
    try:
        __import__(module)
        return True
    except ImportError:
        return False


def embree_hits(scene, O, D, tfar=np.inf):
    """Embree on the float32-rounded triangles and rays (reference.embree)."""
    from reference import embree
    tri, _ = embree.triangle_scene(scene)
    O32, D32 = embree.round_rays(O, D)
    return embree.intersect(tri, O32, D32, tfar=tfar), O32, D32


_MI = {}


def mitsuba_module():
    """mitsuba, with the reference's variant chosen (llvm_ad_rgb when a libLLVM works)."""
    if "mi" not in _MI:
        from reference import mitsuba as rm
        rm.variant()
        import mitsuba as mi
        _MI["mi"] = mi
    return _MI["mi"]


def mitsuba_sphere_t(O, D, c, r):
    """Mitsuba's analytic sphere: t of ray_intersect_preliminary on float32 rays (inf = miss)."""
    mi = mitsuba_module()
    scene = mi.load_dict({"type": "scene", "s": {"type": "sphere", "center": [float(x) for x in c],
                                                 "radius": float(r)}})
    O32, D32 = np.asarray(O, np.float32), np.asarray(D, np.float32)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(np.ascontiguousarray(O32[:, k])) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(np.ascontiguousarray(D32[:, k])) for k in range(3)]))
    si = scene.ray_intersect_preliminary(ray)
    valid = np.array(si.is_valid(), bool).reshape(-1)
    t = np.array(si.t, np.float64).reshape(-1)
    return np.where(valid, t, np.inf)


def mitsuba_render(scene, camera, width, height, spp=1, max_depth=5, scale=1.0):
    """reference.mitsuba's scene, with the sensor's near clip scaled with the scene (its fixed
    1e-4 would clip away a scene of size 1e-6)."""
    from reference import mitsuba as rm
    mi = mitsuba_module()
    d = rm.scene_dict(scene, camera, width, height, spp, max_depth)
    d["sensor"]["near_clip"] = 1e-4 * scale
    img = np.array(mi.render(mi.load_dict(d), spp=int(spp), seed=0), dtype=np.float32)
    return np.ascontiguousarray(img[..., :3])


# ---- rows -------------------------------------------------------------------------------------
@dataclass
class Row:
    """One case: our two precisions, the references where they apply, t errors in ulps."""
    case: str
    measure: str
    limit: float                     # our value must be <= limit (both precisions) to pass
    f32: float | None = None
    f64: float | None = None
    embree: float | None = None
    mitsuba: float | None = None
    ulps_f32: float | None = None
    ulps_f64: float | None = None
    ulps_embree: float | None = None
    ulps_mitsuba: float | None = None
    atol: float = 0.0                # |difference| that still `matches` a reference
    note: str = ""
    extra: dict = field(default_factory=dict)

    def put(self, prec: str, value, ulps=None) -> None:
        """Our value (and t error in ulps, if given) for one precision."""
        if prec == "float32":
            self.f32 = value
            if ulps is not None:
                self.ulps_f32 = ulps
        else:
            self.f64 = value
            if ulps is not None:
                self.ulps_f64 = ulps

    def limits(self) -> tuple:
        return tuple(self.limit) if isinstance(self.limit, (tuple, list)) else (self.limit, self.limit)

    def passed(self) -> bool:
        return all(v is not None and np.isfinite(v) and v <= lim
                   for v, lim in zip((self.f32, self.f64), self.limits()))

    def against(self, ref) -> str:
        if ref is None or self.f32 is None:
            return ""
        a, b = float(self.f32), float(ref)
        if abs(a - b) <= max(self.atol, 0.1 * max(abs(a), abs(b))):
            return "matches"
        return "beats" if a < b else "trails"

    def against_ulps(self, ref_ulps) -> str:
        """Our float32 t error against a reference's: matches within 1 ulp or 25 %."""
        if ref_ulps is None or self.ulps_f32 is None:
            return ""
        a, b = float(self.ulps_f32), float(ref_ulps)
        if abs(a - b) <= max(1.0, 0.25 * max(a, b)):
            return "matches"
        return "beats" if a < b else "trails"

    def verdict(self) -> str:
        parts = ["pass" if self.passed() else "FAIL"]
        for name, ref, ref_ulps in (("Embree", self.embree, self.ulps_embree),
                                    ("Mitsuba", self.mitsuba, self.ulps_mitsuba)):
            v = self.against(ref)
            if v:
                u = self.against_ulps(ref_ulps)
                parts.append(f"{v} {name}" + (f" (t: {u})" if u else ""))
        return "; ".join(parts)

    def record(self) -> dict:
        l32, l64 = self.limits()
        out = {"case": self.case, "measure": self.measure,
               "limit": l32 if l32 == l64 else f"{l32:g} (f32), {l64:g} (f64)",
               "ours float32": self.f32, "ours float64": self.f64,
               "Embree": "n/a" if self.embree is None else self.embree,
               "Mitsuba": "n/a" if self.mitsuba is None else self.mitsuba,
               "ulps float32": _dash(self.ulps_f32), "ulps float64": _dash(self.ulps_f64),
               "ulps Embree": _dash(self.ulps_embree), "ulps Mitsuba": _dash(self.ulps_mitsuba),
               "verdict": self.verdict(), "note": self.note}
        out.update(self.extra)
        return out


def _dash(v):
    return "-" if v is None else v


def _max(a):
    a = np.asarray(a, float)
    return float(a.max()) if a.size else 0.0


def _frac(mask):
    mask = np.asarray(mask, bool)
    return float(np.count_nonzero(mask)) / max(1, mask.size)


def _miss_fractions(row, scene, O, D, refs):
    """Fills a watertightness row: the fraction of rays that miss, ours in both precisions
    and Embree's (when it is among the references)."""
    for prec in PRECISIONS:
        row.put(prec, _frac(scene.intersect(O, D, precision=prec).geom_id < 0))
    if "embree" in refs:
        e, _, _ = embree_hits(scene, O, D)
        row.embree = _frac(e.geom_id < 0)
    return row


# ---- scale and distance -------------------------------------------------------------------------
SCALES = [(1e-6, 0.0), (1e-3, 0.0), (1e3, 0.0), (1e6, 0.0), (1.0, 1e3), (1.0, 1e5), (1.0, 1e7)]


def _label(scale, shift):
    return f"scale {scale:g}" + (f", at {shift:g}" if shift else "")


def scale_scene(scale, shift):
    """A lit floor, a tessellated and an analytic sphere (diffuse), the light and camera, all
    scaled by `scale` and moved by `shift` on every axis. The light's intensity scales with
    scale^2, so every radiance equals the unscaled scene's."""
    T = np.full(3, float(shift))
    s = tr.Scene()
    floor = np.array([[-4, 0, -4], [4, 0, -4], [4, 0, 4], [-4, 0, 4.0]])
    s.add_mesh(scale * floor + T, [[0, 2, 1], [0, 3, 2]], material=tr.Diffuse(0.8))
    V, F = icosphere(3, scale, T + scale * np.array([-1.2, 1.3, 0]))
    s.add_mesh(V, F, material=tr.Diffuse(0.7))
    s.add_sphere(T + scale * np.array([1.2, 1.3, 0]), scale, material=tr.Diffuse(0.6))
    s.add_point_light(T + scale * np.array([2.0, 5.0, 3.0]), 40.0 * scale ** 2)
    cam = tr.Camera(tuple(T + scale * np.array([0, 2.5, 6.0])), tuple(T + scale * np.array([0, 0.9, 0])),
                    (0, 1, 0), 45)
    return s, cam


def case_holes(scale, shift, quick=True, refs=()):
    """Rays from random points inside a closed icosphere mesh and an analytic sphere (radius
    `scale`, centre at `shift`) that miss it. Only rays whose origin, rounded to the system's
    precision, is still strictly inside count (at 1e7 float32 has a spacing of 1)."""
    n = 2000 if quick else 40000
    rng = np.random.default_rng(SEED)
    c = np.full(3, float(shift)) + scale * np.array([0.1, 0.2, -0.3])
    V, F = icosphere(3, scale, c)
    mesh, sph = tr.Scene(), tr.Scene()
    mesh.add_mesh(V, F)
    sph.add_sphere(c, scale)
    P = ball_points(rng, n, c, 0.95 * scale)
    D = unit(rng.normal(size=(n, 3)))
    out = {}

    def inside_mesh(Pr, prec):
        Vr = rounded(V, prec)
        cr = Vr.mean(axis=0)
        if np.max(np.abs(Vr - V)) < 1e-3 * scale:
            # the rounded mesh is the mesh (its inradius is 0.996 radii): a distance suffices
            return np.linalg.norm(Pr - cr, axis=1) < 0.97 * scale
        return winding_numbers(Pr - cr, Vr - cr, F) > 0.95

    def inside_sphere(Pr, prec):
        cr, rr = rounded(c, prec), float(REAL[prec](scale))
        return np.linalg.norm(Pr - cr, axis=1) < rr * (1 - 1e-6)

    for prec in PRECISIONS:
        Pr = rounded(P, prec)
        im, isp = inside_mesh(Pr, prec), inside_sphere(Pr, prec)
        hm = mesh.intersect(P, D, precision=prec)
        hs = sph.intersect(P, D, precision=prec)
        miss = np.count_nonzero(im & (hm.geom_id < 0)) + np.count_nonzero(isp & (hs.geom_id < 0))
        out[prec] = miss / max(1, np.count_nonzero(im) + np.count_nonzero(isp))
        out[prec + "_valid"] = int(np.count_nonzero(im) + np.count_nonzero(isp))
    row = Row(f"holes, {_label(scale, shift)}", "fraction of rays from inside (mesh + sphere) that miss",
              limit=0.0, f32=out["float32"], f64=out["float64"], atol=1e-6,
              note=f"{out['float32_valid']} / {out['float64_valid']} rays inside after rounding (f32 / f64)")
    if "embree" in refs:
        im = inside_mesh(rounded(P, "float32"), "float32")
        e, _, _ = embree_hits(mesh, P, D)
        row.embree = np.count_nonzero(im & (e.geom_id < 0)) / max(1, np.count_nonzero(im))
        row.note += "; Embree: the mesh only"
    if "mitsuba" in refs:
        Ok, Dk, _ = kernel_rays(P, D, "float32")
        isp = inside_sphere(Ok, "float32")
        tm = mitsuba_sphere_t(Ok, Dk, rounded(c, "float32"), float(np.float32(scale)))
        row.mitsuba = np.count_nonzero(isp & ~np.isfinite(tm)) / max(1, np.count_nonzero(isp))
        row.note += "; Mitsuba: the analytic sphere only"
    return row


def _camera_hits(scene, cam, w, h, prec):
    O, D = (a.reshape(-1, 3) for a in cam.rays(w, h))
    return O, D, scene.intersect(O, D, precision=prec)


def case_self_hits(scale, shift, quick=True, refs=()):
    """Shadow rays from lit diffuse points, started where the renderer starts them
    (scene.spawn), that hit their own surface (every shape here is convex or flat, so any hit
    of the same geometry on the way to the light is a self-intersection)."""
    w, h = (64, 48) if quick else (160, 120)
    scene, cam = scale_scene(scale, shift)
    light = scene.lights[0][0]
    row = Row(f"self-hits, {_label(scale, shift)}", "fraction of shadow rays from lit points hitting their own surface",
              limit=0.0, atol=1e-6)
    for prec in PRECISIONS:
        O, D, hit = _camera_hits(scene, cam, w, h, prec)
        ok = hit.geom_id >= 0
        P = O + hit.t[:, None] * D
        W = unit(light - P)
        ng = unit(np.where(ok[:, None], hit.ng, 1.0))
        facing = np.where(np.sum(ng * D, axis=1, keepdims=True) < 0, ng, -ng)
        lit = ok & (np.sum(facing * W, axis=1) > 0)
        S = scene.spawn(O, D, W, precision=prec)
        L = light - S
        h2 = scene.intersect(np.where(lit[:, None], S, 0), np.where(lit[:, None], L, 1),
                             tfar=1 - 1e-6, precision=prec)
        frac = _frac((h2.geom_id == hit.geom_id)[lit])
        row.put(prec, frac)
        if prec == "float32" and "embree" in refs:
            # Embree's intersector on our float32 spawn points (triangles only).
            tri_ids = [i for i, g in enumerate(scene.geometries) if g.kind == "mesh"]
            keep = lit & np.isin(hit.geom_id, tri_ids)
            e, _, _ = embree_hits(scene, S[keep], L[keep], tfar=1 - 1e-6)
            row.embree = _frac(e.geom_id == hit.geom_id[keep])
            row.note = "Embree: its intersector from our float32 spawn points, meshes only"
    return row


def _acne_and_diff(img, base):
    """Pixels lit in the unscaled render that lost more than half their radiance (acne), and
    the relative L1 difference of the images."""
    lum, lb = img.sum(axis=2), base.sum(axis=2)
    acne = _frac((lb > 1e-3 * lb.max()) & (lum < 0.5 * lb))
    diff = float(np.abs(img - base).sum() / max(np.abs(base).sum(), 1e-300))
    return acne, diff


_BASE = {}


def _images(scale, shift, quick, refs):
    key = (scale, shift, quick, tuple(refs))
    if key in _BASE:
        return _BASE[key]
    w, h = (64, 48) if quick else (160, 120)
    base_scene, base_cam = scale_scene(1.0, 0.0)
    scene, cam = scale_scene(scale, shift)
    out = {}
    for prec in PRECISIONS:
        base = tr.render(base_scene, base_cam, w, h, precision="float64", max_depth=2, progress=False)
        img = tr.render(scene, cam, w, h, precision=prec, max_depth=2, progress=False)
        out[prec] = _acne_and_diff(img, base)
    if "mitsuba" in refs:
        mbase = _BASE.get(("mitsuba-base", quick))
        if mbase is None:
            mbase = _BASE[("mitsuba-base", quick)] = mitsuba_render(base_scene, base_cam, w, h, max_depth=2)
        out["mitsuba"] = _acne_and_diff(mitsuba_render(scene, cam, w, h, max_depth=2, scale=scale), mbase)
    _BASE[key] = out
    return out


def case_acne(scale, shift, quick=True, refs=()):
    out = _images(scale, shift, quick, refs)
    m = out.get("mitsuba")
    return Row(f"shadow acne, {_label(scale, shift)}",
               "fraction of pixels lit at scale 1 that lose > half their radiance",
               limit=(0.002 if shift < 1e5 else 0.005 if shift < 1e7 else 1.0, 0.002),
               f32=out["float32"][0], f64=out["float64"][0],
               mitsuba=None if m is None else m[0], atol=1e-3,
               note="each system against its own unscaled render" + (
                   "; at 1e7 float32's spacing is the scene's size, so only float64 is held to the limit"
                   if shift >= 1e7 else "; float32's spacing at 1e5 is 0.8 % of the scene: shadow edges "
                   "move by as much (Mitsuba, whose shadow rays start 9 units off, shows the same)"
                   if shift >= 1e5 else ""))


def case_image(scale, shift, quick=True, refs=()):
    out = _images(scale, shift, quick, refs)
    m = out.get("mitsuba")
    row = Row(f"image difference, {_label(scale, shift)}", "relative L1 difference to the unscaled render",
              limit=0.01, f32=out["float32"][1], f64=out["float64"][1],
              mitsuba=None if m is None else m[1], atol=1e-3)
    if shift >= 1e7:
        row.limit = 1.0
        row.note = "float32 spacing at 1e7 is 1 = the scene's size: geometry is quantised"
    return row


# ---- watertightness far from the origin -----------------------------------------------------------
def case_watertight_far(quick=True, refs=()):
    """Embree's WatertightTest: a closed mesh of radius 2 near (148376, 1234, -223423), rays
    from random points inside; a failure is a miss."""
    n = 20000 if quick else 200000
    rng = np.random.default_rng(SEED)
    V, F = icosphere(4, 2.0, FAR)
    scene = tr.Scene()
    scene.add_mesh(V, F)
    P = ball_points(rng, n, FAR, 1.8)
    D = unit(rng.normal(size=(n, 3)))
    row = Row("watertight far from the origin: icosphere (5120 triangles)",
              "fraction of rays from inside that miss", limit=EMBREE_ALLOWED,
              atol=EMBREE_ALLOWED / 2, note=f"{n} rays; Embree's own test allows 2e-5")
    return _miss_fractions(row, scene, P, D, refs)


def case_watertight_plane(quick=True, refs=()):
    """Embree's plane variant: a jittered 32 x 32 grid of quads far from the origin, rays from
    3 units in front towards random points of its interior."""
    n = 20000 if quick else 200000
    rng = np.random.default_rng(SEED + 1)
    k = 32
    xs = np.linspace(-2, 2, k + 1)
    Y, Z = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([rng.uniform(-0.05, 0.05, Y.size), Y.ravel(), Z.ravel()], axis=1) + FAR
    F = []
    for i in range(k):
        for j in range(k):
            a = i * (k + 1) + j
            F += [(a, a + k + 1, a + k + 2), (a, a + k + 2, a + 1)]
    scene = tr.Scene()
    scene.add_mesh(V, np.array(F))
    O = FAR + np.concatenate([np.full((n, 1), -3.0), rng.uniform(-1.9, 1.9, (n, 2))], axis=1)
    T = FAR + np.concatenate([np.zeros((n, 1)), rng.uniform(-1.9, 1.9, (n, 2))], axis=1)
    D = T - O
    row = Row("watertight far from the origin: jittered plane (2048 triangles)",
              "fraction of rays towards the plane that miss", limit=EMBREE_ALLOWED,
              atol=EMBREE_ALLOWED / 2, note=f"{n} rays")
    return _miss_fractions(row, scene, O, D, refs)


# ---- triangles against the exact answer -------------------------------------------------------------
def _triangle_case(row, V, O, D, refs, band=BAND_ULPS):
    """Fill row with wrong hit/miss (outside the band around the edges) and t errors in ulps,
    for our two precisions and Embree, each against the exact answer on its own inputs."""
    scene = tr.Scene()
    scene.add_mesh(V, [[0, 1, 2]])
    nan_count = 0
    for prec in PRECISIONS:
        Ok, Dk, l = kernel_rays(O, D, prec)
        Vr = rounded(V, prec)
        t_ref, bmin = ref_triangle(Ok, Dk, *Vr)
        h = scene.intersect(O, D, precision=prec)
        nan_count += int(np.count_nonzero(~np.isfinite(h.u) | ~np.isfinite(h.v) | np.isnan(h.t)))
        eps = float(np.finfo(REAL[prec]).eps)
        clear = ~(np.abs(bmin) <= band * eps) & np.isfinite(bmin)
        wrong = clear & ((h.geom_id >= 0) != np.isfinite(t_ref))
        err = ulps(h.t * l, t_ref, prec)
        row.put(prec, _frac(wrong), _max(err))
    if "embree" in refs:
        e, O32, D32 = embree_hits(scene, O, D)
        t_ref, bmin = ref_triangle(O32, D32, *rounded(V, "float32"))
        eps = float(np.finfo(np.float32).eps)
        clear = ~(np.abs(bmin) <= band * eps) & np.isfinite(bmin)
        row.embree = _frac(clear & ((e.geom_id >= 0) != np.isfinite(t_ref)))
        row.ulps_embree = _max(ulps(e.t, t_ref, "float32"))
    row.extra["non-finite t/u/v"] = nan_count
    if nan_count:
        row.limit = -1.0        # any NaN fails the row
    return row


def case_near_parallel(angle, quick=True, refs=()):
    """Rays at `angle` (radians) to a triangle's plane, aimed at interior points."""
    n = 300 if quick else 2000
    rng = np.random.default_rng(SEED + 2)
    V = np.array([[-1.0, -1.0, 0.2], [1.3, -0.9, 0.0], [0.1, 1.2, -0.1]])
    nrm = unit(np.cross(V[1] - V[0], V[2] - V[0]))
    b = rng.dirichlet([1, 1, 1], n) * 0.9 + 0.1 / 3
    P = b @ V
    tang = unit(np.cross(nrm, rng.normal(size=(n, 3))))
    D = tang * math.cos(angle) - nrm * math.sin(angle)
    O = P - 3 * D
    O = np.concatenate([O, P + nrm * 3 * math.sin(angle) - 3 * tang * math.cos(angle)])  # + parallel misses
    D = np.concatenate([D, tang])
    row = Row(f"near-parallel rays, {angle:g} rad to the plane",
              "fraction of rays with wrong hit/miss (exact on rounded inputs)",
              limit=(0.0 if angle >= 1e-5 else 0.1, 0.0), atol=0.005,
              note=f"{2 * n} rays (half aimed inside, half parallel above); t's condition "
                   f"number is 1/angle, so ulps grow as 1/angle for every system")
    return _triangle_case(row, V, O, D, refs)


def case_shared_edge(quick=True, refs=()):
    """Rays aimed exactly at points of the shared diagonal of a tilted quad, at angles from
    0.5 to 1e-6 rad to its plane: each must hit one of the two triangles."""
    n = 1000 if quick else 10000
    rng = np.random.default_rng(SEED + 3)
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.2], [1.1, 1.0, 0.5], [0.1, 0.9, 0.3]]) * 3.7 + [0.3, -1.1, 2.9]
    F = np.array([[0, 1, 2], [0, 2, 3]])
    scene = tr.Scene()
    scene.add_mesh(V, F)
    nrm = unit(np.cross(V[1] - V[0], V[2] - V[0]))
    a = rng.uniform(0.02, 0.98, n)
    P = V[0] + a[:, None] * (V[2] - V[0])
    ang = 10 ** rng.uniform(-6, math.log10(0.5), n)
    tang = unit(np.cross(nrm, rng.normal(size=(n, 3))))
    side = np.where(rng.uniform(size=n) < 0.5, 1.0, -1.0)[:, None]
    D = tang * np.cos(ang)[:, None] - side * nrm * np.sin(ang)[:, None]
    O = P - 2 * D
    # ... and rays in the plane, along the edge itself: never a crash or a NaN.
    E = unit(V[2] - V[0])
    O2 = V[0] - (1 + rng.uniform(0, 1, (256, 1))) * E
    O = np.concatenate([O, O2])
    D = np.concatenate([D, np.broadcast_to(E, O2.shape)])
    row = Row("rays through a shared edge, 0.5 to 1e-6 rad to the plane",
              "fraction of rays through the edge that miss both triangles (of those that must hit)", limit=0.0,
              atol=1e-6, note=f"{n} rays, plus 256 rays along the edge in its plane (misses, no NaN); "
                              "must hit: exactly, and clear of the outer border by more than a grazing "
                              "ray's rounding moves it")
    nan = 0

    def exact_hit(Ok, Dk, prec):
        """Rays that must hit: the rounded ray hits the rounded quad exactly, further from the
        quad's outer border than the test's rounding can move a grazing ray's hit point
        (BAND_ULPS ulps of the vertices' distance to the origin, over sin(angle))."""
        Vr = rounded(V, prec)
        t0, t1 = ref_triangle(Ok, Dk, *Vr[F[0]])[0], ref_triangle(Ok, Dk, *Vr[F[1]])[0]
        t = np.where(np.isfinite(t0), t0, t1)
        hit = np.isfinite(t)
        P = Ok + np.where(hit, t, 0)[:, None] * Dk
        border = np.full(len(P), np.inf)
        for i in range(4):
            a, b = Vr[i], Vr[(i + 1) % 4]
            s_ = np.clip(((P - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
            border = np.minimum(border, np.linalg.norm(P - (a + s_[:, None] * (b - a)), axis=1))
        sin = np.abs(unit(Dk) @ nrm)
        reach = np.max(np.abs(Vr[None, :, :] - Ok[:, None, :]), axis=(1, 2))
        slack = BAND_ULPS * float(np.finfo(REAL[prec]).eps) * reach / np.maximum(sin, 1e-300)
        return hit & (border > slack)

    for prec in PRECISIONS:
        h = scene.intersect(O, D, precision=prec)
        nan += int(np.count_nonzero(np.isnan(h.t) | ~np.isfinite(h.u) | ~np.isfinite(h.v)))
        Ok, Dk, _ = kernel_rays(O[:n], D[:n], prec)
        must = exact_hit(Ok, Dk, prec)
        row.put(prec, _frac((h.geom_id[:n] < 0)[must]))
    if "embree" in refs:
        e, O32, D32 = embree_hits(scene, O[:n], D[:n])
        row.embree = _frac((e.geom_id < 0)[exact_hit(O32, D32, "float32")])
    row.extra["non-finite t/u/v"] = nan
    if nan:
        row.limit = -1.0
    return row


def case_sliver(quick=True, refs=()):
    """A sliver of aspect ratio 1e6 (length 1, width 1e-6): rays from above at interior points
    (barycentrics >= 0.02) and at points just outside its long edges."""
    n = 300 if quick else 2000
    rng = np.random.default_rng(SEED + 4)
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1e-6, 0.0]])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    V = V @ R.T + [0.4, 0.7, -0.2]
    b = rng.dirichlet([1, 1, 1], n) * 0.94 + 0.02
    P_in = b @ V
    c = V.mean(axis=0)
    P_out = c + (P_in - c) * rng.uniform(1.5, 3.0, (n, 1))   # outside (scaled about the centroid)
    nrm = unit(np.cross(V[1] - V[0], V[2] - V[0]))
    P = np.concatenate([P_in, P_out])
    D = unit(-nrm + 0.3 * rng.normal(size=(2 * n, 3)))
    O = P - 2 * D
    row = Row("sliver triangle, aspect ratio 1e6", "fraction of rays with wrong hit/miss (exact on rounded inputs)",
              limit=(0.05, 0.0), atol=0.005,
              note=f"{2 * n} rays, half inside, half outside; in float32 the sliver is ~8 ulps "
                   "of its coordinates wide, so v - o's rounding decides (Embree the same)")
    return _triangle_case(row, V, O, D, refs)


def case_tiny_triangle(at_unit, quick=True, refs=()):
    """Triangles of area 1e-20 (edges ~1.5e-10): at the origin, where both precisions keep
    them, and at coordinates ~1, where float32 rounds them to a point (then never hit, no NaN).
    Rays at the centroid and at points outside."""
    n = 200 if quick else 1000
    rng = np.random.default_rng(SEED + 5)
    e = math.sqrt(2e-20)
    base = np.array([[0.0, 0.0, 0.0], [e, 0.0, 0.0], [0.0, e, 0.0]])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    shift = np.array([0.6, -0.7, 0.8]) if at_unit else np.zeros(3)
    V = base @ R.T + shift
    c = V.mean(axis=0)
    nrm = unit(np.cross(V[1] - V[0], V[2] - V[0]))
    P = np.concatenate([np.broadcast_to(c, (n, 3)), c + 3 * e * unit(rng.normal(size=(n, 3)))])
    D = unit(-nrm + 0.5 * rng.normal(size=(2 * n, 3)))
    O = P - D
    where = "at coordinates ~1" if at_unit else "at the origin"
    row = Row(f"triangle of area 1e-20 {where}", "fraction of rays with wrong hit/miss (exact on rounded inputs)",
              limit=(0.0 if at_unit else 0.005, 0.0), atol=0.005,
              note="half at the centroid, half outside, from distance 1" + (
                  "" if at_unit else "; in float32 v - o rounds by 6e-8, 400 times the triangle, "
                  "so the few rounded rays that still hit it exactly are found by luck (Embree the same)"))
    return _triangle_case(row, V, O, D, refs)


# ---- spheres against the high-precision answer ---------------------------------------------------------
def _sphere_case(row, c, r, O, D, refs, band=BAND_ULPS):
    scene = tr.Scene()
    scene.add_sphere(c, r)
    for prec in PRECISIONS:
        Ok, Dk, l = kernel_rays(O, D, prec)
        t_ref, g = ref_sphere(Ok, Dk, rounded(c, prec), float(REAL[prec](r)))
        h = scene.intersect(O, D, precision=prec)
        eps = float(np.finfo(REAL[prec]).eps)
        clear = np.abs(g) > band * eps
        wrong = clear & ((h.geom_id >= 0) != np.isfinite(t_ref))
        err = ulps(h.t * l, t_ref, prec)
        row.put(prec, _frac(wrong), _max(err))
    if "mitsuba" in refs:
        Ok, Dk, _ = kernel_rays(O, D, "float32")     # the same float32 rays as ours
        cr, rr = rounded(c, "float32"), float(np.float32(r))
        t_ref, g = ref_sphere(Ok, Dk, cr, rr)
        tm = mitsuba_sphere_t(Ok, Dk, cr, rr)
        clear = np.abs(g) > band * float(np.finfo(np.float32).eps)
        row.mitsuba = _frac(clear & (np.isfinite(tm) != np.isfinite(t_ref)))
        row.ulps_mitsuba = _max(ulps(tm, t_ref, "float32"))
    return row


def case_sphere_size(radius, distance, quick=True, refs=()):
    """A sphere of the given radius seen from `distance` radii: rays from random directions at
    points of a disc of 1.2 radii about the centre (both hits and misses)."""
    n = 300 if quick else 2000
    rng = np.random.default_rng(SEED + 6)
    c = radius * np.array([0.3, -0.2, 0.1])
    dirs = unit(rng.normal(size=(n, 3)))
    O = c + distance * radius * dirs
    perp = unit(np.cross(dirs, rng.normal(size=(n, 3))))
    T = c + radius * np.sqrt(rng.uniform(0, 1.44, n))[:, None] * perp
    D = T - O
    row = Row(f"sphere of radius {radius:g}, seen from {distance:g} radii",
              "fraction of rays with wrong hit/miss (high precision on rounded inputs)", limit=0.0, atol=0.005,
              note=f"{n} rays; ulps: max over hits (tangent rays are ill-conditioned)")
    return _sphere_case(row, c, radius, O, D, refs)


def case_sphere_tangent(quick=True, refs=()):
    """Rays passing the centre at (1 + delta) radii, |delta| from 1e-12 to 1e-2, both signs:
    the discriminant is ~0."""
    n = 300 if quick else 2000
    rng = np.random.default_rng(SEED + 7)
    c, r = np.array([0.2, 0.1, -0.3]), 1.3
    dirs = unit(rng.normal(size=(n, 3)))
    O = c + 10 * r * dirs
    perp = unit(np.cross(dirs, rng.normal(size=(n, 3))))
    delta = 10 ** rng.uniform(-12, -2, n) * np.where(rng.uniform(size=n) < 0.5, 1, -1)
    T = c + r * (1 + delta)[:, None] * perp
    row = Row("tangent rays to a sphere (discriminant ~0)",
              "fraction of rays with wrong hit/miss outside a 64-ulp band at the silhouette", limit=0.0,
              atol=0.005, note=f"{n} rays from 10 radii; ulps: max over hits, ill-conditioned at tangency")
    return _sphere_case(row, c, r, O, T - O, refs)


# ---- superellipsoids and ruled patches against a long-double reference --------------------------------
LD = np.longdouble
MAX_DIPS = 6          # thin chords searched per ray before a ray counts as ambiguous


def _ld(a):
    return np.asarray(a, dtype=np.float64).astype(LD)


def _pnorm(a, b, p):
    """(a^p + b^p)^(1/p) for a, b >= 0 without overflow (long double)."""
    m = np.maximum(a, b)
    safe = np.where(m > 0, m, LD(1))
    return np.where(m > 0, m * ((a / safe) ** p + (b / safe) ** p) ** (1 / p), LD(0))


def _first_roots(g, t0, t1, start_outside, K=256, iters=70, flat=1e-3, dip=0.5):
    """First root of g(t) (vectorised over rays, long double) in [t0, t1] (g > 0 outside):
    sample K points and take the first change of sign (either way: from outside in, or from
    inside out for an origin inside), then bisect. A thin chord can fall between two samples:
    the first sampled local minimum below `dip` before that change is searched (ternary
    search) and, if it dips below 0, its entry is the root. Returns (t, ambiguous): t = inf
    when there is no root; ambiguous where a sampled |g| comes within `flat` of 0, or a second
    dip precedes the root (grazes the sampling cannot settle)."""
    n = len(t0)
    t = np.full(n, np.inf)
    amb = np.zeros(n, bool)
    ok = t1 > t0
    u = np.linspace(0, 1, K).astype(LD)
    for i0 in range(0, n, 512):
        sl = slice(i0, min(n, i0 + 512))
        a, b = t0[sl], np.where(ok[sl], t1[sl], t0[sl])
        T = a[:, None] + (b - a)[:, None] * u[None, :]
        G = g(sl, T)
        G[start_outside[sl], 0] = np.maximum(G[start_outside[sl], 0], LD(1e-30))
        s0 = G[:, :1] > 0
        change = (G > 0) != s0
        first = np.where(change.any(axis=1), change.argmax(axis=1), K)
        idx = np.arange(len(T))
        k = np.arange(K)[None, :]
        before = k < first[:, None]
        near = (np.abs(G) < flat) & (k < first[:, None] - 1)   # not the crossing's own sample
        # local minima of g (outside, before the first change) that come close to 0
        lm = np.zeros_like(G, dtype=bool)
        lm[:, 1:-1] = (G[:, 1:-1] <= G[:, :-2]) & (G[:, 1:-1] <= G[:, 2:])
        lm[:, -1] = G[:, -1] <= G[:, -2]        # a dip may be cut off by either end of the range
        lm[:, 0] = G[:, 0] <= G[:, 1]
        dips = lm & before & s0 & (G < dip)
        amb[sl] = (near.any(axis=1) | (dips.sum(axis=1) > MAX_DIPS)) & ok[sl]
        # the dips in order, each searched (ternary) for a minimum below 0: the first that
        # goes below 0 holds the first root (a chord thinner than the sampling)
        dipped = np.zeros(len(T), bool)
        c_root = np.zeros(len(T), int)
        tmin_root = np.zeros(len(T), dtype=LD)
        rank = np.cumsum(dips, axis=1) * dips
        rows = np.arange(sl.start, sl.stop)
        for r_ in range(1, MAX_DIPS + 1):
            at = rank == r_
            sub = np.flatnonzero(at.any(axis=1) & ok[sl] & ~dipped)
            if not sub.size:
                break
            c = at[sub].argmax(axis=1)
            lo, hi = T[sub, np.maximum(c - 1, 0)], T[sub, np.minimum(c + 1, K - 1)]
            for _ in range(100):
                m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
                left = g(rows[sub], m1[:, None])[:, 0] < g(rows[sub], m2[:, None])[:, 0]
                hi = np.where(left, m2, hi)
                lo = np.where(left, lo, m1)
            tmin = (lo + hi) / 2
            new = g(rows[sub], tmin[:, None])[:, 0] <= 0
            c_root[sub[new]] = c[new]
            tmin_root[sub[new]] = tmin[new]
            dipped[sub[new]] = True
        has = ((first < K) | dipped) & ok[sl]
        lo = np.where(dipped, T[idx, np.maximum(c_root - 1, 0)],
                      np.where(has, T[idx, np.maximum(first - 1, 0)], a))
        hi = np.where(dipped, tmin_root, np.where(has, T[idx, np.minimum(first, K - 1)], a))
        for _ in range(iters):
            mid = (lo + hi) / 2
            same = (g(sl, mid[:, None])[:, 0] > 0) == s0[:, 0]
            lo = np.where(same, mid, lo)
            hi = np.where(same, hi, mid)
        t[sl] = np.where(has, (lo + hi) / 2, np.inf).astype(np.float64)
    return t, amb


def ref_superellipsoid(O, D, params):
    """First t >= 0 of rays (O, D: the float inputs the kernel sees) with the superellipsoid of
    the kernel's (rounded) parameters: c, M (object from world), W, p1 = 2/e1, p2 = 2/e2
    (tracer/shapes.py Superellipsoid.params), in long double."""
    P = _ld(params)
    c, M, p1, p2 = P[0:3], P[3:12].reshape(3, 3), P[21], P[22]
    q0 = (_ld(O) - c) @ M.T
    dq = _ld(D) @ M.T
    # clip to the object box |q| <= 1 (the surface lies inside it)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (-1 - q0) / dq, (1 - q0) / dq
    lo = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb)).max(axis=1)
    hi = np.where(np.isnan(ta), np.inf, np.maximum(ta, tb)).min(axis=1)
    outside = np.any((dq == 0) & (np.abs(q0) > 1), axis=1)
    start_outside = lo > 0                 # the box is entered ahead: the origin is outside
    lo = np.maximum(lo, LD(0))
    hi = hi + LD(1e-9) * (np.abs(hi) + 1)   # the surface may touch the box: end outside it
    hi = np.where(outside, LD(-1), hi)

    def g(sl, T):
        q = np.abs(q0[sl, None, :] + T[..., None] * dq[sl, None, :])
        return _pnorm(_pnorm(q[..., 0], q[..., 1], p2), q[..., 2], p1) - 1
    return _first_roots(g, lo, hi, start_outside)


def ref_ruled(O, D, params):
    """First t >= 0 of rays with the ruled patch of the kernel's (rounded) parameters
    (tracer/shapes.py RuledPatch.params): a height field z = (1 - v) zA(s) + v zB(s) over
    |x| <= a, 0 <= v <= 1 in object coordinates, in long double."""
    P = _ld(params)
    c, R = P[0:3], P[3:12].reshape(3, 3)
    a, W, s1, zlo, zhi = P[12], P[13], P[14], P[15], P[16]
    NA, NB, kA, kB = P[17:22], P[22:27], int(params[27]), int(params[28])
    xs = a * (1 + s1 * s1) / (2 * s1)
    o = (_ld(O) - c) @ R            # R^T (P - c)
    d = _ld(D) @ R
    lo_b = np.array([-a, -W / 2, zlo], dtype=LD)
    hi_b = np.array([a, W / 2, zhi], dtype=LD)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo_b - o) / d, (hi_b - o) / d
    lo = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb)).max(axis=1)
    hi = np.where(np.isnan(ta), np.inf, np.maximum(ta, tb)).min(axis=1)
    outside = np.any((d == 0) & ((o < lo_b) | (o > hi_b)), axis=1)
    lo = np.maximum(lo, LD(0))
    hi = np.where(outside, LD(-1), hi)

    def poly(coef, x):
        out = np.zeros_like(x)
        for cf in coef[::-1]:
            out = out * x + cf
        return out

    def g(sl, T):
        p = o[sl, None, :] + T[..., None] * d[sl, None, :]
        X = np.clip(p[..., 0] / xs, -1, 1)      # (clipped: the box's x slab is the footprint)
        sv = X / (1 + np.sqrt(1 - X * X))
        q = 1 + sv * sv
        zA = poly(NA, sv) / q ** kA
        zB = poly(NB, sv) / q ** kB
        v = p[..., 1] / W + LD(0.5)
        # the ray is clipped to the patch's box, whose x and y slabs are its footprint: g is
        # the height above the patch there, continuous (the patch has two sides: no "inside")
        return p[..., 2] - ((1 - v) * zA + v * zB)
    t, amb = _first_roots(g, lo, hi, np.zeros(len(lo), bool), flat=1e-4)
    return t, amb


def _patch_border(P, params):
    """Relative distance of world points to the border of a ruled patch's footprint."""
    c, R, a, W = params[0:3], params[3:12].reshape(3, 3), params[12], params[13]
    p = (P - c) @ R
    v = p[:, 1] / W + 0.5
    return np.minimum(np.abs(1 - np.abs(p[:, 0]) / a), np.minimum(np.abs(v), np.abs(1 - v)))


def _analytic_case(row, scene, O, D, ref, geom=0, band=BAND_ULPS):
    """Fill row from an analytic shape against its long-double reference: wrong hit/miss
    (rays whose sampled function grazes zero are left out, and for a patch hits within the
    band of its border, as for triangle edges) and t errors in ulps."""
    g = scene.geometries[geom]
    for prec in PRECISIONS:
        Ok, Dk, l = kernel_rays(O, D, prec)
        params = rounded(g.params, prec)
        t_ref, amb = ref(Ok, Dk, params)
        h = scene.intersect(O, D, precision=prec)
        if g.kind in ("conoid", "cylindroid"):
            eps = float(np.finfo(REAL[prec]).eps)
            for t in (t_ref, h.t * l):
                hit = np.isfinite(t)
                P = Ok + np.where(hit, t, 0)[:, None] * Dk
                amb = amb | (hit & (_patch_border(P, params) <= band * eps))
        wrong = ~amb & ((h.geom_id >= 0) != np.isfinite(t_ref))
        err = ulps(h.t * l, t_ref, prec)
        val = (_frac(wrong), float(np.percentile(err, 99)) if err.size else 0.0)
        row.put(prec, *val)
        row.extra[f"ulps max {prec}"] = _max(err)
        row.extra[f"left out {prec}"] = int(np.count_nonzero(amb))
    return row


def _grid_rays(rng, center, size, n_side, direction):
    """A dense n_side x n_side grid of parallel rays across a square of side 2 size about the
    centre, coming from `direction`, jittered within each cell."""
    d = unit(np.asarray(direction, float))
    a = unit(np.cross(d, [0.3, 0.5, 0.7]))
    b = np.cross(d, a)
    u = (np.arange(n_side) + 0.5) / n_side * 2 - 1
    U, V = np.meshgrid(u, u)
    U = U.ravel() + rng.uniform(-0.5, 0.5, U.size) * 2 / n_side
    V = V.ravel() + rng.uniform(-0.5, 0.5, V.size) * 2 / n_side
    O = np.asarray(center, float) + size * (U[:, None] * a + V[:, None] * b) - 4 * size * d
    return O, np.broadcast_to(d, O.shape).copy()


def case_superellipsoid(e1, e2, quick=True, refs=()):
    n_side = 16 if quick else 64
    rng = np.random.default_rng(SEED + 10)
    s = tr.Scene()
    s.add_superellipsoid(center=(0.2, -0.1, 0.3), radii=(1.0, 0.8, 1.2), e1=e1, e2=e2,
                         rotation=((1, 2, 3), 35))
    O, D = _grid_rays(rng, (0.2, -0.1, 0.3), 1.3, n_side, (0.4, -0.7, -0.6))
    # plus rays from inside
    m = n_side * n_side // 4
    O = np.concatenate([O, (0.2, -0.1, 0.3) + 0.3 * rng.uniform(-1, 1, (m, 3))])
    D = np.concatenate([D, unit(rng.normal(size=(m, 3)))])
    row = Row(f"superellipsoid e1 = {e1:g}, e2 = {e2:g}",
              "fraction of rays with wrong hit/miss (long double on rounded inputs)", limit=0.0,
              atol=0.005, note=f"{len(O)} rays: a {n_side}x{n_side} grid and some from inside; "
                               "ulps: p99 over hits (max in the CSV); grazes left out")
    return _analytic_case(row, s, O, D, ref_superellipsoid)


def _ruled_scene(kind):
    s = tr.Scene()
    if kind == "conoid":
        s.add_conoid(center=(0.1, 0.2, -0.3), rotation=((1, 1, 0), 25))
    elif kind == "cylindroid":
        s.add_cylindroid(center=(0.1, 0.2, -0.3), rotation=((0, 1, 1), 20))
    else:   # Pluecker's conoid (tracer.shapes.pluecker_conoid with h = 1, depth = 1)
        s.add_conoid(center=(0.1, 0.2, -0.3), width=2.0, depth=1.0, height=2.0, curve="serpentine",
                     line_height=1.0, arc_angle=90.0, rotation=((1, 0, 1), 15))
    return s


def case_ruled(kind, quick=True, refs=()):
    """A dense grid over the patch, and rays aimed at its singular lines: the straight
    directrix (a conoid's rulings all meet it; Pluecker's conoid's nodal line) and the side
    edges, where the rulings bunch up (x'(s) = 0 at arc_angle 90), each at points 1e-3 to 1e-9
    of the patch's size inside and outside."""
    n_side = 24 if quick else 64
    rng = np.random.default_rng(SEED + 11)
    s = _ruled_scene(kind)
    from tracer import shapes as _shapes
    g = s.geometries[0]
    P = np.asarray(g.params, float)
    c, R, a, W = P[0:3], P[3:12].reshape(3, 3), P[12], P[13]
    O1, D1 = _grid_rays(rng, c, 1.5, n_side, (0.3, 0.4, -0.9))
    m = n_side * 4
    off = 10 ** rng.uniform(-9, -3, m) * np.where(rng.uniform(size=m) < 0.5, 1, -1)
    xo = rng.uniform(-0.98, 0.98, m) * a
    which = rng.integers(0, 3, m)          # 0: the back directrix (v = 1), 1, 2: the side edges
    v = np.where(which == 0, 1 - off, rng.uniform(0.02, 0.98, m))
    x = np.where(which == 0, xo, np.where(which == 1, a * (1 - off), -a * (1 - off)))
    patch = _shapes.RuledPatch(g.kind, c, R, 2 * a, W, 90.0,
                               *_ruled_sides(kind))
    Xc = np.clip(x / patch.xs, -1, 1)
    sv = Xc / (1 + np.sqrt(1 - Xc * Xc))
    T = patch.point(sv, np.clip(v, 0, 1))
    # outside the footprint: move the target in object x / y (T's height stays)
    Tobj = (T - c) @ R
    Tobj[:, 0] = x
    Tobj[:, 1] = (v - 0.5) * W
    T = c + Tobj @ R.T
    Dm = unit(rng.normal(size=(m, 3)) + [0, 0, -1.5])
    Om = T - 3 * Dm
    O, D = np.concatenate([O1, Om]), np.concatenate([D1, Dm])
    names = {"conoid": "conoid", "cylindroid": "cylindroid", "pluecker": "Pluecker's conoid"}
    row = Row(f"{names[kind]}: grid and singular lines",
              "fraction of rays with wrong hit/miss (long double on rounded inputs)", limit=0.0,
              atol=0.005, note=f"{len(O)} rays: a {n_side}x{n_side} grid, {m} at the straight "
                               "directrix and side edges (1e-9..1e-3 inside/outside); ulps: p99 "
                               "over hits (max in the CSV); grazes left out")
    return _analytic_case(row, s, O, D, ref_ruled)


def _ruled_sides(kind):
    if kind == "conoid":
        return ("ellipse", 0.0, 1.0), ("line", 1.0, 0.0)
    if kind == "cylindroid":
        return ("ellipse", 0.0, 1.0), ("parabola", 0.0, 0.5)
    return ("serpentine", 0.0, 2.0), ("line", 1.0, 0.0)


def case_watertight_superellipsoid(quick=True, refs=()):
    """Embree's WatertightTest with a tessellated superellipsoid (closed UV mesh, poles)."""
    n = 10000 if quick else 200000
    rng = np.random.default_rng(SEED + 12)
    scene = tr.Scene()
    scene.add_superellipsoid(center=FAR, radii=(2.0, 1.6, 2.2), e1=0.4, e2=2.5,
                             rotation=((1, 2, 3), 35), tessellate=4000)
    V, F = scene.mesh(0)
    # random points inside the mesh: inside the inscribed core (winding number certified)
    # points inside, and still inside when pushed 15 % further from the centre (the shape is
    # star-shaped about it): clear of the surface by more than float32's rounding at FAR
    P = ball_points(rng, 1024 if quick else 4096, FAR, 1.6)
    inside = ((winding_numbers(P - FAR, V - FAR, F) > 0.5)
              & (winding_numbers(1.15 * (P - FAR), V - FAR, F) > 0.5))
    P = P[inside]
    reps = int(np.ceil(n / max(1, len(P))))
    P = np.tile(P, (reps, 1))[:n]
    D = unit(rng.normal(size=(len(P), 3)))
    row = Row(f"watertight far from the origin: superellipsoid tessellation ({len(F)} triangles)",
              "fraction of rays from inside that miss", limit=EMBREE_ALLOWED,
              atol=EMBREE_ALLOWED / 2, note=f"{len(P)} rays; e1 = 0.4, e2 = 2.5 (a pinched star)")
    return _miss_fractions(row, scene, P, D, refs)


def case_self_hits_shapes(quick=True, refs=()):
    """Shadow rays from lit points of analytic superellipsoids and ruled patches (the offset
    rule of tr_prims.c with each shape's error bound) hitting their own surface near the start
    (within 1e-3 of the shape's size: a legitimate re-hit of a non-convex shape is further)."""
    w, h = (48, 36) if quick else (128, 96)
    row = Row("self-hits on superellipsoids and ruled patches",
              "fraction of shadow rays from lit points re-hitting their surface at t ~ 0",
              limit=0.0, atol=1e-6, note="e = 0.01, 0.3, 1, 2.5, 4, 5, a conoid, a cylindroid; the light "
                                         "on the camera's side")
    shapes = [("superellipsoid", dict(e1=e, e2=e, radii=(1, 0.8, 1.2), rotation=((1, 2, 3), 35)))
              for e in (0.01, 0.3, 1.0, 2.5, 4.0, 5.0)]
    shapes += [("conoid", dict(rotation=((1, 1, 0), 25))), ("cylindroid", dict(rotation=((0, 1, 1), 20)))]
    for prec in PRECISIONS:
        bad = total = 0
        for kind, kw in shapes:
            scene = tr.Scene()
            getattr(scene, "add_" + kind)(**kw)
            light = np.array([2.0, 3.0, 4.0])
            cam = tr.Camera((1.5, 2.5, 4.5), (0, 0, 0.2), (0, 0, 1), 40)
            O, D = (a.reshape(-1, 3) for a in cam.rays(w, h))
            hit = scene.intersect(O, D, precision=prec)
            ok = hit.geom_id >= 0
            P = O + np.where(ok, hit.t, 0)[:, None] * D
            Wl = unit(light - P)
            facing = np.where(np.sum(hit.ng * D, axis=1, keepdims=True) < 0, hit.ng, -hit.ng)
            lit = ok & (np.sum(facing * Wl, axis=1) > 0)
            S = scene.spawn(O, D, Wl, precision=prec)
            L = light - S
            h2 = scene.intersect(np.where(lit[:, None], S, 0), np.where(lit[:, None], L, 1),
                                 tfar=1 - 1e-6, precision=prec)
            near = h2.t * np.linalg.norm(L, axis=1) < 1e-3
            bad += int(np.count_nonzero(lit & (h2.geom_id == 0) & near))
            total += int(np.count_nonzero(lit))
        row.put(prec, bad / max(1, total))
    return row


# ---- directions -------------------------------------------------------------------------------------
def _direction_scene():
    # (no lattice ray of _axis_rays grazes a silhouette, where the last bit decides)
    V, F = icosphere(2, 0.77, (0.93, 0.12, -0.21))
    s = tr.Scene()
    s.add_mesh(V, F)
    s.add_sphere((-0.87, -0.13, 0.31), 0.66)
    return s


def _axis_rays(signed_zero):
    """Axis-parallel rays through a lattice, zero components +0.0 or -0.0."""
    pts = np.linspace(-1.2, 1.2, 9)
    O, D = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            d = np.full(3, -0.0 if signed_zero else 0.0)
            d[axis] = sign
            for a in pts:
                for b in pts:
                    o = np.zeros(3)
                    o[axis] = -4 * sign
                    o[(axis + 1) % 3], o[(axis + 2) % 3] = a, b
                    O.append(o)
                    D.append(d.copy())
    return np.array(O), np.array(D)


def _twin_disagreements(scene, O, D, D2, precision):
    """Rays where any accelerator disagrees with brute force on D, or D and its twin D2 (the
    same ray but for signed zeros or subnormal components) get different hits."""
    ref = scene.intersect(O, D, accel="brute", precision=precision)
    bad = np.zeros(len(O), bool)
    for accel in tr.accelerators():
        for dirs in (D, D2):
            h = scene.intersect(O, dirs, accel=accel, precision=precision)
            with np.errstate(invalid="ignore"):
                same_t = (h.t == ref.t) | (np.abs(h.t - ref.t) <= 1e-12 * np.abs(ref.t))
            # another primitive at the same t is a tie on a shared edge or vertex, not an error
            bad |= (h.geom_id != ref.geom_id) | ~same_t
    return float(np.count_nonzero(bad))


def _embree_twins(scene, O, D, D2):
    a, _, _ = embree_hits(scene, O, D)
    b, _, _ = embree_hits(scene, O, D2)
    with np.errstate(invalid="ignore"):
        return float(np.count_nonzero((a.geom_id != b.geom_id) | ~((a.t == b.t) | (np.abs(a.t - b.t) <= 1e-6 * np.abs(a.t)))))


def case_signed_zero(quick=True, refs=()):
    scene = _direction_scene()
    O, D = _axis_rays(True)
    _, D2 = _axis_rays(False)
    row = Row("directions with -0.0 components (axis-parallel)",
              "rays where an accelerator or the +0.0 twin disagrees with brute force (count)", limit=0.0,
              atol=0.5, note=f"{len(O)} rays, every accelerator")
    row.f32 = _twin_disagreements(scene, O, D, D2, "float32")
    row.f64 = _twin_disagreements(scene, O, D, D2, "float64")
    if "embree" in refs:
        row.embree = _embree_twins(scene, O, D, D2)
        row.note += "; Embree: -0.0 vs +0.0 twins, mesh only"
    return row


def case_subnormal(quick=True, refs=()):
    rng = np.random.default_rng(SEED + 8)
    scene = _direction_scene()
    O, D2 = _axis_rays(False)
    tiny = rng.choice([5e-324, 1e-310, 2.2e-308, 1e-45, 1e-39], size=D2.shape)
    sign = np.where(rng.uniform(size=D2.shape) < 0.5, 1.0, -1.0)
    D = np.where(D2 == 0, sign * tiny, D2)
    row = Row("directions with subnormal components",
              "rays where an accelerator or the zero-component twin disagrees with brute force (count)",
              limit=0.0, atol=0.5, note=f"{len(O)} rays, every accelerator; components 5e-324 to 1e-39")
    row.f32 = _twin_disagreements(scene, O, D, D2, "float32")
    row.f64 = _twin_disagreements(scene, O, D, D2, "float64")
    if "embree" in refs:
        row.embree = _embree_twins(scene, O, D, D2)
    return row


def case_lengths(quick=True, refs=()):
    """The same rays with directions of length 1e-20 to 1e20: t times the length must not change."""
    rng = np.random.default_rng(SEED + 9)
    scene = _direction_scene()
    n = 500
    O = unit(rng.normal(size=(n, 3))) * 3
    D = unit(rng.uniform(-1, 1, (n, 3)) - O)
    lengths = [1e-20, 1e-10, 1e-3, 1e3, 1e10, 1e20]
    row = Row("direction lengths 1e-20 to 1e20",
              "fraction of rays whose hit changes, or whose t times the length moves by > 1e-6, from the unit-length ray",
              limit=0.0, atol=1e-4,
              note=f"{n} rays x {len(lengths)} lengths; also lengths 1e-310 and 1e300 (float64 "
                   "only): a miss or a finite t, never an infinite one")
    bad_inf = 0
    for prec in PRECISIONS:
        ref = scene.intersect(O, D, precision=prec)
        bad = 0
        for L in lengths + [1e-310, 1e300]:
            h = scene.intersect(O, D * L, precision=prec)
            bad_inf += int(np.count_nonzero((h.geom_id >= 0) & ~np.isfinite(h.t)))
            if L in lengths:
                with np.errstate(invalid="ignore"):
                    moved = np.abs(h.t * L - ref.t) > 1e-6 * ref.t
                bad += int(np.count_nonzero((h.geom_id != ref.geom_id) | ((ref.geom_id >= 0) & moved)))
        row.put(prec, bad / (n * len(lengths)))
    if "embree" in refs:
        e0, _, _ = embree_hits(scene, O, D)
        bad = 0
        for L in lengths:
            e, _, _ = embree_hits(scene, O, D * L)
            with np.errstate(invalid="ignore"):
                moved = np.abs(e.t * L - e0.t) > 1e-6 * e0.t
            bad += int(np.count_nonzero((e.geom_id != e0.geom_id) | ((e0.geom_id >= 0) & moved)))
        row.embree = bad / (n * len(lengths))
        row.note += "; Embree: mesh only, float32 (the squared length of 1e20 overflows)"
    row.extra["hits with non-finite t"] = bad_inf
    if bad_inf:
        row.limit = -1.0
    return row


# ---- recursion ----------------------------------------------------------------------------------------
def recursion_scene():
    """A glass sphere (and a small diffuse one) inside a closed mirror box, lit inside."""
    V, F = icosphere(1, 3.0)
    s = tr.Scene()
    s.add_mesh(V, F, material=tr.Mirror(0.9))
    s.add_sphere((0, 0, 0), 1.0, material=tr.Glass(1.5))
    s.add_sphere((1.5, 1.0, 0), 0.4, material=tr.Diffuse(0.7))
    light, I = np.array([-1.5, 1.5, 1.0]), 5.0
    s.add_point_light(light, I)
    # The brightest radiance any diffuse point can have: rho / pi * I / d_min^2; the camera,
    # in air, never sees more (each glass or mirror vertex's weights sum to <= 1 in radiance).
    d_min = np.linalg.norm(light - np.array([1.5, 1.0, 0])) - 0.4
    bound = 0.7 / np.pi * I / d_min ** 2
    return s, tr.Camera((0, 0, 2.5), (0, 0, 0), (0, 1, 0), 60), bound


def case_recursion(quick=True, refs=()):
    """max_depth 50 with the default adaptive depth control: the render ends, every pixel is
    finite and below the bound; total internal reflection (R = 1) is never pruned by weight,
    so the ray count grows with the depth, but linearly (each level one more bounce of the
    surviving paths), not as 2^depth."""
    from experiments.common import TIMING_THREADS, interleaved_medians
    w, h = (24, 18) if quick else (64, 48)
    scene, cam, bound = recursion_scene()
    rays, ratios, finite = {}, {}, True
    for prec in PRECISIONS:
        for depth in (25, 50):
            st = {}
            img = tr.render(scene, cam, w, h, max_depth=depth, precision=prec, stats=st, progress=False)
            rays[(prec, depth)] = st["reflected"] + st["refracted"]
            finite &= bool(np.all(np.isfinite(img)))
        ratios[prec] = float(img.max()) / bound if np.all(np.isfinite(img)) else np.inf
    # The render time at depth 50 (the note's, no limit rests on it): median and spread of 5
    # interleaved rounds, one thread.
    times = interleaved_medians({prec: (lambda p=prec: tr.render(scene, cam, w, h, max_depth=50, precision=p,
                                                                 threads=TIMING_THREADS, progress=False))
                                 for prec in PRECISIONS}, repeats=5, desc="recursion")
    secs = {p: times.spread(p) for p in PRECISIONS}
    growth = rays[("float64", 50)] / rays[("float64", 25)]
    row = Row("glass in a mirror box, max_depth 50 (min_weight 1e-4)",
              "max pixel radiance / the light's bound on it", limit=1.0 + 1e-5, atol=0.05,
              f32=ratios["float32"], f64=ratios["float64"],
              note=f"{w}x{h}; specular rays per pixel at depth 50: {rays[('float64', 50)] / (w * h):.0f} "
                   f"(f64), x{growth:.2f} those at depth 25 (linear growth: x2; the whole tree: "
                   f"x2^25); render (CPU time, median of 5 interleaved rounds, lowest..highest) "
                   + ", ".join(f"{secs[p]['median']:.3f} s ({secs[p]['lo']:.3f}..{secs[p]['hi']:.3f}) "
                               f"{p.replace('float', 'f')}" for p in ("float64", "float32")) + "; "
                   f"all finite: {finite}; the limit allows the float32 image's rounding")
    row.extra["ray growth 25 -> 50"] = growth
    if not finite or growth > 3:
        row.limit = -1.0
    return row


def case_recursion_mitsuba(quick=True, refs=()):
    """The same scene at max_depth 8 with the whole ray tree (min_weight 0), against Mitsuba's
    Whitted integrator: total internal reflection loops and Fresnel splits agree."""
    w, h = (24, 18) if quick else (48, 36)
    scene, cam, _ = recursion_scene()
    row = Row("glass in a mirror box, max_depth 8, whole tree, against Mitsuba",
              "relative L1 difference to Mitsuba's image", limit=0.01, atol=1e-3,
              note=f"{w}x{h}, 4 spp; Mitsuba is the reference here (float32, its own ray offsets)")
    if "mitsuba" not in refs:
        return row
    ref = mitsuba_render(scene, cam, w, h, spp=4, max_depth=8)
    imgs = {}
    for prec in PRECISIONS:
        imgs[prec] = tr.render(scene, cam, w, h, spp=4, max_depth=8, min_weight=0.0, precision=prec,
                               progress=False)
        row.put(prec, float(np.abs(imgs[prec] - ref).sum() / max(np.abs(ref).sum(), 1e-300)))
    own = float(np.abs(imgs["float32"] - imgs["float64"]).sum() / np.abs(imgs["float64"]).sum())
    row.note += (f"; ours float32 against ours float64: {own:.2g}. Mitsuba starts every bounce "
                 "(1 + max|p|) 8.9e-5 off the surface (measured through spawn_ray), ours a few "
                 "ulps; the mirror box is a billiard that amplifies that displacement over 8 "
                 "bounces (depth 2: 3e-5)")
    return row


def case_ior_one(quick=True, refs=()):
    """Glass of ior 1.0 renders as if absent (on the pixels it does not shadow: glass is
    opaque to shadow rays in Whitted's model and in Mitsuba's reference integrator)."""
    w, h = (32, 24) if quick else (96, 72)
    s = tr.Scene()
    s.add_mesh([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], [[0, 1, 2], [0, 2, 3]])
    s.add_point_light((0, 0, 3), 10)
    cam = tr.Camera((0, -3, 3), (0, 0, 0), (0, 0, 1), 40)
    s2 = tr.Scene()
    s2.add_mesh([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], [[0, 1, 2], [0, 2, 3]])
    s2.add_point_light((0, 0, 3), 10)
    s2.add_sphere((0, 0, 1.5), 0.5, material=tr.Glass(1.0))
    O, D = (a.reshape(-1, 3) for a in cam.rays(w, h))
    t = -O[:, 2] / D[:, 2]
    P = O + t[:, None] * D
    lit = ~s2.occluded(P + 1e-6 * np.array([0, 0, 1.0]), unit(np.array([0, 0, 3.0]) - P), tfar=10)
    row = Row("glass of ior 1.0", "max relative pixel difference to the scene without it (unshadowed pixels)",
              limit=1e-5, atol=1e-5, note=f"{int(lit.sum())} of {w * h} pixels unshadowed")
    for prec in PRECISIONS:
        a = tr.render(s, cam, w, h, precision=prec, progress=False).reshape(-1, 3)[lit]
        b = tr.render(s2, cam, w, h, max_depth=4, precision=prec, progress=False).reshape(-1, 3)[lit]
        row.put(prec, _max(np.abs(a - b) / np.maximum(a, 1e-12)))
    if "mitsuba" in refs:
        a = mitsuba_render(s, cam, w, h).reshape(-1, 3)[lit]
        b = mitsuba_render(s2, cam, w, h, max_depth=4).reshape(-1, 3)[lit]
        row.mitsuba = _max(np.abs(a - b) / np.maximum(a, 1e-12))
    return row


# ---- issue 11: huge coordinates, degenerate and thin shapes, far-away accelerators ----------------------
# The exact power-of-two scales each precision's scene takes: coordinates up to 3 x scale must
# stay below REAL_MAX / 4, and the smallest ones normal (docs/stability.md, "Limits"); the
# images stop at 2^+-500 in float64, where the camera's frame (np.linalg.norm) and 1 / r^2
# still fit in double.
HUGE_EXP = {"float32": (-120, 122), "float64": (-1000, 1018)}
HUGE_RENDER_EXP = {"float32": (-120, 122), "float64": (-500, 500)}


def _huge_exponents(prec, lo_hi):
    lo, hi = lo_hi
    return sorted(set(list(range(lo, hi, 13)) + [0, hi]))


def _huge_scene(sc):
    s = tr.Scene()
    V, F = icosphere(1, 0.6 * sc, (0.2 * sc, 0.1 * sc, -0.3 * sc))
    s.add_mesh(V, F)
    s.add_mesh(np.array([[-2, -1, -1], [2, -1, -1], [0, -1, 2.0]]) * sc, np.array([[0, 1, 2]]))
    s.add_sphere((-0.9 * sc, 0.2 * sc, 0.4 * sc), 0.35 * sc)
    return s


def case_huge_coordinates(quick=True, refs=()):
    """Scale invariance from the smallest to the largest coordinates: a mesh, a floor triangle and
    a sphere scaled by powers of two 2^-120 .. 2^122 (float32) or 2^-1000 .. 2^1018 (float64),
    rays scaled with them.
    Scaling by a power of two is exact, so every hit must be the scale-1 hit, with t scaled
    exactly (before issue 11.7 float32 triangles were lost from 5e12 and float64 ones from 1e103,
    and float64 spheres of radius 1e155 were never hit)."""
    n = 400 if quick else 4000
    rng = np.random.default_rng(SEED + 20)
    O = rng.uniform(-1.5, 1.5, (n, 3)) + [0, 0, 3.0]
    O[: n // 4] = rng.uniform(-0.2, 0.2, (n // 4, 3)) + [0.2, 0.1, -0.3]     # inside the mesh
    D = unit(rng.uniform(-1, 1, (n, 3)) * [1, 1, 0.3] + [0, 0, -1])
    row = Row("tiny and huge coordinates: mesh, triangle and sphere scaled by 2^-120 .. 2^122 (f32), "
              "2^-1000 .. 2^1018 (f64)",
              "fraction of rays whose hit or t / scale differs from the scale-1 ray", limit=0.0,
              note=f"{n} rays per scale, a quarter from inside the mesh; every accelerator")
    for prec in PRECISIONS:
        base = _huge_scene(1.0).intersect(O, D, precision=prec)
        bad = total = 0
        for e in _huge_exponents(prec, HUGE_EXP[prec]):
            sc = 2.0 ** e
            scene = _huge_scene(sc)
            for accel in tr.accelerators():
                h = scene.intersect(O * sc, D, precision=prec, accel=accel)
                same = (h.geom_id == base.geom_id) & (h.prim_id == base.prim_id) & (
                    (base.geom_id < 0) | (h.t / sc == base.t))
                bad += int(np.count_nonzero(~same))
                total += n
        row.put(prec, bad / total)
    return row


def case_huge_images(quick=True, refs=()):
    """Renders of the same scene scaled by 2^-120 .. 2^122 (float32) or 2^-500 .. 2^500 (float64),
    the light's intensity by scale^2: the image must not change (before issue 11.7 float32 rendered black
    from 4e9, where |ng|^2 overflowed, and float64 from 1e77)."""
    w = 16 if quick else 48
    row = Row("tiny and huge coordinates: images at scales 2^-120 .. 2^122 (f32), 2^-500 .. 2^500 (f64)",
              "largest relative L1 difference to the scale-1 image", limit=1e-5,
              note=f"{w}x{w} pixels, diffuse mesh, floor and sphere, one point light")
    for prec in PRECISIONS:
        worst, base = 0.0, None
        for e in _huge_exponents(prec, HUGE_RENDER_EXP[prec]):
            sc = 2.0 ** e
            scene = _huge_scene(sc)
            scene.add_point_light((1.5 * sc, 2.5 * sc, 3 * sc), intensity=(40 * sc * sc,) * 3)
            cam = tr.Camera((0.5 * sc, 0.8 * sc, 4 * sc), (0, 0, 0), (0, 1, 0), 50)
            img = np.asarray(tr.render(scene, cam, w, w, precision=prec), float)
            if base is None:
                base = img
            worst = max(worst, float(np.abs(img - base).sum() / max(base.sum(), 1e-300)))
        row.put(prec, worst)
    return row


def case_zero_area(quick=True, refs=()):
    """Collinear triangles (a vertex on the line of the other two, or repeated) never hit: rays
    aimed at points of the segment and around it, every accelerator (issue 11.19: a float64 ray
    hit one at t = 0.93506, with ng = 0, at a point off the segment)."""
    n = 300 if quick else 3000
    rng = np.random.default_rng(SEED + 21)
    tris = [np.array([(1, 2, 3), (1, 5, 3), (1, 2.5, 3)], float)]
    for k in (0.25, 0.5, 1.5, -0.75, 0.0, 1.0):
        a, b = rng.integers(-8, 8, 3).astype(float), rng.integers(-8, 8, 3).astype(float)
        tris.append(np.array([a, b, a + k * (b - a)]))
    V = np.concatenate(tris)
    F = np.arange(len(V)).reshape(-1, 3)
    scene = tr.Scene()
    scene.add_mesh(V, F)
    seg = rng.integers(0, len(tris), n)
    lam = rng.uniform(-0.2, 1.2, n)
    P = V[3 * seg] + lam[:, None] * (V[3 * seg + 1] - V[3 * seg]) + rng.normal(size=(n, 3)) * 1e-9
    O = P + unit(rng.normal(size=(n, 3))) * 5
    O[0], P[0] = (0, 1, 0), (1, 4.5, 3)                     # the ray: o + d = (1, 4.5, 3)
    row = Row("zero-area (collinear) triangles", "fraction of rays that hit one (any accelerator)",
              limit=0.0, note=f"{len(tris)} segments, {n} rays at and around them, "
                              "among them the issue's o=(0,1,0), d=(1,3.5,3)")
    for prec in PRECISIONS:
        hits = [scene.intersect(O, P - O, precision=prec, accel=a).geom_id >= 0 for a in tr.accelerators()]
        row.put(prec, _frac(np.any(hits, axis=0)))
    if "embree" in refs:
        e, _, _ = embree_hits(scene, O, P - O)
        row.embree = _frac(e.geom_id >= 0)
    return row


def case_far_sphere_normals(quick=True, refs=()):
    """Normals of a unit sphere hit along +z from (x, y, -D), D = 1e3 .. 1e7, against the exact
    normal at the exact hit point (x, y, -sqrt(1 - x^2 - y^2)) of the rounded ray (issue 11.20:
    float32 formed the point from the rounded t, 0.11 degrees off at 1e5, 5.9 at 1e7)."""
    n = 200 if quick else 2000
    rng = np.random.default_rng(SEED + 22)
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0)
    row = Row("normals of a unit sphere seen from 1e3 to 1e7 radii",
              "largest angle (degrees) between the normal and the exact one", limit=1e-4,
              note=f"{n} rays per distance along +z, at |(x, y)| <= 0.95; the limit is ~30 float32 "
                   "roundings of a unit vector")
    for prec in PRECISIONS:
        worst = 0.0
        for dist in (1e3, 1e5, 1e6, 1e7):
            r = 0.95 * np.sqrt(rng.uniform(0, 1, n))
            a = rng.uniform(0, 2 * np.pi, n)
            xy = np.stack([r * np.cos(a), r * np.sin(a)], 1).astype(REAL[prec]).astype(float)
            O = np.column_stack([xy, np.full(n, -dist)])
            h = scene.intersect(O, np.tile([0, 0, 1.0], (n, 1)), precision=prec)
            exact = np.column_stack([xy, -np.sqrt(1 - (xy ** 2).sum(1))])
            ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(h.ng, exact), axis=1),
                                        (h.ng * exact).sum(1)))
            worst = max(worst, _max(ang) if (h.geom_id >= 0).all() else 180.0)
        row.put(prec, worst)
    return row


def random_slivers(rng, count, aspects=(1e1, 1e2, 1e3, 1e4, 1e5, 1e6)):
    """Triangles of the given aspect ratios (longest edge / height), random size, position and
    orientation, the apex anywhere along the long edge."""
    out = []
    for i in range(count):
        a, b = rng.normal(size=3), rng.normal(size=3)
        L = np.linalg.norm(b - a)
        perp = unit(np.cross(b - a, rng.normal(size=3)))
        c = a + rng.uniform(0.05, 0.95) * (b - a) + perp * L / aspects[i % len(aspects)]
        out.append(np.array([a, b, c]) * 10 ** rng.uniform(-2, 2))
    return out


def case_sliver_self_hits(quick=True, refs=()):
    """Secondary rays spawned on slivers (aspect ratio 10 to 1e6, and the issue's triangle of
    aspect ~1000) towards random directions must not hit the sliver again (issue 11.18: 0.84 %
    did, as the offset's extent term ignored the triangle's conditioning)."""
    n = 500 if quick else 5000
    rng = np.random.default_rng(SEED + 23)
    tris = [np.array([[0, 0, 0], [1, 0.6, 0.3], [0.3, 0.1813, 0.0902]])] + random_slivers(rng, 12 if quick else 60)
    row = Row("self-hits on slivers, aspect ratio 10 to 1e6",
              "fraction of spawned rays that hit their own triangle", limit=0.0,
              note=f"{len(tris)} triangles x {n} rays from (0.3, -0.2, 1) off random points, new "
                   "directions uniform on the sphere")
    for prec in PRECISIONS:
        bad = total = 0
        for V in tris:
            scene = tr.Scene()
            scene.add_mesh(V, np.array([[0, 1, 2]]))
            P = rng.dirichlet([1, 1, 1], n) @ V
            O = P + np.array([0.3, -0.2, 1.0]) * np.abs(V).max()
            W = unit(rng.normal(size=(n, 3)))
            S = scene.spawn(O, P - O, W, precision=prec)
            ok = np.isfinite(S).all(axis=1)
            bad += int(np.count_nonzero(scene.occluded(S[ok], W[ok], precision=prec)))
            total += n
        row.put(prec, bad / total)
    return row


def uv_sphere(n, radius, center):
    """Embree verify's sphere: n x n quads in longitude and latitude, 2 n^2 triangles."""
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, n + 1)[:-1]
    T, P = np.meshgrid(th, ph, indexing="ij")
    V = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a, b = i * n + j, i * n + (j + 1) % n
    c, d = a + n, b + n
    F = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)])
    return V * radius + center, F


def cells_cost(center, prec, n, rng):
    """Mean primitives tested per ray by the octree and the grid on Embree's watertight sphere
    (r = 2, 9800 triangles) at `center`, and whether both agree with brute force exactly."""
    V, F = uv_sphere(70, 2.0, np.asarray(center, float))
    scene = tr.Scene()
    scene.add_mesh(V, F)
    O = center + rng.normal(size=(n, 3)) * [0.5, 0.5, 0.5]
    O[n // 2:] = center + unit(rng.normal(size=(n - n // 2, 3))) * rng.uniform(2.5, 6, (n - n // 2, 1))
    D = rng.normal(size=(n, 3))
    D[n // 2:] = center + rng.normal(size=(n - n // 2, 3)) - O[n // 2:]
    ref = scene.intersect(O, D, precision=prec, accel="brute")
    cost, agree = {}, True
    for accel in ("octree", "grid"):
        h = scene.intersect(O, D, precision=prec, accel=accel, stats=True)
        cost[accel] = float(h.prims_tested.mean())
        agree &= bool(np.array_equal(h.prim_id, ref.prim_id) and np.array_equal(h.t, ref.t))
    return cost, agree


def case_cells_far(quick=True, refs=()):
    """The octree and the grid far from the origin: primitives tested per ray on Embree's
    watertight sphere at (148376, 1234, -223423) over the same at the origin (issue 11.21: the
    cell padding, 64 ulps of the world's coordinates, covered most cells there in float32, and
    they cost ~7000 tests per ray against ~10)."""
    n = 2000 if quick else 20000
    row = Row("octree and grid far from the origin (Embree's sphere at (148376, 1234, -223423))",
              "tests per ray far away over tests per ray at the origin (worse of octree, grid)",
              limit=3.0, note=f"{n} rays from inside and outside; both agree with brute force exactly")
    disagree = 0
    for prec in PRECISIONS:
        rng = np.random.default_rng(SEED + 24)
        near, ok0 = cells_cost(np.zeros(3), prec, n, rng)
        far, ok1 = cells_cost(FAR, prec, n, rng)
        disagree += (not ok0) + (not ok1)
        row.put(prec, max(far[a] / near[a] for a in far))
        row.extra[f"tests per ray {prec} (octree, grid)"] = (
            f"origin {near['octree']:.1f}, {near['grid']:.1f}; far {far['octree']:.1f}, {far['grid']:.1f}")
    row.extra["disagreements with brute force"] = disagree
    if disagree:
        row.limit = -1.0
    return row


# ---- the list of cases ----------------------------------------------------------------------------------
@dataclass
class Case:
    name: str          # test id
    group: str         # results section
    fn: object         # fn(quick, refs) -> Row
    slow: bool = False
    mitsuba: bool = False      # Mitsuba applies (the experiment runs it)
    embree: bool = False
    needs: str = ""            # a reference without which the row has no values


def _bind(fn, *args):
    def call(quick=True, refs=()):
        return fn(*args, quick=quick, refs=refs)
    return call


def cases() -> list[Case]:
    out = []
    for sc, sh in SCALES:
        tag = f"{sc:g}@{sh:g}"
        out.append(Case(f"holes-{tag}", "Scale and distance", _bind(case_holes, sc, sh),
                        embree=True, mitsuba=True))
        out.append(Case(f"self-hits-{tag}", "Scale and distance", _bind(case_self_hits, sc, sh), embree=True))
        out.append(Case(f"acne-{tag}", "Scale and distance", _bind(case_acne, sc, sh), mitsuba=True))
        out.append(Case(f"image-{tag}", "Scale and distance", _bind(case_image, sc, sh), mitsuba=True))
    out.append(Case("watertight-far-icosphere", "Watertightness far from the origin",
                    case_watertight_far, embree=True))
    out.append(Case("watertight-far-plane", "Watertightness far from the origin",
                    case_watertight_plane, embree=True))
    out.append(Case("tangent-sphere", "Grazing and tangent rays", case_sphere_tangent, mitsuba=True))
    for ang in (1e-3, 1e-5, 1e-7):
        out.append(Case(f"near-parallel-{ang:g}", "Grazing and tangent rays",
                        _bind(case_near_parallel, ang), embree=True))
    out.append(Case("shared-edge", "Grazing and tangent rays", case_shared_edge, embree=True))
    for r in (1e-6, 1e6):
        for dist in (3.0, 1e4):
            out.append(Case(f"sphere-r{r:g}-d{dist:g}", "Tiny and huge shapes",
                            _bind(case_sphere_size, r, dist), mitsuba=True))
    out.append(Case("sliver-1e6", "Tiny and huge shapes", case_sliver, embree=True))
    out.append(Case("huge-coordinates", "Tiny and huge shapes", case_huge_coordinates))
    out.append(Case("huge-images", "Tiny and huge shapes", case_huge_images))
    out.append(Case("zero-area", "Tiny and huge shapes", case_zero_area, embree=True))
    out.append(Case("far-sphere-normals", "Tiny and huge shapes", case_far_sphere_normals))
    out.append(Case("sliver-self-hits", "Tiny and huge shapes", case_sliver_self_hits))
    out.append(Case("cells-far", "Watertightness far from the origin", case_cells_far))
    out.append(Case("tiny-triangle-origin", "Tiny and huge shapes", _bind(case_tiny_triangle, False), embree=True))
    out.append(Case("tiny-triangle-unit", "Tiny and huge shapes", _bind(case_tiny_triangle, True), embree=True))
    if hasattr(tr.Scene, "add_superellipsoid"):
        grp = "Superellipsoids and ruled surfaces"
        for e1, e2 in [(0.01, 0.01), (0.1, 0.1), (0.5, 0.5), (1.0, 1.0), (2.0, 2.0), (2.5, 2.5),
                       (4.0, 4.0), (0.1, 4.0), (4.0, 0.1), (5.0, 5.0), (5.0, 1.0)]:
            out.append(Case(f"superellipsoid-{e1:g}-{e2:g}", grp, _bind(case_superellipsoid, e1, e2)))
        for kind in ("conoid", "cylindroid", "pluecker"):
            out.append(Case(f"ruled-{kind}", grp, _bind(case_ruled, kind)))
        out.append(Case("self-hits-shapes", grp, case_self_hits_shapes))
        out.append(Case("watertight-far-superellipsoid", "Watertightness far from the origin",
                        case_watertight_superellipsoid, embree=True))
    out.append(Case("signed-zero", "Directions", case_signed_zero, embree=True))
    out.append(Case("subnormal", "Directions", case_subnormal, embree=True))
    out.append(Case("lengths", "Directions", case_lengths, embree=True))
    out.append(Case("recursion-depth-50", "Recursion", case_recursion, slow=True))
    out.append(Case("recursion-mitsuba-depth-8", "Recursion", case_recursion_mitsuba, mitsuba=True,
                    needs="mitsuba", slow=True))
    out.append(Case("glass-ior-1", "Recursion", case_ior_one, mitsuba=True))
    return out


def run_case(case: Case, quick=True, refs=()) -> Row:
    refs = tuple(r for r in refs if (r == "embree" and case.embree) or (r == "mitsuba" and case.mitsuba))
    return case.fn(quick=quick, refs=refs)


COLUMNS = ["case", "measure", "ours float32", "ours float64", "Embree", "Mitsuba",
           "ulps float32", "ulps float64", "ulps Embree", "ulps Mitsuba", "verdict", "note"]


def run(quick: bool = False, out_dir: Path | None = None) -> Path:
    from experiments.common import progress, write_results
    refs = tuple(r for r, mod in (("embree", "embreex"), ("mitsuba", "mitsuba")) if _have(mod))
    t0 = time.perf_counter()
    groups: dict = {}
    records = []
    for case in progress(cases(), desc="stability", unit="case"):
        row = run_case(case, quick=quick, refs=refs)
        rec = row.record()
        groups.setdefault(case.group, []).append(rec)
        records.append(dict(group=case.group, id=case.name, **rec))
    sections = [(g, rows, COLUMNS) for g, rows in groups.items()]
    n_fail = sum(1 for r in records if r["verdict"].startswith("FAIL"))
    tally = {}
    for r in records:
        for part in r["verdict"].split("; ")[1:]:
            part = part.split(" (")[0]            # "beats Embree (t: beats)" -> "beats Embree"
            tally[part] = tally.get(part, 0) + 1
    summary = ", ".join(f"{v} {k}" for k, v in sorted(tally.items()))
    text = (__doc__.split("\n\n", 2)[2].strip() + "\n\n"
            f"{len(records)} cases, {n_fail} failing their limit; against the references (our "
            f"float32): {summary or 'no reference installed'}. References run: "
            f"{', '.join(refs) or 'none'}. This run took {time.perf_counter() - t0:.0f} s of wall time "
            "(not a measurement).")
    headline = (f"{len(records) - n_fail} of {len(records)} hard cases within their limits; "
                f"against the references: {summary or 'none run'}")
    params = {"quick": quick, "seed": SEED, "band_ulps": BAND_ULPS, "refs": ",".join(refs) or "none"}
    kw = {}
    import inspect
    if "headline" in inspect.signature(write_results).parameters:
        kw["headline"] = headline
    return write_results(NAME, "Numerical stability at the extremes", params, sections, text=text,
                         out_dir=out_dir, csv_rows=records, **kw)


if __name__ == "__main__":
    import argparse
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    print(run(quick=a.quick, out_dir=a.out))
