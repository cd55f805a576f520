/* accel_bvh_lanes.inc -- the BVH's queries in the generic lane names of tr_lanes.h: the
 * triangle group test, the leaf records, closest hit and any hit. accel_bvh.c includes this
 * file once per instruction set (portable and sse: 4 lanes; avx2 and avx512: 8), each time
 * inside `#pragma GCC target` of that set and with tr_lanes.h mapping vl_* to its helpers, so
 * one source gives four kernels whose names end in _portable, _sse, _avx2, _avx512.
 *
 * Wide node of VL_W lanes (accel_bvh.c builds them): box[6][VL_W] = lo x, y, z, hi x, y, z of
 * each child lane, floats in both precisions (in float64 rounded outward: the slab test, in
 * double on the float box, is conservative, and the leaves' exact test decides), then
 * child[VL_W], each a reference: >= 0 an inner child (a node index), < 0 a leaf ~(byte offset
 * << 8 | count) into the packed leaves; an empty lane has the box lo = +inf, hi = -inf and
 * child 0 (the root, never anyone's child).
 *
 * Triangle group of VL_W lanes (tr_prims.c packs them): v[i][k][lane] is axis k of vertex i,
 * then the primitive index of each lane; unused lanes repeat lane 0 and are masked off. Each
 * lane performs triangle_intersect's operations in the same order, so it finds bit for bit the
 * same t, u, v (and the same hits on shared edges: the group is exactly as watertight) on every
 * instruction set. Among the lanes a ray accepts, the nearest wins and a tie goes to the lowest
 * lane, as if the lanes had been tested one after another (Embree's Triangle4/8 idea; Wald et
 * al., "Embree", SIGGRAPH 2014). */

typedef struct { float box[6][VL_W]; int64_t child[VL_W]; } VL_FN(bvh_wnode);
typedef struct { real v[3][3][VL_W]; int32_t prim[VL_W]; } VL_FN(tri_group);

/* The lanes of the group one after another through the scalar test: bit for bit what the
 * lanes would give, for the rare rays the lanes cannot finish (below). */
static int VL_FN(tri_group_scalar)(const VL_FN(tri_group) *g, int n, const tr_ray *r, tr_hit *h) {
    int any = 0;
    for (int lane = 0; lane < n; lane++) {
        real tri[9];
        for (int i = 0; i < 3; i++)
            for (int k = 0; k < 3; k++) tri[3 * i + k] = g->v[i][k][lane];
        any |= triangle_intersect(tri, r, h, g->prim[lane]);
    }
    return any;
}

/* The first n lanes of the group against the ray; 1 if one of them was accepted into h. */
TR_HOT int VL_FN(tri_group_intersect)(const VL_FN(tri_group) *g, int n, const tr_ray *r, tr_hit *h) {
    const int kx = r->kx, ky = r->ky, kz = r->kz;
    const vl Sx = vl_set1(r->Sx), Sy = vl_set1(r->Sy), Sz = vl_set1(r->Sz), zero = vl_set1(0);
    const vl ox = vl_set1(r->o[kx]), oy = vl_set1(r->o[ky]), oz = vl_set1(r->o[kz]);
    const vl Akz = vl_sub(vl_load(g->v[0][kz]), oz), Bkz = vl_sub(vl_load(g->v[1][kz]), oz),
             Ckz = vl_sub(vl_load(g->v[2][kz]), oz);
    const vl Ax = vl_sub(vl_sub(vl_load(g->v[0][kx]), ox), vl_mul(Sx, Akz));
    const vl Ay = vl_sub(vl_sub(vl_load(g->v[0][ky]), oy), vl_mul(Sy, Akz));
    const vl Bx = vl_sub(vl_sub(vl_load(g->v[1][kx]), ox), vl_mul(Sx, Bkz));
    const vl By = vl_sub(vl_sub(vl_load(g->v[1][ky]), oy), vl_mul(Sy, Bkz));
    const vl Cx = vl_sub(vl_sub(vl_load(g->v[2][kx]), ox), vl_mul(Sx, Ckz));
    const vl Cy = vl_sub(vl_sub(vl_load(g->v[2][ky]), oy), vl_mul(Sy, Ckz));
    const vl U = vl_sub(vl_mul(Cx, By), vl_mul(Cy, Bx));
    const vl V = vl_sub(vl_mul(Ax, Cy), vl_mul(Ay, Cx));
    const vl W = vl_sub(vl_mul(Bx, Ay), vl_mul(By, Ax));
    const int lanes = (1 << n) - 1;
#if TR_PRECISION == 32
    /* An edge function of exactly 0 in some lane: that lane redoes it in double; the scalar
     * test does exactly that, lane by lane in order (rare: a ray through an edge or vertex). */
    if ((vl_eq(U, zero) | vl_eq(V, zero) | vl_eq(W, zero)) & lanes) return VL_FN(tri_group_scalar)(g, n, r, h);
#endif
    const int neg = vl_lt(U, zero) | vl_lt(V, zero) | vl_lt(W, zero);
    const int pos = vl_lt(zero, U) | vl_lt(zero, V) | vl_lt(zero, W);
    const vl det = vl_add(vl_add(U, V), W);
    int m = lanes & ~(neg & pos);
    if (!m) return 0;
    const vl T = vl_add(vl_add(vl_mul(U, vl_mul(Sz, Akz)), vl_mul(V, vl_mul(Sz, Bkz))),
                        vl_mul(W, vl_mul(Sz, Ckz)));
    /* Lanes whose det or T left the range where products keep their bits (issue 11.7; also
     * det = 0: a ray in the triangle's plane, or a degenerate triangle) need the scalar test's
     * scaled path: then all lanes go through the scalar test, in order. */
    const vl big = vl_set1(REAL_MAX), tiny = vl_set1(TRIANGLE_TINY);
    const vl aT = vl_abs(T), adet = vl_abs(det);
    const int in_range = vl_le(aT, big) & vl_le(tiny, aT) & vl_le(adet, big) & vl_le(tiny, adet);
    if (m & ~in_range) return VL_FN(tri_group_scalar)(g, n, r, h);
    const vl inv = vl_div(vl_set1(1), det), t = vl_mul(T, inv), ht = vl_set1(h->t);
    m &= vl_le(vl_set1(r->tnear), t) & (vl_lt(t, ht) | (h->prim < 0 ? vl_eq(t, ht) : 0));
    if (!m) return 0;
    real tt[VL_W], uu[VL_W], vv[VL_W];
    vl_store(tt, t); vl_store(uu, vl_mul(V, inv)); vl_store(vv, vl_mul(W, inv));
    int best = lowest_lane(m);
    for (m &= m - 1; m; m &= m - 1) {
        const int lane = lowest_lane(m);
        if (tt[lane] < tt[best]) best = lane;
    }
    h->t = tt[best]; h->u = uu[best]; h->v = vv[best]; h->prim = g->prim[best];
    return 1;
}

/* The group of the first n lanes of an indexed leaf (tr_prims.c, LEAF_TRIANGLE_REFS), its
 * vertices gathered from the scene and packed as the packed leaves are (triangle_group_pack,
 * from the same reals, prim_data): the same group, so the same hits. */
static void VL_FN(tri_group_gather)(const tr_scene *s, const int32_t *prim, int n, VL_FN(tri_group) *g) {
    const real *tri[VL_W];
    real buf[VL_W][9];
    int kind;
    for (int lane = 0; lane < n; lane++) tri[lane] = prim_data(s, prim[lane], &kind, buf[lane]);
    triangle_group_pack((unsigned char *)g, VL_W, tri, prim, n);
}

/* Intersects the leaf record at *rec (tr_prims.c), advances *rec past it, and returns the
 * number of primitives it holds; *hit is 1 if one of them was accepted into h. s: the scene,
 * whose meshes an indexed leaf reads. */
TR_HOT int VL_FN(leaf_record)(const tr_scene *s, const unsigned char **rec, const tr_ray *r, tr_hit *h,
                              int *hit) {
    prim_header hd;
    memcpy(&hd, *rec, sizeof hd);
    const unsigned char *p = *rec + sizeof hd;
    if (hd.kind == LEAF_TRIANGLES) {
        *rec = p + sizeof(VL_FN(tri_group));
        *hit = VL_FN(tri_group_intersect)((const VL_FN(tri_group) *)p, hd.prim, r, h);
        return hd.prim;
    }
    if (hd.kind == LEAF_TRIANGLE_REFS) {
        int32_t prim[VL_W];
        memcpy(prim, p, sizeof prim);
        *rec = p + sizeof prim;
        VL_FN(tri_group) g;
        VL_FN(tri_group_gather)(s, prim, hd.prim, &g);
        *hit = VL_FN(tri_group_intersect)(&g, hd.prim, r, h);
        return hd.prim;
    }
    *rec = p + prim_kind_nreals(hd.kind) * sizeof(real);
    *hit = prim_intersect_data(hd.kind, (const real *)p, hd.prim, r, h);
    return 1;
}

/* A ray's slab-test operands, broadcast to the lanes once per ray. */
typedef struct {
    vl o[3], inv[3], inv_far[3], tnear;
    int near[3], far[3];
} VL_FN(bvh_wide_ray);

static inline void VL_FN(wide_ray_init)(VL_FN(bvh_wide_ray) *wr, const tr_ray *r) {
    for (int k = 0; k < 3; k++) {
        wr->o[k] = vl_set1(r->o[k]);
        wr->inv[k] = vl_set1(r->inv[k]);
        wr->inv_far[k] = vl_set1(r->inv_far[k]);
        wr->near[k] = r->near[k];
        wr->far[k] = r->far[k];
    }
    wr->tnear = vl_set1(r->tnear);
}

/* Slab tests of the ray against a wide node's lanes, with the arithmetic and NaN rule of
 * box_hit (tr_kernel.h). Returns the mask of lanes hit and their entry distances. An empty
 * lane (lo = +inf, hi = -inf) fails every ray's slab test without a mask of its own: a
 * query's or the renderer's ray has a finite origin and a finite, nonzero direction, so inv
 * (1/d) is nonzero and not NaN, and (+-inf - o) * inv is an infinity, never NaN. (Every
 * node test used to load the children too, to mask out lanes of child 0 against rays with
 * NaN operands, which ray_init and the renderer's ray_make never let through: 3-6 % of a
 * ray's time.) */
TR_HOT int VL_FN(bvh_wide_hit)(const VL_FN(bvh_wnode) *w, const VL_FN(bvh_wide_ray) *wr, real tfar,
                           real tentry[VL_W]) {
    vl t0 = wr->tnear, t1 = vl_set1(tfar);
    for (int k = 0; k < 3; k++) {
        const vl tn = vl_mul(vl_sub(vl_loadf(w->box[wr->near[k]]), wr->o[k]), wr->inv[k]);
        const vl tf = vl_mul(vl_sub(vl_loadf(w->box[wr->far[k]]), wr->o[k]), wr->inv_far[k]);
        t0 = vl_max(tn, t0);      /* tn > t0 ? tn : t0: NaN ignored */
        t1 = vl_min(tf, t1);
    }
    vl_store(tentry, t0);
    return vl_le(t0, t1);
}

/* Starts loading a child the ray will visit (now or from the stack), so that the loads of a
 * node's children overlap instead of waiting one after another: a node, or the head of a leaf. */
static inline void VL_FN(prefetch_ref)(const bvh *b, int64_t ref) {
#if defined(__GNUC__)
    const char *p = ref >= 0 ? (const char *)b->nodes + ref * (int64_t)sizeof(VL_FN(bvh_wnode))
                             : (const char *)b->prims + (~ref >> 8);
    const size_t bytes = ref >= 0 ? sizeof(VL_FN(bvh_wnode))
                       : sizeof(prim_header) + (b->indexed ? VL_W * sizeof(int32_t) : sizeof(VL_FN(tri_group)));
    for (size_t at = 0; at < bytes; at += 64) __builtin_prefetch(p + at);
#endif
}

/* Pushes the lanes of `mask` (two or more) onto the stack, ordered so that the nearest is on
 * top; returns the new stack size. */
static inline int VL_FN(push_sorted)(bvh_entry *stack, int sp, const VL_FN(bvh_wnode) *w, int mask,
                                     const real te[VL_W]) {
    const int base = sp;
    do {
        const int i = lowest_lane(mask);
        mask &= mask - 1;
        const bvh_entry e = { w->child[i], te[i] };
        int q = sp++;
        while (q > base && stack[q - 1].t < e.t) { stack[q] = stack[q - 1]; q--; }
        stack[q] = e;
    } while (mask);
    return sp;
}

/* Closest hit: descend into the nearest lane a wide node's ray hits; keep the others on the
 * stack sorted so the nearest pops first, and skip entries that start beyond the hit found so
 * far. A single hit lane is followed without touching the stack, two are ordered by one
 * comparison. One ray after another; the same traversal, stepped, for interleaved rays below
 * (kept apart: through the step state, one ray at a time measured 5-8 % slower). */
static void VL_FN(bvh_intersect_one)(const bvh *b, const tr_scene *scene, const tr_ray *rays, int n,
                                     tr_hit *hits, tr_counters *c) {
    const VL_FN(bvh_wnode) *nodes = b->nodes;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit hit_j = hits[j], *h = &hit_j;      /* locals until the ray is done: no stores to */
        int64_t nodes_j = 0, cells_j = 0, prims_j = 0;   /* the caller's arrays in the loop */
        VL_FN(bvh_wide_ray) wr;
        VL_FN(wide_ray_init)(&wr, r);
        bvh_entry stack[BVH_STACK(VL_W)];
        int sp = 0;
        int64_t cur = 0;
        for (;;) {
            if (cur < 0) {                                /* a leaf */
                int32_t count;
                const unsigned char *rec = bvh_leaf_records(b, cur, &count);
                cells_j++;
                prims_j += count;
                int hit;
                while (count > 0) count -= VL_FN(leaf_record)(scene, &rec, r, h, &hit);
            } else {
                const VL_FN(bvh_wnode) *w = &nodes[cur];
                nodes_j++;
                real te[VL_W];
                int mask = VL_FN(bvh_wide_hit)(w, &wr, h->t, te);
                if (b->prefetch)
                    for (int m = mask; m; m &= m - 1) VL_FN(prefetch_ref)(b, w->child[lowest_lane(m)]);
                if (mask) {
                    const int i0 = lowest_lane(mask);
                    const int rest = mask & (mask - 1);
                    if (!rest) { cur = w->child[i0]; continue; }
                    if (!(rest & (rest - 1))) {           /* two lanes: go to the nearer */
                        const int i1 = lowest_lane(rest);
                        const int near = te[i1] <= te[i0] ? i1 : i0, far = near == i0 ? i1 : i0;
                        stack[sp++] = (bvh_entry){ w->child[far], te[far] };
                        cur = w->child[near];
                        continue;
                    }
                    sp = VL_FN(push_sorted)(stack, sp, w, mask, te);
                    cur = stack[--sp].ref;
                    continue;
                }
            }
            /* Pop the nearest entry that can still hold a nearer hit. */
            while (sp > 0 && stack[sp - 1].t > h->t) sp--;
            if (sp == 0) break;
            cur = stack[--sp].ref;
        }
        hits[j] = hit_j;
        c[j].nodes += nodes_j; c[j].cells += cells_j; c[j].prims += prims_j;
    }
}

/* The closest-hit traversal of one ray as a state stepped one node or leaf at a time. */
typedef struct {
    VL_FN(bvh_wide_ray) wr;
    const tr_ray *r;
    tr_hit h;
    int64_t cur, nodes, cells, prims;
    int j, sp;
    bvh_entry stack[BVH_STACK(VL_W)];
} VL_FN(bvh_trav);

/* hits NULL: an any-hit query, from no hit up to tfar. */
static inline void VL_FN(trav_start)(VL_FN(bvh_trav) *s, const tr_ray *rays, const tr_hit *hits, int j) {
    s->r = &rays[j]; s->j = j;
    s->h = hits ? hits[j] : (tr_hit){ rays[j].tfar, 0, 0, -1 };
    s->cur = 0; s->sp = 0; s->nodes = s->cells = s->prims = 0;
    VL_FN(wide_ray_init)(&s->wr, s->r);
}

/* One step: the node or leaf s->cur; 0 when the ray is done. */
static inline int VL_FN(trav_step)(const bvh *b, const tr_scene *scene, VL_FN(bvh_trav) *s) {
    const VL_FN(bvh_wnode) *nodes = b->nodes;
    if (s->cur < 0) {
        int32_t count;
        const unsigned char *rec = bvh_leaf_records(b, s->cur, &count);
        s->cells++;
        s->prims += count;
        int hit;
        while (count > 0) count -= VL_FN(leaf_record)(scene, &rec, s->r, &s->h, &hit);
    } else {
        const VL_FN(bvh_wnode) *w = &nodes[s->cur];
        s->nodes++;
        real te[VL_W];
        const int mask = VL_FN(bvh_wide_hit)(w, &s->wr, s->h.t, te);
        for (int m = mask; m; m &= m - 1) VL_FN(prefetch_ref)(b, w->child[lowest_lane(m)]);
        if (mask) {
            const int i0 = lowest_lane(mask);
            const int rest = mask & (mask - 1);
            if (!rest) { s->cur = w->child[i0]; return 1; }
            if (!(rest & (rest - 1))) {
                const int i1 = lowest_lane(rest);
                const int near = te[i1] <= te[i0] ? i1 : i0, far = near == i0 ? i1 : i0;
                s->stack[s->sp++] = (bvh_entry){ w->child[far], te[far] };
                s->cur = w->child[near];
                return 1;
            }
            s->sp = VL_FN(push_sorted)(s->stack, s->sp, w, mask, te);
            s->cur = s->stack[--s->sp].ref;
            return 1;
        }
    }
    while (s->sp > 0 && s->stack[s->sp - 1].t > s->h.t) s->sp--;
    if (s->sp == 0) return 0;
    s->cur = s->stack[--s->sp].ref;
    return 1;
}

static inline void VL_FN(trav_finish)(const VL_FN(bvh_trav) *s, tr_hit *hits, tr_counters *c) {
    hits[s->j] = s->h;
    c[s->j].nodes += s->nodes; c[s->j].cells += s->cells; c[s->j].prims += s->prims;
}

/* BVH_INTERLEAVE rays in turn, one step each: while one ray waits for the node or leaf it
 * prefetched, the others compute, so a tree larger than the caches costs less memory latency
 * per ray (random rays on 1M triangles: 1.2-1.6x). Each ray's traversal, and so its hit, is
 * exactly that of one ray alone. Coherent rays, which find their nodes in cache and whose
 * branches repeat from ray to ray, and small trees go one ray after another: interleaved, the
 * branch history of the rays mixes (measured 0.7-0.9x there). */
static void VL_FN(bvh_intersect)(const bvh *b, const tr_scene *scene, const tr_ray *rays, int n, tr_hit *hits,
                                 tr_counters *c) {
    if (!b->interleave || !bvh_rays_incoherent(rays, n)) {
        VL_FN(bvh_intersect_one)(b, scene, rays, n, hits, c);
        return;
    }
    VL_FN(bvh_trav) S[BVH_INTERLEAVE];
    int live[BVH_INTERLEAVE];
    int active = 0, next = 0;
    for (; active < BVH_INTERLEAVE && next < n; active++) { live[active] = active; VL_FN(trav_start)(&S[active], rays, hits, next++); }
    while (active > 0) {
        for (int k = 0; k < active; k++) {
            VL_FN(bvh_trav) *s = &S[live[k]];
            if (VL_FN(trav_step)(b, scene, s)) continue;
            VL_FN(trav_finish)(s, hits, c);
            if (next < n) VL_FN(trav_start)(s, rays, hits, next++);
            else { live[k] = live[--active]; k--; }
        }
    }
}

/* Any hit: children in lane order (the last lane first), stopping at the first hit. Visiting
 * them nearest first, as closest hit does, was measured slower (issue 15: 0.7-0.9x on the 80k
 * sphere and a 200k soup, interleaved against Embree): the sort costs more than it saves. */
static void VL_FN(bvh_occluded_one)(const bvh *b, const tr_scene *scene, const tr_ray *rays, int n,
                                    uint8_t *blocked, tr_counters *c) {
    const VL_FN(bvh_wnode) *nodes = b->nodes;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit h = { r->tfar, 0, 0, -1 };
        int64_t nodes_j = 0, cells_j = 0, prims_j = 0;
        VL_FN(bvh_wide_ray) wr;
        VL_FN(wide_ray_init)(&wr, r);
        bvh_entry stack[BVH_STACK(VL_W)];
        int sp = 0;
        int64_t cur = 0;
        for (;;) {
            if (cur < 0) {
                int32_t count;
                const unsigned char *rec = bvh_leaf_records(b, cur, &count);
                cells_j++;
                int tested = 0, hit = 0;
                while (tested < count && !hit) tested += VL_FN(leaf_record)(scene, &rec, r, &h, &hit);
                prims_j += tested;
                if (hit) break;
            } else {
                const VL_FN(bvh_wnode) *w = &nodes[cur];
                nodes_j++;
                real te[VL_W];
                int mask = VL_FN(bvh_wide_hit)(w, &wr, r->tfar, te);
                while (mask) { stack[sp++] = (bvh_entry){ w->child[lowest_lane(mask)], 0 }; mask &= mask - 1; }
            }
            if (sp == 0) break;
            cur = stack[--sp].ref;
        }
        blocked[j] = h.prim >= 0;
        c[j].nodes += nodes_j; c[j].cells += cells_j; c[j].prims += prims_j;
    }
}

/* The same any-hit traversal stepped, for rays in turn as in closest hit: a step ends by
 * prefetching the node or leaf the ray visits next, which the other rays' steps give time to
 * arrive. */
static inline int VL_FN(occ_step)(const bvh *b, const tr_scene *scene, VL_FN(bvh_trav) *s) {
    if (s->cur < 0) {
        int32_t count;
        const unsigned char *rec = bvh_leaf_records(b, s->cur, &count);
        s->cells++;
        int tested = 0, hit = 0;
        while (tested < count && !hit) tested += VL_FN(leaf_record)(scene, &rec, s->r, &s->h, &hit);
        s->prims += tested;
        if (hit) return 0;
    } else {
        const VL_FN(bvh_wnode) *w = &((const VL_FN(bvh_wnode) *)b->nodes)[s->cur];
        s->nodes++;
        real te[VL_W];
        int mask = VL_FN(bvh_wide_hit)(w, &s->wr, s->r->tfar, te);
        while (mask) { s->stack[s->sp++] = (bvh_entry){ w->child[lowest_lane(mask)], 0 }; mask &= mask - 1; }
    }
    if (s->sp == 0) return 0;
    s->cur = s->stack[--s->sp].ref;
    VL_FN(prefetch_ref)(b, s->cur);
    return 1;
}

static void VL_FN(bvh_occluded)(const bvh *b, const tr_scene *scene, const tr_ray *rays, int n,
                                uint8_t *blocked, tr_counters *c) {
    if (!b->interleave || !bvh_rays_incoherent(rays, n)) {
        VL_FN(bvh_occluded_one)(b, scene, rays, n, blocked, c);
        return;
    }
    VL_FN(bvh_trav) S[BVH_INTERLEAVE];
    int live[BVH_INTERLEAVE];
    int active = 0, next = 0;
    for (; active < BVH_INTERLEAVE && next < n; active++) {
        live[active] = active;
        VL_FN(trav_start)(&S[active], rays, NULL, next++);
    }
    while (active > 0) {
        for (int k = 0; k < active; k++) {
            VL_FN(bvh_trav) *s = &S[live[k]];
            if (VL_FN(occ_step)(b, scene, s)) continue;
            blocked[s->j] = s->h.prim >= 0;
            c[s->j].nodes += s->nodes; c[s->j].cells += s->cells; c[s->j].prims += s->prims;
            if (next < n) VL_FN(trav_start)(s, rays, NULL, next++);
            else { live[k] = live[--active]; k--; }
        }
    }
}
