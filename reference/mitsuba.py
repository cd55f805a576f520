"""Mitsuba 3 as the image reference: a tr.Scene + tr.Camera rendered by a deterministic
Whitted integrator (DESIGN.md sections 4 and 5; ../shared/notes/mitsuba.md has the facts).

    from reference import mitsuba as ref
    img = ref.render(scene, camera, 64, 48, spp=4, max_depth=5)   # (H, W, 3) float32 linear RGB
    ref.variant()                                                 # "llvm_ad_rgb" or "scalar_rgb"

Variant choice. `llvm_ad_rgb` (JIT, about 10x faster; wavefront integrator `whitted_wf`) when a
compatible libLLVM is found, else `scalar_rgb` (recursive integrator `whitted`, one Python call
per ray). An incompatible libLLVM can abort the interpreter (no exception to catch), so every
candidate is first tried in a child process; the first that renders a small scene is passed to
drjit through DRJIT_LIBLLVM_PATH before drjit is imported here. Candidates, in order: the
caller's DRJIT_LIBLLVM_PATH, then libLLVM shared libraries in the usual system folders, newest
version first (Debian's libllvm19 works), then drjit's own default search.

Environment:
    REFERENCE_MITSUBA_VARIANT=scalar_rgb|llvm_ad_rgb   use this variant, no probe
    REFERENCE_LLVM_PROBE=fail                           make the probe fail (tests the fallback:
                                                        the child gets a libLLVM path that does
                                                        not exist, the real failure path)

Mapping (tracer -> Mitsuba): Diffuse -> twosided(diffuse); Mirror -> twosided(conductor
"none", specular_reflectance), F = 1 exactly; Glass -> dielectric(int_ior=ior, ext_ior=1);
sphere -> analytic `sphere`; mesh -> mi.Mesh from numpy (face_normals for flat meshes, the
vertex-normal buffer for smooth ones); point light -> `point` with RGB intensity (W/sr).
Sensor: perspective, fov_axis "y", look_at, near_clip 1e-4; stratified sampler without jitter
(a regular k x k grid of sub-pixel centres); box filter; hdrfilm rgb. Mitsuba computes in
float32 (JIT variants also intersect spheres in float32), so silhouettes and shadow edges are
where the two images may differ.
"""
from __future__ import annotations

import glob
import os
import re
import subprocess
import sys
import time

import numpy as np

from . import MissingReference

ENV_VARIANT = "REFERENCE_MITSUBA_VARIANT"
ENV_PROBE = "REFERENCE_LLVM_PROBE"
JIT_VARIANT, SCALAR_VARIANT = "llvm_ad_rgb", "scalar_rgb"
NEAR_CLIP = 1e-4
PROBE_TIMEOUT = 180.0          # seconds; a first LLVM compile on a busy 2-core box takes ~10 s

_LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
              "/usr/local/lib", "/usr/lib/llvm-*/lib", "/opt/homebrew/opt/llvm/lib",
              "/usr/local/opt/llvm/lib")

# The probe: load a scene with a mesh, a sphere and a point light, render it with the JIT
# variant, and compile one kernel that is new every time (a random constant defeats drjit's
# kernel cache, which would otherwise hide an LLVM that cannot compile).
_PROBE_CODE = r"""
import random, sys
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import numpy as np
props = mi.Properties(); props["face_normals"] = True
m = mi.Mesh("m", vertex_count=3, face_count=1, props=props,
            has_vertex_normals=False, has_vertex_texcoords=False)
p = mi.traverse(m)
p["vertex_positions"] = mi.Float(np.array([-2, -1, -1, 2, -1, -1, 0, -1, 2], np.float32))
p["faces"] = mi.UInt(np.array([0, 1, 2], np.uint32)); p.update()
s = mi.load_dict({"type": "scene", "integrator": {"type": "direct"},
    "sensor": {"type": "perspective", "fov": 40, "to_world": mi.ScalarTransform4f().look_at(
        origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 8, "height": 6, "rfilter": {"type": "box"}},
        "sampler": {"type": "stratified", "sample_count": 1, "jitter": False}},
    "s": {"type": "sphere"}, "m": m,
    "l": {"type": "point", "position": [0, 2, 5],
          "intensity": {"type": "rgb", "value": [9, 9, 9]}}})
img = np.array(mi.render(s))
c = random.random()
x = float(dr.sum(dr.arange(mi.Float, 16) * c)[0])
assert img.shape == (6, 8, 3) and np.isfinite(img).all() and img.max() > 0, img
assert abs(x - 120 * c) < 1e-3 * (1 + 120 * c), (x, c)
print("PROBE-OK", flush=True)
"""

_state: dict = {}             # variant, llvm_path, reason, probes (filled by choose_variant)
_registered: set = set()      # variants whose integrators are registered


def _require():
    try:
        import drjit as dr  # noqa: F401
        import mitsuba as mi  # noqa: F401
    except ImportError as exc:
        name = "drjit" if "drjit" in str(exc) else "mitsuba"
        raise MissingReference(name, "reference.mitsuba") from None
    return mi, dr


# ---- variant choice --------------------------------------------------------------------------
def llvm_candidates() -> list:
    """libLLVM paths to try, in order; None stands for drjit's own default search."""
    out = []
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        out.append(user)
    found = []
    for d in _LLVM_DIRS:
        for folder in glob.glob(d):
            for path in glob.glob(os.path.join(folder, "libLLVM*.so*")) + \
                    glob.glob(os.path.join(folder, "libLLVM*.dylib")):
                m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
                if m and os.path.isfile(path):
                    found.append((int(m.group(1)), os.path.realpath(path)))
    for _, path in sorted(set(found), key=lambda x: (-x[0], x[1])):
        if path not in out:
            out.append(path)
    out.append(None)
    return out


def probe_llvm(path, timeout: float = PROBE_TIMEOUT, force_fail: bool = False) -> tuple[bool, str]:
    """Render a tiny scene with llvm_ad_rgb in a child process using libLLVM at `path`
    (None: drjit's default). Returns (ok, message). force_fail hands the child a libLLVM
    path that does not exist, so the real failure path runs."""
    env = dict(os.environ)
    env.pop(ENV_VARIANT, None)
    if force_fail:
        env["DRJIT_LIBLLVM_PATH"] = "/nonexistent/libLLVM-forced-failure.so"
    elif path is None:
        env.pop("DRJIT_LIBLLVM_PATH", None)
    else:
        env["DRJIT_LIBLLVM_PATH"] = str(path)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE_CODE], env=env, capture_output=True,
                              text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout:.0f} s"
    if proc.returncode == 0 and "PROBE-OK" in proc.stdout:
        return True, "ok"
    tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1][:300]
    how = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit {proc.returncode}"
    return False, f"{how}: {tail}"


def choose_variant(force_probe_fail: bool | None = None) -> dict:
    """Pick the Mitsuba variant (once per process) and return
    {variant, llvm_path, reason, probes: [(path, ok, message), ...]}."""
    if _state:
        return dict(_state)
    if force_probe_fail is None:
        force_probe_fail = os.environ.get(ENV_PROBE, "").lower() == "fail"
    forced = os.environ.get(ENV_VARIANT)
    probes = []
    if forced:
        if forced not in (JIT_VARIANT, SCALAR_VARIANT):
            raise ValueError(f"{ENV_VARIANT} must be {JIT_VARIANT!r} or {SCALAR_VARIANT!r}, "
                             f"got {forced!r}")
        choice = dict(variant=forced, llvm_path=os.environ.get("DRJIT_LIBLLVM_PATH"),
                      reason=f"forced by {ENV_VARIANT}")
    else:
        choice = None
        for path in llvm_candidates():
            ok, msg = probe_llvm(path, force_fail=force_probe_fail)
            probes.append((path, ok, msg))
            if ok:
                choice = dict(variant=JIT_VARIANT, llvm_path=path,
                              reason=f"libLLVM {path or '(drjit default search)'} passed the probe")
                break
            if force_probe_fail:
                break
        if choice is None:
            why = "forced to fail by REFERENCE_LLVM_PROBE=fail" if force_probe_fail else \
                "no libLLVM passed the probe"
            choice = dict(variant=SCALAR_VARIANT, llvm_path=None,
                          reason=f"{why}; falling back to {SCALAR_VARIANT}")
    if choice["variant"] == JIT_VARIANT and choice["llvm_path"]:
        if "drjit" in sys.modules and os.environ.get("DRJIT_LIBLLVM_PATH") != choice["llvm_path"]:
            choice["reason"] += " (warning: drjit was imported before the probe)"
        os.environ["DRJIT_LIBLLVM_PATH"] = choice["llvm_path"]
    choice["probes"] = probes
    _state.update(choice)
    return dict(_state)


def variant() -> str:
    """The Mitsuba variant used by render(): probes once, then sets it in this process."""
    name = choose_variant()["variant"]
    mi, _ = _require()
    if mi.variant() != name:
        mi.set_variant(name)
    _register(name)
    return name


def info() -> dict:
    """Variant, libLLVM path, the reason for the choice and the versions, for reports."""
    choice = choose_variant()
    mi, dr = _require()
    return dict(variant=choice["variant"], llvm_path=choice["llvm_path"],
                reason=choice["reason"], mitsuba=mi.__version__, drjit=dr.__version__,
                integrator=_integrator_name(choice["variant"]))


def _integrator_name(name: str) -> str:
    return "whitted_wf" if name.startswith(("llvm", "cuda")) else "whitted"


# ---- the integrators -------------------------------------------------------------------------
def _register(name: str):
    """Define and register `whitted` and `whitted_wf` for the current variant (each variant has
    its own class hierarchy, so this runs once per variant)."""
    if name in _registered:
        return
    mi, dr = _require()

    def _not(mask):
        """Logical not for Python bools (scalar variants; ~True == -2) and JIT masks."""
        return (not mask) if isinstance(mask, bool) else ~mask

    class WhittedIntegrator(mi.SamplingIntegrator):
        """Whitted at every hit: direct light from every point light with one shadow ray each
        (every shape opaque), then the perfect reflection and refraction rays, recursively up
        to max_depth specular bounces. No sampler call at all: one BSDF lobe is enabled per
        `bsdf.sample` call (component 0 reflection, 1 transmission), which makes the weight
        deterministic: dielectric R resp. (1 - R) eta^2, conductor specular_reflectance."""

        def __init__(self, props=mi.Properties()):
            super().__init__(props)
            self.max_depth = props.get("max_depth", 5)
            self.ambient = props.get("ambient", 0.0)

        def _shade(self, scene, si, bsdf, active):
            L = mi.Spectrum(0.0)
            ctx = mi.BSDFContext()
            # Local shading from every point light, hard shadows.
            for emitter in scene.emitters():
                ds, Le = emitter.sample_direction(si, mi.Point2f(0.5), active)   # Le = I / r^2
                visible = active & _not(scene.ray_test(si.spawn_ray_to(ds.p), active))
                f = bsdf.eval(ctx, si, si.to_local(ds.d), visible)              # rho/pi cos
                L += dr.select(visible, f * Le, 0.0)
            if self.ambient > 0:
                L += dr.select(active, self.ambient * bsdf.eval_diffuse_reflectance(si, active),
                               0.0)
            return L

        def _trace(self, scene, ray, depth, active):
            L = mi.Spectrum(0.0)
            if not dr.any(active):
                return L
            si = scene.ray_intersect(ray, active)
            active = active & si.is_valid()
            if not dr.any(active):
                return L
            bsdf = si.bsdf(ray)
            L += self._shade(scene, si, bsdf, active)
            # Deterministic specular split: one lobe per sample call.
            if depth < self.max_depth:
                for comp in (0, 1):
                    c = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.Delta, comp)
                    bs, w = bsdf.sample(c, si, 0.5, mi.Point2f(0.5), active)
                    act = active & dr.any(w != 0.0)
                    if dr.any(act):
                        child = si.spawn_ray(si.to_world(bs.wo))
                        L += dr.select(act, w * self._trace(scene, child, depth + 1, act), 0.0)
            return L

        def sample(self, scene, sampler, ray, medium=None, active=True):
            ray = mi.Ray3f(ray)
            L = self._trace(scene, ray, 0, mi.Bool(active))
            valid = scene.ray_intersect_preliminary(ray, active=active).is_valid()
            return L, valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return f"WhittedIntegrator[max_depth={self.max_depth}]"

    def _cat(a, b, cls):
        """Concatenate two JIT arrays of a (possibly vector) Mitsuba type."""
        if dr.depth_v(a) <= 1:
            return dr.concat([a, b])
        return cls(*[dr.concat([a[i], b[i]]) for i in range(len(a))])

    class WhittedWavefrontIntegrator(WhittedIntegrator):
        """The same sum, one generation of the ray tree per pass: surviving child rays are
        compacted (dr.compress/gather) and their radiance scattered back into the pixel's lane,
        so the cost follows the rays alive, not 2^depth masked passes. JIT variants only."""

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if not dr.is_jit_v(mi.Float):
                return super().sample(scene, sampler, ray, medium, active)
            n = dr.width(ray.d)
            L = dr.zeros(mi.Spectrum, n)
            valid = scene.ray_intersect_preliminary(mi.Ray3f(ray), active=active).is_valid()
            o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
            w, idx = dr.full(mi.Spectrum, 1.0, n), dr.arange(mi.UInt32, n)
            act = mi.Bool(active)
            for depth in range(self.max_depth + 1):
                r = mi.Ray3f(o, d)
                si = scene.ray_intersect(r, act)
                act = act & si.is_valid()
                bsdf = si.bsdf(r)
                Ld = self._shade(scene, si, bsdf, act)
                dr.scatter_reduce(dr.ReduceOp.Add, L, w * Ld, idx, act)
                dr.eval(L)     # flush the scatter now (a pending one aborts: "dirty variable")
                if depth == self.max_depth:
                    break
                parts = []
                for comp in (0, 1):
                    c = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.Delta, comp)
                    bs, bw = bsdf.sample(c, si, 0.5, mi.Point2f(0.5), act)
                    nw = w * bw
                    keep = act & (dr.max(nw) > 0.0)
                    sel = dr.compress(keep)
                    if dr.width(sel) == 0:
                        continue
                    child = si.spawn_ray(si.to_world(bs.wo))
                    parts.append((dr.gather(mi.Point3f, child.o, sel),
                                  dr.gather(mi.Vector3f, child.d, sel),
                                  dr.gather(mi.Spectrum, nw, sel), dr.gather(mi.UInt32, idx, sel)))
                if not parts:
                    break
                o, d, w, idx = parts[0]
                for p in parts[1:]:
                    o, d = _cat(o, p[0], mi.Point3f), _cat(d, p[1], mi.Vector3f)
                    w, idx = _cat(w, p[2], mi.Spectrum), _cat(idx, p[3], mi.UInt32)
                act = dr.full(mi.Bool, True, dr.width(idx))
                dr.eval(o, d, w, idx)
            return L, valid, []

    mi.register_integrator("whitted", lambda props: WhittedIntegrator(props))
    mi.register_integrator("whitted_wf", lambda props: WhittedWavefrontIntegrator(props))
    _registered.add(name)


# ---- scene conversion ------------------------------------------------------------------------
def _rgb(value):
    return {"type": "rgb", "value": [float(x) for x in value]}


def bsdf_dict(material) -> dict:
    """The Mitsuba BSDF of a tracer material (duck-typed, so tracer need not be importable)."""
    kind = type(material).__name__
    if kind == "Diffuse":
        return {"type": "twosided",
                "bsdf": {"type": "diffuse", "reflectance": _rgb(material.albedo)}}
    if kind == "Mirror":
        return {"type": "twosided", "bsdf": {"type": "conductor", "material": "none",
                                             "specular_reflectance": _rgb(material.reflectance)}}
    if kind == "Glass":
        return {"type": "dielectric", "int_ior": float(material.ior), "ext_ior": 1.0}
    raise ValueError(f"no Mitsuba counterpart for material {material!r}")


def _mesh(name, V, F, bsdf, normals=None):
    """mi.Mesh from numpy: flat (face normals) or smooth (the given vertex normals)."""
    mi, _ = _require()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    props["face_normals"] = normals is None
    mesh = mi.Mesh(name, vertex_count=len(V), face_count=len(F), props=props,
                   has_vertex_normals=normals is not None, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    # Buffer types differ: scalar -> dr.scalar.ArrayXf/ArrayXu, llvm -> mi.Float/mi.UInt.
    params["vertex_positions"] = type(params["vertex_positions"])(
        np.ravel(np.asarray(V, np.float32)))
    params["faces"] = type(params["faces"])(np.ravel(np.asarray(F, np.uint32)))
    if normals is not None:
        params["vertex_normals"] = type(params["vertex_normals"])(
            np.ravel(np.asarray(normals, np.float32)))
    params.update()
    return mesh


def unsupported_geometries(scene) -> list[tuple[int, str]]:
    """(geom_id, kind) of geometries that have no Mitsuba counterpart (analytic kinds other
    than spheres; a later issue's superellipsoid, conoid, ...)."""
    return [(i, g.kind) for i, g in enumerate(scene.geometries) if g.kind not in ("mesh", "sphere")]


def scene_dict(scene, camera, width: int, height: int, spp: int = 1, max_depth: int = 5,
               integrator: str | None = None, ambient: float = 0.0) -> dict:
    """The Mitsuba scene dict of a tr.Scene seen by a tr.Camera. Call after variant()."""
    mi, _ = _require()
    bad = unsupported_geometries(scene)
    if bad:
        raise ValueError("geometries without a Mitsuba counterpart (not comparable): " +
                         ", ".join(f"{i} ({k})" for i, k in bad))
    integrator = integrator or _integrator_name(mi.variant())
    lo, hi = _bounds(scene)
    reach = float(np.max(np.abs(np.concatenate([lo, hi, camera.origin]))))
    d = {"type": "scene",
         "integrator": {"type": integrator, "max_depth": int(max_depth), "ambient": float(ambient)},
         "sensor": {"type": "perspective", "fov": float(camera.fov), "fov_axis": "y",
                    "near_clip": NEAR_CLIP, "far_clip": max(1e4, 8.0 * reach),
                    "to_world": mi.ScalarTransform4f().look_at(
                        origin=list(camera.origin), target=list(camera.target), up=list(camera.up)),
                    "sampler": {"type": "stratified", "sample_count": int(spp), "jitter": False},
                    "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                             "rfilter": {"type": "box"}, "pixel_format": "rgb"}}}
    for i, g in enumerate(scene.geometries):
        bsdf = bsdf_dict(g.material)
        if g.kind == "sphere":
            d[f"geom{i}"] = {"type": "sphere", "center": [float(x) for x in g.center],
                             "radius": float(g.radius), "bsdf": bsdf}
        elif len(g.faces):
            normals = g.normals if (g.smooth and g.normals is not None) else None
            d[f"geom{i}"] = _mesh(f"geom{i}", g.vertices, g.faces, bsdf, normals)
    for k, (position, intensity) in enumerate(scene.lights):
        d[f"light{k}"] = {"type": "point", "position": [float(x) for x in position],
                          "intensity": _rgb(intensity)}
    return d


def _bounds(scene):
    pts = [np.zeros((1, 3))]
    for g in scene.geometries:
        if g.kind == "sphere":
            pts.append(np.array([g.center - g.radius, g.center + g.radius]))
        elif g.vertices is not None and len(g.vertices):
            pts.append(g.vertices)
    for p, _ in scene.lights:
        pts.append(np.asarray(p)[None])
    P = np.concatenate(pts)
    return P.min(axis=0), P.max(axis=0)


def render(scene, camera, width: int, height: int, spp: int = 1, max_depth: int = 5,
           integrator: str | None = None, timing: dict | None = None) -> np.ndarray:
    """Mitsuba's (height, width, 3) float32 linear-RGB image of the scene.

    integrator: "whitted" (recursive) or "whitted_wf" (wavefront, JIT only); default per variant.
    timing: pass a dict to receive load (scene build) and render seconds and the variant."""
    if int(width) != width or width < 1 or int(height) != height or height < 1:
        raise ValueError(f"width and height must be positive integers, got {width!r}, {height!r}")
    k = int(round(np.sqrt(spp)))
    if int(spp) != spp or k * k != spp or spp < 1:
        raise ValueError(f"spp must be a square k*k >= 1, got {spp!r}")
    name = variant()
    mi, _ = _require()
    t0 = time.perf_counter()
    msc = mi.load_dict(scene_dict(scene, camera, width, height, spp, max_depth, integrator))
    t1 = time.perf_counter()
    img = np.array(mi.render(msc, spp=int(spp), seed=0), dtype=np.float32)
    t2 = time.perf_counter()
    if timing is not None:
        timing.update(load=t1 - t0, render=t2 - t1, variant=name,
                      integrator=integrator or _integrator_name(name))
    return np.ascontiguousarray(img[..., :3])
