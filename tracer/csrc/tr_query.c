/* tr_query.c -- batches of closest-hit and any-hit queries over the thread pool.
 *
 * Rays arrive in float64 with any length; each is normalised here (its length kept), rounded
 * to `real`, and handed to the accelerator in small batches. Non-finite or zero rays are
 * misses. t goes back in units of the caller's direction length. */

#define RAY_BATCH 64

static inline double query_clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Unit-length ray from float64 input; 0 if the ray is not valid (NaN/inf, zero direction). */
static int ray_init(tr_ray *r, const double o[3], const double d[3], double tnear, double tfar,
                    double *len) {
    double m = 0;
    for (int k = 0; k < 3; k++) {
        if (!isfinite(o[k]) || !isfinite(d[k])) return 0;
        const double a = fabs(d[k]);
        if (a > m) m = a;                  /* (libm's fmax is a call; NaN is excluded above) */
    }
    if (m == 0 || isnan(tnear) || isnan(tfar)) return 0;
    /* Length without overflow or underflow: scale by the largest component first. */
    const double s0 = d[0] / m, s1 = d[1] / m, s2 = d[2] / m;
    const double q = sqrt(s0 * s0 + s1 * s1 + s2 * s2), l = m * q;
    if (!isfinite(l)) return 0;            /* longer than DBL_MAX */
    const double dn[3] = { s0 / q, s1 / q, s2 / q };
    for (int k = 0; k < 3; k++) {
        r->o[k] = (real)o[k];
        r->d[k] = (real)dn[k];
        if (!isfinite(r->o[k])) return 0;
    }
    /* The kernel's interval lies inside the caller's: tnear rounds up, tfar down, and tfar is
     * capped where t (kernel t / l) would overflow double (a direction of length < ~1e-308 with
     * tfar = inf). A hit's t is then finite and the caller's [tnear, tfar] holds it, and
     * intersect and occluded answer for the same interval. */
    const double tn = tnear * l, tcap = DBL_MAX * (1 - 4 * DBL_EPSILON) * l;
    const double tf = tfar * l < tcap ? tfar * l : tcap;
    r->tnear = (real)tn;
    if ((double)r->tnear < tn) r->tnear = real_nextafter(r->tnear, (real)INFINITY);
    if (tf >= REAL_MAX) r->tfar = REAL_MAX;         /* the usual tfar = inf, without a call */
    else {
        r->tfar = (real)tf;
        if ((double)r->tfar > tf) r->tfar = real_nextafter(r->tfar, -(real)INFINITY);
    }
    if (!(r->tnear <= r->tfar)) return 0;
    ray_slab_setup(r);
    triangle_ray_setup(r);
    *len = l;
    return 1;
}

typedef struct {
    const tr_scene *s;
    const tr_accel *acc;
    const void *state;
    const tr_rays_in *in;
    tr_hits_out *out;
    uint8_t *blocked;
} query_ctx;

/* The t and ng of a triangle hit are computed again from its vertices, which in a large mesh
 * are far from anything the traversal touched: a cache miss per hit, to the face and then to
 * its vertices. Their loads are started here for the whole batch, faces first, so that the
 * misses of different rays overlap instead of coming one after another. */
static void prefetch_hit_triangles(const tr_scene *s, const tr_hit *hits, int n) {
#if defined(__GNUC__)
    for (int j = 0; j < n; j++) {
        if (hits[j].prim < 0) continue;
        const tr_geom *g = &s->geoms[scene_geom_of(s, hits[j].prim)];
        if (g->kind == TR_GEOM_MESH) __builtin_prefetch(g->faces + 3 * (int64_t)(hits[j].prim - g->prim0));
    }
    for (int j = 0; j < n; j++) {
        if (hits[j].prim < 0) continue;
        const tr_geom *g = &s->geoms[scene_geom_of(s, hits[j].prim)];
        if (g->kind != TR_GEOM_MESH) continue;
        const int32_t *f = g->faces + 3 * (int64_t)(hits[j].prim - g->prim0);
        for (int c = 0; c < 3; c++) scene_prefetch_vertex(g, f[c]);
    }
#endif
}

static void intersect_range(void *vctx, int64_t begin, int64_t end, int tid) {
    query_ctx *q = vctx;
    const tr_rays_in *in = q->in;
    tr_hits_out *out = q->out;
    tr_ray rays[RAY_BATCH]; tr_hit hits[RAY_BATCH]; tr_counters cnt[RAY_BATCH];
    double len[RAY_BATCH]; int64_t id[RAY_BATCH];
    for (int64_t i = begin; i < end;) {
        int n = 0;
        for (; i < end && n < RAY_BATCH; i++) {
            out->t[i] = INFINITY; out->geom_id[i] = -1; out->prim_id[i] = -1;
            out->u[i] = 0; out->v[i] = 0;
            out->ng[3 * i] = out->ng[3 * i + 1] = out->ng[3 * i + 2] = 0;
            if (out->nodes) out->nodes[i] = out->cells[i] = out->prims[i] = 0;
            if (out->extra) memset(out->extra + TR_MAX_EXTRA_COUNTERS * i, 0, sizeof cnt[0].extra);
            if (!ray_init(&rays[n], in->o + 3 * i, in->d + 3 * i, in->tnear[i], in->tfar[i], &len[n]))
                continue;
            hits[n] = (tr_hit){ rays[n].tfar, 0, 0, -1 };
            cnt[n] = (tr_counters){ 0 };
            id[n++] = i;
        }
        if (n == 0) continue;
        q->acc->intersect(q->state, q->s, rays, n, hits, cnt);
        prefetch_hit_triangles(q->s, hits, n);
        for (int j = 0; j < n; j++) {
            const int64_t k = id[j];
            if (out->nodes) { out->nodes[k] = cnt[j].nodes; out->cells[k] = cnt[j].cells; out->prims[k] = cnt[j].prims; }
            if (out->extra) memcpy(out->extra + TR_MAX_EXTRA_COUNTERS * k, cnt[j].extra, sizeof cnt[j].extra);
            if (hits[j].prim < 0) continue;
            const int32_t p = hits[j].prim, g = scene_geom_of(q->s, p);
            real t = hits[j].t, buf[9];
            int kind;
            const real *data = prim_data(q->s, p, &kind, buf);
            if (kind == TR_GEOM_MESH) t = triangle_refine_t(data, &rays[j], t);
            /* Clamp away the rounding of the division (and of the refinement): the kernel kept
             * t in the interval. */
            out->t[k] = query_clamp((double)t / len[j], in->tnear[k], in->tfar[k]);
            out->geom_id[k] = g;
            out->prim_id[k] = q->s->geoms[g].kind == TR_GEOM_MESH ? p - q->s->geoms[g].prim0 : 0;
            out->u[k] = hits[j].u; out->v[k] = hits[j].v;
            real ng[3];
            prim_api_normal(kind, data, &rays[j], &hits[j], ng);
            for (int c = 0; c < 3; c++) out->ng[3 * k + c] = ng[c];
        }
    }
}

static void occluded_range(void *vctx, int64_t begin, int64_t end, int tid) {
    query_ctx *q = vctx;
    const tr_rays_in *in = q->in;
    tr_ray rays[RAY_BATCH]; uint8_t blk[RAY_BATCH]; tr_counters cnt[RAY_BATCH];
    double len; int64_t id[RAY_BATCH];
    for (int64_t i = begin; i < end;) {
        int n = 0;
        for (; i < end && n < RAY_BATCH; i++) {
            q->blocked[i] = 0;
            if (!ray_init(&rays[n], in->o + 3 * i, in->d + 3 * i, in->tnear[i], in->tfar[i], &len))
                continue;
            cnt[n] = (tr_counters){ 0 };
            id[n++] = i;
        }
        if (n == 0) continue;
        q->acc->occluded(q->state, q->s, rays, n, blk, cnt);
        for (int j = 0; j < n; j++) q->blocked[id[j]] = blk[j];
    }
}

/* An accelerator instance: its table and its state. */
typedef struct { const tr_accel *acc; void *state; } accel_handle;

static const tr_accel *accel_table(int index) {
    const tr_accel_entry *e = tr_accel_at(index);
    return e->kind == TR_ACCEL_PLUGIN ? &TR_SUF(tr_accel_plugin) : e->impl[TR_PRECISION == 64];
}

/* A build sees the scene with its primitives' boxes, made for it and freed after (the scene
 * does not keep them: tr_kernel.h). The parallel builds (build_threads: the BVH) make their
 * records from prim_bounds on their threads and see no boxes. */
tr_status TR_SUF(tr_accel_build)(const void *scene, int index, const tr_params *p, int nthreads,
                                 void **out, tr_build_stats *st, char *err) {
    *out = NULL;
    accel_handle *h = calloc(1, sizeof *h);
    if (!h) return TR_ERR_NOMEM;
    h->acc = accel_table(index);
    tr_scene s = *(const tr_scene *)scene;        /* the scene with its boxes, for the build */
    s.bounds = NULL;
    if (h->acc->build_threads) {                  /* the BVH: its records from prim_bounds */
        tr_status rc = h->acc->build_threads(&s, p, nthreads, &h->state, st, err);
        if (rc != TR_OK) { free(h); return rc; }
        *out = h;
        return TR_OK;
    }
    tr_box *bounds = scene_new_bounds(&s);
    if (!bounds) { free(h); return TR_ERR_NOMEM; }
    s.bounds = bounds;
    tr_status rc = h->acc->build(&s, p, &h->state, st, err);
    scene_free_bounds(&s, bounds);
    if (rc != TR_OK) { free(h); return rc; }
    /* The boxes live through the whole build: part of its peak. */
    for (int i = 0; i < st->n; i++)
        if (strcmp(st->name[i], "build_memory") == 0) st->value[i] += (double)s.nprims * sizeof *bounds;
    *out = h;
    return TR_OK;
}

tr_status TR_SUF(tr_tree_build)(const void *scene, const tr_tree_desc *t, void **out,
                                tr_build_stats *st, char *err) {
    *out = NULL;
    accel_handle *h = calloc(1, sizeof *h);
    if (!h) return TR_ERR_NOMEM;
    h->acc = &TR_SUF(tr_accel_tree);
    tr_scene s = *(const tr_scene *)scene;
    tr_box *bounds = scene_new_bounds(&s);
    if (!bounds) { free(h); return TR_ERR_NOMEM; }
    s.bounds = bounds;
    tr_status rc = tree_build(&s, t, &h->state, st, err);
    scene_free_bounds(&s, bounds);
    if (rc != TR_OK) { free(h); return rc; }
    *out = h;
    return TR_OK;
}

void TR_SUF(tr_accel_free)(void *ptr) {
    accel_handle *h = ptr;
    if (!h) return;
    h->acc->free(h->state);
    free(h);
}

tr_status TR_SUF(tr_intersect)(const void *scene, const void *accel, const tr_rays_in *in,
                               tr_hits_out *out, int nthreads, tr_interrupt *intr) {
    const accel_handle *h = accel;
    query_ctx q = { scene, h->acc, h->state, in, out, NULL };
    return tr_parallel_for(in->n, 4 * RAY_BATCH, nthreads, 0, intersect_range, &q, intr);
}

tr_status TR_SUF(tr_occluded)(const void *scene, const void *accel, const tr_rays_in *in,
                              uint8_t *blocked, int nthreads, tr_interrupt *intr) {
    const accel_handle *h = accel;
    query_ctx q = { scene, h->acc, h->state, in, NULL, blocked };
    return tr_parallel_for(in->n, 4 * RAY_BATCH, nthreads, 0, occluded_range, &q, intr);
}

/* Spawn points: for each ray's closest hit, the origin a secondary ray leaving in direction
 * w[i] starts from (the renderer's offset rule); NaN where the ray misses. Lets tests and
 * experiments check self-intersection with exactly the renderer's rule. */
typedef struct { query_ctx q; const double *w; double *spawn; } spawn_ctx;

static void spawn_range(void *vctx, int64_t begin, int64_t end, int tid) {
    spawn_ctx *sc = vctx;
    const tr_rays_in *in = sc->q.in;
    for (int64_t i = begin; i < end; i++) {
        double *out = sc->spawn + 3 * i;
        out[0] = out[1] = out[2] = NAN;
        tr_ray r;
        double len;
        if (!ray_init(&r, in->o + 3 * i, in->d + 3 * i, in->tnear[i], in->tfar[i], &len)) continue;
        tr_hit h = { r.tfar, 0, 0, -1 };
        tr_counters c = { 0 };
        sc->q.acc->intersect(sc->q.state, sc->q.s, &r, 1, &h, &c);
        if (h.prim < 0) continue;
        tr_surface sf;
        prim_surface(sc->q.s, &r, &h, &sf);
        real w[3] = { (real)sc->w[3 * i], (real)sc->w[3 * i + 1], (real)sc->w[3 * i + 2] }, o[3];
        offset_origin(&sf, w, o);
        for (int k = 0; k < 3; k++) out[k] = o[k];
    }
}

tr_status TR_SUF(tr_spawn)(const void *scene, const void *accel, const tr_rays_in *in,
                           const double *w, double *spawn, int nthreads, tr_interrupt *intr) {
    const accel_handle *h = accel;
    spawn_ctx sc = { { scene, h->acc, h->state, in, NULL, NULL }, w, spawn };
    return tr_parallel_for(in->n, 4 * RAY_BATCH, nthreads, 0, spawn_range, &sc, intr);
}
