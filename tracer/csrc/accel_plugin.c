/* accel_plugin.c -- runs an accelerator from another package: a tr_plugin (tracer/accel.h)
 * registered through the entry-point group tracer.accelerators. The plugin links nothing from
 * the core; it gets a scene view whose primitive test is a function pointer into the core. */

typedef struct {
    const TR_SUF(tr_accel_table) *t;   /* the plugin's table of this precision */
    void *state;                       /* the plugin's state */
    TR_SUF(tr_scene_view) view;        /* handed to every call; view.core is the scene */
    tr_box *bounds;                    /* view.bounds: the plugin's own copy (the scene keeps
                                          its boxes only during builds) */
} plugin_state;

static int plugin_prim_intersect(const TR_SUF(tr_scene_view) *v, int32_t i, const tr_ray *r, tr_hit *h) {
    return prim_intersect(v->core, i, r, h);
}

/* The registry entry's info is the `info` member of the plugin's tr_plugin. */
static const tr_plugin *plugin_of(const tr_accel_info *info) {
    return (const tr_plugin *)(const void *)((const char *)info - offsetof(tr_plugin, info));
}

static tr_status plugin_build(const tr_scene *s, const tr_params *p, void **state,
                              tr_build_stats *st, char *err) {
    const tr_plugin *pl = plugin_of(p->info);
    plugin_state *P = calloc(1, sizeof *P);
    if (!P) return TR_ERR_NOMEM;
#if TR_PRECISION == 32
    P->t = &pl->f32;
#else
    P->t = &pl->f64;
#endif
    P->bounds = malloc((s->nprims ? s->nprims : 1) * sizeof *P->bounds);
    if (!P->bounds) { free(P); return TR_ERR_NOMEM; }
    memcpy(P->bounds, s->bounds, s->nprims * sizeof *P->bounds);
    P->view.nprims = s->nprims;
    P->view.bounds = P->bounds;
    P->view.world = s->world;
    P->view.intersect = plugin_prim_intersect;
    P->view.core = s;
    tr_status rc = P->t->build(&P->view, p, &P->state, st, err);
    if (rc != TR_OK) {
        if (!err[0]) snprintf(err, TR_ERRLEN, "accelerator '%s' failed to build (status %d)", p->info->name, rc);
        free(P->bounds); free(P);
        return rc;
    }
    *state = P;
    return TR_OK;
}

static void plugin_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                             tr_hit *hits, tr_counters *c) {
    const plugin_state *P = state;
    TR_SUF(tr_scene_view) view = P->view;
    view.core = s;                     /* the build saw a copy of the scene (tr_accel_build) */
    P->t->intersect(P->state, &view, rays, n, hits, c);
}

static void plugin_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                            uint8_t *blocked, tr_counters *c) {
    const plugin_state *P = state;
    TR_SUF(tr_scene_view) view = P->view;
    view.core = s;
    P->t->occluded(P->state, &view, rays, n, blocked, c);
}

static void plugin_free(void *state) {
    plugin_state *P = state;
    if (!P) return;
    P->t->free(P->state);
    free(P->bounds); free(P);
}

static const tr_param_def plugin_params[] = { TR_PARAM_END };

/* Not in the registry list: tr_query.c's accel_table hands it out for every plugin entry. */
static const tr_accel TR_SUF(tr_accel_plugin) = {
    { "plugin", "an accelerator from another package", plugin_params },
    plugin_build, plugin_intersect, plugin_occluded, plugin_free
};
