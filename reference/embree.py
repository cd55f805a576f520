"""Intel Embree 4 (through embreex) as the hit reference for a tr.Scene's triangles.

    from reference import embree
    ref = embree.intersect(scene, origins, directions)     # Hits: t, geom_id, prim_id, u, v, ng
    tri, ids = embree.triangle_scene(scene)                 # float32-rounded triangles-only copy

Embree sees only triangle meshes: analytic shapes (spheres, superellipsoids, ...) have no
Embree counterpart here, so they are left out and listed in `EmbreeScene.skipped`; compare
them against the tracer's brute force instead (reference.check does).

embreex quirks handled here (../shared/notes/embreex.md):
- float32 only: vertices and rays are rounded to float32 before Embree sees them. For a fair
  comparison feed the tracer the same rounded values: `triangle_scene(scene)` and
  `round_rays(origins, directions)`.
- no length checks (a short array reads out of bounds and can crash): shapes are checked here.
- tnear is fixed at 0: tnear > 0 is emulated by moving the origin to O + tnear D (float32)
  and shortening tfar; this is a slightly different ray, so exact comparisons should offset
  their origins themselves and pass tnear=0.
- per-ray tfar goes through `dists`, a float32 array that Embree overwrites (a copy is passed).
- misses leave tfar at 1e37: they are mapped to t=inf, geom_id=prim_id=-1, u=v=0, ng=0.
- OCCLUDED with output=1 returns garbage: occlusion uses the array form (0 = occluded).
- the scene is committed lazily on the first run and geometry added later is ignored: the
  scene is committed once here, with one dummy ray, before any (threaded) query.
- one run() is single-threaded with the GIL released: batches are split over threads.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import MissingReference

MISS_TFAR = 1e36          # embreex leaves tfar at float32(1e37) on a miss; anything above is one
_CHUNK = 65536            # rays per run() call when a batch is split over threads


def _require():
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        raise MissingReference("embreex", "reference.embree") from None
    return rtcore_scene, TriangleMesh


class Hits:
    """Closest hits with the tracer's field names (tracer.Hits without the counters)."""
    __slots__ = ("t", "geom_id", "prim_id", "u", "v", "ng")

    def __init__(self, t, geom_id, prim_id, u, v, ng):
        self.t, self.geom_id, self.prim_id, self.u, self.v, self.ng = t, geom_id, prim_id, u, v, ng

    def __len__(self):
        return len(self.t)

    def __repr__(self):
        return f"embree.Hits(n={len(self.t)}, hit={int(np.count_nonzero(self.geom_id >= 0))})"


def _rays(origins, directions):
    """(N, 3) float32 C-contiguous origins and directions; (1, 3) broadcasts to N."""
    O = np.asarray(origins)
    D = np.asarray(directions)
    for name, a in (("origins", O), ("directions", D)):
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{name} must be numeric, got dtype {a.dtype}")
    if O.shape[0] != D.shape[0]:
        if O.shape[0] == 1:
            O = np.broadcast_to(O, D.shape)
        elif D.shape[0] == 1:
            D = np.broadcast_to(D, O.shape)
        else:
            raise ValueError(f"origins {O.shape} and directions {D.shape} must have the same shape")
    return (np.ascontiguousarray(O, dtype=np.float32), np.ascontiguousarray(D, dtype=np.float32))


def _interval(value, n, name):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a scalar or shape ({n},), got {a.shape}")
    return a


def round_rays(origins, directions):
    """The rays Embree actually traces, as float64 arrays (each component rounded to float32)."""
    O, D = _rays(origins, directions)
    return O.astype(np.float64), D.astype(np.float64)


def mesh_geometries(scene) -> tuple[list[int], list[tuple[int, str]]]:
    """(geom ids of triangle meshes, [(geom id, kind)] of the others, which Embree cannot see)."""
    meshes, other = [], []
    for i, g in enumerate(scene.geometries):
        (meshes if g.kind == "mesh" else other).append(i if g.kind == "mesh" else (i, g.kind))
    return meshes, other


def triangle_scene(scene):
    """A new tr.Scene with only the triangle meshes of `scene`, vertices rounded to float32
    (what Embree sees), materials, smoothness and lights kept. Returns (scene, geom_ids) where
    geom_ids[new id] is the id in the original scene."""
    import tracer as tr

    out = tr.Scene()
    ids, _ = mesh_geometries(scene)
    for gid in ids:
        g = scene.geometries[gid]
        V = np.asarray(g.vertices, np.float32).astype(np.float64)
        out.add_mesh(V, g.faces, material=g.material, smooth=g.smooth,
                     normals=g.normals if g.smooth else None)
    for p, i in scene.lights:
        out.add_point_light(p, i)
    return out, np.asarray(ids, dtype=np.int32)


class EmbreeScene:
    """An embreex scene holding the triangle meshes of a tr.Scene, committed at construction.

    geom_ids[k] is the tracer geom id of Embree geometry k; skipped lists (geom id, kind) of
    the geometries Embree cannot see (analytic shapes)."""

    def __init__(self, scene, robust: bool = True):
        rtcore_scene, TriangleMesh = _require()
        self._scene = rtcore_scene.EmbreeScene(robust=robust)
        ids, self.skipped = mesh_geometries(scene)
        keep = []
        for gid in ids:
            g = scene.geometries[gid]
            F = np.ascontiguousarray(g.faces, dtype=np.int32)
            if F.size == 0:
                continue        # an empty mesh would still take a geomID; nothing to hit
            V = np.ascontiguousarray(g.vertices, dtype=np.float32)
            if F.min() < 0 or F.max() >= len(V):
                raise ValueError(f"geometry {gid}: face index out of range [0, {len(V)})")
            TriangleMesh(self._scene, V, F)
            keep.append(gid)
        self.geom_ids = np.asarray(keep + [-1], dtype=np.int32)   # [-1] maps Embree's miss
        self.n_triangles = sum(len(scene.geometries[g].faces) for g in keep)
        # Commit now (lazy commit inside run() is not thread-safe).
        self._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))

    # ---- queries ---------------------------------------------------------------------------
    def _map(self, fn, n, threads):
        threads = (os.cpu_count() or 1) if threads is None else int(threads)
        parts = [slice(a, min(n, a + _CHUNK)) for a in range(0, n, _CHUNK)]
        if threads <= 1 or len(parts) <= 1:
            return [fn(sl) for sl in parts]
        with ThreadPoolExecutor(min(threads, len(parts))) as ex:
            return list(ex.map(fn, parts))

    def intersect(self, origins, directions, tnear=0.0, tfar=np.inf, threads=None) -> Hits:
        """Closest hits with tnear <= t <= tfar, in the tracer's field names and dtypes."""
        O, D = _rays(origins, directions)
        n = len(O)
        tn = _interval(tnear, n, "tnear")
        tf = _interval(tfar, n, "tfar")
        shift = np.any(tn != 0)
        if shift:   # Embree's tnear is 0: start the ray at tnear instead.
            O = np.ascontiguousarray((O + tn[:, None].astype(np.float32) * D), np.float32)
            tf = tf - tn
        dists = np.ascontiguousarray(np.where(tf >= 0, tf, -1.0), dtype=np.float32)
        t = np.full(n, np.inf)
        prim = np.full(n, -1, np.int32)
        geom = np.full(n, -1, np.int32)
        u = np.zeros(n)
        v = np.zeros(n)
        ng = np.zeros((n, 3))

        def run(sl):
            d = dists[sl].copy()                 # Embree writes the hit distances into it
            res = self._scene.run(O[sl], D[sl], dists=d, output=1)
            hit = res["primID"] >= 0
            idx = np.flatnonzero(hit) + sl.start
            t[idx] = res["tfar"][hit]
            prim[idx] = res["primID"][hit]
            geom[idx] = self.geom_ids[res["geomID"][hit]]
            u[idx] = res["u"][hit]
            v[idx] = res["v"][hit]
            ng[idx] = res["Ng"][hit]

        if n:
            self._map(run, n, threads)
        if shift:
            t = np.where(geom >= 0, t + tn, np.inf)
        return Hits(t, geom, prim, u, v, ng)

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, threads=None) -> np.ndarray:
        """True where some triangle is hit with tnear <= t <= tfar."""
        O, D = _rays(origins, directions)
        n = len(O)
        tn = _interval(tnear, n, "tnear")
        tf = _interval(tfar, n, "tfar")
        if np.any(tn != 0):
            O = np.ascontiguousarray((O + tn[:, None].astype(np.float32) * D), np.float32)
            tf = tf - tn
        dists = np.ascontiguousarray(np.where(tf >= 0, tf, -1.0), dtype=np.float32)
        out = np.zeros(n, bool)

        def run(sl):
            # The array form only: 0 = occluded, -1 = free (output=1 would be garbage).
            out[sl] = self._scene.run(O[sl], D[sl], dists=dists[sl].copy(), query="OCCLUDED") == 0

        if n:
            self._map(run, n, threads)
        return out


_cache: dict = {}


def _embree_scene(scene) -> EmbreeScene:
    """EmbreeScene of `scene`, rebuilt when the scene's geometry list changed."""
    key = id(scene)
    sig = tuple((id(g.vertices), id(g.faces), g.kind) for g in scene.geometries)
    entry = _cache.get(key)
    if entry is None or entry[0] is not scene or entry[1] != sig:
        if len(_cache) > 8:
            _cache.clear()
        entry = _cache[key] = (scene, sig, EmbreeScene(scene))
    return entry[2]


def intersect(scene, origins, directions, tnear=0.0, tfar=np.inf, threads=None) -> Hits:
    """Embree's closest hits of the scene's triangles (see module doc for float32 and tnear)."""
    return _embree_scene(scene).intersect(origins, directions, tnear, tfar, threads)


def occluded(scene, origins, directions, tnear=0.0, tfar=np.inf, threads=None) -> np.ndarray:
    """Embree's any-hit answer for the scene's triangles."""
    return _embree_scene(scene).occluded(origins, directions, tnear, tfar, threads)
