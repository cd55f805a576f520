/* tr_simd.h -- four lanes of `real` at once, for the BVH's wide nodes and the triangle groups
 * of its leaves. With SSE2 (every x86-64) one register of 4 floats, or two of 2 doubles;
 * elsewhere a loop the compiler may vectorise. Every operation rounds exactly as the scalar
 * one (the build has -ffp-contract=off), so a lane computes bit for bit what the scalar code
 * computes. Comparisons return a mask of 4 bits, lane i in bit i.
 *
 * max(a, b) and min(a, b) are a > b ? a : b and a < b ? a : b lane by lane: SSE's maxps and
 * minps return the second operand when either is NaN, so max(tn, t0) ignores a NaN tn, the
 * rule of box_hit (tr_kernel.h). */
#ifndef TR_SIMD_H
#define TR_SIMD_H

#if defined(__SSE2__) && !defined(TR_NO_SIMD)   /* -DTR_NO_SIMD: the portable loop, for tests */
#include <emmintrin.h>
#if TR_PRECISION == 32
typedef __m128 v4;
static inline v4 v4_load(const real *p) { return _mm_loadu_ps(p); }
static inline v4 v4_set1(real x) { return _mm_set1_ps(x); }
static inline void v4_store(real *p, v4 a) { _mm_storeu_ps(p, a); }
static inline v4 v4_add(v4 a, v4 b) { return _mm_add_ps(a, b); }
static inline v4 v4_sub(v4 a, v4 b) { return _mm_sub_ps(a, b); }
static inline v4 v4_mul(v4 a, v4 b) { return _mm_mul_ps(a, b); }
static inline v4 v4_div(v4 a, v4 b) { return _mm_div_ps(a, b); }
static inline v4 v4_max(v4 a, v4 b) { return _mm_max_ps(a, b); }
static inline v4 v4_min(v4 a, v4 b) { return _mm_min_ps(a, b); }
static inline int v4_lt(v4 a, v4 b) { return _mm_movemask_ps(_mm_cmplt_ps(a, b)); }
static inline int v4_le(v4 a, v4 b) { return _mm_movemask_ps(_mm_cmple_ps(a, b)); }
static inline int v4_eq(v4 a, v4 b) { return _mm_movemask_ps(_mm_cmpeq_ps(a, b)); }
#else
typedef struct { __m128d lo, hi; } v4;
#define V4_PD(op, a, b) ((v4){ op((a).lo, (b).lo), op((a).hi, (b).hi) })
#define V4_PD_MASK(op, a, b) (_mm_movemask_pd(op((a).lo, (b).lo)) | _mm_movemask_pd(op((a).hi, (b).hi)) << 2)
static inline v4 v4_load(const real *p) { return (v4){ _mm_loadu_pd(p), _mm_loadu_pd(p + 2) }; }
static inline v4 v4_set1(real x) { return (v4){ _mm_set1_pd(x), _mm_set1_pd(x) }; }
static inline void v4_store(real *p, v4 a) { _mm_storeu_pd(p, a.lo); _mm_storeu_pd(p + 2, a.hi); }
static inline v4 v4_add(v4 a, v4 b) { return V4_PD(_mm_add_pd, a, b); }
static inline v4 v4_sub(v4 a, v4 b) { return V4_PD(_mm_sub_pd, a, b); }
static inline v4 v4_mul(v4 a, v4 b) { return V4_PD(_mm_mul_pd, a, b); }
static inline v4 v4_div(v4 a, v4 b) { return V4_PD(_mm_div_pd, a, b); }
static inline v4 v4_max(v4 a, v4 b) { return V4_PD(_mm_max_pd, a, b); }
static inline v4 v4_min(v4 a, v4 b) { return V4_PD(_mm_min_pd, a, b); }
static inline int v4_lt(v4 a, v4 b) { return V4_PD_MASK(_mm_cmplt_pd, a, b); }
static inline int v4_le(v4 a, v4 b) { return V4_PD_MASK(_mm_cmple_pd, a, b); }
static inline int v4_eq(v4 a, v4 b) { return V4_PD_MASK(_mm_cmpeq_pd, a, b); }
#endif
#else
typedef struct { real x[4]; } v4;
#define V4_LANES(expr) do { for (int i_ = 0; i_ < 4; i_++) { expr; } } while (0)
static inline v4 v4_load(const real *p) { v4 r; V4_LANES(r.x[i_] = p[i_]); return r; }
static inline v4 v4_set1(real x) { v4 r; V4_LANES(r.x[i_] = x); return r; }
static inline void v4_store(real *p, v4 a) { V4_LANES(p[i_] = a.x[i_]); }
static inline v4 v4_add(v4 a, v4 b) { V4_LANES(a.x[i_] += b.x[i_]); return a; }
static inline v4 v4_sub(v4 a, v4 b) { V4_LANES(a.x[i_] -= b.x[i_]); return a; }
static inline v4 v4_mul(v4 a, v4 b) { V4_LANES(a.x[i_] *= b.x[i_]); return a; }
static inline v4 v4_div(v4 a, v4 b) { V4_LANES(a.x[i_] /= b.x[i_]); return a; }
static inline v4 v4_max(v4 a, v4 b) { V4_LANES(a.x[i_] = a.x[i_] > b.x[i_] ? a.x[i_] : b.x[i_]); return a; }
static inline v4 v4_min(v4 a, v4 b) { V4_LANES(a.x[i_] = a.x[i_] < b.x[i_] ? a.x[i_] : b.x[i_]); return a; }
static inline int v4_lt(v4 a, v4 b) { int m = 0; V4_LANES(m |= (a.x[i_] < b.x[i_]) << i_); return m; }
static inline int v4_le(v4 a, v4 b) { int m = 0; V4_LANES(m |= (a.x[i_] <= b.x[i_]) << i_); return m; }
static inline int v4_eq(v4 a, v4 b) { int m = 0; V4_LANES(m |= (a.x[i_] == b.x[i_]) << i_); return m; }
#endif

#if defined(__GNUC__)
#define lowest_lane(m) __builtin_ctz(m)
#else
static inline int lowest_lane(int m) { int i = 0; while (!(m >> i & 1)) i++; return i; }
#endif

#endif
