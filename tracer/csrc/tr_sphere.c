/* tr_sphere.c -- ray-sphere intersection without catastrophic cancellation.
 *
 * Haines, Guenther, Akenine-Moeller, "Precision Improvements for Ray/Sphere Intersection",
 * Ray Tracing Gems ch. 7 (2019): the discriminant from the perpendicular distance of the
 * centre to the ray (Hearn & Baker), and the roots in the form q = b + sign(b) sqrt(D),
 * t0 = c / q, t1 = q, which never subtracts nearly equal numbers (d is unit length here).
 * Data: cx, cy, cz, r.
 */

TR_HOT int sphere_intersect(const real *s, const tr_ray *r, tr_hit *h, int32_t prim) {
    const real rad = s[3];
    real f[3];
    sub3(f, r->o, s);                      /* centre -> origin */
    const real b = -dot3(f, r->d);         /* distance to the point nearest the centre */
    real l[3];
    for (int k = 0; k < 3; k++) l[k] = f[k] + b * r->d[k];
    const real ll = sqrt(dot3(l, l));
    const real D = (rad - ll) * (rad + ll);
    if (!(D >= 0)) return 0;
    const real c = dot3(f, f) - rad * rad;
    const real q = b + copysign(sqrt(D), b);
    real t0, t1;
    if (q == 0) { t0 = t1 = 0; }           /* tangent at the origin */
    else { t0 = c / q; t1 = q; }
    if (t0 > t1) { real s2 = t0; t0 = t1; t1 = s2; }
    if (hit_accept(h, r, t0)) h->t = t0;
    else if (hit_accept(h, r, t1)) h->t = t1;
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

/* Hit point re-projected onto the sphere (pbrt), its error bound, and the outward unit normal. */
static inline void sphere_point(const real *s, const tr_ray *r, const tr_hit *h, real P[3],
                                real err[3], real n[3]) {
    real p[3];
    for (int k = 0; k < 3; k++) p[k] = r->o[k] + h->t * r->d[k] - s[k];
    real len = sqrt(dot3(p, p));
    if (len == 0) { p[0] = 0; p[1] = 0; p[2] = 1; len = 1; }
    for (int k = 0; k < 3; k++) {
        n[k] = p[k] / len;
        P[k] = s[k] + s[3] * n[k];
        err[k] = GAMMA(5) * (fabs(s[3] * n[k]) + fabs(s[k]));
    }
}
