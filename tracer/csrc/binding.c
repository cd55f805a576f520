/* binding.c -- the one file that touches the CPython API.
 *
 * The Python side (tracer/scene.py, tracer/render.py) validates and converts every array once
 * and allocates the outputs; this file checks the buffers' types and sizes, releases the GIL
 * around the work, and turns tr_status codes into Python exceptions. Scenes and accelerators
 * are PyCapsules; an accelerator's capsule keeps its scene's capsule alive.
 *
 * Ctrl-C: queries and renders run on the core's worker threads while the calling thread waits
 * without the GIL; every TR_POLL_MS it takes the GIL back for PyErr_CheckSignals (tr_core.h,
 * tr_interrupt). If a handler raises (KeyboardInterrupt), the workers stop and the call
 * returns that exception.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

#include "tr_core.h"

typedef struct { int bits; void *scene; } scene_obj;
typedef struct { int bits; void *accel; PyObject *scene_capsule; } accel_obj;

static PyObject *raise_status(tr_status rc, const char *err) {
    if (rc == TR_CANCELLED && PyErr_Occurred()) return NULL;   /* the signal handler's error */
    PyObject *type = rc == TR_ERR_VALUE ? PyExc_ValueError
                   : rc == TR_ERR_NOMEM ? PyExc_MemoryError : PyExc_RuntimeError;
    if (rc == TR_ERR_NOMEM && (!err || !err[0])) return PyErr_NoMemory();
    PyErr_SetString(type, err && err[0] ? err : "internal error in the C core");
    return NULL;
}

/* ---- signals while the core works -------------------------------------------------------- */
typedef struct { PyThreadState *ts; } signal_poll;

/* tr_interrupt's poll: runs the Python signal handlers; nonzero if one raised. */
static int poll_signals(void *vctx) {
    signal_poll *p = vctx;
    PyEval_RestoreThread(p->ts);
    const int raised = PyErr_CheckSignals() != 0;
    p->ts = PyEval_SaveThread();
    return raised;
}

/* Around a call into the core: the GIL released, signals polled through `intr`. */
#define CORE_CALL_BEGIN                                                                      \
    { signal_poll sig_; tr_interrupt intr = { poll_signals, &sig_, 0 }; sig_.ts = PyEval_SaveThread();
#define CORE_CALL_END PyEval_RestoreThread(sig_.ts); }

/* ---- buffers ------------------------------------------------------------------------------ */
static int get_buffer(PyObject *obj, Py_buffer *view, char fmt, Py_ssize_t count, int writable,
                      const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous %s buffer", name,
                     writable ? "writable" : "readable");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    char got = f[0];
    if (fmt == 'q' && (got == 'l' || got == 'q') && view->itemsize == 8) got = 'q';  /* int64 */
    if (got != fmt || f[1] != 0 || (count >= 0 && view->len != count * view->itemsize)) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of type '%c', got %zd of '%s'",
                     name, count, fmt, view->len / (view->itemsize ? view->itemsize : 1), view->format);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

#define MAX_BUFS 16
typedef struct { Py_buffer v[MAX_BUFS]; int n; } buffers;
static void *buf(buffers *b, PyObject *obj, char fmt, Py_ssize_t count, int writable, const char *name) {
    if (b->n >= MAX_BUFS) { PyErr_SetString(PyExc_RuntimeError, "too many buffers"); return NULL; }
    if (get_buffer(obj, &b->v[b->n], fmt, count, writable, name) != 0) return NULL;
    return b->v[b->n++].buf;
}
static void release(buffers *b) { for (int i = 0; i < b->n; i++) PyBuffer_Release(&b->v[i]); b->n = 0; }

/* ---- capsules ---------------------------------------------------------------------------- */
static void scene_destructor(PyObject *cap) {
    scene_obj *s = PyCapsule_GetPointer(cap, "tracer.scene");
    if (!s) return;
    if (s->bits == 32) tr_scene_free_f32(s->scene); else tr_scene_free_f64(s->scene);
    PyMem_Free(s);
}

static void accel_destructor(PyObject *cap) {
    accel_obj *a = PyCapsule_GetPointer(cap, "tracer.accel");
    if (!a) return;
    if (a->bits == 32) tr_accel_free_f32(a->accel); else tr_accel_free_f64(a->accel);
    Py_XDECREF(a->scene_capsule);
    PyMem_Free(a);
}

static scene_obj *as_scene(PyObject *cap) { return PyCapsule_GetPointer(cap, "tracer.scene"); }
static accel_obj *as_accel(PyObject *cap) { return PyCapsule_GetPointer(cap, "tracer.accel"); }

/* ---- accelerators() -> [(name, [(param, type, default, choices, doc), ...]), ...] ------- */
static PyObject *py_accelerators(PyObject *self, PyObject *noargs) {
    PyObject *list = PyList_New(0);
    if (!list) return NULL;
    static const char *types[] = { "int", "real", "choice" };
    for (int i = 0; tr_accels_f64[i]; i++) {
        const tr_accel_info *info = tr_accels_f64[i];
        PyObject *params = PyList_New(0);
        if (!params) { Py_DECREF(list); return NULL; }
        for (int k = 0; k < info->nparams; k++) {
            const tr_param_def *d = &info->params[k];
            PyObject *def;
            if (d->type == TR_PARAM_CHOICE) {
                const char *c = d->choices;
                for (int j = 0; j < (int)d->def && c; j++) { c = strchr(c, '|'); if (c) c++; }
                const char *bar = c ? strchr(c, '|') : NULL;
                def = PyUnicode_FromStringAndSize(c ? c : "", c ? (bar ? bar - c : (Py_ssize_t)strlen(c)) : 0);
            } else if (d->type == TR_PARAM_INT) {
                def = PyLong_FromDouble(d->def);
            } else {
                def = PyFloat_FromDouble(d->def);
            }
            PyObject *item = Py_BuildValue("(ssNzs)", d->name, types[d->type], def,
                                           d->choices, d->doc ? d->doc : "");
            if (!item || PyList_Append(params, item) != 0) {
                Py_XDECREF(item); Py_DECREF(params); Py_DECREF(list); return NULL;
            }
            Py_DECREF(item);
        }
        PyObject *entry = Py_BuildValue("(sN)", info->name, params);
        if (!entry || PyList_Append(list, entry) != 0) { Py_XDECREF(entry); Py_DECREF(list); return NULL; }
        Py_DECREF(entry);
    }
    return list;
}

/* ---- scene_new(bits, [(kind, id, smooth, verts, faces, vnormals, params), ...]) ---------- */
static PyObject *py_scene_new(PyObject *self, PyObject *args) {
    int bits;
    PyObject *geoms;
    if (!PyArg_ParseTuple(args, "iO!", &bits, &PyList_Type, &geoms)) return NULL;
    if (bits != 32 && bits != 64) { PyErr_SetString(PyExc_ValueError, "bits must be 32 or 64"); return NULL; }
    const Py_ssize_t ng = PyList_GET_SIZE(geoms);
    tr_geom_desc *desc = PyMem_Calloc(ng ? ng : 1, sizeof *desc);
    Py_buffer *views = PyMem_Calloc(3 * (ng ? ng : 1), sizeof *views);
    int nviews = 0;
    PyObject *result = NULL;
    if (!desc || !views) { PyErr_NoMemory(); goto done; }
    for (Py_ssize_t g = 0; g < ng; g++) {
        PyObject *t = PyList_GET_ITEM(geoms, g), *verts, *faces, *vn, *params;
        int kind, id, smooth;
        if (!PyArg_ParseTuple(t, "iiiOOOO", &kind, &id, &smooth, &verts, &faces, &vn, &params)) goto done;
        tr_geom_desc *d = &desc[g];
        d->kind = kind;
        d->smooth = smooth;
        if (verts != Py_None) {
            if (get_buffer(verts, &views[nviews], 'd', -1, 0, "vertices") != 0) goto done;
            d->verts = views[nviews].buf; d->nverts = views[nviews++].len / (3 * sizeof(double));
            if (get_buffer(faces, &views[nviews], 'i', -1, 0, "faces") != 0) goto done;
            d->faces = views[nviews].buf; d->nfaces = views[nviews++].len / (3 * sizeof(int32_t));
            for (int64_t k = 0; k < 3 * d->nfaces; k++) {
                if (d->faces[k] < 0 || d->faces[k] >= d->nverts) {
                    PyErr_Format(PyExc_ValueError, "geometry %d: face index %d out of range [0, %lld)",
                                 (int)g, d->faces[k], (long long)d->nverts);
                    goto done;
                }
            }
            if (vn != Py_None) {
                if (get_buffer(vn, &views[nviews], 'd', 3 * d->nverts, 0, "normals") != 0) goto done;
                d->vnormals = views[nviews++].buf;
            }
        }
        Py_buffer pv;
        if (get_buffer(params, &pv, 'd', -1, 0, "params") != 0) goto done;
        d->nparams = (int)(pv.len / sizeof(double));
        if (d->nparams > TR_GEOM_PARAMS) {
            PyBuffer_Release(&pv);
            PyErr_SetString(PyExc_ValueError, "too many shape parameters");
            goto done;
        }
        memcpy(d->params, pv.buf, pv.len);
        PyBuffer_Release(&pv);
    }
    tr_scene_desc sd = { (int)ng, desc };
    char err[TR_ERRLEN] = "";
    void *scene = NULL;
    tr_status rc;
    Py_BEGIN_ALLOW_THREADS
    rc = bits == 32 ? tr_scene_new_f32(&sd, &scene, err) : tr_scene_new_f64(&sd, &scene, err);
    Py_END_ALLOW_THREADS
    if (rc != TR_OK) { raise_status(rc, err); goto done; }
    scene_obj *so = PyMem_Malloc(sizeof *so);
    if (!so) {
        if (bits == 32) tr_scene_free_f32(scene); else tr_scene_free_f64(scene);
        PyErr_NoMemory(); goto done;
    }
    so->bits = bits; so->scene = scene;
    result = PyCapsule_New(so, "tracer.scene", scene_destructor);
    if (!result) {
        if (bits == 32) tr_scene_free_f32(scene); else tr_scene_free_f64(scene);
        PyMem_Free(so);
    }
done:
    for (int i = 0; i < nviews; i++) PyBuffer_Release(&views[i]);
    PyMem_Free(views); PyMem_Free(desc);
    return result;
}

static PyObject *py_scene_bounds(PyObject *self, PyObject *cap) {
    scene_obj *s = as_scene(cap);
    if (!s) return NULL;
    double lo[3], hi[3];
    if (s->bits == 32) tr_scene_bounds_f32(s->scene, lo, hi); else tr_scene_bounds_f64(s->scene, lo, hi);
    return Py_BuildValue("((ddd)(ddd))", lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
}

/* ---- accel_build(scene, name, params) -> (capsule, stats) ------------------------------- */
static PyObject *py_accel_build(PyObject *self, PyObject *args) {
    PyObject *scap, *pdict;
    const char *name;
    if (!PyArg_ParseTuple(args, "OsO!", &scap, &name, &PyDict_Type, &pdict)) return NULL;
    scene_obj *s = as_scene(scap);
    if (!s) return NULL;
    int index = tr_accel_index(name);
    if (index < 0) {
        PyObject *names = PyUnicode_FromString("");
        for (int i = 0; tr_accels_f64[i] && names; i++) {
            PyObject *n = PyUnicode_FromFormat("%U%s%s", names, i ? ", " : "", tr_accels_f64[i]->name);
            Py_DECREF(names); names = n;
        }
        if (names) {
            PyErr_Format(PyExc_ValueError, "unknown accelerator '%s'; valid: %U", name, names);
            Py_DECREF(names);
        }
        return NULL;
    }
    const tr_accel_info *info = tr_accels_f64[index];
    tr_params p;
    tr_params_default(info, &p);
    char err[TR_ERRLEN] = "";
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    while (PyDict_Next(pdict, &pos, &key, &value)) {
        const char *k = PyUnicode_AsUTF8(key);
        if (!k) return NULL;
        tr_status rc;
        if (PyUnicode_Check(value)) {
            const char *v = PyUnicode_AsUTF8(value);
            if (!v) return NULL;
            rc = tr_param_set(info, &p, k, v, 0, 1, err);
        } else if (PyBool_Check(value) || !PyNumber_Check(value)) {
            PyObject *r = PyObject_Repr(value);
            rc = tr_param_set(info, &p, k, r ? PyUnicode_AsUTF8(r) : "?", 0, 1, err);
            Py_XDECREF(r);
        } else {
            double d = PyFloat_AsDouble(value);
            if (d == -1.0 && PyErr_Occurred()) return NULL;
            rc = tr_param_set(info, &p, k, NULL, d, 0, err);
        }
        if (rc != TR_OK) return raise_status(rc, err);
    }
    tr_build_stats st = { 0 };
    void *accel = NULL;
    tr_status rc;
    Py_BEGIN_ALLOW_THREADS
    rc = s->bits == 32 ? tr_accel_build_f32(s->scene, index, &p, &accel, &st, err)
                       : tr_accel_build_f64(s->scene, index, &p, &accel, &st, err);
    Py_END_ALLOW_THREADS
    if (rc != TR_OK) return raise_status(rc, err);
    accel_obj *a = PyMem_Malloc(sizeof *a);
    if (!a) {
        if (s->bits == 32) tr_accel_free_f32(accel); else tr_accel_free_f64(accel);
        return PyErr_NoMemory();
    }
    a->bits = s->bits; a->accel = accel; a->scene_capsule = scap;
    Py_INCREF(scap);
    PyObject *cap = PyCapsule_New(a, "tracer.accel", accel_destructor);
    if (!cap) { Py_DECREF(scap); return NULL; }
    PyObject *stats = PyDict_New();
    for (int i = 0; stats && i < st.n; i++) {
        PyObject *v = PyFloat_FromDouble(st.value[i]);
        if (!v || PyDict_SetItemString(stats, st.name[i], v) != 0) { Py_XDECREF(v); Py_CLEAR(stats); break; }
        Py_DECREF(v);
    }
    if (!stats) { Py_DECREF(cap); return NULL; }
    return Py_BuildValue("(NN)", cap, stats);
}

/* Scene and accelerator capsules of the same precision. */
static int get_pair(PyObject *scap, PyObject *acap, scene_obj **s, accel_obj **a) {
    *s = as_scene(scap);
    *a = as_accel(acap);
    if (!*s || !*a) return -1;
    if ((*s)->bits != (*a)->bits || (*a)->scene_capsule != scap) {
        PyErr_SetString(PyExc_ValueError, "accelerator was built for another scene or precision");
        return -1;
    }
    return 0;
}

static int rays_in(buffers *b, PyObject *O, PyObject *D, PyObject *tn, PyObject *tf, tr_rays_in *in) {
    Py_buffer probe;
    if (get_buffer(O, &probe, 'd', -1, 0, "origins") != 0) return -1;
    in->n = probe.len / (3 * (Py_ssize_t)sizeof(double));
    PyBuffer_Release(&probe);
    if (!(in->o = buf(b, O, 'd', 3 * in->n, 0, "origins"))) return -1;
    if (!(in->d = buf(b, D, 'd', 3 * in->n, 0, "directions"))) return -1;
    if (!(in->tnear = buf(b, tn, 'd', in->n, 0, "tnear"))) return -1;
    if (!(in->tfar = buf(b, tf, 'd', in->n, 0, "tfar"))) return -1;
    return 0;
}

/* ---- intersect(scene, accel, O, D, tnear, tfar, t, geom, prim, u, v, ng, nodes, cells, prims, max_siblings, threads) */
static PyObject *py_intersect(PyObject *self, PyObject *args) {
    PyObject *scap, *acap, *O, *D, *tn, *tf, *t, *gid, *pid, *u, *v, *ng, *nodes, *cells, *prims, *sib;
    int nthreads;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOOOOOi", &scap, &acap, &O, &D, &tn, &tf, &t, &gid, &pid,
                          &u, &v, &ng, &nodes, &cells, &prims, &sib, &nthreads)) return NULL;
    scene_obj *s; accel_obj *a;
    if (get_pair(scap, acap, &s, &a) != 0) return NULL;
    buffers b = { .n = 0 };
    tr_rays_in in;
    tr_hits_out out = { 0 };
    if (rays_in(&b, O, D, tn, tf, &in) != 0) goto fail;
    if (!(out.t = buf(&b, t, 'd', in.n, 1, "t")) || !(out.geom_id = buf(&b, gid, 'i', in.n, 1, "geom_id")) ||
        !(out.prim_id = buf(&b, pid, 'i', in.n, 1, "prim_id")) || !(out.u = buf(&b, u, 'd', in.n, 1, "u")) ||
        !(out.v = buf(&b, v, 'd', in.n, 1, "v")) || !(out.ng = buf(&b, ng, 'd', 3 * in.n, 1, "ng")))
        goto fail;
    if (nodes != Py_None) {
        if (!(out.nodes = buf(&b, nodes, 'q', in.n, 1, "nodes")) || !(out.cells = buf(&b, cells, 'q', in.n, 1, "cells")) ||
            !(out.prims = buf(&b, prims, 'q', in.n, 1, "prims")) ||
            !(out.max_siblings = buf(&b, sib, 'q', in.n, 1, "max_siblings")))
            goto fail;
    }
    tr_status rc;
    CORE_CALL_BEGIN
    rc = s->bits == 32 ? tr_intersect_f32(s->scene, a->accel, &in, &out, nthreads, &intr)
                       : tr_intersect_f64(s->scene, a->accel, &in, &out, nthreads, &intr);
    CORE_CALL_END
    release(&b);
    if (rc != TR_OK) return raise_status(rc, "");
    Py_RETURN_NONE;
fail:
    release(&b);
    return NULL;
}

/* ---- occluded(scene, accel, O, D, tnear, tfar, out_uint8, threads) ----------------------- */
static PyObject *py_occluded(PyObject *self, PyObject *args) {
    PyObject *scap, *acap, *O, *D, *tn, *tf, *blk;
    int nthreads;
    if (!PyArg_ParseTuple(args, "OOOOOOOi", &scap, &acap, &O, &D, &tn, &tf, &blk, &nthreads)) return NULL;
    scene_obj *s; accel_obj *a;
    if (get_pair(scap, acap, &s, &a) != 0) return NULL;
    buffers b = { .n = 0 };
    tr_rays_in in;
    uint8_t *blocked;
    if (rays_in(&b, O, D, tn, tf, &in) != 0 || !(blocked = buf(&b, blk, 'B', in.n, 1, "blocked"))) {
        release(&b);
        return NULL;
    }
    tr_status rc;
    CORE_CALL_BEGIN
    rc = s->bits == 32 ? tr_occluded_f32(s->scene, a->accel, &in, blocked, nthreads, &intr)
                       : tr_occluded_f64(s->scene, a->accel, &in, blocked, nthreads, &intr);
    CORE_CALL_END
    release(&b);
    if (rc != TR_OK) return raise_status(rc, "");
    Py_RETURN_NONE;
}

/* ---- spawn(scene, accel, O, D, tnear, tfar, W, out, threads) ------------------------------- */
static PyObject *py_spawn(PyObject *self, PyObject *args) {
    PyObject *scap, *acap, *O, *D, *tn, *tf, *W, *out;
    int nthreads;
    if (!PyArg_ParseTuple(args, "OOOOOOOOi", &scap, &acap, &O, &D, &tn, &tf, &W, &out, &nthreads)) return NULL;
    scene_obj *s; accel_obj *a;
    if (get_pair(scap, acap, &s, &a) != 0) return NULL;
    buffers b = { .n = 0 };
    tr_rays_in in;
    const double *w;
    double *spawn;
    if (rays_in(&b, O, D, tn, tf, &in) != 0 || !(w = buf(&b, W, 'd', 3 * in.n, 0, "new directions")) ||
        !(spawn = buf(&b, out, 'd', 3 * in.n, 1, "spawn"))) {
        release(&b);
        return NULL;
    }
    tr_status rc;
    CORE_CALL_BEGIN
    rc = s->bits == 32 ? tr_spawn_f32(s->scene, a->accel, &in, w, spawn, nthreads, &intr)
                       : tr_spawn_f64(s->scene, a->accel, &in, w, spawn, nthreads, &intr);
    CORE_CALL_END
    release(&b);
    if (rc != TR_OK) return raise_status(rc, "");
    Py_RETURN_NONE;
}

/* ---- render(scene, accel, camera[13], materials, lights, w, h, spp, depth, y0, y1, threads, image) */
static PyObject *py_render(PyObject *self, PyObject *args) {
    PyObject *scap, *acap, *cam, *mats, *lights, *image;
    int w, h, spp, depth, y0, y1, nthreads;
    double min_weight;
    if (!PyArg_ParseTuple(args, "OOOOOiiiidiiiO", &scap, &acap, &cam, &mats, &lights, &w, &h, &spp,
                          &depth, &min_weight, &y0, &y1, &nthreads, &image)) return NULL;
    scene_obj *s; accel_obj *a;
    if (get_pair(scap, acap, &s, &a) != 0) return NULL;
    if (w < 1 || h < 1 || y0 < 0 || y1 > h || y0 >= y1 || spp < 1 || depth < 0 || depth > TR_MAX_DEPTH
        || !(min_weight >= 0)) {
        PyErr_SetString(PyExc_ValueError, "render: bad size, rows, spp, depth or min_weight");
        return NULL;
    }
    int k = 1;
    while ((k + 1) * (k + 1) <= spp) k++;
    if (k * k != spp) { PyErr_SetString(PyExc_ValueError, "spp must be a square"); return NULL; }
    buffers b = { .n = 0 };
    Py_buffer mv, lv;
    const double *c;
    float *img;
    if (!(c = buf(&b, cam, 'd', 13, 0, "camera")) || !(img = buf(&b, image, 'f', 3 * (Py_ssize_t)w * h, 1, "image"))) {
        release(&b);
        return NULL;
    }
    if (get_buffer(mats, &mv, 'd', -1, 0, "materials") != 0) { release(&b); return NULL; }
    if (get_buffer(lights, &lv, 'd', -1, 0, "lights") != 0) { PyBuffer_Release(&mv); release(&b); return NULL; }
    tr_render_desc rd;
    memcpy(rd.origin, c, 3 * sizeof(double));
    memcpy(rd.forward, c + 3, 3 * sizeof(double));
    memcpy(rd.right, c + 6, 3 * sizeof(double));
    memcpy(rd.up, c + 9, 3 * sizeof(double));
    rd.tan_half_fov = c[12];
    rd.width = w; rd.height = h; rd.spp_side = k; rd.max_depth = depth;
    rd.row0 = y0; rd.row1 = y1;
    rd.min_weight = min_weight;
    rd.nmaterials = (int)(mv.len / (5 * sizeof(double))); rd.materials = mv.buf;
    rd.nlights = (int)(lv.len / (6 * sizeof(double))); rd.lights = lv.buf;
    tr_render_stats st;
    char err[TR_ERRLEN] = "";
    tr_status rc;
    CORE_CALL_BEGIN
    rc = s->bits == 32 ? tr_render_f32(s->scene, a->accel, &rd, img, &st, nthreads, err, &intr)
                       : tr_render_f64(s->scene, a->accel, &rd, img, &st, nthreads, err, &intr);
    CORE_CALL_END
    PyBuffer_Release(&mv); PyBuffer_Release(&lv);
    release(&b);
    if (rc != TR_OK) return raise_status(rc, err);
    return Py_BuildValue("{s:L,s:L,s:L,s:L,s:L,s:L,s:L,s:L}", "primary", (long long)st.primary,
                         "shadow", (long long)st.shadow, "reflected", (long long)st.reflected,
                         "refracted", (long long)st.refracted, "pruned", (long long)st.pruned,
                         "nodes_visited", (long long)st.nodes,
                         "cells_visited", (long long)st.cells, "prims_tested", (long long)st.prims);
}

static PyMethodDef methods[] = {
    { "accelerators", py_accelerators, METH_NOARGS, "registry: [(name, params)]" },
    { "scene_new", py_scene_new, METH_VARARGS, "C scene of one precision" },
    { "scene_bounds", py_scene_bounds, METH_O, "world bounds" },
    { "accel_build", py_accel_build, METH_VARARGS, "build an accelerator" },
    { "intersect", py_intersect, METH_VARARGS, "closest hits of a ray batch" },
    { "occluded", py_occluded, METH_VARARGS, "any hit of a ray batch" },
    { "spawn", py_spawn, METH_VARARGS, "offset origins of secondary rays" },
    { "render", py_render, METH_VARARGS, "Whitted render of a band of rows" },
    { NULL, NULL, 0, NULL }
};

static struct PyModuleDef module = { PyModuleDef_HEAD_INIT, "tracer._core",
                                     "C core of the tracer (see tracer/csrc/tr_core.h)", -1, methods };

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "MAX_DEPTH", TR_MAX_DEPTH) != 0) Py_CLEAR(m);
    return m;
}
