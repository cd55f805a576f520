/* tr_render.c -- the Whitted renderer (DESIGN.md section 4).
 *
 * Per camera sample: the closest hit; direct light from every point light through one shadow
 * ray each (every surface, glass too, is opaque to shadow rays); then, while depth < max_depth,
 * the perfect mirror reflection and the refraction, recursively. Radiance is linear RGB in
 * double whatever the geometric precision; a miss is black.
 *
 * Adaptive depth control (Hall & Greenberg 1983): a specular branch whose throughput (the
 * product of the weights along its path, largest RGB component) falls below min_weight is not
 * traced; it could add at most min_weight times the radiance it would have brought. This
 * bounds the ray tree when glass splits every ray in two (a glass object in a mirror box at
 * max_depth 50); min_weight = 0 traces the whole tree, as Mitsuba's Whitted integrator does.
 *
 * The recursion takes one stack frame of trace() per bounce: max_depth is at most TR_MAX_DEPTH
 * (tr_core.h), and the render runs on threads whose stack holds RENDER_STACK_BASE plus
 * RENDER_STACK_PER_BOUNCE per bounce (trace's frame is ~0.8 KB at -O3 and ~1.8 KB under ASan;
 * the base covers the accelerators' walks and the primitive tests at the deepest bounce): the
 * caller's own and the workers' when they have it and a chunk of pixels cannot take long, else
 * worker threads with that stack while the caller waits and polls.
 * Interruption: every ray first checks the caller's cancel flag (tr_interrupt), so that even a
 * single pixel whose ray tree is astronomically large stops at once; the image is then void.
 */

#define TR_PI 3.14159265358979323846
#define RENDER_STACK_BASE (1 << 20)
#define RENDER_STACK_PER_BOUNCE 4096
#define RENDER_CALLER_RAYS (1 << 20)
#define RENDER_CHUNK 16          /* pixels a chunk of the thread pool */

typedef struct {
    const tr_scene *s;
    const tr_accel *acc;
    const void *state;
    const tr_render_desc *rd;
    float *image;
    tr_render_stats *stats;     /* one per thread */
    const atomic_int *cancel;   /* NULL, or set when the caller asks to stop */
} render_ctx;

/* A ray from the renderer's own arithmetic; 0 (a miss) if it is not valid. As in
 * tr_query.c's ray_init, a ray with a NaN or infinite origin or direction component, or a
 * zero direction, never reaches an accelerator: a camera frame that overflowed, or a
 * shading normal from float normals that overflowed to inf, gives such rays. */
static int ray_make(tr_ray *r, const real o[3], const real d[3], real tfar) {
    for (int k = 0; k < 3; k++) {
        if (!isfinite(o[k]) || !isfinite(d[k])) return 0;
        r->o[k] = o[k];
        r->d[k] = d[k];
    }
    if (d[0] == 0 && d[1] == 0 && d[2] == 0) return 0;
    if (!(tfar > 0)) return 0;
    r->tnear = 0;
    r->tfar = tfar;
    ray_slab_setup(r);
    triangle_ray_setup(r);
    return 1;
}

static void add_counters(tr_render_stats *st, const tr_counters *c) {
    st->nodes += c->nodes; st->cells += c->cells; st->prims += c->prims;
}

/* Exact unpolarised Fresnel reflectance of a dielectric interface (Mitsuba's fresnel()).
 * cos_i is measured against the outward normal (negative: the ray leaves the object).
 * Returns R; sets cos_t (signed as Mitsuba: opposite to cos_i) and eta_ti. */
static double fresnel_dielectric(double cos_i, double eta, double *cos_t, double *eta_ti) {
    const int outside = cos_i >= 0;
    const double eta_it = outside ? eta : 1 / eta;
    *eta_ti = outside ? 1 / eta : eta;
    const double cos_t_sqr = 1 - (*eta_ti) * (*eta_ti) * (1 - cos_i * cos_i);
    const double ci = fabs(cos_i), ct = sqrt(fmax(0.0, cos_t_sqr));
    *cos_t = outside ? -ct : ct;
    if (cos_t_sqr <= 0) return 1;          /* total internal reflection */
    if (eta == 1) return 0;                /* index matched: no interface */
    if (ci == 0) return 1;
    const double a_s = (eta_it * ct - ci) / (eta_it * ct + ci);
    const double a_p = (eta_it * ci - ct) / (eta_it * ci + ct);
    return 0.5 * (a_s * a_s + a_p * a_p);
}

static double max3(double a, double b, double c) { return a > b ? (a > c ? a : c) : (b > c ? b : c); }

static void shade(const render_ctx *c, tr_render_stats *st, const tr_ray *r, tr_hit h,
                  const real d[3], int depth, double weight, double L[3]);

/* Radiance along the ray from o in the unit direction d (a secondary ray: the camera rays of a
 * batch go through render_batch). */
static void trace(const render_ctx *c, tr_render_stats *st, const real o[3], const real d[3],
                  int depth, double weight, double L[3]) {
    L[0] = L[1] = L[2] = 0;
    if (c->cancel && atomic_load_explicit(c->cancel, memory_order_relaxed)) return;
    tr_ray r;
    if (!ray_make(&r, o, d, INFINITY)) return;
    tr_hit h = { r.tfar, 0, 0, -1 };
    tr_counters cnt = { 0 };
    c->acc->intersect(c->state, c->s, &r, 1, &h, &cnt);
    add_counters(st, &cnt);
    if (h.prim < 0) return;
    shade(c, st, &r, h, d, depth, weight, L);
}

/* Radiance from the hit h of the ray r (direction d): direct light, then the specular
 * branches. L arrives zeroed. */
static void shade(const render_ctx *c, tr_render_stats *st, const tr_ray *r, tr_hit h,
                  const real d[3], int depth, double weight, double L[3]) {
    tr_surface sf;
    prim_surface(c->s, r, &h, &sf);
    const double *mat = c->rd->materials + 5 * scene_geom_of(c->s, h.prim);
    const int code = (int)mat[0];
    real wo[3] = { -d[0], -d[1], -d[2] };

    if (code == TR_MAT_DIFFUSE) {
        /* Two-sided Lambert: the shading normal turned towards the viewer. */
        real n[3];
        const real flip = dot3(sf.ns, wo) < 0 ? -1 : 1;
        for (int k = 0; k < 3; k++) n[k] = flip * sf.ns[k];
        for (int l = 0; l < c->rd->nlights; l++) {
            const double *light = c->rd->lights + 6 * l;
            real to[3] = { (real)light[0] - sf.P[0], (real)light[1] - sf.P[1], (real)light[2] - sf.P[2] };
            const real dist = length3(to);
            const double dist2 = (double)dist * dist;
            if (!(dist2 > 0)) continue;
            real wl[3] = { to[0] / dist, to[1] / dist, to[2] / dist };
            const double cos_l = dot3(n, wl);
            if (!(cos_l > 0)) continue;
            /* Shadow ray from the offset origin to just short of the light. */
            real so[3], sd[3];
            offset_origin(&sf, wl, so);
            for (int k = 0; k < 3; k++) sd[k] = (real)light[k] - so[k];
            const real slen = length3(sd);
            if (!(slen > 0)) continue;
            for (int k = 0; k < 3; k++) sd[k] /= slen;
            tr_ray sr;
            if (!ray_make(&sr, so, sd, slen * (1 - 16 * REAL_EPS))) continue;   /* no light */
            uint8_t blocked = 0;
            tr_counters sc = { 0 };
            c->acc->occluded(c->state, c->s, &sr, 1, &blocked, &sc);
            add_counters(st, &sc);
            st->shadow++;
            if (blocked) continue;
            const double k_d = cos_l / (TR_PI * dist2);
            for (int k = 0; k < 3; k++) L[k] += mat[1 + k] * light[3 + k] * k_d;
        }
    }
    if (depth >= c->rd->max_depth || code == TR_MAT_DIFFUSE) return;

    const real cos_o = dot3(wo, sf.ns);
    real wr[3];                                   /* mirror direction about ns */
    for (int k = 0; k < 3; k++) wr[k] = d[k] + 2 * cos_o * sf.ns[k];
    normalize3(wr);
    double Lc[3];
    real co[3];
    const double min_w = c->rd->min_weight;
    if (code == TR_MAT_MIRROR) {
        const double w = weight * max3(mat[1], mat[2], mat[3]);
        if (!(w >= min_w) || w == 0) { st->pruned++; return; }
        offset_origin(&sf, wr, co);
        st->reflected++;
        trace(c, st, co, wr, depth + 1, w, Lc);
        for (int k = 0; k < 3; k++) L[k] += mat[1 + k] * Lc[k];
        return;
    }
    /* Glass: the Fresnel-weighted reflection and the refraction, eta^2-scaled (Mitsuba). */
    double cos_t, eta_ti;
    const double R = fresnel_dielectric(cos_o, mat[4], &cos_t, &eta_ti);
    const double T = (1 - R) * eta_ti * eta_ti;
    if (R > 0 && !(weight * R >= min_w)) st->pruned++;
    else if (R > 0) {
        offset_origin(&sf, wr, co);
        st->reflected++;
        trace(c, st, co, wr, depth + 1, weight * R, Lc);
        for (int k = 0; k < 3; k++) L[k] += R * Lc[k];
    }
    if (R < 1 && !(weight * T >= min_w)) st->pruned++;
    else if (R < 1) {
        real wt[3];
        for (int k = 0; k < 3; k++)
            wt[k] = (real)(-wo[k] * eta_ti + sf.ns[k] * (cos_t + cos_o * eta_ti));
        normalize3(wt);
        offset_origin(&sf, wt, co);
        st->refracted++;
        trace(c, st, co, wt, depth + 1, weight * T, Lc);
        for (int k = 0; k < 3; k++) L[k] += T * Lc[k];
    }
}

/* Camera rays go to the accelerator in batches of up to RENDER_BATCH, in the order of the
 * pixels and their samples, and the loads of their hit triangles are started together
 * (tr_query.c) before they are shaded one after another: one call and overlapping cache
 * misses instead of one of each per ray. Each sample's radiance, and the order in which a
 * pixel sums them, are those of tracing the rays one by one. */
#define RENDER_BATCH 64

typedef struct {
    int n;
    int64_t pixel[RENDER_BATCH];
    real dir[RENDER_BATCH][3];
    int64_t cur;               /* the pixel being summed, -1 before the first */
    double sum[3];
} render_batch;

static void render_pixel_done(const render_ctx *c, render_batch *B) {
    if (B->cur < 0) return;
    const tr_render_desc *rd = c->rd;
    const int k = rd->spp_side;
    const int i = (int)(B->cur % rd->width), j = rd->row0 + (int)(B->cur / rd->width);
    float *px = c->image + 3 * ((int64_t)(j - rd->row0) * rd->width + i);   /* the band's rows only */
    for (int q = 0; q < 3; q++) px[q] = (float)(B->sum[q] / (k * k));
    B->sum[0] = B->sum[1] = B->sum[2] = 0;
}

static void render_flush(const render_ctx *c, tr_render_stats *st, render_batch *B) {
    const tr_render_desc *rd = c->rd;
    const real o[3] = { (real)rd->origin[0], (real)rd->origin[1], (real)rd->origin[2] };
    tr_ray rays[RENDER_BATCH]; tr_hit hits[RENDER_BATCH]; tr_counters cnt[RENDER_BATCH];
    int slot[RENDER_BATCH], n = 0;
    const int stop = c->cancel && atomic_load_explicit(c->cancel, memory_order_relaxed);
    for (int b = 0; b < B->n; b++) {
        slot[b] = -1;
        if (stop || !ray_make(&rays[n], o, B->dir[b], INFINITY)) continue;
        hits[n] = (tr_hit){ rays[n].tfar, 0, 0, -1 };
        cnt[n] = (tr_counters){ 0 };
        slot[b] = n++;
    }
    if (n) {
        c->acc->intersect(c->state, c->s, rays, n, hits, cnt);
        prefetch_hit_triangles(c->s, hits, n);
    }
    for (int b = 0; b < B->n; b++) {
        if (B->pixel[b] != B->cur) { render_pixel_done(c, B); B->cur = B->pixel[b]; }
        double L[3] = { 0, 0, 0 };
        const int m = slot[b];
        if (m >= 0) {
            add_counters(st, &cnt[m]);
            if (hits[m].prim >= 0) shade(c, st, &rays[m], hits[m], B->dir[b], 0, 1.0, L);
        }
        for (int q = 0; q < 3; q++) B->sum[q] += L[q];
    }
    B->n = 0;
}

static void render_range(void *vctx, int64_t begin, int64_t end, int tid) {
    const render_ctx *c = vctx;
    const tr_render_desc *rd = c->rd;
    tr_render_stats *st = &c->stats[tid];
    const int k = rd->spp_side;
    const double aspect = (double)rd->width / rd->height, th = rd->tan_half_fov;
    render_batch B = { .n = 0, .cur = -1 };
    for (int64_t p = begin; p < end; p++) {
        const int i = (int)(p % rd->width);
        const int j = rd->row0 + (int)(p / rd->width);
        for (int b = 0; b < k; b++) {
            const double py = j + (b + 0.5) / k;
            const double y = (1.0 - 2.0 * py / rd->height) * th;
            for (int a = 0; a < k; a++) {
                const double px = i + (a + 0.5) / k;
                const double x = (2.0 * px / rd->width - 1.0) * th * aspect;
                double dd[3];
                for (int q = 0; q < 3; q++) dd[q] = rd->forward[q] + x * rd->right[q] + y * rd->up[q];
                const double len = sqrt(dd[0] * dd[0] + dd[1] * dd[1] + dd[2] * dd[2]);
                real *dir = B.dir[B.n];
                for (int q = 0; q < 3; q++) dir[q] = (real)(dd[q] / len);
                B.pixel[B.n++] = p;
                st->primary++;
                if (B.n == RENDER_BATCH) render_flush(c, st, &B);
            }
        }
    }
    render_flush(c, st, &B);
    render_pixel_done(c, &B);
}

tr_status TR_SUF(tr_render)(const void *scene, const void *accel, const tr_render_desc *rd,
                            float *image, tr_render_stats *out, int nthreads, char *err,
                            tr_interrupt *intr) {
    const tr_scene *s = scene;
    const accel_handle *h = accel;
    if (rd->nmaterials != s->ngeoms) {
        snprintf(err, TR_ERRLEN, "materials: %d given for %d geometries", rd->nmaterials, s->ngeoms);
        return TR_ERR_VALUE;
    }
    if (rd->max_depth < 0 || rd->max_depth > TR_MAX_DEPTH) {
        snprintf(err, TR_ERRLEN, "max_depth must be in [0, %d], got %d", TR_MAX_DEPTH, rd->max_depth);
        return TR_ERR_VALUE;
    }
    if (nthreads < 1) nthreads = 1;
    tr_render_stats *per = calloc(nthreads, sizeof *per);
    if (!per) return TR_ERR_NOMEM;
    render_ctx c = { s, h->acc, h->state, rd, image, per, intr ? &intr->cancel : NULL };
    const int64_t npix = (int64_t)(rd->row1 - rd->row0) * rd->width;
    const size_t stack = RENDER_STACK_BASE + (size_t)(rd->max_depth + 1) * RENDER_STACK_PER_BOUNCE;
    /* The caller renders too (stack 0: no hand-over to a worker, with which a one-thread render
     * of 48x36 took 0.30-0.96 ms of CPU time, median 0.64; on the caller 0.25-0.64, median 0.27)
     * when its own stack and the workers' hold the recursion and a chunk's ray tree is small
     * enough that polling between chunks answers Ctrl-C soon: at most RENDER_CALLER_RAYS rays
     * (RENDER_CHUNK pixels, spp samples each, a full binary tree of max_depth bounces, every
     * node with a shadow ray per light). */
    const double chunk_rays = (double)RENDER_CHUNK * rd->spp_side * rd->spp_side
                              * (ldexp(1.0, rd->max_depth + 1) - 1) * (1.0 + rd->nlights);
    const int caller = chunk_rays <= RENDER_CALLER_RAYS && stack <= TR_WORKER_STACK && stack <= tr_stack_left();
    const tr_status rc = tr_parallel_for(npix, RENDER_CHUNK, nthreads, caller ? 0 : stack, render_range, &c, intr);
    if (rc != TR_OK) {
        free(per);
        if (rc == TR_ERR_NOMEM) snprintf(err, TR_ERRLEN, "render: could not start a thread");
        return rc;
    }
    memset(out, 0, sizeof *out);
    for (int t = 0; t < nthreads; t++) {
        out->primary += per[t].primary; out->shadow += per[t].shadow;
        out->reflected += per[t].reflected; out->refracted += per[t].refracted;
        out->pruned += per[t].pruned;
        out->nodes += per[t].nodes; out->cells += per[t].cells; out->prims += per[t].prims;
    }
    free(per);
    return TR_OK;
}
