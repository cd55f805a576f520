/* accel_bvh.c -- bounding volume hierarchy: binned SAH build, flat node array, ordered
 * stack traversal.
 *
 * Build: top-down, `bins` bins over the centroid bounds on each axis, cost
 * C_trav + (N_L A_L + N_R A_R) / A (Wald 2007; pbrt-v3 bvh.cpp; C_trav = C_isect = 1). A node
 * becomes a leaf when it holds at most `leaf_size` primitives and no split is cheaper than
 * testing them all. Degenerate cases (all centroids equal, depth near the stack limit) split
 * at the median of the index range, so the tree is always finite and at most 71 deep.
 *
 * Node layout (float: 32 bytes, double: 56): the box, then `first` and `count`.
 *   leaf:  count > 0, primitives idx[first .. first + count)
 *   inner: count == 0, children at first and first + 1
 */

typedef struct {
    tr_box box;
    int32_t first, count;
} bvh_node;

typedef struct {
    bvh_node *nodes;
    int32_t nnodes;
    int32_t *idx;          /* primitive indices, leaves point into it */
} bvh;

#define BVH_MAX_DEPTH 40   /* SAH splits; median splits below add at most 31 levels */
#define BVH_STACK 80
#define BVH_MAX_BINS 64

typedef struct { int32_t node, begin, end, depth; } bvh_job;

static void bvh_free(void *state) {
    bvh *b = state;
    if (!b) return;
    free(b->nodes); free(b->idx); free(b);
}

static real centroid(const tr_box *b, int k) { return (real)0.5 * (b->lo[k] + b->hi[k]); }

static tr_status bvh_build(const tr_scene *s, const tr_params *p, void **state,
                           tr_build_stats *st, char *err) {
    const int leaf_size = (int)p->v[0];
    const int nbins = (int)p->v[1];
    const int32_t n = s->nprims;
    bvh *b = calloc(1, sizeof *b);
    if (!b) return TR_ERR_NOMEM;
    b->nodes = malloc((n > 0 ? 2 * (int64_t)n - 1 : 1) * sizeof *b->nodes);
    b->idx = malloc((n > 0 ? n : 1) * sizeof *b->idx);
    bvh_job *jobs = malloc(2 * BVH_STACK * sizeof *jobs);
    if (!b->nodes || !b->idx || !jobs) { free(jobs); bvh_free(b); return TR_ERR_NOMEM; }
    for (int32_t i = 0; i < n; i++) b->idx[i] = i;

    int32_t leaves = 0, max_depth = 0;
    b->nnodes = 1;
    int njobs = 0;
    if (n > 0) jobs[njobs++] = (bvh_job){ 0, 0, n, 0 };
    else { box_empty(&b->nodes[0].box); b->nodes[0].first = 0; b->nodes[0].count = -1; }  /* empty */

    while (njobs > 0) {
        bvh_job J = jobs[--njobs];
        bvh_node *node = &b->nodes[J.node];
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
                    int bi = (int)((centroid(pb, k) - cb.lo[k]) * scale);
                    if (bi >= nbins) bi = nbins - 1;
                    if (bi < 0) bi = 0;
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
                    const real cost = accn * box_area(&acc) + right_count[i + 1] * right_area[i + 1];
                    if (cost < best_cost) { best_cost = cost; best_axis = k; best_bin = i; }
                }
            }
        }
        const real area = box_area(&node->box);
        const real split_cost = best_axis >= 0 ? 1 + (area > 0 ? best_cost / area : best_cost) : REAL_MAX;
        const int must_split = cnt > leaf_size;
        if (cnt <= 1 || (!must_split && split_cost >= cnt)) {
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
                int bi = (int)((centroid(pb, best_axis) - cb.lo[best_axis]) * scale);
                if (bi >= nbins) bi = nbins - 1;
                if (bi <= best_bin) i++;
                else { int32_t t = b->idx[i]; b->idx[i] = b->idx[j]; b->idx[j] = t; j--; }
            }
            mid = i;
            if (mid == J.begin || mid == J.end) mid = J.begin + cnt / 2;
        } else {
            mid = J.begin + cnt / 2;     /* no usable split: halve the index range */
        }
        const int32_t left = b->nnodes;
        b->nnodes += 2;
        node->first = left; node->count = 0;
        jobs[njobs++] = (bvh_job){ left + 1, mid, J.end, J.depth + 1 };
        jobs[njobs++] = (bvh_job){ left, J.begin, mid, J.depth + 1 };
    }
    free(jobs);
    tr_stat(st, "nodes", b->nnodes);
    tr_stat(st, "leaves", n > 0 ? leaves : 1);
    tr_stat(st, "max_depth", max_depth);
    tr_stat(st, "memory", (double)b->nnodes * sizeof(bvh_node) + (double)n * sizeof(int32_t));
    *state = b;
    return TR_OK;
}

/* Closest hit: descend into the nearer child first, keep the farther one with its entry
 * distance on the stack, and skip it later if a hit has come nearer. */
static void bvh_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          tr_hit *hits, tr_counters *c) {
    const bvh *b = state;
    const bvh_node *nodes = b->nodes;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit *h = &hits[j];
        int32_t stack[BVH_STACK];
        real stack_t[BVH_STACK];
        int sp = 0;
        real t0;
        if (nodes[0].count < 0 || !box_hit(&nodes[0].box, r, h->t, &t0)) continue;
        int32_t ni = 0;
        for (;;) {
            const bvh_node *node = &nodes[ni];
            c[j].nodes++;
            if (node->count > 0) {
                c[j].cells++;
                c[j].prims += node->count;
                for (int32_t k = 0; k < node->count; k++)
                    prim_intersect(s, b->idx[node->first + k], r, h);
            } else {
                real tl, tr_;
                const int hl = box_hit(&nodes[node->first].box, r, h->t, &tl);
                const int hr = box_hit(&nodes[node->first + 1].box, r, h->t, &tr_);
                if (hl && hr) {
                    const int near_left = tl <= tr_;
                    stack[sp] = node->first + near_left;
                    stack_t[sp++] = near_left ? tr_ : tl;
                    ni = node->first + !near_left;
                    continue;
                }
                if (hl) { ni = node->first; continue; }
                if (hr) { ni = node->first + 1; continue; }
            }
            /* Pop the next subtree that can still hold a nearer hit. */
            while (sp > 0 && stack_t[sp - 1] > h->t) sp--;
            if (sp == 0) break;
            ni = stack[--sp];
        }
    }
}

static void bvh_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                         uint8_t *blocked, tr_counters *c) {
    const bvh *b = state;
    const bvh_node *nodes = b->nodes;
    for (int j = 0; j < n; j++) {
        const tr_ray *r = &rays[j];
        tr_hit h = { r->tfar, 0, 0, -1 };
        int32_t stack[BVH_STACK];
        int sp = 0;
        real t0;
        blocked[j] = 0;
        if (nodes[0].count < 0 || !box_hit(&nodes[0].box, r, r->tfar, &t0)) continue;
        int32_t ni = 0;
        for (;;) {
            const bvh_node *node = &nodes[ni];
            c[j].nodes++;
            if (node->count > 0) {
                c[j].cells++;
                int32_t k = 0;
                while (k < node->count && !prim_intersect(s, b->idx[node->first + k], r, &h)) k++;
                c[j].prims += k < node->count ? k + 1 : k;
                if (h.prim >= 0) { blocked[j] = 1; break; }
            } else {
                real tl, tr_;
                const int hl = box_hit(&nodes[node->first].box, r, r->tfar, &tl);
                const int hr = box_hit(&nodes[node->first + 1].box, r, r->tfar, &tr_);
                if (hl && hr) { stack[sp++] = node->first + 1; ni = node->first; continue; }
                if (hl) { ni = node->first; continue; }
                if (hr) { ni = node->first + 1; continue; }
            }
            if (sp == 0) break;
            ni = stack[--sp];
        }
    }
}

static const tr_param_def bvh_params[] = {
    { "leaf_size", TR_PARAM_INT, 4, 1, 255, NULL,
      "most primitives in a leaf (smaller leaves are made when the SAH says so)" },
    { "bins", TR_PARAM_INT, 16, 2, BVH_MAX_BINS, NULL, "SAH bins per axis" },
};

const tr_accel TR_SUF(tr_accel_bvh) = {
    { "bvh", "binned-SAH bounding volume hierarchy", bvh_params, 2 },
    bvh_build, bvh_intersect, bvh_occluded, bvh_free
};
