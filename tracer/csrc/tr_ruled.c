/* tr_ruled.c -- conoids and cylindroids: ruled patches with a director plane (docs/shapes.md).
 *
 * In object coordinates (P = c + R p) the patch is
 *     S(s, v) = A(s) + v D(s),  A(s) = (x(s), -W/2, zA(s)),  D(s) = (0, W, zB(s) - zA(s)),
 *     x(s) = xs 2s / (1 + s^2),  zk(s) = Nk(s) / (1 + s^2)^kk,   s in [-s1, s1], v in [0, 1]:
 * every ruling lies in a plane x = const (the director plane is x = 0) and joins the front
 * directrix (y = -W/2, height zA) to the back one (y = +W/2, height zB). s is the tangent of
 * the half angle of a conic arc, so circular and elliptic arcs (Nk of degree 2 over kk = 1),
 * parabolic arcs (degree 4 over kk = 2), straight lines (a constant: a conoid) and Newton's
 * serpentine (Nk linear in s: Pluecker's conoid) are all exact rational curves. xs is chosen so
 * that x(+-s1) = +-a.
 *
 * Ray-patch intersection: the ray o + t d meets the ruling at s where the two lines are
 * coplanar, det[A(s) - o, D(s), d] = 0. Times (1 + s^2)^(1 + K), K = max(kA, kB), this is a
 * polynomial in s (degree <= 2 + 2K), whose roots in [-s1, s1] are isolated by the roots of its
 * derivatives and refined by bracketed Newton (Yuksel, "High-Performance Polynomial Root
 * Finding for Graphics", HPG 2022). For each root the ray and the ruling are intersected as two
 * lines; the hit counts if 0 <= v <= 1. Rulings parallel to the ray (|D x d| = 0) are coplanar
 * without meeting and are skipped; so is a ray lying in the surface. Done in double in both
 * precisions (the float build's shape is that of its float data).
 *
 * Data (29 reals): c[3]; R[9] (world from object, row-major); a, W, s1; zlo, zhi (object box
 * in z); NA[5], NB[5] (numerator coefficients of s^0..s^4); kA, kB.
 */

#define RULED_NREALS 29
#define POLY_MAXDEG 12
#define RULED_MAXN 9     /* numerators over the common (1 + s^2)^K: degree <= 8 */

/* ---- polynomials: c[k] is the coefficient of s^k ---------------------------------------- */
static inline double poly_eval(const double *c, int n, double x) {
    double y = c[n];
    for (int k = n - 1; k >= 0; k--) y = y * x + c[k];
    return y;
}

static inline void poly_eval2(const double *c, int n, double x, double *y, double *dy) {
    double p = c[n], q = 0;
    for (int k = n - 1; k >= 0; k--) { q = q * x + p; p = p * x + c[k]; }
    *y = p; *dy = q;
}

/* r = a * b; returns the degree of r. */
static int poly_mul(double *r, const double *a, int na, const double *b, int nb) {
    for (int k = 0; k <= na + nb; k++) r[k] = 0;
    for (int i = 0; i <= na; i++)
        for (int j = 0; j <= nb; j++) r[i + j] += a[i] * b[j];
    return na + nb;
}

/* The root of c in [l, r] where it changes sign (fl = c(l)): bracketed Newton. */
static double poly_refine(const double *c, int n, double l, double r, double fl) {
    double x = 0.5 * (l + r);
    for (int it = 0; it < 100; it++) {
        double f, df;
        poly_eval2(c, n, x, &f, &df);
        if (f == 0) return x;
        if ((f < 0) == (fl < 0)) l = x; else r = x;
        const double tol = 4 * DBL_EPSILON * fmax(fabs(l), fabs(r)) + DBL_MIN;
        if (r - l <= tol) return 0.5 * (l + r);
        const double xn = x - f / df;
        if (xn > l && xn < r && fabs(xn - x) < 0.5 * (r - l)) {
            if (fabs(xn - x) <= tol) return xn;
            x = xn;
        } else {
            x = 0.5 * (l + r);
        }
    }
    return x;
}

/* Roots of c (degree n) in [x0, x1], ascending, into roots[]; returns how many. The roots of
 * the derivative cut [x0, x1] into pieces where c is monotonic, so each holds at most one
 * root, found by bracketed Newton. Double roots that touch 0 only at a critical point count
 * when c is exactly 0 there. */
static int poly_roots(const double *c, int n, double x0, double x1, double *roots) {
    while (n > 0 && c[n] == 0) n--;
    if (n == 0) return 0;                         /* a constant: no isolated roots */
    if (n == 1) {
        const double x = -c[0] / c[1];
        if (x >= x0 && x <= x1) { roots[0] = x; return 1; }
        return 0;
    }
    double dc[POLY_MAXDEG] = { 0 }, crit[POLY_MAXDEG + 1];
    for (int k = 1; k <= n; k++) dc[k - 1] = k * c[k];
    int nc = poly_roots(dc, n - 1, x0, x1, crit + 1);
    crit[0] = x0; crit[nc + 1] = x1;
    int count = 0;
    double xl = crit[0], fl = poly_eval(c, n, xl);
    if (fl == 0) roots[count++] = xl;
    for (int i = 1; i <= nc + 1; i++) {
        const double xr = crit[i], fr = poly_eval(c, n, xr);
        if (fr == 0) { if (count == 0 || roots[count - 1] != xr) roots[count++] = xr; }
        else if (fl != 0 && (fl < 0) != (fr < 0)) roots[count++] = poly_refine(c, n, xl, xr, fl);
        xl = xr; fl = fr;
    }
    return count;
}

/* ---- the patch -------------------------------------------------------------------------- */
typedef struct {
    double a, W, s1, xs;
    int K;
    double NA[RULED_MAXN], NB[RULED_MAXN];   /* both over (1 + s^2)^K */
    int dA, dB;                               /* their degrees */
} ruled_shape;

/* Numerator n (stored degree <= 4, over (1 + s^2)^k) raised to the common power K. */
static int ruled_raise(double *out, const real *stored, int k, int K) {
    static const double one_s2[3][5] = { { 1 }, { 1, 0, 1 }, { 1, 0, 2, 0, 1 } };   /* (1 + s^2)^j */
    double nk[5];
    int deg = 0;
    for (int j = 0; j < 5; j++) { nk[j] = stored[j]; if (nk[j] != 0) deg = j; }
    for (int j = 0; j < RULED_MAXN; j++) out[j] = 0;
    return poly_mul(out, nk, deg, one_s2[K - k], 2 * (K - k));
}

static void ruled_unpack(const real *p, ruled_shape *S) {
    S->a = p[12]; S->W = p[13]; S->s1 = p[14];
    S->xs = S->a * (1 + S->s1 * S->s1) / (2 * S->s1);
    const int kA = (int)p[27], kB = (int)p[28];
    S->K = kA > kB ? kA : kB;
    S->dA = ruled_raise(S->NA, p + 17, kA, S->K);
    S->dB = ruled_raise(S->NB, p + 22, kB, S->K);
}

static inline double ruled_pow1s2(double s, int k) {
    const double q = 1 + s * s;
    return k == 0 ? 1 : (k == 1 ? q : q * q);
}

/* x(s), zA(s), zB(s) and their derivatives. */
static void ruled_curves(const ruled_shape *S, double s, double *x, double *dx, double *zA,
                         double *dzA, double *zB, double *dzB) {
    const double q = 1 + s * s;
    *x = S->xs * 2 * s / q;
    *dx = S->xs * 2 * (1 - s * s) / (q * q);
    const double Q = ruled_pow1s2(s, S->K), dQ = S->K == 0 ? 0 : (S->K == 1 ? 2 * s : 4 * s * q);
    double n, dn;
    poly_eval2(S->NA, S->dA, s, &n, &dn);
    *zA = n / Q; *dzA = (dn * Q - n * dQ) / (Q * Q);
    poly_eval2(S->NB, S->dB, s, &n, &dn);
    *zB = n / Q; *dzB = (dn * Q - n * dQ) / (Q * Q);
}

static inline int ruled_intersect(const real *p, const tr_ray *r, tr_hit *h, int32_t prim) {
    /* Object-space ray. */
    double o[3], d[3], w[3];
    for (int k = 0; k < 3; k++) w[k] = (double)r->o[k] - (double)p[k];
    for (int j = 0; j < 3; j++) {               /* R^T: column j of R */
        o[j] = p[3 + j] * w[0] + p[6 + j] * w[1] + (double)p[9 + j] * w[2];
        d[j] = p[3 + j] * (double)r->d[0] + p[6 + j] * (double)r->d[1] + (double)p[9 + j] * r->d[2];
    }
    /* Clip to the object box, slightly enlarged. */
    const double a = p[12], W = p[13], zlo = p[15], zhi = p[16];
    const double size = fmax(fmax(a, W), fmax(fabs(zlo), fabs(zhi)));
    const double pad = 1e-9 * size;
    const double lo[3] = { -a - pad, -0.5 * W - pad, zlo - pad };
    const double hi[3] = { a + pad, 0.5 * W + pad, zhi + pad };
    double t0 = r->tnear, t1 = h->t;
    for (int k = 0; k < 3; k++) {
        if (d[k] == 0) {
            if (o[k] < lo[k] || o[k] > hi[k]) return 0;
            continue;
        }
        double ta = (lo[k] - o[k]) / d[k], tb = (hi[k] - o[k]) / d[k];
        if (ta > tb) { const double x = ta; ta = tb; tb = x; }
        t0 = fmax(t0, ta); t1 = fmin(t1, tb);
    }
    if (!(t0 <= t1)) return 0;
    /* Re-base the ray at the box entry: coordinates of the patch's size. */
    const double tb = t0;
    for (int k = 0; k < 3; k++) o[k] += tb * d[k];

    ruled_shape S;
    ruled_unpack(p, &S);
    /* The coplanarity polynomial, det[A - o, D, d] (1 + s^2) Q =
     *     Px (W dz Q - dy ND) + (1 + s^2) dx ((-W/2 - oy) ND - W (NA - oz Q)),
     * Px = (x(s) - ox)(1 + s^2), ND = (zB - zA) Q, Q = (1 + s^2)^K. */
    const double one_s2[3] = { 1, 0, 1 };
    double Q[RULED_MAXN] = { 0 }, tmp[POLY_MAXDEG + 1];
    const int dQ = 2 * S.K;
    Q[0] = 1;
    if (S.K == 1) Q[2] = 1;
    else if (S.K == 2) { Q[2] = 2; Q[4] = 1; }
    int dn = dQ; if (S.dA > dn) dn = S.dA; if (S.dB > dn) dn = S.dB;
    double ND[RULED_MAXN], T1[RULED_MAXN], T2[RULED_MAXN];
    for (int k = 0; k <= dn; k++) {
        ND[k] = S.NB[k] - S.NA[k];
        T1[k] = W * d[2] * Q[k] - d[1] * ND[k];
        T2[k] = d[0] * ((-0.5 * W - o[1]) * ND[k] - W * (S.NA[k] - o[2] * Q[k]));
    }
    const double Px[3] = { -o[0], 2 * S.xs, -o[0] };
    double G[POLY_MAXDEG + 1];
    const int n = poly_mul(G, Px, 2, T1, dn);
    poly_mul(tmp, one_s2, 2, T2, dn);
    for (int k = 0; k <= n; k++) G[k] += tmp[k];
    double roots[POLY_MAXDEG];
    const int nr = poly_roots(G, n, -S.s1, S.s1, roots);

    int found = 0;
    double best_t = INFINITY, best_s = 0, best_v = 0;
    for (int i = 0; i < nr; i++) {
        const double s = roots[i];
        double x, dx, zA, dzA, zB, dzB;
        ruled_curves(&S, s, &x, &dx, &zA, &dzA, &zB, &dzB);
        /* Closest points of the ray o + t d and the ruling A + v D (|d| = 1). */
        const double A[3] = { x, -0.5 * W, zA }, D[3] = { 0, W, zB - zA };
        const double w0[3] = { o[0] - A[0], o[1] - A[1], o[2] - A[2] };
        const double b = d[0] * D[0] + d[1] * D[1] + d[2] * D[2];
        const double cc = D[0] * D[0] + D[1] * D[1] + D[2] * D[2];
        const double dd = d[0] * w0[0] + d[1] * w0[1] + d[2] * w0[2];
        const double e = D[0] * w0[0] + D[1] * w0[1] + D[2] * w0[2];
        const double den = cc - b * b;              /* |D x d|^2 */
        if (!(den > 1e-24 * cc)) continue;          /* parallel: coplanar but apart */
        const double t = (b * e - cc * dd) / den, v = (e - b * dd) / den;
        if (!(v >= 0 && v <= 1)) continue;
        double gap = 0;
        for (int k = 0; k < 3; k++) {
            const double g = o[k] + t * d[k] - A[k] - v * D[k];
            gap += g * g;
        }
        if (!(gap <= 1e-12 * size * size)) continue;   /* guard: not a meeting point */
        const double tw = tb + t;
        if (tw < r->tnear || tw > h->t || !(tw < best_t)) continue;
        best_t = tw; best_s = s; best_v = v; found = 1;
    }
    if (!found) return 0;
    const real tr = (real)best_t;
    if (!hit_accept(h, r, tr)) return 0;
    h->t = tr;
    h->u = (real)((best_s + S.s1) / (2 * S.s1));   /* u in [0, 1] across the width */
    h->v = (real)best_v;
    h->prim = prim;
    return 1;
}

static inline void ruled_bounds(const real *p, tr_box *b) {
    const real a = p[12], W = p[13], zlo = p[15], zhi = p[16];
    const real mid[3] = { 0, 0, (zlo + zhi) / 2 }, half[3] = { a, W / 2, (zhi - zlo) / 2 };
    for (int k = 0; k < 3; k++) {
        const real *row = p + 3 + 3 * k;
        const real c = p[k] + row[2] * mid[2];
        const real h = (fabs(row[0]) * half[0] + fabs(row[1]) * half[1] + fabs(row[2]) * half[2])
                       * (1 + GAMMA(8));
        const real pad = GAMMA(4) * (fabs(p[k]) + fabs(row[2] * mid[2]));
        b->lo[k] = real_nextafter(c - h - pad, -REAL_MAX);
        b->hi[k] = real_nextafter(c + h + pad, REAL_MAX);
    }
}

/* The surface point at the hit's (u, v) = (s, v), its error bound, and the unit normal
 * S_s x S_v (pointing to +z in object space: the outside of a vault). */
static void ruled_point(const real *p, const tr_ray *r, const tr_hit *h, real P[3], real err[3],
                        real n[3]) {
    ruled_shape S;
    ruled_unpack(p, &S);
    double s = (2 * (double)h->u - 1) * S.s1;
    const double v = h->v;
    double x, dx, zA, dzA, zB, dzB, q[3], no[3];
    for (int attempt = 0; attempt < 2; attempt++) {
        ruled_curves(&S, s, &x, &dx, &zA, &dzA, &zB, &dzB);
        const double sz = (1 - v) * dzA + v * dzB, delta = zB - zA;
        no[0] = -sz * S.W; no[1] = -dx * delta; no[2] = dx * S.W;
        q[0] = x; q[1] = (v - 0.5) * S.W; q[2] = (1 - v) * zA + v * zB;
        const double len2 = no[0] * no[0] + no[1] * no[1] + no[2] * no[2];
        if (len2 > 1e-20 * S.W * S.W * S.xs * S.xs) break;
        /* A singular point of the parametrisation (e.g. a parabola's end at s = +-1, where
         * x'(s) and z'(s) both vanish): take the normal a hair inside. */
        s *= 1 - 1e-7;
    }
    double wn[3], len2 = 0;
    for (int k = 0; k < 3; k++) {
        const real *row = p + 3 + 3 * k;
        wn[k] = row[0] * no[0] + row[1] * no[1] + (double)row[2] * no[2];
        len2 += wn[k] * wn[k];
    }
    const double len = len2 > 0 ? sqrt(len2) : 1;
    const double ext[3] = { S.a, 0.5 * S.W, fmax(fabs((double)p[15]), fabs((double)p[16])) };
    for (int k = 0; k < 3; k++) {
        const real *row = p + 3 + 3 * k;
        P[k] = (real)(p[k] + (row[0] * q[0] + row[1] * q[1] + (double)row[2] * q[2]));
        n[k] = (real)(len2 > 0 ? wn[k] / len : (k == 2));
        /* The offset rule's bound (tr_prims.c): P is the patch's point at the hit's (s, v)
         * (rounded to `real`, still a point of the patch), evaluated in double and rounded to
         * `real` (4 ulps of the patch's position and extent), plus the next test's: the
         * coplanarity root and the line-line solve in double, re-based at the box entry
         * (64 double ulps of the same scale). */
        const double scale = fabs((double)p[k]) + fabs((double)row[0]) * ext[0]
                           + fabs((double)row[1]) * ext[1] + fabs((double)row[2]) * ext[2];
        err[k] = (real)(GAMMA(4) * scale + 64 * DBL_EPSILON * scale);
    }
}
