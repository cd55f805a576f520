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

/* Both roots t0 <= t1 (in double) of the ray against the sphere; 0 if it misses. Far outside
 * [2^-400, 2^400] the centre-to-origin vector and the radius are first divided by a power of
 * two near the larger of them (exact), so c = |f|^2 - r^2 neither overflows nor underflows:
 * before issue 11.7 a float64 sphere of radius >= 1e155 was never hit, even from inside. */
static inline int sphere_roots(const real *s, const tr_ray *r, double *t0, double *t1) {
    double rad = s[3];
    double f[3], d[3];
    for (int k = 0; k < 3; k++) { f[k] = (double)r->o[k] - s[k]; d[k] = r->d[k]; }  /* centre -> origin */
    double m = fabs(f[0]) > fabs(f[1]) ? fabs(f[0]) : fabs(f[1]);
    m = fabs(f[2]) > m ? fabs(f[2]) : m;
    m = rad > m ? rad : m;
    int e = 0;
    if (!(m >= 0x1p-400 && m <= 0x1p400)) {
        if (!(m > 0 && m <= DBL_MAX)) return 0;
        e = ilogb(m);
        for (int k = 0; k < 3; k++) f[k] = ldexp(f[k], -e);
        rad = ldexp(rad, -e);
    }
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
    double x0, x1;
    if (q == 0) { x0 = x1 = 0; }           /* tangent at the origin */
    else { x0 = c / (a * q); x1 = q; }     /* x0 x1 = c / a */
    if (x0 > x1) { const double s2 = x0; x0 = x1; x1 = s2; }
    if (e) { x0 = ldexp(x0, e); x1 = ldexp(x1, e); }
    *t0 = x0; *t1 = x1;
    return 1;
}

TR_HOT int sphere_intersect(const real *s, const tr_ray *r, tr_hit *h, int32_t prim) {
    double t0, t1;
    if (!sphere_roots(s, r, &t0, &t1)) return 0;
    if (hit_accept(h, r, (real)t0)) h->t = (real)t0;
    else if (hit_accept(h, r, (real)t1)) h->t = (real)t1;
    else return 0;
    h->u = h->v = 0; h->prim = prim;
    return 1;
}

static inline void sphere_bounds(const real *s, tr_box *b) {
    for (int k = 0; k < 3; k++) {
        b->lo[k] = real_nextafter(s[k] - s[3], -REAL_MAX);   /* round outwards */
        b->hi[k] = real_nextafter(s[k] + s[3], REAL_MAX);
    }
}

/* Hit point re-projected onto the sphere (pbrt), the per-axis error bound of the offset rule
 * (tr_prims.c: P's rounding, gamma(5) (|r n_k| + |c_k|), plus the next test's, 4 gamma(7) r),
 * and the outward unit normal. The point o + t d - c is formed in double from the double root
 * that rounds to the hit's t (issue 11.20: from the float t itself, a ray from 1e7 away moved
 * the point by an ulp of 1e7, and the normal by 5.9 degrees). */
static inline void sphere_point(const real *s, const tr_ray *r, const tr_hit *h, real P[3],
                                real err[3], real n[3]) {
    double t = h->t, t0, t1;
    if (sphere_roots(s, r, &t0, &t1)) t = (real)t0 == h->t ? t0 : ((real)t1 == h->t ? t1 : t);
    double p[3];
    for (int k = 0; k < 3; k++) p[k] = ((double)r->o[k] - s[k]) + t * r->d[k];
    const double m = fmax(fabs(p[0]), fmax(fabs(p[1]), fabs(p[2])));
    if (m > 0 && m <= DBL_MAX) for (int k = 0; k < 3; k++) p[k] /= m;   /* no overflow in len */
    double len = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (!(len > 0)) { p[0] = 0; p[1] = 0; p[2] = 1; len = 1; }
    for (int k = 0; k < 3; k++) {
        n[k] = (real)(p[k] / len);
        P[k] = s[k] + s[3] * n[k];
        err[k] = GAMMA(5) * (fabs(s[3] * n[k]) + fabs(s[k])) + 4 * GAMMA(7) * s[3];
    }
}
