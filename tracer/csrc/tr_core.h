/* tr_core.h -- the precision-independent interface of the C core.
 *
 * The kernels (scene, primitives, accelerators, queries, renderer) are written once in terms
 * of a `real` type and compiled twice: tr_float.c (real = float, names end in _f32) and
 * tr_double.c (real = double, names end in _f64). This header declares what both share and
 * what the one binding file (binding.c) calls. Nothing here touches the CPython API.
 */
#ifndef TR_CORE_H
#define TR_CORE_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "tracer/accel.h"   /* status codes, parameters, statistics, counters, the public types */

/* ---- geometry kinds and materials (same codes as tracer/scene.py, tracer/materials.py) -- */
enum { TR_GEOM_MESH = 0, TR_GEOM_SPHERE = 1,
       TR_GEOM_SUPERELLIPSOID = 2, TR_GEOM_CONOID = 3, TR_GEOM_CYLINDROID = 4,  /* tracer/shapes.py */
       TR_GEOM_KINDS };
enum { TR_MAT_DIFFUSE = 0, TR_MAT_MIRROR = 1, TR_MAT_GLASS = 2 };

/* ---- instruction sets of the BVH's query kernels (tr_isa.c, tr_simd.h) ------------------- */
#define TR_ISA_PORTABLE 0
#define TR_ISA_SSE 1
#define TR_ISA_AVX2 2
#define TR_ISA_AVX512 3
#define TR_ISA_COUNT 4
const char *tr_isa_name(int isa);        /* "portable", "sse", "avx2", "avx512" */
int tr_isa_supported(int isa);           /* compiled in, and this CPU (and OS) runs it */
/* The set a new build uses: the one named by the environment variable TR_ISA if it is set, else
 * the widest supported. An unknown or unsupported TR_ISA: -1, with a message in err. */
int tr_isa_select(char *err);
/* 1 on an AMD CPU, whose L3 cache is fast enough that the BVH's interleaved traversal pays only
 * on trees beyond it (accel_bvh.c, BVH_INTERLEAVE_BYTES). */
int tr_cpu_is_amd(void);

#define TR_GEOM_PARAMS 32   /* analytic-shape parameters per geometry */

/* One geometry as the binding hands it over (owned by Python). */
typedef struct {
    int kind;                 /* TR_GEOM_* */
    int smooth;               /* meshes: interpolate vnormals */
    int64_t nverts, nfaces;
    const double *verts;      /* (nverts, 3) float64, or NULL and: */
    const float *verts32;     /* (nverts, 3) float32 (a mesh given in float32) */
    const int32_t *faces;     /* (nfaces, 3), indices checked by the caller */
    const double *vnormals;   /* (nverts, 3) or NULL */
    int nparams;
    double params[TR_GEOM_PARAMS]; /* sphere: cx, cy, cz, r */
} tr_geom_desc;

typedef struct {
    int ngeoms;
    const tr_geom_desc *geoms;
} tr_scene_desc;

/* ---- the registry (tr_params.c) -------------------------------------------------------------
 * Every accelerator by name: the built-ins (tr_registry.c, the same list for both precisions),
 * plugins (a tr_plugin from another package, tracer/accel.h) and Python-built trees
 * (tr.register_accelerator; the core traverses their trees with accel_tree.c). Entries are only
 * ever added (never removed or moved), with the GIL held. */
typedef enum { TR_ACCEL_BUILTIN, TR_ACCEL_PLUGIN, TR_ACCEL_PYTHON } tr_accel_kind;
#define TR_MAX_ACCELS 64
#define TR_ORIGINLEN 160
typedef struct {
    const tr_accel_info *info;
    int nparams;               /* counted up to TR_PARAM_END */
    tr_accel_kind kind;
    const void *impl[2];       /* BUILTIN: the f32 and f64 tables; PLUGIN: the tr_plugin in [0] */
    char origin[TR_ORIGINLEN]; /* "built-in", "package NAME", "Python" */
} tr_accel_entry;

extern const tr_accel_info *const tr_accels_f32[];   /* tr_registry.c, NULL-terminated */
extern const tr_accel_info *const tr_accels_f64[];
int tr_accel_count(void);
const tr_accel_entry *tr_accel_at(int index);
int tr_accel_index(const char *name);               /* -1 if unknown */
/* Checks one table (name, doc, parameters ended by TR_PARAM_END within TR_MAX_PARAMS, unique
 * parameter names, defaults in range) and counts its parameters. */
tr_status tr_accel_info_check(const tr_accel_info *info, int *nparams, char *err);
/* Checks the built-in lists of both precisions (each table, the same names in the same order,
 * no name twice, none already registered); tr_registry_init runs it on tr_accels_f32/f64. */
tr_status tr_registry_check_lists(const tr_accel_info *const *f32, const tr_accel_info *const *f64,
                                  char *err);
tr_status tr_registry_init(char *err);
/* Adds one accelerator (checked, and refused if its name is taken). */
tr_status tr_registry_add(const tr_accel_info *info, tr_accel_kind kind, const void *impl32,
                          const void *impl64, const char *origin, char *err);
/* Defaults of an accelerator's parameters into `p` (p->info = info). */
void tr_params_default(const tr_accel_info *info, tr_params *p);
/* Checks one value for parameter `name`; a string for CHOICE, a number otherwise.
 * On error fills err with a message that lists what is valid. */
tr_status tr_param_set(const tr_accel_info *info, tr_params *p, const char *name,
                       const char *svalue, double dvalue, int is_string, char *err);

/* ---- ray batches ---------------------------------------------------------------------------- */
typedef struct {
    int64_t n;
    const double *o, *d;          /* (n, 3) */
    const double *tnear, *tfar;   /* (n,) */
} tr_rays_in;

typedef struct {
    double *t; int32_t *geom_id, *prim_id; double *u, *v, *ng;   /* ng (n, 3) */
    int64_t *nodes, *cells, *prims;   /* per-ray counters, or NULL */
    int64_t *extra;                   /* (n, TR_MAX_EXTRA_COUNTERS), or NULL (with the counters) */
} tr_hits_out;

/* ---- a tree built outside the core (accel_tree.c; tracer/registry.py's tr.Tree) ------------- */
typedef struct {
    int64_t nnodes, nrefs;
    const double *lo, *hi;          /* (nnodes, 3) node boxes */
    const int64_t *first, *count;   /* (nnodes,) */
    const int64_t *prims;           /* (nrefs,) primitive indices */
} tr_tree_desc;

/* ---- rendering -------------------------------------------------------------------------------- */
typedef struct {
    double origin[3], forward[3], right[3], up[3];
    double tan_half_fov;
    int width, height, spp_side, max_depth;
    int row0, row1;                    /* render rows [row0, row1) */
    double min_weight;                 /* adaptive depth control (tr_render.c) */
    int nmaterials; const double *materials;   /* per geometry: code, r, g, b, ior */
    int nlights; const double *lights;         /* px, py, pz, Ir, Ig, Ib */
} tr_render_desc;

#define TR_MAX_DEPTH 1000   /* most specular bounces: each is a stack frame of tr_render.c's trace */

typedef struct {
    int64_t primary, shadow, reflected, refracted, pruned;
    int64_t nodes, cells, prims;
} tr_render_stats;

/* ---- interruption (tr_threads.c) ------------------------------------------------------------
 * A query or render given a tr_interrupt with a poll function runs its work on worker threads
 * while the calling thread waits and calls poll(ctx) every TR_POLL_MS milliseconds. A nonzero
 * answer sets `cancel`; the workers stop at their next check (every chunk of work, and in the
 * renderer every ray) and the call returns TR_CANCELLED. A call whose work is a single chunk of
 * queries runs on the calling thread, unpolled. */
#define TR_POLL_MS 20
typedef struct {
    int (*poll)(void *ctx);
    void *ctx;
    atomic_int cancel;
} tr_interrupt;

/* ---- the per-precision entry points ------------------------------------------------------- */
#define TR_DECLARE_API(S)                                                                     \
    tr_status tr_scene_new_##S(const tr_scene_desc *desc, int nthreads, void **out, char *err); \
    void tr_scene_free_##S(void *scene);                                                     \
    void tr_scene_bounds_##S(const void *scene, double lo[3], double hi[3]);                 \
    int64_t tr_scene_nprims_##S(const void *scene);                                           \
    void tr_scene_prim_bounds_##S(const void *scene, double *out);                           \
    /* nthreads: the build's threads, for an accelerator that builds on several (the BVH). */ \
    tr_status tr_accel_build_##S(const void *scene, int index, const tr_params *p,           \
                                 int nthreads, void **out, tr_build_stats *st, char *err);    \
    /* Checks and takes a tree built outside the core (a bad one: TR_ERR_VALUE naming the node). */ \
    tr_status tr_tree_build_##S(const void *scene, const tr_tree_desc *t, void **out,        \
                                tr_build_stats *st, char *err);                               \
    void tr_accel_free_##S(void *accel);                                                      \
    tr_status tr_intersect_##S(const void *scene, const void *accel, const tr_rays_in *in,  \
                               tr_hits_out *out, int nthreads, tr_interrupt *intr);          \
    tr_status tr_occluded_##S(const void *scene, const void *accel, const tr_rays_in *in,   \
                              uint8_t *blocked, int nthreads, tr_interrupt *intr);           \
    tr_status tr_spawn_##S(const void *scene, const void *accel, const tr_rays_in *in,       \
                           const double *w, double *spawn, int nthreads, tr_interrupt *intr);\
    tr_status tr_render_##S(const void *scene, const void *accel, const tr_render_desc *rd, \
                            float *image, tr_render_stats *st, int nthreads, char *err,     \
                            tr_interrupt *intr);
TR_DECLARE_API(f32)
TR_DECLARE_API(f64)

/* ---- thread pool (tr_threads.c) ------------------------------------------------------------
 * Runs fn over [0, n) in chunks of `grain` items on `nthreads` threads. Chunks are handed out
 * dynamically, but every item's result depends only on the item, so the output never depends
 * on the thread count. `tid` (0..nthreads-1) indexes per-thread scratch (e.g. counters).
 * stack: 0, and the caller works too, beside workers with stacks of 16 MiB; or the stack size
 * in bytes the work needs, and it runs on threads created with that stack while the caller
 * waits (and polls: a chunk of such work may never end). intr: NULL, or see above.
 * Returns TR_OK, TR_CANCELLED, or TR_ERR_NOMEM if no worker thread could be started.
 * tr_stack_left: the bytes of stack left to the calling thread (0 if not known). */
#define TR_WORKER_STACK ((size_t)16 << 20)   /* the renderer asks for 1 MiB + 4 KiB a bounce: 5 MiB */
typedef void (*tr_range_fn)(void *ctx, int64_t begin, int64_t end, int tid);
tr_status tr_parallel_for(int64_t n, int64_t grain, int nthreads, size_t stack, tr_range_fn fn,
                          void *ctx, tr_interrupt *intr);
size_t tr_stack_left(void);

#endif
