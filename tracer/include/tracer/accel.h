/* tracer/accel.h -- the public interface of tracer's accelerators (ABI version below).
 *
 * An accelerator answers two queries for a batch of rays: the closest hit and any hit. It
 * sees the scene only through a scene view: the primitives' bounds and one function that tests
 * primitive i against a ray. Everything an accelerator needs is in this header; a plugin
 * package (docs/adding-an-accelerator.md, "The plugin route") includes it, compiles against
 * tracer.get_include() and links nothing from the core: the core hands it the scene view,
 * with the primitive test as a function pointer, at build and query time.
 *
 * Every type that holds coordinates exists twice: *_f32 (float) and *_f64 (double). The
 * core's own accelerators use the same types (tracer/csrc/tr_kernel.h), so the layouts agree.
 */
#ifndef TRACER_ACCEL_H
#define TRACER_ACCEL_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* Bumped whenever a type or a table below changes layout or meaning. The core refuses a
 * plugin compiled against another version. */
#define TR_ACCEL_ABI_VERSION 1

/* ---- status codes (the binding maps them to Python exceptions) ------------------------- */
typedef enum {
    TR_OK = 0,
    TR_ERR_VALUE = 1,     /* bad argument: ValueError (message in err) */
    TR_ERR_NOMEM = 2,     /* allocation failed: MemoryError */
    TR_ERR_INTERNAL = 3,  /* a bug: RuntimeError */
    TR_CANCELLED = 4      /* tr_interrupt's poll asked to stop (the binding: its exception) */
} tr_status;

#define TR_ERRLEN 512     /* bytes of every `char *err` message buffer */

/* ---- parameters --------------------------------------------------------------------------- */
typedef enum { TR_PARAM_INT, TR_PARAM_REAL, TR_PARAM_CHOICE } tr_param_type;

/* One parameter of an accelerator. A table of them ends with TR_PARAM_END. */
typedef struct {
    const char *name;       /* keyword name, e.g. "leaf_size"; NULL ends the table */
    tr_param_type type;     /* INT (an integral double), REAL, or CHOICE */
    double def;             /* default; for CHOICE the index of the default choice */
    double lo, hi;          /* valid range, inclusive (INT, REAL) */
    const char *choices;    /* CHOICE only: "a|b|c" */
    const char *doc;        /* one line for tr.accelerator_params() */
} tr_param_def;

#define TR_PARAM_END { NULL, TR_PARAM_INT, 0, 0, 0, NULL, NULL }
#define TR_MAX_PARAMS 16    /* at most this many parameters per accelerator */

#define TR_MAX_EXTRA_COUNTERS 4   /* an accelerator's own per-ray counters (tr_counters.extra) */

/* What every accelerator tells about itself. */
typedef struct {
    const char *name;             /* registry name: letters, digits, '_' */
    const char *doc;              /* one line */
    const tr_param_def *params;   /* table ended by TR_PARAM_END */
    /* Names of its own per-ray counters, in tr_counters.extra order, ended by NULL; or NULL
     * for none. With stats=True they come back as hits.counters[name]. */
    const char *const *counters;
} tr_accel_info;

/* The parameter values of one build, checked against the table by the core. */
typedef struct {
    const tr_accel_info *info;    /* the accelerator these values belong to */
    double v[TR_MAX_PARAMS];      /* in table order; CHOICE: the index of the choice */
} tr_params;

/* The value of parameter `name`; NaN if the table has no such parameter (a bug). */
static inline double tr_param(const tr_params *p, const char *name) {
    for (int i = 0; i < TR_MAX_PARAMS && p->info->params[i].name; i++)
        if (strcmp(p->info->params[i].name, name) == 0) return p->v[i];
    return NAN;
}

/* ---- build statistics: named values, the dict scene.build() returns -------------------- */
#define TR_MAX_STATS 16
typedef struct {
    int n;                             /* entries used */
    const char *name[TR_MAX_STATS];    /* static strings */
    double value[TR_MAX_STATS];
} tr_build_stats;

/* Sets (or adds) one statistic; beyond TR_MAX_STATS entries new names are dropped. */
static inline void tr_stat(tr_build_stats *st, const char *name, double value) {
    for (int i = 0; i < st->n; i++)
        if (strcmp(st->name[i], name) == 0) { st->value[i] = value; return; }
    if (st->n < TR_MAX_STATS) { st->name[st->n] = name; st->value[st->n++] = value; }
}

/* ---- per-ray counters (hits.nodes_visited, cells_visited, prims_tested with stats=True) - */
typedef struct {
    int64_t nodes;          /* nodes entered */
    int64_t cells;          /* cells or leaves entered */
    int64_t prims;          /* primitive tests */
    int64_t extra[TR_MAX_EXTRA_COUNTERS];   /* the accelerator's own (tr_accel_info.counters);
                                               each starts at 0 for every ray */
} tr_counters;

/* ---- the types of one precision ------------------------------------------------------------
 * TR_ACCEL_TYPES(real, S) declares tr_box_S, tr_ray_S, tr_hit_S, tr_scene_view_S and
 * tr_accel_table_S, and the inline helpers tr_box_hit_S, tr_bounded_S, tr_margin_S. */
#define TR_ACCEL_TYPES(real, S, EPS, MAXV)                                                    \
/* An axis-aligned box; lo > hi on some axis is empty. */                                     \
typedef struct { real lo[3], hi[3]; } tr_box_##S;                                              \
                                                                                               \
/* A ray as accelerators see it: unit direction, t in units of length. */                      \
typedef struct {                                                                               \
    real o[3], d[3];        /* origin; direction of unit length */                            \
    real inv[3];            /* 1/d exactly: +-inf for a +-0 component */                      \
    real inv_far[3];        /* inv * (1 + 2 gamma(3)): conservative exit distances */          \
    int near[3], far[3];    /* per axis: index into a box's 6 reals (lo xyz, hi xyz) of the    \
                               plane entered first and last, from d's sign bit */             \
    real tnear, tfar;       /* the hit interval; tnear may be negative, tfar may be MAXV */    \
    int kx, ky, kz;         /* the core's triangle test set-up: do not change */              \
    real Sx, Sy, Sz;                                                                           \
} tr_ray_##S;                                                                                  \
                                                                                               \
/* The nearest hit so far. Arrives with t = tfar, prim = -1. */                               \
typedef struct {                                                                               \
    real t, u, v;           /* distance; surface parameters */                                \
    int32_t prim;           /* scene-wide primitive index, -1 = none */                       \
} tr_hit_##S;                                                                                  \
                                                                                               \
/* What an accelerator sees of a scene. */                                                     \
typedef struct tr_scene_view_##S {                                                             \
    int32_t nprims;              /* primitives 0 .. nprims - 1 */                              \
    const tr_box_##S *bounds;    /* per primitive; may hold inf or NaN (unbounded: a float32   \
                                    sphere at 1e300), see tr_bounded_S */                     \
    tr_box_##S world;            /* box of all bounds (may be infinite) */                     \
    /* Tests primitive i: updates *h and returns 1 for a hit in [r->tnear, h->t] strictly      \
     * nearer than h (ties keep the primitive tested first). */                               \
    int (*intersect)(const struct tr_scene_view_##S *s, int32_t i, const tr_ray_##S *r,        \
                     tr_hit_##S *h);                                                           \
    const void *core;            /* the core's scene, for intersect only */                    \
} tr_scene_view_##S;                                                                           \
                                                                                               \
/* An accelerator of one precision. The state made by build is read-only afterwards: the     \
 * queries run on several threads at once. */                                                  \
typedef struct {                                                                               \
    tr_status (*build)(const tr_scene_view_##S *s, const tr_params *p, void **state,           \
                       tr_build_stats *st, char *err);                                        \
    /* Closest hit of each of the n rays; hits[i] arrives with t = tfar, prim = -1. */         \
    void (*intersect)(const void *state, const tr_scene_view_##S *s, const tr_ray_##S *rays,   \
                      int n, tr_hit_##S *hits, tr_counters *c);                               \
    /* Any hit in [tnear, tfar]: blocked[i] = 1, else 0. */                                   \
    void (*occluded)(const void *state, const tr_scene_view_##S *s, const tr_ray_##S *rays,    \
                     int n, uint8_t *blocked, tr_counters *c);                                \
    void (*free)(void *state);                                                                 \
} tr_accel_table_##S;                                                                          \
                                                                                               \
/* Slab test: 1 and the entry distance if [r->tnear, tfar] overlaps the box. Handles +-0      \
 * direction components and origins on a slab plane (the core's box_hit). */                   \
static inline int tr_box_hit_##S(const tr_box_##S *b, const tr_ray_##S *r, real tfar,          \
                                 real *tentry) {                                               \
    const real *p = b->lo;                                                                     \
    real t0 = r->tnear, t1 = tfar;                                                             \
    for (int k = 0; k < 3; k++) {                                                              \
        const real tn = (p[r->near[k]] - r->o[k]) * r->inv[k];                                 \
        const real tf = (p[r->far[k]] - r->o[k]) * r->inv_far[k];                              \
        if (tn > t0) t0 = tn;                                                                  \
        if (tf < t1) t1 = tf;                                                                  \
    }                                                                                          \
    *tentry = t0;                                                                              \
    return t0 <= t1;                                                                           \
}                                                                                              \
/* Bounds a spatial structure can hold: finite, small enough that extents and midpoints do   \
 * not overflow (the core's cells_bounded). Test the others for every ray. */                  \
static inline int tr_bounded_##S(const tr_box_##S *b) {                                        \
    for (int k = 0; k < 3; k++)                                                                \
        if (!(fabs(b->lo[k]) <= MAXV / 8 && fabs(b->hi[k]) <= MAXV / 8 && b->lo[k] <= b->hi[k])) \
            return 0;                                                                          \
    return 1;                                                                                  \
}                                                                                              \
/* Slack of a ray parameter t in "the hit lies before this boundary" (cells_margin). */        \
static inline real tr_margin_##S(real t) { return 32 * EPS * fabs(t); }

TR_ACCEL_TYPES(float, f32, (FLT_EPSILON * 0.5f), FLT_MAX)
TR_ACCEL_TYPES(double, f64, (DBL_EPSILON * 0.5), DBL_MAX)

/* ---- a plugin: what a package's capsule points to -------------------------------------------
 * A package exposes `const tr_plugin *` in a PyCapsule named "tracer.accelerator" and names
 * it in the entry-point group "tracer.accelerators" (examples/accelerator-plugin/). */
typedef struct {
    int abi_version;          /* TR_ACCEL_ABI_VERSION the plugin was compiled with */
    int sizes[3];             /* sizeof tr_plugin, tr_counters, tr_ray_f64 as it was compiled:
                                 a stale copy of this header is caught even at the same version */
    tr_accel_info info;       /* name, doc, parameters, counters */
    tr_accel_table_f32 f32;   /* the float32 accelerator */
    tr_accel_table_f64 f64;   /* the float64 accelerator */
} tr_plugin;

#define TR_PLUGIN_CAPSULE "tracer.accelerator"
/* The first two members of every tr_plugin: { TR_PLUGIN_HEAD, { "name", "doc", params }, ... } */
#define TR_PLUGIN_HEAD TR_ACCEL_ABI_VERSION, \
    { (int)sizeof(tr_plugin), (int)sizeof(tr_counters), (int)sizeof(tr_ray_f64) }

#endif
