"""The scene: geometry, materials and lights, and the queries of DESIGN.md section 3.

A Scene keeps its geometry in float64 numpy arrays. The first query in a precision converts
them into a C scene of that precision; the first query with an accelerator, its parameters and
a precision builds that structure. Both are cached until the scene changes.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from . import _core
from . import shapes as _shapes
from .materials import as_material

# Geometry kinds shared with the C core (tr_core.h, TR_GEOM_*).
GEOM_KINDS = {"mesh": 0, "sphere": 1, "superellipsoid": 2, "conoid": 3, "cylindroid": 4}
PRECISIONS = {"float32": 32, "float64": 64}


@dataclass
class Geometry:
    """One geometry of a scene (what add_* created). Analytic shapes keep their parameters in
    `params` (for a sphere: center x, y, z, radius); meshes keep vertices and faces."""
    kind: str
    material: object
    vertices: np.ndarray | None = None      # (V, 3) float64
    faces: np.ndarray | None = None         # (F, 3) int32
    normals: np.ndarray | None = None       # (V, 3) float64 vertex normals, for smooth shading
    smooth: bool = False
    params: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shape: object = None                    # the tracer.shapes object of an analytic shape

    @property
    def center(self):
        return self.params[:3].copy() if self.kind == "sphere" else None

    @property
    def radius(self):
        return float(self.params[3]) if self.kind == "sphere" else None


class Hits:
    """Closest hits of a batch of rays: t, geom_id, prim_id, u, v, ng (and counters)."""
    __slots__ = ("t", "geom_id", "prim_id", "u", "v", "ng",
                 "nodes_visited", "cells_visited", "prims_tested", "max_siblings")

    def __init__(self, t, geom_id, prim_id, u, v, ng, counters=None):
        self.t, self.geom_id, self.prim_id, self.u, self.v, self.ng = t, geom_id, prim_id, u, v, ng
        if counters is None:
            self.nodes_visited = self.cells_visited = self.prims_tested = self.max_siblings = None
        else:
            self.nodes_visited, self.cells_visited, self.prims_tested, self.max_siblings = counters

    def __len__(self):
        return len(self.t)

    def __repr__(self):
        n = len(self.t)
        return f"Hits(n={n}, hit={int(np.count_nonzero(self.geom_id >= 0))})"


def _array(value, name, dtype=np.float64, ndim=2, cols=3):
    try:
        a = np.asarray(value)
    except Exception as exc:  # pragma: no cover - numpy raises for ragged input
        raise ValueError(f"{name} must be an array of shape (N, {cols}): {exc}") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name} must be numeric, got dtype {a.dtype}")
    if ndim == 2 and (a.ndim != 2 or a.shape[1] != cols):
        raise ValueError(f"{name} must have shape (N, {cols}), got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


def _vec3(value, name):
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _threads(threads):
    if threads is None:
        return os.cpu_count() or 1
    n = int(threads)
    if n != threads or n < 1:
        raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
    return n


def _precision(precision):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    return PRECISIONS[precision]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (unit length; zero where no face touches a vertex)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    fn = np.cross(v1 - v0, v2 - v0)
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


class Scene:
    def __init__(self):
        self._geoms: list[Geometry] = []
        self._lights: list[tuple[np.ndarray, np.ndarray]] = []
        self._cores: dict = {}      # precision bits -> C scene capsule
        self._accels: dict = {}     # (name, params, bits) -> (capsule, build stats)

    # ---- construction -------------------------------------------------------------------
    def _add(self, geom: Geometry) -> int:
        self._geoms.append(geom)
        self._changed()
        return len(self._geoms) - 1

    def _changed(self):
        self._cores.clear()
        self._accels.clear()

    def add_sphere(self, center=(0.0, 0.0, 0.0), radius=1.0, material=None, tessellate=None,
                   smooth=False) -> int:
        """Analytic sphere; returns its geometry id. tessellate=N adds instead a closed UV mesh
        of about N triangles (tracer.shapes; the paper's sphere is N = 400), with flat or
        (smooth=True) analytic vertex normals."""
        c = _vec3(center, "center")
        r = float(radius)
        if not np.isfinite(r) or r <= 0:
            raise ValueError(f"radius must be a positive finite number, got {radius!r}")
        n = _shapes.tessellation_count(tessellate, "closed")
        if n is not None:
            return self._add_tessellation(_shapes.tessellate_sphere(c, r, n), material, smooth)
        return self._add(Geometry("sphere", as_material(material),
                                  params=np.array([c[0], c[1], c[2], r])))

    def add_superellipsoid(self, center=(0.0, 0.0, 0.0), radii=(1.0, 1.0, 1.0), e1=1.0, e2=1.0,
                           rotation=None, material=None, tessellate=None, smooth=False) -> int:
        """Barr's superellipsoid ((|x|/a1)^(2/e2) + (|y|/a2)^(2/e2))^(e2/e1) + (|z|/a3)^(2/e1) = 1
        in its object frame (e1: north-south exponent, e2: east-west; 1, 1 is the ellipsoid),
        rotated by `rotation` (3x3 object-to-world matrix, or (axis, degrees)) and moved to
        `center`. tessellate=N: a closed mesh of about N triangles instead (docs/shapes.md)."""
        shape = _shapes.Superellipsoid.make(center, radii, e1, e2, rotation)
        return self._add_shape("superellipsoid", shape, material, tessellate, smooth, "closed")

    def add_conoid(self, center=(0.0, 0.0, 0.0), width=2.0, depth=2.0, height=1.0,
                   curve="ellipse", line_height=None, arc_angle=90.0, rotation=None,
                   material=None, tessellate=None, smooth=False) -> int:
        """Conoid: rulings parallel to the object plane x = 0 join a front directrix (y = -depth/2:
        an "ellipse", "parabola" or "serpentine" arc of `height` over x in [-width/2, width/2],
        standing on z = 0) to a straight line (y = +depth/2, z = line_height; default: height).
        An open patch; docs/shapes.md. tessellate=N: a mesh of about N triangles instead."""
        shape = _shapes.conoid(center, width, depth, height, curve, line_height, arc_angle, rotation)
        return self._add_shape("conoid", shape, material, tessellate, smooth, "patch")

    def add_cylindroid(self, center=(0.0, 0.0, 0.0), width=2.0, depth=2.0, height=1.0,
                       curve="ellipse", height2=0.5, curve2="parabola", arc_angle=90.0,
                       rotation=None, material=None, tessellate=None, smooth=False) -> int:
        """Cylindroid: rulings parallel to the object plane x = 0 join two curved directrices,
        `curve` of `height` at y = -depth/2 and `curve2` of `height2` at y = +depth/2, both over
        x in [-width/2, width/2] on z = 0. An open patch; docs/shapes.md."""
        shape = _shapes.cylindroid(center, width, depth, height, curve, height2, curve2,
                                   arc_angle, rotation)
        return self._add_shape("cylindroid", shape, material, tessellate, smooth, "patch")

    def _add_shape(self, kind, shape, material, tessellate, smooth, closure) -> int:
        n = _shapes.tessellation_count(tessellate, closure)
        if n is None:
            return self._add(Geometry(kind, as_material(material), params=shape.params(),
                                      shape=shape))
        return self._add_tessellation(shape.tessellate(n), material, smooth)

    def _add_tessellation(self, mesh, material, smooth) -> int:
        V, F, N = mesh
        return self.add_mesh(V, F, material=material, smooth=smooth, normals=N if smooth else None)

    def add_mesh(self, vertices, faces, material=None, smooth=False, normals=None) -> int:
        """Triangle mesh: vertices (V, 3) float, faces (F, 3) int (counter-clockwise = front).
        smooth=True interpolates vertex normals (given, or area-weighted from the faces)."""
        V = _array(vertices, "vertices")
        if not np.all(np.isfinite(V)):
            raise ValueError("vertices must be finite (found NaN or inf)")
        F_in = np.asarray(faces)
        if F_in.ndim != 2 or F_in.shape[1] != 3:
            raise ValueError(f"faces must have shape (F, 3), got {F_in.shape}")
        if F_in.size and not np.issubdtype(F_in.dtype, np.integer):
            if not np.all(np.mod(F_in, 1) == 0):
                raise ValueError(f"faces must be integer indices, got dtype {F_in.dtype}")
        F = np.ascontiguousarray(F_in, dtype=np.int64)
        if F.size and (F.min() < 0 or F.max() >= len(V)):
            raise ValueError(f"faces index out of range: indices must be in [0, {len(V)}), "
                             f"got min {F.min()} max {F.max()}")
        F = F.astype(np.int32)
        N = None
        if normals is not None:
            N = _array(normals, "normals")
            if N.shape != V.shape:
                raise ValueError(f"normals must have the shape of vertices {V.shape}, got {N.shape}")
            if not np.all(np.isfinite(N)):
                raise ValueError("normals must be finite")
        elif smooth:
            N = vertex_normals(V, F)
        return self._add(Geometry("mesh", as_material(material), vertices=V, faces=F,
                                  normals=N, smooth=bool(smooth)))

    def add_point_light(self, position, intensity=(1.0, 1.0, 1.0)):
        """Isotropic point light; intensity is RGB radiant intensity in W/sr."""
        p = _vec3(position, "position")
        i = np.asarray(intensity, dtype=np.float64)
        if i.ndim == 0:
            i = np.repeat(i, 3)
        if i.shape != (3,) or not np.all(np.isfinite(i)) or np.any(i < 0):
            raise ValueError(f"intensity must be 3 finite non-negative numbers, got {intensity!r}")
        self._lights.append((p, i))
        return len(self._lights) - 1

    # ---- inspection ---------------------------------------------------------------------
    @property
    def geometries(self) -> list[Geometry]:
        return list(self._geoms)

    @property
    def lights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return list(self._lights)

    def mesh(self, geom_id: int):
        """(vertices, faces) of a triangle geometry."""
        g = self._geometry(geom_id)
        if g.kind != "mesh":
            raise ValueError(f"geometry {geom_id} is a {g.kind}, not a triangle mesh")
        return g.vertices.copy(), g.faces.copy()

    def _geometry(self, geom_id) -> Geometry:
        if not (isinstance(geom_id, (int, np.integer)) and 0 <= geom_id < len(self._geoms)):
            raise ValueError(f"geom_id must be in [0, {len(self._geoms)}), got {geom_id!r}")
        return self._geoms[geom_id]

    def bounds(self):
        """(lo, hi) of all geometry, float64 (empty scene: zeros)."""
        if not self._geoms:
            return np.zeros(3), np.zeros(3)
        lo, hi = _core.scene_bounds(self._core(64))
        return np.array(lo), np.array(hi)

    # ---- C scene and accelerators ------------------------------------------------------
    def _core(self, bits: int):
        core = self._cores.get(bits)
        if core is None:
            geoms = [(GEOM_KINDS[g.kind], i, int(g.smooth), g.vertices, g.faces,
                      g.normals if g.smooth else None, np.ascontiguousarray(g.params, np.float64))
                     for i, g in enumerate(self._geoms)]
            core = self._cores[bits] = _core.scene_new(bits, geoms)
        return core

    def _accel(self, accel: str, bits: int, params: dict):
        key = (accel, tuple(sorted(params.items())), bits)
        entry = self._accels.get(key)
        if entry is None:
            core = self._core(bits)
            t0 = time.perf_counter()
            capsule, stats = _core.accel_build(core, accel, params)
            stats["time"] = time.perf_counter() - t0
            entry = self._accels[key] = (capsule, stats)
        return entry[0]

    def build(self, accel: str = "bvh", precision: str = "float64", **accel_params) -> dict:
        """Build (or rebuild) an accelerator now; returns its build statistics:
        time (s), nodes, leaves, memory (bytes), max_depth, and accelerator-specific entries."""
        bits = _precision(precision)
        key = (accel, tuple(sorted(accel_params.items())), bits)
        self._accels.pop(key, None)
        self._accel(accel, bits, accel_params)
        return dict(self._accels[key][1])

    # ---- queries ------------------------------------------------------------------------
    def _rays(self, origins, directions, tnear, tfar):
        O = _array(origins, "origins")
        D = _array(directions, "directions")
        if O.shape != D.shape:
            if O.shape[0] == 1:
                O = np.ascontiguousarray(np.broadcast_to(O, D.shape))
            elif D.shape[0] == 1:
                D = np.ascontiguousarray(np.broadcast_to(D, O.shape))
            else:
                raise ValueError(f"origins {O.shape} and directions {D.shape} must have the same shape")
        n = O.shape[0]

        def interval(value, name):
            a = np.asarray(value, dtype=np.float64)
            if a.ndim == 0:
                return np.full(n, float(a))
            if a.shape != (n,):
                raise ValueError(f"{name} must be a scalar or shape ({n},), got {a.shape}")
            return np.ascontiguousarray(a)
        return O, D, interval(tnear, "tnear"), interval(tfar, "tfar")

    def intersect(self, origins, directions, accel="bvh", precision="float64", tnear=0.0,
                  tfar=np.inf, stats=False, threads=None, **accel_params) -> Hits:
        """Closest hit of each ray with tnear <= t <= tfar (t in units of the direction's length)."""
        bits = _precision(precision)
        O, D, tn, tf = self._rays(origins, directions, tnear, tfar)
        nthreads = _threads(threads)
        cap = self._accel(accel, bits, accel_params)
        n = len(O)
        t, u, v = np.empty(n), np.empty(n), np.empty(n)
        geom_id, prim_id = np.empty(n, np.int32), np.empty(n, np.int32)
        ng = np.empty((n, 3))
        counters = tuple(np.empty(n, np.int64) for _ in range(4)) if stats else None
        _core.intersect(self._core(bits), cap, O, D, tn, tf, t, geom_id, prim_id, u, v, ng,
                        *(counters or (None, None, None, None)), nthreads)
        return Hits(t, geom_id, prim_id, u, v, ng, counters)

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, accel="bvh",
                 precision="float64", threads=None, **accel_params) -> np.ndarray:
        """True where some surface is hit with tnear <= t <= tfar (any hit)."""
        bits = _precision(precision)
        O, D, tn, tf = self._rays(origins, directions, tnear, tfar)
        cap = self._accel(accel, bits, accel_params)
        blocked = np.empty(len(O), np.uint8)
        _core.occluded(self._core(bits), cap, O, D, tn, tf, blocked, _threads(threads))
        return blocked.view(bool)

    def spawn(self, origins, directions, new_directions, accel="bvh", precision="float64",
              threads=None, **accel_params) -> np.ndarray:
        """Where secondary rays start: for each ray's closest hit, the origin from which a ray
        leaving in new_directions[i] starts under the renderer's offset rule (tr_prims.c);
        NaN rows where the ray misses."""
        bits = _precision(precision)
        O, D, tn, tf = self._rays(origins, directions, 0.0, np.inf)
        W = _array(new_directions, "new_directions")
        if W.shape != O.shape:
            raise ValueError(f"new_directions must have shape {O.shape}, got {W.shape}")
        cap = self._accel(accel, bits, accel_params)
        out = np.empty_like(O)
        _core.spawn(self._core(bits), cap, O, D, tn, tf, W, out, _threads(threads))
        return out

    def __repr__(self):
        kinds = {}
        for g in self._geoms:
            kinds[g.kind] = kinds.get(g.kind, 0) + 1
        return f"Scene({kinds}, lights={len(self._lights)})"


def accelerators() -> list[str]:
    """Names of the accelerators in the C registry."""
    return [name for name, _ in _core.accelerators()]


def accelerator_params(name: str) -> dict:
    """Parameter definitions of an accelerator: name -> dict(type, default, choices, doc)."""
    for acc, params in _core.accelerators():
        if acc == name:
            return {p[0]: {"type": p[1], "default": p[2], "choices": p[3], "doc": p[4]}
                    for p in params}
    raise ValueError(f"unknown accelerator {name!r}; valid: {', '.join(accelerators())}")
