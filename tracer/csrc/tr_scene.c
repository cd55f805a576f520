/* tr_scene.c -- the C scene of one precision, converted once from the float64 description. */

void TR_SUF(tr_scene_free)(void *ptr) {
    tr_scene *s = ptr;
    if (!s) return;
    if (s->geoms) {
        for (int g = 0; g < s->ngeoms; g++) { free(s->geoms[g].faces); free(s->geoms[g].vnormals); }
    }
    free(s->geoms); free(s->kind); free(s->geom); free(s->off); free(s->data); free(s->bounds);
    free(s);
}

static int64_t geom_nprims(const tr_geom_desc *g) {
    return g->kind == TR_GEOM_MESH ? g->nfaces : 1;
}

static int64_t geom_nreals(const tr_geom_desc *g) {
    return geom_nprims(g) * prim_kind_nreals(g->kind);
}

tr_status TR_SUF(tr_scene_new)(const tr_scene_desc *desc, void **out, char *err) {
    *out = NULL;
    int64_t nprims = 0, nreals = 0;
    for (int g = 0; g < desc->ngeoms; g++) {
        const tr_geom_desc *gd = &desc->geoms[g];
        if (gd->kind < 0 || gd->kind >= TR_GEOM_KINDS) {
            snprintf(err, TR_ERRLEN, "geometry %d: unknown kind %d", g, gd->kind);
            return TR_ERR_VALUE;
        }
        nprims += geom_nprims(gd);
        nreals += geom_nreals(gd);
    }
    if (nprims > INT32_MAX - 1) {
        snprintf(err, TR_ERRLEN, "too many primitives (%lld)", (long long)nprims);
        return TR_ERR_VALUE;
    }
    tr_scene *s = calloc(1, sizeof *s);
    if (!s) return TR_ERR_NOMEM;
    s->nprims = (int32_t)nprims;
    s->ngeoms = desc->ngeoms;
    s->geoms = calloc(desc->ngeoms ? desc->ngeoms : 1, sizeof *s->geoms);
    s->kind = malloc(nprims ? nprims : 1);
    s->geom = malloc((nprims ? nprims : 1) * sizeof *s->geom);
    s->off = malloc((nprims + 1) * sizeof *s->off);   /* off[nprims]: end of data */
    s->data = malloc((nreals ? nreals : 1) * sizeof *s->data);
    s->bounds = malloc((nprims ? nprims : 1) * sizeof *s->bounds);
    if (!s->geoms || !s->kind || !s->geom || !s->off || !s->data || !s->bounds) goto nomem;

    int64_t prim = 0, off = 0;
    for (int g = 0; g < desc->ngeoms; g++) {
        const tr_geom_desc *gd = &desc->geoms[g];
        tr_geom *G = &s->geoms[g];
        G->kind = gd->kind;
        G->smooth = gd->smooth;
        G->prim0 = (int32_t)prim;
        G->nprims = (int32_t)geom_nprims(gd);
        if (gd->kind == TR_GEOM_MESH) {
            G->nverts = (int32_t)gd->nverts;
            G->faces = malloc((gd->nfaces ? gd->nfaces : 1) * 3 * sizeof *G->faces);
            if (!G->faces) goto nomem;
            memcpy(G->faces, gd->faces, gd->nfaces * 3 * sizeof *G->faces);
            if (gd->smooth && gd->vnormals) {
                G->vnormals = malloc((gd->nverts ? gd->nverts : 1) * 3 * sizeof *G->vnormals);
                if (!G->vnormals) goto nomem;
                for (int64_t k = 0; k < 3 * gd->nverts; k++) G->vnormals[k] = (real)gd->vnormals[k];
            }
            for (int64_t f = 0; f < gd->nfaces; f++, prim++) {
                s->kind[prim] = TR_GEOM_MESH;
                s->geom[prim] = g;
                s->off[prim] = off;
                for (int c = 0; c < 3; c++) {
                    const double *v = gd->verts + 3 * (int64_t)gd->faces[3 * f + c];
                    for (int k = 0; k < 3; k++) s->data[off++] = (real)v[k];
                }
                real *tri = s->data + off - 9;
                if (triangle_degenerate(tri)) {       /* zero area: a point, never hit */
                    memcpy(tri + 3, tri, 3 * sizeof *tri);
                    memcpy(tri + 6, tri, 3 * sizeof *tri);
                }
            }
        } else {
            s->kind[prim] = (uint8_t)gd->kind;
            s->geom[prim] = g;
            s->off[prim] = off;
            for (int64_t k = 0; k < geom_nreals(gd); k++) s->data[off++] = (real)gd->params[k];
            prim++;
        }
    }
    s->off[nprims] = off;
    box_empty(&s->world);
    for (int32_t i = 0; i < s->nprims; i++) {
        prim_bounds(s, i, &s->bounds[i]);
        box_grow(&s->world, &s->bounds[i]);
    }
    *out = s;
    return TR_OK;
nomem:
    TR_SUF(tr_scene_free)(s);
    return TR_ERR_NOMEM;
}

void TR_SUF(tr_scene_bounds)(const void *ptr, double lo[3], double hi[3]) {
    const tr_scene *s = ptr;
    for (int k = 0; k < 3; k++) {
        lo[k] = s->nprims ? s->world.lo[k] : 0;
        hi[k] = s->nprims ? s->world.hi[k] : 0;
    }
}

int64_t TR_SUF(tr_scene_nprims)(const void *ptr) { return ((const tr_scene *)ptr)->nprims; }

/* Each primitive's lo and hi as the accelerators see them, in double: out is (nprims, 2, 3). */
void TR_SUF(tr_scene_prim_bounds)(const void *ptr, double *out) {
    const tr_scene *s = ptr;
    for (int32_t i = 0; i < s->nprims; i++)
        for (int k = 0; k < 3; k++) {
            out[6 * (int64_t)i + k] = s->bounds[i].lo[k];
            out[6 * (int64_t)i + 3 + k] = s->bounds[i].hi[k];
        }
}
