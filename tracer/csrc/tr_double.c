/* The kernels with real = double; their names end in _f64. */
#define TR_PRECISION 64
#include "tr_kernels.inc"
