"""The renderer traces camera rays in batches of 64 (tr_render.c): each sample must still land
in its own pixel, in every precision and with batches that split a pixel's samples."""
import numpy as np
import pytest

import tracer as tr


def _scene():
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0, tessellate=2000, material=tr.Diffuse((0.8, 0.5, 0.2)))
    s.add_mesh([[-4, -1, -4], [4, -1, -4], [4, -1, 4], [-4, -1, 4]], [[0, 2, 1], [0, 3, 2]],
               material=tr.Diffuse((0.3, 0.6, 0.9)))
    s.add_point_light((2.0, 4.0, 3.0), intensity=(30, 20, 10))
    return s


def _direct_light(s, cam, width, height, spp, precision):
    """The image of direct light only (max_depth 0), sample by sample from scene.intersect,
    spawn and occluded with the renderer's rules (DESIGN.md section 4)."""
    O, D = cam.rays(width, height, spp)
    O, D = np.broadcast_to(O.reshape(-1, 3), D.reshape(-1, 3).shape), D.reshape(-1, 3)
    h = s.intersect(O, D, precision=precision)
    light, intensity = s.lights[0]
    albedo = np.array([g.material.albedo for g in s.geometries])
    L = np.zeros((len(D), 3))
    hit = np.flatnonzero(h.geom_id >= 0)
    P = O[hit] + h.t[hit, None] * D[hit]
    ng = h.ng[hit] / np.linalg.norm(h.ng[hit], axis=1, keepdims=True)
    n = ng * np.sign(np.einsum("ij,ij->i", ng, -D[hit]))[:, None]       # towards the viewer
    to = light - P
    dist = np.linalg.norm(to, axis=1)
    cos = np.einsum("ij,ij->i", n, to / dist[:, None])
    lit = cos > 0
    so = s.spawn(O[hit][lit], D[hit][lit], to[lit], precision=precision)
    eps = np.finfo(np.float32 if precision == "float32" else np.float64).eps / 2
    blocked = s.occluded(so, light - so, tfar=1 - 16 * eps, precision=precision)
    rows = hit[lit][~blocked]
    k = (cos / (np.pi * dist ** 2))[lit][~blocked]
    L[rows] = albedo[h.geom_id[rows]] * intensity * k[:, None]
    return L.reshape(height, width, spp, 3).mean(axis=2)


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize("spp", [1, 9])
def test_each_sample_of_a_batch_lands_in_its_pixel(precision, spp):
    s, cam = _scene(), tr.Camera((0, 0.5, 4), (0, 0, 0), (0, 1, 0), 45)
    width, height = 23, 11          # 253 pixels: batches of 64 samples end mid-row (and mid-pixel at spp 9)
    stats = {}
    img = tr.render(s, cam, width, height, spp=spp, max_depth=0, precision=precision, stats=stats,
                    threads=2)
    assert stats["primary"] == width * height * spp
    want = _direct_light(s, cam, width, height, spp, precision)
    tol = 1e-4 if precision == "float32" else 1e-6       # the image is float32
    assert np.count_nonzero(want) > 0.3 * want.size
    np.testing.assert_allclose(img, want, rtol=tol, atol=tol)


def test_a_geometry_given_another_material_renders_with_it():
    """tr.render keeps the scene's material table between renders (tracer/render.py); a
    geometry whose material is replaced, a geometry added, or a light added must show."""
    s = _scene()
    cam = tr.Camera((0, 1, 6), (0, 0, 0), (0, 1, 0), 40)
    first = tr.render(s, cam, 24, 18, max_depth=0, progress=False)
    assert np.array_equal(first, tr.render(s, cam, 24, 18, max_depth=0, progress=False))
    s.geometries[0].material = tr.Diffuse((0.1, 0.9, 0.1))
    green = tr.render(s, cam, 24, 18, max_depth=0, progress=False)
    centre = green[9, 12]
    assert centre[1] > 2 * centre[0] and not np.array_equal(first, green)
    s.add_point_light((-3.0, 4.0, 3.0), intensity=(30, 30, 30))
    assert tr.render(s, cam, 24, 18, max_depth=0, progress=False).sum() > green.sum()
    s.add_sphere((0, 0, 2), 0.5, material=tr.Diffuse((0.9, 0.1, 0.1)))
    red = tr.render(s, cam, 24, 18, max_depth=0, progress=False)[9, 12]
    assert red[0] > 2 * red[1]
    import pickle
    assert "_material_table" not in pickle.loads(pickle.dumps(s)).__dict__


def test_a_camera_keeps_its_frame_read_only_through_pickle_and_copy():
    import copy
    import pickle
    cam = tr.Camera((1, 2, 6), (0, 0, 0), (0, 1, 0), 35)
    f, r, u = cam.frame()
    for other in (pickle.loads(pickle.dumps(cam)), copy.deepcopy(cam), copy.copy(cam)):
        assert other == cam and "_frame" not in other.__getstate__()
        for a, b in zip(other.frame(), (f, r, u)):
            assert np.array_equal(a, b) and not a.flags.writeable
