"""Mesh files (tracer.meshio): OBJ with a byte-order mark, PLY triangle strips, mixed polygons
(binary and ASCII, against a plain reference decoder), STL binary and ASCII, and clear errors
for files that are not meshes: only vertices, random bytes, a directory, /dev/zero, symlinks."""
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from tracer.meshio import (MESH_FILE_LIMIT, fan_triangulate, load_mesh, regular_file,
                           strips_to_triangles)

ROOT = Path(__file__).resolve().parents[1]
TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [1, 2, 0]], float)


def ply(fmt, vertices, element, rows, list_type="int", trailing_scalar=False):
    """A PLY file with `element` (face or tristrips) rows; optionally a float after each list."""
    endian = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}[fmt]
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(vertices)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement {element} {len(rows)}\n"
            f"property list uchar {list_type} vertex_indices\n"
            + ("property float quality\n" if trailing_scalar else "") + "end_header\n").encode()
    code = {"int": "i", "uint": "I"}[list_type]
    if endian is None:
        body = "".join(" ".join(repr(float(x)) for x in v) + "\n" for v in vertices)
        body += "".join(f"{len(r)} " + " ".join(map(str, r)) + (" 0.5" if trailing_scalar else "")
                        + "\n" for r in rows)
        return head + body.encode()
    body = b"".join(struct.pack(endian + "fff", *v) for v in vertices)
    for r in rows:
        body += struct.pack(f"{endian}B{len(r)}{code}", len(r), *r)
        if trailing_scalar:
            body += struct.pack(endian + "f", 0.5)
    return head + body


def test_load_mesh_is_public_and_returns_arrays(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    V, F = tr.load_mesh(tmp_path / "t.obj")
    assert V.shape == (3, 3) and V.dtype == np.float64
    np.testing.assert_array_equal(F, [[0, 1, 2]])
    assert F.dtype == np.int64


def test_obj_with_a_byte_order_mark_keeps_its_first_vertex(tmp_path):
    path = tmp_path / "bom.obj"
    path.write_bytes(b"\xef\xbb\xbfv 5 6 7\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    V, F = load_mesh(path)
    np.testing.assert_array_equal(V[0], [5, 6, 7])
    assert len(V) == 3 and len(F) == 1


OBJ_FORMS = {
    "plain": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n",
    "refs": "o quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
            "f 1/1/1 2/1/1 3/1/1 4/1/1\nf 1//1 3//1 4//1\nf 4/1 3/1 2/1",
    "comments and tabs": "# made by hand\nv\t0 0 0\nv 1 0 0 # x\nv 1 1 0\nf 1 2 3\n",
    "relative": "v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\nv 0 1 0\nf -4 -2 -1\n",
    "w coordinate": "v 0 0 0 1\nv 1 0 0 1\nv 1 1 0 1\nf 1 2 3\n",
}


@pytest.mark.parametrize("form", OBJ_FORMS)
def test_obj_block_reader_equals_the_line_reader(tmp_path, monkeypatch, form):
    """The numpy block reader and the line reader give the same mesh, whichever of them takes
    the file, also when blocks end mid-file (blocks of 16 characters)."""
    from tracer import meshio
    path = tmp_path / "m.obj"
    path.write_text(OBJ_FORMS[form])
    V, F = meshio._obj_by_lines(path)
    for block in (meshio.OBJ_BLOCK_CHARS, 16):
        monkeypatch.setattr(meshio, "OBJ_BLOCK_CHARS", block)
        V2, F2 = load_mesh(path)
        assert np.array_equal(V, V2) and np.array_equal(F, F2)
    taken = meshio._obj_by_blocks(path) is not None
    assert taken == (form in ("plain", "refs"))


def test_ascii_stl_blocks_equal_lines_and_errors_name_the_line(tmp_path, monkeypatch):
    from tracer import meshio
    facet = "facet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex {} 1 0\n" \
            " endloop\nendfacet\n"
    path = tmp_path / "m.stl"
    path.write_text("solid t\n" + facet.format(1) + facet.format(2) + "endsolid t\n")
    with open(path, "rb") as f:
        lines = meshio._stl_ascii_by_lines(f, path)
    for block in (meshio.OBJ_BLOCK_CHARS, 16):
        monkeypatch.setattr(meshio, "OBJ_BLOCK_CHARS", block)
        with open(path, "rb") as f:
            assert np.array_equal(meshio._stl_ascii_by_blocks(f), lines)
    path.write_text("solid t\n" + facet.format(1) + facet.format("x") + "endsolid t\n")
    with pytest.raises(ValueError, match=r"m.stl:13: expected 'vertex x y z', got 'vertex x 1 0'"):
        load_mesh(path)


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 4\n", r"m.obj:4: vertex index 4 out of range"),
    ("v 0 0 0\nv 1 0 0\nv 1 x 0\nf 1 2 3\n", r"m.obj:3: expected 'v x y z'"),
    ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2\n", r"m.obj:4: a face needs at least 3 vertices"),
    ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 0 1 2\n", r"m.obj:4: vertex index 0"),
    ("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3/\nf 1 a 3\n", r"m.obj:5: bad vertex reference 'a'"),
])
def test_obj_errors_name_the_line(tmp_path, text, message):
    path = tmp_path / "m.obj"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_mesh(path)


def test_strips_alternate_winding_restart_and_drop_degenerate_joins():
    # Strip 0 1 2 3 4, restart, strip 5 6 7 with a repeated vertex (a join).
    tris = strips_to_triangles(np.array([0, 1, 2, 3, 4, -1, 5, 6, 6, 7]))
    np.testing.assert_array_equal(tris, [[0, 1, 2], [2, 1, 3], [2, 3, 4]])
    # Every triangle of a strip has the first one's orientation.
    V = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0]], float)
    strip = strips_to_triangles(np.arange(5))
    normals = np.cross(V[strip[:, 1]] - V[strip[:, 0]], V[strip[:, 2]] - V[strip[:, 0]])
    assert np.all(normals[:, 2] == normals[0, 2]) and normals[0, 2] != 0


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_tristrips_become_triangles(tmp_path, fmt):
    # Two rows: a strip with a restart inside it, and a second strip of its own.
    path = tmp_path / "strips.ply"
    path.write_bytes(ply(fmt, TRI, "tristrips", [[0, 1, 2, 3, -1, 2, 3, 4], [3, 4, 5]]))
    V, F = load_mesh(path)
    np.testing.assert_array_equal(F, [[0, 1, 2], [2, 1, 3], [2, 3, 4], [3, 4, 5]])


def test_ply_tristrips_restart_written_unsigned(tmp_path):
    path = tmp_path / "strips.ply"
    path.write_bytes(ply("binary_little_endian", TRI, "tristrips",
                         [[0, 1, 2, 0xFFFFFFFF, 3, 4, 5]], list_type="uint"))
    np.testing.assert_array_equal(load_mesh(path)[1], [[0, 1, 2], [3, 4, 5]])


def reference_fan(rows):
    return np.array([(r[0], r[k], r[k + 1]) for r in rows for k in range(1, len(r) - 1)])


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("trailing", [False, True])
def test_ply_mixed_polygon_sizes_match_a_plain_decoder(tmp_path, fmt, trailing):
    rng = np.random.default_rng(3)
    V = rng.random((50, 3)).astype(np.float32).astype(float)
    rows = [list(rng.integers(0, 50, size=int(k))) for k in rng.integers(3, 7, size=400)]
    path = tmp_path / "mixed.ply"
    path.write_bytes(ply(fmt, V, "face", rows, trailing_scalar=trailing))
    v, f = load_mesh(path)
    np.testing.assert_array_equal(v, V)
    np.testing.assert_array_equal(f, reference_fan(rows))


def test_ascii_ply_is_read_in_blocks(tmp_path, monkeypatch):
    import tracer.meshio as meshio
    monkeypatch.setattr(meshio, "ASCII_BLOCK_LINES", 7)       # many blocks, a partial last one
    rows = [[i % 6, (i + 1) % 6, (i + 2) % 6, (i + 3) % 6][: 3 + i % 2] for i in range(30)]
    path = tmp_path / "a.ply"
    path.write_bytes(ply("ascii", TRI, "face", rows))
    np.testing.assert_array_equal(load_mesh(path)[1], reference_fan(rows))


def stl_binary(tris, header=b"solid but binary"):
    body = b"".join(struct.pack("<3f9fH", 0, 0, 1, *np.ravel(t), 0) for t in tris)
    return header.ljust(80, b" ") + struct.pack("<I", len(tris)) + body


def test_stl_binary_and_ascii_merge_shared_vertices(tmp_path):
    tris = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]], float)
    (tmp_path / "b.stl").write_bytes(stl_binary(tris))
    text = "solid x\n" + "".join("facet normal 0 0 1\nouter loop\n" + "".join(
        f"vertex {a} {b} {c}\n" for a, b, c in t) + "endloop\nendfacet\n" for t in tris)
    (tmp_path / "a.stl").write_text(text + "endsolid x\n")
    for name in ("a.stl", "b.stl"):
        V, F = load_mesh(tmp_path / name)
        assert len(V) == 4 and len(F) == 2
        np.testing.assert_array_equal(V[F], tris)


@pytest.mark.parametrize("name, data, message", [
    ("only_v.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "3 vertices ('v' lines) but no faces"),
    ("random.obj", bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8)),
     "not an OBJ file (binary data"),
    ("text.obj", b"hello\nworld\n", "not a mesh: no 'v' lines and no faces"),
    ("empty.ply", ply("ascii", TRI, "face", []), "the mesh has no faces (6 vertices)"),
    ("frac.ply", ply("ascii", TRI, "face", [[0, 1, 2]]).replace(b"3 0 1 2\n", b"3 0 1 2.5\n"),
     "list 'vertex_indices' holds a non-integer value"),
    ("bad.stl", b"hello", "not an STL file"),
    ("empty.stl", stl_binary([]), "the mesh has no faces"),
])
def test_files_that_are_not_meshes_are_errors(tmp_path, name, data, message):
    (tmp_path / name).write_bytes(data)
    with pytest.raises(ValueError, match=str(tmp_path / name).replace(".", r"\.")) as info:
        load_mesh(tmp_path / name)
    assert message in str(info.value)


def test_special_files_and_links_are_rejected(tmp_path):
    (tmp_path / "dir.obj").mkdir()
    (tmp_path / "zero.obj").symlink_to("/dev/zero")
    (tmp_path / "passwd.obj").symlink_to("/etc/passwd")
    (tmp_path / "loop.obj").symlink_to(tmp_path / "loop.obj")
    with pytest.raises(ValueError, match="a directory, not a mesh file"):
        load_mesh(tmp_path / "dir.obj")
    with pytest.raises(ValueError, match=r"a device or other special file \(a link to /dev/zero"):
        load_mesh(tmp_path / "zero.obj")
    with pytest.raises(ValueError, match="passwd.obj: not a mesh"):
        load_mesh(tmp_path / "passwd.obj")
    with pytest.raises(ValueError, match="cannot open the mesh file"):
        load_mesh(tmp_path / "loop.obj")
    with pytest.raises(ValueError, match="no such mesh file"):
        load_mesh(tmp_path / "missing.obj")


def test_size_limit(tmp_path):
    (tmp_path / "big.obj").write_bytes(b"#" * 100)
    with pytest.raises(ValueError, match="has 100 bytes, more than the limit of"):
        regular_file(tmp_path / "big.obj", "mesh file", 99)
    assert MESH_FILE_LIMIT == 4 << 30


def test_fan_triangulate_of_nothing_is_empty():
    assert fan_triangulate([]).shape == (0, 3)


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tracer.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("make", ["devzero", "link", "directory"])
def test_cli_refuses_special_scene_files(tmp_path, make):
    path = tmp_path / "s.toml"
    if make == "devzero":
        path = Path("/dev/zero")
    elif make == "link":
        path.symlink_to("/dev/zero")
    else:
        path.mkdir()
    r = run_cli("render", path, "-o", tmp_path / "o.png", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "not a scene file" in r.stderr and "Traceback" not in r.stderr


def test_cli_refuses_a_mesh_link_to_dev_zero(tmp_path):
    (tmp_path / "m.obj").symlink_to("/dev/zero")
    (tmp_path / "s.toml").write_text("[[meshes]]\nfile = 'm.obj'\n")
    r = run_cli("render", tmp_path / "s.toml", "-o", tmp_path / "o.png", cwd=tmp_path)
    assert r.returncode == 2 and "meshes[0].file" in r.stderr and "not a mesh file" in r.stderr


def test_toml_byte_order_mark_and_deep_nesting(tmp_path):
    from tracer.sceneio import SceneFileError, load_scene
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[render]\nwidth = 17\n")
    assert load_scene(path)[2]["width"] == 17
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 50000 + "]" * 50000 + "\n")
    with pytest.raises(SceneFileError, match="nested too deeply"):
        load_scene(deep)
    r = run_cli("render", deep, cwd=tmp_path)
    assert r.returncode == 2 and "nested too deeply" in r.stderr, r.stderr


def test_an_inline_empty_mesh_is_an_error(tmp_path):
    from tracer.sceneio import SceneFileError, load_scene
    (tmp_path / "s.toml").write_text("[[meshes]]\nvertices = [[0, 0, 0]]\nfaces = []\n")
    with pytest.raises(SceneFileError, match=r"meshes\[0\]\.faces: an empty mesh"):
        load_scene(tmp_path / "s.toml")
