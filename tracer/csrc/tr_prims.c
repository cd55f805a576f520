/* tr_prims.c -- the one primitive dispatch. Accelerators see only bounds and
 * prim_intersect(scene, i, ray, hit); shading asks prim_surface for the rest. */

/* Reals a primitive of each kind stores in the scene's data (tr_scene.c copies them). */
static int64_t prim_kind_nreals(int kind) {
    switch (kind) {
    case TR_GEOM_MESH: return 9;       /* v0, v1, v2 */
    case TR_GEOM_SPHERE: return 4;     /* centre, radius */
    case TR_GEOM_SUPERELLIPSOID: return SE_NREALS;
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID: return RULED_NREALS;
    default: return 0;
    }
}

TR_HOT int prim_intersect_data(int kind, const real *p, int32_t i, const tr_ray *r, tr_hit *h) {
    switch (kind) {
    case TR_GEOM_MESH: return triangle_intersect(p, r, h, i);
    case TR_GEOM_SPHERE: return sphere_intersect(p, r, h, i);
    case TR_GEOM_SUPERELLIPSOID: return superellipsoid_intersect(p, r, h, i);
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID: return ruled_intersect(p, r, h, i);
    default: return 0;
    }
}

/* Primitive i's kind, and the reals its test reads: a triangle's vertices gathered into
 * buf (9 reals), an analytic shape's own. */
static inline const real *prim_data(const tr_scene *s, int32_t i, int *kind, real buf[9]) {
    const tr_geom *g = &s->geoms[scene_geom_of(s, i)];
    *kind = g->kind;
    if (g->kind != TR_GEOM_MESH) return g->data;
    scene_triangle(g, i - g->prim0, buf);
    return buf;
}

static inline int prim_kind(const tr_scene *s, int32_t i) { return s->geoms[scene_geom_of(s, i)].kind; }

TR_HOT int prim_intersect(const tr_scene *s, int32_t i, const tr_ray *r, tr_hit *h) {
    real buf[9];
    int kind;
    const real *p = prim_data(s, i, &kind, buf);
    return prim_intersect_data(kind, p, i, r, h);
}

/* Packed leaves, for accelerators that keep each leaf's primitives side by side in memory (one
 * cache-friendly run instead of index -> offset -> data lookups). The accelerator still sees no
 * primitive kinds: it asks for a leaf of primitives idx[0 .. count) to be packed, and later
 * for "intersect this leaf". A leaf is a run of records, each a header followed by its data:
 * the leaf's triangles first, `width` (4 or 8, the SIMD lanes) to a group (tr_triangle.c;
 * header: lanes used, LEAF_TRIANGLES), then each other primitive alone (header: primitive
 * index, kind; then its reals as the scene stores them). The BVH's kernels read them
 * (accel_bvh_lanes.inc, leaf_record). Indexed leaves keep each group's primitive indices only
 * (header: lanes used, LEAF_TRIANGLE_REFS; then `width` indices, unused lanes repeating lane
 * 0), and the test gathers the vertices from the scene's meshes: 4 + 8 / width bytes a
 * triangle instead of 9 reals and 4 + 8 / width. */
typedef struct { int32_t prim, kind; } prim_header;
#define LEAF_TRIANGLES (-1)
#define LEAF_TRIANGLE_REFS (-2)

static size_t prim_record_size(const tr_scene *s, int32_t i) {
    return sizeof(prim_header) + (size_t)prim_kind_nreals(prim_kind(s, i)) * sizeof(real);
}

static size_t prim_group_size(int width, int indexed) {
    return sizeof(prim_header) + (indexed ? (size_t)width * sizeof(int32_t) : triangle_group_size(width));
}

static size_t prim_leaf_size(const tr_scene *s, const int32_t *idx, int count, int width, int indexed) {
    size_t bytes = 0;
    int ntri = 0;
    for (int i = 0; i < count; i++) {
        if (prim_kind(s, idx[i]) == TR_GEOM_MESH) ntri++;
        else bytes += prim_record_size(s, idx[i]);
    }
    return bytes + (size_t)(ntri + width - 1) / width * prim_group_size(width, indexed);
}

static void prim_leaf_pack(const tr_scene *s, const int32_t *idx, int count, int width, int indexed,
                           unsigned char *out) {
    const real *tri[TRIANGLE_GROUP_MAX];
    real buf[TRIANGLE_GROUP_MAX][9];
    int32_t prim[TRIANGLE_GROUP_MAX];
    int n = 0, kind;
    for (int i = 0; i <= count; i++) {
        if (i < count && prim_kind(s, idx[i]) == TR_GEOM_MESH) {
            if (!indexed) tri[n] = prim_data(s, idx[i], &kind, buf[n]);
            prim[n++] = idx[i];
        }
        if (n == width || (i == count && n > 0)) {
            const prim_header h = { n, indexed ? LEAF_TRIANGLE_REFS : LEAF_TRIANGLES };
            memcpy(out, &h, sizeof h);
            if (indexed)
                for (int lane = 0; lane < width; lane++) memcpy(out + sizeof h + lane * sizeof(int32_t),
                                                                &prim[lane < n ? lane : 0], sizeof(int32_t));
            else triangle_group_pack(out + sizeof h, width, tri, prim, n);
            out += prim_group_size(width, indexed);
            n = 0;
        }
    }
    for (int i = 0; i < count; i++) {
        if (prim_kind(s, idx[i]) == TR_GEOM_MESH) continue;
        const prim_header h = { idx[i], prim_kind(s, idx[i]) };
        const size_t size = prim_record_size(s, idx[i]);
        memcpy(out, &h, sizeof h);
        memcpy(out + sizeof h, s->geoms[scene_geom_of(s, idx[i])].data, size - sizeof h);
        out += size;
    }
}

static void prim_bounds(const tr_scene *s, int32_t i, tr_box *b) {
    real buf[9];
    int kind;
    const real *p = prim_data(s, i, &kind, buf);
    switch (kind) {
    case TR_GEOM_MESH: triangle_bounds(p, b); break;
    case TR_GEOM_SPHERE: sphere_bounds(p, b); break;
    case TR_GEOM_SUPERELLIPSOID: superellipsoid_bounds(p, b); break;
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID: ruled_bounds(p, b); break;
    default: box_empty(b);
    }
}

/* What shading needs of an accepted hit. */
typedef struct {
    real P[3];        /* hit point */
    real err[3];      /* bound on P's rounding error, per axis */
    real ng[3];       /* geometric normal, unit length (triangles: cross(e1, e2) normalised) */
    real ns[3];       /* shading normal, unit length (smooth meshes: interpolated) */
} tr_surface;

/* The API's ng: triangles exactly cross(v1 - v0, v2 - v0) (Embree), analytic shapes the
 * outward unit normal. */
static void prim_api_normal(int kind, const real *p, const tr_ray *r, const tr_hit *h, real ng[3]) {
    if (kind == TR_GEOM_MESH) { triangle_normal(p, ng); return; }
    real P[3], err[3];
    switch (kind) {
    case TR_GEOM_SUPERELLIPSOID: superellipsoid_point(p, r, h, P, err, ng); return;
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID: ruled_point(p, r, h, P, err, ng); return;
    }
    sphere_point(p, r, h, P, err, ng);
}

static void prim_surface(const tr_scene *s, const tr_ray *r, const tr_hit *h, tr_surface *sf) {
    const int32_t i = h->prim;
    real buf[9];
    int kind;
    const real *p = prim_data(s, i, &kind, buf);
    switch (kind) {
    case TR_GEOM_MESH: {
        triangle_point(p, h, sf->P, sf->err);
        triangle_unit_normal(p, sf->ng);
        const tr_geom *g = &s->geoms[scene_geom_of(s, i)];
        if (g->smooth && g->vnormals) {
            const int32_t *f = g->faces + 3 * (int64_t)(i - g->prim0);
            const real b0 = 1 - h->u - h->v;
            const double *n0 = g->vnormals + 3 * (int64_t)f[0], *n1 = g->vnormals + 3 * (int64_t)f[1],
                         *n2 = g->vnormals + 3 * (int64_t)f[2];
            for (int k = 0; k < 3; k++)     /* the normals rounded to real first */
                sf->ns[k] = b0 * (real)n0[k] + h->u * (real)n1[k] + h->v * (real)n2[k];
            normalize3(sf->ns);
            if (dot3(sf->ns, sf->ns) == 0) memcpy(sf->ns, sf->ng, sizeof sf->ng);
        } else {
            memcpy(sf->ns, sf->ng, sizeof sf->ng);
        }
        break;
    }
    case TR_GEOM_SPHERE:
        sphere_point(p, r, h, sf->P, sf->err, sf->ng);
        memcpy(sf->ns, sf->ng, sizeof sf->ng);
        break;
    case TR_GEOM_SUPERELLIPSOID:
        superellipsoid_point(p, r, h, sf->P, sf->err, sf->ng);
        memcpy(sf->ns, sf->ng, sizeof sf->ng);
        break;
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID:
        ruled_point(p, r, h, sf->P, sf->err, sf->ng);
        memcpy(sf->ns, sf->ng, sizeof sf->ng);
        break;
    }
}

/* Offset rule (self-intersection). A secondary ray starts at the hit point P moved along the
 * geometric normal, to the side the new ray leaves into, by
 *     delta = sum_k |n_k| err_k,
 * then rounded one ulp further away per axis, where err (per axis) is the shape's bound on
 * the rounding error of P plus its bound on the rounding of the next intersection test of the
 * same surface from the offset origin (after pbrt-v3's error analysis):
 *   triangles: gamma(1) |P_k| + gamma(5) (|u e1_k| + |v e2_k|)
 *              +  4 gamma(7) (the triangle's extent) max(1, L / (16 h))   (tr_triangle.c);
 *   spheres:   gamma(5) (|r n_k| + |c_k|)  +  4 gamma(7) r.
 * L / h, the longest edge over the height onto it, is the triangle's conditioning: the next
 * test's error of the distance to a sliver grows with it (issue 11.18).
 * The first term scales with the coordinates' magnitude, the second with the shape's size, so
 * the rule holds from tiny to huge scenes and far from the origin. (Until issue 7 the whole
 * bound was multiplied by 4: far from the origin, where P's rounding dominates, that started
 * shadow rays 20 ulps off a floor and moved shadow edges; tests/test_stability.py.)
 * Shadow rays stop just short of the light.
 */

/* P offset along ng to the side of w (see the offset rule above). */
static void offset_origin(const tr_surface *sf, const real w[3], real o[3]) {
    real delta = 0;
    for (int k = 0; k < 3; k++) delta += fabs(sf->ng[k]) * sf->err[k];
    const real sign = dot3(w, sf->ng) < 0 ? -1 : 1;
    for (int k = 0; k < 3; k++) {
        const real off = sign * delta * sf->ng[k];
        o[k] = sf->P[k] + off;
        if (off > 0) o[k] = real_nextafter(o[k], REAL_MAX);
        else if (off < 0) o[k] = real_nextafter(o[k], -REAL_MAX);
    }
}

