/* median_bvh.c -- a tracer accelerator plugin: a BVH2 split at the median centroid along the
 * longest axis of the centroids' box, traversed nearer child first.
 *
 * It includes only tracer/accel.h and links nothing from tracer: the core hands it a scene
 * view (bounds, and the primitive test as a function pointer) in every call. The accelerator
 * is written once in terms of `real` and compiled for float and double by including this
 * file twice (the part under MB_PRECISION); the module part at the top exposes the tr_plugin
 * in a capsule that the entry point (pyproject.toml) names. */
#ifndef MB_PRECISION

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdlib.h>
#include <string.h>

#include <tracer/accel.h>

#define MB_LEAF_MAX 64
#define MB_STACK 96          /* a median split of 2^31 primitives is 32 levels deep */

static void mb_free(void *state);

#define MB_PRECISION 32
#include __FILE__
#undef MB_PRECISION
#define MB_PRECISION 64
#include __FILE__
#undef MB_PRECISION

static const tr_param_def mb_params[] = {
    { "leaf_size", TR_PARAM_INT, 4, 1, MB_LEAF_MAX, NULL, "most primitives in a leaf" },
    TR_PARAM_END
};

static const tr_plugin mb_plugin = {
    TR_PLUGIN_HEAD,
    { "median_bvh", "median-split BVH2 (examples/accelerator-plugin)", mb_params },
    { mb_build_f32, mb_intersect_f32, mb_occluded_f32, mb_free },
    { mb_build_f64, mb_intersect_f64, mb_occluded_f64, mb_free },
};

/* The state of either precision starts with the three arrays freed here. */
typedef struct { void *node; int32_t *prims; int32_t *extra; } mb_arrays;
static void mb_free(void *state) {
    mb_arrays *a = state;
    if (!a) return;
    free(a->node); free(a->prims); free(a->extra); free(a);
}

static struct PyModuleDef mb_module = { PyModuleDef_HEAD_INIT, "tracer_median_bvh",
                                        "median_bvh: a tracer accelerator plugin", -1, NULL };

PyMODINIT_FUNC PyInit_tracer_median_bvh(void) {
    PyObject *m = PyModule_Create(&mb_module);
    if (!m) return NULL;
    PyObject *cap = PyCapsule_New((void *)&mb_plugin, TR_PLUGIN_CAPSULE, NULL);
    if (!cap || PyModule_AddObject(m, "median_bvh", cap) != 0) {
        Py_XDECREF(cap); Py_DECREF(m); return NULL;
    }
    return m;
}

#else  /* ---- one precision ------------------------------------------------------------------ */

#if MB_PRECISION == 32
#define real float
#define MB(name) name##_f32
#else
#define real double
#define MB(name) name##_f64
#endif
#define box MB(tr_box)
#define ray MB(tr_ray)
#define hit MB(tr_hit)
#define view MB(tr_scene_view)

typedef struct { box b; int32_t first, count; } MB(mb_node);
typedef struct {
    MB(mb_node) *node;          /* the layout of mb_arrays first */
    int32_t *prims, *extra;
    int32_t nnodes, nextra;
} MB(mb_tree);

static void MB(mb_grow)(box *b, const box *o) {
    for (int k = 0; k < 3; k++) {
        if (o->lo[k] < b->lo[k]) b->lo[k] = o->lo[k];
        if (o->hi[k] > b->hi[k]) b->hi[k] = o->hi[k];
    }
}

/* Reorders idx[0..n) so that idx[m] has the m-th smallest centroid on axis k (quickselect). */
static void MB(mb_select)(int32_t *idx, int32_t n, int32_t m, const box *bounds, int k) {
    int32_t lo = 0, hi = n - 1;
    while (lo < hi) {
        const int32_t p = idx[(lo + hi) / 2];
        const real pv = bounds[p].lo[k] + bounds[p].hi[k];
        int32_t i = lo, j = hi;
        while (i <= j) {
            while (bounds[idx[i]].lo[k] + bounds[idx[i]].hi[k] < pv) i++;
            while (bounds[idx[j]].lo[k] + bounds[idx[j]].hi[k] > pv) j--;
            if (i <= j) { int32_t t = idx[i]; idx[i] = idx[j]; idx[j] = t; i++; j--; }
        }
        if (m <= j) hi = j; else if (m >= i) lo = i; else break;
    }
}

static tr_status MB(mb_build)(const view *s, const tr_params *p, void **state, tr_build_stats *st,
                              char *err) {
    const int leaf = (int)tr_param(p, "leaf_size");
    MB(mb_tree) *T = calloc(1, sizeof *T);
    const int32_t n = s->nprims;
    int32_t (*range)[2] = malloc((size_t)(2 * n + 1) * sizeof *range);
    if (T) {
        T->node = malloc((size_t)(2 * n + 1) * sizeof *T->node);
        T->prims = malloc((size_t)(n + 1) * sizeof *T->prims);
        T->extra = malloc((size_t)(n + 1) * sizeof *T->extra);
    }
    if (!T || !range || !T->node || !T->prims || !T->extra) { free(range); mb_free(T); return TR_ERR_NOMEM; }
    int32_t nb = 0;                  /* bounded primitives go into the tree, the others to extra */
    for (int32_t i = 0; i < n; i++) {
        if (MB(tr_bounded)(&s->bounds[i])) T->prims[nb++] = i;
        else T->extra[T->nextra++] = i;
    }
    /* Nodes in creation order: a split appends its two children, so they are consecutive. */
    T->nnodes = nb > 0;
    range[0][0] = 0; range[0][1] = nb;
    int leaves = 0;
    for (int32_t k = 0; k < T->nnodes; k++) {
        const int32_t a = range[k][0], b = range[k][1];
        MB(mb_node) *nd = &T->node[k];
        box cb;                       /* the box of the centroids (doubled) */
        for (int ax = 0; ax < 3; ax++) {
            nd->b.lo[ax] = cb.lo[ax] = INFINITY;
            nd->b.hi[ax] = cb.hi[ax] = -INFINITY;
        }
        for (int32_t j = a; j < b; j++) {
            const box *pb = &s->bounds[T->prims[j]];
            MB(mb_grow)(&nd->b, pb);
            for (int ax = 0; ax < 3; ax++) {
                const real c = pb->lo[ax] + pb->hi[ax];
                if (c < cb.lo[ax]) cb.lo[ax] = c;
                if (c > cb.hi[ax]) cb.hi[ax] = c;
            }
        }
        if (b - a <= leaf) { nd->first = a; nd->count = b - a; leaves++; continue; }
        int axis = 0;
        for (int ax = 1; ax < 3; ax++)
            if (cb.hi[ax] - cb.lo[ax] > cb.hi[axis] - cb.lo[axis]) axis = ax;
        const int32_t mid = a + (b - a) / 2;
        MB(mb_select)(T->prims + a, b - a, mid - a, s->bounds, axis);
        nd->first = T->nnodes; nd->count = 0;
        range[T->nnodes][0] = a; range[T->nnodes++][1] = mid;
        range[T->nnodes][0] = mid; range[T->nnodes++][1] = b;
    }
    free(range);
    *state = T;
    tr_stat(st, "nodes", T->nnodes);
    tr_stat(st, "leaves", leaves);
    tr_stat(st, "unbounded", T->nextra);
    tr_stat(st, "memory", (double)T->nnodes * sizeof(MB(mb_node)) + (double)nb * sizeof(int32_t));
    return TR_OK;
}

/* One ray, nearer child first; any = 1 stops at the first hit. */
static void MB(mb_trace)(const MB(mb_tree) *T, const view *s, const ray *r, hit *h, tr_counters *c,
                         int any) {
    struct { int32_t node; real t; } stack[MB_STACK];
    int sp = 0;
    real te;
    if (T->nnodes && MB(tr_box_hit)(&T->node[0].b, r, h->t, &te)) { stack[0].node = 0; stack[0].t = te; sp = 1; }
    while (sp > 0) {
        sp--;
        if (stack[sp].t > h->t) continue;
        const MB(mb_node) *nd = &T->node[stack[sp].node];
        c->nodes++;
        if (nd->count > 0) {
            c->cells++;
            for (int32_t j = nd->first; j < nd->first + nd->count; j++) {
                c->prims++;
                if (s->intersect(s, T->prims[j], r, h) && any) return;
            }
            continue;
        }
        const int32_t a = nd->first;
        real ta, tb;
        const int ha = MB(tr_box_hit)(&T->node[a].b, r, h->t, &ta);
        const int hb = MB(tr_box_hit)(&T->node[a + 1].b, r, h->t, &tb);
        if (ha && hb) {
            const int near_a = ta <= tb;
            stack[sp].node = near_a ? a + 1 : a; stack[sp++].t = near_a ? tb : ta;
            stack[sp].node = near_a ? a : a + 1; stack[sp++].t = near_a ? ta : tb;
        } else if (ha || hb) {
            stack[sp].node = ha ? a : a + 1; stack[sp++].t = ha ? ta : tb;
        }
    }
}

static void MB(mb_extra)(const MB(mb_tree) *T, const view *s, const ray *r, hit *h, tr_counters *c, int any) {
    for (int32_t j = 0; j < T->nextra && !(any && h->prim >= 0); j++) {
        c->prims++;
        s->intersect(s, T->extra[j], r, h);
    }
}

static void MB(mb_intersect)(const void *state, const view *s, const ray *rays, int n, hit *hits,
                             tr_counters *c) {
    for (int j = 0; j < n; j++) {
        MB(mb_trace)(state, s, &rays[j], &hits[j], &c[j], 0);
        MB(mb_extra)(state, s, &rays[j], &hits[j], &c[j], 0);
    }
}

static void MB(mb_occluded)(const void *state, const view *s, const ray *rays, int n,
                            uint8_t *blocked, tr_counters *c) {
    for (int j = 0; j < n; j++) {
        hit h = { rays[j].tfar, 0, 0, -1 };
        MB(mb_trace)(state, s, &rays[j], &h, &c[j], 1);
        MB(mb_extra)(state, s, &rays[j], &h, &c[j], 1);
        blocked[j] = h.prim >= 0;
    }
}

#undef real
#undef MB
#undef box
#undef ray
#undef hit
#undef view
#endif
