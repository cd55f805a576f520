/* tr_triangle.c -- watertight ray-triangle intersection.
 *
 * Woop, Benthin, Wald, "Watertight Ray/Triangle Intersection", JCGT 2(1), 2013; the same
 * steps as pbrt-v3's Triangle::Intersect. The ray is permuted so that its largest direction
 * component is z and sheared so that it points along +z; the triangle is then tested in 2-D
 * with edge functions that neighbouring triangles evaluate from the same vertex data, so a
 * ray through a shared edge or vertex hits at least one of them. Both sides are hit (no
 * culling); u, v follow Embree: P = (1-u-v) v0 + u v1 + v v2.
 */

/* Per-ray set-up of the permutation and shear (called once per ray). */
static inline void triangle_ray_setup(tr_ray *r) {
    real ax = fabs(r->d[0]), ay = fabs(r->d[1]), az = fabs(r->d[2]);
    int kz = (ax > ay) ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    int kx = (kz + 1) % 3, ky = (kx + 1) % 3;
    if (r->d[kz] < 0) { int s = kx; kx = ky; ky = s; }   /* keep the winding */
    r->kx = kx; r->ky = ky; r->kz = kz;
    r->Sx = r->d[kx] / r->d[kz];
    r->Sy = r->d[ky] / r->d[kz];
    r->Sz = 1 / r->d[kz];
}

TR_HOT int triangle_intersect(const real *v, const tr_ray *r, tr_hit *h, int32_t prim) {
    const int kx = r->kx, ky = r->ky, kz = r->kz;
    /* Translate the vertices to the ray origin, then permute and shear them. */
    real A[3], B[3], C[3];
    sub3(A, v, r->o); sub3(B, v + 3, r->o); sub3(C, v + 6, r->o);
    const real Ax = A[kx] - r->Sx * A[kz], Ay = A[ky] - r->Sy * A[kz];
    const real Bx = B[kx] - r->Sx * B[kz], By = B[ky] - r->Sy * B[kz];
    const real Cx = C[kx] - r->Sx * C[kz], Cy = C[ky] - r->Sy * C[kz];
    /* Scaled barycentrics: the edge functions. */
    real U = Cx * By - Cy * Bx;
    real V = Ax * Cy - Ay * Cx;
    real W = Bx * Ay - By * Ax;
#if TR_PRECISION == 32
    /* An edge function of exactly 0 may be a rounding artefact: redo it in double. */
    if (U == 0 || V == 0 || W == 0) {
        U = (real)((double)Cx * By - (double)Cy * Bx);
        V = (real)((double)Ax * Cy - (double)Ay * Cx);
        W = (real)((double)Bx * Ay - (double)By * Ax);
    }
#endif
    if ((U < 0 || V < 0 || W < 0) && (U > 0 || V > 0 || W > 0)) return 0;
    const real det = U + V + W;
    if (det == 0) return 0;    /* the ray lies in the triangle's plane, or a degenerate triangle */
    const real Az = r->Sz * A[kz], Bz = r->Sz * B[kz], Cz = r->Sz * C[kz];
    const real T = U * Az + V * Bz + W * Cz;
    const real inv = 1 / det;
    const real t = T * inv;
    if (!hit_accept(h, r, t)) return 0;
    h->t = t; h->u = V * inv; h->v = W * inv; h->prim = prim;
    return 1;
}

static inline void triangle_bounds(const real *v, tr_box *b) {
    box_empty(b);
    box_grow_point(b, v); box_grow_point(b, v + 3); box_grow_point(b, v + 6);
}

/* Hit point from the barycentrics, and a bound on the error that matters for leaving the
 * surface: pbrt-v3's gamma(7) sum_i |b_i v_i| bounds the rounding of P, but the next ray's
 * intersection test rounds the triangle's coordinates relative to its origin, so the bound is
 * taken as gamma(7) max_ik |v_ik| on every axis (it never vanishes for a triangle lying in a
 * coordinate plane, where pbrt's per-axis bound is 0). */
static inline void triangle_point(const real *v, const tr_hit *h, real P[3], real err[3]) {
    const real b0 = 1 - h->u - h->v, b1 = h->u, b2 = h->v;
    real m = 0;
    for (int k = 0; k < 9; k++) m = rmax(m, fabs(v[k]));
    for (int k = 0; k < 3; k++) {
        P[k] = b0 * v[k] + b1 * v[3 + k] + b2 * v[6 + k];
        err[k] = GAMMA(7) * m;
    }
}

/* Embree's geometric normal: cross(v1 - v0, v2 - v0), not normalised. */
static inline void triangle_normal(const real *v, real ng[3]) {
    real e1[3], e2[3];
    sub3(e1, v + 3, v); sub3(e2, v + 6, v);
    cross3(ng, e1, e2);
}
