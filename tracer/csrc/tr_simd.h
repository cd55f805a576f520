/* tr_simd.h -- lanes of `real`, for the BVH's wide nodes and the triangle groups of its leaves,
 * on four instruction sets that the BVH chooses between at run time (tr_isa.c, TR_ISA):
 *
 *   portable  4 lanes, a loop the compiler may vectorise (any CPU)          names p4_*
 *   sse       4 lanes: one __m128, or two __m128d (every x86-64)            names s4_*
 *   avx2      8 lanes: one __m256, or two __m256d                           names a8_*
 *   avx512    8 lanes: one __m256 (compares into mask registers, AVX-512VL),
 *             or one __m512d                                                names x8_*
 *
 * The AVX2 and AVX-512 helpers are compiled for their instruction set by `#pragma GCC target`
 * (the rest of the core stays baseline x86-64), so only code that runs after the CPUID check
 * uses them. Every operation rounds exactly as the scalar one (the build has -ffp-contract=off
 * and no FMA is used), so a lane computes bit for bit what the scalar code computes, on every
 * path. Comparisons return a mask of the lanes, lane i in bit i; abs clears the sign bits.
 * loadf loads floats into the lanes (exactly: every float is a double), for the BVH's float
 * node boxes in float64.
 *
 * max(a, b) and min(a, b) are a > b ? a : b and a < b ? a : b lane by lane: maxps and minps
 * (every width) return the second operand when either is NaN, so max(tn, t0) ignores a NaN
 * tn, the rule of box_hit (tr_kernel.h).
 *
 * tr_lanes.h maps the generic names (vl, vl_add, VL_W, ...) to one of these sets; the BVH's
 * query kernel (accel_bvh_lanes.inc) is written once in the generic names and included once
 * per set. Without x86-64 and GCC or Clang, or with -DTR_NO_SIMD, only `portable` exists. */
#ifndef TR_SIMD_H
#define TR_SIMD_H

#if defined(__x86_64__) && defined(__GNUC__) && !defined(TR_NO_SIMD)
#define TR_HAVE_X86 1
#else
#define TR_HAVE_X86 0
#endif

/* ---- portable: 4 lanes in a loop ------------------------------------------------------------ */
typedef struct { real x[4]; } p4;
#define P4_LANES(expr) do { for (int i_ = 0; i_ < 4; i_++) { expr; } } while (0)
static inline p4 p4_load(const real *p) { p4 r; P4_LANES(r.x[i_] = p[i_]); return r; }
static inline p4 p4_loadf(const float *p) { p4 r; P4_LANES(r.x[i_] = p[i_]); return r; }
static inline p4 p4_set1(real x) { p4 r; P4_LANES(r.x[i_] = x); return r; }
static inline void p4_store(real *p, p4 a) { P4_LANES(p[i_] = a.x[i_]); }
static inline p4 p4_add(p4 a, p4 b) { P4_LANES(a.x[i_] += b.x[i_]); return a; }
static inline p4 p4_sub(p4 a, p4 b) { P4_LANES(a.x[i_] -= b.x[i_]); return a; }
static inline p4 p4_mul(p4 a, p4 b) { P4_LANES(a.x[i_] *= b.x[i_]); return a; }
static inline p4 p4_div(p4 a, p4 b) { P4_LANES(a.x[i_] /= b.x[i_]); return a; }
static inline p4 p4_max(p4 a, p4 b) { P4_LANES(a.x[i_] = a.x[i_] > b.x[i_] ? a.x[i_] : b.x[i_]); return a; }
static inline p4 p4_min(p4 a, p4 b) { P4_LANES(a.x[i_] = a.x[i_] < b.x[i_] ? a.x[i_] : b.x[i_]); return a; }
static inline int p4_lt(p4 a, p4 b) { int m = 0; P4_LANES(m |= (a.x[i_] < b.x[i_]) << i_); return m; }
static inline int p4_le(p4 a, p4 b) { int m = 0; P4_LANES(m |= (a.x[i_] <= b.x[i_]) << i_); return m; }
static inline int p4_eq(p4 a, p4 b) { int m = 0; P4_LANES(m |= (a.x[i_] == b.x[i_]) << i_); return m; }
static inline p4 p4_abs(p4 a) { P4_LANES(a.x[i_] = fabs(a.x[i_])); return a; }

#if TR_HAVE_X86
#include <immintrin.h>

/* ---- sse: 4 lanes ---------------------------------------------------------------------------- */
#if TR_PRECISION == 32
typedef __m128 s4;
static inline s4 s4_load(const real *p) { return _mm_loadu_ps(p); }
static inline s4 s4_loadf(const float *p) { return _mm_loadu_ps(p); }
static inline s4 s4_set1(real x) { return _mm_set1_ps(x); }
static inline void s4_store(real *p, s4 a) { _mm_storeu_ps(p, a); }
static inline s4 s4_add(s4 a, s4 b) { return _mm_add_ps(a, b); }
static inline s4 s4_sub(s4 a, s4 b) { return _mm_sub_ps(a, b); }
static inline s4 s4_mul(s4 a, s4 b) { return _mm_mul_ps(a, b); }
static inline s4 s4_div(s4 a, s4 b) { return _mm_div_ps(a, b); }
static inline s4 s4_max(s4 a, s4 b) { return _mm_max_ps(a, b); }
static inline s4 s4_min(s4 a, s4 b) { return _mm_min_ps(a, b); }
static inline int s4_lt(s4 a, s4 b) { return _mm_movemask_ps(_mm_cmplt_ps(a, b)); }
static inline int s4_le(s4 a, s4 b) { return _mm_movemask_ps(_mm_cmple_ps(a, b)); }
static inline int s4_eq(s4 a, s4 b) { return _mm_movemask_ps(_mm_cmpeq_ps(a, b)); }
static inline s4 s4_abs(s4 a) { return _mm_andnot_ps(_mm_set1_ps(-0.0f), a); }
#else
typedef struct { __m128d lo, hi; } s4;
#define S4_PD(op, a, b) ((s4){ op((a).lo, (b).lo), op((a).hi, (b).hi) })
#define S4_PD_MASK(op, a, b) (_mm_movemask_pd(op((a).lo, (b).lo)) | _mm_movemask_pd(op((a).hi, (b).hi)) << 2)
static inline s4 s4_load(const real *p) { return (s4){ _mm_loadu_pd(p), _mm_loadu_pd(p + 2) }; }
static inline s4 s4_loadf(const float *p) {
    const __m128 f = _mm_loadu_ps(p);
    return (s4){ _mm_cvtps_pd(f), _mm_cvtps_pd(_mm_movehl_ps(f, f)) };
}
static inline s4 s4_set1(real x) { return (s4){ _mm_set1_pd(x), _mm_set1_pd(x) }; }
static inline void s4_store(real *p, s4 a) { _mm_storeu_pd(p, a.lo); _mm_storeu_pd(p + 2, a.hi); }
static inline s4 s4_add(s4 a, s4 b) { return S4_PD(_mm_add_pd, a, b); }
static inline s4 s4_sub(s4 a, s4 b) { return S4_PD(_mm_sub_pd, a, b); }
static inline s4 s4_mul(s4 a, s4 b) { return S4_PD(_mm_mul_pd, a, b); }
static inline s4 s4_div(s4 a, s4 b) { return S4_PD(_mm_div_pd, a, b); }
static inline s4 s4_max(s4 a, s4 b) { return S4_PD(_mm_max_pd, a, b); }
static inline s4 s4_min(s4 a, s4 b) { return S4_PD(_mm_min_pd, a, b); }
static inline int s4_lt(s4 a, s4 b) { return S4_PD_MASK(_mm_cmplt_pd, a, b); }
static inline int s4_le(s4 a, s4 b) { return S4_PD_MASK(_mm_cmple_pd, a, b); }
static inline int s4_eq(s4 a, s4 b) { return S4_PD_MASK(_mm_cmpeq_pd, a, b); }
static inline s4 s4_abs(s4 a) { const __m128d m = _mm_set1_pd(-0.0); return (s4){ _mm_andnot_pd(m, a.lo), _mm_andnot_pd(m, a.hi) }; }
#endif

/* ---- avx2: 8 lanes --------------------------------------------------------------------------- */
#pragma GCC push_options
#pragma GCC target("avx2")
#if TR_PRECISION == 32
typedef __m256 a8;
static inline a8 a8_load(const real *p) { return _mm256_loadu_ps(p); }
static inline a8 a8_loadf(const float *p) { return _mm256_loadu_ps(p); }
static inline a8 a8_set1(real x) { return _mm256_set1_ps(x); }
static inline void a8_store(real *p, a8 a) { _mm256_storeu_ps(p, a); }
static inline a8 a8_add(a8 a, a8 b) { return _mm256_add_ps(a, b); }
static inline a8 a8_sub(a8 a, a8 b) { return _mm256_sub_ps(a, b); }
static inline a8 a8_mul(a8 a, a8 b) { return _mm256_mul_ps(a, b); }
static inline a8 a8_div(a8 a, a8 b) { return _mm256_div_ps(a, b); }
static inline a8 a8_max(a8 a, a8 b) { return _mm256_max_ps(a, b); }
static inline a8 a8_min(a8 a, a8 b) { return _mm256_min_ps(a, b); }
static inline int a8_lt(a8 a, a8 b) { return _mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_LT_OQ)); }
static inline int a8_le(a8 a, a8 b) { return _mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_LE_OQ)); }
static inline int a8_eq(a8 a, a8 b) { return _mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_EQ_OQ)); }
static inline a8 a8_abs(a8 a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), a); }
#else
typedef struct { __m256d lo, hi; } a8;
#define A8_PD(op, a, b) ((a8){ op((a).lo, (b).lo), op((a).hi, (b).hi) })
#define A8_PD_MASK(a, b, cmp) (_mm256_movemask_pd(_mm256_cmp_pd((a).lo, (b).lo, cmp)) \
                               | _mm256_movemask_pd(_mm256_cmp_pd((a).hi, (b).hi, cmp)) << 4)
static inline a8 a8_load(const real *p) { return (a8){ _mm256_loadu_pd(p), _mm256_loadu_pd(p + 4) }; }
static inline a8 a8_loadf(const float *p) { return (a8){ _mm256_cvtps_pd(_mm_loadu_ps(p)), _mm256_cvtps_pd(_mm_loadu_ps(p + 4)) }; }
static inline a8 a8_set1(real x) { return (a8){ _mm256_set1_pd(x), _mm256_set1_pd(x) }; }
static inline void a8_store(real *p, a8 a) { _mm256_storeu_pd(p, a.lo); _mm256_storeu_pd(p + 4, a.hi); }
static inline a8 a8_add(a8 a, a8 b) { return A8_PD(_mm256_add_pd, a, b); }
static inline a8 a8_sub(a8 a, a8 b) { return A8_PD(_mm256_sub_pd, a, b); }
static inline a8 a8_mul(a8 a, a8 b) { return A8_PD(_mm256_mul_pd, a, b); }
static inline a8 a8_div(a8 a, a8 b) { return A8_PD(_mm256_div_pd, a, b); }
static inline a8 a8_max(a8 a, a8 b) { return A8_PD(_mm256_max_pd, a, b); }
static inline a8 a8_min(a8 a, a8 b) { return A8_PD(_mm256_min_pd, a, b); }
static inline int a8_lt(a8 a, a8 b) { return A8_PD_MASK(a, b, _CMP_LT_OQ); }
static inline int a8_le(a8 a, a8 b) { return A8_PD_MASK(a, b, _CMP_LE_OQ); }
static inline int a8_eq(a8 a, a8 b) { return A8_PD_MASK(a, b, _CMP_EQ_OQ); }
static inline a8 a8_abs(a8 a) { const __m256d m = _mm256_set1_pd(-0.0); return (a8){ _mm256_andnot_pd(m, a.lo), _mm256_andnot_pd(m, a.hi) }; }
#endif
#pragma GCC pop_options

/* ---- avx512: 8 lanes, compares into mask registers -------------------------------------------- */
#pragma GCC push_options
#pragma GCC target("avx2,avx512f,avx512vl")
#if TR_PRECISION == 32
typedef __m256 x8;
static inline x8 x8_load(const real *p) { return _mm256_loadu_ps(p); }
static inline x8 x8_loadf(const float *p) { return _mm256_loadu_ps(p); }
static inline x8 x8_set1(real x) { return _mm256_set1_ps(x); }
static inline void x8_store(real *p, x8 a) { _mm256_storeu_ps(p, a); }
static inline x8 x8_add(x8 a, x8 b) { return _mm256_add_ps(a, b); }
static inline x8 x8_sub(x8 a, x8 b) { return _mm256_sub_ps(a, b); }
static inline x8 x8_mul(x8 a, x8 b) { return _mm256_mul_ps(a, b); }
static inline x8 x8_div(x8 a, x8 b) { return _mm256_div_ps(a, b); }
static inline x8 x8_max(x8 a, x8 b) { return _mm256_max_ps(a, b); }
static inline x8 x8_min(x8 a, x8 b) { return _mm256_min_ps(a, b); }
static inline int x8_lt(x8 a, x8 b) { return _mm256_cmp_ps_mask(a, b, _CMP_LT_OQ); }
static inline int x8_le(x8 a, x8 b) { return _mm256_cmp_ps_mask(a, b, _CMP_LE_OQ); }
static inline int x8_eq(x8 a, x8 b) { return _mm256_cmp_ps_mask(a, b, _CMP_EQ_OQ); }
static inline x8 x8_abs(x8 a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), a); }
#else
typedef __m512d x8;
static inline x8 x8_load(const real *p) { return _mm512_loadu_pd(p); }
static inline x8 x8_loadf(const float *p) { return _mm512_cvtps_pd(_mm256_loadu_ps(p)); }
static inline x8 x8_set1(real x) { return _mm512_set1_pd(x); }
static inline void x8_store(real *p, x8 a) { _mm512_storeu_pd(p, a); }
static inline x8 x8_add(x8 a, x8 b) { return _mm512_add_pd(a, b); }
static inline x8 x8_sub(x8 a, x8 b) { return _mm512_sub_pd(a, b); }
static inline x8 x8_mul(x8 a, x8 b) { return _mm512_mul_pd(a, b); }
static inline x8 x8_div(x8 a, x8 b) { return _mm512_div_pd(a, b); }
static inline x8 x8_max(x8 a, x8 b) { return _mm512_max_pd(a, b); }
static inline x8 x8_min(x8 a, x8 b) { return _mm512_min_pd(a, b); }
static inline int x8_lt(x8 a, x8 b) { return _mm512_cmp_pd_mask(a, b, _CMP_LT_OQ); }
static inline int x8_le(x8 a, x8 b) { return _mm512_cmp_pd_mask(a, b, _CMP_LE_OQ); }
static inline int x8_eq(x8 a, x8 b) { return _mm512_cmp_pd_mask(a, b, _CMP_EQ_OQ); }
static inline x8 x8_abs(x8 a) { return _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(a), _mm512_set1_epi64(INT64_MAX))); }
#endif
#pragma GCC pop_options
#endif   /* TR_HAVE_X86 */

#if defined(__GNUC__)
#define lowest_lane(m) __builtin_ctz(m)
#else
static inline int lowest_lane(int m) { int i = 0; while (!(m >> i & 1)) i++; return i; }
#endif

#endif
