"""Materials of the Whitted model (DESIGN.md section 4).

Each material maps to one Mitsuba BSDF (reference/mitsuba.py):
Diffuse -> twosided diffuse, Mirror -> conductor "none", Glass -> dielectric.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validate import real_array, real_number

# Codes shared with the C core (tracer/csrc/tr_core.h, TR_MAT_*).
DIFFUSE, MIRROR, GLASS = 0, 1, 2


def _rgb(value, name: str) -> tuple[float, float, float]:
    a = real_array(value, name)
    if a.ndim == 0:
        a = np.repeat(a, 3)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a scalar or 3 values (RGB), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be finite and non-negative, got {a.tolist()}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class Diffuse:
    """Lambertian reflector, shaded on both sides: f = albedo / pi."""
    albedo: tuple = (0.5, 0.5, 0.5)

    def __post_init__(self):
        object.__setattr__(self, "albedo", _rgb(self.albedo, "Diffuse albedo"))

    code = DIFFUSE


@dataclass(frozen=True)
class Mirror:
    """Perfect mirror with constant reflectance (no Fresnel)."""
    reflectance: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "reflectance", _rgb(self.reflectance, "Mirror reflectance"))

    code = MIRROR


@dataclass(frozen=True)
class Glass:
    """Smooth dielectric in air: exact unpolarised Fresnel, total internal reflection,
    transmitted radiance scaled by eta^2 (as Mitsuba's `dielectric`)."""
    ior: float = 1.5

    def __post_init__(self):
        ior = real_number("Glass ior", self.ior)
        if not np.isfinite(ior) or ior <= 0:
            raise ValueError(f"Glass ior must be a positive finite number, got {self.ior!r}")
        object.__setattr__(self, "ior", ior)

    code = GLASS


DEFAULT_MATERIAL = Diffuse((0.5, 0.5, 0.5))


def as_material(material, name: str = "material"):
    if material is None:
        return DEFAULT_MATERIAL
    if isinstance(material, (Diffuse, Mirror, Glass)):
        return material
    raise ValueError(f"{name} must be tr.Diffuse, tr.Mirror, tr.Glass or None, got {material!r}")


def pack(material) -> tuple[int, tuple[float, float, float], float]:
    """(code, rgb, ior) as the C core stores a material."""
    if isinstance(material, Diffuse):
        return DIFFUSE, material.albedo, 1.0
    if isinstance(material, Mirror):
        return MIRROR, material.reflectance, 1.0
    return GLASS, (1.0, 1.0, 1.0), material.ior
