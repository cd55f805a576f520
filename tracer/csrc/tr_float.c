/* The kernels with real = float; their names end in _f32. */
#define TR_PRECISION 32
#include "tr_kernels.inc"
