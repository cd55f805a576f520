"""Agreement between the tracer and a reference: images (CIEDE2000, abs/rel errors, a diff
image) and hits (hit/miss, prim id with shared-edge ties, t).

    m = compare.images(ours, ref)                # de2000_mean, de2000_p99, max_abs, n_over, ...
    compare.diff_image(ours, ref, "diff.png")    # ours | reference | CIEDE2000 heat map
    h = compare.hits(our_hits, ref_hits, O, D, scene=scene)   # counts, worst t error, ray ids

Images. CIEDE2000 (colour-science) compares display colours: linear sRGB radiance is clipped to
[0, 1] (optionally after an exposure factor) and converted to CIE Lab (D65). Radiance above 1
is thus invisible to it, so plain absolute and relative errors of the unclipped values are
reported as well.

Hits. Both sides are expected to have traced the same float32-rounded rays against the same
float32-rounded triangles. For each ray with a scale s = max(|O|inf, |P|inf, t|D|) (P the hit
point) and a geometric tolerance tol = pos_rtol * s / |cos| (cos between the ray and the surface
normal, the smaller of the two sides': along a grazing ray the same error across the surface
moves the hit point further along it):
- t error is |t_ours - t_ref| |D| |cos| / s: the distance between the two hit points measured
  across the surface, relative to the coordinates' size, the quantity float arithmetic bounds.
  Plain |dt|/t is reported too (t_rel_max) but not judged: it is unbounded for a ray that
  starts on one surface and hits a neighbour.
- a prim id (or geom id) disagreement is a tie when the two hit points agree within tol and
  each lies within tol of the other's primitive: a shared edge or vertex, or overlapping faces;
  or when the nearer of the two hits is a graze (as below) that the other side passed.
- a hit/miss disagreement is a tie when the hit lies within tol of the interval's ends
  (tnear, tfar), or within tol of its triangle's border where the ray does not cross the
  surface: a boundary edge of an open mesh, or a silhouette (faces of both orientations, or
  edge-on, meet there). A miss where a closed surface is crossed at an interior edge or vertex
  is a crack, not a tie; when the reference is the side that passed through, it is the
  reference's error (Embree's float32 test is not watertight at vertices of tiny meshes) and
  is counted apart as ref_cracks, not against the tracer. For an analytic shape it is a tie
  when the ray grazes it.
"""
from __future__ import annotations

import struct
import warnings
import zlib

import numpy as np

from . import MissingReference

# Default tolerances, with their reasons (reference.check prints these).
POS_RTOL = 2e-6      # ~32 float32 ulps of the coordinates: Embree's and the float32 tracer's
#                      arithmetic each err by a few ulps; float64 adds nothing measurable
T_RTOL = 2e-6        # the same bound for the across-surface t error
DE_THRESHOLD = 1.0   # CIEDE2000 of 1 is about a just-noticeable difference: counts n_over
REL_FLOOR = 1e-2     # relative errors divide by max(|ref|, this): dark pixels have no scale

_colour = None


def _colour_module():
    global _colour
    if _colour is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import colour
        except ImportError:
            raise MissingReference("colour-science", "reference.compare.images") from None
        _colour = colour
    return _colour


# ---- images ----------------------------------------------------------------------------------
def _image(a, name):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] < 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {a.shape}")
    return a[..., :3]


def linear_srgb_to_lab(img, exposure: float = 1.0):
    """CIE Lab (D65) of linear sRGB radiance clipped to [0, 1] after `exposure`."""
    colour = _colour_module()
    rgb = np.clip(np.asarray(img, np.float64) * exposure, 0.0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False)
        white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
        return colour.XYZ_to_Lab(xyz, white)


def delta_e_2000(ours, ref, exposure: float = 1.0) -> np.ndarray:
    """(H, W) CIEDE2000 between two linear sRGB images."""
    colour = _colour_module()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return colour.delta_E(linear_srgb_to_lab(ours, exposure), linear_srgb_to_lab(ref, exposure),
                              method="CIE 2000")


def images(ours, ref, threshold: float = DE_THRESHOLD, exposure: float = 1.0,
           rel_floor: float = REL_FLOOR) -> dict:
    """Image agreement. Keys: de2000_mean, de2000_p99, de2000_max, n_over (pixels with
    CIEDE2000 > threshold), max_abs, mean_abs, rel_mean, rel_p99, rel_max (|a-b| / max(|b|,
    rel_floor), per channel), n_pixels, worst_pixel (row, col of the largest CIEDE2000)."""
    a = _image(ours, "ours")
    b = _image(ref, "ref")
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: ours {a.shape}, ref {b.shape}")
    bad = ~(np.isfinite(a).all(axis=2) & np.isfinite(b).all(axis=2))
    if bad.any():
        raise ValueError(f"{int(bad.sum())} pixels are NaN or inf (first at row, col "
                         f"{tuple(int(x) for x in np.argwhere(bad)[0])})")
    de = delta_e_2000(a, b, exposure)
    diff = np.abs(a - b)
    rel = diff / np.maximum(np.abs(b), rel_floor)
    worst = np.unravel_index(int(np.argmax(de)), de.shape)
    return dict(de2000_mean=float(de.mean()), de2000_p99=float(np.percentile(de, 99)),
                de2000_max=float(de.max()), n_over=int(np.count_nonzero(de > threshold)),
                threshold=float(threshold), max_abs=float(diff.max()),
                mean_abs=float(diff.mean()), rel_mean=float(rel.mean()),
                rel_p99=float(np.percentile(rel, 99)), rel_max=float(rel.max()),
                n_pixels=int(de.size), worst_pixel=(int(worst[0]), int(worst[1])))


def srgb8(img, exposure: float = 1.0) -> np.ndarray:
    """8-bit sRGB-encoded display image of linear radiance (clipped to [0, 1])."""
    x = np.clip(np.asarray(img, np.float64)[..., :3] * exposure, 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(y * 255.0).astype(np.uint8)


def _heat(x):
    """Black -> red -> yellow -> white for x in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)[..., None]
    stops = np.array([[0, 0, 0], [200, 0, 0], [255, 220, 0], [255, 255, 255]], np.float64)
    pos = x * 3.0
    i = np.minimum(pos.astype(int), 2)
    f = pos - i
    return np.round(stops[i[..., 0]] * (1 - f) + stops[i[..., 0] + 1] * f).astype(np.uint8)


def write_png(path, rgb8: np.ndarray):
    """Write an (H, W, 3) uint8 image as PNG (no dependency beyond zlib)."""
    a = np.ascontiguousarray(rgb8, dtype=np.uint8)
    h, w = a.shape[:2]
    raw = b"".join(b"\x00" + a[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def diff_image(ours, ref, path, de_max: float = 5.0, exposure: float = 1.0,
               zoom: int | None = None, labels=("TRACER", "MITSUBA")) -> str:
    """PNG of three labelled panels side by side: ours | reference | CIEDE2000 heat map (black
    0, red, yellow, white >= de_max), each sRGB-encoded and enlarged (nearest pixel) to about
    512 pixels wide so a person can look at small test images. Returns the path."""
    a = _image(ours, "ours")
    b = _image(ref, "ref")
    de = delta_e_2000(a, b, exposure)
    if zoom is None:
        zoom = max(1, 512 // a.shape[1])
    panels = []
    for image, label in ((srgb8(a, exposure), labels[0]), (srgb8(b, exposure), labels[1]),
                         (_heat(de / de_max), f"DE2000 0-{de_max:g}")):
        image = np.repeat(np.repeat(image, zoom, axis=0), zoom, axis=1)
        panels += [np.concatenate([label_strip(label, image.shape[1]), image]),
                   np.full((image.shape[0] + label_strip("", image.shape[1]).shape[0],
                            2 * zoom, 3), 64, np.uint8)]
    write_png(path, np.concatenate(panels[:-1], axis=1))
    return str(path)


# A 3x5 pixel font for panel labels: each glyph is five rows of three bits.
_FONT = dict(zip(
    "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-.=>() ",
    """010101111101101 110101110101110 011100100100011 110101101101110 111100110100111
    111100110100100 011100101101011 101101111101101 111010010010111 001001001101010
    101101110101101 100100100100111 101111111101101 110101101101101 010101101101010
    110101110100100 010101101110011 110101110101101 011100010001110 111010010010010
    101101101101111 101101101101010 101101111111101 101101010101101 101101010010010
    111001010100111 111101101101111 010110010010111 110001010100111 110001010001110
    101101111001001 111100110001110 011100111101111 111001010010010 111101111101111
    111101111001110 000000111000000 000000000000010 000111000111000 100010001010100
    010100100100010 010001001001010 000000000000000""".split()))


def label_strip(text: str, width: int) -> np.ndarray:
    """A dark (7 s, width, 3) uint8 strip with `text` (letters, digits, - . = > ( ) and space;
    anything else is drawn as a space) in light grey, s = 1 to 3 pixels a font pixel by the
    width (one height for every panel of a width), cut off if too long."""
    text = text.upper()
    scale = int(np.clip(width // 160, 1, 3))
    strip = np.full((7 * scale, width, 3), 32, np.uint8)
    for k, ch in enumerate(text):
        x0 = (1 + 4 * k) * scale
        if x0 + 3 * scale > width:
            break
        bits = np.array([c == "1" for c in _FONT.get(ch, _FONT[" "])]).reshape(5, 3)
        glyph = np.repeat(np.repeat(bits, scale, axis=0), scale, axis=1)
        region = strip[scale:6 * scale, x0:x0 + 3 * scale]
        region[glyph] = 220
    return strip


# ---- hits ------------------------------------------------------------------------------------
def _segment_distance(P, A, B):
    """Distance from points P to segments AB (all (k, 3))."""
    AB = B - A
    den = np.einsum("ij,ij->i", AB, AB)
    s = np.einsum("ij,ij->i", P - A, AB) / np.where(den > 0, den, 1.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(P - (A + s[:, None] * AB), axis=1)


def triangle_distance(P, v0, v1, v2):
    """Distance from points P to triangles (v0, v1, v2), all (k, 3) float64."""
    e1, e2 = v1 - v0, v2 - v0
    n = np.cross(e1, e2)
    nn = np.einsum("ij,ij->i", n, n)
    ok = nn > 0
    nn = np.where(ok, nn, 1.0)
    w = P - v0
    # Barycentrics of the projection of P on the plane.
    b1 = np.einsum("ij,ij->i", np.cross(w, e2), n) / nn
    b2 = np.einsum("ij,ij->i", np.cross(e1, w), n) / nn
    inside = ok & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)
    plane = np.abs(np.einsum("ij,ij->i", w, n)) / np.sqrt(nn)
    edges = np.minimum(np.minimum(_segment_distance(P, v0, v1), _segment_distance(P, v1, v2)),
                       _segment_distance(P, v2, v0))
    return np.where(inside, plane, edges)


def _triangles(scene, geom, prim):
    """(v0, v1, v2) of (geom, prim) pairs; NaN rows for analytic shapes."""
    k = len(geom)
    out = [np.full((k, 3), np.nan) for _ in range(3)]
    for g in np.unique(geom):
        sel = geom == g
        G = scene.geometries[int(g)]
        if G.kind != "mesh":
            continue
        tri = np.asarray(G.vertices, np.float64)[G.faces[prim[sel]]]
        for c in range(3):
            out[c][sel] = tri[:, c]
    return out


def primitive_distance(scene, geom, prim, P):
    """Distance from points P to the surface of primitive (geom, prim): triangles and spheres;
    0 for analytic kinds it cannot evaluate (superellipsoids, ...: the two sides' hit points
    agreeing is then the whole test)."""
    geom = np.asarray(geom)
    prim = np.asarray(prim)
    d = np.zeros(len(P))
    v0, v1, v2 = _triangles(scene, geom, prim)
    tri = np.isfinite(v0[:, 0])
    if tri.any():
        d[tri] = triangle_distance(P[tri], v0[tri], v1[tri], v2[tri])
    for g in np.unique(geom):
        G = scene.geometries[int(g)]
        if G.kind == "sphere":
            sel = geom == g
            d[sel] = np.abs(np.linalg.norm(P[sel] - G.center, axis=1) - G.radius)
    return d


def _edge_counts(faces):
    """dict (a, b) sorted vertex pair -> number of faces using that edge."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return {(int(a), int(b)): int(c) for (a, b), c in zip(uniq, counts)}


def _crosses_surface(scene, gid, P, d, tol, edge_cache):
    """True if a ray with unit direction d through P (within tol of mesh gid's faces' borders)
    crosses the surface there: every face within tol of P is met from the same side, none
    edge-on, and no border edge of the mesh is within tol (a closed neighbourhood)."""
    G = scene.geometries[gid]
    V, F = np.asarray(G.vertices, np.float64), G.faces     # a float32 mesh too
    k = len(F)
    near = triangle_distance(np.broadcast_to(P, (k, 3)), V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]) <= tol
    idx = np.flatnonzero(near)
    if len(idx) < 2:
        return False
    n = np.cross(V[F[idx, 1]] - V[F[idx, 0]], V[F[idx, 2]] - V[F[idx, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    c = n @ d
    if np.any(np.abs(c) < 1e-6) or not (np.all(c > 0) or np.all(c < 0)):
        return False            # silhouette or edge-on: a graze, either answer is right
    if gid not in edge_cache:
        edge_cache[gid] = _edge_counts(F)
    counts = edge_cache[gid]
    for f in idx:
        for a, b in ((0, 1), (1, 2), (2, 0)):
            i, j = int(F[f, a]), int(F[f, b])
            if _segment_distance(P[None], V[i][None], V[j][None])[0] <= tol:
                if counts[(min(i, j), max(i, j))] < 2:
                    return False        # border of an open mesh
    return True


def _graze_tie(scene, g, p, P, o, d, tol, pos_rtol, edge_cache):
    """(tie, crack) for a hit at P on primitive (g, p) that the other side did not report:
    a tie when the ray only touches the surface there (a sphere's silhouette; a triangle's
    border that is an open edge or a silhouette), a crack when it crosses a closed surface at
    an interior edge or vertex, neither (a plain wrong answer) when P is inside the face."""
    G = scene.geometries[g]
    if G.kind == "sphere":
        c = G.center - o
        reach = np.linalg.norm(c - (c @ d) * d)      # closest approach of the ray to the centre
        return bool(abs(reach - G.radius) <= max(tol, pos_rtol * G.radius) * 10), False
    if G.kind != "mesh":
        return False, False
    v = np.asarray(G.vertices, np.float64)[G.faces[p]]
    # Where the ray line meets the face's plane, in float64 from the geometry (either side's t
    # is uncertain by tol along a grazing ray); then its distance to the face's border.
    n = np.cross(v[1] - v[0], v[2] - v[0])
    den = n @ d
    if den != 0:
        P = o + ((n @ (v[0] - o)) / den) * d
    border = min(_segment_distance(P[None], v[a][None], v[b][None])[0]
                 for a, b in ((0, 1), (1, 2), (2, 0)))
    if border > tol:
        return False, False
    crack = _crosses_surface(scene, g, P, d, tol, edge_cache)
    return not crack, crack


def hits(ours, ref, origins, directions, scene=None, tnear=0.0, tfar=np.inf,
         pos_rtol: float = POS_RTOL, t_rtol: float = T_RTOL, max_listed: int = 10) -> dict:
    """Hit agreement of `ours` against `ref` (objects with t, geom_id, prim_id, u, v, ng) for
    the rays (origins, directions). Ties on shared edges and vertices are resolved from the
    hit points; without `scene` only the hit points are compared (a prim id disagreement whose
    hit points agree is then a tie, and every hit/miss disagreement counts).

    Returns counts: rays, hits_ours, hits_ref, hit_miss (not ties), hit_miss_ties, cracks
    (ours passed a closed surface at an interior edge or vertex; part of hit_miss or prim),
    ref_cracks (the reference did; counted as ties), prim (not ties),
    prim_ties, t_err_max, t_rel_max, n_t_over, uv_max (same primitive), `examples` (first
    ray indices of each kind of failure), the tolerances and `ok`."""
    O = np.asarray(origins, np.float64).reshape(-1, 3)
    D = np.asarray(directions, np.float64).reshape(-1, 3)
    n = len(O)
    if len(D) != n:
        raise ValueError(f"origins ({n}) and directions ({len(D)}) differ in length")
    for name, h in (("ours", ours), ("ref", ref)):
        if len(h.t) != n:
            raise ValueError(f"{name} has {len(h.t)} hits for {n} rays")
    tn = np.broadcast_to(np.asarray(tnear, np.float64), (n,))
    tf = np.broadcast_to(np.asarray(tfar, np.float64), (n,))
    t_o, t_r = np.asarray(ours.t, np.float64), np.asarray(ref.t, np.float64)
    g_o, g_r = np.asarray(ours.geom_id), np.asarray(ref.geom_id)
    p_o, p_r = np.asarray(ours.prim_id), np.asarray(ref.prim_id)
    hit_o, hit_r = g_o >= 0, g_r >= 0
    dn = np.linalg.norm(D, axis=1)
    dn_safe = np.where(dn > 0, dn, 1.0)
    dunit = D / dn_safe[:, None]

    # Per-ray scale and the cosine with the surface normal (of whichever side hit).
    t_any = np.where(hit_r, t_r, np.where(hit_o, t_o, 0.0))
    t_any = np.where(np.isfinite(t_any), t_any, 0.0)
    P_any = O + t_any[:, None] * D
    scale = np.maximum.reduce([np.abs(O).max(axis=1), np.abs(P_any).max(axis=1), t_any * dn,
                               np.full(n, 1e-30)])
    def cosine(h):
        ng = np.asarray(h.ng, np.float64)
        ngn = np.linalg.norm(ng, axis=1)
        c = np.abs(np.einsum("ij,ij->i", ng, dunit)) / np.where(ngn > 0, ngn, 1.0)
        return np.where(ngn > 0, c, 1.0)
    cos_o, cos_r = cosine(ours), cosine(ref)
    # The smaller cosine of the two hits: a ray nearly in one face's plane may meet it anywhere
    # along a long stretch, and either answer is right there.
    cos = np.where(hit_o & hit_r, np.minimum(cos_o, cos_r), np.where(hit_r, cos_r, cos_o))
    tol = pos_rtol * scale / np.maximum(cos, 1e-12)

    both = hit_o & hit_r
    same = both & (g_o == g_r) & (p_o == p_r)
    P_o = O + np.where(hit_o, t_o, 0.0)[:, None] * D
    P_r = O + np.where(hit_r, t_r, 0.0)[:, None] * D
    gap = np.abs(np.subtract(t_o, t_r, out=np.zeros(n), where=both)) * dn   # along the ray

    # prim / geom disagreements: ties when the hit points agree and each lies on the other's.
    mism = np.flatnonzero(both & ~same)
    tie = gap[mism] <= tol[mism]
    if scene is not None and len(mism):
        tie &= primitive_distance(scene, g_o[mism], p_o[mism], P_r[mism]) <= tol[mism]
        tie &= primitive_distance(scene, g_r[mism], p_r[mism], P_o[mism]) <= tol[mism]
    point_tie = tie.copy()

    # prim disagreements at different points: a tie when the nearer hit is a graze that the
    # other side may pass (its surface is touched, not crossed, there).
    edge_cache: dict = {}
    cracks, ref_cracks = [], []
    if scene is not None:
        for j in np.flatnonzero(~tie):
            i = mism[j]
            near_o = t_o[i] < t_r[i]
            g, p = (g_o[i], p_o[i]) if near_o else (g_r[i], p_r[i])
            P = P_o[i] if near_o else P_r[i]
            tie[j], crack = _graze_tie(scene, int(g), int(p), P, O[i], dunit[i], tol[i],
                                       pos_rtol, edge_cache)
            if crack and near_o:        # the reference passed a closed surface: its error
                tie[j] = True
                ref_cracks.append(int(i))
            elif crack:
                cracks.append(int(i))
    prim_bad = mism[~tie]
    prim_ties = int(np.count_nonzero(tie))

    # hit/miss disagreements.
    hm = np.flatnonzero(hit_o != hit_r)
    hm_tie = np.zeros(len(hm), bool)
    if len(hm):
        t_h = np.where(hit_o[hm], t_o[hm], t_r[hm])
        g_h = np.where(hit_o[hm], g_o[hm], g_r[hm])
        p_h = np.where(hit_o[hm], p_o[hm], p_r[hm])
        P_h = O[hm] + t_h[:, None] * D[hm]
        ends = np.minimum(np.abs(t_h - tn[hm]), np.abs(t_h - tf[hm])) * dn[hm] <= tol[hm]
        hm_tie |= ends
        if scene is not None:
            for j in np.flatnonzero(~ends):
                i = hm[j]
                hm_tie[j], crack = _graze_tie(scene, int(g_h[j]), int(p_h[j]), P_h[j], O[i],
                                              dunit[i], tol[i], pos_rtol, edge_cache)
                if crack and hit_o[i]:
                    hm_tie[j] = True
                    ref_cracks.append(int(i))
                elif crack:
                    cracks.append(int(i))
    hm_bad = hm[~hm_tie]

    # t error across the surface, relative to the scale, over rays hitting the same point.
    agree = np.zeros(n, bool)
    agree[np.flatnonzero(same)] = True
    agree[mism[point_tie]] = True
    terr = np.where(agree, gap * cos / scale, 0.0)
    trel = np.where(agree, gap / np.maximum(t_r * dn, 1e-300), 0.0)
    t_bad = np.flatnonzero(terr > t_rtol)
    uv = 0.0
    if same.any():
        uv = float(max(np.abs(np.asarray(ours.u)[same] - np.asarray(ref.u)[same]).max(),
                       np.abs(np.asarray(ours.v)[same] - np.asarray(ref.v)[same]).max()))
    out = dict(rays=n, hits_ours=int(hit_o.sum()), hits_ref=int(hit_r.sum()),
               hit_miss=int(len(hm_bad)), hit_miss_ties=int(hm_tie.sum()), cracks=len(cracks),
               ref_cracks=len(ref_cracks),
               prim=int(len(prim_bad)), prim_ties=prim_ties,
               t_err_max=float(terr.max()) if n else 0.0,
               t_rel_max=float(trel.max()) if n else 0.0,
               n_t_over=int(len(t_bad)), uv_max=uv, pos_rtol=pos_rtol, t_rtol=t_rtol,
               examples=dict(hit_miss=hm_bad[:max_listed].tolist(),
                             prim=prim_bad[:max_listed].tolist(),
                             t=t_bad[np.argsort(-terr[t_bad])][:max_listed].tolist(),
                             cracks=cracks[:max_listed], ref_cracks=ref_cracks[:max_listed]))
    out["ok"] = out["hit_miss"] == 0 and out["prim"] == 0 and out["n_t_over"] == 0
    return out


def describe_rays(report: dict, origins, directions, ours, ref, kind: str = "hit_miss",
                  limit: int = 5) -> str:
    """Lines naming the failing rays of one kind, for assertion messages."""
    O = np.asarray(origins).reshape(-1, 3)
    D = np.asarray(directions).reshape(-1, 3)
    lines = []
    for i in report["examples"].get(kind, [])[:limit]:
        lines.append(f"  ray {i}: O={O[i].tolist()} D={D[i].tolist()} ours(t={ours.t[i]!r}, "
                     f"geom={int(ours.geom_id[i])}, prim={int(ours.prim_id[i])}) "
                     f"ref(t={ref.t[i]!r}, "
                     f"geom={int(ref.geom_id[i])}, prim={int(ref.prim_id[i])})")
    return "\n".join(lines)
