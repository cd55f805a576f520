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
 * of the index range, so the tree is always finite and at most 71 deep.
 *
 * Collapse: each wide node takes a binary node's children and keeps replacing its largest
 * inner child by that child's two children until it has W (the usual BVH2 -> BVH4/8 collapse).
 * Wide nodes store their children's boxes as structure-of-arrays, so the W slab tests are one
 * SIMD operation per step.
 *
 * Binary node (build only): the box, then `first` and `count`.
 *   leaf:  count > 0, primitives idx[first .. first + count); inner: count == 0, children at
 *   first and first + 1.
 * Wide node (accel_bvh_lanes.inc; 128 bytes at W = 4, 256 at W = 8, in both precisions):
 * box[6][W] as floats (float64 boxes rounded outward, so the slab test stays conservative and
 * the leaves' test in double is exact), then child[W], each a reference: >= 0 an inner child (a wide node index), < 0 a
 * leaf, ~(byte offset << 8 | count): a leaf of `count` primitives packed by tr_prims.c
 * (triangles W to a SIMD group) starting at that byte of `prims`. An empty lane has an empty
 * box and child 0 (the root, never anyone's child); the traversal masks such lanes out,
 * because a slab test with NaN operands does not reject even an empty box. The node array and
 * the leaves start on a cache line.
 *
 * Traversal stack: a wide node pushes at most W - 1 entries more than it pops (W lanes hit,
 * one followed), and each node is visited at most once per ray, so a tree whose inner wide
 * nodes lie on at most D levels never needs more than (W - 1) D + 1 entries. The build
 * measures D and refuses a tree that would not fit BVH_STACK (it cannot happen: D <= 72).
 */

typedef struct {
    tr_box box;
    int32_t first, count;
} bvh_node;

typedef struct {
    void *nodes;           /* wide nodes of `width` lanes (accel_bvh_lanes.inc); [0] is the root */
    int32_t nnodes;
    int32_t levels;        /* levels of inner wide nodes (the stack bound above) */
    int isa, width;        /* TR_ISA_* of the kernels, and their lanes (4 or 8) */
    size_t node_bytes;
    int32_t *idx;          /* primitive indices in leaf order (build only) */
    unsigned char *prims;  /* the packed leaves, in node order (tr_prims.c) */
} bvh;

#define BVH_MAX_DEPTH 40   /* SAH splits; median splits below add at most 31 levels */
#define BVH_JOBS 80
#define BVH_MAX_LEVELS 72  /* levels of wide nodes: at most the binary tree's depth + 1 */
#define BVH_STACK(w) (((w) - 1) * BVH_MAX_LEVELS + 1)
#define BVH_MAX_BINS 64

/* The SAH's intersection cost of n primitives: blocks of `width` (tested at once). */
static int32_t blocks(int32_t n, int width) { return (n + width - 1) / width; }

typedef struct { int32_t node, begin, end, depth; } bvh_job;
typedef struct { int64_t ref; real t; } bvh_entry;

static void bvh_free(void *state) {
    bvh *b = state;
    if (!b) return;
    free(b->nodes); free(b->idx); free(b->prims); free(b);
}

/* Memory that starts on a cache line (64 bytes), so a float wide node spans exactly two. */
static void *bvh_alloc_lines(size_t bytes) { return aligned_alloc(64, (bytes + 63) / 64 * 64); }

static real bvh_centroid(const tr_box *b, int k) { return (real)0.5 * (b->lo[k] + b->hi[k]); }

/* The binary tree while it is built. */
typedef struct { bvh_node *nodes; int32_t n; } bin2;

/* A wide node's boxes (box[a][lane] at a * width + lane, floats) and children. */
static float *bvh_wide_box(const bvh *b, int32_t wi) { return (float *)((char *)b->nodes + wi * b->node_bytes); }

/* x as a float no greater (box_lo) or no less (box_hi) than x: a float64 box rounded outward
 * (exact in float32). Beyond the float range: -inf or FLT_MAX, FLT_MAX or +inf; NaN stays. */
static float bvh_box_lo(real x) {
    if (x < -FLT_MAX) return -INFINITY;
    if (x > FLT_MAX) return FLT_MAX;
    float f = (float)x;
    return (real)f > x ? nextafterf(f, -INFINITY) : f;
}
static float bvh_box_hi(real x) {
    if (x > FLT_MAX) return INFINITY;
    if (x < -FLT_MAX) return -FLT_MAX;
    float f = (float)x;
    return (real)f < x ? nextafterf(f, INFINITY) : f;
}
static int64_t *wide_child(const bvh *b, int32_t wi) { return (int64_t *)(bvh_wide_box(b, wi) + 6 * b->width); }

static void bvh_wide_init(const bvh *b, int32_t wi) {
    float *box = bvh_wide_box(b, wi);
    for (int i = 0; i < b->width; i++) {
        for (int k = 0; k < 3; k++) { box[k * b->width + i] = FLT_MAX; box[(3 + k) * b->width + i] = -FLT_MAX; }
        wide_child(b, wi)[i] = 0;
    }
}

/* Fills wide node `wi`, on inner level `level` (the root: 1), from binary node `bi`
 * (recursively for its inner children). */
static void bvh_collapse(bvh *b, const bin2 *t, int32_t bi, int32_t wi, int32_t level) {
    if (level > b->levels) b->levels = level;
    int32_t kids[8];
    int nk = 0;
    const bvh_node *root = &t->nodes[bi];
    if (root->count > 0) kids[nk++] = bi;           /* a tree that is a single leaf */
    else { kids[nk++] = root->first; kids[nk++] = root->first + 1; }
    while (nk < b->width) {                           /* open the largest inner child */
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
    bvh_wide_init(b, wi);
    float *box = bvh_wide_box(b, wi);
    int64_t *child = wide_child(b, wi);
    for (int i = 0; i < nk; i++) {
        const bvh_node *k = &t->nodes[kids[i]];
        for (int a = 0; a < 3; a++) { box[a * b->width + i] = bvh_box_lo(k->box.lo[a]); box[(3 + a) * b->width + i] = bvh_box_hi(k->box.hi[a]); }
        /* A leaf refers to its first primitive in idx order until the leaves are packed. */
        if (k->count > 0) child[i] = ~((int64_t)k->first << 8 | k->count);
        else child[i] = b->nnodes++;
    }
    for (int i = 0; i < nk; i++)
        if (t->nodes[kids[i]].count == 0) bvh_collapse(b, t, kids[i], (int32_t)child[i], level + 1);
}

static tr_status bvh_build(const tr_scene *s, const tr_params *p, void **state,
                           tr_build_stats *st, char *err) {
    const int leaf_size = (int)tr_param(p, "leaf_size");
    const int nbins = (int)tr_param(p, "bins");
    const int32_t n = s->nprims;
    const int isa = tr_isa_select(err);
    if (isa < 0) return TR_ERR_VALUE;
    bvh *b = calloc(1, sizeof *b);
    if (!b) return TR_ERR_NOMEM;
    b->isa = isa;
    b->width = isa == TR_ISA_AVX2 || isa == TR_ISA_AVX512 ? 8 : 4;
    b->node_bytes = (size_t)b->width * (6 * sizeof(float) + sizeof(int64_t));
    const int width = b->width;
    bin2 t = { malloc((n > 0 ? 2 * (int64_t)n - 1 : 1) * sizeof(bvh_node)), 1 };
    b->idx = malloc((n > 0 ? n : 1) * sizeof *b->idx);
    bvh_job *jobs = malloc(2 * BVH_JOBS * sizeof *jobs);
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
            real c[3] = { bvh_centroid(pb, 0), bvh_centroid(pb, 1), bvh_centroid(pb, 2) };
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
                    const real x = (bvh_centroid(pb, k) - cb.lo[k]) * scale;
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
                    const real cost = blocks(accn, width) * box_area(&acc)
                                    + blocks(right_count[i + 1], width) * right_area[i + 1];
                    if (cost < best_cost) { best_cost = cost; best_axis = k; best_bin = i; }
                }
            }
        }
        const real area = box_area(&node->box);
        const real split_cost = best_axis >= 0 ? 1 + (area > 0 ? best_cost / area : best_cost) : REAL_MAX;
        const int must_split = cnt > leaf_size;
        if (cnt <= 1 || (!must_split && split_cost >= blocks(cnt, width))) {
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
                const real x = (bvh_centroid(pb, best_axis) - cb.lo[best_axis]) * scale;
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
    /* Collapse into wide nodes: at most one per binary inner node, plus a root. */
    b->nodes = bvh_alloc_lines((t.n > 1 ? t.n : 2) * b->node_bytes);
    if (!b->nodes) { free(t.nodes); bvh_free(b); return TR_ERR_NOMEM; }
    b->nnodes = 1;
    if (n == 0) bvh_wide_init(b, 0);
    else bvh_collapse(b, &t, 0, 0, 1);
    free(t.nodes);
    /* The build's arrays at their largest (the parts written: the rest of an allocation is
     * never touched, so never resident): the binary tree, idx and the wide nodes; then those
     * wide nodes and their copy at the size used; then the kept arrays and idx. */
    const double idx_bytes = (double)(n > 0 ? n : 1) * sizeof *b->idx;
    const double wide_first = (double)b->nnodes * b->node_bytes;
    double peak = (double)t.n * sizeof(bvh_node) + idx_bytes + wide_first + 2 * BVH_JOBS * sizeof(bvh_job);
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
     * a leaf reference then holds its byte offset. */
    int64_t bytes = 0;
    for (int32_t w = 0; w < b->nnodes; w++)
        for (int lane = 0; lane < width; lane++) {
            const int64_t ref = wide_child(b, w)[lane];
            if (ref < 0) bytes += (int64_t)prim_leaf_size(s, b->idx + (~ref >> 8), (int)(~ref & 255), width);
        }
    b->prims = bvh_alloc_lines(bytes ? bytes : 1);
    if (!b->prims) { bvh_free(b); return TR_ERR_NOMEM; }
    int64_t at = 0;
    for (int32_t w = 0; w < b->nnodes; w++)
        for (int lane = 0; lane < width; lane++) {
            int64_t *child = wide_child(b, w);
            if (child[lane] >= 0) continue;
            const int32_t *first = b->idx + (~child[lane] >> 8);
            const int count = (int)(~child[lane] & 255);
            prim_leaf_pack(s, first, count, width, b->prims + at);
            child[lane] = ~(at << 8 | count);
            at += (int64_t)prim_leaf_size(s, first, count, width);
        }
    free(b->idx); b->idx = NULL;
    tr_stat(st, "nodes", b->nnodes + leaves);     /* every node, leaves included */
    tr_stat(st, "inner_nodes", b->nnodes);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "max_depth", max_depth);
    /* What the BVH keeps (the scene's own arrays are not counted), and the build's peak. */
    tr_stat(st, "memory", (double)b->nnodes * b->node_bytes + (double)bytes);
    tr_stat(st, "build_memory", rmax(peak, (double)b->nnodes * b->node_bytes + idx_bytes + (double)bytes));
    tr_stat(st, "simd_lanes", width);
    tr_stat(st, "isa", isa);         /* TR_ISA_*: 0 portable, 1 sse, 2 avx2, 3 avx512 */
    *state = b;
    return TR_OK;
}

/* A leaf reference ~(byte offset << 8 | count) -> its first record and its count. */
static inline const unsigned char *bvh_leaf_records(const bvh *b, int64_t ref, int32_t *count) {
    const int64_t code = ~ref;
    *count = (int32_t)(code & 255);
    return b->prims + (code >> 8);
}

/* Closest hit and any hit traverse BVH_INTERLEAVE rays in turn (accel_bvh_lanes.inc) when the
 * wide nodes take at least BVH_INTERLEAVE_BYTES (beyond the L2 cache with their leaves) and the
 * batch is incoherent: consecutive directions differ by more than 0.25 on average (L1 norm; camera
 * rays of neighbouring pixels: ~0.01, random directions: ~1.3). */
#define BVH_INTERLEAVE 4
#define BVH_INTERLEAVE_BYTES (512 * 1024)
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
    case TR_ISA_SSE: bvh_intersect_sse(b, rays, n, hits, c); return;
    case TR_ISA_AVX2: bvh_intersect_avx2(b, rays, n, hits, c); return;
    case TR_ISA_AVX512: bvh_intersect_avx512(b, rays, n, hits, c); return;
#endif
    default: bvh_intersect_portable(b, rays, n, hits, c); return;
    }
}

static void bvh_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                         uint8_t *blocked, tr_counters *c) {
    const bvh *b = state;
    switch (b->isa) {
#if TR_HAVE_X86
    case TR_ISA_SSE: bvh_occluded_sse(b, rays, n, blocked, c); return;
    case TR_ISA_AVX2: bvh_occluded_avx2(b, rays, n, blocked, c); return;
    case TR_ISA_AVX512: bvh_occluded_avx512(b, rays, n, blocked, c); return;
#endif
    default: bvh_occluded_portable(b, rays, n, blocked, c); return;
    }
}

static const tr_param_def bvh_params[] = {
    { "leaf_size", TR_PARAM_INT, 8, 1, 255, NULL,
      "most primitives in a leaf (smaller leaves are made when the SAH says so)" },
    { "bins", TR_PARAM_INT, 16, 2, BVH_MAX_BINS, NULL, "SAH bins per axis" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_bvh) = {
    { "bvh", "binned-SAH bounding volume hierarchy", bvh_params },
    bvh_build, bvh_intersect, bvh_occluded, bvh_free
};
