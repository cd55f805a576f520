/* accel_bvh.c -- bounding volume hierarchy: binned SAH build of a binary tree, collapsed into
 * a flat array of wide nodes (4 or 8 lanes), ordered stack traversal.
 *
 * Instruction sets: the queries are compiled four times from one source, accel_bvh_lanes.inc
 * (portable and sse: 4-wide nodes and triangle groups; avx2 and avx512: 8-wide), and each
 * build picks one at run time (tr_isa.c: the widest the CPU supports, or TR_ISA); the tree is
 * built for that width and its queries always run that set's kernels. Hits agree bit for bit
 * between the sets (t, u, v, prim), up to ties between primitives at the same t.
 *
 * Build: top-down, `bins` bins over the centroid bounds on each axis, cost
 * C_trav + (B(N_L) A_L + B(N_R) A_R) / A (Wald 2007; pbrt-v3 bvh.cpp; C_trav = C_isect = 1),
 * where B(N) = ceil(N / W) counts primitives in blocks of the width W, because a leaf's
 * triangles are tested W at a time (tr_prims.c; Embree's SAH block size). A node becomes a
 * leaf when it holds at most `leaf_size` primitives and no split is cheaper than testing them
 * all. Degenerate cases (all centroids equal, depth near the stack limit) split at the median
 * of the index range, so the tree is always finite and at most 71 deep. The build runs on the
 * threads of the call, over compact per-primitive records, and gives the same tree bit for bit
 * for any thread count ("the build" below).
 *
 * Collapse: the binary tree's inner nodes that become wide nodes are chosen to give the least
 * total area of wide nodes, each holding at most W children (a dynamic programme over the
 * binary tree, collapse_costs; Ylitie et al. 2017). The greedy collapse it replaced (open the
 * largest inner child until there are W) left the lowest wide nodes with 2-3 children: 3.4 on
 * average at W = 8, now 6; random rays visit 4-6 % fewer nodes and coherent ones take 10-14 %
 * less time, with the same leaves and hits. Wide nodes store their children's boxes as
 * structure-of-arrays, so the W slab tests are one
 * SIMD operation per step.
 *
 * Binary node (build only): the box, then `first` and `count`.
 *   leaf:  count > 0, primitives idx[first .. first + count); inner: count == 0, children at
 *   first and first + 1.
 * Wide node (accel_bvh_lanes.inc; 128 bytes at W = 4, 256 at W = 8, in both precisions):
 * box[6][W] as floats (float64 boxes rounded outward, so the slab test stays conservative and
 * the leaves' test in double is exact), then child[W], each a reference: >= 0 an inner child
 * (a wide node index), < 0 a leaf, ~(byte offset << 8 | count): a leaf of `count` primitives
 * packed by tr_prims.c (triangles W to a SIMD group) starting at that byte of `prims`. An empty
 * lane has the box lo = +inf, hi = -inf, which no ray's slab test accepts (bvh_wide_hit), and
 * child 0 (the root, never anyone's child). The node array and the leaves start on a cache
 * line.
 *
 * Traversal stack: a wide node pushes at most W - 1 entries more than it pops (W lanes hit,
 * one followed), and each node is visited at most once per ray, so a tree whose inner wide
 * nodes lie on at most D levels never needs more than (W - 1) D + 1 entries. The build
 * measures D and refuses a tree that would not fit BVH_STACK (it cannot happen: D <= 72).
 */

/* A box as floats: the build's boxes (float64 bounds rounded outward, exact in float32). */
typedef struct { float lo[3], hi[3]; } bvh_fbox;

typedef struct {
    bvh_fbox box;
    int32_t first, count;
} bvh_node;

/* The build's record of one primitive, 32 bytes: its box (rounded outward) and its index.
 * The records are partitioned with the tree, so every pass over a node streams its own. */
typedef struct { float lo[3]; int32_t prim; float hi[3]; int32_t pad; } bvh_ref;

typedef struct {
    void *nodes;           /* wide nodes of `width` lanes (accel_bvh_lanes.inc); [0] is the root */
    int32_t nnodes;
    int32_t levels;        /* levels of inner wide nodes (the stack bound above) */
    int isa, width;        /* TR_ISA_* of the kernels, and their lanes (4 or 8) */
    size_t node_bytes;
    int32_t *idx;          /* primitive indices in leaf order (build only) */
    unsigned char *prims;  /* the packed leaves, in node order (tr_prims.c) */
    int prefetch;          /* one ray at a time prefetches the children it will visit: the
                              tree (nodes and leaves) takes at least BVH_PREFETCH_BYTES */
    int interleave;        /* incoherent batches go BVH_INTERLEAVE rays in turn: the tree
                              takes at least BVH_INTERLEAVE_BYTES (_AMD) */
    int indexed;           /* triangle leaves hold primitive indices (tr_prims.c), and the
                              queries read the vertices from the scene they are given */
} bvh;

#define BVH_MAX_DEPTH 40   /* SAH splits; median splits below add at most 31 levels */
#define BVH_JOBS 80
#define BVH_MAX_LEVELS 72  /* levels of wide nodes: at most the binary tree's depth + 1 */
#define BVH_STACK(w) (((w) - 1) * BVH_MAX_LEVELS + 1)
#define BVH_MAX_BINS 64
#define BVH_CHUNK 8192     /* primitives per chunk of a parallel pass */
#define BVH_TASK (1 << 16) /* nodes of fewer primitives are built as one task each */
/* A smaller tree stays in the L2 and L3 caches, where the prefetches' instructions and their
 * mispredicted loop over the hit lanes (4 of a random ray's 9 mispredictions on a 1k-triangle
 * sphere, by cachegrind) cost more than they save: without them, one ray after another was
 * 1-8 % faster up to 100k triangles (5.5 MiB) and the same at 1M (54 MiB; AMD Zen 5, 2 MiB L2,
 * coherent and random rays, in-process A/B). */
#define BVH_PREFETCH_BYTES (16.0 * 1024 * 1024)
/* Closest hit and any hit traverse BVH_INTERLEAVE rays in turn (accel_bvh_lanes.inc) when the
 * tree (wide nodes and leaves) takes at least BVH_INTERLEAVE_BYTES and the batch is incoherent:
 * consecutive directions differ by more than 0.25 on average (L1 norm; camera rays of
 * neighbouring pixels: ~0.01, random directions: ~1.3). The bound is where a node that misses
 * the fast caches costs more than the interleaving: on the Xeon these were tuned on, beyond
 * the L2 (512 KiB of wide nodes, about 2 MiB with their leaves, before the collapse filled the
 * nodes); on an AMD Zen 5 (L2 1 MiB, L3 32 MiB), whose L3 answers sooner, interleaved random
 * rays were 12-25 % slower on 100k-triangle trees (5 MiB), -4..+8 % at 300k (16 MiB) and up to
 * 30 % faster at 1M (54 MiB): there the bound is BVH_INTERLEAVE_BYTES_AMD. */
#define BVH_INTERLEAVE 4
#define BVH_INTERLEAVE_BYTES (2.0 * 1024 * 1024)
#define BVH_INTERLEAVE_BYTES_AMD (24.0 * 1024 * 1024)

/* The SAH's intersection cost of n primitives: blocks of `width` (tested at once). */
static int32_t blocks(int32_t n, int width) { return (n + width - 1) / width; }

/* A node to build: its primitives' range, box and centroid bounds. */
typedef struct { int32_t node, begin, end, depth; bvh_fbox box, cb; } bvh_job;
typedef struct { int64_t ref; real t; } bvh_entry;

static void bvh_free(void *state) {
    bvh *b = state;
    if (!b) return;
    free(b->nodes); free(b->idx); free(b->prims); free(b);
}

/* Memory that starts on a cache line (64 bytes), so a float wide node spans exactly two. */
static void *bvh_alloc_lines(size_t bytes) { return aligned_alloc(64, (bytes + 63) / 64 * 64); }

/* The binary tree while it is built. */
typedef struct { bvh_node *nodes; int32_t n; int64_t extent; } bin2;   /* n nodes among extent entries */

/* A wide node's boxes (box[a][lane] at a * width + lane, floats) and children. */
static float *bvh_wide_box(const bvh *b, int32_t wi) { return (float *)((char *)b->nodes + wi * b->node_bytes); }

/* x as a float no greater (box_lo) or no less (box_hi) than x: a float64 box rounded outward
 * (exact in float32). Beyond the float range: -inf or FLT_MAX, FLT_MAX or +inf; NaN stays. */
static float bvh_box_lo(real x) {
    if (x < -FLT_MAX) return -INFINITY;
    if (x > FLT_MAX) return FLT_MAX;
    float f = (float)x;
    return (real)f > x ? float_nextafter(f, -INFINITY) : f;
}
static float bvh_box_hi(real x) {
    if (x > FLT_MAX) return INFINITY;
    if (x < -FLT_MAX) return -FLT_MAX;
    float f = (float)x;
    return (real)f < x ? float_nextafter(f, INFINITY) : f;
}
/* Minimum and maximum as rmin and rmax (a NaN in b is taken), so that minps and maxps
 * compute them. */
static inline float bvh_fmin(float a, float b) { return a < b ? a : b; }
static inline float bvh_fmax(float a, float b) { return a > b ? a : b; }
static inline void fbox_empty(bvh_fbox *b) {
    for (int k = 0; k < 3; k++) { b->lo[k] = FLT_MAX; b->hi[k] = -FLT_MAX; }
}
static inline void fbox_grow(bvh_fbox *b, const float lo[3], const float hi[3]) {
    for (int k = 0; k < 3; k++) { b->lo[k] = bvh_fmin(b->lo[k], lo[k]); b->hi[k] = bvh_fmax(b->hi[k], hi[k]); }
}
static inline void fbox_union(bvh_fbox *b, const bvh_fbox *o) { fbox_grow(b, o->lo, o->hi); }
static inline double fbox_area(const bvh_fbox *b) {
    const double e0 = (double)b->hi[0] - b->lo[0], e1 = (double)b->hi[1] - b->lo[1],
                 e2 = (double)b->hi[2] - b->lo[2];
    if (e0 < 0 || e1 < 0 || e2 < 0) return 0;
    return 2 * (e0 * e1 + e1 * e2 + e2 * e0);
}
/* A record's centroid (halves first: no overflow) grows the centroid bounds. */
static inline void ref_centroid(const bvh_ref *r, float c[3]) {
    for (int k = 0; k < 3; k++) c[k] = 0.5f * r->lo[k] + 0.5f * r->hi[k];
}
static inline void ref_grow(bvh_fbox *box, bvh_fbox *cb, const bvh_ref *r) {
    float c[3];
    ref_centroid(r, c);
    fbox_grow(box, r->lo, r->hi);
    fbox_grow(cb, c, c);
}
static int64_t *wide_child(const bvh *b, int32_t wi) { return (int64_t *)(bvh_wide_box(b, wi) + 6 * b->width); }

static void bvh_wide_init(const bvh *b, int32_t wi) {
    float *box = bvh_wide_box(b, wi);
    for (int i = 0; i < b->width; i++) {
        for (int k = 0; k < 3; k++) { box[k * b->width + i] = INFINITY; box[(3 + k) * b->width + i] = -INFINITY; }
        wide_child(b, wi)[i] = 0;
    }
}

/* The collapse's costs (Ylitie, Karras & Laine 2017, "Efficient incoherent ray traversal on
 * GPUs through compressed wide BVHs", section 4, with the leaves kept as built): a wide node
 * costs its box's area (the chance a random ray enters it), so the best collapse has the least
 * total area of wide nodes. g[n][k - 1] is the least cost of binary node n's subtree when it
 * may fill k of its parent's slots: a leaf fills one at no cost; an inner node either fills one
 * as a wide node of its own (closed: its area plus its children's best arrangement in W
 * slots), or lends its slots to its two children (open: the best split of the k slots).
 * Filled children first, from the root down (the binary array has gaps: each build task has a
 * range of its own, of which it uses about a seventh; g is indexed like the array, and only
 * the entries of real nodes are ever touched). */
typedef struct { double g[8]; } collapse_cost;

/* The best split of k slots between the children a and b of a binary node: its cost, and the
 * slots of a in *ka. */
static double collapse_split(const collapse_cost *c, int32_t a, int k, int *ka) {
    double best = DBL_MAX;
    for (int i = 1; i < k; i++) {
        const double v = c[a].g[i - 1] + c[a + 1].g[k - i - 1];
        if (v < best) { best = v; *ka = i; }
    }
    return best;
}

static void collapse_costs(const bin2 *t, int width, collapse_cost *c, int32_t n) {
    const bvh_node *nd = &t->nodes[n];
    if (nd->count > 0) { for (int k = 0; k < width; k++) c[n].g[k] = 0; return; }
    collapse_costs(t, width, c, nd->first);
    collapse_costs(t, width, c, nd->first + 1);
    int ka;
    const double closed = fbox_area(&nd->box) + collapse_split(c, nd->first, width, &ka);
    c[n].g[0] = closed;
    for (int k = 2; k <= width; k++) {
        const double open = collapse_split(c, nd->first, k, &ka);
        c[n].g[k - 1] = open < closed ? open : closed;
    }
}

/* The binary nodes that fill the k slots binary node n may fill, appended to kids. */
static void collapse_slots(const bin2 *t, const collapse_cost *c, int32_t n, int k, int32_t *kids,
                           int *nk) {
    const bvh_node *nd = &t->nodes[n];
    int ka = 1;
    if (nd->count > 0 || k == 1 || c[n].g[k - 1] == c[n].g[0]) { kids[(*nk)++] = n; return; }
    collapse_split(c, nd->first, k, &ka);
    collapse_slots(t, c, nd->first, ka, kids, nk);
    collapse_slots(t, c, nd->first + 1, k - ka, kids, nk);
}

/* Fills wide node `wi`, on inner level `level` (the root: 1), with the binary nodes that fill
 * the slots of binary node `bi` opened (recursively for its inner children). */
static void bvh_collapse(bvh *b, const bin2 *t, const collapse_cost *c, int32_t bi, int32_t wi,
                         int32_t level) {
    if (level > b->levels) b->levels = level;
    int32_t kids[8];
    int nk = 0;
    const bvh_node *root = &t->nodes[bi];
    if (root->count > 0) kids[nk++] = bi;           /* a tree that is a single leaf */
    else {
        int ka = 1;
        collapse_split(c, root->first, b->width, &ka);
        collapse_slots(t, c, root->first, ka, kids, &nk);
        collapse_slots(t, c, root->first + 1, b->width - ka, kids, &nk);
    }
    bvh_wide_init(b, wi);
    float *box = bvh_wide_box(b, wi);
    int64_t *child = wide_child(b, wi);
    for (int i = 0; i < nk; i++) {
        const bvh_node *k = &t->nodes[kids[i]];
        for (int a = 0; a < 3; a++) { box[a * b->width + i] = k->box.lo[a]; box[(3 + a) * b->width + i] = k->box.hi[a]; }
        /* A leaf refers to its first primitive in idx order until the leaves are packed. */
        if (k->count > 0) child[i] = ~((int64_t)k->first << 8 | k->count);
        else child[i] = b->nnodes++;
    }
    for (int i = 0; i < nk; i++)
        if (t->nodes[kids[i]].count == 0) bvh_collapse(b, t, c, kids[i], (int32_t)child[i], level + 1);
}

/* ---- the build ------------------------------------------------------------------------------
 * Records (bvh_ref) in a node's range are binned on all three axes in one pass; the split
 * partitions them in a second pass, which also grows both children's boxes and centroid
 * bounds. Nodes of at least BVH_TASK primitives (the top of the tree) are built one after
 * another, each pass split into chunks of BVH_CHUNK records run on the threads, the chunks'
 * bins added in chunk order and the partition done out of place (stable; from one array of
 * records to a second and back, level by level), so the result is the same for any thread
 * count. Below them, each node of fewer primitives is a task: its
 * subtree is built on one thread, in place, into nodes [top + 2 begin, top + 2 end) of the
 * binary tree (a subtree of m primitives has at most 2 m - 1 nodes), so no task's result
 * depends on which thread ran it or when. */

/* Centroid binning of one node: bins per axis, the centroid bounds' low corner and scale. */
typedef struct { float lo[3], scale[3]; int use[3]; int nbins; } bvh_binning;
/* A bin's box: lo and hi of x, y, z, then an unused lane (one SSE register each). */
typedef struct { float lo[4], hi[4]; } bvh_bin;
typedef struct { bvh_bin box[3][BVH_MAX_BINS]; int32_t count[3][BVH_MAX_BINS]; } bvh_bins;
/* A split: its axis (-1: none), the last bin of the left side, its left count and its cost. */
typedef struct { int axis, bin; int32_t left; double cost; } bvh_split;

static void binning_init(bvh_binning *g, const bvh_fbox *cb, int nbins) {
    g->nbins = nbins;
    for (int k = 0; k < 3; k++) {
        const float ext = cb->hi[k] - cb->lo[k];
        g->use[k] = ext > 0;
        g->lo[k] = cb->lo[k];
        g->scale[k] = g->use[k] ? nbins / ext : 0;
    }
}

/* The bin of a record on axis k. Clamped before the conversion: a primitive whose bounds
 * overflow (a sphere of radius 1e300 in float) has an infinite or NaN centroid, and NaN
 * (0 * inf, when nbins / ext overflows for a tiny scene) goes to bin 0, never through an
 * undefined int cast (tools/sanitize.sh). */
static inline int bin_of(const bvh_binning *g, const bvh_ref *r, int k) {
    const float x = (0.5f * r->lo[k] + 0.5f * r->hi[k] - g->lo[k]) * g->scale[k];
    return x >= g->nbins ? g->nbins - 1 : (x > 0 ? (int)x : 0);
}

static void bins_clear(bvh_bins *B, int nbins) {
    for (int k = 0; k < 3; k++)
        for (int i = 0; i < nbins; i++) {
            for (int a = 0; a < 4; a++) { B->box[k][i].lo[a] = FLT_MAX; B->box[k][i].hi[a] = -FLT_MAX; }
            B->count[k][i] = 0;
        }
}

#if TR_HAVE_X86
/* bin_of and fbox_grow on the three axes at once, with the same operations in SSE (minps
 * and maxps are bvh_fmin and bvh_fmax; NaN goes to bin 0 as in bin_of). The records' fourth
 * lanes (prim, pad) are masked to 0 before any arithmetic. */
static void bins_add(bvh_bins *B, const bvh_binning *g, const bvh_ref *r, int32_t n) {
    const __m128 mask = _mm_castsi128_ps(_mm_setr_epi32(-1, -1, -1, 0));
    const __m128 lo = _mm_setr_ps(g->lo[0], g->lo[1], g->lo[2], 0);
    const __m128 scale = _mm_setr_ps(g->scale[0], g->scale[1], g->scale[2], 0);
    const __m128 half = _mm_set1_ps(0.5f), zero = _mm_setzero_ps(), last = _mm_set1_ps((float)(g->nbins - 1));
    for (int32_t i = 0; i < n; i++) {
        const __m128 a = _mm_and_ps(_mm_loadu_ps(r[i].lo), mask), b = _mm_and_ps(_mm_loadu_ps(r[i].hi), mask);
        const __m128 x = _mm_mul_ps(_mm_sub_ps(_mm_add_ps(_mm_mul_ps(half, a), _mm_mul_ps(half, b)), lo), scale);
        int32_t bi[4];
        _mm_storeu_si128((__m128i *)bi, _mm_cvttps_epi32(_mm_min_ps(_mm_max_ps(x, zero), last)));
        for (int k = 0; k < 3; k++) {
            if (!g->use[k]) continue;
            bvh_bin *bin = &B->box[k][bi[k]];
            _mm_storeu_ps(bin->lo, _mm_min_ps(_mm_loadu_ps(bin->lo), a));
            _mm_storeu_ps(bin->hi, _mm_max_ps(_mm_loadu_ps(bin->hi), b));
            B->count[k][bi[k]]++;
        }
    }
}
#else
static void bins_add(bvh_bins *B, const bvh_binning *g, const bvh_ref *r, int32_t n) {
    for (int32_t i = 0; i < n; i++)
        for (int k = 0; k < 3; k++) {
            if (!g->use[k]) continue;
            const int bi = bin_of(g, &r[i], k);
            bvh_bin *bin = &B->box[k][bi];
            for (int a = 0; a < 3; a++) { bin->lo[a] = bvh_fmin(bin->lo[a], r[i].lo[a]); bin->hi[a] = bvh_fmax(bin->hi[a], r[i].hi[a]); }
            B->count[k][bi]++;
        }
}
#endif

/* A bin's box grows box b. */
static inline void fbox_union_bin(bvh_fbox *b, const bvh_bin *o) { fbox_grow(b, o->lo, o->hi); }

static void bins_merge(bvh_bins *B, const bvh_bins *o, int nbins) {
    for (int k = 0; k < 3; k++)
        for (int i = 0; i < nbins; i++) {
            for (int a = 0; a < 3; a++) {
                B->box[k][i].lo[a] = bvh_fmin(B->box[k][i].lo[a], o->box[k][i].lo[a]);
                B->box[k][i].hi[a] = bvh_fmax(B->box[k][i].hi[a], o->box[k][i].hi[a]);
            }
            B->count[k][i] += o->count[k][i];
        }
}

/* The cheapest binned split over the three axes: sweep from the right for the right-hand
 * areas, then from the left. */
static bvh_split sah_split(const bvh_bins *B, const bvh_binning *g, int width) {
    bvh_split best = { -1, 0, 0, DBL_MAX };
    const int nbins = g->nbins;
    for (int k = 0; k < 3; k++) {
        if (!g->use[k]) continue;
        double right_area[BVH_MAX_BINS];
        int32_t right_count[BVH_MAX_BINS];
        bvh_fbox acc;
        fbox_empty(&acc);
        int32_t accn = 0;
        for (int i = nbins - 1; i > 0; i--) {
            fbox_union_bin(&acc, &B->box[k][i]); accn += B->count[k][i];
            right_area[i] = fbox_area(&acc); right_count[i] = accn;
        }
        fbox_empty(&acc); accn = 0;
        for (int i = 0; i < nbins - 1; i++) {
            fbox_union_bin(&acc, &B->box[k][i]); accn += B->count[k][i];
            if (accn == 0 || right_count[i + 1] == 0) continue;
            const double cost = (double)blocks(accn, width) * fbox_area(&acc)
                              + (double)blocks(right_count[i + 1], width) * right_area[i + 1];
            if (cost < best.cost) best = (bvh_split){ k, i, accn, cost };
        }
    }
    return best;
}

/* 1 if a node of cnt primitives in `box` stays a leaf: at most leaf_size primitives and no
 * split cheaper than testing them all (C_trav = C_isect = 1). */
static int sah_leaf(const bvh_split *sp, const bvh_fbox *box, int32_t cnt, int leaf_size, int width) {
    if (cnt <= 1) return 1;
    if (cnt > leaf_size) return 0;
    const double area = fbox_area(box);
    const double split_cost = sp->axis >= 0 ? 1 + (area > 0 ? sp->cost / area : sp->cost) : DBL_MAX;
    return split_cost >= blocks(cnt, width);
}

static void refs_bounds(const bvh_ref *r, int32_t n, bvh_fbox *box, bvh_fbox *cb) {
    for (int32_t i = 0; i < n; i++) ref_grow(box, cb, &r[i]);
}

/* Reorders r[0, n) so that the records in bins <= sp->bin of the split's axis come first;
 * returns their number, and grows box[side] and cb[side] of both sides. */
static int32_t partition_refs(bvh_ref *r, int32_t n, const bvh_binning *g, const bvh_split *sp,
                              bvh_fbox box[2], bvh_fbox cb[2]) {
    int32_t i = 0, j = n - 1;
    while (i <= j) {
        const int side = bin_of(g, &r[i], sp->axis) > sp->bin;
        ref_grow(&box[side], &cb[side], &r[i]);
        if (!side) i++;
        else { const bvh_ref t = r[i]; r[i] = r[j]; r[j] = t; j--; }
    }
    return i;
}

typedef struct {
    bvh_ref *refs;                 /* the records, partitioned in place with the tree */
    bvh_ref *tmp;                  /* a top node's smaller side while its larger one moves */
    int64_t tmp_cap, tmp_used;     /* tmp_used: the most records it held (pages touched) */
    bvh_node *nodes;               /* the binary tree (during the tasks) */
    int leaf_size, nbins, width;
    int32_t top;                   /* nodes of the top of the tree: a task's nodes start after */
    bvh_job *tasks;
    int32_t *task_nodes, *task_leaves, *task_depth;   /* per task: nodes made, leaves, depth */
    /* the top node being split, in chunks: */
    const tr_scene *s;
    int32_t begin, end;
    bvh_binning g;
    bvh_split sp;
    bvh_bins *chunk_bins, total;
    int32_t *chunk_nl;             /* each chunk's records on the left side of the split */
    /* the range of chunks being partitioned (partition_chunks): */
    int64_t part_c0;
    int32_t part_begin, part_end, part_left;
    int keep_left;                 /* its left side is the larger: it stays in refs */
    int32_t *chunk_left, *chunk_right;    /* where each chunk's left and right records go */
    bvh_fbox (*chunk_box)[2], (*chunk_cb)[2];
} bvh_builder;

static int32_t chunk_end(const bvh_builder *B, int64_t c) {
    const int64_t e = B->begin + (c + 1) * BVH_CHUNK;
    return e < B->end ? (int32_t)e : B->end;
}

/* The records of chunks [c0, c1) from the primitives' boxes (prim_bounds, here on the threads:
 * the BVH's build is given no boxes), and their bounds. */
static void chunk_init(void *ctx, int64_t c0, int64_t c1, int tid) {
    bvh_builder *B = ctx;
    for (int64_t c = c0; c < c1; c++) {
        /* The chunk's bounds grow in locals and are stored once: neighbouring chunks' bounds
         * share cache lines, and grown in place, record by record, on two threads, the lines
         * bounced between the cores (the top of a 1M-triangle build took 1.6x longer on two
         * threads than on one; now 0.54x). */
        bvh_fbox box, cb;
        fbox_empty(&box); fbox_empty(&cb);
        for (int32_t i = B->begin + (int32_t)c * BVH_CHUNK; i < chunk_end(B, c); i++) {
            tr_box pb;
            prim_bounds(B->s, i, &pb);
            bvh_ref *r = &B->refs[i];
            for (int k = 0; k < 3; k++) { r->lo[k] = bvh_box_lo(pb.lo[k]); r->hi[k] = bvh_box_hi(pb.hi[k]); }
            r->prim = i; r->pad = 0;
            ref_grow(&box, &cb, r);
        }
        B->chunk_box[c][0] = box; B->chunk_cb[c][0] = cb;
    }
}

static void chunk_bin(void *ctx, int64_t c0, int64_t c1, int tid) {
    bvh_builder *B = ctx;
    for (int64_t c = c0; c < c1; c++) {
        const int32_t b = B->begin + (int32_t)c * BVH_CHUNK;
        bins_clear(&B->chunk_bins[c], B->nbins);
        bins_add(&B->chunk_bins[c], &B->g, B->refs + b, chunk_end(B, c) - b);
    }
}

/* Grows a malloc'd array to hold at least `need` items of `size` bytes. */
static int grow_array(void **a, int64_t *cap, int64_t need, size_t size) {
    if (need <= *cap) return 0;
    int64_t c = *cap > 0 ? 2 * *cap : 64;
    while (c < need) c *= 2;
    void *p = realloc(*a, (size_t)c * size);
    if (!p) return -1;
    *a = p; *cap = c;
    return 0;
}

/* The first pass of the partition of a range of a top node's chunks, on chunk c: the records
 * of the range's larger side close up in place at the chunk's start (left side) or end (right
 * side), in their order; those of the smaller side go to their places in tmp (tmp[0] is that
 * side's first record in the range). */
static void chunk_split(void *ctx, int64_t k0, int64_t k1, int tid) {
    bvh_builder *B = ctx;
    for (int64_t c = B->part_c0 + k0; c < B->part_c0 + k1; c++) {
        const int32_t c_begin = B->begin + (int32_t)c * BVH_CHUNK, c_end = chunk_end(B, c);
        bvh_fbox box[2], cb[2];         /* locals, stored once, as in chunk_init */
        for (int s = 0; s < 2; s++) { fbox_empty(&box[s]); fbox_empty(&cb[s]); }
        if (B->keep_left) {             /* forward: a left record's place is never after it */
            int32_t at = c_begin;
            bvh_ref *out = B->tmp + (B->chunk_right[c] - (B->part_begin + B->part_left));
            for (int32_t i = c_begin; i < c_end; i++) {
                const bvh_ref r = B->refs[i];
                const int side = bin_of(&B->g, &r, B->sp.axis) > B->sp.bin;
                ref_grow(&box[side], &cb[side], &r);
                if (side) *out++ = r;
                else B->refs[at++] = r;
            }
        } else {                        /* backward: a right record's place is never before it */
            int32_t at = c_end;
            bvh_ref *out = B->tmp + (B->chunk_left[c] - B->part_begin) + B->chunk_nl[c];
            for (int32_t i = c_end - 1; i >= c_begin; i--) {
                const bvh_ref r = B->refs[i];
                const int side = bin_of(&B->g, &r, B->sp.axis) > B->sp.bin;
                ref_grow(&box[side], &cb[side], &r);
                if (side) B->refs[--at] = r;
                else *--out = r;
            }
        }
        for (int s = 0; s < 2; s++) { B->chunk_box[c][s] = box[s]; B->chunk_cb[c][s] = cb[s]; }
    }
}

/* The last pass: the range's smaller side from tmp to its place in refs, in chunks of its own. */
static void chunk_unbuffer(void *ctx, int64_t c0, int64_t c1, int tid) {
    bvh_builder *B = ctx;
    const int32_t first = B->keep_left ? B->part_begin + B->part_left : B->part_begin;
    const int32_t count = B->keep_left ? B->part_end - first : B->part_left;
    for (int64_t c = c0; c < c1; c++) {
        const int64_t i0 = c * BVH_CHUNK, i1 = i0 + BVH_CHUNK < count ? i0 + BVH_CHUNK : count;
        memcpy(B->refs + first + i0, B->tmp + i0, (size_t)(i1 - i0) * sizeof *B->refs);
    }
}

/* Partitions the records of chunks [c0, c1) of the top node in place: the range's left records
 * first, then its right ones, each in their order. chunk_split on the threads; then the larger
 * side's runs close up, one chunk after another (each moves towards its side's end of the
 * range, over runs already moved or held in tmp); then chunk_unbuffer. tmp holds the smaller
 * side (partition_top makes room for it). */
static void partition_chunks(bvh_builder *B, int64_t c0, int64_t c1, int nthreads) {
    B->part_c0 = c0;
    B->part_begin = B->begin + (int32_t)c0 * BVH_CHUNK;
    B->part_end = chunk_end(B, c1 - 1);
    int32_t left = B->part_begin;
    for (int64_t c = c0; c < c1; c++) { B->chunk_left[c] = left; left += B->chunk_nl[c]; }
    int32_t right = left;
    for (int64_t c = c0; c < c1; c++) {
        B->chunk_right[c] = right;
        right += chunk_end(B, c) - (B->begin + (int32_t)c * BVH_CHUNK) - B->chunk_nl[c];
    }
    B->part_left = left - B->part_begin;
    const int32_t nright = B->part_end - left;
    B->keep_left = B->part_left >= nright;
    tr_parallel_for(c1 - c0, 1, nthreads, 0, chunk_split, B, NULL);
    for (int64_t k = c0; k < c1; k++) {
        const int64_t c = B->keep_left ? k : c0 + c1 - 1 - k;
        const int32_t c_begin = B->begin + (int32_t)c * BVH_CHUNK, c_end = chunk_end(B, c);
        const int32_t nl = B->chunk_nl[c], nr = (c_end - c_begin) - nl;
        if (B->keep_left) memmove(B->refs + B->chunk_left[c], B->refs + c_begin, (size_t)nl * sizeof *B->refs);
        else memmove(B->refs + B->chunk_right[c], B->refs + c_end - nr, (size_t)nr * sizeof *B->refs);
    }
    const int32_t small = B->keep_left ? nright : B->part_left;
    tr_parallel_for((small + BVH_CHUNK - 1) / BVH_CHUNK, 1, nthreads, 0, chunk_unbuffer, B, NULL);
}

static void refs_reverse(bvh_ref *r, int64_t n) {
    for (int64_t i = 0, j = n - 1; i < j; i++, j--) { const bvh_ref t = r[i]; r[i] = r[j]; r[j] = t; }
}

/* Partitions the top node [begin, end) in place, with the result of a scatter of every chunk's
 * left records to the node's left side and its right ones to the right side, in chunk order:
 * each half of the chunks is partitioned (partition_chunks), then the first half's right run
 * and the second half's left run swap places (a rotation, by three reversals). tmp then holds
 * at most a quarter of the node. Returns -1 if out of memory. */
static int partition_top(bvh_builder *B, int64_t nchunks, int nthreads) {
    const int64_t h = (nchunks + 1) / 2;
    const int32_t mid = chunk_end(B, h - 1);
    int32_t nl[2] = { 0, 0 };
    for (int64_t c = 0; c < nchunks; c++) nl[c >= h] += B->chunk_nl[c];
    const int32_t cnt[2] = { mid - B->begin, B->end - mid };
    int64_t need = 0;                  /* the larger of the two halves' smaller sides */
    for (int k = 0; k < 2; k++) {
        const int32_t small = nl[k] < cnt[k] - nl[k] ? nl[k] : cnt[k] - nl[k];
        if (small > need) need = small;
    }
    if (grow_array((void **)&B->tmp, &B->tmp_cap, need, sizeof *B->tmp)) return -1;
    if (need > B->tmp_used) B->tmp_used = need;
    partition_chunks(B, 0, h, nthreads);
    if (h == nchunks) return 0;
    partition_chunks(B, h, nchunks, nthreads);
    bvh_ref *ra = B->refs + B->begin + nl[0];          /* [ra, lb) the first half's right run, */
    bvh_ref *lb = B->refs + mid;                        /* [lb, lb + nl[1]) the second's left run */
    refs_reverse(ra, lb - ra);
    refs_reverse(lb, nl[1]);
    refs_reverse(ra, (lb - ra) + nl[1]);
    return 0;
}

/* Builds the subtree of job J on this thread; its nodes below J.node are taken from `next` on.
 * Returns the nodes made; adds its leaves and its deepest level to *leaves and *depth. */
static int32_t build_subtree(const bvh_builder *B, bvh_job root, int32_t next, int32_t *leaves,
                             int32_t *depth) {
    bvh_job jobs[2 * BVH_JOBS];
    bvh_bins bins;
    int njobs = 0;
    const int32_t next0 = next;
    jobs[njobs++] = root;
    while (njobs > 0) {
        const bvh_job J = jobs[--njobs];
        bvh_node *node = &B->nodes[J.node];
        const int32_t cnt = J.end - J.begin;
        node->box = J.box;
        if (J.depth > *depth) *depth = J.depth;
        bvh_binning g;
        binning_init(&g, &J.cb, B->nbins);
        bvh_split sp = { -1, 0, 0, DBL_MAX };
        if (cnt > 1) {
            bins_clear(&bins, B->nbins);
            bins_add(&bins, &g, B->refs + J.begin, cnt);
            sp = sah_split(&bins, &g, B->width);
        }
        if (sah_leaf(&sp, &J.box, cnt, B->leaf_size, B->width)) {
            node->first = J.begin; node->count = cnt; (*leaves)++;
            continue;
        }
        bvh_fbox box[2], cb[2];
        for (int s = 0; s < 2; s++) { fbox_empty(&box[s]); fbox_empty(&cb[s]); }
        int32_t mid = J.begin;
        if (sp.axis >= 0 && J.depth < BVH_MAX_DEPTH)
            mid = J.begin + partition_refs(B->refs + J.begin, cnt, &g, &sp, box, cb);
        if (mid == J.begin || mid == J.end) {   /* no usable split: halve the range */
            mid = J.begin + cnt / 2;
            for (int s = 0; s < 2; s++) { fbox_empty(&box[s]); fbox_empty(&cb[s]); }
            refs_bounds(B->refs + J.begin, mid - J.begin, &box[0], &cb[0]);
            refs_bounds(B->refs + mid, J.end - mid, &box[1], &cb[1]);
        }
        node->first = next; node->count = 0;
        jobs[njobs++] = (bvh_job){ next + 1, mid, J.end, J.depth + 1, box[1], cb[1] };
        jobs[njobs++] = (bvh_job){ next, J.begin, mid, J.depth + 1, box[0], cb[0] };
        next += 2;
    }
    return next - next0;
}

static void run_tasks(void *ctx, int64_t t0, int64_t t1, int tid) {
    bvh_builder *B = ctx;
    for (int64_t t = t0; t < t1; t++) {
        const bvh_job J = B->tasks[t];
        B->task_leaves[t] = 0; B->task_depth[t] = 0;
        B->task_nodes[t] = build_subtree(B, J, B->top + 2 * J.begin, &B->task_leaves[t], &B->task_depth[t]);
    }
}

/* Largest task first (the threads finish together); ties by position. */
static int task_order(const void *a, const void *b) {
    const bvh_job *x = a, *y = b;
    const int32_t nx = x->end - x->begin, ny = y->end - y->begin;
    if (nx != ny) return nx > ny ? -1 : 1;
    return (x->begin > y->begin) - (x->begin < y->begin);
}

/* The top of the tree (nodes of at least BVH_TASK primitives) with chunked parallel passes:
 * fills top_nodes and the task list (jobs of smaller nodes). Returns -1 if out of memory. */
static int build_top(bvh_builder *B, bvh_job root, int nthreads, bvh_node **top_nodes, int64_t *top_cap,
                     int64_t *ntasks, int64_t *task_cap, int32_t *depth) {
    bvh_job stack[2 * BVH_JOBS];
    int nstack = 0;
    B->top = 1;
    if (root.end - root.begin < BVH_TASK) {
        if (grow_array((void **)&B->tasks, task_cap, 1, sizeof *B->tasks)) return -1;
        B->tasks[(*ntasks)++] = root;
        return 0;
    }
    stack[nstack++] = root;
    while (nstack > 0) {
        const bvh_job J = stack[--nstack];
        const int32_t cnt = J.end - J.begin;
        const int64_t nchunks = (cnt + BVH_CHUNK - 1) / BVH_CHUNK;
        if (J.depth > *depth) *depth = J.depth;
        bvh_node *node = &(*top_nodes)[J.node];
        node->box = J.box;
        B->begin = J.begin; B->end = J.end;
        binning_init(&B->g, &J.cb, B->nbins);
        tr_parallel_for(nchunks, 1, nthreads, 0, chunk_bin, B, NULL);
        bins_clear(&B->total, B->nbins);
        for (int64_t c = 0; c < nchunks; c++) bins_merge(&B->total, &B->chunk_bins[c], B->nbins);
        B->sp = sah_split(&B->total, &B->g, B->width);
        bvh_fbox box[2], cb[2];
        for (int s = 0; s < 2; s++) { fbox_empty(&box[s]); fbox_empty(&cb[s]); }
        int32_t mid = J.begin;
        if (B->sp.axis >= 0 && J.depth < BVH_MAX_DEPTH) {
            for (int64_t c = 0; c < nchunks; c++) {      /* each chunk's left count, from its bins */
                B->chunk_nl[c] = 0;
                for (int i = 0; i <= B->sp.bin; i++) B->chunk_nl[c] += B->chunk_bins[c].count[B->sp.axis][i];
            }
            if (partition_top(B, nchunks, nthreads)) return -1;
            for (int64_t c = 0; c < nchunks; c++)
                for (int s = 0; s < 2; s++) { fbox_union(&box[s], &B->chunk_box[c][s]); fbox_union(&cb[s], &B->chunk_cb[c][s]); }
            mid = J.begin + B->sp.left;
        }
        if (mid == J.begin || mid == J.end) {   /* no usable split: halve the range */
            mid = J.begin + cnt / 2;
            for (int s = 0; s < 2; s++) { fbox_empty(&box[s]); fbox_empty(&cb[s]); }
            refs_bounds(B->refs + J.begin, mid - J.begin, &box[0], &cb[0]);
            refs_bounds(B->refs + mid, J.end - mid, &box[1], &cb[1]);
        }
        const int32_t first = B->top;
        B->top += 2;
        if (grow_array((void **)top_nodes, top_cap, B->top, sizeof **top_nodes)) return -1;
        node = &(*top_nodes)[J.node];
        node->first = first; node->count = 0;
        const bvh_job kid[2] = { { first, J.begin, mid, J.depth + 1, box[0], cb[0] },
                                 { first + 1, mid, J.end, J.depth + 1, box[1], cb[1] } };
        for (int s = 1; s >= 0; s--) {
            if (kid[s].end - kid[s].begin >= BVH_TASK) { stack[nstack++] = kid[s]; continue; }
            if (grow_array((void **)&B->tasks, task_cap, *ntasks + 1, sizeof *B->tasks)) return -1;
            B->tasks[(*ntasks)++] = kid[s];
        }
    }
    return 0;
}

/* A digest of the tree's bytes (the wide nodes, then the leaves), to show that the build gives
 * the same tree for any thread count: 8-byte words mixed in order within blocks of
 * BVH_DIGEST_BLOCK bytes, the blocks' hashes then mixed in order. */
#define BVH_DIGEST_BLOCK (1 << 20)
typedef struct { const unsigned char *p[2]; int64_t bytes[2], nblocks[2]; uint64_t *hash; } bvh_digest;

static uint64_t digest_mix(uint64_t h, uint64_t w) {
    h = (h ^ w) * 0x9e3779b97f4a7c15u;
    return h ^ (h >> 29);
}

static void digest_range(void *ctx, int64_t k0, int64_t k1, int tid) {
    const bvh_digest *D = ctx;
    for (int64_t k = k0; k < k1; k++) {
        const int a = k >= D->nblocks[0];
        const int64_t at = (a ? k - D->nblocks[0] : k) * BVH_DIGEST_BLOCK;
        const int64_t end = at + BVH_DIGEST_BLOCK < D->bytes[a] ? at + BVH_DIGEST_BLOCK : D->bytes[a];
        uint64_t h = 0x84222325cbf29ce4u, w;
        for (int64_t i = at; i + 8 <= end; i += 8) { memcpy(&w, D->p[a] + i, 8); h = digest_mix(h, w); }
        D->hash[k] = h;
    }
}

/* The digest as a double: its top 53 bits (exact). */
static double bvh_tree_digest(const bvh *b, int64_t prim_bytes, int nthreads) {
    bvh_digest D = { { b->nodes, b->prims }, { (int64_t)b->nnodes * (int64_t)b->node_bytes, prim_bytes } };
    for (int a = 0; a < 2; a++) D.nblocks[a] = (D.bytes[a] + BVH_DIGEST_BLOCK - 1) / BVH_DIGEST_BLOCK;
    const int64_t n = D.nblocks[0] + D.nblocks[1];
    D.hash = malloc((n > 0 ? n : 1) * sizeof *D.hash);
    if (!D.hash) return NAN;
    tr_parallel_for(n, 1, nthreads, 0, digest_range, &D, NULL);
    uint64_t h = 0;
    for (int64_t k = 0; k < n; k++) h = digest_mix(h, D.hash[k]);
    free(D.hash);
    return (double)(h >> 11);
}

/* Packs the leaves of wide nodes [w0, w1), each from its byte offset node_at[w]. */
typedef struct { bvh *b; const tr_scene *s; int64_t *node_at; } bvh_packer;

/* The bytes of the leaves of wide nodes [w0, w1) into node_at[w]. */
static void leaf_bytes_range(void *ctx, int64_t w0, int64_t w1, int tid) {
    const bvh_packer *P = ctx;
    const bvh *b = P->b;
    for (int64_t w = w0; w < w1; w++) {
        int64_t bytes = 0;
        for (int lane = 0; lane < b->width; lane++) {
            const int64_t ref = wide_child(b, (int32_t)w)[lane];
            if (ref < 0) bytes += (int64_t)prim_leaf_size(P->s, b->idx + (~ref >> 8), (int)(~ref & 255), b->width, b->indexed);
        }
        P->node_at[w] = bytes;
    }
}

/* Starts loading what packing wide node w will read: its triangles' faces (far = 1), or their
 * vertices (far = 0), which lie anywhere in the meshes' arrays. Only for a
 * node of this thread's range (< end): another thread may have packed the others already,
 * and their leaf references no longer point into idx. */
static void pack_prefetch(const bvh_packer *P, int64_t w, int64_t end, int far) {
    const bvh *b = P->b;
    if (w >= end || b->indexed) return;
    const int64_t *child = wide_child(b, (int32_t)w);
    for (int lane = 0; lane < b->width; lane++) {
        if (child[lane] >= 0) continue;
        const int32_t *first = b->idx + (~child[lane] >> 8);
        for (int i = 0; i < (int)(~child[lane] & 255); i++) {
#if defined(__GNUC__)
            const tr_geom *g = &P->s->geoms[scene_geom_of(P->s, first[i])];
            if (g->kind != TR_GEOM_MESH) continue;
            const int32_t *f = g->faces + 3 * (int64_t)(first[i] - g->prim0);
            if (far) __builtin_prefetch(f);
            else for (int c = 0; c < 3; c++) scene_prefetch_vertex(g, f[c]);
#endif
        }
    }
}

static void pack_range(void *ctx, int64_t w0, int64_t w1, int tid) {
    const bvh_packer *P = ctx;
    bvh *b = P->b;
    for (int64_t w = w0; w < w1; w++) {
        pack_prefetch(P, w + 4, w1, 1);
        pack_prefetch(P, w + 2, w1, 0);
        int64_t at = P->node_at[w];
        int64_t *child = wide_child(b, (int32_t)w);
        for (int lane = 0; lane < b->width; lane++) {
            if (child[lane] >= 0) continue;
            const int32_t *first = b->idx + (~child[lane] >> 8);
            const int count = (int)(~child[lane] & 255);
            prim_leaf_pack(P->s, first, count, b->width, b->indexed, b->prims + at);
            child[lane] = ~(at << 8 | count);
            at += (int64_t)prim_leaf_size(P->s, first, count, b->width, b->indexed);
        }
    }
}

static void builder_free(bvh_builder *B) {
    free(B->refs); free(B->tmp); free(B->nodes); free(B->tasks); free(B->task_nodes);
    free(B->task_leaves); free(B->task_depth); free(B->chunk_bins); free(B->chunk_nl); free(B->chunk_left);
    free(B->chunk_right); free(B->chunk_box); free(B->chunk_cb);
}

/* The binary tree of n > 0 primitives into t (idx into b->idx); its build's peak into *peak. */
static tr_status build_binary(const tr_scene *s, bvh_builder *B, int nthreads, bvh *b, bin2 *t,
                              int32_t *leaves, int32_t *max_depth, double *peak, char *err) {
    const int32_t n = s->nprims;
    const int64_t nchunks = (n + (int64_t)BVH_CHUNK - 1) / BVH_CHUNK;
    const int top = n >= BVH_TASK;            /* a top of the tree, split in chunks */
    B->refs = malloc((size_t)n * sizeof *B->refs);
    B->chunk_box = malloc(nchunks * sizeof *B->chunk_box);
    B->chunk_cb = malloc(nchunks * sizeof *B->chunk_cb);
    if (top) {
        B->chunk_bins = malloc(nchunks * sizeof *B->chunk_bins);
        B->chunk_nl = malloc(nchunks * sizeof *B->chunk_nl);
        B->chunk_left = malloc(nchunks * sizeof *B->chunk_left);
        B->chunk_right = malloc(nchunks * sizeof *B->chunk_right);
    }
    if (!B->refs || !B->chunk_box || !B->chunk_cb
        || (top && (!B->chunk_bins || !B->chunk_nl || !B->chunk_left || !B->chunk_right))) return TR_ERR_NOMEM;
    B->s = s; B->begin = 0; B->end = n;
    tr_parallel_for(nchunks, 1, nthreads, 0, chunk_init, B, NULL);
    bvh_job root = { 0, 0, n, 0 };
    fbox_empty(&root.box); fbox_empty(&root.cb);
    for (int64_t c = 0; c < nchunks; c++) { fbox_union(&root.box, &B->chunk_box[c][0]); fbox_union(&root.cb, &B->chunk_cb[c][0]); }

    bvh_node *top_nodes = NULL;
    int64_t top_cap = 0, ntasks = 0, task_cap = 0;
    int32_t top_depth = 0;
    if (grow_array((void **)&top_nodes, &top_cap, 1, sizeof *top_nodes)
        || build_top(B, root, nthreads, &top_nodes, &top_cap, &ntasks, &task_cap, &top_depth)) {
        free(top_nodes);
        return TR_ERR_NOMEM;
    }
    const double ref_bytes = (double)n * sizeof *B->refs;
    const double chunk_bytes = (double)nchunks * (2 * sizeof *B->chunk_box
                               + (top ? sizeof *B->chunk_bins + 3 * sizeof *B->chunk_left : 0));
    const double task_bytes = (double)task_cap * sizeof *B->tasks;
    /* tmp: the largest smaller side of a top node's split (partition_top), at most n / 2. */
    *peak = ref_bytes + (double)B->tmp_used * sizeof *B->tmp + chunk_bytes + (double)top_cap * sizeof *top_nodes
            + task_bytes;
    free(B->tmp); B->tmp = NULL;
    free(B->chunk_bins); B->chunk_bins = NULL;

    /* The tasks, each into its own range of the node array. */
    const int64_t cap = (int64_t)B->top + 2 * (int64_t)n;
    if (cap > INT32_MAX) {
        free(top_nodes);
        snprintf(err, TR_ERRLEN, "bvh: %d primitives are more than a tree of int32 node indices holds", n);
        return TR_ERR_VALUE;
    }
    B->nodes = malloc((size_t)cap * sizeof *B->nodes);
    B->task_nodes = malloc(ntasks * sizeof *B->task_nodes);
    B->task_leaves = malloc(ntasks * sizeof *B->task_leaves);
    B->task_depth = malloc(ntasks * sizeof *B->task_depth);
    if (!B->nodes || !B->task_nodes || !B->task_leaves || !B->task_depth) { free(top_nodes); return TR_ERR_NOMEM; }
    memcpy(B->nodes, top_nodes, (size_t)B->top * sizeof *B->nodes);
    free(top_nodes);
    qsort(B->tasks, ntasks, sizeof *B->tasks, task_order);
    tr_parallel_for(ntasks, 1, nthreads, 0, run_tasks, B, NULL);
    int64_t nbinary = B->top;
    *max_depth = top_depth;
    for (int64_t i = 0; i < ntasks; i++) {
        nbinary += B->task_nodes[i];
        *leaves += B->task_leaves[i];
        if (B->task_depth[i] > *max_depth) *max_depth = B->task_depth[i];
    }
    /* The records become idx in their own memory (idx[i] lies before refs[i].prim, and after
     * every record read before it), which then shrinks to idx's size. */
    int32_t *idx = (int32_t *)(void *)B->refs;
    for (int32_t i = 0; i < n; i++) idx[i] = B->refs[i].prim;
    b->idx = realloc(B->refs, (size_t)n * sizeof *b->idx);
    if (!b->idx) return TR_ERR_NOMEM;       /* refs is still B's: builder_free frees it */
    B->refs = NULL;
    const double tree_bytes = (double)nbinary * sizeof *B->nodes;
    *peak = rmax(*peak, ref_bytes + tree_bytes + chunk_bytes + task_bytes + 3.0 * ntasks * sizeof(int32_t));
    t->nodes = B->nodes; B->nodes = NULL;
    t->n = (int32_t)nbinary;
    t->extent = cap;
    return TR_OK;
}

static tr_status bvh_build_threads(const tr_scene *s, const tr_params *p, int nthreads, void **state,
                                   tr_build_stats *st, char *err) {
    const int32_t n = s->nprims;
    const int isa = tr_isa_select(err);
    if (isa < 0) return TR_ERR_VALUE;
    bvh *b = calloc(1, sizeof *b);
    if (!b) return TR_ERR_NOMEM;
    b->isa = isa;
    b->width = isa == TR_ISA_AVX2 || isa == TR_ISA_AVX512 ? 8 : 4;
    b->node_bytes = (size_t)b->width * (6 * sizeof(float) + sizeof(int64_t));
    b->indexed = (int)tr_param(p, "leaves") == 1;
    const int width = b->width;
    bvh_builder B = { 0 };
    B.leaf_size = (int)tr_param(p, "leaf_size");
    B.nbins = (int)tr_param(p, "bins");
    B.width = width;
    bin2 t = { NULL, 0 };
    int32_t leaves = 0, max_depth = 0;
    double peak = 0;
    if (n > 0) {
        const tr_status rc = build_binary(s, &B, nthreads, b, &t, &leaves, &max_depth, &peak, err);
        builder_free(&B);
        if (rc != TR_OK) { free(t.nodes); bvh_free(b); return rc; }
    } else if (!(b->idx = malloc(sizeof *b->idx))) {
        bvh_free(b);
        return TR_ERR_NOMEM;
    }
    /* Collapse into wide nodes (bvh_collapse): at most one per binary inner node, plus a root. */
    b->nodes = bvh_alloc_lines((t.n > 1 ? t.n : 2) * b->node_bytes);
    if (!b->nodes) { free(t.nodes); bvh_free(b); return TR_ERR_NOMEM; }
    b->nnodes = 1;
    if (n == 0) bvh_wide_init(b, 0);
    else {
        collapse_cost *cost = malloc((size_t)t.extent * sizeof *cost);
        if (!cost) { free(t.nodes); bvh_free(b); return TR_ERR_NOMEM; }
        collapse_costs(&t, width, cost, 0);
        bvh_collapse(b, &t, cost, 0, 0, 1);
        free(cost);
    }
    free(t.nodes);
    /* The build's arrays at their largest (the parts written: the rest of an allocation is
     * never touched, so never resident): the records and the binary tree (build_binary), the
     * binary tree with its collapse costs, idx and the wide nodes; then those wide nodes and
     * their copy at the size used; then the kept arrays, idx and the leaves' offsets. */
    const double idx_bytes = (double)(n > 0 ? n : 1) * sizeof *b->idx;
    const double wide_first = (double)b->nnodes * b->node_bytes;
    peak = rmax(peak, (double)t.n * (sizeof(bvh_node) + sizeof(collapse_cost)) + idx_bytes + wide_first);
    void *used = bvh_alloc_lines((size_t)b->nnodes * b->node_bytes);
    if (!used) { bvh_free(b); return TR_ERR_NOMEM; }
    memcpy(used, b->nodes, (size_t)b->nnodes * b->node_bytes);
    free(b->nodes);
    b->nodes = used;
    peak = rmax(peak, wide_first + (double)b->nnodes * b->node_bytes + idx_bytes);
    if (b->levels > BVH_MAX_LEVELS) {
        snprintf(err, TR_ERRLEN, "bvh: %d levels of wide nodes need a traversal stack of %d "
                 "entries, more than %d", b->levels, (width - 1) * b->levels + 1, BVH_STACK(width));
        bvh_free(b);
        return TR_ERR_INTERNAL;
    }
    /* Pack the leaves (tr_prims.c) in node order, so that a node's leaves lie side by side;
     * a leaf reference then holds its byte offset. Each node's leaf bytes are counted on the
     * threads, summed into its first byte here, then the nodes are packed on the threads. */
    int64_t *node_at = malloc((size_t)b->nnodes * sizeof *node_at);
    if (!node_at) { bvh_free(b); return TR_ERR_NOMEM; }
    bvh_packer P = { b, s, node_at };
    tr_parallel_for(b->nnodes, 1024, nthreads, 0, leaf_bytes_range, &P, NULL);
    int64_t bytes = 0;
    for (int32_t w = 0; w < b->nnodes; w++) {
        const int64_t own = node_at[w];
        node_at[w] = bytes;
        bytes += own;
    }
    b->prims = bvh_alloc_lines(bytes ? bytes : 1);
    if (!b->prims) { free(node_at); bvh_free(b); return TR_ERR_NOMEM; }
    tr_parallel_for(b->nnodes, 256, nthreads, 0, pack_range, &P, NULL);
    free(node_at);
    free(b->idx); b->idx = NULL;
    const double tree_bytes = (double)b->nnodes * b->node_bytes + (double)bytes;   /* `memory` */
    /* What a traversal reads: the tree, and with indexed leaves the meshes' faces and vertices
     * too (for the prefetch and interleave bounds, not the `memory` statistic). */
    double read_bytes = tree_bytes;
    for (int g = 0; b->indexed && g < s->ngeoms; g++) {
        const tr_geom *G = &s->geoms[g];
        if (G->kind == TR_GEOM_MESH)
            read_bytes += (double)G->nprims * 3 * sizeof(int32_t) + scene_vertex_bytes(G);
    }
    b->prefetch = read_bytes >= BVH_PREFETCH_BYTES;
    /* TR_BVH_INTERLEAVE=1 or 0 forces it on or off (tests, benchmarks); the `interleave`
     * statistic tells which a build has. */
    const char *force = getenv("TR_BVH_INTERLEAVE");
    b->interleave = force && (*force == '0' || *force == '1') ? *force == '1'
                  : read_bytes >= (tr_cpu_is_amd() ? BVH_INTERLEAVE_BYTES_AMD : BVH_INTERLEAVE_BYTES);
    tr_stat(st, "nodes", b->nnodes + leaves);     /* every node, leaves included */
    tr_stat(st, "inner_nodes", b->nnodes);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "max_depth", max_depth);
    /* What the BVH keeps (the scene's own arrays are not counted), and the build's peak. */
    tr_stat(st, "memory", tree_bytes);
    tr_stat(st, "build_memory", rmax(peak, (double)b->nnodes * (b->node_bytes + sizeof *node_at)
                                           + idx_bytes + (double)bytes));
    tr_stat(st, "simd_lanes", width);
    tr_stat(st, "interleave", b->interleave);
    tr_stat(st, "indexed_leaves", b->indexed);
    tr_stat(st, "isa", isa);         /* TR_ISA_*: 0 portable, 1 sse, 2 avx2, 3 avx512 */
    tr_stat(st, "digest", bvh_tree_digest(b, bytes, nthreads));
    *state = b;
    return TR_OK;
}

static tr_status bvh_build(const tr_scene *s, const tr_params *p, void **state, tr_build_stats *st,
                           char *err) {
    return bvh_build_threads(s, p, 1, state, st, err);
}
/* A leaf reference ~(byte offset << 8 | count) -> its first record and its count. */
static inline const unsigned char *bvh_leaf_records(const bvh *b, int64_t ref, int32_t *count) {
    const int64_t code = ~ref;
    *count = (int32_t)(code & 255);
    return b->prims + (code >> 8);
}

static int bvh_rays_incoherent(const tr_ray *rays, int n) {
    if (n < 2) return 0;
    real sum = 0;
    for (int j = 1; j < n; j++)
        for (int k = 0; k < 3; k++) sum += fabs(rays[j].d[k] - rays[j - 1].d[k]);
    return sum > (real)0.25 * (n - 1);
}
/* The queries, once per instruction set (tr_simd.h, tr_lanes.h). */
#define TR_LANES TR_ISA_PORTABLE
#include "tr_lanes.h"
#include "accel_bvh_lanes.inc"
#undef TR_LANES
#if TR_HAVE_X86
#define TR_LANES TR_ISA_SSE
#include "tr_lanes.h"
#include "accel_bvh_lanes.inc"
#undef TR_LANES
#pragma GCC push_options
#pragma GCC target("avx2")
#define TR_LANES TR_ISA_AVX2
#include "tr_lanes.h"
#include "accel_bvh_lanes.inc"
#undef TR_LANES
#pragma GCC pop_options
#pragma GCC push_options
#pragma GCC target("avx2,avx512f,avx512vl")
#define TR_LANES TR_ISA_AVX512
#include "tr_lanes.h"
#include "accel_bvh_lanes.inc"
#undef TR_LANES
#pragma GCC pop_options
#endif

static void bvh_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          tr_hit *hits, tr_counters *c) {
    const bvh *b = state;
    switch (b->isa) {
#if TR_HAVE_X86
    case TR_ISA_SSE: bvh_intersect_sse(b, s, rays, n, hits, c); return;
    case TR_ISA_AVX2: bvh_intersect_avx2(b, s, rays, n, hits, c); return;
    case TR_ISA_AVX512: bvh_intersect_avx512(b, s, rays, n, hits, c); return;
#endif
    default: bvh_intersect_portable(b, s, rays, n, hits, c); return;
    }
}

static void bvh_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                         uint8_t *blocked, tr_counters *c) {
    const bvh *b = state;
    switch (b->isa) {
#if TR_HAVE_X86
    case TR_ISA_SSE: bvh_occluded_sse(b, s, rays, n, blocked, c); return;
    case TR_ISA_AVX2: bvh_occluded_avx2(b, s, rays, n, blocked, c); return;
    case TR_ISA_AVX512: bvh_occluded_avx512(b, s, rays, n, blocked, c); return;
#endif
    default: bvh_occluded_portable(b, s, rays, n, blocked, c); return;
    }
}

static const tr_param_def bvh_params[] = {
    { "leaf_size", TR_PARAM_INT, 8, 1, 255, NULL,
      "most primitives in a leaf (smaller leaves are made when the SAH says so)" },
    { "bins", TR_PARAM_INT, 16, 2, BVH_MAX_BINS, NULL, "SAH bins per axis" },
    /* indexed, measured on 100k-1M triangles (AMD Zen 5, one thread): float64 13 bytes a
     * triangle instead of 93 (float32 13 instead of 53), 1.2-2.0x the time of a ray on a
     * UV sphere or terrain, 2.6-5.3x on a soup, whose vertices lie anywhere in memory. */
    { "leaves", TR_PARAM_CHOICE, 0, 0, 0, "packed|indexed",
      "triangle leaves: packed (copies of the vertices, fastest) or indexed (primitive "
      "indices, the vertices read from the scene's meshes: about 1/7 of the memory in "
      "float64, 1.2-5x the time of a ray)" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_bvh) = {
    { "bvh", "binned-SAH bounding volume hierarchy", bvh_params },
    bvh_build, bvh_intersect, bvh_occluded, bvh_free, bvh_build_threads
};
