/* tr_registry.c -- the accelerators, by name. Adding one: write accel_NAME.c defining
 * `const tr_accel TR_SUF(tr_accel_NAME)`, include it in tr_kernels.inc, and add a line here. */

extern const tr_accel TR_SUF(tr_accel_brute);
extern const tr_accel TR_SUF(tr_accel_bvh);

const tr_accel_info *const TR_SUF(tr_accels)[] = {
    &TR_SUF(tr_accel_brute).info,
    &TR_SUF(tr_accel_quadrant).info,
    &TR_SUF(tr_accel_octree).info,
    &TR_SUF(tr_accel_grid).info,
    &TR_SUF(tr_accel_bvh).info,
    NULL
};
