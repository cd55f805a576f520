/* accel_grid.c -- uniform grid walked by the 3-D DDA of Amanatides & Woo 1987 (as in Fujimoto,
 * Tanaka, Iwata 1986, "ARTS", and pbrt-v2's GridAccel), with mailboxing.
 *
 * Resolution: `resolution` cells along the world box's longest axis, the other axes in
 * proportion (at least 1). resolution = 0 (default) picks pbrt-v2's heuristic,
 * 3 N^(1/3) cells along the longest axis for N primitives, clamped to [1, 64], and halves it
 * while the references would exceed 64 N + 65536 (many large or coincident objects would
 * otherwise fill every cell: 3000 coincident spheres, 80000 cells, 2.4e8 references). A given
 * resolution is kept unless it needs more than 2^25 cells or 2^28 references (an error).
 *
 * Storage: cells in x-fastest order, each listing (in primitive order) every primitive whose
 * (padded) bounds overlap it; compressed rows: cell c holds idx[start[c] .. start[c + 1]).
 *
 * Traversal: the ray is clipped to the grid box; the cell of the entry point is found; on each
 * axis the ray parameter of the next cell boundary is computed from the boundary plane
 * itself (not by adding up increments, so rounding does not drift), and the walk steps along
 * the axis whose boundary comes first. An axis the ray runs parallel to (a zero, or -0,
 * direction component) is never stepped. Stop rule (pbrt-v2): after a cell, stop if the
 * nearest hit so far lies before the next boundary crossing; otherwise a primitive that
 * spans several cells could hide a nearer one in the next cell.
 *
 * Mailbox: a primitive in several cells is tested once per ray (a small per-ray set of the
 * primitive ids tested, cleared after each ray: deterministic and thread-safe).
 *
 * Counters: cells = voxels entered (empty ones included); nodes = cells (a flat structure).
 */

typedef struct {
    int empty;
    tr_box box;                 /* padded world box */
    int n[3];                   /* cells per axis */
    real w[3], invw[3];         /* cell width and its inverse */
    real pad;
    int32_t *start;             /* ncells + 1 */
    int32_t *idx;
    int64_t ncells, nrefs;
    int32_t *extra, nextra;     /* primitives with unusable bounds: tested for every ray */
} grid;

#define GRID_INF ((real)INFINITY)
#define GRID_MAX_CELLS (1 << 25)
#define GRID_AUTO_MAX 64
#define GRID_MAX_REFS (1 << 28)
#define GRID_FINE 8

/* Cell coordinate of a position along axis k, clamped into the grid (NaN -> 0). */
static inline int grid_cell(const grid *G, int k, real x) {
    const real f = floor((x - G->box.lo[k]) * G->invw[k]);
    if (!(f >= 0)) return 0;
    if (f >= G->n[k] - 1) return G->n[k] - 1;
    return (int)f;
}

static void grid_free(void *state) {
    grid *G = state;
    if (!G) return;
    free(G->start); free(G->idx); free(G->extra); free(G);
}

static tr_status grid_build(const tr_scene *s, const tr_params *p, void **state,
                            tr_build_stats *st, char *err) {
    grid *G = calloc(1, sizeof *G);
    if (!G) return TR_ERR_NOMEM;
    const int res = (int)tr_param(p, "resolution");
    const int32_t n = s->nprims;
    tr_box world;
    G->extra = malloc((n ? n : 1) * sizeof *G->extra);
    if (!G->extra) { grid_free(G); return TR_ERR_NOMEM; }
    G->nextra = cells_split(s, &world, G->extra);
    if (G->nextra == n) {
        G->empty = 1;
        *state = G;
        cells_stats_unbounded(st, 0, G->nextra);
        return TR_OK;
    }
    G->pad = cells_pad(&world);
    G->box = world;
    for (int k = 0; k < 3; k++) { G->box.lo[k] -= G->pad; G->box.hi[k] += G->pad; }
    real ext[3], longest = 0;
    for (int k = 0; k < 3; k++) { ext[k] = G->box.hi[k] - G->box.lo[k]; longest = rmax(longest, ext[k]); }
    /* Cells along the longest axis: given, or pbrt-v2's 3 N^(1/3) clamped to 64. */
    double along = res > 0 ? res : fmin(fmax(3 * cbrt((double)n), 1), GRID_AUTO_MAX);
    int32_t *range = malloc((size_t)n * 6 * sizeof *range);
    if (!range) { grid_free(G); return TR_ERR_NOMEM; }
    int64_t ncells, nrefs;
    for (;;) {
        ncells = 1;
        for (int k = 0; k < 3; k++) {
            double nk = floor(along * ext[k] / longest + 0.5);
            if (nk < 1) nk = 1;
            if (nk > along) nk = floor(along + 0.5);
            G->n[k] = (int)nk;
            ncells *= G->n[k];
            G->w[k] = ext[k] / G->n[k];
            G->invw[k] = 1 / G->w[k];
        }
        if (ncells > GRID_MAX_CELLS) {
            snprintf(err, TR_ERRLEN, "grid resolution %d gives %dx%dx%d = %lld cells, more than %d; "
                     "use a smaller resolution", res, G->n[0], G->n[1], G->n[2], (long long)ncells,
                     GRID_MAX_CELLS);
            free(range); grid_free(G);
            return TR_ERR_VALUE;
        }
        /* The cell range of every primitive, and the references they make. */
        nrefs = 0;
        for (int32_t i = 0; i < n; i++) {
            const tr_box *b = &s->bounds[i];
            int32_t *rg = range + 6 * (int64_t)i;
            if (!cells_bounded(b)) { rg[0] = rg[1] = rg[2] = 0; rg[3] = rg[4] = rg[5] = -1; continue; }
            const real pad = cells_prim_pad(b, longest);
            for (int k = 0; k < 3; k++) {
                rg[k] = grid_cell(G, k, b->lo[k] - pad);
                rg[3 + k] = grid_cell(G, k, b->hi[k] + pad);
            }
            nrefs += (int64_t)(rg[3] - rg[0] + 1) * (rg[4] - rg[1] + 1) * (rg[5] - rg[2] + 1);
        }
        if (res == 0 && along > 1 && nrefs > 64 * (int64_t)n + 65536) { along = floor(along / 2); continue; }
        break;
    }
    if (nrefs > GRID_MAX_REFS) {
        snprintf(err, TR_ERRLEN, "grid resolution %d gives %lld references, more than %d; "
                 "use a smaller resolution", res, (long long)nrefs, GRID_MAX_REFS);
        free(range); grid_free(G);
        return TR_ERR_VALUE;
    }
    G->ncells = ncells;
    G->start = calloc((size_t)ncells + 1, sizeof *G->start);
    if (!G->start) { free(range); grid_free(G); return TR_ERR_NOMEM; }

    /* Two passes: count the references per cell, then fill them in primitive order. */
    for (int32_t i = 0; i < n; i++) {
        const int32_t *rg = range + 6 * (int64_t)i;
        for (int z = rg[2]; z <= rg[5]; z++)
            for (int y = rg[1]; y <= rg[4]; y++)
                for (int x = rg[0]; x <= rg[3]; x++)
                    G->start[x + (int64_t)G->n[0] * (y + (int64_t)G->n[1] * z) + 1]++;
    }
    for (int64_t c = 0; c < ncells; c++) G->start[c + 1] += G->start[c];
    G->idx = malloc((size_t)(nrefs ? nrefs : 1) * sizeof *G->idx);
    int32_t *fill = malloc((size_t)ncells * sizeof *fill);
    if (!G->idx || !fill) { free(fill); free(range); grid_free(G); return TR_ERR_NOMEM; }
    memcpy(fill, G->start, (size_t)ncells * sizeof *fill);
    int32_t nonempty = 0, most = 0;
    for (int32_t i = 0; i < n; i++) {
        const int32_t *rg = range + 6 * (int64_t)i;
        for (int z = rg[2]; z <= rg[5]; z++)
            for (int y = rg[1]; y <= rg[4]; y++)
                for (int x = rg[0]; x <= rg[3]; x++)
                    G->idx[fill[x + (int64_t)G->n[0] * (y + (int64_t)G->n[1] * z)]++] = i;
    }
    for (int64_t c = 0; c < ncells; c++) {
        const int32_t k = G->start[c + 1] - G->start[c];
        nonempty += k > 0;
        if (k > most) most = k;
    }
    free(fill); free(range);
    G->nrefs = nrefs;
    *state = G;
    tr_stat(st, "nodes", (double)ncells);
    tr_stat(st, "leaves", (double)ncells);
    tr_stat(st, "max_depth", 1);
    tr_stat(st, "resolution_x", G->n[0]);
    tr_stat(st, "resolution_y", G->n[1]);
    tr_stat(st, "resolution_z", G->n[2]);
    tr_stat(st, "nonempty_cells", nonempty);
    tr_stat(st, "refs", (double)nrefs);
    tr_stat(st, "max_leaf_objects", most);
    tr_stat(st, "unbounded", G->nextra);
    tr_stat(st, "memory", (double)(ncells + 1) * sizeof(int32_t) + (double)nrefs * sizeof(int32_t));
    return TR_OK;
}

/* Walk one ray; any = 1: stop at the first hit (occlusion). */
static void grid_walk(const grid *G, const tr_scene *s, const tr_ray *r, tr_hit *h,
                      tr_counters *c, cells_mailbox *mb, int any) {
    if (G->empty) return;
    /* Clip the ray to the grid box. */
    real te = r->tnear, tx = h->t;
    int par[3];
    for (int k = 0; k < 3; k++) {
        par[k] = cells_parallel(r, k);
        if (par[k]) {
            if (r->o[k] < G->box.lo[k] || r->o[k] > G->box.hi[k]) return;
            continue;
        }
        real a = (G->box.lo[k] - r->o[k]) * r->inv[k], b = (G->box.hi[k] - r->o[k]) * r->inv[k];
        if (a > b) { real t = a; a = b; b = t; }
        te = rmax(te, a);
        tx = rmin(tx, b);
    }
    if (!(te <= tx)) return;
    /* Set up the 3-D DDA at the entry point. */
    int pos[3], step[3], out[3];
    real next[3];
    for (int k = 0; k < 3; k++) {
        pos[k] = par[k] ? grid_cell(G, k, r->o[k]) : grid_cell(G, k, r->o[k] + te * r->d[k]);
        if (par[k]) { step[k] = 0; out[k] = -2; next[k] = GRID_INF; continue; }
        const int up = r->d[k] > 0;
        step[k] = up ? 1 : -1;
        out[k] = up ? G->n[k] : -1;
        next[k] = (G->box.lo[k] + (pos[k] + up) * G->w[k] - r->o[k]) * r->inv[k];
    }
    for (;;) {
        const int64_t cell = pos[0] + (int64_t)G->n[0] * (pos[1] + (int64_t)G->n[1] * pos[2]);
        c->nodes++; c->cells++;
        for (int32_t j = G->start[cell]; j < G->start[cell + 1]; j++) {
            const int32_t i = G->idx[j];
            if (cells_mb_seen(mb, i)) continue;
            c->prims++;
            if (prim_intersect(s, i, r, h) && any) return;
        }
        /* The axis whose next boundary comes first (ties: the lowest axis). */
        int ax = 0;
        if (next[1] < next[ax]) ax = 1;
        if (next[2] < next[ax]) ax = 2;
        /* Stop if the nearest hit, or the end of the ray's segment, lies before that boundary. */
        const real tlim = h->prim >= 0 ? rmin(h->t, tx) : tx;
        if (tlim < next[ax] - cells_margin(next[ax]) || !(next[ax] < GRID_INF)) return;
        pos[ax] += step[ax];
        if (pos[ax] == out[ax]) return;
        next[ax] = (G->box.lo[ax] + (pos[ax] + (step[ax] > 0)) * G->w[ax] - r->o[ax]) * r->inv[ax];
    }
}

/* One ray: the grid, then the primitives kept outside it. */
static void grid_trace(const grid *G, const tr_scene *s, const tr_ray *r, tr_hit *h,
                       tr_counters *c, cells_mailbox *mb, int any) {
    grid_walk(G, s, r, h, c, mb, any);
    cells_test_extra(s, G->extra, G->nextra, r, h, c, any);
}

static void grid_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                           tr_hit *hits, tr_counters *c) {
    cells_mailbox mb;
    cells_mb_init(&mb);
    for (int j = 0; j < n; j++) {
        grid_trace(state, s, &rays[j], &hits[j], &c[j], &mb, 0);
        cells_mb_clear(&mb);
    }
}

static void grid_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                          uint8_t *blocked, tr_counters *c) {
    cells_mailbox mb;
    cells_mb_init(&mb);
    for (int j = 0; j < n; j++) {
        tr_hit h = { rays[j].tfar, 0, 0, -1 };
        grid_trace(state, s, &rays[j], &h, &c[j], &mb, 1);
        cells_mb_clear(&mb);
        blocked[j] = h.prim >= 0;
    }
}

static const tr_param_def grid_params[] = {
    { "resolution", TR_PARAM_INT, 0, 0, 1024, NULL,
      "cells along the longest axis (others in proportion); 0: 3 N^(1/3), at most 64 (pbrt-v2)" },
    TR_PARAM_END
};

static const tr_accel TR_SUF(tr_accel_grid) = {
    { "grid", "uniform grid, 3-D DDA (Amanatides & Woo 1987), mailboxing", grid_params },
    grid_build, grid_intersect, grid_occluded, grid_free
};
