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

TR_HOT int prim_intersect(const tr_scene *s, int32_t i, const tr_ray *r, tr_hit *h) {
    return prim_intersect_data(s->kind[i], s->data + s->off[i], i, r, h);
}

/* Packed leaves, for accelerators that keep each leaf's primitives side by side in memory (one
 * cache-friendly run instead of index -> offset -> data lookups). The accelerator still sees no
 * primitive kinds: it asks for a leaf of primitives idx[0 .. count) to be packed, and later
 * for "intersect this leaf". A leaf is a run of records, each a header followed by its data:
 * the leaf's triangles first, `width` (4 or 8, the SIMD lanes) to a group (tr_triangle.c;
 * header: lanes used, LEAF_TRIANGLES), then each other primitive alone (header: primitive
 * index, kind; then its reals as the scene stores them). The BVH's kernels read them
 * (accel_bvh_lanes.inc, leaf_record). */
typedef struct { int32_t prim, kind; } prim_header;
#define LEAF_TRIANGLES (-1)

static size_t prim_record_size(const tr_scene *s, int32_t i) {
    return sizeof(prim_header) + (size_t)(s->off[i + 1] - s->off[i]) * sizeof(real);
}

static size_t prim_leaf_size(const tr_scene *s, const int32_t *idx, int count, int width) {
    size_t bytes = 0;
    int ntri = 0;
    for (int i = 0; i < count; i++) {
        if (s->kind[idx[i]] == TR_GEOM_MESH) ntri++;
        else bytes += prim_record_size(s, idx[i]);
    }
    return bytes + (size_t)(ntri + width - 1) / width * (sizeof(prim_header) + triangle_group_size(width));
}

static void prim_leaf_pack(const tr_scene *s, const int32_t *idx, int count, int width, unsigned char *out) {
    const real *tri[TRIANGLE_GROUP_MAX];
    int32_t prim[TRIANGLE_GROUP_MAX];
    int n = 0;
    for (int i = 0; i <= count; i++) {
        if (i < count && s->kind[idx[i]] == TR_GEOM_MESH) {
            tri[n] = s->data + s->off[idx[i]];
            prim[n++] = idx[i];
        }
        if (n == width || (i == count && n > 0)) {
            const prim_header h = { n, LEAF_TRIANGLES };
            memcpy(out, &h, sizeof h);
            triangle_group_pack(out + sizeof h, width, tri, prim, n);
            out += sizeof h + triangle_group_size(width);
            n = 0;
        }
    }
    for (int i = 0; i < count; i++) {
        if (s->kind[idx[i]] == TR_GEOM_MESH) continue;
        const prim_header h = { idx[i], s->kind[idx[i]] };
        const size_t size = prim_record_size(s, idx[i]);
        memcpy(out, &h, sizeof h);
        memcpy(out + sizeof h, s->data + s->off[idx[i]], size - sizeof h);
        out += size;
    }
}

static void prim_bounds(const tr_scene *s, int32_t i, tr_box *b) {
    const real *p = s->data + s->off[i];
    switch (s->kind[i]) {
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
static void prim_api_normal(const tr_scene *s, const tr_ray *r, const tr_hit *h, real ng[3]) {
    const real *p = s->data + s->off[h->prim];
    if (s->kind[h->prim] == TR_GEOM_MESH) { triangle_normal(p, ng); return; }
    real P[3], err[3];
    switch (s->kind[h->prim]) {
    case TR_GEOM_SUPERELLIPSOID: superellipsoid_point(p, r, h, P, err, ng); return;
    case TR_GEOM_CONOID: case TR_GEOM_CYLINDROID: ruled_point(p, r, h, P, err, ng); return;
    }
    sphere_point(p, r, h, P, err, ng);
}

static void prim_surface(const tr_scene *s, const tr_ray *r, const tr_hit *h, tr_surface *sf) {
    const int32_t i = h->prim;
    const real *p = s->data + s->off[i];
    switch (s->kind[i]) {
    case TR_GEOM_MESH: {
        triangle_point(p, h, sf->P, sf->err);
        triangle_unit_normal(p, sf->ng);
        const tr_geom *g = &s->geoms[s->geom[i]];
        if (g->smooth && g->vnormals) {
            const int32_t *f = g->faces + 3 * (int64_t)(i - g->prim0);
            const real b0 = 1 - h->u - h->v;
            for (int k = 0; k < 3; k++)
                sf->ns[k] = b0 * g->vnormals[3 * f[0] + k] + h->u * g->vnormals[3 * f[1] + k]
                          + h->v * g->vnormals[3 * f[2] + k];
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
        if (off > 0) o[k] = nextafter(o[k], REAL_MAX);
        else if (off < 0) o[k] = nextafter(o[k], -REAL_MAX);
    }
}

