"""The paper's primitives: superellipsoids, conoids and cylindroids, analytic and tessellated.

    scene = tr.Scene()
    scene.add_superellipsoid(radii=(1, 1, 0.5), e1=0.3, e2=0.3)          # analytic (C core)
    scene.add_conoid(tessellate=400)                                       # ~400 triangles
    scene.add_sphere((3, 0, 0), 1.0, tessellate=400)                       # the paper's sphere
    scene, camera = paper_scene(tessellate=None)                           # the paper's kind of scene

This module holds the parametrisations (docs/shapes.md): the parameter vectors the C core's
analytic shapes read (tr_superellipsoid.c, tr_ruled.c), the shapes' own equations (for tests),
and their triangle tessellations (numpy). Scene.add_* are thin wrappers around it.

Object frames: every shape is built in its own frame with z up, then rotated by `rotation`
(object -> world) and moved to `center`: P = center + R p.
- Superellipsoid (Barr 1981): F(x, y, z) = ((|x|/a1)^(2/e2) + (|y|/a2)^(2/e2))^(e2/e1)
  + (|z|/a3)^(2/e1) = 1; e1 is the north-south (z) exponent, e2 the east-west one.
- Conoid and cylindroid: ruled patches whose rulings lie in planes x = const (the director
  plane is x = 0) and join a front directrix in the plane y = -depth/2 to a back directrix in
  y = +depth/2; both directrices span x in [-width/2, width/2] and stand on z = 0. A conoid's
  back directrix is a straight line (at z = line_height), a cylindroid's is a second curve.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .validate import real_array, real_number, unit, unit_rows

# Parameter-vector lengths of the C core's kinds (SE_NREALS, RULED_NREALS).
SUPERELLIPSOID_NREALS = 23
RULED_NREALS = 29
# Radii the analytic superellipsoid accepts (docs/shapes.md, "Radius range"): the float32
# kernels store 1/a and a, and the double root finder resolves a crossing of the thinnest axis
# only to ~1e-16 of the ray's distance (thinner shapes got no hit at all, issue 11.8).
SE_RADIUS_RANGE = (1e-30, 1e30)
SE_MIN_RADIUS_RATIO = 1e-12
# Exponents the analytic superellipsoid accepts (docs/shapes.md, "Exponent range").
EXPONENT_RANGE = (0.01, 5.0)
CURVES = ("ellipse", "parabola", "serpentine")
MIN_TRIANGLES = {"closed": 6, "patch": 2}
MAX_TRIANGLES = 10 ** 7     # largest tessellate= (docs/shapes.md)


# ---- validation -----------------------------------------------------------------------------
def _vec3(value, name, positive=False):
    a = real_array(value, name)
    if a.ndim == 0 and positive:
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if positive and np.any(a <= 0):
        raise ValueError(f"{name} must be positive, got {a.tolist()}")
    return a


def _positive(value, name):
    try:
        x = real_number(name, value)
    except ValueError:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return x


def _finite(value, name):
    try:
        x = real_number(name, value)
    except ValueError:
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _exponent(value, name):
    x = _positive(value, name)
    lo, hi = EXPONENT_RANGE
    if not (lo <= x <= hi):
        raise ValueError(f"{name} must be in [{lo}, {hi}] (docs/shapes.md, exponent range), got {x}")
    return x


def tessellation_count(tessellate, kind="closed"):
    """None, or the triangle count to build: a positive integer, raised to the smallest mesh of
    the shape's family (6 triangles closed: a triangular bipyramid; 2 for a patch)."""
    if tessellate is None:
        return None
    if isinstance(tessellate, bool) or not isinstance(tessellate, (int, np.integer)):
        if not (isinstance(tessellate, float) and tessellate.is_integer()):
            raise ValueError(f"tessellate must be None or a positive integer triangle count, "
                             f"got {tessellate!r}")
    n = int(tessellate)
    if not 1 <= n <= MAX_TRIANGLES:
        raise ValueError(f"tessellate must be a triangle count in [1, {MAX_TRIANGLES}], got {n}")
    return max(n, MIN_TRIANGLES[kind])


def axis_angle_matrix(axis, degrees, name="rotation axis") -> np.ndarray:
    """Rotation by `degrees` about `axis` (right-handed; Rodrigues' formula). The axis may have
    any finite non-zero length (it is scaled before it is normalised)."""
    k = unit(axis, name)
    a = math.radians(degrees)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def rotation_matrix(rotation) -> np.ndarray:
    """Object-to-world rotation from None (identity), a 3x3 rotation matrix (orthonormal to
    within 1e-4, determinant +1; re-orthonormalised), or an axis-angle pair (axis, degrees)."""
    if rotation is None:
        return np.eye(3)
    if (isinstance(rotation, (tuple, list)) and len(rotation) == 2
            and np.ndim(rotation[1]) == 0 and np.shape(rotation[0]) == (3,)):
        return axis_angle_matrix(rotation[0], _finite(rotation[1], "rotation angle (degrees)"))
    try:
        m = real_array(rotation, "rotation")
    except ValueError:
        m = None
    if m is None or m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError("rotation must be None, a 3x3 rotation matrix or (axis, degrees), "
                         f"got {rotation!r}")
    if np.abs(m @ m.T - np.eye(3)).max() > 1e-4 or np.linalg.det(m) < 0:
        raise ValueError(f"rotation must be a rotation matrix (orthonormal to within 1e-4, "
                         f"determinant +1), got {m.tolist()}")
    u, _, vt = np.linalg.svd(m)
    return u @ vt


# ---- closed UV meshes -------------------------------------------------------------------------
def uv_counts(n: int) -> tuple[int, int]:
    """(segments around, bands pole to pole) of a closed UV mesh with 2 nu (nb - 1) triangles
    close to n: the count first, then quads about as tall as wide (nu close to 2 nb)."""
    best = None
    for nb in range(2, max(3, int(math.sqrt(n)) + 3)):
        nu = max(3, round(n / (2 * (nb - 1))))
        count = 2 * nu * (nb - 1)
        cost = abs(count - n) / n + 0.02 * abs(math.log(nu / (2.0 * nb)))
        if best is None or cost < best[0]:
            best = (cost, nu, nb)
    return best[1], best[2]


def uv_mesh(nu: int, nb: int, point, normal=None):
    """Closed mesh over latitude eta in [-pi/2, pi/2] (nb bands) and longitude omega in
    [-pi, pi) (nu segments): one vertex per pole, the seam shared, outward winding when
    point(eta, omega) is outward-oriented (omega counter-clockwise about +z).
    Returns vertices (V, 3), faces (F, 3) int32, normals (V, 3) or None."""
    eta = np.pi / 2 - np.pi * np.arange(1, nb) / nb                    # rings, north to south
    omega = -np.pi + 2 * np.pi * np.arange(nu) / nu
    E, O = np.meshgrid(eta, omega, indexing="ij")
    E = np.concatenate([[np.pi / 2], E.ravel(), [-np.pi / 2]])
    O = np.concatenate([[0.0], O.ravel(), [0.0]])
    V = point(E, O)
    last = len(V) - 1
    ring = lambda j, i: 1 + j * nu + (i % nu)                          # noqa: E731
    i = np.arange(nu)
    faces = [np.stack([np.zeros(nu, int), ring(0, i), ring(0, i + 1)], 1)]
    for j in range(nb - 2):
        a, b, c, d = ring(j, i), ring(j + 1, i), ring(j + 1, i + 1), ring(j, i + 1)
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    faces.append(np.stack([ring(nb - 2, i), np.full(nu, last), ring(nb - 2, i + 1)], 1))
    F = np.concatenate(faces).astype(np.int32)
    N = None if normal is None else normal(E, O)
    return V, F, N


def _fill_normals(V, F, N):
    """Vertex normals: the analytic ones where finite, area-weighted ones elsewhere (poles of
    pinched shapes, cusps)."""
    from .scene import vertex_normals
    if N is None:
        return vertex_normals(V, F)
    out = unit_rows(N)                  # scaled first: huge analytic normals stay finite
    good = np.any(out != 0, axis=1)
    if not np.all(good):
        out[~good] = vertex_normals(V, F)[~good]
    return out


# ---- sphere -------------------------------------------------------------------------------------
def tessellate_sphere(center=(0.0, 0.0, 0.0), radius=1.0, n=400):
    """UV sphere of about n triangles: (vertices, faces, unit normals)."""
    c = _vec3(center, "center")
    r = _positive(radius, "radius")
    nu, nb = uv_counts(n)

    def point(E, O):
        return np.stack([np.cos(E) * np.cos(O), np.cos(E) * np.sin(O), np.sin(E)], 1)
    V, F, N = uv_mesh(nu, nb, point, point)
    return c + r * V, F, N


# ---- superellipsoid -------------------------------------------------------------------------
def icosphere(level=1, radius=1.0, center=(0.0, 0.0, 0.0)):
    """Icosahedron subdivided `level` times, projected on the sphere: a closed mesh with outward
    winding and shared vertices (watertight), 20 * 4**level triangles."""
    t = (1 + 5 ** 0.5) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
         (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    V = [np.array(v, float) / np.linalg.norm(v) for v in V]
    for _ in range(level):
        cache, F2 = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = V[a] + V[b]
                V.append(m / np.linalg.norm(m))
                cache[key] = len(V) - 1
            return cache[key]
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            F2 += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = F2
    return np.array(V) * radius + np.asarray(center, float), np.array(F, np.int32)


def _spow(x, e):
    """Barr's signed power sgn(x) |x|^e."""
    return np.sign(x) * np.abs(x) ** e


@dataclass(frozen=True)
class Superellipsoid:
    """Barr's superellipsoid: radii (a1, a2, a3), exponents e1 (north-south), e2 (east-west),
    rotation R (object -> world), center."""
    center: np.ndarray
    radii: np.ndarray
    e1: float
    e2: float
    R: np.ndarray

    @classmethod
    def make(cls, center=(0.0, 0.0, 0.0), radii=(1.0, 1.0, 1.0), e1=1.0, e2=1.0, rotation=None):
        return cls(_vec3(center, "center"), _vec3(radii, "radii", positive=True),
                   _exponent(e1, "e1"), _exponent(e2, "e2"), rotation_matrix(rotation))

    def params(self) -> np.ndarray:
        """The C core's data: c, M = diag(1/a) R^T (object from world), W = R diag(a), 2/e1, 2/e2.
        Only radii the analytic solver resolves are accepted (docs/shapes.md, "Radius range")."""
        lo, hi = float(self.radii.min()), float(self.radii.max())
        if not (SE_RADIUS_RANGE[0] <= lo and hi <= SE_RADIUS_RANGE[1]):
            raise ValueError(f"radii of an analytic superellipsoid must lie in [{SE_RADIUS_RANGE[0]:g}, "
                             f"{SE_RADIUS_RANGE[1]:g}], got {self.radii.tolist()} (use tessellate=N)")
        if lo < SE_MIN_RADIUS_RATIO * hi:
            raise ValueError(f"radii of an analytic superellipsoid must be within a factor "
                             f"{1 / SE_MIN_RADIUS_RATIO:g} of each other, got {self.radii.tolist()} "
                             "(use tessellate=N)")
        M = (self.R / self.radii).T
        W = self.R * self.radii
        p = np.concatenate([self.center, M.ravel(), W.ravel(), [2.0 / self.e1, 2.0 / self.e2]])
        assert p.shape == (SUPERELLIPSOID_NREALS,)
        return p

    def to_object(self, P):
        """Unit object coordinates q = diag(1/a) R^T (P - c) of world points (N, 3)."""
        return (np.asarray(P, np.float64) - self.center) @ self.R / self.radii

    def inside_outside(self, P):
        """Barr's F at world points: 1 on the surface, < 1 inside."""
        q = np.abs(self.to_object(P))
        inner = q[:, 0] ** (2 / self.e2) + q[:, 1] ** (2 / self.e2)
        return inner ** (self.e2 / self.e1) + q[:, 2] ** (2 / self.e1)

    def point(self, eta, omega):
        """Barr's parametric form, world coordinates: eta latitude, omega longitude."""
        ce, se = _spow(np.cos(eta), self.e1), _spow(np.sin(eta), self.e1)
        co, so = _spow(np.cos(omega), self.e2), _spow(np.sin(omega), self.e2)
        q = np.stack([ce * co, ce * so, se], 1) * self.radii
        return self.center + q @ self.R.T

    def normal(self, eta, omega):
        """Outward normals (not unit) at point(eta, omega): Barr's dual form; inf or NaN at
        cusps and poles of exponents above 2."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ce, se = _spow(np.cos(eta), 2 - self.e1), _spow(np.sin(eta), 2 - self.e1)
            co, so = _spow(np.cos(omega), 2 - self.e2), _spow(np.sin(omega), 2 - self.e2)
            n = np.stack([ce * co, ce * so, se], 1) / self.radii
        return n @ self.R.T

    def tessellate(self, n=400):
        """Closed UV mesh of about n triangles over Barr's (eta, omega): (V, F, unit normals)."""
        nu, nb = uv_counts(n)
        V, F, N = uv_mesh(nu, nb, self.point, self.normal)
        # Poles: one vertex each, exactly on the axis.
        V[0] = self.center + self.R[:, 2] * self.radii[2]
        V[-1] = self.center - self.R[:, 2] * self.radii[2]
        N[0], N[-1] = self.R[:, 2], -self.R[:, 2]
        return V, F, _fill_normals(V, F, N)


# ---- conoids and cylindroids ------------------------------------------------------------------
def _profile(curve, base, height, alpha, name):
    """Directrix z(s) = base + height Z(s) as (numerator coefficients of s^0..s^4, k): over
    (1 + s^2)^k, s = tan(psi / 2), psi in [-alpha, alpha], x = (width/2) sin(psi) / sin(alpha).
    ellipse: Z = (cos psi - cos alpha) / (1 - cos alpha): an elliptic arc (circular when
      width/2 = height sin(alpha) / (1 - cos(alpha)), e.g. alpha = 90 deg and width = 2 height);
    parabola: Z = 1 - (2x / width)^2;
    serpentine: Z = (s / tan(alpha / 2) + 1) / 2, Newton's serpentine (Pluecker's conoid);
    line: Z = 0, z = base (a conoid's straight directrix)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    if curve == "line":
        return [base, 0, 0, 0, 0], 0
    if curve == "ellipse":
        return [base + height, 0, base - height * (1 + ca) / (1 - ca), 0, 0], 1
    if curve == "parabola":
        return [base + height, 0, 2 * (base + height) - 4 * height / sa ** 2, 0, base + height], 2
    if curve == "serpentine":
        return [base + height / 2, height / (2 * math.tan(alpha / 2)), 0, 0, 0], 0
    raise ValueError(f"{name} must be one of {', '.join(CURVES)}, got {curve!r}")


@dataclass(frozen=True)
class RuledPatch:
    """S(s, v) = A(s) + v (B(s) - A(s)) in object coordinates, s in [-s1, s1], v in [0, 1]:
    A(s) = (x(s), -depth/2, zA(s)) on the front directrix, B(s) = (x(s), depth/2, zB(s)) on the
    back one, x(s) = xs 2s / (1 + s^2); every ruling lies in a plane x = const."""
    kind: str                 # "conoid" | "cylindroid"
    center: np.ndarray
    R: np.ndarray
    width: float
    depth: float
    arc_angle: float          # degrees: the half angle alpha of the arcs' parameter range
    front: tuple              # (curve, base, height)
    back: tuple

    @property
    def s1(self):
        return math.tan(math.radians(self.arc_angle) / 2)

    @property
    def xs(self):
        return 0.5 * self.width / math.sin(math.radians(self.arc_angle))

    def _num(self, side):
        curve, base, height = side
        return _profile(curve, base, height, math.radians(self.arc_angle), "curve")

    def z_range(self):
        zs = []
        for curve, base, height in (self.front, self.back):
            zs += [base] if curve == "line" else [base, base + height]
        return min(zs), max(zs)

    def params(self) -> np.ndarray:
        (na, ka), (nb, kb) = self._num(self.front), self._num(self.back)
        zlo, zhi = self.z_range()
        p = np.concatenate([self.center, self.R.ravel(), [0.5 * self.width, self.depth, self.s1],
                            [zlo, zhi], na, nb, [ka, kb]])
        assert p.shape == (RULED_NREALS,)
        return p

    def curves(self, s):
        """x(s), zA(s), zB(s) and their derivatives, object coordinates."""
        s = np.asarray(s, np.float64)
        q = 1 + s * s
        x, dx = self.xs * 2 * s / q, self.xs * 2 * (1 - s * s) / q ** 2
        out = [x, dx]
        for side in (self.front, self.back):
            num, k = self._num(side)
            n = np.polynomial.polynomial.polyval(s, num)
            dn = np.polynomial.polynomial.polyval(s, np.polynomial.polynomial.polyder(num))
            out += [n / q ** k, (dn * q - n * k * 2 * s) / q ** (k + 1)]
        return out

    def object_point(self, s, v):
        x, _, zA, _, zB, _ = self.curves(s)
        v = np.asarray(v, np.float64)
        return np.stack(np.broadcast_arrays(x, (v - 0.5) * self.depth, (1 - v) * zA + v * zB), -1)

    def point(self, s, v):
        return self.center + self.object_point(s, v) @ self.R.T

    def normal(self, s, v):
        """S_s x S_v (not unit), world: +z in object space (the outside of a vault)."""
        x, dx, zA, dzA, zB, dzB = self.curves(s)
        v = np.asarray(v, np.float64)
        sz, delta = (1 - v) * dzA + v * dzB, zB - zA
        n = np.stack(np.broadcast_arrays(-sz * self.depth, -dx * delta, dx * self.depth), -1)
        return n @ self.R.T

    def residual(self, P):
        """The patch's own equation at world points: z - ((1 - v) zA(s) + v zB(s)), with s from
        x and v from y (0 on the surface), and whether (s, v) lies inside the patch."""
        p = (np.asarray(P, np.float64) - self.center) @ self.R
        X = np.clip(p[:, 0] / self.xs, -1.0, 1.0)
        s = X / (1 + np.sqrt(1 - X * X))
        v = p[:, 1] / self.depth + 0.5
        _, _, zA, _, zB, _ = self.curves(s)
        inside = ((np.abs(p[:, 0]) <= 0.5 * self.width * (1 + 1e-12)) & (v >= -1e-12)
                  & (v <= 1 + 1e-12))
        return p[:, 2] - ((1 - v) * zA + v * zB), inside

    def tessellate(self, n=400):
        """Grid of about n triangles over (s, v), about twice as many columns (along the
        directrices) as rows (along the rulings): (V, F, unit normals)."""
        best = None
        for nv in range(1, int(math.sqrt(n)) + 2):
            nu = max(1, round(n / (2 * nv)))
            cost = abs(2 * nu * nv - n) / n + 0.02 * abs(math.log(nu / (2.0 * nv)))
            if best is None or cost < best[0]:
                best = (cost, nu, nv)
        _, nu, nv = best
        s = np.linspace(-self.s1, self.s1, nu + 1)
        v = np.linspace(0.0, 1.0, nv + 1)
        S, Vv = np.meshgrid(s, v, indexing="ij")
        V = self.point(S.ravel(), Vv.ravel())
        N = self.normal(S.ravel(), Vv.ravel())
        idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()          # (s, v), (s + ds, v)
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()            # (s + ds, v + dv), (s, v + dv)
        F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
        return V, F, _fill_normals(V, F, N)


def _ruled(kind, center, width, depth, arc_angle, front, back, rotation):
    width = _positive(width, "width")
    depth = _positive(depth, "depth")
    angle = _finite(arc_angle, "arc_angle")
    if not (0 < angle <= 90):
        raise ValueError(f"arc_angle must be in (0, 90] degrees, got {arc_angle!r}")
    for name, (curve, base, height) in (("curve", front), ("curve2", back)):
        # "line" is the conoid's own back directrix, not a curve a user picks
        if curve not in CURVES and not (kind == "conoid" and name == "curve2" and curve == "line"):
            raise ValueError(f"{name} must be one of {', '.join(CURVES)}, got {curve!r}")
        _finite(height, "height" if name == "curve" else "height2")
    return RuledPatch(kind, _vec3(center, "center"), rotation_matrix(rotation), width, depth,
                      angle, front, back)


def conoid(center=(0.0, 0.0, 0.0), width=2.0, depth=2.0, height=1.0, curve="ellipse",
           line_height=None, arc_angle=90.0, rotation=None) -> RuledPatch:
    """A conoid: rulings parallel to the plane x = 0 join the front curve (y = -depth/2,
    z = height Z over x in [-width/2, width/2]) to a straight line (y = +depth/2,
    z = line_height, default: height, the crown)."""
    h = _finite(height, "height")
    line = h if line_height is None else _finite(line_height, "line_height")
    return _ruled("conoid", center, width, depth, arc_angle, (curve, 0.0, h), ("line", line, 0.0),
                  rotation)


def cylindroid(center=(0.0, 0.0, 0.0), width=2.0, depth=2.0, height=1.0, curve="ellipse",
               height2=0.5, curve2="parabola", arc_angle=90.0, rotation=None) -> RuledPatch:
    """A cylindroid: rulings parallel to the plane x = 0 join two curves, the front one
    (y = -depth/2, `curve` of `height`) and the back one (y = +depth/2, `curve2` of `height2`)."""
    return _ruled("cylindroid", center, width, depth, arc_angle,
                  (curve, 0.0, _finite(height, "height")), (curve2, 0.0, _finite(height2, "height2")),
                  rotation)


def pluecker_conoid(center=(0.0, 0.0, 0.0), h=1.0, depth=1.0, rotation=None) -> RuledPatch:
    """A patch of Pluecker's conoid x (y'^2 + z'^2) = 2 h y' z', y' = depth/2 - y, z' = z - depth
    (object coordinates; the straight directrix is the line y' = z' = 0): |x| <= h, between the
    line and the plane y' = depth. It is the conoid of a serpentine curve, with rulings at
    -45..45 degrees; the "cylindroid" of screw theory."""
    depth = _positive(depth, "depth")
    return _ruled("conoid", center, 2 * _positive(h, "h"), depth, 90.0,
                  ("serpentine", 0.0, 2 * depth), ("line", depth, 0.0), rotation)


# ---- the paper's kind of scene -----------------------------------------------------------------
def paper_scene(tessellate=None, smooth=False):
    """Several superellipsoids of varied exponents, a conoid and a cylindroid on a floor, lit by
    two point lights; z is up. tessellate=None: analytic shapes; an integer N: each shape a
    mesh of about N triangles. Returns (scene, camera)."""
    from .camera import Camera
    from .materials import Diffuse, Mirror
    from .scene import Scene
    s = Scene()
    s.add_mesh([[-7, -5, 0], [7, -5, 0], [7, 7, 0], [-7, 7, 0]], [[0, 1, 2], [0, 2, 3]],
               material=Diffuse((0.7, 0.7, 0.7)))
    kw = {"tessellate": tessellate, "smooth": smooth}
    # A row of superellipsoids from box-like to pinched (Barr's figure in miniature).
    # The middle one, the sphere (e1 = e2 = 1), is a mirror.
    exps = [(0.1, 0.1), (0.5, 0.5), (1.0, 1.0), (2.0, 2.0), (2.5, 0.5)]
    materials = [Diffuse((0.8, 0.3, 0.2)), Diffuse((0.9, 0.6, 0.2)), Mirror((0.85, 0.85, 0.85)),
                 Diffuse((0.2, 0.4, 0.8)), Diffuse((0.6, 0.3, 0.7))]
    for k, ((e1, e2), material) in enumerate(zip(exps, materials)):
        s.add_superellipsoid(center=(-4.4 + 2.2 * k, 1.5, 0.8), radii=(0.8, 0.8, 0.8), e1=e1, e2=e2,
                             rotation=((0, 0, 1), 30.0 * (k % 2)), material=material, **kw)
    s.add_superellipsoid(center=(0.0, 4.5, 1.0), radii=(1.6, 0.7, 1.0), e1=0.3, e2=1.5,
                         rotation=((1, 1, 0), 20.0), material=Diffuse((0.3, 0.6, 0.3)), **kw)
    s.add_conoid(center=(-2.6, -1.6, 0.0), width=2.4, depth=2.0, height=1.2,
                 material=Diffuse((0.85, 0.8, 0.6)), rotation=((0, 0, 1), 25.0), **kw)
    s.add_cylindroid(center=(2.6, -1.6, 0.0), width=2.4, depth=2.0, height=1.2, height2=0.7,
                     curve2="parabola", material=Diffuse((0.6, 0.8, 0.85)),
                     rotation=((0, 0, 1), -25.0), **kw)
    s.add_point_light((-3.0, -6.0, 8.0), (160.0, 160.0, 160.0))
    s.add_point_light((6.0, -2.0, 5.0), (40.0, 40.0, 50.0))
    camera = Camera(origin=(0.0, -10.5, 5.5), target=(0.0, 1.0, 0.7), up=(0, 0, 1), fov=40)
    return s, camera


def paper_scene_toml(tessellate=None) -> str:
    """The paper scene in the scene-file format (docs/scene-format.md, with the shape sections
    of docs/shapes.md)."""
    t = "" if tessellate is None else f"\ntessellate = {int(tessellate)}"
    return _PAPER_TOML.format(t=t)


_PAPER_TOML = """\
# The paper's kind of scene: superellipsoids of varied exponents, a conoid and a cylindroid
# on a floor (tracer.shapes.paper_scene). z is up.
[render]
width = 320
height = 240

[camera]
origin = [0, -10.5, 5.5]
target = [0, 1, 0.7]
up = [0, 0, 1]
fov = 40

[materials.floor]
albedo = [0.7, 0.7, 0.7]
[materials.red]
albedo = [0.8, 0.3, 0.2]
[materials.orange]
albedo = [0.9, 0.6, 0.2]
[materials.green]
albedo = [0.3, 0.6, 0.3]
[materials.blue]
albedo = [0.2, 0.4, 0.8]
[materials.violet]
albedo = [0.6, 0.3, 0.7]
[materials.mirror]
type = "mirror"
reflectance = [0.85, 0.85, 0.85]
[materials.sand]
albedo = [0.85, 0.8, 0.6]
[materials.sky]
albedo = [0.6, 0.8, 0.85]

[[lights]]
position = [-3, -6, 8]
intensity = 160
[[lights]]
position = [6, -2, 5]
intensity = [40, 40, 50]

[[meshes]]
vertices = [[-7, -5, 0], [7, -5, 0], [7, 7, 0], [-7, 7, 0]]
faces = [[0, 1, 2], [0, 2, 3]]
material = "floor"

[[superellipsoids]]
center = [-4.4, 1.5, 0.8]
radii = 0.8
e1 = 0.1
e2 = 0.1
material = "red"{t}
[[superellipsoids]]
center = [-2.2, 1.5, 0.8]
radii = 0.8
e1 = 0.5
e2 = 0.5
rotate = {{ axis = [0, 0, 1], degrees = 30 }}
material = "orange"{t}
[[superellipsoids]]
center = [0, 1.5, 0.8]
radii = 0.8
material = "mirror"{t}
[[superellipsoids]]
center = [2.2, 1.5, 0.8]
radii = 0.8
e1 = 2.0
e2 = 2.0
rotate = {{ axis = [0, 0, 1], degrees = 30 }}
material = "blue"{t}
[[superellipsoids]]
center = [4.4, 1.5, 0.8]
radii = 0.8
e1 = 2.5
e2 = 0.5
material = "violet"{t}
[[superellipsoids]]
center = [0, 4.5, 1.0]
radii = [1.6, 0.7, 1.0]
e1 = 0.3
e2 = 1.5
rotate = {{ axis = [1, 1, 0], degrees = 20 }}
material = "green"{t}

[[conoids]]
center = [-2.6, -1.6, 0]
width = 2.4
depth = 2.0
height = 1.2
rotate = {{ axis = [0, 0, 1], degrees = 25 }}
material = "sand"{t}

[[cylindroids]]
center = [2.6, -1.6, 0]
width = 2.4
depth = 2.0
height = 1.2
height2 = 0.7
curve2 = "parabola"
rotate = {{ axis = [0, 0, 1], degrees = -25 }}
material = "sky"{t}
"""
