/* tr_cells.c -- what the cell-based accelerators (quadrant, octree, grid) share: which
 * primitives cells can hold (the others are tested for every ray), the rounding slack of cell
 * bounds, the slack of the exact stop rule, parallel axes, and a per-ray mailbox. */

/* A direction component this small moves the ray by less than 1e-30 per unit length: the
 * ray is treated as parallel to that axis (whatever tr_ray.inv holds for it). */
static inline int cells_parallel(const tr_ray *r, int k) { return !(fabs(r->d[k]) >= (real)1e-30); }

/* Slack of a ray parameter t when deciding "the hit lies before the cell's exit". */
static inline real cells_margin(real t) { return 32 * REAL_EPS * fabs(t); }

/* Rounding slack around one primitive's bounds b when deciding which cells it overlaps
 * (issue 11.21). It must cover the rounding of the cell planes near b as the traversal
 * computes them (lo + j w in the grid: u |plane| + u |j w|; stored box planes in the octree),
 * the build's rounding in finding b's cells (floor((x - lo) / w): 3 u of the world's extent,
 * and u |x| for x = b -+ pad), and the entry point of a ray starting near the world: in all
 * u (2 max |b| + 5 ext), with u the unit roundoff and ext the world's largest extent; the
 * slack is u (2 max |b| + 8 ext), about one ulp of b's own coordinates. The world-based slack
 * it replaces, 64 u (max |world| + ext), was 1.7 units at (148376, 1234, -223423) in float32,
 * wider than the cells there, and the octree and the grid tested ~7000 triangles per ray
 * against ~10 at the origin. */
static inline real cells_prim_pad(const tr_box *b, real ext) {
    real m = 0;
    for (int k = 0; k < 3; k++) m = rmax(m, rmax(fabs(b->lo[k]), fabs(b->hi[k])));
    const real pad = REAL_EPS * (2 * m + 8 * ext);
    return pad > 0 ? pad : (real)FLT_MIN;
}

/* The largest extent of a box. */
static inline real cells_extent(const tr_box *w) {
    return rmax(w->hi[0] - w->lo[0], rmax(w->hi[1] - w->lo[1], w->hi[2] - w->lo[2]));
}

/* Rounding slack of the structure's outer box: a few ulps of the world's coordinates. */
static real cells_pad(const tr_box *w) {
    real m = 0;
    for (int k = 0; k < 3; k++) m = rmax(m, rmax(fabs(w->lo[k]), fabs(w->hi[k])) + (w->hi[k] - w->lo[k]));
    const real pad = 64 * REAL_EPS * m;
    return pad > 0 ? pad : (real)FLT_MIN;
}

/* Bounds the cells can hold: finite, and small enough that extents and midpoints do not
 * overflow. Other primitives (e.g. a float32 sphere at 1e300) are tested for every ray. */
static int cells_bounded(const tr_box *b) {
    for (int k = 0; k < 3; k++)
        if (!(fabs(b->lo[k]) <= REAL_MAX / 8 && fabs(b->hi[k]) <= REAL_MAX / 8 && b->lo[k] <= b->hi[k]))
            return 0;
    return 1;
}

/* Splits the primitives: the bounded ones grow *world, the others are listed in extra
 * (room for s->nprims). Returns how many went to extra. */
static int32_t cells_split(const tr_scene *s, tr_box *world, int32_t *extra) {
    int32_t nextra = 0;
    box_empty(world);
    for (int32_t i = 0; i < s->nprims; i++) {
        if (cells_bounded(&s->bounds[i])) box_grow(world, &s->bounds[i]);
        else extra[nextra++] = i;
    }
    return nextra;
}

/* Build statistics of a structure with no cells, every primitive unbounded (kept in extra):
 * `leaves` is what the structure reports as its (empty) leaves. */
static void cells_stats_unbounded(tr_build_stats *st, int leaves, int32_t nextra) {
    tr_stat(st, "nodes", 0); tr_stat(st, "leaves", leaves); tr_stat(st, "memory", 0);
    tr_stat(st, "max_depth", 0); tr_stat(st, "refs", 0); tr_stat(st, "unbounded", nextra);
}

/* The primitives kept outside the cells, for one ray (any: stop at the first hit). */
static void cells_test_extra(const tr_scene *s, const int32_t *extra, int32_t nextra,
                             const tr_ray *r, tr_hit *h, tr_counters *c, int any) {
    for (int32_t j = 0; j < nextra && !(any && h->prim >= 0); j++) {
        c->prims++;
        prim_intersect(s, extra[j], r, h);
    }
}

/* Per-ray mailbox: an open-addressing set of the primitives tested so far (Amanatides & Woo's
 * mailboxing without a shared per-primitive stamp, so queries stay thread-safe). The table
 * starts at 2^CELLS_MB_BITS0 slots and grows by 4x, up to 2^CELLS_MB_BITS, when it is half
 * full: only the slots in use are filled with -1 when a query starts (the renderer starts one
 * per secondary ray, and filling all 4 KiB took 5-10 % of an octree's or grid's render). When
 * the largest table is half full, primitives are simply tested again, which costs time but
 * never changes a result. */
#define CELLS_MB_BITS0 6
#define CELLS_MB_BITS 10
#define CELLS_MB_SIZE (1 << CELLS_MB_BITS)
#define CELLS_MB_MAX (CELLS_MB_SIZE / 2)
_Static_assert((CELLS_MB_BITS - CELLS_MB_BITS0) % 2 == 0, "the mailbox grows by 4x up to its size exactly");
typedef struct { int32_t slot[CELLS_MB_SIZE]; int16_t used[CELLS_MB_MAX]; int n, bits; } cells_mailbox;

static void cells_mb_init(cells_mailbox *m) {
    m->bits = CELLS_MB_BITS0;
    memset(m->slot, 0xff, sizeof(int32_t) << m->bits);
    m->n = 0;
}
static void cells_mb_clear(cells_mailbox *m) {
    for (int i = 0; i < m->n; i++) m->slot[m->used[i]] = -1;
    m->n = 0;
}
/* Primitive i's first slot in the table. */
static inline uint32_t cells_mb_hash(const cells_mailbox *m, int32_t i) {
    return ((uint32_t)i * 2654435761u) >> (32 - m->bits);
}
/* Puts i in the empty slot h. */
static inline void cells_mb_put(cells_mailbox *m, uint32_t h, int32_t i) {
    m->slot[h] = i;
    m->used[m->n++] = (int16_t)h;
}
/* Records i in the table (it is not there, and the table has room). */
static void cells_mb_insert(cells_mailbox *m, int32_t i) {
    const uint32_t mask = (1u << m->bits) - 1;
    uint32_t h = cells_mb_hash(m, i);
    while (m->slot[h] >= 0) h = (h + 1) & mask;
    cells_mb_put(m, h, i);
}
/* The table 4x larger, with the primitives it held. */
static void cells_mb_grow(cells_mailbox *m) {
    int32_t held[CELLS_MB_MAX];
    const int n = m->n;
    for (int k = 0; k < n; k++) held[k] = m->slot[m->used[k]];
    m->bits += 2;
    memset(m->slot, 0xff, sizeof(int32_t) << m->bits);
    m->n = 0;
    for (int k = 0; k < n; k++) cells_mb_insert(m, held[k]);
}
/* 1 if i was tested already; otherwise records it (if there is room) and returns 0. */
static inline int cells_mb_seen(cells_mailbox *m, int32_t i) {
    const uint32_t mask = (1u << m->bits) - 1;
    uint32_t h = cells_mb_hash(m, i);
    for (;;) {
        const int32_t v = m->slot[h];
        if (v == i) return 1;
        if (v < 0) break;
        h = (h + 1) & mask;
    }
    if (2 * m->n < (1 << m->bits)) cells_mb_put(m, h, i);
    else if (m->bits < CELLS_MB_BITS) {
        cells_mb_grow(m);
        cells_mb_insert(m, i);
    }
    return 0;
}
