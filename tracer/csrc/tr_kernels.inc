/* tr_kernels.inc -- every kernel source of one precision, as one translation unit, so that
 * the primitive tests inline into the accelerators' loops. Included by tr_float.c and
 * tr_double.c after they set TR_PRECISION. */
#include <stdio.h>

#include "tr_kernel.h"
#include "tr_simd.h"

#include "tr_triangle.c"
#include "tr_sphere.c"
#include "tr_superellipsoid.c"
#include "tr_ruled.c"
#include "tr_prims.c"
#include "tr_scene.c"

#include "accel_brute.c"
#include "accel_bvh.c"
#include "tr_cells.c"
#include "accel_quadrant.c"
#include "accel_octree.c"
#include "accel_grid.c"
#include "accel_tree.c"       /* trees built in Python: not in the registry list */
#include "accel_plugin.c"     /* accelerators from other packages: not in the list */
#include "tr_registry.c"

#include "tr_query.c"
#include "tr_render.c"
