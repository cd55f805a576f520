/* tr_isa.c -- which instruction set the BVH's query kernels use (tr_simd.h, accel_bvh.c).
 * Chosen per build: TR_ISA=portable|sse|avx2|avx512 forces one (tests, benchmarks); unset, the
 * widest that the CPU supports according to CPUID (__builtin_cpu_supports, which also checks
 * that the OS saves the wide registers). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tr_core.h"

#if defined(__x86_64__) && defined(__GNUC__) && !defined(TR_NO_SIMD)   /* tr_simd.h's TR_HAVE_X86 */
#define TR_ISA_X86 1
#else
#define TR_ISA_X86 0
#endif

static const char *const isa_names[TR_ISA_COUNT] = { "portable", "sse", "avx2", "avx512" };

const char *tr_isa_name(int isa) { return isa >= 0 && isa < TR_ISA_COUNT ? isa_names[isa] : "?"; }

int tr_isa_supported(int isa) {
    switch (isa) {
    case TR_ISA_PORTABLE: return 1;
#if TR_ISA_X86
    case TR_ISA_SSE: return 1;     /* SSE2: every x86-64 */
    case TR_ISA_AVX2: return __builtin_cpu_supports("avx2");
    case TR_ISA_AVX512:
        return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("avx512f")
            && __builtin_cpu_supports("avx512vl");
#endif
    default: return 0;
    }
}

int tr_cpu_is_amd(void) {
#if TR_ISA_X86
    return __builtin_cpu_is("amd");
#else
    return 0;
#endif
}

int tr_isa_select(char *err) {
    const char *want = getenv("TR_ISA");
    if (!want || !*want) {
        for (int isa = TR_ISA_COUNT - 1; isa > 0; isa--)
            if (tr_isa_supported(isa)) return isa;
        return TR_ISA_PORTABLE;
    }
    char have[64] = "";
    for (int isa = 0; isa < TR_ISA_COUNT; isa++)
        if (tr_isa_supported(isa)) {
            if (*have) strcat(have, ", ");
            strcat(have, isa_names[isa]);
        }
    for (int isa = 0; isa < TR_ISA_COUNT; isa++)
        if (strcmp(want, isa_names[isa]) == 0) {
            if (tr_isa_supported(isa)) return isa;
            snprintf(err, TR_ERRLEN, "TR_ISA must be an instruction set this CPU and build support "
                     "(%s), got '%s'", have, want);
            return -1;
        }
    snprintf(err, TR_ERRLEN, "TR_ISA must be one of portable, sse, avx2, avx512 (supported here: "
             "%s), got '%.100s'", have, want);
    return -1;
}
