/* tr_triangle.c -- watertight ray-triangle intersection.
 *
 * Woop, Benthin, Wald, "Watertight Ray/Triangle Intersection", JCGT 2(1), 2013; the same
 * steps as pbrt-v3's Triangle::Intersect. The ray is permuted so that its largest direction
 * component is z and sheared so that it points along +z; the triangle is then tested in 2-D
 * with edge functions that neighbouring triangles evaluate from the same vertex data, so a
 * ray through a shared edge or vertex hits at least one of them. Both sides are hit (no
 * culling); u, v follow Embree: P = (1-u-v) v0 + u v1 + v v2.
 */

/* Per-ray set-up of the permutation and shear (called once per ray, after ray_slab_setup:
 * Sz = 1 / d[kz] is its inv[kz], the same division, so it is not done twice). */
static inline void triangle_ray_setup(tr_ray *r) {
    real ax = fabs(r->d[0]), ay = fabs(r->d[1]), az = fabs(r->d[2]);
    int kz = (ax > ay) ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    int kx = (kz + 1) % 3, ky = (kx + 1) % 3;
    if (r->d[kz] < 0) { int s = kx; kx = ky; ky = s; }   /* keep the winding */
    r->kx = kx; r->ky = ky; r->kz = kz;
    r->Sx = r->d[kx] / r->d[kz];
    r->Sy = r->d[ky] / r->d[kz];
    r->Sz = r->inv[kz];
}

static int triangle_intersect_scaled(const real *v, const tr_ray *r, tr_hit *h, int32_t prim);

/* |x| where products keep all their bits: from TRIANGLE_TINY (the smallest normal number over
 * the unit roundoff) to REAL_MAX. 0, NaN and inf are outside. */
#define TRIANGLE_TINY ((real)(TR_PRECISION == 32 ? 0x1p-102 : 0x1p-969))
static inline int triangle_in_range(real x) { return fabs(x) >= TRIANGLE_TINY && fabs(x) <= REAL_MAX; }

/* The sheared vertices' edge functions U, V, W (Woop, Benthin & Wald 2013), A, B, C being the
 * vertices relative to the ray origin; 0 when their signs differ (the ray misses). */
static inline int triangle_edges(const real *A, const real *B, const real *C, const tr_ray *r,
                                 real *U, real *V, real *W) {
    const int kx = r->kx, ky = r->ky, kz = r->kz;
    const real Ax = A[kx] - r->Sx * A[kz], Ay = A[ky] - r->Sy * A[kz];
    const real Bx = B[kx] - r->Sx * B[kz], By = B[ky] - r->Sy * B[kz];
    const real Cx = C[kx] - r->Sx * C[kz], Cy = C[ky] - r->Sy * C[kz];
    *U = Cx * By - Cy * Bx;
    *V = Ax * Cy - Ay * Cx;
    *W = Bx * Ay - By * Ax;
#if TR_PRECISION == 32
    /* An edge function of exactly 0 may be a rounding artefact: redo it in double. */
    if (*U == 0 || *V == 0 || *W == 0) {
        *U = (real)((double)Cx * By - (double)Cy * Bx);
        *V = (real)((double)Ax * Cy - (double)Ay * Cx);
        *W = (real)((double)Bx * Ay - (double)By * Ax);
    }
#endif
    /* Bitwise, not short-circuit: the signs are data, and six dependent branches on them
     * mispredict by the scene (a closed mesh's far faces) where one branch on the result does not. */
    const int neg = (*U < 0) | (*V < 0) | (*W < 0), pos = (*U > 0) | (*V > 0) | (*W > 0);
    return !(neg & pos);
}

TR_HOT int triangle_intersect(const real *v, const tr_ray *r, tr_hit *h, int32_t prim) {
    const int kz = r->kz;
    /* Translate the vertices to the ray origin, then permute and shear them. */
    real A[3], B[3], C[3];
    sub3(A, v, r->o); sub3(B, v + 3, r->o); sub3(C, v + 6, r->o);
    real U, V, W;
    if (!triangle_edges(A, B, C, r, &U, &V, &W)) return 0;
    const real det = U + V + W;
    /* The edge functions grow as the square of the vertices' distance to the ray origin, T as
     * the cube: past ~5e12 (float) or ~5e102 (double) they overflow, and at small scales they
     * lose bits to underflow (T from ~1e-11 in float). Out of range, the test is redone
     * scaled; det = 0 there means the ray lies in the triangle's plane, or the triangle is
     * degenerate: no hit. */
    const real Az = r->Sz * A[kz], Bz = r->Sz * B[kz], Cz = r->Sz * C[kz];
    const real T = U * Az + V * Bz + W * Cz;
    if (!triangle_in_range(det) || !triangle_in_range(T)) return triangle_intersect_scaled(v, r, h, prim);
    const real inv = 1 / det;
    const real t = T * inv;
    if (!hit_accept(h, r, t)) return 0;
    h->t = t; h->u = V * inv; h->v = W * inv; h->prim = prim;
    return 1;
}

/* The same test on the vertices relative to the origin divided by a power of two 2^e near
 * their largest component (exact), for triangles whose det or T overflowed or lost bits to
 * underflow (issue 11.7). Scaling by 2^-e multiplies every edge function by 2^-2e exactly, so
 * the signs, and with them the watertightness on edges shared with unscaled neighbours, are
 * unchanged; t comes back multiplied by 2^e. Needs |v_k - o_k| <= REAL_MAX / 4
 * (docs/stability.md, "Limits"). */
static int triangle_intersect_scaled(const real *v, const tr_ray *r, tr_hit *h, int32_t prim) {
    const int kz = r->kz;
    real A[3], B[3], C[3];
    sub3(A, v, r->o); sub3(B, v + 3, r->o); sub3(C, v + 6, r->o);
    const real m = rmax(max_abs3(A), rmax(max_abs3(B), max_abs3(C)));
    if (!(m > 0 && m <= REAL_MAX)) return 0;
    const int e = pow2_exponent(m);
    for (int k = 0; k < 3; k++) { A[k] = pow2_scale(A[k], -e); B[k] = pow2_scale(B[k], -e); C[k] = pow2_scale(C[k], -e); }
    real U, V, W;
    if (!triangle_edges(A, B, C, r, &U, &V, &W)) return 0;
    const real det = U + V + W;
    if (det == 0) return 0;
    const real T = U * (r->Sz * A[kz]) + V * (r->Sz * B[kz]) + W * (r->Sz * C[kz]);
    const real inv = 1 / det;
    const real t = pow2_scale(T * inv, e);
    if (!hit_accept(h, r, t)) return 0;
    h->t = t; h->u = V * inv; h->v = W * inv; h->prim = prim;
    return 1;
}

/* The t that a closest-hit query reports for a triangle hit (tr_query.c). In float the edge
 * functions decide hit or miss and the nearest candidate (watertight, in float as Embree), and
 * the winner's t is then recomputed from the plane through the vertices, n . (v0 - o) / n . d
 * with n = cross(v1 - v0, v2 - v0), in double, where the differences and products of floats
 * are exact: within an ulp of the exact t. The interpolated depth T / det carries the float
 * edge functions' relative error times the vertices' depth span (3e4 ulps for a sliver of
 * aspect 1e6) and grows as 1 / angle for grazing rays (2e6 ulps at 1e-7 rad);
 * tests/test_stability.py, "sliver" and "near-parallel". Once per ray, not per candidate
 * (in the traversal that cost 20 % of float32 closest-hit time). In double, T / det is kept: a
 * plane form in double is no better there, its n . d cancels for grazing rays. */
static inline real triangle_refine_t(const real *v, const tr_ray *r, real t) {
#if TR_PRECISION == 32
    double a[3], e1[3], e2[3];
    for (int k = 0; k < 3; k++) {
        a[k] = (double)v[k] - r->o[k];
        e1[k] = (double)v[3 + k] - v[k];
        e2[k] = (double)v[6 + k] - v[k];
    }
    const double n0 = e1[1] * e2[2] - e1[2] * e2[1], n1 = e1[2] * e2[0] - e1[0] * e2[2],
                 n2 = e1[0] * e2[1] - e1[1] * e2[0];
    const double den = n0 * r->d[0] + n1 * r->d[1] + n2 * r->d[2];
    const double tp = (n0 * a[0] + n1 * a[1] + n2 * a[2]) / den;
    if (fabs(tp) <= REAL_MAX) t = (real)tp;
#endif
    return t;
}

static inline void triangle_bounds(const real *v, tr_box *b) {
    box_empty(b);
    box_grow_point(b, v); box_grow_point(b, v + 3); box_grow_point(b, v + 6);
}

/* Hit point from the barycentrics, and the per-axis error bound of the offset rule
 * (tr_prims.c). P = v0 + u e1 + v e2 (the same point as (1-u-v) v0 + u v1 + v v2): any u, v
 * give a point of the triangle's plane, so only the evaluation moves P off it, by at most
 * gamma(1) |P_k| (the last addition) + gamma(5) (|u e1_k| + |v e2_k|) per axis; pbrt-v3's
 * gamma(7) sum_i |b_i v_ik| for the three-term form is 7 times the first term far from the
 * origin, where it dominates (a floor at 1e5 in float32: 1 ulp against 3.5). The next ray's
 * test of this triangle works on the vertices relative to its origin and rounds in proportion
 * to the triangle's extent: + 4 gamma(7) extent on every axis, which also keeps the bound from
 * vanishing for a triangle lying in a coordinate plane. On a sliver that rounding is amplified
 * by the conditioning L / h (longest edge over height): the term is multiplied by
 * max(1, L / (16 h)), which measured keeps 0 self-hits up to L / h = 1e6 at half its size
 * (docs/stability.md; the factor the old term needed grew as about (L / h) / 100). */
#define TRIANGLE_NEXT_TEST 4
#define TRIANGLE_ASPECT_SCALE 16
/* The triangle's aspect ratio L / h = L^2 / |e1 x e2| (L its longest edge, h the height onto
 * it) over TRIANGLE_ASPECT_SCALE, at least 1; edges scaled first. A cross product that rounds
 * to 0 (exactly collinear triangles never get here: tr_scene.c collapses them) is beyond the
 * precision's resolution: 1 / u, which makes the offset about two extents, finite. */
static inline real triangle_aspect(const real e1[3], const real e2[3]) {
    real a[3] = { e1[0], e1[1], e1[2] }, b[3] = { e2[0], e2[1], e2[2] }, c[3], n[3];
    const real m = rmax(max_abs3(a), max_abs3(b));
    if (!(m > 0 && m <= REAL_MAX)) return 1;
    const int e = pow2_exponent(m);
    for (int k = 0; k < 3; k++) { a[k] = pow2_scale(a[k], -e); b[k] = pow2_scale(b[k], -e); c[k] = b[k] - a[k]; }
    cross3(n, a, b);
    const real L2 = rmax(dot3(a, a), rmax(dot3(b, b), dot3(c, c))), area2 = sqrt(dot3(n, n));
    if (!(area2 > 0)) return 1 / REAL_EPS;
    return rmax(1, L2 / (TRIANGLE_ASPECT_SCALE * area2));
}
static inline void triangle_point(const real *v, const tr_hit *h, real P[3], real err[3]) {
    real e1[3], e2[3];
    sub3(e1, v + 3, v); sub3(e2, v + 6, v);
    real ext = 0;
    for (int k = 0; k < 3; k++)
        ext = rmax(ext, rmax(rmax(v[k], v[3 + k]), v[6 + k]) - rmin(rmin(v[k], v[3 + k]), v[6 + k]));
    const real next = GAMMA(7) * TRIANGLE_NEXT_TEST * ext * triangle_aspect(e1, e2);
    for (int k = 0; k < 3; k++) {
        const real du = h->u * e1[k], dv = h->v * e2[k];
        P[k] = v[k] + (du + dv);
        err[k] = GAMMA(1) * fabs(P[k]) + GAMMA(5) * (fabs(du) + fabs(dv)) + next;
    }
}

/* Embree's geometric normal: cross(v1 - v0, v2 - v0), not normalised. */
static inline void triangle_normal(const real *v, real ng[3]) {
    real e1[3], e2[3];
    sub3(e1, v + 3, v); sub3(e2, v + 6, v);
    cross3(ng, e1, e2);
}

/* The unit geometric normal, for shading and the offset rule: the edges are scaled by powers
 * of two first (tame3), so the cross product neither overflows (float32 from edges of ~4e9,
 * float64 from ~1e77 before issue 11.7) nor underflows. */
static inline void triangle_unit_normal(const real *v, real n[3]) {
    real e1[3], e2[3];
    sub3(e1, v + 3, v); sub3(e2, v + 6, v);
    tame3(e1); tame3(e2);
    cross3(n, e1, e2);
    normalize3(n);
}

/* Is the triangle degenerate: its edges e1 = v1 - v0 and e2 = v2 - v0 (as stored, in `real`)
 * exactly parallel, so that cross(e1, e2) is exactly 0? The products are formed without
 * rounding (in double for float, as an fma pair for double), on edges scaled by powers of
 * two, so "exactly" holds at every scale. tr_scene.c collapses such a triangle to its first
 * vertex at build: the watertight test then finds three edge functions of exactly 0 and never
 * reports it (issue 11.19: a collinear triangle was hit at a point off the segment). */
static int triangle_degenerate(const real *v) {
    real e1[3], e2[3];
    sub3(e1, v + 3, v); sub3(e2, v + 6, v);
    scale_pow2(e1); scale_pow2(e2);
    for (int k = 0; k < 3; k++) {
        const int a = (k + 1) % 3, b = (k + 2) % 3;
#if TR_PRECISION == 32
        if ((double)e1[a] * e2[b] != (double)e1[b] * e2[a]) return 0;
#else
        const double p = e1[a] * e2[b], q = e1[b] * e2[a];
        if (p != q || fma(e1[a], e2[b], -p) != fma(e1[b], e2[a], -q)) return 0;
#endif
    }
    return 1;
}

/* Groups of up to `width` (4 or 8) triangles tested at once, one per SIMD lane: the BVH packs
 * its leaves' triangles this way, and tests them in accel_bvh_lanes.inc (tri_group_intersect,
 * which documents the rules). Structure of arrays: v[i][k][lane] is axis k of vertex i, then
 * prim[lane]; unused lanes repeat lane 0. */
#define TRIANGLE_GROUP_MAX 8
static size_t triangle_group_size(int width) { return (size_t)width * (9 * sizeof(real) + sizeof(int32_t)); }

/* Writes the group of the n triangles tri[0 .. n) (primitive indices prim) to out. */
static void triangle_group_pack(unsigned char *out, int width, const real *const *tri, const int32_t *prim, int n) {
    for (int lane = 0; lane < width; lane++) {
        const int src = lane < n ? lane : 0;
        for (int i = 0; i < 9; i++) memcpy(out + (i * width + lane) * sizeof(real), &tri[src][i], sizeof(real));
        memcpy(out + 9 * width * sizeof(real) + lane * sizeof(int32_t), &prim[src], sizeof(int32_t));
    }
}
