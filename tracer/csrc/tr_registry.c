/* tr_registry.c -- the built-in accelerators, by name, in the order tr.accelerators() lists
 * them. Adding one: write accel_NAME.c defining `static const tr_accel TR_SUF(tr_accel_NAME)`,
 * include it in tr_kernels.inc, and add a line here. A forgotten line is a build error
 * (setup.py: -Werror=unused-const-variable); the tables are checked when tracer is imported
 * (tr_params.c, tr_registry_init). */

const tr_accel_info *const TR_SUF(tr_accels)[] = {
    &TR_SUF(tr_accel_brute).info,
    &TR_SUF(tr_accel_quadrant).info,
    &TR_SUF(tr_accel_octree).info,
    &TR_SUF(tr_accel_grid).info,
    &TR_SUF(tr_accel_bvh).info,
    NULL
};
