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
                                  # fov = 40 (vertical, degrees): the defaults of tr.Camera;
                                  # frame = false (true: tr.Camera.framing on the bounds, and
                                  # the automatic light when the file has no lights)
    [materials.NAME]              # type = "diffuse" (default) | "mirror" | "glass"
    type = "diffuse"              # diffuse: albedo = 0.5 (a number or [r, g, b])
    albedo = [0.8, 0.2, 0.2]      # mirror: reflectance = 1.0; glass: ior = 1.5
    [[lights]]                    # a point light: position (required, or auto = true: placed
    position = [2, 4, 3]          # from the bounds, auto_light), intensity = 1.0 (W/sr; a
                                  # number or [r, g, b])
    intensity = 50
    [[spheres]]                   # center = [0, 0, 0], radius = 1, material = "NAME"
    [[meshes]]                    # vertices = [[x, y, z], ...] with faces = [[i, j, k], ...]
                                  # (0-based), or file = "mesh.obj" / ".ply" / ".stl" (relative to
                                  # the scene file); smooth = false; material; and a transform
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
from . import shapes as _shapes
from .meshio import FileProblem, load_mesh, read_limited
from .render import MAX_DEPTH
from .scene import Scene, accelerator_params, accelerators
from .shapes import CURVES
from .validate import int_in_range, unit

DEFAULT_SETTINGS = {
    "width": 320,
    "height": 240,
    "spp": 1,
    "max_depth": 5,
    "accel": "bvh",
    "precision": "float64",
}

SCENE_FILE_LIMIT = 64 << 20   # bytes: a scene file is read whole; inline meshes past this
                              # belong in a mesh file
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


@parser(f"an integer in [0, {MAX_DEPTH}]")
def depth(value):
    ok = isinstance(value, int) and not isinstance(value, bool)
    return value if ok and 0 <= value <= MAX_DEPTH else None


@parser(f"a positive integer of at most {_camera.MAX_PIXELS} (pixels)")
def image_side(value):
    ok = isinstance(value, int) and not isinstance(value, bool)
    return value if ok and 0 < value <= _camera.MAX_PIXELS else None


@parser(f"a square number of samples per pixel (1, 4, 9, 16, ..., at most {_camera.MAX_SPP})")
def samples(value):
    ok = isinstance(value, int) and not isinstance(value, bool) and 0 < value <= _camera.MAX_SPP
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
    """Rotation by `degrees` about `axis` (Rodrigues' formula; any finite non-zero length)."""
    return _shapes.axis_angle_matrix(axis, degrees)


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


# position is required unless auto = true (read_light).
LIGHT_KEYS = {"position": (vec3, None), "intensity": (rgb, 1.0), "auto": (boolean, False)}

_default_camera = _camera.Camera()
CAMERA_KEYS = {
    "origin": (vec3, _default_camera.origin),
    "target": (vec3, _default_camera.target),
    "up": (vec3, _default_camera.up),
    "fov": (number, _default_camera.fov),
    "frame": (boolean, False),
}

RENDER_KEYS = {
    "width": (image_side, DEFAULT_SETTINGS["width"]),
    "height": (image_side, DEFAULT_SETTINGS["height"]),
    "spp": (samples, DEFAULT_SETTINGS["spp"]),
    "max_depth": (depth, DEFAULT_SETTINGS["max_depth"]),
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
            raise where.error("a mesh needs file = \"PATH.obj|.ply|.stl\" or vertices and "
                              "faces")
        if values["faces"] is None:
            raise where.at("faces").error("missing required key (vertices are given); expected "
                                          + triangles.expected)
        vertices, faces = values["vertices"], values["faces"]
        if not len(faces):
            raise where.at("faces").error("an empty mesh: expected at least one [i, j, k]")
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
    n = unit(normal, "normal")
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


def load_scene(path, tessellate: int | None = None, frame: bool | None = None,
               size: tuple[int, int] | None = None) -> tuple[Scene, _camera.Camera, dict]:
    """Read a TOML scene file: (tr.Scene, tr.Camera, settings). settings has width, height,
    spp, max_depth, accel and precision (DEFAULT_SETTINGS for what the file leaves out).

    tessellate: the one switch between analytic and polygon scenes. An integer N makes every
    analytic shape that does not give its own `tessellate` a mesh of about N triangles.
    frame: True frames the camera on the scene's bounds as `[camera] frame = true` does (and,
    in a file without lights, adds the automatic light); False does not; None: as the file says.
    size: (width, height) replacing the file's [render] width and height (framing fits it)."""
    if tessellate is not None:
        tessellate = int_in_range("tessellate", tessellate, 1, _shapes.MAX_TRIANGLES)
    path = Path(path)
    top = Where(path)
    try:
        text = read_limited(path, "scene file", SCENE_FILE_LIMIT)
    except FileProblem as exc:
        raise top.error(exc.reason) from None
    try:
        data = tomllib.loads(text.decode("utf-8-sig"))     # -sig: skip a byte-order mark
    except UnicodeDecodeError as exc:
        raise top.error(f"not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise top.error(f"invalid TOML: {exc}") from None
    except RecursionError:
        raise top.error("invalid TOML: arrays or tables nested too deeply") from None

    for name in data:
        if name not in SECTIONS:
            raise top.at(name).error(f"unknown section; valid sections: {', '.join(SECTIONS)}")

    settings = read_table(data.get("render", {}), RENDER_KEYS, top.at("render"))
    if size is not None:
        settings["width"], settings["height"] = size
    with tracer_errors(top.at("render")):
        _camera.image_size(settings["width"], settings["height"], settings["spp"])
    for key in ("min_weight", "accel_params"):
        if settings[key] is None:
            del settings[key]
    valid = accelerator_params(settings["accel"])
    for name in settings.get("accel_params", {}):
        if name not in valid:
            raise top.at("render").at("accel_params").at(name).error(
                f"not a parameter of {settings['accel']!r}; valid: {', '.join(valid) or 'none'}")
    cam_values = read_table(data.get("camera", {}), CAMERA_KEYS, top.at("camera"))
    framed = cam_values.pop("frame")
    if frame is not None:
        framed = bool(frame)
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
    lights = [read_light(raw, lights_where.index(i)) for i, raw in
              enumerate(_array_of_tables(data.get("lights", []), lights_where))]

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

    if framed:
        with tracer_errors(top.at("camera.frame")):
            camera = frame_camera(scene, camera, settings["width"], settings["height"])
        if not lights:                    # a framed scene without lights would be black
            lights = [({"auto": True, "intensity": (1.0, 1.0, 1.0)}, top.at("camera.frame"))]
    for values, where in lights:
        with tracer_errors(where):
            if values["auto"]:
                scene.add_point_light(*auto_light(scene, camera, values["intensity"]))
            else:
                scene.add_point_light(values["position"], values["intensity"])
    return scene, camera, settings


def read_light(raw, where: Where):
    """([[lights]] entry values, where): a point light at `position`, or with auto = true the
    automatic light (auto_light), whose place comes from the scene's bounds."""
    values = read_table(raw, LIGHT_KEYS, where)
    if values["auto"] and values["position"] is not None:
        raise where.at("position").error("give either position or auto = true, not both")
    if not values["auto"] and values["position"] is None:
        raise where.at("position").error(f"missing required key; expected {vec3.expected} "
                                         f"(or auto = true)")
    return values, where


def frame_camera(scene: Scene, camera: _camera.Camera, width: int, height: int):
    """`camera` moved back along its viewing direction until the scene's bounding sphere fits
    a width x height image (tr.Camera.framing); its direction, up and fov are kept."""
    direction = np.subtract(camera.target, camera.origin)
    return _camera.Camera.framing(scene, direction=direction, fov=camera.fov, up=camera.up,
                                  aspect=width / height)


def auto_light(scene: Scene, camera: _camera.Camera, intensity=(1.0, 1.0, 1.0)):
    """(position, intensity) of the automatic light: with (c, R) the scene's bounding sphere
    and (f, r, u) the camera's frame, at c + 2R unit(u + r - f) (on the camera's side of the
    scene, above and to the right of it as the camera sees it), with intensity pi (2R)^2 times `intensity`, so that a
    white diffuse surface at c facing the light has radiance `intensity`."""
    if not scene.geometries:
        raise ValueError("an automatic light needs geometry to place it (the scene is empty)")
    center, radius = _camera.bounding_sphere(scene)
    if not radius > 0:
        raise ValueError(f"an automatic light needs bounds of non-zero size, got a point at "
                         f"{center.tolist()}")
    f, r, u = camera.frame()
    position = center + 2.0 * radius * unit(u + r - f, "light direction")
    scale = math.pi * (2.0 * radius) ** 2
    return position, tuple(scale * float(x) for x in intensity)


def _material(name, materials: dict, where: Where):
    if name is None:
        return None
    if name not in materials:
        defined = ", ".join(materials) if materials else "none (add a [materials.NAME] table)"
        raise where.error(f"no material named {name!r}; defined: {defined}")
    return materials[name]


# ---- mesh files ---------------------------------------------------------------------------
def load_mesh_file(name: str, where: Where) -> tuple[np.ndarray, np.ndarray]:
    """Load an OBJ, PLY or STL file (tracer.meshio) named relative to the scene file."""
    try:
        return load_mesh(where.file.parent / name)
    except ValueError as exc:
        raise where.error(str(exc)) from exc
