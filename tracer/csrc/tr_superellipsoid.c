/* tr_superellipsoid.c -- Barr's superellipsoid, intersected by root finding in object space.
 *
 * Barr, "Superquadrics and angle-preserving transformations", IEEE CG&A 1(1), 1981. The
 * scheme is POV-Ray's superellipsoid's (Enzmann & Bayer 1994; notes/algorithms.md 1g): clip
 * the ray to the bounding box, split it where the function is not smooth, bracket every sign
 * change, refine it by a safeguarded method, and catch tangential approaches that touch the
 * surface without a sign change at the samples. Here the brackets come from rigorous bounds
 * (the solver section below), so no crossing is missed for any exponents, mixed ones included.
 *
 * In unit object coordinates q = M (P - c) (M = diag(1/a) R^T) the surface is F(q) = 1 with
 *     F = ((|x|^(2/e2) + |y|^(2/e2))^(e2/e1) + |z|^(2/e1)),
 * the same as N = F^(e1/2) = 1, N 1-homogeneous (N(s q) = s N(q)). Powers are evaluated
 * max-scaled, n (ratio^p + ...)^(1/p) with ratios <= 1, so no exponent (down to e = 0.01,
 * p = 200) overflows or underflows. Both precisions do this root finding in double: in float,
 * |x|^20 (e = 0.1) keeps too few bits to bracket roots near the flat faces, and the exponents'
 * range matters more than speed here. The float build's shape is the one of its float data.
 * docs/shapes.md has the derivation and the measured exponent range.
 *
 * Data (23 reals): c[3]; M[9] (object from world, row-major); W[9] (world from object,
 * R diag(a)); p1 = 2/e1; p2 = 2/e2.
 */

#define SE_NREALS 23

typedef struct {
    double q0[3], dq[3];     /* object-space ray: q(t) = q0 + t dq (t in world units) */
    double p1, p2, ip1, ip2;
    double tscale;           /* world t per unit of object length: 1 / max |dq_k| */
} se_ray;

/* r^p for r in [0, 1]: by repeated squaring for integer p up to 64 (e = 2/p: 1, 0.5, 0.25,
 * 0.1, ...), which is several times faster than pow and as accurate here. */
static inline double se_pow(double r, double p) {
    if (p == 2) return r * r;
    if (p == 1) return r;
    if (p > 0 && p <= 64 && p == (double)(int)p) {
        unsigned n = (unsigned)p;
        double y = 1, b = r;
        while (n) { if (n & 1) y *= b; b *= b; n >>= 1; }
        return y;
    }
    return pow(r, p);
}

/* x^(1/p) for x >= 0: repeated square roots for p = 2, 4, 8, 16. */
static inline double se_root(double x, double p, double ip) {
    if (p == 1) return x;
    if (p == 2) return sqrt(x);
    if (p == 4) return sqrt(sqrt(x));
    if (p == 8) return sqrt(sqrt(sqrt(x)));
    if (p == 16) return sqrt(sqrt(sqrt(sqrt(x))));
    return pow(x, ip);
}

/* d * r^p, where r in [0, 1] may be 0 and p negative (an infinite slope): 0 when d = 0. */
static inline double se_slope(double r, double p, double d) {
    if (d == 0) return 0;
    if (p == 0) return d;
    if (p > 0) return se_pow(r, p) * d;
    return pow(r, p) * d;
}

/* The p-norm of (u, v), u, v >= 0, max-scaled. */
static inline double se_pnorm(double u, double v, double p, double ip) {
    const double m = u > v ? u : v;
    if (m == 0) return 0;
    return m * se_root(se_pow(u / m, p) + se_pow(v / m, p), p, ip);
}

/* ---- the solver ---------------------------------------------------------------------------
 * Along the ray, inside one octant (the coordinate planes split the ray into at most four
 * pieces), X = |x|, Y = |y|, Z = |z| are affine in t, and N(q) = 1 is the same equation as
 *     g(t) = A(t) - H(t) = 0,   A = ||(X, Y)||_p2,   H = h(Z),   h(u) = (1 - u^p1)^(1/p1),
 * with g > 0 outside. A is convex in t when p2 >= 1 (a norm of an affine map) and concave when
 * p2 <= 1; h is concave when p1 >= 1 and convex when p1 <= 1 (the unit p1-circle), so H has
 * that curvature too. Each term is then bounded on an interval by its chord on one side and by
 * its end tangents on the other, and its slope by its end slopes: a rigorous enclosure of g and
 * g' for every exponent, also mixed ones (e1 < 2 < e2 or e2 < 2 < e1) where g has no curvature
 * sign. Branch and bound, left first: drop an interval whose g-bounds keep the starting side;
 * refine by Newton's method an interval where g is certified monotonic and changes sign;
 * bisect the rest. A tangential approach is an interval whose bounds straddle 0 without a sign
 * change at the samples; it is bisected until the bounds exclude it or the sign changes. */

typedef struct { double A, dA, H, dH; } se_val;

/* A, H and their slopes at q(t); sgn[k] = sign of q_k on the piece (d|q_k|/dt = sgn dq_k, also
 * at the piece's ends where q_k = 0). */
static void se_eval(const se_ray *R, double t, const double sgn[3], se_val *v) {
    double a[3], da[3];
    for (int k = 0; k < 3; k++) {
        a[k] = fabs(R->q0[k] + t * R->dq[k]);
        da[k] = sgn[k] * R->dq[k];
    }
    v->A = se_pnorm(a[0], a[1], R->p2, R->ip2);
    if (v->A == 0) v->dA = se_pnorm(fabs(da[0]), fabs(da[1]), R->p2, R->ip2);   /* leaving the z axis */
    else v->dA = se_slope(a[0] / v->A, R->p2 - 1, da[0]) + se_slope(a[1] / v->A, R->p2 - 1, da[1]);
    const double u = a[2] < 1 ? a[2] : 1;
    /* h(u) = (1 - u^p1)^(1/p1), with 1 - u^p1 = -expm1(p1 log u) accurate near u = 1. */
    if (u == 0) v->H = 1;
    else if (R->p1 == 2) v->H = sqrt((1 - u) * (1 + u));
    else if (R->p1 == 1) v->H = 1 - u;
    else v->H = se_root(-expm1(R->p1 * log(u)), R->p1, R->ip1);
    /* h'(u) = -(u / h)^(p1 - 1) (from u^p1 + h^p1 = 1). */
    v->dH = -se_slope(v->H > 0 ? u / v->H : INFINITY, R->p1 - 1, da[2]);
}

static inline double se_tol(const se_ray *R, double t) {
    return 4 * DBL_EPSILON * (fabs(t) + R->tscale);
}

/* Bounds of a function with curvature `cv` (+1 convex, -1 concave) on [l, r] from its values
 * and slopes at the ends, at the point t: lower and upper. A convex function lies above its
 * tangents and below its chord; a concave one the other way round. */
static inline double se_tangent(double t, double x, double f, double df) {
    /* An infinite slope (a vertical tangent at a piece's end) bounds nothing: NaN, which the
     * fmax / fmin below skip. */
    if (!isfinite(df)) return NAN;
    return t == x ? f : f + df * (t - x);
}
static void se_bounds_at(double t, double l, double r, double fl, double dfl, double fr, double dfr,
                         int cv, double *lo, double *hi) {
    const double chord = fl + (fr - fl) * ((t - l) / (r - l));
    const double t1 = se_tangent(t, l, fl, dfl), t2 = se_tangent(t, r, fr, dfr);
    if (cv > 0) { *lo = fmax(t1, t2); *hi = chord; }
    else { *lo = chord; *hi = fmin(t1, t2); }
    if (!(*lo == *lo)) *lo = -INFINITY;            /* NaN: no information */
    if (!(*hi == *hi)) *hi = INFINITY;
}

/* Where the two end tangents of a function cross (a kink of its tangent bound), or l. */
static inline double se_kink(double l, double r, double fl, double dfl, double fr, double dfr) {
    const double t = (fr - fl + dfl * l - dfr * r) / (dfl - dfr);
    return t > l && t < r ? t : l;
}

/* Is there possibly a point of [l, r] where g reaches the other side than `sigma`? The lower
 * (sigma > 0) or upper (sigma < 0) bound of g = A - H is piecewise linear; it is evaluated at
 * the ends and at its kinks. */
static int se_may_cross(double l, double r, const se_val *vl, const se_val *vr, int cvA, int cvH,
                        double sigma) {
    const double ts[4] = { l, r, se_kink(l, r, vl->A, vl->dA, vr->A, vr->dA),
                           se_kink(l, r, vl->H, vl->dH, vr->H, vr->dH) };
    for (int i = 0; i < 4; i++) {
        double Alo, Ahi, Hlo, Hhi;
        se_bounds_at(ts[i], l, r, vl->A, vl->dA, vr->A, vr->dA, cvA, &Alo, &Ahi);
        se_bounds_at(ts[i], l, r, vl->H, vl->dH, vr->H, vr->dH, cvH, &Hlo, &Hhi);
        if (sigma > 0 ? !(Alo - Hhi > 0) : !(Ahi - Hlo < 0)) return 1;
    }
    return 0;
}

/* Is g' = A' - H' of one sign on [l, r]? The slopes of convex or concave terms are monotonic,
 * so each lies between its end values. */
static int se_monotonic(const se_val *vl, const se_val *vr) {
    const double dAlo = fmin(vl->dA, vr->dA), dAhi = fmax(vl->dA, vr->dA);
    const double dHlo = fmin(vl->dH, vr->dH), dHhi = fmax(vl->dH, vr->dH);
    return dAlo - dHhi > 0 || dAhi - dHlo < 0;
}

/* The root of g in [l, r], where it changes sign (gl = g(l) != 0): Newton's method kept inside
 * the bracket, bisection when a step leaves it or stalls. */
static double se_refine(const se_ray *R, const double sgn[3], double l, double r, double gl,
                        double gr) {
    /* Start from the secant point: for a convex or concave g Newton then converges from one side. */
    double x = l - gl * ((r - l) / (gr - gl));
    if (!(x > l && x < r)) x = 0.5 * (l + r);
    double dxold = r - l, dx = dxold;
    for (int it = 0; it < 100; it++) {
        se_val v;
        se_eval(R, x, sgn, &v);
        const double g = v.A - v.H;
        /* Done at the evaluation's noise level (a few ulps of A and H). */
        if (fabs(g) <= 4 * DBL_EPSILON * (v.A + v.H)) return x;
        if ((g < 0) == (gl < 0)) l = x; else r = x;
        if (r - l <= se_tol(R, x)) return 0.5 * (l + r);
        const double xn = x - g / (v.dA - v.dH);
        if (fabs(xn - x) <= se_tol(R, x)) return xn;
        dxold = dx;
        if (!(xn > l && xn < r) || fabs(xn - x) * 2 > fabs(dxold)) {
            dx = 0.5 * (r - l); x = l + dx;                  /* bisection */
        } else {
            dx = xn - x; x = xn;
        }
    }
    return x;
}

#define SE_STACK 64
#define SE_MAXNODES 400

/* First point of one piece [a, b] where g leaves the side `sigma` (of g(a)); branch and bound. */
static int se_piece(const se_ray *R, const double sgn[3], double a, double b, const se_val *va,
                    const se_val *vb, int cvA, int cvH, double sigma, double *root) {
    /* g = A - H is convex (cvA = +1, cvH = -1) or concave (-1, +1) for e1, e2 both <= 2 or both
     * >= 2: then a sign change between two samples is a single root (a level set of a convex
     * function is an interval), and no monotonicity certificate is needed. */
    const int definite = cvA == -cvH;
    struct { double l, r; se_val vl, vr; } st[SE_STACK];
    int n = 0, nodes = 0;
    st[n].l = a; st[n].r = b; st[n].vl = *va; st[n].vr = *vb; n++;
    while (n > 0 && nodes++ < SE_MAXNODES) {
        n--;
        const double l = st[n].l, r = st[n].r;
        const se_val vl = st[n].vl, vr = st[n].vr;
        const double gl = vl.A - vl.H, gr = vr.A - vr.H;
        /* A strict sign change, or g(r) = 0 within its rounding noise: a root at r unless an
         * earlier one (g may dip through 0 and come back to it at r, as a ray does that enters
         * a flat face and leaves at r). */
        const double noise = 4 * DBL_EPSILON * (vr.A + vr.H);
        const int strict = sigma > 0 ? gr < -noise : gr > noise;
        const int crosses = strict || fabs(gr) <= noise;
        if (!crosses && !se_may_cross(l, r, &vl, &vr, cvA, cvH, sigma)) continue;
        if (strict && definite) {
            *root = se_refine(R, sgn, l, r, gl, gr);
            return 1;
        }
        if (se_monotonic(&vl, &vr) || r - l <= se_tol(R, r)) {
            if (!crosses) continue;                 /* monotonic and same sign: no root */
            *root = strict ? se_refine(R, sgn, l, r, gl, gr) : r;
            return 1;
        }
        /* Bisect; the left half goes on top of the stack. */
        const double m = 0.5 * (l + r);
        se_val vm;
        se_eval(R, m, sgn, &vm);
        if (n + 2 > SE_STACK) return 0;
        st[n].l = m; st[n].r = r; st[n].vl = vm; st[n].vr = vr; n++;
        st[n].l = l; st[n].r = m; st[n].vl = vl; st[n].vr = vm; n++;
    }
    return 0;
}

/* The first root of g in [t0, t1], or 0. box0, box1: t0, t1 are where the ray enters and
 * leaves the object box |q_k| <= 1 (not tnear, tfar). On the box N >= max |q_k| = 1, so the
 * ray is outside or on the surface there: a box-like shape's flat face lies within rounding of
 * the box's, and the sign of g there is rounding. */
static int se_solve(const se_ray *R, double t0, double t1, int box0, int box1, double *root) {
    /* Pieces: split where the ray crosses the coordinate planes. (POV-Ray also splits at the
     * diagonal planes x = +-y, x = +-z, y = +-z; the bounds above do not need them.) */
    double ts[5];
    int n = 0;
    ts[n++] = t0;
    for (int k = 0; k < 3; k++) {
        if (R->dq[k] != 0) {
            const double t = -R->q0[k] / R->dq[k];
            if (t > t0 && t < t1) ts[n++] = t;
        }
    }
    ts[n++] = t1;
    for (int a = 1; a < n; a++) {
        const double v = ts[a];
        int b = a - 1;
        while (b >= 0 && ts[b] > v) { ts[b + 1] = ts[b]; b--; }
        ts[b + 1] = v;
    }
    const int cvA = R->p2 >= 1 ? 1 : -1, cvH = R->p1 >= 1 ? -1 : 1;
    double sigma = 0;
    for (int p = 0; p + 1 < n; p++) {
        const double a = ts[p], b = ts[p + 1];
        if (!(b > a)) continue;
        double sgn[3];
        const double mid = 0.5 * (a + b);
        for (int k = 0; k < 3; k++) {
            const double q = R->q0[k] + mid * R->dq[k];
            sgn[k] = q > 0 ? 1 : (q < 0 ? -1 : 0);
        }
        se_val va, vb;
        se_eval(R, a, sgn, &va);
        se_eval(R, b, sgn, &vb);
        if (sigma == 0) {
            const double g0 = va.A - va.H;
            if (g0 == 0 || (g0 < 0 && box0)) { *root = a; return 1; }
            sigma = g0 > 0 ? 1 : -1;
        }
        if (se_piece(R, sgn, a, b, &va, &vb, cvA, cvH, sigma, root)) return 1;
    }
    if (sigma < 0 && box1) { *root = t1; return 1; }   /* leaving through a flat face */
    return 0;
}

/* The object-space ray, clipped to the object box and to [tnear, tfar]; 0 if it misses. */
static int se_setup(const real *s, const tr_ray *r, double tfar, se_ray *R, double *t0, double *t1,
                    int *box0, int *box1) {
    double o[3];
    for (int k = 0; k < 3; k++) o[k] = (double)r->o[k] - (double)s[k];
    double m = 0;
    for (int i = 0; i < 3; i++) {
        const real *row = s + 3 + 3 * i;
        R->q0[i] = row[0] * o[0] + row[1] * o[1] + (double)row[2] * o[2];
        R->dq[i] = row[0] * (double)r->d[0] + row[1] * (double)r->d[1] + (double)row[2] * r->d[2];
        m = fmax(m, fabs(R->dq[i]));
    }
    if (!(m > 0)) return 0;
    R->tscale = 1 / m;
    /* The solve runs over the whole box (from tnear): its root then never depends on how far
     * an accelerator has already shrunk tfar, so every accelerator returns the same t. */
    double lo = r->tnear, hi = INFINITY;
    *box0 = *box1 = 0;
    for (int k = 0; k < 3; k++) {
        if (R->dq[k] == 0) {
            if (fabs(R->q0[k]) > 1) return 0;
            continue;
        }
        double ta = (-1 - R->q0[k]) / R->dq[k], tb = (1 - R->q0[k]) / R->dq[k];
        if (ta > tb) { const double x = ta; ta = tb; tb = x; }
        if (ta > lo) { lo = ta; *box0 = 1; }
        if (tb < hi) { hi = tb; *box1 = 1; }
    }
    if (!(lo <= hi) || lo > tfar) return 0;
    R->p1 = s[21]; R->p2 = s[22]; R->ip1 = 1 / R->p1; R->ip2 = 1 / R->p2;
    *t0 = lo; *t1 = hi;
    return 1;
}

static inline int superellipsoid_intersect(const real *s, const tr_ray *r, tr_hit *h, int32_t prim) {
    se_ray R;
    double t0, t1, t;
    int box0, box1;
    if (!se_setup(s, r, h->t, &R, &t0, &t1, &box0, &box1)) return 0;
    if (!se_solve(&R, t0, t1, box0, box1, &t)) return 0;
    const real tr = (real)t;
    if (!hit_accept(h, r, tr)) return 0;
    h->t = tr; h->u = h->v = 0; h->prim = prim;
    return 1;
}

static inline void superellipsoid_bounds(const real *s, tr_box *b) {
    for (int k = 0; k < 3; k++) {
        const real *w = s + 12 + 3 * k;
        const real half = (fabs(w[0]) + fabs(w[1]) + fabs(w[2])) * (1 + GAMMA(16));
        const real pad = GAMMA(4) * fabs(s[k]);
        b->lo[k] = real_nextafter(s[k] - half - pad, -REAL_MAX);   /* round outwards */
        b->hi[k] = real_nextafter(s[k] + half + pad, REAL_MAX);
    }
}

/* Hit point projected radially onto the surface (q / N(q): exact for a 1-homogeneous N), its
 * error bound, and the outward unit normal M^T grad N. */
static void superellipsoid_point(const real *s, const tr_ray *r, const tr_hit *h, real P[3],
                                 real err[3], real n[3]) {
    double x[3], q[3];
    for (int k = 0; k < 3; k++) x[k] = (double)r->o[k] + (double)h->t * r->d[k] - s[k];
    for (int i = 0; i < 3; i++) {
        const real *row = s + 3 + 3 * i;
        q[i] = row[0] * x[0] + row[1] * x[1] + (double)row[2] * x[2];
    }
    const double p1 = s[21], p2 = s[22];
    const double a[3] = { fabs(q[0]), fabs(q[1]), fabs(q[2]) };
    const double A = se_pnorm(a[0], a[1], p2, 1 / p2);
    const double N = se_pnorm(A, a[2], p1, 1 / p1);
    if (N > 0) for (int k = 0; k < 3; k++) q[k] /= N;
    /* grad N at q (on the surface, N = 1): dN/d|q_k|, signed. */
    double g[3];
    const double An = A / (N > 0 ? N : 1);
    const double dNdA = se_slope(An, p1 - 1, 1);
    for (int k = 0; k < 2; k++)
        g[k] = A > 0 ? dNdA * se_slope(a[k] / A, p2 - 1, 1) : 0;
    g[2] = se_slope(a[2] / (N > 0 ? N : 1), p1 - 1, 1);
    for (int k = 0; k < 3; k++) g[k] = copysign(g[k], q[k]);
    double wn[3], len2 = 0;
    for (int k = 0; k < 3; k++) {
        wn[k] = s[3 + k] * g[0] + s[6 + k] * g[1] + (double)s[9 + k] * g[2];   /* M^T g */
        len2 += wn[k] * wn[k];
    }
    if (!(len2 > 0) || !isfinite(len2)) {
        /* A cusp (exponent > 2 on a coordinate plane) or the centre: no gradient; use the
         * radial direction M^T q, which is outward on this star-shaped surface. */
        len2 = 0;
        for (int k = 0; k < 3; k++) {
            wn[k] = s[3 + k] * q[0] + s[6 + k] * q[1] + (double)s[9 + k] * q[2];
            len2 += wn[k] * wn[k];
        }
        if (!(len2 > 0)) { wn[0] = 0; wn[1] = 0; wn[2] = 1; len2 = 1; }
    }
    const double len = sqrt(len2);
    for (int k = 0; k < 3; k++) {
        const real *w = s + 12 + 3 * k;
        n[k] = (real)(wn[k] / len);
        P[k] = (real)(s[k] + (w[0] * q[0] + w[1] * q[1] + (double)w[2] * q[2]));
        /* The offset rule's bound (tr_prims.c): P's rounding to `real` and the float data's
         * W ~ M^-1 (8 ulps of the shape's position and extent), plus the next test's: the
         * double solve resolves g to a few ulps of A + H (also at p = 200: g is evaluated from
         * ratios <= 1) and q0 = M (o - c) rounds by ulps of |o - c|: 64 double ulps of both. */
        const double scale = fabs((double)s[k]) + fabs((double)w[0]) + fabs((double)w[1])
                           + fabs((double)w[2]);
        err[k] = (real)(GAMMA(8) * scale + 64 * DBL_EPSILON * scale);
    }
}
