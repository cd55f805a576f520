/* accel_octree.c -- the paper's section 2.2: a dynamic octree built by insertion, walked by
 * the octant/face adjacency graph of its figure 3 ("graph") or by the parametric algorithm of
 * Revelles, Urena and Lastra 2000 ("parametric") over the same tree.
 *
 * Numbering (the paper's figures 2a, 2b and 3 are lost; docs/accelerators.md has the tables):
 *   octant o = x + 2 y + 4 z, each bit 1 for the high half of its axis;
 *   face f = 2 axis + side: 0 -x, 1 +x, 2 -y, 3 +y, 4 -z, 5 +z.
 * Face 1 of octant 7 is then on the parent's boundary, the paper's own example.
 *
 * Build (insertion, the paper's "dynamic subdivision"): objects are inserted one at a time, in
 * primitive order, into every leaf their (padded) bounds overlap. A leaf that exceeds
 * `max_objects` splits into eight children and hands its objects to every child they overlap.
 * What keeps many objects overlapping one point (thousands of coincident spheres) from
 * splitting forever:
 *   - `max_depth`: a leaf at that depth never splits;
 *   - a split is kept only if it separates something: every child ends up with fewer objects
 *     than the parent (the paper asserts this always holds; with overlapping objects it does
 *     not), or all objects fall into one child (a "zoom", which copies no reference). Otherwise
 *     the leaf stays whole and remembers which children would hold all of its objects; each
 *     later object removes the children it does not overlap, and the leaf splits as soon as
 *     none is left (the same test as retrying the split, in O(1) per insertion);
 *   - a global budget of references (32 per object + 4096): no split may exceed it, and a leaf
 *     refused for the budget stays a leaf.
 * Leaf lists stay in primitive order, so ties between coincident objects resolve as brute
 * force resolves them (the lowest primitive index).
 *
 * Traversal: octants in the order the ray crosses them, recursing into the children of each
 * listed octant that has children. A primitive stored in several leaves is tested once per
 * ray (a small per-ray mailbox). Stop rules as in accel_quadrant.c: "exact" stops at a leaf
 * only if the nearest hit lies before the leaf's exit, "paper" at the first leaf with any hit.
 *
 * Counters: nodes = tree nodes entered (leaves included), cells = leaves entered. The most
 * sibling octants entered under one parent (the paper says at most three) is measured per ray
 * and, with probe_rays > 0, over a probe of rays at build time (build statistics probe_*).
 */

typedef struct {
    tr_box box;
    int32_t child;             /* first of the 8 children, in octant order; -1: leaf */
    int32_t first, count;      /* leaf: references idx[first .. first + count) */
} oct_node;

typedef struct {
    int empty, paper, graph;
    oct_node *nodes;
    int32_t nnodes;
    int32_t *idx;
    int64_t nrefs;
    int32_t *extra, nextra;    /* primitives with unusable bounds: tested for every ray */
} octree;

#define OCT_INF ((real)INFINITY)
#define OCT_MAX_DEPTH 20

/* Paper figure 3, rebuilt from its description: OCT_ADJ[o][f] is the sibling octant that lies
 * against face f of octant o (it is entered through face f ^ 1), or -1 when f lies on the
 * parent's boundary (a ray leaving through it leaves the parent). 24 graph nodes "o/f". */
static const int8_t OCT_ADJ[8][6] = {
    /*        -x  +x  -y  +y  -z  +z */
    /* 0 */ { -1,  1, -1,  2, -1,  4 },
    /* 1 */ {  0, -1, -1,  3, -1,  5 },
    /* 2 */ { -1,  3,  0, -1, -1,  6 },
    /* 3 */ {  2, -1,  1, -1, -1,  7 },
    /* 4 */ { -1,  5, -1,  6,  0, -1 },
    /* 5 */ {  4, -1, -1,  7,  1, -1 },
    /* 6 */ { -1,  7,  4, -1,  2, -1 },
    /* 7 */ {  6, -1,  5, -1,  3, -1 },
};

static void oct_child_box(const tr_box *b, int o, tr_box *c) {
    for (int k = 0; k < 3; k++) {
        const real mid = (real)0.5 * (b->lo[k] + b->hi[k]);
        c->lo[k] = (o >> k & 1) ? mid : b->lo[k];
        c->hi[k] = (o >> k & 1) ? b->hi[k] : mid;
    }
}

/* ---- build ---------------------------------------------------------------------------- */

typedef struct {
    tr_box box;
    int32_t child, depth;
    int32_t n, cap;            /* leaf: objects, capacity */
    uint8_t stuck;             /* 0: may split; 1: refused, see `full`; 2: refused for the budget */
    uint8_t full;              /* stuck == 1: children that would hold all of the leaf's objects */
    int32_t *obj;
} ob_node;

typedef struct {
    const tr_scene *s;
    real pad, ext;             /* the root's padding; its largest extent (cells_prim_pad) */
    int max_objects, max_depth;
    ob_node *nodes;
    int32_t nnodes, capnodes;
    int64_t refs, budget;
    int32_t rejected;
    int budget_hit, nomem;
    uint8_t *member;           /* split scratch: children each object overlaps */
    int32_t member_cap;
} ob_build;

static int ob_overlap(const ob_build *B, const tr_box *box, int32_t i) {
    const tr_box *b = &B->s->bounds[i];
    const real pad = cells_prim_pad(b, B->ext);
    for (int k = 0; k < 3; k++)
        if (b->lo[k] - pad > box->hi[k] || b->hi[k] + pad < box->lo[k]) return 0;
    return 1;
}

static int32_t ob_new_node(ob_build *B, const tr_box *box, int32_t depth) {
    if (B->nnodes == B->capnodes) {
        int32_t cap = B->capnodes ? 2 * B->capnodes : 64;
        ob_node *nn = realloc(B->nodes, (size_t)cap * sizeof *nn);
        if (!nn) { B->nomem = 1; return -1; }
        B->nodes = nn; B->capnodes = cap;
    }
    ob_node *nd = &B->nodes[B->nnodes];
    nd->box = *box; nd->child = -1; nd->depth = depth;
    nd->n = nd->cap = 0; nd->stuck = nd->full = 0; nd->obj = NULL;
    return B->nnodes++;
}

static int ob_push(ob_build *B, ob_node *nd, int32_t i) {
    if (nd->n == nd->cap) {
        int32_t cap = nd->cap ? 2 * nd->cap : 8;
        int32_t *o = realloc(nd->obj, (size_t)cap * sizeof *o);
        if (!o) { B->nomem = 1; return 0; }
        nd->obj = o; nd->cap = cap;
    }
    nd->obj[nd->n++] = i;
    return 1;
}

/* Is the box too fine to split: would its children be narrower (on some axis) than twice the
 * rounding slack of their coordinates? Such children cannot separate objects (every padded
 * object overlaps several of them) and only spend the reference budget: far from the origin in
 * float32 that happens long before max_depth (issue 11.21). */
static int ob_too_fine(const ob_build *B, const tr_box *box) {
    const real pad = cells_prim_pad(box, B->ext);
    for (int k = 0; k < 3; k++)
        if ((box->hi[k] - box->lo[k]) / 2 < 2 * pad) return 1;
    return 0;
}

/* Split leaf ni if it is over-full and the split separates something (see the file head). */
static void ob_try_split(ob_build *B, int32_t ni) {
    ob_node *nd = &B->nodes[ni];
    const int32_t n = nd->n;
    if (B->nomem || n <= B->max_objects || nd->depth >= B->max_depth || nd->stuck) return;
    if (ob_too_fine(B, &nd->box)) return;
    tr_box cb[8];
    for (int o = 0; o < 8; o++) oct_child_box(&nd->box, o, &cb[o]);
    if (n > B->member_cap) {
        uint8_t *m = realloc(B->member, (size_t)n);
        if (!m) { B->nomem = 1; return; }
        B->member = m; B->member_cap = n;
    }
    int32_t cnt[8] = { 0 };
    for (int32_t j = 0; j < n; j++) {
        uint8_t m = 0;
        for (int o = 0; o < 8; o++)
            if (ob_overlap(B, &cb[o], nd->obj[j])) { m |= (uint8_t)(1 << o); cnt[o]++; }
        B->member[j] = m;
    }
    int32_t nonempty = 0;
    uint8_t full = 0;
    int64_t total = 0;
    for (int o = 0; o < 8; o++) {
        if (cnt[o] == n) full |= (uint8_t)(1 << o);
        nonempty += cnt[o] > 0;
        total += cnt[o];
    }
    const int separates = full == 0 || nonempty == 1;
    const int fits = B->refs + total - n <= B->budget;
    if (!separates || !fits) {
        nd->stuck = fits ? 1 : 2;
        nd->full = full;
        B->rejected++;
        if (!fits) B->budget_hit = 1;
        return;
    }
    const int32_t first = B->nnodes;
    const int32_t depth = nd->depth + 1;
    for (int o = 0; o < 8; o++) {
        if (ob_new_node(B, &cb[o], depth) < 0) return;   /* nd may move: not used below */
    }
    nd = &B->nodes[ni];
    for (int32_t j = 0; j < n; j++)
        for (int o = 0; o < 8; o++)
            if (B->member[j] & (1 << o)) {
                if (!ob_push(B, &B->nodes[first + o], nd->obj[j])) return;
            }
    free(nd->obj);
    nd->obj = NULL; nd->n = nd->cap = 0; nd->child = first;
    B->refs += total - n;
    for (int o = 0; o < 8; o++) ob_try_split(B, first + o);
}

/* Insert object i into every leaf it overlaps; split what overflows. */
static void ob_insert(ob_build *B, int32_t i) {
    int32_t stack[8 * (OCT_MAX_DEPTH + 2)];
    int sp = 0;
    stack[sp++] = 0;
    while (sp > 0 && !B->nomem) {
        const int32_t ni = stack[--sp];
        ob_node *nd = &B->nodes[ni];
        if (!ob_overlap(B, &nd->box, i)) continue;
        if (nd->child >= 0) {
            for (int o = 7; o >= 0; o--) stack[sp++] = nd->child + o;
            continue;
        }
        if (!ob_push(B, nd, i)) return;
        if (nd->stuck == 1) {
            /* A refused leaf: the children that still hold all of its objects. */
            tr_box cb;
            uint8_t m = 0;
            for (int o = 0; o < 8; o++) {
                oct_child_box(&nd->box, o, &cb);
                if (ob_overlap(B, &cb, i)) m |= (uint8_t)(1 << o);
            }
            nd->full &= m;
            if (nd->full) continue;
            nd->stuck = 0;
        }
        ob_try_split(B, ni);
    }
}

static void oct_free(void *state) {
    octree *T = state;
    if (!T) return;
    free(T->nodes); free(T->idx); free(T->extra); free(T);
}

static void oct_probe(const octree *T, int nrays, tr_build_stats *st);

static tr_status oct_build(const tr_scene *s, const tr_params *p, void **state,
                           tr_build_stats *st, char *err) {
    octree *T = calloc(1, sizeof *T);
    if (!T) return TR_ERR_NOMEM;
    ob_build B = { 0 };
    B.s = s;
    B.max_objects = (int)tr_param(p, "max_objects");
    B.max_depth = (int)tr_param(p, "max_depth");
    T->paper = (int)tr_param(p, "stop_rule") == 1;
    T->graph = (int)tr_param(p, "traversal") == 0;
    const int probe = (int)tr_param(p, "probe_rays");
    const int32_t n = s->nprims;
    tr_box root;
    T->extra = malloc((n ? n : 1) * sizeof *T->extra);
    if (!T->extra) { oct_free(T); return TR_ERR_NOMEM; }
    T->nextra = cells_split(s, &root, T->extra);
    if (T->nextra == n) {
        T->empty = 1;
        *state = T;
        cells_stats_unbounded(st, 1, T->nextra);
        return TR_OK;
    }
    B.pad = cells_pad(&root);
    B.budget = 32 * (int64_t)n + 4096;
    B.refs = n - T->nextra;
    for (int k = 0; k < 3; k++) { root.lo[k] -= B.pad; root.hi[k] += B.pad; }
    B.ext = cells_extent(&root);
    ob_new_node(&B, &root, 0);
    for (int32_t i = 0; i < n && !B.nomem; i++)
        if (cells_bounded(&s->bounds[i])) ob_insert(&B, i);

    /* Flatten: the node array as built (children are 8 consecutive nodes), leaf lists packed. */
    int64_t nrefs = 0;
    for (int32_t k = 0; k < B.nnodes; k++) nrefs += B.nodes[k].n;
    T->nnodes = B.nnodes;
    T->nrefs = nrefs;
    if (!B.nomem) {
        T->nodes = malloc((size_t)B.nnodes * sizeof *T->nodes);
        T->idx = malloc((size_t)(nrefs ? nrefs : 1) * sizeof *T->idx);
    }
    if (B.nomem || !T->nodes || !T->idx) {
        for (int32_t k = 0; k < B.nnodes; k++) free(B.nodes[k].obj);
        free(B.nodes); free(B.member); oct_free(T);
        return TR_ERR_NOMEM;
    }
    /* The build's arrays at their largest, at this step: the node array (the part written;
     * the rest of its capacity is never touched) and the leaf lists with their capacity, the
     * split scratch and the unbounded list, beside the packed arrays just allocated. */
    double peak = (double)B.nnodes * sizeof(ob_node) + (double)B.member_cap + (double)(n ? n : 1) * sizeof *T->extra
                + (double)B.nnodes * sizeof *T->nodes + (double)(nrefs ? nrefs : 1) * sizeof *T->idx;
    int64_t off = 0;
    int32_t leaves = 0, depth = 0, most = 0;
    for (int32_t k = 0; k < B.nnodes; k++) {
        const ob_node *b = &B.nodes[k];
        peak += (double)b->cap * sizeof(int32_t);
        oct_node *d = &T->nodes[k];
        d->box = b->box; d->child = b->child;
        d->first = (int32_t)off; d->count = b->n;
        if (b->n) memcpy(T->idx + off, b->obj, (size_t)b->n * sizeof *T->idx);
        off += b->n;
        if (b->child < 0) {
            leaves++;
            if (b->depth > depth) depth = b->depth;
            if (b->n > most) most = b->n;
        }
        free(b->obj);
    }
    free(B.nodes); free(B.member);
    int32_t *extra = realloc(T->extra, (size_t)(T->nextra ? T->nextra : 1) * sizeof *T->extra);
    if (extra) T->extra = extra;        /* the unbounded list at the size used */
    *state = T;
    tr_stat(st, "nodes", T->nnodes);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "max_depth", depth);
    tr_stat(st, "refs", (double)nrefs);
    tr_stat(st, "max_leaf_objects", most);
    tr_stat(st, "splits_rejected", B.rejected);
    tr_stat(st, "budget_exhausted", B.budget_hit);
    tr_stat(st, "unbounded", T->nextra);
    tr_stat(st, "memory", (double)T->nnodes * sizeof(oct_node) + (double)nrefs * sizeof(int32_t)
                          + (double)T->nextra * sizeof(int32_t));
    tr_stat(st, "build_memory", peak);
    if (probe > 0) oct_probe(T, probe, st);
    return TR_OK;
}

/* ---- traversal ------------------------------------------------------------------------ */

typedef struct {
    const octree *T;
    const tr_scene *s;
    const tr_ray *r;
    tr_hit *h;
    tr_counters *c;
    cells_mailbox *mb;
    int any;                   /* occlusion: stop at the first hit */
    int walk_only;             /* probe: walk the cells, test no primitive */
    int done;
    int par[3];                /* axes the ray runs parallel to */
    int a;                     /* parametric: mirror mask (axes with negative direction) */
    int max_sib;               /* most children entered under one parent */
    int64_t leaves;
} oct_ctx;

/* Test a leaf's primitives; decide whether the walk ends here. tout: the leaf's exit. */
static void oct_leaf(oct_ctx *X, const oct_node *nd, real tout) {
    X->c->cells++;
    X->leaves++;
    if (X->walk_only) return;
    const int32_t *idx = X->T->idx + nd->first;
    int found = 0;
    for (int32_t j = 0; j < nd->count; j++) {
        if (cells_mb_seen(X->mb, idx[j])) continue;
        X->c->prims++;
        found |= prim_intersect(X->s, idx[j], X->r, X->h);
        if (X->any && found) { X->done = 1; return; }
    }
    if (X->T->paper && found) X->done = 1;                          /* paper: first leaf hit */
    else if (X->h->prim >= 0 && X->h->t < tout - cells_margin(tout)) X->done = 1;   /* exact */
}

/* The paper's walk over the face-adjacency graph, in node ni, for the ray's parameters
 * [ts, tx] inside it. */
static void oct_graph(oct_ctx *X, int32_t ni, real ts, real tx) {
    const octree *T = X->T;
    const tr_ray *r = X->r;
    const oct_node *nd = &T->nodes[ni];
    X->c->nodes++;
    if (nd->child < 0) { oct_leaf(X, nd, tx); return; }
    const oct_node *kids = &T->nodes[nd->child];
    /* Locate the octant holding the point where the ray enters this node (a point on a
     * mid-plane belongs to the side the ray moves into). */
    int o = 0;
    for (int k = 0; k < 3; k++) {
        const real mid = kids[0].box.hi[k], pk = r->o[k] + ts * r->d[k];
        if (pk > mid || (pk == mid && !signbit(r->d[k]))) o |= 1 << k;
    }
    int fe = -1, sib = 0;
    for (;;) {
        if (ts > X->h->t) { X->done = 1; break; }     /* the rest lies beyond the nearest hit */
        /* The faces of octant o the ray crosses, the entry face ignored: on each axis it can
         * only leave through the face its direction points to; the first one reached is the
         * exit face. */
        const oct_node *ch = &kids[o];
        int fx = -1;
        real tf = OCT_INF;
        for (int k = 0; k < 3; k++) {
            if (X->par[k]) continue;
            const int pos = r->d[k] > 0, f = 2 * k + pos;
            if (f == fe) continue;
            const real t = ((pos ? ch->box.hi[k] : ch->box.lo[k]) - r->o[k]) * r->inv[k];
            if (t < tf) { tf = t; fx = f; }
        }
        const real tout = tf < tx ? tf : tx;
        if (tout >= ts) { oct_graph(X, nd->child + o, ts, tout); sib++; }
        if (X->done || fx < 0 || !(tf < tx)) break;   /* the segment ends inside octant o */
        const int next = OCT_ADJ[o][fx];
        if (next < 0) break;                           /* boundary face: leaves the node */
        fe = fx ^ 1;                                   /* the face it enters through */
        o = next;
        if (tf > ts) ts = tf;
    }
    if (sib > X->max_sib) X->max_sib = sib;
}

/* Revelles, Urena, Lastra 2000 (proc_subtree): the node's slab parameters t0, t1 in the frame
 * where every direction component is >= 0 (mirror mask X->a); children get theirs from the
 * midpoints tm; the first child from comparing tm with the entry parameter; the next from
 * the exit plane (argmin of the child's t1), or the node is left. Returns 1 if entered. */
static int oct_param(oct_ctx *X, int32_t ni, const real t0[3], const real t1[3]) {
    const real tenter = rmax(rmax(t0[0], t0[1]), t0[2]);
    const real texit = rmin(rmin(t1[0], t1[1]), t1[2]);
    if (texit < X->r->tnear) return 0;                  /* the ray starts after this node */
    if (tenter > X->h->t) { X->done = 1; return 0; }     /* beyond the nearest hit */
    const octree *T = X->T;
    const tr_ray *r = X->r;
    const oct_node *nd = &T->nodes[ni];
    X->c->nodes++;
    if (nd->child < 0) { oct_leaf(X, nd, texit); return 1; }
    const oct_node *kids = &T->nodes[nd->child];
    real tm[3];
    for (int k = 0; k < 3; k++) {
        if (X->par[k]) {
            /* Parallel: the ray stays in one half for ever (high half in the mirrored frame:
             * already crossed, -inf; low half: never crosses, +inf). */
            const int high = r->o[k] >= kids[0].box.hi[k];
            tm[k] = (high ^ (X->a >> k & 1)) ? -OCT_INF : OCT_INF;
        } else {
            tm[k] = (real)0.5 * t0[k] + (real)0.5 * t1[k];
        }
    }
    const real ts = rmax(tenter, r->tnear);
    int cur = 0;
    for (int k = 0; k < 3; k++) if (tm[k] <= ts) cur |= 1 << k;   /* first_node */
    int sib = 0;
    for (;;) {
        real c0[3], c1[3];
        for (int k = 0; k < 3; k++) {
            const int bit = cur >> k & 1;
            c0[k] = bit ? tm[k] : t0[k];
            c1[k] = bit ? t1[k] : tm[k];
        }
        sib += oct_param(X, nd->child + (cur ^ X->a), c0, c1);
        if (X->done) break;
        int ax = 0;                                                 /* new_node */
        if (c1[1] < c1[ax]) ax = 1;
        if (c1[2] < c1[ax]) ax = 2;
        if (cur >> ax & 1) break;                                   /* leaves the node */
        cur |= 1 << ax;
    }
    if (sib > X->max_sib) X->max_sib = sib;
    return 1;
}

/* One ray through the tree. */
static void oct_trace(oct_ctx *X) {
    const octree *T = X->T;
    const tr_ray *r = X->r;
    X->done = 0; X->max_sib = 0; X->leaves = 0; X->a = 0;
    if (T->empty) return;
    const tr_box *b = &T->nodes[0].box;
    real t0[3], t1[3];
    for (int k = 0; k < 3; k++) {
        X->par[k] = cells_parallel(r, k);
        if (signbit(r->d[k])) X->a |= 1 << k;
        if (X->par[k]) {
            if (r->o[k] < b->lo[k] || r->o[k] > b->hi[k]) return;
            t0[k] = -OCT_INF; t1[k] = OCT_INF;
        } else {
            const real near = r->d[k] > 0 ? b->lo[k] : b->hi[k], far = r->d[k] > 0 ? b->hi[k] : b->lo[k];
            t0[k] = (near - r->o[k]) * r->inv[k];
            t1[k] = (far - r->o[k]) * r->inv[k];
        }
    }
    const real te = rmax(rmax(rmax(t0[0], t0[1]), t0[2]), r->tnear);
    const real tx = rmin(rmin(rmin(t1[0], t1[1]), t1[2]), X->h->t);
    if (!(te <= tx)) return;
    if (T->graph) oct_graph(X, 0, te, tx);
    else oct_param(X, 0, t0, t1);
}

/* One ray: the tree, then the primitives kept outside it. */
static void oct_query(oct_ctx *X) {
    oct_trace(X);
    if (X->walk_only) return;
    cells_test_extra(X->s, X->T->extra, X->T->nextra, X->r, X->h, X->c, X->any);
}

/* The octree's own per-ray counter (hits.counters["max_siblings"], also hits.max_siblings). */
enum { OCT_COUNTER_MAX_SIBLINGS };
static const char *const oct_counters[] = { "max_siblings", NULL };

static void oct_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          tr_hit *hits, tr_counters *c) {
    cells_mailbox mb;
    cells_mb_init(&mb);
    oct_ctx X = { state, s, NULL, NULL, NULL, &mb, 0, 0 };
    for (int j = 0; j < n; j++) {
        X.r = &rays[j]; X.h = &hits[j]; X.c = &c[j];
        oct_query(&X);
        cells_mb_clear(&mb);
        c[j].extra[OCT_COUNTER_MAX_SIBLINGS] = X.max_sib;
    }
}

static void oct_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                         uint8_t *blocked, tr_counters *c) {
    cells_mailbox mb;
    cells_mb_init(&mb);
    oct_ctx X = { state, s, NULL, NULL, NULL, &mb, 1, 0 };
    for (int j = 0; j < n; j++) {
        tr_hit h = { rays[j].tfar, 0, 0, -1 };
        X.r = &rays[j]; X.h = &h; X.c = &c[j];
        oct_query(&X);
        cells_mb_clear(&mb);
        blocked[j] = h.prim >= 0;
    }
}

/* ---- probe: the octants a ray crosses, measured over many rays ------------------------- */

static uint64_t oct_rng(uint64_t *x) {            /* xorshift64* */
    *x ^= *x >> 12; *x ^= *x << 25; *x ^= *x >> 27;
    return *x * 2685821657736338717ull;
}
static double oct_unif(uint64_t *x) { return (oct_rng(x) >> 11) * (1.0 / 9007199254740992.0); }

/* Walk `nrays` fixed pseudo-random rays (half from inside the root box in random directions,
 * half from outside aimed at random points in it) without testing primitives, and report
 * the most sibling octants entered under one parent and the leaves entered per ray. */
static void oct_probe(const octree *T, int nrays, tr_build_stats *st) {
    const tr_box *b = &T->nodes[0].box;
    double c[3], half = 0;
    for (int k = 0; k < 3; k++) {
        c[k] = 0.5 * ((double)b->lo[k] + b->hi[k]);
        half += 0.25 * ((double)b->hi[k] - b->lo[k]) * ((double)b->hi[k] - b->lo[k]);
    }
    half = sqrt(half);
    uint64_t seed = 0x9E3779B97F4A7C15ull;
    int most = 0;
    int64_t rays4 = 0, leaves = 0, leaves_max = 0;
    for (int i = 0; i < nrays; i++) {
        double o[3], d[3], len;
        do {
            for (int k = 0; k < 3; k++) d[k] = 2 * oct_unif(&seed) - 1;
            len = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        } while (len > 1 || len < 1e-3);
        for (int k = 0; k < 3; k++) d[k] /= len;
        if (i % 2 == 0) {
            for (int k = 0; k < 3; k++) o[k] = b->lo[k] + oct_unif(&seed) * ((double)b->hi[k] - b->lo[k]);
        } else {
            double target[3];
            for (int k = 0; k < 3; k++) {
                target[k] = b->lo[k] + oct_unif(&seed) * ((double)b->hi[k] - b->lo[k]);
                o[k] = c[k] + 2 * half * d[k];
            }
            len = 0;
            for (int k = 0; k < 3; k++) { d[k] = target[k] - o[k]; len += d[k] * d[k]; }
            len = sqrt(len);
            for (int k = 0; k < 3; k++) d[k] /= len;
        }
        tr_ray r;
        memset(&r, 0, sizeof r);
        for (int k = 0; k < 3; k++) {
            r.o[k] = (real)o[k]; r.d[k] = (real)d[k];
            r.inv[k] = 1 / r.d[k];
        }
        r.tnear = 0; r.tfar = OCT_INF;
        tr_hit h = { OCT_INF, 0, 0, -1 };
        tr_counters cnt = { 0 };
        oct_ctx X = { T, NULL, &r, &h, &cnt, NULL, 0, 1 };
        oct_trace(&X);
        if (X.max_sib > most) most = X.max_sib;
        rays4 += X.max_sib >= 4;
        leaves += X.leaves;
        if (X.leaves > leaves_max) leaves_max = X.leaves;
    }
    tr_stat(st, "probe_rays", nrays);
    tr_stat(st, "probe_max_siblings", most);
    tr_stat(st, "probe_rays_4_siblings", (double)rays4);
    tr_stat(st, "probe_mean_leaves", (double)leaves / nrays);
    tr_stat(st, "probe_max_leaves", (double)leaves_max);
}

static const tr_param_def oct_params[] = {
    { "max_objects", TR_PARAM_INT, 8, 1, 1000000, NULL,
      "a leaf holding more objects than this splits into eight (paper 2.2)" },
    { "max_depth", TR_PARAM_INT, 10, 0, OCT_MAX_DEPTH, NULL, "leaves at this depth never split" },
    { "stop_rule", TR_PARAM_CHOICE, 0, 0, 0, "exact|paper",
      "exact: stop at a leaf only if the hit lies inside it (always correct); "
      "paper: stop at the first octant with any hit (the paper's rule)" },
    { "traversal", TR_PARAM_CHOICE, 0, 0, 0, "graph|parametric",
      "graph: the paper's octant/face adjacency walk; parametric: Revelles et al. 2000" },
    { "probe_rays", TR_PARAM_INT, 0, 0, 1000000, NULL,
      "measure the octants crossed by this many fixed random rays at build time "
      "(build statistics probe_*)" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_octree) = {
    { "octree", "the paper's dynamic octree (section 2.2), adjacency-graph or parametric walk",
      oct_params, oct_counters },
    oct_build, oct_intersect, oct_occluded, oct_free
};
