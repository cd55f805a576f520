/* accel_tree.c -- traverses a binary tree built outside the core (tr.register_accelerator:
 * a Python build function returns tr.Tree(lo, hi, first, count, prims)).
 *
 * Layout (the usual flat binary one): node 0 is the root; node i is a leaf holding
 * prims[first[i] .. first[i] + count[i]) when count[i] > 0, else an inner node whose children
 * are first[i] and first[i] + 1, both after i (so the tree has no cycles).
 *
 * Checks, node by node in index order, so the message names the first bad node: every index
 * in range, boxes ordered (lo <= hi, no NaN), each child's box inside its parent's and each
 * leaf's box around its primitives' bounds up to the rounding of the precision; then every
 * primitive reachable from the root and the depth at most TREE_MAX_DEPTH. The stored boxes are
 * rounded outward to `real` and grown to hold their children and primitives exactly, so
 * rounding never culls a hit. Primitives with unusable bounds (inf, NaN: tr_cells.c's
 * cells_bounded) are also tested for every ray.
 *
 * Traversal: depth first, the nearer child first (by the slab test's entry distance); a node
 * whose entry lies beyond the nearest hit so far is skipped. Counters: nodes entered, leaves
 * entered (cells), primitive tests. */

#define TREE_MAX_DEPTH 128

typedef struct { tr_box box; int32_t first, count; } tree_node;
typedef struct {
    tree_node *node;
    int32_t nnodes;
    int32_t *prims, nrefs;
    int32_t *extra, nextra;    /* primitives with unusable bounds: tested for every ray */
} tree;

static void tree_free(void *state) {
    tree *T = state;
    if (!T) return;
    free(T->node); free(T->prims); free(T->extra); free(T);
}

/* 1 if [ilo, ihi] lies inside [olo, ohi] up to a few roundings of real. */
static int tree_inside(const double *ilo, const double *ihi, const double *olo, const double *ohi) {
    for (int k = 0; k < 3; k++) {
        const double tol = 4 * REAL_EPS * (fabs(olo[k]) + fabs(ohi[k]) + fabs(ilo[k]) + fabs(ihi[k]));
        if (!(ilo[k] >= olo[k] - tol && ihi[k] <= ohi[k] + tol)) return 0;
    }
    return 1;
}

static real tree_round_down(double x) {
    real r = (real)x;
    return (double)r > x ? real_nextafter(r, -(real)INFINITY) : r;
}
static real tree_round_up(double x) {
    real r = (real)x;
    return (double)r < x ? real_nextafter(r, (real)INFINITY) : r;
}

static tr_status tree_bad(char *err, const char *fmt, int64_t i, int64_t a, int64_t b) {
    snprintf(err, TR_ERRLEN, fmt, (long long)i, (long long)a, (long long)b);
    return TR_ERR_VALUE;
}

/* Checks the tree (messages name the first bad node); depth[] gets each node's depth. */
static tr_status tree_check(const tr_scene *s, const tr_tree_desc *t, int32_t *depth, uint8_t *seen,
                            char *err) {
    const int64_t M = t->nnodes, P = t->nrefs;
    if (M < 1 && s->nprims == 0) return TR_OK;        /* an empty scene: all misses */
    if (M < 1) return tree_bad(err, "tree: needs at least the root node (got %lld nodes)", M, 0, 0);
    if (M > INT32_MAX / 2 || P > INT32_MAX) return tree_bad(err, "tree: too large (%lld nodes, %lld prims)", M, P, 0);
    for (int64_t i = 0; i < M; i++) {   /* first the nodes themselves, then how they link */
        for (int k = 0; k < 3; k++)
            if (!(t->lo[3 * i + k] <= t->hi[3 * i + k]))
                return tree_bad(err, "tree: node %lld has a box with lo > hi or NaN on axis %lld", i, k, 0);
        if (t->count[i] < 0) return tree_bad(err, "tree: node %lld has count %lld < 0", i, t->count[i], 0);
    }
    for (int64_t i = 0; i < M; i++) {
        const double *lo = t->lo + 3 * i, *hi = t->hi + 3 * i;
        const int64_t first = t->first[i], count = t->count[i];
        if (count > 0) {
            if (first < 0 || first > P - count)
                return tree_bad(err, "tree: leaf node %lld lists prims[%lld:+%lld], outside the prims array",
                                i, first, count);
            for (int64_t j = first; j < first + count; j++) {
                const int64_t q = t->prims[j];
                if (q < 0 || q >= s->nprims)
                    return tree_bad(err, "tree: leaf node %lld holds primitive index %lld, outside [0, %lld)",
                                    i, q, s->nprims);
                const tr_box *b = &s->bounds[q];
                if (!cells_bounded(b)) continue;
                const double blo[3] = { b->lo[0], b->lo[1], b->lo[2] }, bhi[3] = { b->hi[0], b->hi[1], b->hi[2] };
                if (!tree_inside(blo, bhi, lo, hi))
                    return tree_bad(err, "tree: leaf node %lld: its box does not hold primitive %lld", i, q, 0);
            }
        } else {
            if (first <= i || first + 1 >= M)
                return tree_bad(err, "tree: inner node %lld has children %lld and %lld: they must be "
                                "after it and below the node count", i, first, first + 1);
            for (int c = 0; c < 2; c++)
                if (!tree_inside(t->lo + 3 * (first + c), t->hi + 3 * (first + c), lo, hi))
                    return tree_bad(err, "tree: node %lld: the box of its child %lld is outside its box",
                                    i, first + c, 0);
        }
    }
    /* Reachability and depth in one pass: children come after their parents. */
    for (int64_t i = 0; i < M; i++) depth[i] = -1;
    depth[0] = 0;
    for (int64_t i = 0; i < M; i++) {
        if (depth[i] < 0) continue;
        if (depth[i] > TREE_MAX_DEPTH)
            return tree_bad(err, "tree: node %lld lies at depth %lld, deeper than %lld", i, depth[i], TREE_MAX_DEPTH);
        if (t->count[i] > 0) {
            for (int64_t j = t->first[i]; j < t->first[i] + t->count[i]; j++) seen[t->prims[j]] = 1;
        } else {
            for (int c = 0; c < 2; c++)
                if (depth[t->first[i] + c] < depth[i] + 1) depth[t->first[i] + c] = depth[i] + 1;
        }
    }
    for (int32_t q = 0; q < s->nprims; q++)
        if (!seen[q]) return tree_bad(err, "tree: primitive %lld is in no leaf reachable from node 0", q, 0, 0);
    return TR_OK;
}

static tr_status tree_build(const tr_scene *s, const tr_tree_desc *t, void **state,
                            tr_build_stats *st, char *err) {
    const int64_t M = t->nnodes;
    int32_t *depth = malloc((size_t)(M > 0 ? M : 1) * sizeof *depth);
    uint8_t *seen = calloc((size_t)(s->nprims ? s->nprims : 1), 1);
    tree *T = calloc(1, sizeof *T);
    if (!depth || !seen || !T) { free(depth); free(seen); free(T); return TR_ERR_NOMEM; }
    tr_status rc = tree_check(s, t, depth, seen, err);
    free(seen);
    if (rc != TR_OK) { free(depth); tree_free(T); return rc; }
    T->nnodes = (int32_t)M;
    T->nrefs = (int32_t)t->nrefs;
    T->node = malloc((size_t)M * sizeof *T->node);
    T->prims = malloc((size_t)(T->nrefs ? T->nrefs : 1) * sizeof *T->prims);
    T->extra = malloc((size_t)(s->nprims ? s->nprims : 1) * sizeof *T->extra);
    if (!T->node || !T->prims || !T->extra) { free(depth); tree_free(T); return TR_ERR_NOMEM; }
    for (int64_t j = 0; j < t->nrefs; j++) T->prims[j] = (int32_t)t->prims[j];
    for (int32_t q = 0; q < s->nprims; q++)
        if (!cells_bounded(&s->bounds[q])) T->extra[T->nextra++] = q;
    /* Boxes rounded outward, then grown bottom-up around children and primitives. */
    int32_t leaves = 0, max_depth = 0;
    for (int64_t i = M - 1; i >= 0; i--) {
        tree_node *n = &T->node[i];
        n->first = (int32_t)t->first[i];
        n->count = (int32_t)t->count[i];
        for (int k = 0; k < 3; k++) {
            n->box.lo[k] = tree_round_down(t->lo[3 * i + k]);
            n->box.hi[k] = tree_round_up(t->hi[3 * i + k]);
        }
        if (n->count > 0) {
            for (int32_t j = n->first; j < n->first + n->count; j++)
                if (cells_bounded(&s->bounds[T->prims[j]])) box_grow(&n->box, &s->bounds[T->prims[j]]);
        } else {
            box_grow(&n->box, &T->node[n->first].box);
            box_grow(&n->box, &T->node[n->first + 1].box);
        }
        if (depth[i] >= 0) { leaves += n->count > 0; if (depth[i] > max_depth) max_depth = depth[i]; }
    }
    free(depth);
    *state = T;
    tr_stat(st, "nodes", (double)M);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "max_depth", max_depth);
    tr_stat(st, "refs", (double)T->nrefs);
    tr_stat(st, "unbounded", T->nextra);
    tr_stat(st, "memory", (double)M * sizeof(tree_node) + (double)T->nrefs * sizeof(int32_t));
    return TR_OK;
}

/* One ray; any = 1: stop at the first hit (occlusion). */
static void tree_trace(const tree *T, const tr_scene *s, const tr_ray *r, tr_hit *h,
                       tr_counters *c, int any) {
    struct { int32_t node; real t; } stack[TREE_MAX_DEPTH + 2];
    int sp = 0;
    real te;
    if (T->nnodes == 0) return;
    if (box_hit(&T->node[0].box, r, h->t, &te)) { stack[0].node = 0; stack[0].t = te; sp = 1; }
    while (sp > 0) {
        sp--;
        if (stack[sp].t > h->t) continue;            /* beyond the nearest hit so far */
        const tree_node *n = &T->node[stack[sp].node];
        c->nodes++;
        if (n->count > 0) {
            c->cells++;
            for (int32_t j = n->first; j < n->first + n->count; j++) {
                c->prims++;
                if (prim_intersect(s, T->prims[j], r, h) && any) return;
            }
            continue;
        }
        real ta, tb;
        const int32_t a = n->first;
        const int ha = box_hit(&T->node[a].box, r, h->t, &ta), hb = box_hit(&T->node[a + 1].box, r, h->t, &tb);
        if (ha && hb) {                               /* push the farther child first */
            const int near_a = ta <= tb;
            stack[sp].node = near_a ? a + 1 : a; stack[sp++].t = near_a ? tb : ta;
            stack[sp].node = near_a ? a : a + 1; stack[sp++].t = near_a ? ta : tb;
        } else if (ha || hb) {
            stack[sp].node = ha ? a : a + 1; stack[sp++].t = ha ? ta : tb;
        }
    }
}

static void tree_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                           tr_hit *hits, tr_counters *c) {
    const tree *T = state;
    for (int j = 0; j < n; j++) {
        tree_trace(T, s, &rays[j], &hits[j], &c[j], 0);
        cells_test_extra(s, T->extra, T->nextra, &rays[j], &hits[j], &c[j], 0);
    }
}

static void tree_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          uint8_t *blocked, tr_counters *c) {
    const tree *T = state;
    for (int j = 0; j < n; j++) {
        tr_hit h = { rays[j].tfar, 0, 0, -1 };
        tree_trace(T, s, &rays[j], &h, &c[j], 1);
        if (h.prim < 0) cells_test_extra(s, T->extra, T->nextra, &rays[j], &h, &c[j], 1);
        blocked[j] = h.prim >= 0;
    }
}

static const tr_param_def tree_params[] = { TR_PARAM_END };

/* Not in the registry list: tr_query.c's tr_tree_build hands it out for Python-built trees. */
static const tr_accel TR_SUF(tr_accel_tree) = {
    { "tree", "a binary tree built in Python (tr.register_accelerator)", tree_params },
    NULL, tree_intersect, tree_occluded, tree_free
};
