/* accel_bvh.c -- bounding volume hierarchy: binned SAH build of a binary tree, collapsed into
 * a flat array of 4-wide nodes, ordered stack traversal.
 *
 * Build: top-down, `bins` bins over the centroid bounds on each axis, cost
 * C_trav + (B(N_L) A_L + B(N_R) A_R) / A (Wald 2007; pbrt-v3 bvh.cpp; C_trav = C_isect = 1),
 * where B(N) = ceil(N / 4) counts primitives in blocks of four, because a leaf's triangles
 * are tested four at a time (tr_prims.c, triangle4; Embree's SAH block size). A node becomes
 * a leaf when it holds at most `leaf_size` primitives and no split is cheaper than testing
 * them all. Degenerate cases (all centroids equal, depth near the stack limit) split
 * at the median of the index range, so the tree is always finite and at most 71 deep.
 *
 * Collapse: each 4-wide node takes a binary node's children and keeps replacing its largest
 * inner child by that child's two children until it has 4 (the usual BVH2 -> BVH4 collapse).
 * Wide nodes store their children's boxes as structure-of-arrays, so the four slab tests are
 * one SIMD operation per step (tr_simd.h: SSE, 4 floats or 2 x 2 doubles).
 *
 * Binary node (build only): the box, then `first` and `count`.
 *   leaf:  count > 0, primitives idx[first .. first + count); inner: count == 0, children at
 *   first and first + 1.
 * Wide node (float: 128 bytes, two cache lines; double: 224): box[6][4] = lo x, y, z, hi x, y, z
 * of each child lane, then child[4], each a reference: >= 0 an inner child (a wide node
 * index), < 0 a leaf, ~(byte offset << 8 | count): a leaf of `count` primitives packed by
 * tr_prims.c (triangles four to a SIMD group) starting at that byte of `prims`. An empty lane
 * has an empty box and child 0 (the root, never anyone's child); the traversal masks such lanes
 * out, because a slab test with NaN operands does not reject even an empty box. The node array
 * and the leaves start on a cache line.
 *
 * Traversal stack: a wide node pushes at most 3 entries more than it pops (4 lanes hit, one
 * followed), and each node is visited at most once per ray, so a tree whose inner wide nodes
 * lie on at most D levels never needs more than 3 D + 1 entries. The build measures D and
 * refuses a tree that would not fit BVH4_STACK (it cannot happen: D <= 72, see above).
 */

typedef struct {
    tr_box box;
    int32_t first, count;
} bvh_node;

typedef struct {
    real box[6][4];
    int64_t child[4];
} bvh4_node;

typedef struct {
    bvh4_node *nodes;      /* nodes[0] is the root */
    int32_t nnodes;
    int32_t levels;        /* levels of inner wide nodes (the stack bound above) */
    int32_t *idx;          /* primitive indices in leaf order (build only) */
    unsigned char *prims;  /* the packed leaves, in node order (tr_prims.c) */
} bvh;

#define BVH_MAX_DEPTH 40   /* SAH splits; median splits below add at most 31 levels */
#define BVH_STACK 80
#define BVH4_STACK 256   /* 3 entries per level of a tree at most 72 deep, plus one */
#define BVH_MAX_BINS 64
#define BVH_BLOCKS(n) (((n) + 3) / 4)   /* SAH intersection cost of n primitives */

typedef struct { int32_t node, begin, end, depth; } bvh_job;

static void bvh_free(void *state) {
    bvh *b = state;
    if (!b) return;
    free(b->nodes); free(b->idx); free(b->prims); free(b);
}

/* Memory that starts on a cache line (64 bytes), so a float wide node spans exactly two. */
static void *alloc_lines(size_t bytes) { return aligned_alloc(64, (bytes + 63) / 64 * 64); }

static real centroid(const tr_box *b, int k) { return (real)0.5 * (b->lo[k] + b->hi[k]); }

/* The binary tree while it is built. */
typedef struct { bvh_node *nodes; int32_t n; } bin2;

static void wide_init(bvh4_node *w) {
    for (int i = 0; i < 4; i++) {
        for (int k = 0; k < 3; k++) { w->box[k][i] = REAL_MAX; w->box[3 + k][i] = -REAL_MAX; }
        w->child[i] = 0;
    }
}

/* Fills wide node `wi`, on inner level `level` (the root: 1), from binary node `bi`
 * (recursively for its inner children). */
static void collapse(bvh *b, const bin2 *t, int32_t bi, int32_t wi, int32_t level) {
    if (level > b->levels) b->levels = level;
    int32_t kids[4];
    int nk = 0;
    const bvh_node *root = &t->nodes[bi];
    if (root->count > 0) kids[nk++] = bi;           /* a tree that is a single leaf */
    else { kids[nk++] = root->first; kids[nk++] = root->first + 1; }
    while (nk < 4) {                                  /* open the largest inner child */
        int best = -1;
        real best_area = -1;
        for (int i = 0; i < nk; i++) {
            const bvh_node *k = &t->nodes[kids[i]];
            if (k->count == 0 && box_area(&k->box) > best_area) { best = i; best_area = box_area(&k->box); }
        }
        if (best < 0) break;
        const int32_t first = t->nodes[kids[best]].first;
        kids[best] = first;
        kids[nk++] = first + 1;
    }
    bvh4_node *w = &b->nodes[wi];
    wide_init(w);
    for (int i = 0; i < nk; i++) {
        const bvh_node *k = &t->nodes[kids[i]];
        for (int a = 0; a < 3; a++) { w->box[a][i] = k->box.lo[a]; w->box[3 + a][i] = k->box.hi[a]; }
        /* A leaf refers to its first primitive in idx order until the leaves are packed. */
        if (k->count > 0) w->child[i] = ~((int64_t)k->first << 8 | k->count);
        else w->child[i] = b->nnodes++;
    }
    for (int i = 0; i < nk; i++)
        if (t->nodes[kids[i]].count == 0) collapse(b, t, kids[i], (int32_t)w->child[i], level + 1);
}

static tr_status bvh_build(const tr_scene *s, const tr_params *p, void **state,
                           tr_build_stats *st, char *err) {
    const int leaf_size = (int)tr_param(p, "leaf_size");
    const int nbins = (int)tr_param(p, "bins");
    const int32_t n = s->nprims;
    bvh *b = calloc(1, sizeof *b);
    if (!b) return TR_ERR_NOMEM;
    bin2 t = { malloc((n > 0 ? 2 * (int64_t)n - 1 : 1) * sizeof(bvh_node)), 1 };
    b->idx = malloc((n > 0 ? n : 1) * sizeof *b->idx);
    bvh_job *jobs = malloc(2 * BVH_STACK * sizeof *jobs);
    if (!t.nodes || !b->idx || !jobs) { free(jobs); free(t.nodes); bvh_free(b); return TR_ERR_NOMEM; }
    for (int32_t i = 0; i < n; i++) b->idx[i] = i;

    int32_t leaves = 0, max_depth = 0;
    int njobs = 0;
    if (n > 0) jobs[njobs++] = (bvh_job){ 0, 0, n, 0 };

    while (njobs > 0) {
        bvh_job J = jobs[--njobs];
        bvh_node *node = &t.nodes[J.node];
        const int32_t cnt = J.end - J.begin;
        tr_box cb;                                  /* centroid bounds */
        box_empty(&node->box); box_empty(&cb);
        for (int32_t i = J.begin; i < J.end; i++) {
            const tr_box *pb = &s->bounds[b->idx[i]];
            box_grow(&node->box, pb);
            real c[3] = { centroid(pb, 0), centroid(pb, 1), centroid(pb, 2) };
            box_grow_point(&cb, c);
        }
        if (J.depth > max_depth) max_depth = J.depth;

        /* Find the cheapest binned split over the three axes. */
        int best_axis = -1, best_bin = 0;
        real best_cost = REAL_MAX;
        if (cnt > 1) {
            for (int k = 0; k < 3; k++) {
                const real ext = cb.hi[k] - cb.lo[k];
                if (!(ext > 0)) continue;
                int32_t count[BVH_MAX_BINS] = {0};
                tr_box bin[BVH_MAX_BINS];
                for (int i = 0; i < nbins; i++) box_empty(&bin[i]);
                const real scale = nbins / ext;
                for (int32_t i = J.begin; i < J.end; i++) {
                    const tr_box *pb = &s->bounds[b->idx[i]];
                    /* Clamped before the conversion: a primitive whose bounds overflow `real`
                     * (a sphere of radius 1e300 in float) has an infinite or NaN centroid, and
                     * converting those to int is undefined (tools/sanitize.sh). */
                    const real x = (centroid(pb, k) - cb.lo[k]) * scale;
                    const int bi = x >= nbins ? nbins - 1 : (x > 0 ? (int)x : 0);
                    count[bi]++;
                    box_grow(&bin[bi], pb);
                }
                /* Sweep from the right for the right-hand areas, then from the left. */
                real right_area[BVH_MAX_BINS];
                int32_t right_count[BVH_MAX_BINS];
                tr_box acc; box_empty(&acc);
                int32_t accn = 0;
                for (int i = nbins - 1; i > 0; i--) {
                    box_grow(&acc, &bin[i]); accn += count[i];
                    right_area[i] = box_area(&acc); right_count[i] = accn;
                }
                box_empty(&acc); accn = 0;
                for (int i = 0; i < nbins - 1; i++) {
                    box_grow(&acc, &bin[i]); accn += count[i];
                    if (accn == 0 || right_count[i + 1] == 0) continue;
                    const real cost = BVH_BLOCKS(accn) * box_area(&acc)
                                    + BVH_BLOCKS(right_count[i + 1]) * right_area[i + 1];
                    if (cost < best_cost) { best_cost = cost; best_axis = k; best_bin = i; }
                }
            }
        }
        const real area = box_area(&node->box);
        const real split_cost = best_axis >= 0 ? 1 + (area > 0 ? best_cost / area : best_cost) : REAL_MAX;
        const int must_split = cnt > leaf_size;
        if (cnt <= 1 || (!must_split && split_cost >= BVH_BLOCKS(cnt))) {
            node->first = J.begin; node->count = cnt; leaves++;
            continue;
        }
        int32_t mid;
        if (best_axis >= 0 && J.depth < BVH_MAX_DEPTH) {
            const real ext = cb.hi[best_axis] - cb.lo[best_axis];
            const real scale = nbins / ext;
            int32_t i = J.begin, j = J.end - 1;
            while (i <= j) {
                const tr_box *pb = &s->bounds[b->idx[i]];
                /* As in the binning above: NaN (0 * inf, when nbins / ext overflows for a
                 * tiny float32 scene) goes to bin 0, never through an undefined int cast. */
                const real x = (centroid(pb, best_axis) - cb.lo[best_axis]) * scale;
                const int bi = x >= nbins ? nbins - 1 : (x > 0 ? (int)x : 0);
                if (bi <= best_bin) i++;
                else { int32_t t = b->idx[i]; b->idx[i] = b->idx[j]; b->idx[j] = t; j--; }
            }
            mid = i;
            if (mid == J.begin || mid == J.end) mid = J.begin + cnt / 2;
        } else {
            mid = J.begin + cnt / 2;     /* no usable split: halve the index range */
        }
        const int32_t left = t.n;
        t.n += 2;
        node->first = left; node->count = 0;
        jobs[njobs++] = (bvh_job){ left + 1, mid, J.end, J.depth + 1 };
        jobs[njobs++] = (bvh_job){ left, J.begin, mid, J.depth + 1 };
    }
    free(jobs);
    /* Collapse into 4-wide nodes: at most one per binary inner node, plus a root. */
    b->nodes = alloc_lines((t.n > 1 ? t.n : 2) * sizeof *b->nodes);
    if (!b->nodes) { free(t.nodes); bvh_free(b); return TR_ERR_NOMEM; }
    b->nnodes = 1;
    if (n == 0) wide_init(&b->nodes[0]);
    else collapse(b, &t, 0, 0, 1);
    free(t.nodes);
    if (3 * (int64_t)b->levels + 1 > BVH4_STACK) {
        snprintf(err, TR_ERRLEN, "bvh: %d levels of wide nodes need a traversal stack of %d "
                 "entries, more than %d", b->levels, 3 * b->levels + 1, BVH4_STACK);
        bvh_free(b);
        return TR_ERR_INTERNAL;
    }
    /* Pack the leaves (tr_prims.c) in node order, so that a node's leaves lie side by side;
     * a leaf reference then holds its byte offset. */
    int64_t bytes = 0;
    for (int32_t w = 0; w < b->nnodes; w++)
        for (int lane = 0; lane < 4; lane++) {
            const int64_t ref = b->nodes[w].child[lane];
            if (ref < 0) bytes += (int64_t)prim_leaf_size(s, b->idx + (~ref >> 8), (int)(~ref & 255));
        }
    b->prims = alloc_lines(bytes ? bytes : 1);
    if (!b->prims) { bvh_free(b); return TR_ERR_NOMEM; }
    int64_t at = 0;
    for (int32_t w = 0; w < b->nnodes; w++)
        for (int lane = 0; lane < 4; lane++) {
            const int64_t ref = b->nodes[w].child[lane];
            if (ref >= 0) continue;
            const int32_t *first = b->idx + (~ref >> 8);
            const int count = (int)(~ref & 255);
            prim_leaf_pack(s, first, count, b->prims + at);
            b->nodes[w].child[lane] = ~(at << 8 | count);
            at += (int64_t)prim_leaf_size(s, first, count);
        }
    free(b->idx); b->idx = NULL;
    tr_stat(st, "nodes", b->nnodes + leaves);     /* every node, leaves included */
    tr_stat(st, "inner_nodes", b->nnodes);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "max_depth", max_depth);
    tr_stat(st, "memory", (double)b->nnodes * sizeof(bvh4_node) + (double)bytes);
    *state = b;
    return TR_OK;
}

/* A ray's slab-test operands, broadcast to the four lanes once per ray. */
typedef struct {
    v4 o[3], inv[3], inv_far[3], tnear;
    int near[3], far[3];
} wide_ray;

static inline void wide_ray_init(wide_ray *wr, const tr_ray *r) {
    for (int k = 0; k < 3; k++) {
        wr->o[k] = v4_set1(r->o[k]);
        wr->inv[k] = v4_set1(r->inv[k]);
        wr->inv_far[k] = v4_set1(r->inv_far[k]);
        wr->near[k] = r->near[k];
        wr->far[k] = r->far[k];
    }
    wr->tnear = v4_set1(r->tnear);
}

/* Slab tests of the ray against a wide node's four lanes, with the arithmetic and NaN rule of
 * box_hit (tr_kernel.h). Returns the mask of lanes hit and their entry distances. An empty
 * lane (lo = REAL_MAX, hi = -REAL_MAX) fails the slab test of any ray with finite operands
 * (on each axis at least one of its two planes gives a non-NaN distance that crosses the
 * other); it is masked out as well (child 0), so that a ray with NaN operands, for which every
 * slab test passes, still only visits real children. */
static inline int wide_hit(const bvh4_node *w, const wide_ray *wr, real tfar, real tentry[4]) {
    v4 t0 = wr->tnear, t1 = v4_set1(tfar);
    for (int k = 0; k < 3; k++) {
        const v4 tn = v4_mul(v4_sub(v4_load(w->box[wr->near[k]]), wr->o[k]), wr->inv[k]);
        const v4 tf = v4_mul(v4_sub(v4_load(w->box[wr->far[k]]), wr->o[k]), wr->inv_far[k]);
        t0 = v4_max(tn, t0);      /* tn > t0 ? tn : t0: NaN ignored */
        t1 = v4_min(tf, t1);
    }
    v4_store(tentry, t0);
    const int used = (w->child[0] != 0) | (w->child[1] != 0) << 1 | (w->child[2] != 0) << 2
                   | (w->child[3] != 0) << 3;
    return v4_le(t0, t1) & used;
}

typedef struct { int64_t ref; real t; } bvh4_entry;

/* A leaf reference ~(byte offset << 8 | count) -> its first record and its count. */
static inline const unsigned char *leaf_records(const bvh *b, int64_t ref, int32_t *count) {
    const int64_t code = ~ref;
    *count = (int32_t)(code & 255);
    return b->prims + (code >> 8);
}

/* Starts loading a child the ray will visit (now or from the stack), so that the loads of a
 * node's children overlap instead of waiting one after another. */
static inline void prefetch_ref(const bvh *b, int64_t ref) {
#if defined(__GNUC__)
    /* A node, or the head of a leaf (tr_prims.c). */
    const char *p = ref >= 0 ? (const char *)&b->nodes[ref] : (const char *)b->prims + (~ref >> 8);
    const size_t bytes = ref >= 0 ? sizeof(bvh4_node) : PRIM_LEAF_HEAD_BYTES;
    for (size_t at = 0; at < bytes; at += 64) __builtin_prefetch(p + at);
#endif
}

/* Closest hit: descend into the nearest lane a wide node's ray hits; keep the others on the
 * stack sorted so the nearest pops first, and skip entries that start beyond the hit found so
 * far. A single hit lane is followed without touching the stack, two are ordered by one
 * comparison. */
static void bvh_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          tr_hit *hits, tr_counters *c) {
    const bvh *b = state;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit *h = &hits[j];
        wide_ray wr;
        wide_ray_init(&wr, r);
        bvh4_entry stack[BVH4_STACK];
        int sp = 0;
        int64_t cur = 0;
        for (;;) {
            if (cur < 0) {                                /* a leaf */
                int32_t count;
                const unsigned char *rec = leaf_records(b, cur, &count);
                c[j].cells++;
                c[j].prims += count;
                prim_leaf_intersect(rec, count, r, h);
            } else {
                const bvh4_node *w = &b->nodes[cur];
                c[j].nodes++;
                real te[4];
                int mask = wide_hit(w, &wr, h->t, te);
                for (int m = mask; m; m &= m - 1) prefetch_ref(b, w->child[lowest_lane(m)]);
                if (mask) {
                    const int i0 = lowest_lane(mask);
                    mask &= mask - 1;
                    if (!mask) { cur = w->child[i0]; continue; }
                    const int i1 = lowest_lane(mask);
                    mask &= mask - 1;
                    if (!mask) {                          /* two lanes: go to the nearer */
                        const int near = te[i1] <= te[i0] ? i1 : i0, far = near == i0 ? i1 : i0;
                        stack[sp++] = (bvh4_entry){ w->child[far], te[far] };
                        cur = w->child[near];
                        continue;
                    }
                    /* Three or four lanes: push them all, ordered by decreasing distance. */
                    const int base = sp;
                    stack[sp++] = (bvh4_entry){ w->child[i0], te[i0] };
                    mask |= 1 << i1;
                    do {
                        const int i = lowest_lane(mask);
                        mask &= mask - 1;
                        const bvh4_entry e = { w->child[i], te[i] };
                        int q = sp++;
                        while (q > base && stack[q - 1].t < e.t) { stack[q] = stack[q - 1]; q--; }
                        stack[q] = e;
                    } while (mask);
                    cur = stack[--sp].ref;
                    continue;
                }
            }
            /* Pop the nearest entry that can still hold a nearer hit. */
            while (sp > 0 && stack[sp - 1].t > h->t) sp--;
            if (sp == 0) break;
            cur = stack[--sp].ref;
        }
    }
}

static void bvh_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                         uint8_t *blocked, tr_counters *c) {
    const bvh *b = state;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit h = { r->tfar, 0, 0, -1 };
        wide_ray wr;
        wide_ray_init(&wr, r);
        int64_t stack[BVH4_STACK];
        int sp = 0;
        stack[sp++] = 0;
        while (sp > 0 && h.prim < 0) {
            const int64_t ref = stack[--sp];
            if (ref < 0) {
                int32_t count;
                const unsigned char *rec = leaf_records(b, ref, &count);
                c[j].cells++;
                c[j].prims += prim_leaf_occluded(rec, count, r, &h);
                continue;
            }
            const bvh4_node *w = &b->nodes[ref];
            c[j].nodes++;
            real te[4];
            int mask = wide_hit(w, &wr, r->tfar, te);
            while (mask) {
                stack[sp++] = w->child[lowest_lane(mask)];
                mask &= mask - 1;
            }
        }
        blocked[j] = h.prim >= 0;
    }
}

static const tr_param_def bvh_params[] = {
    { "leaf_size", TR_PARAM_INT, 4, 1, 255, NULL,
      "most primitives in a leaf (smaller leaves are made when the SAH says so)" },
    { "bins", TR_PARAM_INT, 16, 2, BVH_MAX_BINS, NULL, "SAH bins per axis" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_bvh) = {
    { "bvh", "binned-SAH bounding volume hierarchy", bvh_params },
    bvh_build, bvh_intersect, bvh_occluded, bvh_free
};
