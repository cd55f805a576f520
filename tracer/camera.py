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


def _vec3(value, name):
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"Camera {name} must be 3 finite numbers, got {value!r}")
    return tuple(float(x) for x in a)


def spp_side(spp: int) -> int:
    """k for spp = k*k; ValueError otherwise."""
    k = math.isqrt(int(spp)) if int(spp) > 0 else 0
    if int(spp) != spp or k < 1 or k * k != spp:
        raise ValueError(f"spp must be a square k*k >= 1 (1, 4, 9, 16, ...), got {spp!r}")
    return k


@dataclass(frozen=True)
class Camera:
    origin: tuple = (0.0, 0.0, 5.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 40.0

    def __post_init__(self):
        for name in ("origin", "target", "up"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        fov = float(self.fov)
        if not (0.0 < fov < 180.0):
            raise ValueError(f"Camera fov must be in (0, 180) degrees, got {self.fov!r}")
        object.__setattr__(self, "fov", fov)
        f = np.subtract(self.target, self.origin)
        if np.linalg.norm(f) == 0:
            raise ValueError("Camera target must differ from origin")
        if np.linalg.norm(np.cross(f, self.up)) == 0:
            raise ValueError("Camera up must not be parallel to the viewing direction")

    def frame(self):
        """(forward, right, up) unit vectors, as Mitsuba's look_at builds them."""
        o = np.asarray(self.origin)
        f = np.asarray(self.target) - o
        f = f / np.linalg.norm(f)
        r = np.cross(f, self.up)
        r = r / np.linalg.norm(r)
        u = np.cross(r, f)
        return f, r, u

    def rays(self, width: int, height: int, spp: int = 1):
        """Primary rays: origins and unit directions, shape (height, width, spp, 3)."""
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
