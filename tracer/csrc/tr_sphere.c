/* tr_sphere.c -- ray-sphere intersection without catastrophic cancellation.
 *
 * Haines, Guenther, Akenine-Moeller, "Precision Improvements for Ray/Sphere Intersection",
 * Ray Tracing Gems ch. 7 (2019): the discriminant from the perpendicular distance of the
 * centre to the ray (Hearn & Baker), and the roots in the form q = b + sign(b) sqrt(D),
 * t0 = c / q, t1 = q, which never subtracts nearly equal numbers (d is unit length here).
 * The test runs in double in both precisions, on the ray and sphere as stored in `real`:
 * in float the centre-to-origin vector alone rounds by half an ulp of |o - c|, which decides
 * hit or miss near the silhouette once the origin is ~1e4 radii away (tests/test_stability.py,
 * "tiny/huge spheres"); Mitsuba 3 intersects its float32 spheres in double for the same reason.
 * Data: cx, cy, cz, r.
 */

TR_HOT int sphere_intersect(const real *s, const tr_ray *r, tr_hit *h, int32_t prim) {
    const double rad = s[3];
    double f[3], d[3];
    for (int k = 0; k < 3; k++) { f[k] = (double)r->o[k] - s[k]; d[k] = r->d[k]; }  /* centre -> origin */
    /* d is unit length only to the rounding of `real` (1e-7 in float: 0.06 radii of error in
     * the perpendicular l at 1e6 radii), so the form keeps a = |d|^2. */
    const double a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    const double b = -(f[0] * d[0] + f[1] * d[1] + f[2] * d[2]) / a;   /* t of the point nearest the centre */
    double l[3];
    for (int k = 0; k < 3; k++) l[k] = f[k] + b * d[k];
    const double ll = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
    const double D = (rad - ll) * (rad + ll);
    if (!(D >= 0)) return 0;
    const double fl = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    const double c = (fl - rad) * (fl + rad);
    const double q = b + copysign(sqrt(D / a), b);
    double t0, t1;
    if (q == 0) { t0 = t1 = 0; }           /* tangent at the origin */
    else { t0 = c / (a * q); t1 = q; }     /* t0 t1 = c / a */
    if (t0 > t1) { double s2 = t0; t0 = t1; t1 = s2; }
    if (hit_accept(h, r, (real)t0)) h->t = (real)t0;
    else if (hit_accept(h, r, (real)t1)) h->t = (real)t1;
    else return 0;
    h->u = h->v = 0; h->prim = prim;
    return 1;
}

static inline void sphere_bounds(const real *s, tr_box *b) {
    for (int k = 0; k < 3; k++) {
        b->lo[k] = nextafter(s[k] - s[3], -REAL_MAX);   /* round outwards */
        b->hi[k] = nextafter(s[k] + s[3], REAL_MAX);
    }
}

/* Hit point re-projected onto the sphere (pbrt), the per-axis error bound of the offset rule
 * (tr_prims.c: P's rounding, gamma(5) (|r n_k| + |c_k|), plus the next test's, 4 gamma(7) r),
 * and the outward unit normal. */
static inline void sphere_point(const real *s, const tr_ray *r, const tr_hit *h, real P[3],
                                real err[3], real n[3]) {
    double p[3];   /* in double, as the test: in float o + t d rounds by ulps of |o| */
    for (int k = 0; k < 3; k++) p[k] = (double)r->o[k] + (double)h->t * r->d[k] - s[k];
    double len = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (len == 0) { p[0] = 0; p[1] = 0; p[2] = 1; len = 1; }
    for (int k = 0; k < 3; k++) {
        n[k] = (real)(p[k] / len);
        P[k] = s[k] + s[3] * n[k];
        err[k] = GAMMA(5) * (fabs(s[3] * n[k]) + fabs(s[k])) + 4 * GAMMA(7) * s[3];
    }
}
