/* accel_quadrant.c -- the paper's section 2.1: a static split of the area the objects occupy
 * on the projection plane into four quadrants, and the path finder of section 2.1.1.
 *
 * da Cunha & Freitas, "Aceleracao do metodo ray-tracing" (UFRGS, c. 1989), 2.1; the decisions
 * where the text is silent are in docs/accelerators.md, and experiments/quadrant_table.py checks
 * the path finder against an exact 2-D traversal.
 *
 * Frame. The projection plane is a parameter (plane = "xy", "yz" or "zx": in-plane axes u, v
 * and the projection axis w). The area is the (slightly padded) world box projected on it,
 * [U0, U1] x [V0, V1]; NS is the line u = uc, WE the line v = vc through its centre C. A cell is
 * a quadrant of the area extruded through the world box along w.
 *
 * Numbering (it is the one that makes the paper's table for quadrant 0 come out right):
 * quadrant k = (u >= uc) + 2 (v >= vc), so 0 is the (U0, V0) corner. The paper's y axis points
 * down the screen, so the edge v = V0 is "north": the interior vectors are S = +v (on the north
 * edge), N = -v (south edge), E = +u (west edge), W = -u (east edge). Quadrant 0 owns S and E,
 * 1 owns S and W, 2 owns N and E, 3 owns N and W.
 *
 * Storage: an object is listed in every quadrant its projected bounds overlap, in primitive
 * order; each reference carries a bit mask of the quadrants holding its object, so an object
 * already tested in an earlier quadrant of the ray's list is skipped (tested once per ray).
 *
 * plane = "screen" is the perspective reading: the paper's projection plane is the screen, seen
 * from the projection centre E (the camera's eye, given as eye_x..z with its forward_x..z and
 * up_x..z). NS and WE become the two planes through E and the point C of the screen at the
 * centre of the area the objects' bounds project to: NS holds the up direction, WE the right
 * direction. A cell is one of the four wedges they cut space into; a point P lies in wedge
 * (su(P) >= 0) + 2 (sv(P) >= 0), su and sv its signed distances to NS and WE. Each camera ray
 * starts on both planes and stays in the one wedge it moves into; any other ray crosses each
 * plane at most once (su, sv are linear along it), so its wedges are found from the two
 * crossing parameters, in order, instead of the paper's table.
 *
 * Stop rules: "exact" stops after a quadrant only if the nearest hit so far lies before the
 * ray leaves that quadrant; "paper" stops at the first quadrant of the list with any hit, as
 * the paper writes (it can return a farther object than brute force: that is its cost).
 */

typedef struct {
    int empty;
    int paper;                     /* stop_rule: 0 exact, 1 paper */
    int au, av, aw;                /* plane axes u, v; projection axis w */
    tr_box box;                    /* padded world box: the cells' extent */
    real uc, vc;                   /* the centre C */
    real u0, v0, inv_du, inv_dv;   /* the area's corner and 1 / its extent (for t and q) */
    real pad;                      /* storage padding (scale-aware rounding slack) */
    int32_t first[5];              /* quadrant k: refs first[k] .. first[k+1] - 1 */
    int32_t *idx;                  /* primitive of each reference */
    uint8_t *mask;                 /* quadrants holding that primitive (bit k = quadrant k) */
    int32_t *extra, nextra;        /* primitives with unusable bounds: tested for every ray */
    int screen;                    /* plane = "screen": the wedges around the eye */
    real eye[3], n1[3], n2[3];     /* screen: E and the unit normals of NS and WE */
} quad;

#define QUAD_INF ((real)INFINITY)

/* The ray's parameter interval inside the box, clipped to [t0, t1]; 0 if empty. */
static int quad_clip(const tr_box *b, const tr_ray *r, real t0, real t1, real *te, real *tx) {
    for (int k = 0; k < 3; k++) {
        if (cells_parallel(r, k)) {
            if (r->o[k] < b->lo[k] || r->o[k] > b->hi[k]) return 0;
            continue;
        }
        real a = (b->lo[k] - r->o[k]) * r->inv[k], c = (b->hi[k] - r->o[k]) * r->inv[k];
        if (a > c) { real s = a; a = c; c = s; }
        if (a > t0) t0 = a;
        if (c < t1) t1 = c;
    }
    *te = t0; *tx = t1;
    return t0 <= t1;
}

static real quad_dot(const real a[3], const real b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static int quad_unit(real a[3]) {
    const real l = sqrt(quad_dot(a, a));
    if (!(l > 0) || !isfinite(l)) return 0;
    for (int k = 0; k < 3; k++) a[k] /= l;
    return 1;
}

/* The range of n . (x - E) over the box b (n . x is linear: its extremes are at corners). */
static void quad_range(const quad *Q, const real n[3], const tr_box *b, real *lo, real *hi) {
    real a = -quad_dot(n, Q->eye), c = a;
    for (int k = 0; k < 3; k++) {
        const real x = n[k] * b->lo[k], y = n[k] * b->hi[k];
        a += x < y ? x : y;
        c += x < y ? y : x;
    }
    *lo = a; *hi = c;
}

/* plane = "screen": E, and NS and WE through E and the centre C of the objects' projected
 * area on the screen (the corners of their bounds in front of the eye). */
static tr_status quad_screen(quad *Q, const tr_scene *s, const tr_params *p, const tr_box *world, char *err) {
    real f[3], up[3], r[3], u[3];
    static const char *const eye[3] = { "eye_x", "eye_y", "eye_z" };
    static const char *const fwd[3] = { "forward_x", "forward_y", "forward_z" };
    static const char *const upn[3] = { "up_x", "up_y", "up_z" };
    for (int k = 0; k < 3; k++) {
        Q->eye[k] = (real)tr_param(p, eye[k]); f[k] = (real)tr_param(p, fwd[k]); up[k] = (real)tr_param(p, upn[k]);
    }
    r[0] = f[1] * up[2] - f[2] * up[1]; r[1] = f[2] * up[0] - f[0] * up[2]; r[2] = f[0] * up[1] - f[1] * up[0];
    if (!quad_unit(f) || !quad_unit(r)) {
        snprintf(err, TR_ERRLEN, "plane=\"screen\" needs a non-zero forward_x..z and an up_x..z not "
                 "parallel to it, got forward (%g, %g, %g), up (%g, %g, %g)", tr_param(p, fwd[0]),
                 tr_param(p, fwd[1]), tr_param(p, fwd[2]), tr_param(p, upn[0]), tr_param(p, upn[1]),
                 tr_param(p, upn[2]));
        return TR_ERR_VALUE;
    }
    u[0] = r[1] * f[2] - r[2] * f[1]; u[1] = r[2] * f[0] - r[0] * f[2]; u[2] = r[0] * f[1] - r[1] * f[0];
    real xlo = QUAD_INF, xhi = -QUAD_INF, ylo = QUAD_INF, yhi = -QUAD_INF;
    for (int32_t i = 0; i < s->nprims; i++) {
        const tr_box *b = &s->bounds[i];
        if (!cells_bounded(b)) continue;
        for (int c = 0; c < 8; c++) {
            real d[3];
            for (int k = 0; k < 3; k++) d[k] = ((c >> k) & 1 ? b->hi[k] : b->lo[k]) - Q->eye[k];
            const real z = quad_dot(d, f);
            if (!(z > 0)) continue;
            const real x = quad_dot(d, r) / z, y = quad_dot(d, u) / z;
            xlo = x < xlo ? x : xlo; xhi = x > xhi ? x : xhi;
            ylo = y < ylo ? y : ylo; yhi = y > yhi ? y : yhi;
        }
    }
    const real xc = xlo <= xhi ? (real)0.5 * (xlo + xhi) : 0, yc = ylo <= yhi ? (real)0.5 * (ylo + yhi) : 0;
    for (int k = 0; k < 3; k++) { Q->n1[k] = r[k] - xc * f[k]; Q->n2[k] = u[k] - yc * f[k]; }
    quad_unit(Q->n1);
    quad_unit(Q->n2);
    /* The signed distances carry the rounding of E's coordinates as well as the world's. */
    real m = 0;
    for (int k = 0; k < 3; k++) m = rmax(m, fabs(Q->eye[k]));
    Q->pad = 2 * (cells_pad(world) + 64 * REAL_EPS * m);
    Q->screen = 1;
    return TR_OK;
}

static void quad_free(void *state) {
    quad *Q = state;
    if (!Q) return;
    free(Q->idx); free(Q->mask); free(Q->extra); free(Q);
}

static tr_status quad_build(const tr_scene *s, const tr_params *p, void **state,
                            tr_build_stats *st, char *err) {
    quad *Q = calloc(1, sizeof *Q);
    if (!Q) return TR_ERR_NOMEM;
    Q->paper = (int)tr_param(p, "stop_rule") == 1;
    const int plane = (int)tr_param(p, "plane");           /* xy | yz | zx | screen */
    Q->au = plane % 3; Q->av = (plane + 1) % 3; Q->aw = (plane + 2) % 3;
    const int32_t n = s->nprims;
    tr_box world;
    Q->extra = malloc((n ? n : 1) * sizeof *Q->extra);
    if (!Q->extra) { quad_free(Q); return TR_ERR_NOMEM; }
    Q->nextra = cells_split(s, &world, Q->extra);
    if (Q->nextra == n) {
        Q->empty = 1;
        *state = Q;
        cells_stats_unbounded(st, 4, Q->nextra);
        return TR_OK;
    }
    const int u = Q->au, v = Q->av;
    Q->pad = cells_pad(&world);
    Q->box = world;
    for (int k = 0; k < 3; k++) { Q->box.lo[k] -= Q->pad; Q->box.hi[k] += Q->pad; }
    Q->uc = (real)0.5 * (Q->box.lo[u] + Q->box.hi[u]);
    Q->vc = (real)0.5 * (Q->box.lo[v] + Q->box.hi[v]);
    Q->u0 = Q->box.lo[u]; Q->v0 = Q->box.lo[v];
    Q->inv_du = 1 / (Q->box.hi[u] - Q->box.lo[u]);
    Q->inv_dv = 1 / (Q->box.hi[v] - Q->box.lo[v]);
    if (plane == 3) {
        const tr_status e = quad_screen(Q, s, p, &world, err);
        if (e != TR_OK) { quad_free(Q); return e; }
    }

    /* Which quadrants each object's projected bounds overlap (closed, padded). */
    uint8_t *pm = malloc(n);
    if (!pm) { quad_free(Q); return TR_ERR_NOMEM; }
    int32_t count[4] = { 0, 0, 0, 0 };
    for (int32_t i = 0; i < n; i++) {
        const tr_box *b = &s->bounds[i];
        if (!cells_bounded(b)) { pm[i] = 0; continue; }
        int ulo, uhi, vlo, vhi;
        if (Q->screen) {
            real a, c;
            quad_range(Q, Q->n1, b, &a, &c);
            ulo = a <= Q->pad; uhi = c >= -Q->pad;
            quad_range(Q, Q->n2, b, &a, &c);
            vlo = a <= Q->pad; vhi = c >= -Q->pad;
        } else {
            ulo = b->lo[u] - Q->pad <= Q->uc; uhi = b->hi[u] + Q->pad >= Q->uc;
            vlo = b->lo[v] - Q->pad <= Q->vc; vhi = b->hi[v] + Q->pad >= Q->vc;
        }
        uint8_t m = 0;
        for (int k = 0; k < 4; k++) {
            const int in_u = (k & 1) ? uhi : ulo, in_v = (k & 2) ? vhi : vlo;
            if (in_u && in_v) { m |= (uint8_t)(1 << k); count[k]++; }
        }
        pm[i] = m;
    }
    Q->first[0] = 0;
    for (int k = 0; k < 4; k++) Q->first[k + 1] = Q->first[k] + count[k];
    const int32_t nref = Q->first[4];
    Q->idx = malloc((nref ? nref : 1) * sizeof *Q->idx);
    Q->mask = malloc(nref ? nref : 1);
    if (!Q->idx || !Q->mask) { free(pm); quad_free(Q); return TR_ERR_NOMEM; }
    int32_t fill[4] = { Q->first[0], Q->first[1], Q->first[2], Q->first[3] };
    for (int32_t i = 0; i < n; i++)
        for (int k = 0; k < 4; k++)
            if (pm[i] & (1 << k)) { Q->idx[fill[k]] = i; Q->mask[fill[k]++] = pm[i]; }
    free(pm);

    *state = Q;
    int32_t most = 0;
    for (int k = 0; k < 4; k++) most = count[k] > most ? count[k] : most;
    tr_stat(st, "nodes", 1);
    tr_stat(st, "leaves", 4);
    tr_stat(st, "max_depth", 1);
    tr_stat(st, "refs", nref);
    tr_stat(st, "max_leaf_objects", most);
    tr_stat(st, "unbounded", Q->nextra);
    tr_stat(st, "memory", (double)sizeof *Q + (double)nref * (sizeof(int32_t) + 1));
    return TR_OK;
}

/* The path finder (paper 2.1.1), for any origin quadrant: the quadrants the ray crosses, in
 * order, from the point where it enters the cells (parameter te). list[i] are quadrants;
 * bound[i] is the ray parameter where it leaves list[i] for list[i + 1].
 *
 * The paper's table is written for quadrant 0; quadrant k is quadrant 0 mirrored in u when
 * bit 0 of k is set and in v when bit 1 is set, which turns E into W, S into N, t into 1 - t,
 * q into 1 - q and quadrant j into j ^ k. The branches follow the paper's (docs/accelerators.md
 * writes the four tables out and marks the rows the paper leaves open; these are completed). */
static int quad_path(const quad *Q, const tr_ray *r, real te, int list[3], real bound[2]) {
    const int u = Q->au, v = Q->av;
    const int par_u = cells_parallel(r, u), par_v = cells_parallel(r, v);
    const real du = par_u ? 0 : r->d[u], dv = par_v ? 0 : r->d[v];
    /* The origin quadrant: where the ray enters the cells; a point on NS or WE belongs to the
     * side the ray moves into (to the high side if it runs along the line). */
    const real pu = r->o[u] + te * r->d[u], pv = r->o[v] + te * r->d[v];
    const int bu = pu > Q->uc || (pu == Q->uc && !signbit(du));
    const int bv = pv > Q->vc || (pv == Q->vc && !signbit(dv));
    const int k = bu | bv << 1;
    list[0] = k;
    /* v . E (or v . W) and v . S (or v . N): the origin quadrant's two interior vectors. */
    const real vE = bu ? -du : du, vS = bv ? -dv : dv;
    if (vS <= 0 && vE <= 0) return 1;       /* heads out of the area, or along w: own quadrant */
    /* Where the ray meets NS and WE: ray parameters, and the paper's t (along NS) and q (along
     * WE), measured in quadrant 0's frame. A line the ray runs parallel to is never met. */
    const real sNS = par_u ? QUAD_INF : (Q->uc - r->o[u]) * r->inv[u];
    const real sWE = par_v ? QUAD_INF : (Q->vc - r->o[v]) * r->inv[v];
    real t = QUAD_INF, q = QUAD_INF;
    if (!par_u) { t = (r->o[v] + sNS * r->d[v] - Q->v0) * Q->inv_dv; if (bv) t = 1 - t; }
    if (!par_v) { q = (r->o[u] + sWE * r->d[u] - Q->u0) * Q->inv_du; if (bu) q = 1 - q; }

    if (vS < 0) {                           /* se v.S < 0: se t > 0 {0,1} senao {0} */
        if (t > 0) { list[1] = k ^ 1; bound[0] = sNS; return 2; }
        return 1;
    }
    if (vE < 0) {                           /* se v.E < 0: se q > 0 {0,2} senao {0} */
        if (q > 0) { list[1] = k ^ 2; bound[0] = sWE; return 2; }
        return 1;
    }
    /* Both products >= 0, not both 0. Completed rows: a ray parallel to WE (v.S = 0) crosses
     * only NS, one parallel to NS (v.E = 0) only WE. */
    if (vS == 0) { list[1] = k ^ 1; bound[0] = sNS; return 2; }
    if (vE == 0) { list[1] = k ^ 2; bound[0] = sWE; return 2; }
    /* se t = q = 0.5 {0,3}: NS and WE met at the same point, C. The paper's t < 0.5 (NS met
     * first) and q < 0.5 (WE first) are decided on the ray parameters, the same conditions in
     * exact arithmetic, so that rounding cannot make both or neither hold. */
    if (sNS == sWE) { list[1] = k ^ 3; bound[0] = sNS; return 2; }
    if (sNS < sWE) {                        /* 0 < t < 0.5: 0.5 < q <= 1 {0,1,3}; q > 1 {0,1} */
        list[1] = k ^ 1; bound[0] = sNS;
        if (q <= 1) { list[2] = k ^ 3; bound[1] = sWE; return 3; }
        return 2;
    }
    list[1] = k ^ 2; bound[0] = sWE;        /* 0 <= q < 0.5: 0.5 < t <= 1 {0,2,3}; t > 1 {0,2} */
    if (t <= 1) { list[2] = k ^ 3; bound[1] = sNS; return 3; }
    return 2;
}

/* plane = "screen": the wedges the ray crosses from parameter te, in order (as quad_path). su
 * and sv are linear along the ray, so it crosses NS and WE at most once each; a point on a
 * plane belongs to the side the ray moves into. */
static int quad_path_screen(const quad *Q, const tr_ray *r, int list[3], real bound[2], real te) {
    real oe[3];
    for (int k = 0; k < 3; k++) oe[k] = r->o[k] - Q->eye[k];
    const real du = quad_dot(r->d, Q->n1), dv = quad_dot(r->d, Q->n2);
    const real au = quad_dot(oe, Q->n1), av = quad_dot(oe, Q->n2);
    const real pu = au + te * du, pv = av + te * dv;     /* camera rays: oe = 0, exact signs */
    const int bu = pu > 0 || (pu == 0 && !signbit(du));
    const int bv = pv > 0 || (pv == 0 && !signbit(dv));
    const int k = bu | bv << 1;
    list[0] = k;
    const int cu = bu ? du < 0 : du > 0, cv = bv ? dv < 0 : dv > 0;   /* heads for the other side */
    const real sNS = cu ? -au / du : QUAD_INF, sWE = cv ? -av / dv : QUAD_INF;
    if (!cu && !cv) return 1;
    if (cu && cv && sNS == sWE) { list[1] = k ^ 3; bound[0] = sNS; return 2; }
    const int first = cu && (!cv || sNS < sWE) ? 1 : 2;
    list[1] = k ^ first; bound[0] = first == 1 ? sNS : sWE;
    if (!(cu && cv)) return 2;
    list[2] = k ^ 3; bound[1] = first == 1 ? sWE : sNS;
    return 3;
}

/* Walk one ray's quadrants. any = 1: stop at the first hit (occlusion). */
static void quad_walk(const quad *Q, const tr_scene *s, const tr_ray *r, tr_hit *h,
                      tr_counters *c, int any) {
    real te, tx;
    if (Q->empty || !quad_clip(&Q->box, r, r->tnear, h->t, &te, &tx)) return;
    int list[3];
    real bound[2];
    const int n = Q->screen ? quad_path_screen(Q, r, list, bound, te) : quad_path(Q, r, te, list, bound);
    unsigned visited = 0;
    real tin = te;
    for (int i = 0; i < n; i++) {
        /* The rest of the list lies beyond the cells' exit or beyond a hit already found. */
        if (tin > tx || (h->prim >= 0 && tin > h->t)) break;
        const int k = list[i];
        const real tout = i + 1 < n ? bound[i] : tx;
        c->nodes++; c->cells++;
        int found = 0;
        for (int32_t j = Q->first[k]; j < Q->first[k + 1]; j++) {
            if (Q->mask[j] & visited) continue;          /* tested in an earlier quadrant */
            c->prims++;
            found |= prim_intersect(s, Q->idx[j], r, h);
            if (any && found) return;
        }
        visited |= 1u << k;
        if (Q->paper && found) return;                   /* paper: first quadrant with a hit */
        if (h->prim >= 0 && h->t < tout - cells_margin(tout)) return;   /* exact */
        if (tout > tin) tin = tout;
    }
}

static void quad_trace(const quad *Q, const tr_scene *s, const tr_ray *r, tr_hit *h,
                       tr_counters *c, int any) {
    quad_walk(Q, s, r, h, c, any);
    cells_test_extra(s, Q->extra, Q->nextra, r, h, c, any);
}

static void quad_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                           tr_hit *hits, tr_counters *c) {
    for (int j = 0; j < n; j++) quad_trace(state, s, &rays[j], &hits[j], &c[j], 0);
}

static void quad_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          uint8_t *blocked, tr_counters *c) {
    for (int j = 0; j < n; j++) {
        tr_hit h = { rays[j].tfar, 0, 0, -1 };
        quad_trace(state, s, &rays[j], &h, &c[j], 1);
        blocked[j] = h.prim >= 0;
    }
}

static const tr_param_def quad_params[] = {
    { "stop_rule", TR_PARAM_CHOICE, 0, 0, 0, "exact|paper",
      "exact: stop after a quadrant only if the hit lies inside it (always correct); "
      "paper: stop at the first quadrant with any hit (the paper's rule)" },
    { "plane", TR_PARAM_CHOICE, 0, 0, 0, "xy|yz|zx|screen",
      "projection plane (in-plane axes u, v); xy is the image plane of a camera looking along z; "
      "screen: the camera's screen in perspective, split by two planes through the eye" },
    { "eye_x", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the projection centre (the camera's eye), x" },
    { "eye_y", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the projection centre, y" },
    { "eye_z", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the projection centre, z" },
    { "forward_x", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the camera's viewing direction, x" },
    { "forward_y", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the viewing direction, y" },
    { "forward_z", TR_PARAM_REAL, -1, -1e30, 1e30, NULL, "plane=screen: the viewing direction, z" },
    { "up_x", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the camera's up direction, x" },
    { "up_y", TR_PARAM_REAL, 1, -1e30, 1e30, NULL, "plane=screen: the up direction, y" },
    { "up_z", TR_PARAM_REAL, 0, -1e30, 1e30, NULL, "plane=screen: the up direction, z" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_quadrant) = {
    { "quadrant", "the paper's four quadrants of the projection plane (section 2.1)", quad_params },
    quad_build, quad_intersect, quad_occluded, quad_free
};
