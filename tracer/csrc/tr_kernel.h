/* tr_kernel.h -- types and helpers of one precision. Included by tr_kernels.inc, which
 * tr_float.c and tr_double.c include with TR_PRECISION set to 32 or 64.
 *
 * Geometry and rays are stored in `real`; radiance is always accumulated in double.
 * Rays are normalised on entry (their length kept aside), so every kernel sees unit
 * directions and t in units of length; the query layer scales t back.
 */
#ifndef TR_KERNEL_H
#define TR_KERNEL_H

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <tgmath.h>

#include "tr_core.h"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#if TR_PRECISION == 32
typedef float real;
#define TR_SUF(name) name##_f32
#define REAL_EPS ((real)(FLT_EPSILON * 0.5f))   /* unit roundoff */
#define REAL_MAX FLT_MAX
#elif TR_PRECISION == 64
typedef double real;
#define TR_SUF(name) name##_f64
#define REAL_EPS ((real)(DBL_EPSILON * 0.5))
#define REAL_MAX DBL_MAX
#else
#error "TR_PRECISION must be 32 or 64"
#endif

/* Hot primitive tests must inline into the accelerators' loops. */
#if defined(__GNUC__)
#define TR_HOT static inline __attribute__((always_inline))
#else
#define TR_HOT static inline
#endif

/* Bound on the relative error of n floating-point operations (pbrt's gamma(n)). */
#define GAMMA(n) (((n) * REAL_EPS) / (1 - (n) * REAL_EPS))

typedef TR_SUF(tr_box) tr_box;   /* the public types (tracer/accel.h); box_hit reads it as real[6] */

typedef TR_SUF(tr_ray) tr_ray;     /* unit direction; fields in tracer/accel.h */

typedef TR_SUF(tr_hit) tr_hit;     /* the cheap hit record; shading data is built after */

/* Per-ray counters: tr_counters (tracer/accel.h); an accelerator names its extra ones in
 * tr_accel_info.counters (the octree: max_siblings). */

/* One geometry. A mesh's arrays are the Python scene's own (float64 vertices and normals,
 * int32 faces; read-only there, and kept alive by the scene capsule, binding.c): the C scene
 * of either precision holds no copy of them, and a triangle's vertices are rounded to `real`
 * where they are read (scene_triangle). */
typedef struct {
    int kind, smooth;
    int32_t prim0, nprims;     /* its primitives are prim0 .. prim0 + nprims - 1 */
    int32_t nverts;
    const double *verts;       /* meshes: (nverts, 3) float64, or NULL and */
    const float *verts32;      /* (nverts, 3) float32: the mesh as it was given */
    const int32_t *faces;      /* meshes: (nprims, 3) */
    const double *vnormals;    /* smooth meshes: (nverts, 3), or NULL */
    uint8_t *flat;             /* meshes: bit f set if triangle f is degenerate in `real`, or NULL */
    const real *data;          /* analytic shapes: their reals (sphere: c, r) */
} tr_geom;

typedef struct tr_scene {
    int32_t nprims, ngeoms;
    uint8_t *geom8;            /* per primitive: geometry id, in scenes of 2..256 geometries */
    int32_t *geom;             /* per primitive: geometry id, in scenes of more; both NULL in a
                                  scene of one geometry */
    real *data;                /* the analytic shapes' reals, one run per geometry */
    /* Per primitive, during builds only (tr_query.c's tr_accel_build makes them and frees them
     * after; NULL in queries and in the parallel `build_threads`, which call prim_bounds on
     * their threads): the boxes the accelerators are built from. */
    const tr_box *bounds;
    tr_box world;
    tr_geom *geoms;
} tr_scene;

/* The id of the geometry primitive i belongs to. A table, not a search over the geometries'
 * prim0: the search cost every primitive test of a scene of a few geometries about 45
 * instructions and mispredicted branches, which made a triangle's cost depend on the scene
 * (issue 13: six spheres' triangles cost 1.6x the paper scene's). One byte per primitive
 * where the ids fit in one. */
#define SCENE_GEOM8_MAX 256
static inline int32_t scene_geom_of(const tr_scene *s, int32_t i) {
    if (s->geom8) return s->geom8[i];
    return s->geom ? s->geom[i] : 0;
}

/* Vertices of triangle f of mesh g, rounded to `real`, into v[9] (v0, v1, v2). A triangle that
 * is degenerate in `real` reads as three copies of its first vertex (tr_scene.c). */
static inline void scene_triangle(const tr_geom *g, int32_t f, real v[9]) {
    const int32_t *F = g->faces + 3 * (int64_t)f;
    const int flat = g->flat && (g->flat[f >> 3] >> (f & 7) & 1);
    if (g->verts32) {                  /* float32 vertices: exact in either precision */
        for (int c = 0; c < 3; c++) {
            const float *p = g->verts32 + 3 * (int64_t)F[flat ? 0 : c];
            for (int k = 0; k < 3; k++) v[3 * c + k] = (real)p[k];
        }
        return;
    }
    for (int c = 0; c < 3; c++) {
        const double *p = g->verts + 3 * (int64_t)F[flat ? 0 : c];
#if TR_PRECISION == 32 && defined(__SSE2__)
        /* Packed conversions: the scalar cvtsd2ss merges into its destination register, a
         * false dependency that chained the nine conversions (brute force 1.6x slower). */
        const __m128 a = _mm_cvtpd_ps(_mm_loadu_pd(p)), b = _mm_cvtpd_ps(_mm_load_sd(p + 2));
        _mm_storel_pi((__m64 *)(v + 3 * c), a);
        _mm_store_ss(v + 3 * c + 2, b);
#else
        for (int k = 0; k < 3; k++) v[3 * c + k] = (real)p[k];
#endif
    }
}

/* Starts the load of vertex i of mesh g (its 12 or 24 bytes may span two cache lines). */
static inline void scene_prefetch_vertex(const tr_geom *g, int32_t i) {
#if defined(__GNUC__)
    const char *p = g->verts32 ? (const char *)(g->verts32 + 3 * (int64_t)i)
                               : (const char *)(g->verts + 3 * (int64_t)i);
    __builtin_prefetch(p);
    __builtin_prefetch(p + (g->verts32 ? 3 * sizeof(float) : 3 * sizeof(double)) - 1);
#endif
}

/* Bytes of mesh g's vertex array. */
static inline double scene_vertex_bytes(const tr_geom *g) {
    return (double)g->nverts * 3 * (g->verts32 ? sizeof(float) : sizeof(double));
}

/* The per-precision accelerator table. `info` must stay the first member. */
typedef struct {
    tr_accel_info info;
    tr_status (*build)(const tr_scene *s, const tr_params *p, void **state,
                       tr_build_stats *st, char *err);
    /* Closest hit of each ray; hits[i] arrives with t = rays[i].tfar, prim = -1. */
    void (*intersect)(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                      tr_hit *hits, tr_counters *c);
    /* Any hit in [tnear, tfar]: blocked[i] = 1. */
    void (*occluded)(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                     uint8_t *blocked, tr_counters *c);
    void (*free)(void *state);
    /* Optional (NULL: build): the build on nthreads threads, its result the same for any. */
    tr_status (*build_threads)(const tr_scene *s, const tr_params *p, int nthreads, void **state,
                               tr_build_stats *st, char *err);
} tr_accel;

/* ---- small vector helpers ------------------------------------------------------------------ */
static inline real dot3(const real a[3], const real b[3]) { return a[0]*b[0] + a[1]*b[1] + a[2]*b[2]; }
static inline void sub3(real r[3], const real a[3], const real b[3]) {
    r[0] = a[0] - b[0]; r[1] = a[1] - b[1]; r[2] = a[2] - b[2];
}
static inline void cross3(real r[3], const real a[3], const real b[3]) {
    r[0] = a[1]*b[2] - a[2]*b[1]; r[1] = a[2]*b[0] - a[0]*b[2]; r[2] = a[0]*b[1] - a[1]*b[0];
}
static inline real rmin(real a, real b) { return a < b ? a : b; }

/* Scale-first normalisation (issue 11.7): a vector is divided by a power of two near its
 * largest component before anything is squared or multiplied, which is exact (no rounding
 * unless a component underflows) and keeps |v|^2 and cross products from overflowing or
 * underflowing at any finite scale. */
static inline real max_abs3(const real v[3]) {
    const real a = fabs(v[0]), b = fabs(v[1]), c = fabs(v[2]);
    return a > b ? (a > c ? a : c) : (b > c ? b : c);
}
/* ldexp(x, e) and ilogb(x), inline where the operands allow: the libm calls, seven for every
 * shaded triangle (triangle_aspect), were 5 % of a render's instructions. x * 2^e is a
 * multiplication by 2^e built from its bits when 2^e is a normal `real`: IEEE multiplication
 * rounds correctly, as ldexp does, so the result is ldexp's (subnormal or not). The exponent
 * of a normal x is read from its bits. Otherwise, the libm calls. */
#if TR_PRECISION == 32
typedef uint32_t real_bits;
#define REAL_MANT_BITS 23
#define REAL_EXP_BIAS 127
#else
typedef uint64_t real_bits;
#define REAL_MANT_BITS 52
#define REAL_EXP_BIAS 1023
#endif
static inline real pow2_scale(real x, int e) {
    if (e <= -REAL_EXP_BIAS || e > REAL_EXP_BIAS) return ldexp(x, e);
    const real_bits b = (real_bits)(e + REAL_EXP_BIAS) << REAL_MANT_BITS;
    real p;
    memcpy(&p, &b, sizeof p);
    return x * p;
}
static inline int pow2_exponent(real x) {
    real_bits b;
    memcpy(&b, &x, sizeof b);
    const int field = (int)(b >> REAL_MANT_BITS) & (2 * REAL_EXP_BIAS + 1);
    return field > 0 && field <= 2 * REAL_EXP_BIAS ? field - REAL_EXP_BIAS : ilogb(x);
}
/* nextafter(x, to), inline where x is finite, non-zero and below the largest finite number in
 * magnitude and `to` is another number: then the result is x's neighbouring bit pattern on
 * the side of `to`. Otherwise (zero, the largest number, inf, NaN) the libm call.
 * real_nextafter for `real`, float_nextafter for floats (the BVH's boxes). */
#define NEXT_BITS(x, to, bits_t) do {                                   \
        bits_t b_;                                                      \
        memcpy(&b_, &(x), sizeof b_);                                   \
        b_ = ((x) > 0) == ((to) > (x)) ? b_ + 1 : b_ - 1;               \
        memcpy(&(x), &b_, sizeof b_);                                   \
    } while (0)
static inline float float_nextafter(float x, float to) {
    if (!(x != 0 && fabsf(x) < FLT_MAX && to != x && to == to)) return nextafterf(x, to);
    NEXT_BITS(x, to, uint32_t);
    return x;
}
static inline real real_nextafter(real x, real to) {
    if (!(x != 0 && fabs(x) < REAL_MAX && to != x && to == to)) return nextafter(x, to);
    NEXT_BITS(x, to, real_bits);
    return x;
}
/* v * 2^-e, with 2^e within a factor 2 of max |v_k| (0 for a zero or non-finite vector). */
static inline int scale_pow2(real v[3]) {
    const real m = max_abs3(v);
    if (!(m > 0 && m <= REAL_MAX)) return 0;
    const int e = pow2_exponent(m);
    for (int k = 0; k < 3; k++) v[k] = pow2_scale(v[k], -e);
    return e;
}
/* Scales v by a power of two only if its largest component lies outside [2^-60, 2^60], where
 * squares and products of two such vectors could overflow or underflow; ordinary vectors
 * are left alone (bit for bit the old results), at the cost of one comparison. */
static inline int tame3(real v[3]) {
    const real m = max_abs3(v);
    return m >= (real)0x1p-60 && m <= (real)0x1p60 ? 0 : scale_pow2(v);
}
/* |v| without overflow or underflow in the squares. */
static inline real length3(const real v[3]) {
    real w[3] = { v[0], v[1], v[2] };
    const int e = tame3(w);
    const real len = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    return e ? pow2_scale(len, e) : len;
}
/* v / |v| for any finite v (a zero vector stays zero). */
static inline void normalize3(real v[3]) {
    tame3(v);
    const real len = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (len > 0) { v[0] /= len; v[1] /= len; v[2] /= len; }
}
static inline real rmax(real a, real b) { return a > b ? a : b; }

static inline void box_empty(tr_box *b) {
    for (int k = 0; k < 3; k++) { b->lo[k] = REAL_MAX; b->hi[k] = -REAL_MAX; }
}
static inline void box_grow(tr_box *b, const tr_box *o) {
    for (int k = 0; k < 3; k++) { b->lo[k] = rmin(b->lo[k], o->lo[k]); b->hi[k] = rmax(b->hi[k], o->hi[k]); }
}
static inline void box_grow_point(tr_box *b, const real p[3]) {
    for (int k = 0; k < 3; k++) { b->lo[k] = rmin(b->lo[k], p[k]); b->hi[k] = rmax(b->hi[k], p[k]); }
}
static inline real box_area(const tr_box *b) {
    real e0 = b->hi[0] - b->lo[0], e1 = b->hi[1] - b->lo[1], e2 = b->hi[2] - b->lo[2];
    if (e0 < 0 || e1 < 0 || e2 < 0) return 0;
    return 2 * (e0*e1 + e1*e2 + e2*e0);
}

/* Slab test (Kay & Kajiya; Williams et al. 2005, as pbrt-v3's Bounds3::IntersectP). Returns 1
 * and the entry distance if the ray's [tnear, tfar] overlaps the box. The near and far planes
 * are chosen by the direction's sign bit, so -0.0 works. A zero direction component gives
 * inv = +-inf; if the origin lies exactly on that slab's plane the product is 0 * inf = NaN,
 * and the comparisons below ignore NaN, which treats the ray (which runs inside the plane) as
 * inside the slab, as the primitive tests do. Exit distances use inv_far = inv (1 + 2 gamma(3))
 * (pbrt-v3's bound; Embree scales rdir the same way), which covers the four roundings of
 * (far - o) * inv_far, so rounding never culls a box the ray touches. */
static inline int box_hit(const tr_box *b, const tr_ray *r, real tfar, real *tentry) {
    const real *p = b->lo;                 /* lo[3] then hi[3] */
    real t0 = r->tnear, t1 = tfar;
    for (int k = 0; k < 3; k++) {
        const real tn = (p[r->near[k]] - r->o[k]) * r->inv[k];
        const real tf = (p[r->far[k]] - r->o[k]) * r->inv_far[k];
        if (tn > t0) t0 = tn;      /* false for NaN: ignored */
        if (tf < t1) t1 = tf;
    }
    *tentry = t0;
    return t0 <= t1;
}

/* Per-ray set-up of the slab-test fields from the (unit) direction. */
static inline void ray_slab_setup(tr_ray *r) {
    for (int k = 0; k < 3; k++) {
        r->inv[k] = 1 / r->d[k];
        r->inv_far[k] = r->inv[k] * (1 + 2 * GAMMA(3));
        const int neg = signbit(r->d[k]) != 0;
        r->near[k] = neg ? 3 + k : k;
        r->far[k] = neg ? k : 3 + k;
    }
}

/* Accept a candidate distance into a hit record: inside [tnear, current t], and strictly
 * nearer than a hit already found (so ties keep the first primitive tested). */
static inline int hit_accept(const tr_hit *h, const tr_ray *r, real t) {
    return t >= r->tnear && (t < h->t || (t == h->t && h->prim < 0));
}

#endif
