/* accel_brute.c -- the paper's "canonical" method: every ray against every primitive, in
 * primitive order. It is the oracle every other accelerator must agree with. */

static tr_status brute_build(const tr_scene *s, const tr_params *p, void **state,
                             tr_build_stats *st, char *err) {
    *state = NULL;
    tr_stat(st, "nodes", 0);
    tr_stat(st, "leaves", 1);
    tr_stat(st, "memory", 0);
    return TR_OK;
}

static void brute_intersect(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                            tr_hit *hits, tr_counters *c) {
    for (int j = 0; j < n; j++) {
        for (int32_t i = 0; i < s->nprims; i++) prim_intersect(s, i, &rays[j], &hits[j]);
        c[j].prims += s->nprims;
        c[j].cells += 1;
    }
}

static void brute_occluded(const void *state, const tr_scene *s, const tr_ray *rays, int n,
                           uint8_t *blocked, tr_counters *c) {
    for (int j = 0; j < n; j++) {
        tr_hit h = { rays[j].tfar, 0, 0, -1 };
        int32_t i = 0;
        while (i < s->nprims && !prim_intersect(s, i, &rays[j], &h)) i++;
        blocked[j] = h.prim >= 0;
        c[j].prims += i < s->nprims ? i + 1 : i;
        c[j].cells += 1;
    }
}

static void brute_free(void *state) { (void)state; }

static const tr_param_def brute_params[] = { TR_PARAM_END };

static const tr_accel TR_SUF(tr_accel_brute) = {
    { "brute", "every ray against every primitive (the oracle)", brute_params },
    brute_build, brute_intersect, brute_occluded, brute_free
};
