"""Pinhole camera with Mitsuba's conventions (DESIGN.md section 4).

Pixel (column i, row j) is sampled at (i + a, j + b) with (a, b) on a regular k x k grid of
sub-pixel centres, k = sqrt(spp); row 0 is the top; screen right is cross(forward, up);
`fov` is the vertical field of view in degrees. This is exactly what Mitsuba's `perspective`
sensor with fov_axis "y", a `stratified` sampler without jitter and a `box` filter shoots.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .validate import int_in_range, real_array, real_number, unit

# Largest images and sample counts (README, "Limits"): checked before anything is allocated.
MAX_SPP = 1024 ** 2             # a 1024 x 1024 sub-pixel grid
MAX_PIXELS = 8192 ** 2          # width * height; the float32 image is then 768 MiB
MAX_SAMPLES = 2 ** 40           # spp * width * height, camera rays of one render


def _vec3(value, name):
    a = real_array(value, f"Camera {name}")
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"Camera {name} must be 3 finite numbers, got {value!r}")
    return tuple(float(x) for x in a)


def spp_side(spp: int) -> int:
    """k for spp = k*k <= MAX_SPP; ValueError otherwise."""
    n = int_in_range("spp", spp, 1, MAX_SPP)
    k = math.isqrt(n)
    if k * k != n:
        raise ValueError(f"spp must be a square k*k >= 1 (1, 4, 9, 16, ...), got {spp!r}")
    return k


def image_size(width, height, spp=1) -> tuple[int, int]:
    """(width, height) as ints, checked against MAX_PIXELS and, with spp, MAX_SAMPLES."""
    w = int_in_range("width", width, 1, MAX_PIXELS)
    h = int_in_range("height", height, 1, MAX_PIXELS)
    if w * h > MAX_PIXELS:
        raise ValueError(f"image size {w}x{h} has {w * h} pixels; at most {MAX_PIXELS} "
                         f"(8192x8192) are allowed")
    spp_side(spp)
    if int(spp) * w * h > MAX_SAMPLES:
        raise ValueError(f"spp * width * height = {int(spp) * w * h} camera samples; at most "
                         f"{MAX_SAMPLES} (2**40) are allowed")
    return w, h


@dataclass(frozen=True)
class Camera:
    origin: tuple = (0.0, 0.0, 5.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 40.0

    def __post_init__(self):
        for name in ("origin", "target", "up"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        fov = float(self.fov) if isinstance(self.fov, (int, float, np.number)) else math.nan
        if isinstance(self.fov, (bool, np.bool_)) or not (0.0 < fov < 180.0):
            raise ValueError(f"Camera fov must be in (0, 180) degrees, got {self.fov!r}")
        object.__setattr__(self, "fov", fov)
        with np.errstate(over="ignore"):
            f = np.subtract(self.target, self.origin)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"Camera target - origin overflows: {f.tolist()}")
        if not np.any(f):
            raise ValueError("Camera target must differ from origin")
        unit(self.up, "Camera up")
        self.frame()

    def __getstate__(self):
        """For pickle and copy: the fields only (an unpickled frame would be writeable)."""
        return {k: v for k, v in self.__dict__.items() if k != "_frame"}

    def frame(self):
        """(forward, right, up) unit vectors, as Mitsuba's look_at builds them. Every vector
        is scaled before it is normalised, so huge or tiny origins and up vectors work. The
        camera is frozen, so the frame is computed once (read-only arrays): every tr.render asks
        for it, and its checks took 0.15 ms."""
        kept = self.__dict__.get("_frame")
        if kept is not None:
            return kept
        f = unit(np.subtract(self.target, self.origin), "Camera target - origin")
        r = np.cross(f, unit(self.up, "Camera up"))
        if np.max(np.abs(r)) < 1e-12:
            raise ValueError("Camera up must not be parallel to the viewing direction")
        r = unit(r, "Camera right")
        u = np.cross(r, f)
        for v in (f, r, u):
            v.setflags(write=False)
        self.__dict__["_frame"] = (f, r, u)      # not a field: equality and repr ignore it
        return f, r, u

    @classmethod
    def framing(cls, scene, direction=(0.0, 0.0, -1.0), fov=40.0, up=(0.0, 1.0, 0.0),
                aspect=4 / 3, margin=1.0):
        """A camera looking along `direction` at the centre of the scene's bounds, from just
        far enough that the bounding sphere (`margin` times the box's half diagonal) fits both
        the vertical `fov` and the horizontal one of an image of `aspect` = width / height."""
        d = unit(direction, "direction")
        aspect = real_number("aspect", aspect)
        if not (math.isfinite(aspect) and aspect > 0):
            raise ValueError(f"aspect must be a positive number (width / height), got {aspect!r}")
        margin = real_number("margin", margin)
        if not (math.isfinite(margin) and margin > 0):
            raise ValueError(f"margin must be a positive number, got {margin!r}")
        cls(origin=(0.0, 0.0, 0.0), target=d, up=up, fov=fov)     # checks fov and up
        if not scene.geometries:
            raise ValueError("cannot frame an empty scene (it has no geometry)")
        center, radius = bounding_sphere(scene)
        if not radius > 0:
            raise ValueError(f"cannot frame the scene: its bounds have zero size at "
                             f"{center.tolist()}")
        half_v = math.radians(float(fov)) / 2.0
        half_h = math.atan(math.tan(half_v) * aspect)
        distance = margin * radius / math.sin(min(half_v, half_h))
        with np.errstate(over="ignore", invalid="ignore"):
            origin = center - distance * d
        if not np.all(np.isfinite(origin)) or np.array_equal(origin, center):
            raise ValueError(f"cannot frame the scene: a camera {distance:g} from its centre "
                             f"{center.tolist()} is not representable in float64")
        return cls(origin=origin, target=center, up=up, fov=fov)

    def rays(self, width: int, height: int, spp: int = 1):
        """Primary rays: origins and unit directions, shape (height, width, spp, 3)."""
        width, height = image_size(width, height, spp)
        k = spp_side(spp)
        f, r, u = self.frame()
        th = math.tan(math.radians(self.fov) / 2.0)
        aspect = width / height
        sub = (np.arange(k) + 0.5) / k
        px = (np.arange(width)[:, None] + sub[None, :]).ravel()      # (W*k,)
        py = (np.arange(height)[:, None] + sub[None, :]).ravel()     # (H*k,)
        x = (2.0 * px / width - 1.0) * th * aspect
        y = (1.0 - 2.0 * py / height) * th
        X = x.reshape(width, k)
        Y = y.reshape(height, k)
        # (H, W, ky, kx): sample (a, b) = (kx, ky), row-major over the sub-pixel grid
        d = (f[None, None, None, None, :]
             + X[None, :, None, :, None] * r
             + Y[:, None, :, None, None] * u)
        d = d.reshape(height, width, k * k, 3)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.origin), d.shape).copy()
        return o, d


def bounding_sphere(scene):
    """(centre, radius) of the sphere around the scene's bounding box (half its diagonal),
    computed without overflow for coordinates up to the float64 limit."""
    lo, hi = scene.bounds()
    center = lo / 2 + hi / 2
    half = hi / 2 - lo / 2
    m = float(np.max(np.abs(half)))
    radius = m * float(np.linalg.norm(half / m)) if m > 0 else 0.0
    return center, radius
