"""Numerical stability at the extremes (issue 7): one parametrised case per row of
results/stability.md (experiments/stability.py runs the same cases at full size, with Embree
and Mitsuba beside them, and docs/stability.md says what each means).

Each case judges the tracer against an exact or high-precision answer on the inputs it
actually computes with (the scene and rays rounded to its precision), in float32 and float64,
and must stay within the limit the row states (most are 0: no hole, no self-hit, no wrong
hit/miss outside the rounding band). The reference tests check that our float32 does not
trail Embree or Mitsuba on the rows where they apply.
"""
import numpy as np
import pytest

from experiments import stability

CASES = stability.cases()


def _param(case):
    marks = [pytest.mark.slow] if case.slow else []
    return pytest.param(case, id=case.name, marks=marks)


def _describe(row):
    rec = row.record()
    return (f"{row.case}: {row.measure}: float32 {row.f32!r}, float64 {row.f64!r}, limit "
            f"{rec['limit']}; ulps {row.ulps_f32!r} / {row.ulps_f64!r}; seed {stability.SEED}; "
            f"{row.note} {row.extra}")


@pytest.mark.parametrize("case", [_param(c) for c in CASES if not c.needs])
def test_case_within_its_limit(case):
    row = stability.run_case(case, quick=True)
    assert row.passed(), _describe(row)


# ---- the high-precision references themselves -------------------------------------------------
def test_exact_triangle_reference_on_a_known_hit():
    V = np.array([[1, 2, 3], [4, 2, 3.5], [1.5, 6, 2]], float)
    P = np.array([0.25, 0.35, 0.4]) @ V
    O = (P + np.array([0.3, -0.2, 5.0]))[None]
    t, bmin = stability.ref_triangle(O, P[None] - O, *V)
    assert t[0] == 1.0 and bmin[0] == pytest.approx(0.25, abs=1e-15)


def test_high_precision_sphere_reference_on_a_known_hit():
    t, g = stability.ref_sphere(np.array([[0, 0, 5.0]]), np.array([[0, 0, -2.0]]), (0, 0, 0), 1.0)
    assert t[0] == 2.0 and g[0] == -1.0


def test_kernel_rays_follow_the_tracers_normalisation():
    # t in the kernel's units (unit direction) times the API's direction length is the API's t
    import tracer as tr
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    O, D = np.array([[0.1, 0.2, 3.0]]), np.array([[1e-3, -2e-3, -7.0]])
    Ok, Dk, l = stability.kernel_rays(O, D, "float64")
    t, _ = stability.ref_sphere(Ok, Dk, (0, 0, 0), 1.0)
    h = s.intersect(O, D)
    assert stability.ulps(h.t * l, t, "float64")[0] <= 4


def test_winding_numbers_tell_inside_from_outside():
    V, F = stability.icosphere(2, 1.0)
    w = stability.winding_numbers(np.array([[0, 0, 0], [0.5, 0.1, 0], [2, 0, 0.0]]), V, F)
    np.testing.assert_allclose(w, [1, 1, 0], atol=1e-9)


# ---- against the references ---------------------------------------------------------------------
# At 1e7 float32's spacing is 1, the scene's size: images there are quantisation noise for
# every system, so those two rows are reported but not compared.
_NOISE = {"acne-1@1e+07", "image-1@1e+07"}


@pytest.mark.reference
@pytest.mark.parametrize("case", [_param(c) for c in CASES if c.embree])
def test_float32_does_not_trail_embree(case):
    pytest.importorskip("embreex")
    row = stability.run_case(case, quick=True, refs=("embree",))
    assert row.against(row.embree) != "trails", f"{_describe(row)}; Embree {row.embree!r}"


@pytest.mark.reference
@pytest.mark.parametrize("case", [c for c in CASES if c.mitsuba and c.name.startswith(("sphere", "tangent"))],
                         ids=lambda c: c.name)
def test_float32_spheres_do_not_trail_mitsuba(case):
    pytest.importorskip("mitsuba")
    row = stability.run_case(case, quick=True, refs=("mitsuba",))
    assert row.against(row.mitsuba) != "trails", f"{_describe(row)}; Mitsuba {row.mitsuba!r}"
    assert row.ulps_f32 <= max(row.ulps_mitsuba, 1.0), _describe(row)


@pytest.mark.slow
@pytest.mark.reference
@pytest.mark.parametrize("case", [c for c in CASES if c.mitsuba and not c.name.startswith(("sphere", "tangent"))
                                  and c.name not in _NOISE], ids=lambda c: c.name)
def test_images_do_not_trail_mitsuba(case):
    pytest.importorskip("mitsuba")
    row = stability.run_case(case, quick=True, refs=("mitsuba",))
    if case.needs == "mitsuba":          # Mitsuba is the row's reference: ours within the limit
        assert row.passed(), _describe(row)
    else:
        assert row.against(row.mitsuba) != "trails", f"{_describe(row)}; Mitsuba {row.mitsuba!r}"


# ---- issue 11.8: thin analytic superellipsoids are hit, or rejected with a range ------------------------
@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_thinnest_accepted_superellipsoid_is_hit_by_every_ray_aimed_at_it(precision):
    import tracer as tr
    rng = np.random.default_rng(3)
    n = 300
    xy = rng.uniform(-0.6, 0.6, (n, 2))                 # well inside the unit disc footprint
    O = np.column_stack([xy, np.full(n, 3.0)])
    s = tr.Scene()
    s.add_superellipsoid(radii=(1, 1, 1e-12), e1=1.0, e2=1.0)
    for accel in tr.accelerators():
        h = s.intersect(O, np.tile([0, 0, -1.0], (n, 1)), precision=precision, accel=accel)
        assert (h.geom_id == 0).all(), accel
        np.testing.assert_allclose(h.t, 3.0, rtol=1e-6)


@pytest.mark.parametrize("radii", [(1, 1, 1e-13), (1, 1e-20, 1), (1e-40, 1e-40, 1e-40), (1e31, 1e31, 1e31)])
def test_superellipsoid_radii_outside_the_solvers_range_are_rejected(radii):
    import tracer as tr
    s = tr.Scene()
    with pytest.raises(ValueError, match=r"radii of an analytic superellipsoid .*tessellate=N"):
        s.add_superellipsoid(radii=radii)
    if max(radii) <= 1:                                  # the mesh has no such limit, and is hit
        s.add_superellipsoid(radii=radii, tessellate=200)
        h = s.intersect([[0.1 * radii[0], 0.2 * radii[1], 3.0 * max(radii)]], [[0, 0, -1.0]])
        assert h.geom_id[0] == 0
