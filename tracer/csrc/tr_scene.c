#if defined(__GLIBC__)
#include <malloc.h>           /* malloc_trim */
#endif

/* tr_scene.c -- the C scene of one precision, made once from the float64 description.
 *
 * Meshes are not copied: the scene points at the description's vertex, face and normal arrays
 * (the Python scene's, read-only and kept alive by the capsule) and rounds a triangle's
 * vertices to `real` where it is read (scene_triangle, tr_kernel.h). What it owns per
 * triangle is one bit (is the triangle degenerate in `real`), and in scenes of more than one
 * geometry its geometry id (1 byte up to SCENE_GEOM8_MAX geometries, 4 beyond). Analytic
 * shapes keep their reals in `data`. */

void TR_SUF(tr_scene_free)(void *ptr) {
    tr_scene *s = ptr;
    if (!s) return;
    if (s->geoms)
        for (int g = 0; g < s->ngeoms; g++) free(s->geoms[g].flat);
    free(s->geoms); free(s->geom8); free(s->geom); free(s->data);
    free(s);
}

static int64_t geom_nprims(const tr_geom_desc *g) {
    return g->kind == TR_GEOM_MESH ? g->nfaces : 1;
}

/* The scene's one pass over its primitives, on the threads: marks the mesh triangles whose
 * edges are exactly parallel in `real` (triangle_degenerate: they read as a point, which the
 * watertight test never reports, issue 11.19) and bounds the primitives (after the mark: a
 * marked triangle's box is its point). A task is a range of primitives that starts a mesh's
 * range or lies SCENE_CHUNK faces (a multiple of 8) into it, so that no byte of a mesh's bit
 * array is written by two tasks. */
#define SCENE_CHUNK 65536
typedef struct { int32_t p0, p1; } scene_task;
typedef struct { tr_scene *s; const scene_task *tasks; tr_box *boxes; } scene_pass;

static void scene_pass_range(void *ctx, int64_t t0, int64_t t1, int tid) {
    scene_pass *P = ctx;
    tr_scene *s = P->s;
    for (int64_t t = t0; t < t1; t++) {
        tr_box w;
        box_empty(&w);
        for (int32_t i = P->tasks[t].p0; i < P->tasks[t].p1; i++) {
            tr_geom *G = &s->geoms[scene_geom_of(s, i)];
            if (G->kind == TR_GEOM_MESH) {
                const int32_t f = i - G->prim0;
                real v[9];
                scene_triangle(G, f, v);
                if (triangle_degenerate(v)) G->flat[f >> 3] |= (uint8_t)(1 << (f & 7));
            }
            tr_box b;
            prim_bounds(s, i, &b);
            box_grow(&w, &b);
        }
        P->boxes[t] = w;
    }
}

/* The tasks of scene_pass_range, into *tasks (malloc'd); returns their count, -1 if out of
 * memory. Consecutive analytic shapes share tasks of up to SCENE_CHUNK. */
static int64_t scene_tasks(const tr_scene *s, scene_task **tasks) {
    int64_t n = 0, cap = 0;
    *tasks = NULL;
    for (int g = 0; g < s->ngeoms; g++) {
        const tr_geom *G = &s->geoms[g];
        for (int32_t f = 0; f < G->nprims; f += SCENE_CHUNK) {
            const int32_t p0 = G->prim0 + f, p1 = G->prim0 + (G->nprims - f < SCENE_CHUNK ? G->nprims : f + SCENE_CHUNK);
            const int join = n > 0 && G->kind != TR_GEOM_MESH && s->geoms[scene_geom_of(s, (*tasks)[n - 1].p0)].kind != TR_GEOM_MESH
                             && (*tasks)[n - 1].p1 == p0 && p1 - (*tasks)[n - 1].p0 <= SCENE_CHUNK;
            if (join) { (*tasks)[n - 1].p1 = p1; continue; }
            if (n == cap) {
                cap = cap ? 2 * cap : 64;
                scene_task *grown = realloc(*tasks, (size_t)cap * sizeof **tasks);
                if (!grown) { free(*tasks); *tasks = NULL; return -1; }
                *tasks = grown;
            }
            (*tasks)[n++] = (scene_task){ p0, p1 };
        }
    }
    return n;
}

/* Bytes of a mesh's bit array (one bit a triangle). */
static size_t mesh_flat_bytes(const tr_geom *G) { return ((size_t)G->nprims + 7) / 8; }

/* A mesh's bit array is kept only if some triangle is marked. */
static void mesh_drop_unmarked(tr_geom *G) {
    const size_t bytes = mesh_flat_bytes(G);
    for (size_t k = 0; k < bytes; k++)
        if (G->flat[k]) return;
    free(G->flat);
    G->flat = NULL;
}

tr_status TR_SUF(tr_scene_new)(const tr_scene_desc *desc, int nthreads, void **out, char *err) {
    *out = NULL;
    int64_t nprims = 0, nreals = 0;
    for (int g = 0; g < desc->ngeoms; g++) {
        const tr_geom_desc *gd = &desc->geoms[g];
        if (gd->kind < 0 || gd->kind >= TR_GEOM_KINDS) {
            snprintf(err, TR_ERRLEN, "geometry %d: unknown kind %d", g, gd->kind);
            return TR_ERR_VALUE;
        }
        nprims += geom_nprims(gd);
        if (gd->kind != TR_GEOM_MESH) nreals += prim_kind_nreals(gd->kind);
    }
    if (nprims > INT32_MAX - 1) {
        snprintf(err, TR_ERRLEN, "too many primitives (%lld)", (long long)nprims);
        return TR_ERR_VALUE;
    }
    tr_scene *s = calloc(1, sizeof *s);
    if (!s) return TR_ERR_NOMEM;
    s->nprims = (int32_t)nprims;
    s->ngeoms = desc->ngeoms;
    s->geoms = calloc(desc->ngeoms > 0 ? (size_t)desc->ngeoms : 1, sizeof *s->geoms);
    const size_t np = nprims ? (size_t)nprims : 1;
    if (desc->ngeoms > SCENE_GEOM8_MAX) {
        if (!(s->geom = malloc(np * sizeof *s->geom))) goto nomem;
    } else if (desc->ngeoms > 1 && !(s->geom8 = malloc(np))) goto nomem;
    s->data = malloc((nreals ? nreals : 1) * sizeof *s->data);
    if (!s->geoms || !s->data) goto nomem;

    int64_t prim = 0, off = 0;
    for (int g = 0; g < desc->ngeoms; g++) {
        const tr_geom_desc *gd = &desc->geoms[g];
        tr_geom *G = &s->geoms[g];
        G->kind = gd->kind;
        G->smooth = gd->smooth;
        G->prim0 = (int32_t)prim;
        G->nprims = (int32_t)geom_nprims(gd);
        for (int32_t i = 0; i < G->nprims; i++, prim++)
            if (s->geom8) s->geom8[prim] = (uint8_t)g;
            else if (s->geom) s->geom[prim] = g;
        if (gd->kind == TR_GEOM_MESH) {
            G->nverts = (int32_t)gd->nverts;
            G->verts = gd->verts;
            G->verts32 = gd->verts32;
            G->faces = gd->faces;
            G->vnormals = gd->smooth ? gd->vnormals : NULL;
            if (!(G->flat = calloc(mesh_flat_bytes(G) + 1, 1))) goto nomem;   /* + 1: never 0 */
        } else {
            real *p = s->data + off;
            for (int64_t k = 0; k < prim_kind_nreals(gd->kind); k++) s->data[off++] = (real)gd->params[k];
            G->data = p;
        }
    }
    scene_task *tasks;
    const int64_t ntasks = scene_tasks(s, &tasks);
    tr_box *boxes = ntasks > 0 ? malloc((size_t)ntasks * sizeof *boxes) : NULL;
    if (ntasks < 0 || (ntasks > 0 && !boxes)) { free(tasks); free(boxes); goto nomem; }
    scene_pass P = { s, tasks, boxes };
    tr_parallel_for(ntasks, 1, nthreads, 0, scene_pass_range, &P, NULL);
    box_empty(&s->world);
    for (int64_t k = 0; k < ntasks; k++) box_grow(&s->world, &boxes[k]);
    free(tasks); free(boxes);
    for (int g = 0; g < s->ngeoms; g++)
        if (s->geoms[g].flat) mesh_drop_unmarked(&s->geoms[g]);
    *out = s;
    return TR_OK;
nomem:
    TR_SUF(tr_scene_free)(s);
    return TR_ERR_NOMEM;
}

/* Each primitive's box, for a build: (nprims) boxes that scene_free_bounds frees, or NULL. */
static tr_box *scene_new_bounds(const tr_scene *s) {
    tr_box *b = malloc((s->nprims ? s->nprims : 1) * sizeof *b);
    if (b)
        for (int32_t i = 0; i < s->nprims; i++) prim_bounds(s, i, &b[i]);
    return b;
}

/* Frees them, and hands the freed pages back to the system: glibc serves a block below its
 * (adaptive, up to 32 MiB) mmap threshold from the heap, where, freed under the structure
 * just built, it would stay resident. */
static void scene_free_bounds(const tr_scene *s, tr_box *b) {
    free(b);
#if defined(__GLIBC__)
    if ((size_t)s->nprims * sizeof *b >= ((size_t)1 << 20)) malloc_trim(0);
#endif
}

void TR_SUF(tr_scene_bounds)(const void *ptr, double lo[3], double hi[3]) {
    const tr_scene *s = ptr;
    for (int k = 0; k < 3; k++) {
        lo[k] = s->nprims ? s->world.lo[k] : 0;
        hi[k] = s->nprims ? s->world.hi[k] : 0;
    }
}

int64_t TR_SUF(tr_scene_nprims)(const void *ptr) { return ((const tr_scene *)ptr)->nprims; }

/* Each primitive's lo and hi as the accelerators see them, in double: out is (nprims, 2, 3). */
void TR_SUF(tr_scene_prim_bounds)(const void *ptr, double *out) {
    const tr_scene *s = ptr;
    for (int32_t i = 0; i < s->nprims; i++) {
        tr_box b;
        prim_bounds(s, i, &b);
        for (int k = 0; k < 3; k++) {
            out[6 * (int64_t)i + k] = b.lo[k];
            out[6 * (int64_t)i + 3 + k] = b.hi[k];
        }
    }
}
