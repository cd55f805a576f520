"""Scenes and rays shared by the tests: closed and open meshes, overlapping spheres, and the
adversarial rays of issue 2 (edges, vertices, axis-parallel with signed zeros, grazing)."""
from __future__ import annotations

import numpy as np

import tracer as tr
from tracer.shapes import icosphere  # noqa: F401  (tests import it from here)


def grid_plane(n=4, size=2.0, z=0.0, jitter=0.0, rng=None):
    """Open mesh: an n x n grid of quads split in two triangles, in the plane z."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    if jitter and rng is not None:
        V[:, 2] += rng.uniform(-jitter, jitter, len(V))
    F = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            b, c, d = a + n + 1, a + 1, a + n + 2
            F += [(a, b, d), (a, d, c)]
    return V, np.array(F, np.int32)


def random_scene(seed, n_spheres=6, n_meshes=3, scale=1.0, offset=(0.0, 0.0, 0.0)):
    """Overlapping spheres, closed icospheres and open jittered planes."""
    rng = np.random.default_rng(seed)
    s = tr.Scene()
    off = np.asarray(offset, float)
    for _ in range(n_spheres):
        s.add_sphere(off + scale * rng.uniform(-1, 1, 3), scale * rng.uniform(0.1, 0.6))
    for k in range(n_meshes):
        if k % 2 == 0:
            V, F = icosphere(level=int(rng.integers(1, 3)), radius=scale * rng.uniform(0.2, 0.8),
                             center=off + scale * rng.uniform(-1, 1, 3))
        else:
            V, F = grid_plane(n=int(rng.integers(2, 6)), size=2 * scale, z=0.0, jitter=0.1 * scale, rng=rng)
            V = V + off + scale * np.array([0, 0, rng.uniform(-0.5, 0.5)])
        s.add_mesh(V, F)
    return s


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rays(seed, n, scale=1.0, offset=(0.0, 0.0, 0.0)):
    """Rays from outside the scene towards it, from inside it, and random."""
    rng = np.random.default_rng(seed)
    off = np.asarray(offset, float)
    k = n // 3
    o1 = off + scale * unit(rng.normal(size=(k, 3))) * 4
    d1 = unit(off + scale * rng.uniform(-1, 1, (k, 3)) - o1)
    o2 = off + scale * rng.uniform(-1.2, 1.2, (k, 3))
    d2 = unit(rng.normal(size=(k, 3)))
    o3 = off + scale * rng.uniform(-3, 3, (n - 2 * k, 3))
    d3 = rng.normal(size=(n - 2 * k, 3))
    return np.concatenate([o1, o2, o3]), np.concatenate([d1, d2, d3])


def axis_rays(scale=1.0, offset=(0.0, 0.0, 0.0), n=7):
    """Axis-parallel rays with +0.0 and -0.0 components, through a lattice of points."""
    off = np.asarray(offset, float)
    pts = np.linspace(-1.0, 1.0, n) * scale
    O, D = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            for zero in (0.0, -0.0):
                d = np.full(3, zero)
                d[axis] = sign
                for a in pts:
                    for b in pts:
                        o = off.copy()
                        o[axis] -= sign * 4 * scale
                        o[(axis + 1) % 3] += a
                        o[(axis + 2) % 3] += b
                        O.append(o)
                        D.append(d.copy())
    return np.array(O), np.array(D)


def edge_vertex_rays(V, F, origin):
    """Rays from `origin` aimed exactly at every vertex and every edge midpoint of a mesh."""
    targets = [V]
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    targets.append(0.5 * (V[E[:, 0]] + V[E[:, 1]]))
    P = np.concatenate(targets)
    O = np.broadcast_to(np.asarray(origin, float), P.shape).copy()
    return O, P - O


def hit_points(O, D, hits):
    return O + hits.t[:, None] * D


def median_split_tree(bounds, params):
    """A BVH2 built in numpy for tr.register_accelerator: split at the median centroid along the
    longest axis of the centroids' box until a node holds at most params["leaf_size"]
    primitives. Unbounded primitives (inf/NaN bounds) sit at centroid 0 and add nothing to the
    boxes (the core tests them for every ray)."""
    import tracer as tr
    leaf = int(params.get("leaf_size", 4))
    n = len(bounds)
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.all(np.isfinite(bounds), axis=(1, 2)) & np.all(bounds[:, 0] <= bounds[:, 1], axis=1)
        c = np.where(ok[:, None], 0.5 * bounds[:, 0] + 0.5 * bounds[:, 1], 0.0)
    order = np.arange(n)
    ranges, parent = [(0, n)], [-1]
    lo, hi, first, count = [], [], [], []
    k = 0
    while k < len(ranges):
        s, e = ranges[k]
        idx = order[s:e]
        b = idx[ok[idx]]
        if len(b):
            lo.append(bounds[b, 0].min(axis=0)); hi.append(bounds[b, 1].max(axis=0))
        else:   # nothing bounded: a point inside the parent's box
            p = lo[parent[k]] if parent[k] >= 0 else np.zeros(3)
            lo.append(p.copy()); hi.append(p.copy())
        if e - s <= leaf:
            first.append(s); count.append(e - s)
        else:
            cc = c[idx]
            axis = int(np.argmax(cc.max(axis=0) - cc.min(axis=0)))
            order[s:e] = idx[np.argsort(cc[:, axis], kind="stable")]
            mid = (s + e) // 2
            first.append(len(ranges)); count.append(0)
            ranges += [(s, mid), (mid, e)]
            parent += [k, k]
        k += 1
    return tr.Tree(np.array(lo), np.array(hi), np.array(first), np.array(count), order)
