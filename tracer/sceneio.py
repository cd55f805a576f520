"""Scene files: a scene, a camera and render settings in TOML (docs/scene-format.md).

    scene, camera, settings = load_scene("experiments/scenes/room.toml")
    image = tr.render(scene, camera, settings["width"], settings["height"], spp=settings["spp"],
                      max_depth=settings["max_depth"], accel=settings["accel"],
                      precision=settings["precision"])

A file names only what it uses; every key has a default except the few marked "required".

    [render]                      # width = 320, height = 240, spp = 1 (a square: 1, 4, 9, ...),
                                  # max_depth = 5, accel = "bvh", precision = "float64";
                                  # optional min_weight (tr.render's), accel_params = {...}
    [camera]                      # origin = [0, 0, 5], target = [0, 0, 0], up = [0, 1, 0],
                                  # fov = 40 (vertical, degrees): the defaults of tr.Camera
    [materials.NAME]              # type = "diffuse" (default) | "mirror" | "glass"
    type = "diffuse"              # diffuse: albedo = 0.5 (a number or [r, g, b])
    albedo = [0.8, 0.2, 0.2]      # mirror: reflectance = 1.0; glass: ior = 1.5
    [[lights]]                    # a point light: position (required),
    position = [2, 4, 3]          # intensity = 1.0 (W/sr; a number or [r, g, b])
    intensity = 50
    [[spheres]]                   # center = [0, 0, 0], radius = 1, material = "NAME"
    [[meshes]]                    # vertices = [[x, y, z], ...] with faces = [[i, j, k], ...]
                                  # (0-based), or file = "mesh.obj" / "mesh.ply" (relative to the
                                  # scene file); smooth = false; material; and a transform
                                  # applied to the vertices as translate(rotate(scale(v))):
                                  # scale = s or [sx, sy, sz], rotate = {axis = [x, y, z],
                                  # degrees = a} or a 3x3 rotation matrix, translate = [x, y, z]
    [[planes]]                    # a rectangle of two triangles facing `normal`:
                                  # center = [0, 0, 0], normal = [0, 1, 0], size = 1 or [a, b]

No material means tr.Diffuse((0.5, 0.5, 0.5)). Geometry ids follow the file: the sections in the
order they first appear, the entries of each in order.

Every mistake raises SceneFileError (a ValueError) whose message starts with the file and the
key path, e.g. "room.toml: spheres[2].radius: expected a positive number, got -1 (integer)".
Unknown keys are errors that list the valid ones.

    [[superellipsoids]], [[conoids]], [[cylindroids]]: the keys of Scene.add_superellipsoid,
                                  # add_conoid, add_cylindroid (docs/shapes.md), rotation as
                                  # `rotate` (as for meshes), tessellate = N for a mesh

New shapes are new entries of SHAPES: a section name, its keys with parsers and defaults, and a
function that adds one entry to a tr.Scene.
"""
from __future__ import annotations

import math
import tomllib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import camera as _camera
from . import materials as _materials
from .scene import Scene, accelerator_params, accelerators
from .shapes import CURVES

DEFAULT_SETTINGS = {
    "width": 320,
    "height": 240,
    "spp": 1,
    "max_depth": 5,
    "accel": "bvh",
    "precision": "float64",
}

REQUIRED = object()   # default of a key that an entry must give


class SceneFileError(ValueError):
    """A scene file that cannot be loaded; `file` and `key` say where."""

    def __init__(self, file, key: str | None, message: str):
        self.file, self.key, self.reason = str(file), key, message
        super().__init__(f"{file}: {key}: {message}" if key else f"{file}: {message}")


@dataclass(frozen=True)
class Where:
    """A place in a scene file: the file and a key path such as `spheres[2].radius`."""
    file: Path
    key: str = ""

    def at(self, name: str) -> "Where":
        return Where(self.file, f"{self.key}.{name}" if self.key else name)

    def index(self, i: int) -> "Where":
        return Where(self.file, f"{self.key}[{i}]")

    def error(self, message: str) -> SceneFileError:
        return SceneFileError(self.file, self.key or None, message)


# ---- value parsers: each turns a TOML value into what the tracer takes, or says what it expected
def _describe(value) -> str:
    kinds = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
             dict: "table"}
    kind = kinds.get(type(value), "date/time")
    text = str(value).lower() if isinstance(value, bool) else repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({kind})"


def parser(expected: str):
    """Make a parser from a function that returns the parsed value, or None when the value
    is not what `expected` describes."""
    def wrap(fn):
        def parse(value, where: Where):
            result = fn(value)
            if result is None:
                raise where.error(f"expected {expected}, got {_describe(value)}")
            return result
        parse.expected = expected
        return parse
    return wrap


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _numbers(value, n):
    if isinstance(value, list) and len(value) == n and all(_is_number(x) for x in value):
        return tuple(float(x) for x in value)
    return None


@parser("a finite number")
def number(value):
    return float(value) if _is_number(value) else None


@parser("a positive number")
def positive(value):
    return float(value) if _is_number(value) and value > 0 else None


@parser("a number >= 0")
def nonnegative(value):
    return float(value) if _is_number(value) and value >= 0 else None


@parser("a table of accelerator parameters {name = value, ...}")
def param_table(value):
    ok = isinstance(value, dict) and all(
        _is_number(v) or isinstance(v, str) for v in value.values())
    return dict(value) if ok else None


@parser("a positive integer")
def positive_int(value):
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else None


@parser("a non-negative integer")
def nonnegative_int(value):
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else None


@parser("a square number of samples per pixel (1, 4, 9, 16, ...)")
def samples(value):
    ok = isinstance(value, int) and not isinstance(value, bool) and value > 0
    return value if ok and math.isqrt(value) ** 2 == value else None


@parser("true or false")
def boolean(value):
    return value if isinstance(value, bool) else None


@parser("a string")
def string(value):
    return value if isinstance(value, str) else None


@parser("3 finite numbers [x, y, z]")
def vec3(value):
    return _numbers(value, 3)


@parser("3 finite numbers [x, y, z], not all zero")
def direction(value):
    v = _numbers(value, 3)
    return v if v is not None and any(v) else None


@parser("a non-negative number or 3 of them [r, g, b]")
def rgb(value):
    v = (value,) * 3 if _is_number(value) else _numbers(value, 3)
    return v if v is not None and min(v) >= 0 else None


@parser("a positive number or 3 of them [sx, sy, sz]")
def scale3(value):
    v = (value,) * 3 if _is_number(value) else _numbers(value, 3)
    return tuple(float(x) for x in v) if v is not None and min(v) > 0 else None


@parser("a positive number or 2 of them [a, b]")
def size2(value):
    v = (value,) * 2 if _is_number(value) else _numbers(value, 2)
    return tuple(float(x) for x in v) if v is not None and min(v) > 0 else None


@parser("an array of [x, y, z] triples of finite numbers")
def points(value):
    if isinstance(value, list) and all(_numbers(p, 3) is not None for p in value):
        return np.array(value, dtype=np.float64).reshape(-1, 3)
    return None


@parser("an array of [i, j, k] triples of vertex indices (integers from 0)")
def triangles(value):
    def index_triple(f):
        return (isinstance(f, list) and len(f) == 3
                and all(isinstance(i, int) and not isinstance(i, bool) for i in f))
    if isinstance(value, list) and all(index_triple(f) for f in value):
        return np.array(value, dtype=np.int64).reshape(-1, 3)
    return None


def choice(options):
    @parser("one of " + ", ".join(repr(o) for o in options))
    def parse(value):
        return value if value in options else None
    return parse


def accel_name(value, where: Where):
    """An accelerator of the registry (tr.accelerators())."""
    name = string(value, where)
    valid = accelerators()
    if name not in valid:
        raise where.error(f"unknown accelerator {name!r}; valid: {', '.join(valid)}")
    return name


accel_name.expected = "an accelerator name"


def rotation(value, where: Where) -> np.ndarray:
    """{axis = [x, y, z], degrees = a} (right-handed, about the axis) or a 3x3 rotation matrix."""
    if isinstance(value, dict):
        values = read_table(value, {"axis": (direction, REQUIRED), "degrees": (number, REQUIRED)},
                            where)
        return axis_angle_matrix(values["axis"], values["degrees"])
    if isinstance(value, list) and len(value) == 3 and all(_numbers(r, 3) for r in value):
        m = np.array(value, dtype=np.float64)
        # 1e-4 admits matrices typed with four or five decimals (0.7071).
        if np.abs(m @ m.T - np.eye(3)).max() > 1e-4 or np.linalg.det(m) < 0:
            raise where.error("expected a rotation matrix (orthonormal rows to within 1e-4, "
                              f"determinant +1), got {value!r}")
        return m
    raise where.error("expected {axis = [x, y, z], degrees = a} or a 3x3 rotation matrix "
                      f"[[...], [...], [...]], got {_describe(value)}")


rotation.expected = "{axis = [x, y, z], degrees = a} or a 3x3 rotation matrix"


def axis_angle_matrix(axis, degrees) -> np.ndarray:
    """Rotation by `degrees` about `axis` (Rodrigues' formula)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    a = math.radians(degrees)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * cross + (1.0 - math.cos(a)) * (cross @ cross)


def read_table(raw, keys: dict, where: Where) -> dict:
    """Check a TOML table against `keys` (name -> (parser, default)) and parse it. Unknown
    keys and missing required ones are errors."""
    if not isinstance(raw, dict):
        raise where.error(f"expected a table, got {_describe(raw)}")
    for name in raw:
        if name not in keys:
            raise where.at(name).error(f"unknown key; valid keys: {', '.join(keys)}")
    values = {}
    for name, (parse, default) in keys.items():
        if name in raw:
            values[name] = parse(raw[name], where.at(name))
        elif default is REQUIRED:
            raise where.at(name).error(f"missing required key; expected {parse.expected}")
        else:
            values[name] = default
    return values


@contextmanager
def tracer_errors(where: Where):
    """Re-raise the tracer's ValueErrors as SceneFileErrors at `where`."""
    try:
        yield
    except SceneFileError:
        raise
    except ValueError as exc:
        raise where.error(str(exc)) from exc


# ---- materials, lights, camera, render settings -------------------------------------------
# type -> (class, its one parameter, parser, default)
MATERIAL_TYPES = {
    "diffuse": (_materials.Diffuse, "albedo", rgb, 0.5),
    "mirror": (_materials.Mirror, "reflectance", rgb, 1.0),
    "glass": (_materials.Glass, "ior", positive, 1.5),
}


def read_material(raw, where: Where):
    if not isinstance(raw, dict):
        raise where.error(f"expected a table [materials.NAME], got {_describe(raw)}")
    kind = choice(list(MATERIAL_TYPES))(raw.get("type", "diffuse"), where.at("type"))
    cls, param, parse, default = MATERIAL_TYPES[kind]
    values = read_table(raw, {"type": (string, kind), param: (parse, default)}, where)
    with tracer_errors(where):
        return cls(values[param])


LIGHT_KEYS = {"position": (vec3, REQUIRED), "intensity": (rgb, 1.0)}

_default_camera = _camera.Camera()
CAMERA_KEYS = {
    "origin": (vec3, _default_camera.origin),
    "target": (vec3, _default_camera.target),
    "up": (vec3, _default_camera.up),
    "fov": (number, _default_camera.fov),
}

RENDER_KEYS = {
    "width": (positive_int, DEFAULT_SETTINGS["width"]),
    "height": (positive_int, DEFAULT_SETTINGS["height"]),
    "spp": (samples, DEFAULT_SETTINGS["spp"]),
    "max_depth": (nonnegative_int, DEFAULT_SETTINGS["max_depth"]),
    "accel": (accel_name, DEFAULT_SETTINGS["accel"]),
    "precision": (choice(["float32", "float64"]), DEFAULT_SETTINGS["precision"]),
    # Optional: in settings only when the file gives them (tracer plan writes them).
    "min_weight": (nonnegative, None),
    "accel_params": (param_table, None),
}


# ---- shapes -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ShapeSection:
    """One [[section]] of shapes. `keys`: name -> (parser, default); every shape also takes
    `material`. `build(scene, values, material, where)` adds one entry, returns its geom id."""
    keys: dict
    build: Callable


def build_sphere(scene: Scene, values: dict, material, where: Where) -> int:
    with tracer_errors(where):
        return scene.add_sphere(values["center"], values["radius"], material=material,
                                tessellate=values["tessellate"], smooth=values["smooth"])


def build_mesh(scene: Scene, values: dict, material, where: Where) -> int:
    if values["file"] is not None:
        for key in ("vertices", "faces"):
            if values[key] is not None:
                raise where.at(key).error("give either file or vertices and faces, not both")
        vertices, faces = load_mesh_file(values["file"], where.at("file"))
    else:
        if values["vertices"] is None:
            raise where.error("a mesh needs file = \"PATH.obj|.ply\" or vertices and faces")
        if values["faces"] is None:
            raise where.at("faces").error("missing required key (vertices are given); expected "
                                          + triangles.expected)
        vertices, faces = values["vertices"], values["faces"]
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            bad = faces[(faces < 0) | (faces >= len(vertices))][0]
            raise where.at("faces").error(
                f"vertex index {bad} out of range: {len(vertices)} vertices, so indices "
                f"must be in [0, {len(vertices) - 1}]")
    vertices = transform_points(vertices, values["scale"], values["rotate"], values["translate"])
    with tracer_errors(where):
        return scene.add_mesh(vertices, faces, material=material, smooth=values["smooth"])


def transform_points(points, scale=None, rotate=None, translate=None) -> np.ndarray:
    """translate(rotate(scale(p))) for each row of points; None leaves a step out."""
    p = np.asarray(points, dtype=np.float64)
    if scale is not None:
        p = p * np.asarray(scale, dtype=np.float64)
    if rotate is not None:
        p = p @ np.asarray(rotate, dtype=np.float64).T
    if translate is not None:
        p = p + np.asarray(translate, dtype=np.float64)
    return p


def plane_mesh(center, normal, size) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and the two counter-clockwise faces of a rectangle facing `normal`.
    Its first side (length size[0]) runs along the world x axis projected onto the plane, or
    along z when the normal is closest to x; the second side is cross(normal, first side)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    ref = np.array([0.0, 0.0, 1.0]) if np.argmax(np.abs(n)) == 0 else np.array([1.0, 0.0, 0.0])
    u = ref - np.dot(ref, n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    hu, hv = 0.5 * size[0] * u, 0.5 * size[1] * v
    c = np.asarray(center, dtype=np.float64)
    vertices = np.array([c - hu - hv, c + hu - hv, c + hu + hv, c - hu + hv])
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def build_plane(scene: Scene, values: dict, material, where: Where) -> int:
    vertices, faces = plane_mesh(values["center"], values["normal"], values["size"])
    with tracer_errors(where):
        return scene.add_mesh(vertices, faces, material=material)


def build_shape(method: str):
    """Builder of a tracer.shapes section (docs/shapes.md): the entry's keys are the arguments
    of Scene.<method> of the same names ("rotate" is `rotation`)."""
    def build(scene: Scene, values: dict, material, where: Where) -> int:
        kwargs = {("rotation" if k == "rotate" else k): v for k, v in values.items()}
        with tracer_errors(where):
            return getattr(scene, method)(material=material, **kwargs)
    return build


_SHAPE_COMMON = {"rotate": (rotation, None), "tessellate": (positive_int, None),
                 "smooth": (boolean, False)}

SHAPES = {
    "spheres": ShapeSection(
        {"center": (vec3, (0.0, 0.0, 0.0)), "radius": (positive, 1.0),
         "tessellate": (positive_int, None), "smooth": (boolean, False)},
        build_sphere),
    "meshes": ShapeSection(
        {"vertices": (points, None), "faces": (triangles, None), "file": (string, None),
         "smooth": (boolean, False), "scale": (scale3, None), "rotate": (rotation, None),
         "translate": (vec3, None)},
        build_mesh),
    "planes": ShapeSection(
        {"center": (vec3, (0.0, 0.0, 0.0)), "normal": (direction, (0.0, 1.0, 0.0)),
         "size": (size2, (1.0, 1.0))},
        build_plane),
    "superellipsoids": ShapeSection(
        {"center": (vec3, (0.0, 0.0, 0.0)), "radii": (scale3, (1.0, 1.0, 1.0)),
         "e1": (positive, 1.0), "e2": (positive, 1.0), **_SHAPE_COMMON},
        build_shape("add_superellipsoid")),
    "conoids": ShapeSection(
        {"center": (vec3, (0.0, 0.0, 0.0)), "width": (positive, 2.0), "depth": (positive, 2.0),
         "height": (number, 1.0), "curve": (choice(CURVES), "ellipse"),
         "line_height": (number, None), "arc_angle": (positive, 90.0), **_SHAPE_COMMON},
        build_shape("add_conoid")),
    "cylindroids": ShapeSection(
        {"center": (vec3, (0.0, 0.0, 0.0)), "width": (positive, 2.0), "depth": (positive, 2.0),
         "height": (number, 1.0), "curve": (choice(CURVES), "ellipse"),
         "height2": (number, 0.5), "curve2": (choice(CURVES), "parabola"),
         "arc_angle": (positive, 90.0), **_SHAPE_COMMON},
        build_shape("add_cylindroid")),
}

SECTIONS = ["render", "camera", "materials", "lights", *SHAPES]


# ---- the scene file -----------------------------------------------------------------------
def _array_of_tables(raw, where: Where) -> list:
    name = where.key
    if not isinstance(raw, list) or not all(isinstance(e, dict) for e in raw):
        raise where.error(f"expected an array of tables ([[{name}]] entries), got {_describe(raw)}")
    return raw


def load_scene(path, tessellate: int | None = None) -> tuple[Scene, _camera.Camera, dict]:
    """Read a TOML scene file: (tr.Scene, tr.Camera, settings). settings has width, height,
    spp, max_depth, accel and precision (DEFAULT_SETTINGS for what the file leaves out).

    tessellate: the one switch between analytic and polygon scenes. An integer N makes every
    analytic shape that does not give its own `tessellate` a mesh of about N triangles."""
    if tessellate is not None and (int(tessellate) != tessellate or tessellate < 1):
        raise ValueError(f"tessellate must be a positive integer or None, got {tessellate!r}")
    path = Path(path)
    top = Where(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise top.error("no such scene file") from None
    except OSError as exc:
        raise top.error(f"cannot read the scene file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise top.error(f"not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise top.error(f"invalid TOML: {exc}") from None

    for name in data:
        if name not in SECTIONS:
            raise top.at(name).error(f"unknown section; valid sections: {', '.join(SECTIONS)}")

    settings = read_table(data.get("render", {}), RENDER_KEYS, top.at("render"))
    for key in ("min_weight", "accel_params"):
        if settings[key] is None:
            del settings[key]
    valid = accelerator_params(settings["accel"])
    for name in settings.get("accel_params", {}):
        if name not in valid:
            raise top.at("render").at("accel_params").at(name).error(
                f"not a parameter of {settings['accel']!r}; valid: {', '.join(valid) or 'none'}")
    cam_values = read_table(data.get("camera", {}), CAMERA_KEYS, top.at("camera"))
    with tracer_errors(top.at("camera")):
        camera = _camera.Camera(**cam_values)

    materials_where = top.at("materials")
    raw_materials = data.get("materials", {})
    if not isinstance(raw_materials, dict):
        raise materials_where.error(f"expected tables [materials.NAME], got "
                                    f"{_describe(raw_materials)}")
    materials = {name: read_material(raw, materials_where.at(name))
                 for name, raw in raw_materials.items()}

    scene = Scene()
    lights_where = top.at("lights")
    for i, raw in enumerate(_array_of_tables(data.get("lights", []), lights_where)):
        where = lights_where.index(i)
        values = read_table(raw, LIGHT_KEYS, where)
        with tracer_errors(where):
            scene.add_point_light(values["position"], values["intensity"])

    for section in (name for name in data if name in SHAPES):
        shape = SHAPES[section]
        keys = {**shape.keys, "material": (string, None)}
        section_where = top.at(section)
        for i, raw in enumerate(_array_of_tables(data[section], section_where)):
            where = section_where.index(i)
            values = read_table(raw, keys, where)
            if tessellate is not None and values.get("tessellate", 0) is None:
                values["tessellate"] = int(tessellate)
            material = _material(values.pop("material"), materials, where.at("material"))
            shape.build(scene, values, material, where)
    return scene, camera, settings


def _material(name, materials: dict, where: Where):
    if name is None:
        return None
    if name not in materials:
        defined = ", ".join(materials) if materials else "none (add a [materials.NAME] table)"
        raise where.error(f"no material named {name!r}; defined: {defined}")
    return materials[name]


# ---- mesh files ---------------------------------------------------------------------------
def load_mesh_file(name: str, where: Where) -> tuple[np.ndarray, np.ndarray]:
    """Load an OBJ or PLY file named relative to the scene file."""
    path = (where.file.parent / name)
    loaders = {".obj": load_obj, ".ply": load_ply}
    loader = loaders.get(path.suffix.lower())
    if loader is None:
        raise where.error(f"unknown mesh format {path.suffix or '(no suffix)'!r} of {name!r}; "
                          f"valid: {', '.join(loaders)}")
    if not path.is_file():
        raise where.error(f"no such mesh file: {path}")
    try:
        return loader(path)
    except ValueError as exc:
        raise where.error(str(exc)) from exc
    except OSError as exc:
        raise where.error(f"cannot read {path}: {exc.strerror or exc}") from exc


def fan_triangulate(polygons) -> np.ndarray:
    """Triangles (F, 3) of polygons given as index sequences: (p0, pk, pk+1) for each k."""
    tris = [(p[0], p[k], p[k + 1]) for p in polygons for k in range(1, len(p) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def load_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Wavefront OBJ: `v` and `f` lines (f i, i/t, i//n or i/t/n; 1-based, negative indices
    count back from the last vertex so far); polygons are fan-triangulated. Other statements
    (vt, vn, g, o, s, usemtl, ...) are ignored. Returns (vertices (V, 3), faces (F, 3))."""
    vertices, polygons, face_lines = [], [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split("#", 1)[0].split()
            if not parts:
                continue
            if parts[0] == "v":
                try:
                    vertices.append([float(x) for x in parts[1:4]])
                except ValueError:
                    vertices.append([])
                if len(vertices[-1]) != 3 or not all(map(math.isfinite, vertices[-1])):
                    raise ValueError(f"{path}:{lineno}: expected 'v x y z' with finite "
                                     f"numbers, got {line.strip()!r}")
            elif parts[0] == "f":
                polygon = []
                for token in parts[1:]:
                    try:
                        index = int(token.split("/")[0])
                    except ValueError:
                        raise ValueError(f"{path}:{lineno}: bad vertex reference {token!r} in "
                                         f"{line.strip()!r}") from None
                    if index == 0:
                        raise ValueError(f"{path}:{lineno}: vertex index 0 (OBJ indices start "
                                         f"at 1, or count back from -1)")
                    if index < 0:
                        index += len(vertices) + 1
                        if index < 1:
                            raise ValueError(f"{path}:{lineno}: relative index {token!r} "
                                             f"reaches before the first vertex")
                    polygon.append(index - 1)
                if len(polygon) < 3:
                    raise ValueError(f"{path}:{lineno}: a face needs at least 3 vertices, got "
                                     f"{line.strip()!r}")
                polygons.append(polygon)
                face_lines.append(lineno)
    for polygon, lineno in zip(polygons, face_lines):
        if max(polygon) >= len(vertices):
            raise ValueError(f"{path}:{lineno}: vertex index {max(polygon) + 1} out of range "
                             f"(the file has {len(vertices)} vertices)")
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), fan_triangulate(polygons)


PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list   # (name, type) for scalars, (name, (count type, item type)) for lists


def _ply_header(data: bytes, path):
    """Parse a PLY header: (format, elements, offset of the body)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file (expected 'ply' ... 'end_header')")
    body = data.index(b"\n", end) + 1
    fmt, elements = None, []
    for lineno, raw in enumerate(data[:end].decode("latin-1").splitlines()[1:], 2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
                if fmt not in PLY_FORMATS:
                    raise ValueError(f"format {fmt!r} (valid: {', '.join(PLY_FORMATS)})")
            elif words[0] == "element":
                elements.append(PlyElement(words[1], int(words[2]), []))
            elif words[0] == "property" and words[1] == "list":
                elements[-1].properties.append(
                    (words[4], (PLY_TYPES[words[2]], PLY_TYPES[words[3]])))
            elif words[0] == "property":
                elements[-1].properties.append((words[2], PLY_TYPES[words[1]]))
            else:
                raise ValueError("unknown header line")
        except (IndexError, KeyError, ValueError) as exc:
            why = f" ({exc})" if isinstance(exc, ValueError) else ""
            raise ValueError(f"{path}: bad PLY header line {lineno}: "
                             f"{raw.strip()!r}{why}") from None
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no format line")
    return fmt, elements, body


def _ply_read_binary(element: PlyElement, data: bytes, pos: int, endian: str):
    """One element of a binary PLY body: ({property: values}, next position). Scalar
    properties become arrays; list properties become (count, k) arrays when every row has the
    same length k, else lists of arrays."""
    def dt(t):
        return np.dtype(endian + t)
    if all(isinstance(t, str) for _, t in element.properties):
        dtype = np.dtype([(name, dt(t)) for name, t in element.properties])
        rows = np.frombuffer(data, dtype, count=element.count, offset=pos)
        return {name: rows[name] for name, _ in element.properties}, pos + rows.nbytes
    # Fast path: assume every list has the first row's length, then check that it did.
    if element.count:
        fields, at = [], pos
        for name, t in element.properties:
            if isinstance(t, str):
                fields.append((name, dt(t)))
                at += dt(t).itemsize
            else:
                k = int(np.frombuffer(data, dt(t[0]), count=1, offset=at)[0])
                fields.append((name + "#count", dt(t[0])))
                fields.append((name, dt(t[1]), (k,)))
                at += dt(t[0]).itemsize + k * dt(t[1]).itemsize
        dtype = np.dtype(fields)
        if pos + dtype.itemsize * element.count <= len(data):
            rows = np.frombuffer(data, dtype, count=element.count, offset=pos)
            if all(np.all(rows[name + "#count"] == rows[name].shape[1])
                   for name, t in element.properties if not isinstance(t, str)):
                return ({name: rows[name] for name, _ in element.properties},
                        pos + rows.nbytes)
    # General path: row by row.
    values = {name: [] for name, _ in element.properties}
    for _ in range(element.count):
        for name, t in element.properties:
            if isinstance(t, str):
                values[name].append(np.frombuffer(data, dt(t), count=1, offset=pos)[0])
                pos += dt(t).itemsize
            else:
                k = int(np.frombuffer(data, dt(t[0]), count=1, offset=pos)[0])
                pos += dt(t[0]).itemsize
                values[name].append(np.frombuffer(data, dt(t[1]), count=k, offset=pos))
                pos += k * dt(t[1]).itemsize
    return values, pos


def _ply_read_ascii(element: PlyElement, tokens: list, pos: int):
    """One element of an ASCII PLY body, as _ply_read_binary returns it."""
    values = {name: [] for name, _ in element.properties}
    if all(isinstance(t, str) for _, t in element.properties):
        n = len(element.properties)
        rows = np.array(tokens[pos:pos + n * element.count], dtype=np.float64)
        if rows.size != n * element.count:
            raise ValueError("file ends early")
        rows = rows.reshape(element.count, n)
        return {name: rows[:, j] for j, (name, _) in enumerate(element.properties)}, \
            pos + rows.size
    for _ in range(element.count):
        for name, t in element.properties:
            if isinstance(t, str):
                values[name].append(float(tokens[pos]))
                pos += 1
            else:
                k = int(tokens[pos])
                values[name].append(np.array(tokens[pos + 1:pos + 1 + k], dtype=np.float64))
                if len(values[name][-1]) != k:
                    raise ValueError("file ends early")
                pos += 1 + k
    return values, pos


def load_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Stanford PLY, ascii or binary (little- or big-endian): the `vertex` element's x, y, z
    and the `face` element's vertex_indices (or vertex_index) lists, fan-triangulated; other
    elements and properties are read past. Returns (vertices (V, 3), faces (F, 3))."""
    data = Path(path).read_bytes()
    fmt, elements, pos = _ply_header(data, path)
    tokens = data[pos:].split() if fmt == "ascii" else None
    pos = 0 if fmt == "ascii" else pos
    found = {}
    for element in elements:
        try:
            if fmt == "ascii":
                found[element.name], pos = _ply_read_ascii(element, tokens, pos)
            else:
                found[element.name], pos = _ply_read_binary(element, data, pos, PLY_FORMATS[fmt])
        except (ValueError, IndexError) as exc:
            raise ValueError(f"{path}: cannot read PLY element {element.name!r}: "
                             f"{exc or 'file ends early'}") from None
    vertex = found.get("vertex")
    if vertex is None or not {"x", "y", "z"} <= set(vertex):
        raise ValueError(f"{path}: PLY file needs a 'vertex' element with x, y, z properties")
    vertices = np.stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"], axis=1)
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"{path}: PLY vertices must be finite (found NaN or inf)")
    face = found.get("face", {})
    lists = face.get("vertex_indices", face.get("vertex_index"))
    if lists is None:
        if face:
            raise ValueError(f"{path}: PLY 'face' element has no vertex_indices list")
        return vertices, np.zeros((0, 3), np.int64)
    if isinstance(lists, np.ndarray) and lists.ndim == 2:
        polygons = lists                   # every face has the same number of vertices
    else:
        polygons = [np.asarray(p) for p in lists]
    sizes = [polygons.shape[1]] if isinstance(polygons, np.ndarray) else map(len, polygons)
    for i, k in enumerate(sizes):
        if k < 3:
            raise ValueError(f"{path}: PLY face {i} has {k} vertices; at least 3 needed")
    flat = np.concatenate([np.ravel(p) for p in polygons]) if len(polygons) else np.zeros(0)
    bad = (flat != np.round(flat)) | (flat < 0) | (flat >= len(vertices))
    if np.any(bad):
        raise ValueError(f"{path}: PLY face vertex index {flat[bad][0]:g} out of range "
                         f"(the file has {len(vertices)} vertices)")
    if isinstance(polygons, np.ndarray):
        p = polygons.astype(np.int64)
        faces = np.stack([np.stack([p[:, 0], p[:, j], p[:, j + 1]], axis=1)
                          for j in range(1, p.shape[1] - 1)], axis=1).reshape(-1, 3)
        return vertices, faces
    return vertices, fan_triangulate([p.astype(np.int64).tolist() for p in polygons])
