"""Scene files: defaults, every key, transforms, OBJ and PLY loaders, and error messages that
name the file and the key."""
import struct
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from tracer.meshio import load_obj, load_ply
from tracer.sceneio import DEFAULT_SETTINGS, SHAPES, SceneFileError, load_scene, plane_mesh

SCENES = Path(__file__).resolve().parents[1] / "experiments" / "scenes"


def write(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# ---- defaults and values ------------------------------------------------------------------
def test_smallest_file_gets_every_documented_default(tmp_path):
    scene, camera, settings = load_scene(write(tmp_path, "[[spheres]]\n"))
    assert settings == {"width": 320, "height": 240, "spp": 1, "max_depth": 5,
                        "accel": "bvh", "precision": "float64"}
    assert settings == DEFAULT_SETTINGS
    assert camera == tr.Camera()
    (sphere,) = scene.geometries
    assert sphere.kind == "sphere"
    np.testing.assert_array_equal(sphere.center, [0.0, 0.0, 0.0])
    assert sphere.radius == 1.0
    assert sphere.material == tr.Diffuse((0.5, 0.5, 0.5))
    assert scene.lights == []


def test_empty_file_is_an_empty_scene(tmp_path):
    scene, camera, settings = load_scene(write(tmp_path, ""))
    assert scene.geometries == [] and scene.lights == [] and settings == DEFAULT_SETTINGS


def test_every_section_is_read(tmp_path):
    scene, camera, settings = load_scene(write(tmp_path, """
        [render]
        width = 64
        height = 48
        spp = 9
        max_depth = 0
        accel = "brute"
        precision = "float32"

        [camera]
        origin = [1, 2, 3]
        target = [0, 1, 0]
        up = [0, 0, 1]
        fov = 55.5

        [materials.red]
        albedo = [0.8, 0.1, 0.1]
        [materials.grey]
        type = "diffuse"
        albedo = 0.3
        [materials.chrome]
        type = "mirror"
        reflectance = [0.9, 0.8, 0.7]
        [materials.glass]
        type = "glass"
        ior = 1.33

        [[lights]]
        position = [0, 5, 0]
        intensity = 20
        [[lights]]
        position = [1, 1, 1]
        intensity = [1, 2, 3]

        [[spheres]]
        center = [0, 1, 0]
        radius = 0.5
        material = "glass"

        [[meshes]]
        vertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
        faces = [[0, 1, 2]]
        material = "chrome"
        smooth = true

        [[spheres]]
        material = "red"

        [[planes]]
        material = "grey"
        """))
    assert settings == {"width": 64, "height": 48, "spp": 9, "max_depth": 0,
                        "accel": "brute", "precision": "float32"}
    assert camera == tr.Camera((1, 2, 3), (0, 1, 0), (0, 0, 1), 55.5)
    kinds = [(g.kind, g.material) for g in scene.geometries]
    # Sections in the order they first appear; entries in order within a section.
    assert kinds == [("sphere", tr.Glass(1.33)), ("sphere", tr.Diffuse((0.8, 0.1, 0.1))),
                     ("mesh", tr.Mirror((0.9, 0.8, 0.7))), ("mesh", tr.Diffuse((0.3, 0.3, 0.3)))]
    assert scene.geometries[2].smooth and not scene.geometries[3].smooth
    (p0, i0), (p1, i1) = scene.lights
    np.testing.assert_array_equal(p0, [0, 5, 0])
    np.testing.assert_array_equal(i0, [20, 20, 20])
    np.testing.assert_array_equal(i1, [1, 2, 3])


def test_mesh_transform_is_scale_then_rotate_then_translate(tmp_path):
    scene, _, _ = load_scene(write(tmp_path, """
        [[meshes]]
        vertices = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        faces = [[0, 1, 2]]
        scale = [2, 3, 4]
        rotate = { axis = [0, 0, 1], degrees = 90 }
        translate = [10, 20, 30]

        [[meshes]]
        vertices = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        faces = [[0, 1, 2]]
        scale = 2
        rotate = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
        """))
    v, f = scene.mesh(0)
    # (1,0,0) -> (2,0,0) -> rotated 90 degrees about z: (0,2,0) -> (10,22,30), and so on.
    # 1e-12: cos(90 degrees) is 6e-17, not 0.
    np.testing.assert_allclose(v, [[10, 22, 30], [7, 20, 30], [10, 20, 34]], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(f, [[0, 1, 2]])
    v, _ = scene.mesh(1)
    np.testing.assert_array_equal(v, [[0, 2, 0], [-2, 0, 0], [0, 0, 2]])


@pytest.mark.parametrize("normal, size, extent", [
    ((0, 1, 0), (4, 6), (4, 0, 6)),        # floor: [x extent, z extent]
    ((0, 0, 1), (4, 6), (4, 6, 0)),        # back wall: [x extent, y extent]
    ((-1, 0, 0), (4, 6), (0, 6, 4)),       # side wall: [z extent, y extent]
    ((0, -2, 0), (3, 3), (3, 0, 3)),       # normal need not be unit length
])
def test_plane_faces_its_normal_with_documented_sides(normal, size, extent):
    v, f = plane_mesh((1, 2, 3), normal, size)
    np.testing.assert_allclose(v.mean(axis=0), [1, 2, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0), extent, rtol=0, atol=1e-12)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    for tri in f:
        ng = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
        # Counter-clockwise seen from the normal side; area of each half is a*b/2.
        np.testing.assert_allclose(ng, n * size[0] * size[1], rtol=0, atol=1e-12)


def test_tilted_plane_is_a_rectangle_of_the_given_size():
    v, _ = plane_mesh((0, 0, 0), (1, 1, 0.5), (2, 5))
    sides = np.linalg.norm(np.diff(np.vstack([v, v[:1]]), axis=0), axis=1)
    np.testing.assert_allclose(sides, [2, 5, 2, 5], rtol=1e-12)
    np.testing.assert_allclose(np.dot(v[1] - v[0], v[3] - v[0]), 0, atol=1e-12)


def test_shape_sections_are_a_registry():
    assert {"spheres", "meshes", "planes"} <= set(SHAPES)
    for section in SHAPES.values():
        assert callable(section.build) and "material" not in section.keys


# ---- shipped scenes -----------------------------------------------------------------------
def test_six_spheres_scene_is_six_analytic_spheres_on_a_floor():
    scene, camera, settings = load_scene(SCENES / "six_spheres.toml")
    kinds = [g.kind for g in scene.geometries]
    assert kinds.count("sphere") == 6 and kinds.count("mesh") == 1
    materials = [type(g.material).__name__ for g in scene.geometries if g.kind == "sphere"]
    assert materials.count("Diffuse") >= 4
    assert scene.lights


def test_room_scene_loads_its_obj_and_has_every_material():
    scene, camera, settings = load_scene(SCENES / "room.toml")
    box = [g for g in scene.geometries if g.kind == "mesh" and len(g.faces) == 12]
    assert len(box) == 1                 # cube.obj: 6 quads -> 12 triangles
    assert {type(g.material).__name__ for g in scene.geometries} == {"Diffuse", "Mirror", "Glass"}
    # The box stands on the floor (y = 0): scale 1.4 in y about its centre, lifted by 0.7.
    np.testing.assert_allclose(box[0].vertices[:, 1].min(), 0.0, atol=1e-12)


# ---- errors: each names the file and the key path -----------------------------------------
ERRORS = [
    # (file text, key path in the message, fragment of what was expected)
    ("[camera\norigin = [0, 0, 1]\n", "invalid TOML", "line 1"),
    ("[[spheres]]\nradius = 'big'\n", "spheres[0].radius", "expected a positive number"),
    ("[[spheres]]\n[[spheres]]\n[[spheres]]\nradius = -1\n", "spheres[2].radius",
     "got -1 (integer)"),
    ("[[spheres]]\ncenter = [1, 2]\n", "spheres[0].center", "3 finite numbers"),
    ("[[spheres]]\ncenter = [1, 2, nan]\n", "spheres[0].center", "3 finite numbers"),
    ("[[spheres]]\ncolour = 'red'\n", "spheres[0].colour", "valid keys: center, radius, tessellate, smooth, material"),
    ("[sphere]\n", "sphere", "valid sections: render, camera, materials, lights, spheres"),
    ("[spheres]\nradius = 1\n", "spheres", "array of tables ([[spheres]]"),
    ("[render]\nwidth = 0\n", "render.width", "positive integer"),
    ("[render]\nheight = 2.5\n", "render.height", "positive integer"),
    ("[render]\nspp = 3\n", "render.spp", "square number"),
    ("[render]\nmax_depth = true\n", "render.max_depth", "integer in [0, 1000]"),
    ("[render]\nmax_depth = 9223372036854775807\n", "render.max_depth", "integer in [0, 1000]"),
    ("[render]\naccel = 'no such accelerator'\n", "render.accel", "valid: "),
    ("[render]\nprecision = 'float16'\n", "render.precision", "'float32', 'float64'"),
    ("[render]\nthreads = 2\n", "render.threads", "valid keys: width, height"),
    ("[camera]\nfov = 'wide'\n", "camera.fov", "a finite number"),
    ("[camera]\norigin = [0, 0, 0]\n", "camera", "target must differ from origin"),
    ("[camera]\nup = [0, 0, 1]\n", "camera", "up must not be parallel"),
    ("[materials.red]\ntype = 'metal'\n", "materials.red.type", "'diffuse', 'mirror', 'glass'"),
    ("[materials.red]\nreflectance = 0.5\n", "materials.red.reflectance",
     "valid keys: type, albedo"),
    ("[materials.red]\nalbedo = -0.5\n", "materials.red.albedo", "non-negative"),
    ("[materials.g]\ntype = 'glass'\nior = 0\n", "materials.g.ior", "positive number"),
    ("[materials]\nred = 1\n", "materials.red", "expected a table"),
    ("[[lights]]\nintensity = 3\n", "lights[0].position", "missing required key"),
    ("[[lights]]\nposition = [0, 1, 0]\nintensity = [1, -1, 1]\n", "lights[0].intensity",
     "non-negative"),
    ("[materials.red]\n[materials.blue]\n[[spheres]]\nmaterial = 'gold'\n",
     "spheres[0].material", "no material named 'gold'; defined: red, blue"),
    ("[[spheres]]\nmaterial = 'gold'\n", "spheres[0].material", "defined: none"),
    ("[[meshes]]\nsmooth = true\n", "meshes[0]", "needs file"),
    ("[[meshes]]\nvertices = [[0, 0, 0]]\n", "meshes[0].faces", "missing required key"),
    ("[[meshes]]\nvertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]\nfaces = [[0, 1, 3]]\n",
     "meshes[0].faces", "vertex index 3 out of range: 3 vertices"),
    ("[[meshes]]\nvertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]\nfaces = [[0, -1, 2]]\n",
     "meshes[0].faces", "vertex index -1 out of range"),
    ("[[meshes]]\nvertices = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]\nfaces = [[0, 1]]\n",
     "meshes[0].faces", "[i, j, k] triples"),
    ("[[meshes]]\nvertices = [[0, 0], [1, 0]]\nfaces = [[0, 1, 1]]\n",
     "meshes[0].vertices", "[x, y, z] triples"),
    ("[[meshes]]\nfile = 'missing.obj'\n", "meshes[0].file", "no such mesh file"),
    ("[[meshes]]\nfile = 'mesh.3ds'\n", "meshes[0].file", "valid: .obj, .ply, .stl"),
    ("[[meshes]]\nfile = 'm.obj'\nfaces = [[0, 1, 2]]\n", "meshes[0].faces", "not both"),
    ("[[meshes]]\nfile = 'm.obj'\nscale = 0\n", "meshes[0].scale", "positive number"),
    ("[[meshes]]\nfile = 'm.obj'\nrotate = { axis = [0, 0, 0], degrees = 10 }\n",
     "meshes[0].rotate.axis", "not all zero"),
    ("[[meshes]]\nfile = 'm.obj'\nrotate = { axis = [0, 0, 1] }\n",
     "meshes[0].rotate.degrees", "missing required key"),
    ("[[meshes]]\nfile = 'm.obj'\nrotate = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]\n",
     "meshes[0].rotate", "rotation matrix"),
    ("[[meshes]]\nfile = 'bad.obj'\n", "meshes[0].file", "bad.obj:3: vertex index 4 out of range"),
    ("[[planes]]\nnormal = [0, 0, 0]\n", "planes[0].normal", "not all zero"),
    ("[[planes]]\nsize = [1, 2, 3]\n", "planes[0].size", "2 of them"),
]


@pytest.mark.parametrize("text, key, expected", ERRORS, ids=[e[1] for e in ERRORS])
def test_error_names_file_key_and_expectation(tmp_path, text, key, expected):
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 4\n")
    path = write(tmp_path, text, "my_scene.toml")
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    message = str(info.value)
    assert isinstance(info.value, ValueError)
    assert message.startswith(f"{path}: "), message
    assert f": {key}" in message, message
    assert expected in message, message


def test_tracer_value_errors_keep_their_cause(tmp_path):
    path = write(tmp_path, "[camera]\ntarget = [0, 0, 5]\n")
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    assert info.value.key == "camera" and info.value.file == str(path)
    assert type(info.value.__cause__) is ValueError


def test_missing_scene_file_is_a_scene_file_error(tmp_path):
    with pytest.raises(SceneFileError, match=r"nope\.toml: no such scene file"):
        load_scene(tmp_path / "nope.toml")


# ---- OBJ ----------------------------------------------------------------------------------
def test_obj_polygons_are_fans_and_every_vertex_form_is_read(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text(textwrap.dedent("""\
        # a comment
        o thing
        v 0 0 0
        v 1 0 0
        v 1 1 0   # trailing comment
        v 0 1 0 1.0
        vt 0 0
        vn 0 0 1
        s off
        f 1 2 3 4
        f 1/1 2/1 3/1
        f 1//1 3//1 4//1
        f 1/1/1 2/1/1 4/1/1
        v 0.5 0.5 1
        f -1 -5 -4
        f -2 -3 -1
        """))
    vertices, faces = load_obj(path)
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                                             [0.5, 0.5, 1]])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3],
                                          [0, 1, 3], [4, 0, 1], [3, 2, 4]])
    assert faces.dtype.kind == "i"


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\nv 1 0 0\nf 0 1 2\n", ":3: vertex index 0"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", ":4: vertex index 7 out of range (the file has 3"),
    ("v 0 0 0\nf -2 1 1\n", ":2: relative index '-2' reaches before the first vertex"),
    ("v 0 0 x\n", ":1: expected 'v x y z'"),
    ("v 0 0\n", ":1: expected 'v x y z'"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", ":3: a face needs at least 3 vertices"),
    ("v 0 0 0\nf 1 a 1\n", ":2: bad vertex reference 'a'"),
])
def test_obj_errors_name_the_line(tmp_path, text, message):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_obj(path)
    assert str(info.value).startswith(str(path)) and message in str(info.value)


# ---- PLY ----------------------------------------------------------------------------------
QUAD_AND_TRIANGLE = (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 2]]),
                     [[0, 1, 2, 3], [0, 1, 4]])


def ply_header(fmt, n_vertices, n_faces, extra=""):
    return (f"ply\nformat {fmt} 1.0\ncomment made by a test\nelement vertex {n_vertices}\n"
            "property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
            f"element face {n_faces}\nproperty list uchar int vertex_indices\n"
            f"property float quality\n{extra}end_header\n").encode()


def binary_ply(endian, vertices, polygons):
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[endian]
    body = b"".join(struct.pack(endian + "fffB", *v, 7) for v in vertices)
    body += b"".join(struct.pack(f"{endian}B{len(p)}if", len(p), *p, 0.5) for p in polygons)
    # A trailing element the loader must read past.
    extra = "element edge 1\nproperty int vertex1\nproperty int vertex2\n"
    body += struct.pack(endian + "ii", 0, 1)
    return ply_header(fmt, len(vertices), len(polygons), extra) + body


def test_ply_ascii_mixed_polygons(tmp_path):
    vertices, polygons = QUAD_AND_TRIANGLE
    lines = [" ".join(f"{x:g}" for x in v) + " 7" for v in vertices]
    lines += [f"{len(p)} " + " ".join(map(str, p)) + " 0.5" for p in polygons]
    path = tmp_path / "m.ply"
    path.write_bytes(ply_header("ascii", 5, 2) + ("\n".join(lines) + "\n").encode())
    v, f = load_ply(path)
    np.testing.assert_array_equal(v, vertices)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])


@pytest.mark.parametrize("endian", ["<", ">"])
def test_ply_binary_mixed_polygons(tmp_path, endian):
    vertices, polygons = QUAD_AND_TRIANGLE
    path = tmp_path / "m.ply"
    path.write_bytes(binary_ply(endian, vertices, polygons))
    v, f = load_ply(path)
    np.testing.assert_array_equal(v, vertices)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])


def test_ply_binary_triangles_of_a_larger_mesh(tmp_path):
    # Every face a triangle: the loader's one-shot path. Checked against the written arrays.
    rng = np.random.default_rng(7)
    vertices = rng.random((200, 3)).astype(np.float32).astype(np.float64)
    faces = rng.integers(0, 200, size=(300, 3))
    path = tmp_path / "m.ply"
    path.write_bytes(binary_ply("<", vertices, faces.tolist()))
    v, f = load_ply(path)
    np.testing.assert_array_equal(v, vertices)
    np.testing.assert_array_equal(f, faces)


@pytest.mark.parametrize("corrupt, message", [
    (lambda b: b[:-20], "cannot read PLY element"),
    (lambda b: b.replace(b"element face 2", b"element face 3"), "cannot read PLY element"),
    (lambda b: b.replace(b"format binary_little_endian", b"format binary_middle_endian"),
     "bad PLY header line 2"),
    (lambda b: b.replace(b"property float x", b"property real x"), "bad PLY header line"),
    (lambda b: b"obj\n" + b, "not a PLY file"),
])
def test_ply_errors(tmp_path, corrupt, message):
    vertices, polygons = QUAD_AND_TRIANGLE
    path = tmp_path / "m.ply"
    path.write_bytes(corrupt(binary_ply("<", vertices, polygons)))
    with pytest.raises(ValueError, match=message):
        load_ply(path)


def test_ply_face_index_out_of_range_is_reported_from_the_scene_file(tmp_path):
    vertices, _ = QUAD_AND_TRIANGLE
    (tmp_path / "m.ply").write_bytes(binary_ply("<", vertices, [[0, 1, 5]]))
    path = write(tmp_path, "[[meshes]]\nfile = 'm.ply'\n")
    with pytest.raises(SceneFileError, match=r"meshes\[0\]\.file: .*m\.ply: PLY face vertex "
                                             r"index 5 out of range \(the file has 5 vertices"):
        load_scene(path)


def test_mesh_file_is_resolved_relative_to_the_scene_file(tmp_path, monkeypatch):
    (tmp_path / "meshes").mkdir()
    vertices, polygons = QUAD_AND_TRIANGLE
    (tmp_path / "meshes" / "m.ply").write_bytes(binary_ply("<", vertices, polygons))
    path = write(tmp_path, "[[meshes]]\nfile = 'meshes/m.ply'\ntranslate = [0, 0, 1]\n")
    monkeypatch.chdir(Path(__file__).parent)
    scene, _, _ = load_scene(path)
    v, f = scene.mesh(0)
    np.testing.assert_array_equal(v, vertices + [0, 0, 1])
    assert len(f) == 3
