/* tr_lanes.h -- the generic lane names for one instruction set of tr_simd.h. No include guard:
 * included before each inclusion of a kernel written in these names (accel_bvh_lanes.inc),
 * with TR_LANES set to one of TR_ISA_PORTABLE, TR_ISA_SSE, TR_ISA_AVX2, TR_ISA_AVX512 (tr_core.h).
 *   VL_W        lanes (4 or 8)
 *   vl          the lane type; vl_load, vl_loadf, vl_set1, vl_store, vl_add, vl_sub, vl_mul, vl_div,
 *               vl_max, vl_min, vl_lt, vl_le, vl_eq, vl_abs as in tr_simd.h
 *   VL_FN(f)    f with the set's suffix (f_portable, f_sse, f_avx2, f_avx512), for the
 *               kernel's own names */
#undef VL_W
#undef vl
#undef VL_P
#undef VL_FN
#if TR_LANES == TR_ISA_PORTABLE
#define VL_W 4
#define VL_P(op) p4_##op
#define vl p4
#define VL_FN(f) f##_portable
#elif TR_LANES == TR_ISA_SSE
#define VL_W 4
#define VL_P(op) s4_##op
#define vl s4
#define VL_FN(f) f##_sse
#elif TR_LANES == TR_ISA_AVX2
#define VL_W 8
#define VL_P(op) a8_##op
#define vl a8
#define VL_FN(f) f##_avx2
#elif TR_LANES == TR_ISA_AVX512
#define VL_W 8
#define VL_P(op) x8_##op
#define vl x8
#define VL_FN(f) f##_avx512
#else
#error "TR_LANES must name an instruction set of tr_simd.h"
#endif
#ifndef vl_load
#define vl_load(p) VL_P(load)(p)
#define vl_loadf(p) VL_P(loadf)(p)
#define vl_set1(x) VL_P(set1)(x)
#define vl_store(p, a) VL_P(store)(p, a)
#define vl_add(a, b) VL_P(add)(a, b)
#define vl_sub(a, b) VL_P(sub)(a, b)
#define vl_mul(a, b) VL_P(mul)(a, b)
#define vl_div(a, b) VL_P(div)(a, b)
#define vl_max(a, b) VL_P(max)(a, b)
#define vl_min(a, b) VL_P(min)(a, b)
#define vl_lt(a, b) VL_P(lt)(a, b)
#define vl_le(a, b) VL_P(le)(a, b)
#define vl_eq(a, b) VL_P(eq)(a, b)
#define vl_abs(a) VL_P(abs)(a)
#endif
