"""The scene: geometry, materials and lights, and the queries of DESIGN.md section 3.

A Scene keeps its geometry in float64 numpy arrays (meshes: one copy of what add_mesh was
given, read-only; vertices given as a float32 array stay float32, so that a float32 scene of a
large mesh holds no float64 copy of it). The first query in a precision makes a C scene of that
precision, which reads the mesh arrays in place rather than copying them; the first query with
an accelerator, its parameters and a precision builds that structure. Both are cached until the
scene changes.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import _core, registry
from . import shapes as _shapes
from .materials import as_material
from .validate import flag, real_array, real_number, unit_rows

# Geometry kinds shared with the C core (tr_core.h, TR_GEOM_*).
GEOM_KINDS = {"mesh": 0, "sphere": 1, "superellipsoid": 2, "conoid": 3, "cylindroid": 4}
PRECISIONS = {"float32": 32, "float64": 64}


@dataclass
class Geometry:
    """One geometry of a scene (what add_* created). Analytic shapes keep their parameters in
    `params` (for a sphere: center x, y, z, radius); meshes keep vertices and faces."""
    kind: str
    material: object
    vertices: np.ndarray | None = None      # (V, 3) float64, or float32 as add_mesh was given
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
    """Closest hits of a batch of rays: t, geom_id, prim_id, u, v, ng; with stats=True also the
    counters nodes_visited, cells_visited, prims_tested and the accelerator's own in `counters`
    (name -> per-ray array; the octree's max_siblings)."""
    __slots__ = ("t", "geom_id", "prim_id", "u", "v", "ng",
                 "nodes_visited", "cells_visited", "prims_tested", "counters")

    def __init__(self, t, geom_id, prim_id, u, v, ng, counters=None, extra=None):
        self.t, self.geom_id, self.prim_id, self.u, self.v, self.ng = t, geom_id, prim_id, u, v, ng
        if counters is None:
            self.nodes_visited = self.cells_visited = self.prims_tested = self.counters = None
        else:
            self.nodes_visited, self.cells_visited, self.prims_tested = counters
            self.counters = dict(extra or {})

    @property
    def max_siblings(self):
        """The octree's most sibling octants entered under one parent, per ray (zeros for the
        other accelerators; None without stats)."""
        if self.counters is None:
            return None
        return self.counters.get("max_siblings", np.zeros(len(self.t), np.int64))

    def __len__(self):
        return len(self.t)

    def __repr__(self):
        n = len(self.t)
        return f"Hits(n={n}, hit={int(np.count_nonzero(self.geom_id >= 0))})"


def _array(value, name, cols=3, copy=True, float32=False):
    """A float64 (N, cols) array of `value` (real numbers only; see validate.real_array);
    with float32=True, a float32 numpy array stays float32."""
    if float32 and isinstance(value, np.ndarray) and value.dtype == np.float32:
        a = np.array(value, order="C", copy=True)       # (only add_mesh asks: it copies)
    else:
        a = real_array(value, name, copy=copy)
    if a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{name} must have shape (N, {cols}), got {a.shape}")
    return a


def _faces(faces, nvertices: int) -> np.ndarray:
    """(F, 3) int32 vertex indices, from integers or integral floats, checked against the
    vertex count in their own type (a uint64 2**64-1 is reported as itself)."""
    try:
        F = np.asarray(faces)
    except (TypeError, ValueError) as exc:      # ragged nested sequences
        raise ValueError(f"faces must be an array of shape (F, 3): {exc}") from None
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {F.shape}")
    if F.dtype.kind not in "iuf":
        raise ValueError(f"faces must be integer vertex indices, got dtype {F.dtype}")
    if F.size == 0:
        return np.zeros((0, 3), np.int32)
    if F.dtype.kind == "f" and not np.all(np.isfinite(F) & (np.mod(F, 1) == 0)):
        raise ValueError(f"faces must be integer indices, got dtype {F.dtype} with "
                         f"non-integral values")
    lo, hi = F.min(), F.max()
    if lo < 0 or hi >= nvertices:
        show = (lambda x: f"{x.item():g}") if F.dtype.kind == "f" else str
        raise ValueError(f"faces index out of range: indices must be in [0, {nvertices}), "
                         f"got min {show(lo)} max {show(hi)}")
    return F.astype(np.int32)


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only view of `a` (which is made read-only too). The C scenes read mesh arrays in
    place (tr_scene.c), so these must never change; a view of a read-only array cannot be made
    writeable again."""
    a.flags.writeable = False
    return a.view()


def _vec3(value, name):
    a = real_array(value, name)
    if a.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


MAX_THREADS = 2**31 - 1   # the C core's int
# Read once: os.cpu_count() reads /sys on every call, 6-7 us, a fifth of the fixed cost of a
# query of a few thousand rays.
CORES = os.cpu_count() or 1


def _threads(threads):
    """Worker threads for one call: None -> os.cpu_count(); n in [1, MAX_THREADS] ->
    min(n, os.cpu_count()). More threads than cores only cost start-up and switching time
    (results never depend on the count), so such requests are capped rather than refused."""
    cores = CORES
    if threads is None:
        return cores
    ok = isinstance(threads, (int, np.integer)) and not isinstance(threads, bool)
    if not ok or not 1 <= threads <= MAX_THREADS:
        raise ValueError(f"threads must be None or an integer in [1, {MAX_THREADS}] "
                         f"(capped at the {cores} cores), got {threads!r}")
    return int(min(threads, cores))


def _precision(precision):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    return PRECISIONS[precision]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (unit length; zero where no face touches a vertex). The
    edges are scaled by the mesh's longest edge component first, so that the cross products
    neither overflow (coordinates above about 1e154) nor underflow (tiny meshes)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    with np.errstate(over="ignore", invalid="ignore"):
        e1, e2 = v1 - v0, v2 - v0
        scale = max(float(np.max(np.abs(e1), initial=0.0)), float(np.max(np.abs(e2), initial=0.0)))
        if np.isfinite(scale) and scale > 0:
            e1, e2 = e1 / scale, e2 / scale
        fn = np.cross(e1, e2)
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return unit_rows(n)


class Scene:
    def __init__(self):
        self._geoms: list[Geometry] = []
        self._lights: list[tuple[np.ndarray, np.ndarray]] = []
        self._cores: dict = {}      # precision bits -> C scene capsule
        self._accels: dict = {}     # (name, params, bits) -> (capsule, build stats)
        # Held while the scene changes and while a query picks its C scene and accelerator,
        # so that add_* from another thread never pairs a structure with the wrong scene.
        # Queries keep their pair alive and run on it after releasing the lock.
        self._lock = threading.RLock()

    def __getstate__(self):
        """For pickle and copy: the geometry and lights (lists of their own, so that adding to a
        copy leaves the original alone), without the lock or the C structures (capsules cannot
        be pickled; they are rebuilt on the first query)."""
        state = dict(self.__dict__, _geoms=list(self._geoms), _lights=list(self._lights),
                     _cores={}, _accels={})
        del state["_lock"]
        state.pop("_material_table", None)      # tracer/render.py's cache
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.RLock()
        for g in self._geoms:        # unpickled arrays come back writeable
            for name in ("vertices", "faces", "normals"):
                a = getattr(g, name)
                if a is not None and a.flags.writeable:
                    setattr(g, name, _frozen(a))

    # ---- construction -------------------------------------------------------------------
    def _add(self, geom: Geometry) -> int:
        with self._lock:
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
        smooth = flag("smooth", smooth)
        r = real_number("radius", radius)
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
        smooth = flag("smooth", smooth)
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
        smooth=True interpolates vertex normals (given, or area-weighted from the faces).
        A float32 vertex array is kept in float32 (both precisions read it exactly; a float32
        scene then needs 12 bytes a vertex, not 24); any other is kept in float64."""
        smooth = flag("smooth", smooth)
        V = _array(vertices, "vertices", float32=True)   # copies: later changes to the
        if not np.all(np.isfinite(V)):                    # caller's arrays do not reach the scene
            raise ValueError("vertices must be finite (found NaN or inf)")
        F = _faces(faces, len(V))
        N = None
        if normals is not None:
            N = _array(normals, "normals")
            if N.shape != V.shape:
                raise ValueError(f"normals must have the shape of vertices {V.shape}, got {N.shape}")
            if not np.all(np.isfinite(N)):
                raise ValueError("normals must be finite")
        elif smooth:
            N = vertex_normals(V.astype(np.float64, copy=False), F)
        return self._add(Geometry("mesh", as_material(material), vertices=_frozen(V),
                                  faces=_frozen(F), normals=None if N is None else _frozen(N),
                                  smooth=smooth))

    def add_point_light(self, position, intensity=(1.0, 1.0, 1.0)):
        """Isotropic point light; intensity is RGB radiant intensity in W/sr."""
        p = _vec3(position, "position")
        i = real_array(intensity, "intensity")
        if i.ndim == 0:
            i = np.repeat(i, 3)
        if i.shape != (3,) or not np.all(np.isfinite(i)) or np.any(i < 0):
            raise ValueError(f"intensity must be 3 finite non-negative numbers, got {intensity!r}")
        with self._lock:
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
        if (isinstance(geom_id, bool) or not isinstance(geom_id, (int, np.integer))
                or not 0 <= geom_id < len(self._geoms)):
            raise ValueError(f"geom_id must be in [0, {len(self._geoms)}), got {geom_id!r}")
        return self._geoms[geom_id]

    def bounds(self):
        """(lo, hi) of all geometry, float64 (empty scene: zeros)."""
        with self._lock:
            if not self._geoms:
                return np.zeros(3), np.zeros(3)
            # A float64 C scene made only for this is not kept: a float32 scene (camera
            # framing, the CLI) should not hold a float64 copy of its geometry (issue 15).
            core = self._cores.get(64) or self._core(64, keep=False)
        lo, hi = _core.scene_bounds(core)
        return np.array(lo), np.array(hi)

    # ---- C scene and accelerators ------------------------------------------------------
    def _core(self, bits: int, keep: bool = True, nthreads: int = 1):
        """The C scene of one precision (made on nthreads threads: the result does not
        depend on them)."""
        with self._lock:
            core = self._cores.get(bits)
            if core is None:
                geoms = [(GEOM_KINDS[g.kind], i, int(g.smooth), g.vertices, g.faces,
                          g.normals if g.smooth else None,
                          np.ascontiguousarray(g.params, np.float64))
                         for i, g in enumerate(self._geoms)]
                core = _core.scene_new(bits, geoms, nthreads)
                if keep:
                    self._cores[bits] = core
            return core

    def _accel(self, accel: str, bits: int, params: dict, nthreads: int = 1):
        """The accelerator (built now if needed, on nthreads threads where the accelerator
        can: the result does not depend on them, so they are not part of the key)."""
        with self._lock:
            key = (accel, tuple(sorted(params.items())), bits)
            entry = self._accels.get(key)
            if entry is None:
                core = self._core(bits, nthreads=nthreads)
                t0 = time.perf_counter()
                if registry.python_build(accel) is not None:
                    capsule, stats = registry.build_tree(core, accel, params,
                                                         self._prim_bounds(bits))
                else:
                    capsule, stats = _core.accel_build(core, accel, params, nthreads)
                stats["time"] = time.perf_counter() - t0
                entry = self._accels[key] = (capsule, stats)
            return entry[0]

    def _prepared(self, accel: str, bits: int, params: dict, nthreads: int = 1):
        """(C scene, accelerator) of one state of the scene, for one query."""
        with self._lock:
            return self._core(bits, nthreads=nthreads), self._accel(accel, bits, params, nthreads)

    def _prim_bounds(self, bits: int) -> np.ndarray:
        raw = _core.prim_bounds(self._core(bits))
        return np.frombuffer(raw, np.float64).reshape(-1, 2, 3).copy()

    def prim_bounds(self, precision: str = "float64") -> np.ndarray:
        """Each primitive's box as the core sees it in that precision: (N, 2, 3) float64, lo then
        hi; inf or NaN where a primitive is unbounded there (a float32 sphere at 1e300).
        Primitives are numbered geometry by geometry, a mesh's triangles in face order."""
        return self._prim_bounds(_precision(precision))

    def prim_centroids(self, precision: str = "float64") -> np.ndarray:
        """Centres of prim_bounds(precision): (N, 3) float64 (inf or NaN where unbounded)."""
        b = self.prim_bounds(precision)
        with np.errstate(invalid="ignore", over="ignore"):
            return 0.5 * b[:, 0] + 0.5 * b[:, 1]

    def build(self, accel: str = "bvh", precision: str = "float64", threads=None,
              **accel_params) -> dict:
        """Build (or rebuild) an accelerator now; returns its build statistics:
        time (s), nodes, leaves, memory (bytes), max_depth, and accelerator-specific entries.
        threads: as for queries (None: all cores); the BVH builds on them, and its tree is the
        same for any number; the other built-in accelerators build on one."""
        bits = _precision(precision)
        nthreads = _threads(threads)
        key = (accel, tuple(sorted(accel_params.items())), bits)
        with self._lock:
            self._accels.pop(key, None)
            self._accel(accel, bits, accel_params, nthreads)
            return dict(self._accels[key][1])

    # ---- queries ------------------------------------------------------------------------
    def _rays(self, origins, directions, tnear, tfar):
        O = _array(origins, "origins", copy=False)
        D = _array(directions, "directions", copy=False)
        if O.shape != D.shape:
            if O.shape[0] == 1:
                O = np.ascontiguousarray(np.broadcast_to(O, D.shape))
            elif D.shape[0] == 1:
                D = np.ascontiguousarray(np.broadcast_to(D, O.shape))
            else:
                raise ValueError(f"origins {O.shape} and directions {D.shape} must have the same shape")
        n = O.shape[0]

        def interval(value, name):
            a = real_array(value, name, copy=False)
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
        core, cap = self._prepared(accel, bits, accel_params, nthreads)
        n = len(O)
        t, u, v = np.empty(n), np.empty(n), np.empty(n)
        geom_id, prim_id = np.empty(n, np.int32), np.empty(n, np.int32)
        ng = np.empty((n, 3))
        counters = tuple(np.empty(n, np.int64) for _ in range(3)) if stats else None
        extra = np.empty((n, _core.MAX_EXTRA_COUNTERS), np.int64) if stats else None
        _core.intersect(core, cap, O, D, tn, tf, t, geom_id, prim_id, u, v, ng,
                        *(counters or (None, None, None)), extra, nthreads)
        names = registry.counter_names(accel) if stats else ()
        return Hits(t, geom_id, prim_id, u, v, ng, counters,
                    {name: extra[:, k].copy() for k, name in enumerate(names)})

    def occluded(self, origins, directions, tnear=0.0, tfar=np.inf, accel="bvh",
                 precision="float64", threads=None, **accel_params) -> np.ndarray:
        """True where some surface is hit with tnear <= t <= tfar (any hit)."""
        bits = _precision(precision)
        O, D, tn, tf = self._rays(origins, directions, tnear, tfar)
        nthreads = _threads(threads)
        core, cap = self._prepared(accel, bits, accel_params, nthreads)
        blocked = np.empty(len(O), np.uint8)
        _core.occluded(core, cap, O, D, tn, tf, blocked, nthreads)
        return blocked.view(bool)

    def spawn(self, origins, directions, new_directions, accel="bvh", precision="float64",
              threads=None, **accel_params) -> np.ndarray:
        """Where secondary rays start: for each ray's closest hit, the origin from which a ray
        leaving in new_directions[i] starts under the renderer's offset rule (tr_prims.c);
        NaN rows where the ray misses."""
        bits = _precision(precision)
        O, D, tn, tf = self._rays(origins, directions, 0.0, np.inf)
        W = _array(new_directions, "new_directions", copy=False)
        if W.shape != O.shape:
            raise ValueError(f"new_directions must have shape {O.shape}, got {W.shape}")
        nthreads = _threads(threads)
        core, cap = self._prepared(accel, bits, accel_params, nthreads)
        out = np.empty_like(O)
        _core.spawn(core, cap, O, D, tn, tf, W, out, nthreads)
        return out

    def __repr__(self):
        kinds = {}
        for g in self._geoms:
            kinds[g.kind] = kinds.get(g.kind, 0) + 1
        return f"Scene({kinds}, lights={len(self._lights)})"


def accelerators() -> list[str]:
    """Names of the accelerators: the built-in ones, then plugins and Python-built ones in the
    order they were registered."""
    return [name for name, *_ in _core.accelerators()]


def _range(kind, lo, hi):
    as_int = kind == "int"
    return tuple(int(x) if as_int and np.isfinite(x) else x for x in (lo, hi))


def accelerator_params(name: str) -> dict:
    """Parameter definitions of an accelerator: name -> dict(type, default, range, choices, doc);
    range is (lo, hi), inclusive, for numbers and None for a choice."""
    for acc, _doc, _origin, params, _counters in _core.accelerators():
        if acc == name:
            return {p[0]: {"type": p[1], "default": p[2],
                           "range": None if p[1] == "choice" else _range(p[1], p[3], p[4]),
                           "choices": p[5], "doc": p[6]}
                    for p in params}
    raise ValueError(f"unknown accelerator {name!r}; valid: {', '.join(accelerators())}")
