"""reference.compare on cases whose answer is known: it must pass what agrees and catch what
does not (a metric that never fails proves nothing)."""
import struct
import zlib

import numpy as np
import pytest

import tracer as tr
from reference import compare

pytestmark = pytest.mark.reference


@pytest.fixture(scope="module", autouse=True)
def colour_science():
    pytest.importorskip("colour")


def _img(rng, h=24, w=32):
    return rng.uniform(0.02, 0.9, (h, w, 3)).astype(np.float32)


# ---- images -------------------------------------------------------------------------------------
def test_identical_images_agree_exactly():
    a = _img(np.random.default_rng(1))
    m = compare.images(a, a.copy())
    assert m["de2000_mean"] == 0 and m["de2000_p99"] == 0 and m["max_abs"] == 0
    assert m["n_over"] == 0 and m["rel_max"] == 0 and m["n_pixels"] == a.shape[0] * a.shape[1]


def test_five_percent_brighter_is_seen():
    # The notes measured x1.05 at mean 0.46, p99 1.09 on a rendered image (with dark pixels);
    # on uniform random colours it is about 1.1. Either way far above check's 0.1 tolerance,
    # and relative errors are exactly 5%.
    a = _img(np.random.default_rng(2))
    m = compare.images(a * np.float32(1.05), a)
    assert 0.3 < m["de2000_mean"] < 2.0 and m["de2000_p99"] > 1.0, m
    np.testing.assert_allclose(m["rel_max"], 0.05, rtol=1e-5)
    np.testing.assert_allclose(m["max_abs"], 0.05 * a.max(), rtol=1e-5)


def test_one_wrong_pixel_is_counted_and_located():
    a = _img(np.random.default_rng(3))
    b = a.copy()
    b[5, 7] = [0.9, 0.0, 0.0]
    a[5, 7] = [0.0, 0.0, 0.9]
    m = compare.images(a, b)
    assert m["n_over"] == 1 and m["worst_pixel"] == (5, 7)
    assert m["de2000_max"] > 30            # red against blue
    # the mean over 768 pixels stays small; p99 (8 pixels) does not see one pixel
    assert m["de2000_mean"] < 0.2 and m["de2000_p99"] == 0


def test_hdr_values_count_in_abs_and_rel_errors_but_not_in_de2000():
    a = np.full((4, 4, 3), 2.0, np.float32)
    b = np.full((4, 4, 3), 3.0, np.float32)
    m = compare.images(a, b)
    assert m["de2000_max"] == 0                       # both clip to white
    assert m["max_abs"] == 1.0
    np.testing.assert_allclose(m["rel_max"], 1 / 3)


def test_image_errors_name_the_problem():
    a = np.zeros((4, 4, 3), np.float32)
    with pytest.raises(ValueError, match="shape"):
        compare.images(a, np.zeros((4, 5, 3)))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        compare.images(np.zeros((4, 4)), np.zeros((4, 4)))
    b = a.copy()
    b[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf .*\(1, 2\)"):
        compare.images(a, b)


def _read_png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        n, = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        crc, = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        assert crc == zlib.crc32(tag + body), tag
        if tag == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    w, h = header[:2]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0)
    return raw[:, 1:].reshape(h, w, 3)


def test_diff_image_is_a_png_with_three_panels(tmp_path):
    rng = np.random.default_rng(4)
    a = _img(rng, 12, 16)
    b = a.copy()
    b[3, 4] = 0.0
    path = compare.diff_image(a, b, tmp_path / "d.png", zoom=2)
    label = compare.label_strip("TRACER", 32).shape[0]       # each panel's label above it
    px = _read_png(path)
    assert px.shape == (label + 24, 2 * (3 * 16 + 4), 3)
    px = px[label:]
    heat = px[:, 2 * (2 * 16 + 4):]            # third panel, 2x zoom
    assert heat[6, 8].sum() > 300 and heat[0, 0].sum() == 0       # bright where they differ
    np.testing.assert_array_equal(px[:, :32], np.repeat(np.repeat(compare.srgb8(a), 2, 0), 2, 1))


def test_srgb8_encoding():
    x = np.array([[[0.0, 0.0031308, 0.5], [1.0, 2.0, -1.0]]])
    np.testing.assert_array_equal(compare.srgb8(x), [[[0, 10, 188], [255, 255, 0]]])


# ---- hits ---------------------------------------------------------------------------------------
class H:
    """A minimal hits record."""

    def __init__(self, t, geom, prim, u=None, v=None, ng=None):
        n = len(t)
        self.t = np.asarray(t, float)
        self.geom_id = np.asarray(geom, np.int32)
        self.prim_id = np.asarray(prim, np.int32)
        self.u = np.zeros(n) if u is None else np.asarray(u, float)
        self.v = np.zeros(n) if v is None else np.asarray(v, float)
        self.ng = np.tile([0.0, 0.0, 1.0], (n, 1)) if ng is None else np.asarray(ng, float)


def quad_scene():
    """Unit square at z = 0 split along its diagonal: prim 0 below it, prim 1 above it."""
    scene = tr.Scene()
    scene.add_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    return scene


def octahedron_scene():
    V = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    F = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    scene = tr.Scene()
    scene.add_mesh(V, F)
    return scene


DOWN = [0.0, 0.0, -1.0]


def test_identical_hits_are_ok():
    O, D = np.array([[0.7, 0.2, 1.0], [5, 5, 1]]), np.array([DOWN, DOWN])
    h = H([1.0, np.inf], [0, -1], [0, -1])
    rep = compare.hits(h, h, O, D, scene=quad_scene())
    assert rep["ok"] and rep["hit_miss"] == rep["prim"] == 0 and rep["t_err_max"] == 0


def test_shared_edge_is_a_tie_but_a_wrong_triangle_is_not():
    scene = quad_scene()
    O = np.array([[0.5, 0.5, 1.0], [0.8, 0.1, 1.0]])     # on the diagonal; inside prim 0
    D = np.array([DOWN, DOWN])
    ref = H([1.0, 1.0], [0, 0], [0, 0])
    ours = H([1.0, 1.0], [0, 0], [1, 1])
    rep = compare.hits(ours, ref, O, D, scene=scene)
    assert rep["prim_ties"] == 1 and rep["prim"] == 1 and rep["examples"]["prim"] == [1]
    assert not rep["ok"]


def test_open_border_is_a_tie_and_a_missed_interior_is_not():
    scene = quad_scene()
    O = np.array([[1.0, 0.5, 1.0], [0.8, 0.1, 1.0]])      # on the square's border; inside
    D = np.array([DOWN, DOWN])
    ref = H([1.0, 1.0], [0, 0], [0, 0])
    ours = H([np.inf, np.inf], [-1, -1], [-1, -1])
    rep = compare.hits(ours, ref, O, D, scene=scene)
    assert rep["hit_miss_ties"] == 1 and rep["hit_miss"] == 1 and rep["examples"]["hit_miss"] == [1]


def test_crack_through_a_closed_surface_is_caught_and_blamed_right():
    scene = octahedron_scene()
    # Straight down the z axis through the top vertex, and through the middle of edge 0-4;
    # all faces around them face the ray: the ray crosses the surface, a miss is a crack.
    O = np.array([[0.0, 0.0, 3.0], [0.5, 0.0, 3.0]])
    D = np.array([DOWN, DOWN])
    hit = H([2.0, 2.5], [0, 0], [0, 3], ng=np.tile([1.0, 1.0, 1.0], (2, 1)))
    miss = H([np.inf, np.inf], [-1, -1], [-1, -1])
    rep = compare.hits(miss, hit, O, D, scene=scene)            # we missed: our crack
    assert rep["cracks"] == 2 and rep["hit_miss"] == 2 and not rep["ok"]
    rep = compare.hits(hit, miss, O, D, scene=scene)            # the reference missed
    assert rep["ref_cracks"] == 2 and rep["hit_miss"] == 0 and rep["ok"]


def test_silhouette_graze_is_a_tie():
    scene = octahedron_scene()
    # Along the x axis' tangent at vertex (0, 0, 1): touches the octahedron at that vertex only.
    O = np.array([[-3.0, 0.0, 1.0]])
    D = np.array([[1.0, 0.0, 0.0]])
    hit = H([3.0], [0], [0], ng=[[1.0, 1.0, 1.0]])
    miss = H([np.inf], [-1], [-1])
    rep = compare.hits(miss, hit, O, D, scene=scene)
    assert rep["hit_miss"] == 0 and rep["hit_miss_ties"] == 1


def test_nearer_surface_skipped_is_a_prim_error():
    scene = tr.Scene()
    T = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    scene.add_mesh(T, [[0, 1, 2]])
    scene.add_mesh(T + [0, 0, -1], [[0, 1, 2]])
    O, D = np.array([[0.2, 0.3, 1.0]]), np.array([DOWN])
    rep = compare.hits(H([2.0], [1], [0]), H([1.0], [0], [0]), O, D, scene=scene)
    assert rep["prim"] == 1 and not rep["ok"]


def test_t_error_is_judged_across_the_surface():
    scene = quad_scene()
    O = np.array([[0.8, 0.1, 1.0]] * 3)
    D = np.array([DOWN] * 3)
    ref = H([1.0] * 3, [0] * 3, [0] * 3)
    ours = H([1.0 + 1e-7, 1.0 + 5e-6, 1.0 - 1e-3], [0] * 3, [0] * 3)
    rep = compare.hits(ours, ref, O, D, scene=scene)
    # scale = max(|O|, |P|, t|D|) = 1: errors 1e-7 (ok), 5e-6 and 1e-3 (over 2e-6)
    assert rep["n_t_over"] == 2 and rep["examples"]["t"] == [2, 1]
    np.testing.assert_allclose(rep["t_err_max"], 1e-3, rtol=1e-9)


def test_hit_at_tfar_is_a_tie():
    scene = quad_scene()
    O, D = np.array([[0.8, 0.1, 1.0]]), np.array([DOWN])
    rep = compare.hits(H([np.inf], [-1], [-1]), H([1.0], [0], [0]), O, D, scene=scene, tfar=1.0)
    assert rep["hit_miss"] == 0 and rep["hit_miss_ties"] == 1


def test_sphere_graze_is_a_tie_and_a_sphere_miss_is_not():
    scene = tr.Scene()
    scene.add_sphere((0, 0, 0), 1.0)
    O = np.array([[-3.0, 1.0, 0.0], [-3.0, 0.2, 0.0]])       # tangent; through the middle
    D = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    hit = H([3.0, 3 - np.sqrt(0.96)], [0, 0], [0, 0], ng=[[0, 1.0, 0], [-1.0, 0, 0]])
    miss = H([np.inf] * 2, [-1] * 2, [-1] * 2)
    rep = compare.hits(miss, hit, O, D, scene=scene)
    assert rep["hit_miss_ties"] == 1 and rep["hit_miss"] == 1 and rep["examples"]["hit_miss"] == [1]


def test_length_mismatch_is_an_error():
    h = H([1.0], [0], [0])
    with pytest.raises(ValueError, match="2 rays"):
        compare.hits(h, h, np.zeros((2, 3)), np.ones((2, 3)))


# ---- the suite's own rule: in CI a skipped reference test is a failure -----------------------
def test_ci_turns_reference_skips_into_failures(tmp_path):
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    reference: r\n")
    (tmp_path / "test_reference_x.py").write_text(
        "import pytest\n"
        "@pytest.mark.reference\n"
        "def test_a():\n    pytest.skip('no embreex')\n"
        "def test_b():\n    pytest.skip('not a reference test')\n")
    (tmp_path / "test_reference_mod.py").write_text(
        "import pytest\npytest.importorskip('no_such_module_xyz')\n")

    def run(ci, name):
        env = {k: v for k, v in os.environ.items() if k != "CI"}
        if ci is not None:
            env["CI"] = ci
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               str(tmp_path / name)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=120)
    for name in ("test_reference_x.py", "test_reference_mod.py"):
        local = run(None, name)
        assert local.returncode in (0, 5), local.stdout     # 5: nothing ran (all skipped)
        assert "skipped" in local.stdout and "failed" not in local.stdout, local.stdout
    ci = run("true", "test_reference_x.py")
    assert ci.returncode == 1, ci.stdout
    assert "skipped in CI" in ci.stdout and "1 failed" in ci.stdout and "1 skipped" in ci.stdout
    ci = run("1", "test_reference_mod.py")          # a module-level importorskip
    assert ci.returncode != 0 and "skipped in CI" in ci.stdout, ci.stdout


def test_missing_reference_packages_are_named(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    code = (
        "import sys\n"
        "sys.modules['embreex'] = None; sys.modules['mitsuba'] = None\n"
        "import tracer as tr\n"
        "from reference import MissingReference, embree, mitsuba\n"
        "s = tr.Scene(); s.add_sphere((0, 0, 0), 1.0)\n"
        "for fn in (lambda: embree.EmbreeScene(s), lambda: mitsuba.variant()):\n"
        "    try:\n        fn()\n"
        "    except MissingReference as exc:\n        print('MISSING', exc)\n")
    import os
    env = dict(os.environ, REFERENCE_MITSUBA_VARIANT="scalar_rgb")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1], env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = [x for x in proc.stdout.splitlines() if x.startswith("MISSING")]
    assert len(lines) == 2 and "'embreex'" in lines[0] and "'mitsuba'" in lines[1], proc.stdout
    assert all("pip install '.[reference]'" in x for x in lines)
