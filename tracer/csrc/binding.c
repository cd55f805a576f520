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
#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include "tr_core.h"

/* A C scene and the buffers of the arrays it reads in place (its meshes' vertices, faces and
 * normals, which it does not copy: tr_scene.c), held until the capsule dies. */
typedef struct { int bits; void *scene; Py_buffer *views; int nviews; } scene_obj;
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

/* A mesh's vertices: float64, or float32 as a float32 mesh was given (Scene.add_mesh). */
static int get_vertices(PyObject *obj, Py_buffer *view) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyErr_SetString(PyExc_ValueError, "vertices: expected a C-contiguous readable buffer");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if ((f[0] == 'd' || f[0] == 'f') && f[1] == 0 && view->len % (3 * view->itemsize) == 0) return 0;
    PyErr_Format(PyExc_ValueError, "vertices: expected float64 or float32 items, got '%s'", view->format);
    PyBuffer_Release(view);
    return -1;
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
    for (int i = 0; i < s->nviews; i++) PyBuffer_Release(&s->views[i]);
    PyMem_Free(s->views);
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

/* ---- accelerators() -> [(name, doc, origin, [(param, type, default, lo, hi, choices, doc), ...],
 * (extra counter names))] in registry order. */
static PyObject *py_accelerators(PyObject *self, PyObject *noargs) {
    PyObject *list = PyList_New(0);
    if (!list) return NULL;
    static const char *types[] = { "int", "real", "choice" };
    for (int i = 0; i < tr_accel_count(); i++) {
        const tr_accel_entry *e = tr_accel_at(i);
        const tr_accel_info *info = e->info;
        PyObject *params = PyList_New(0);
        if (!params) { Py_DECREF(list); return NULL; }
        for (int k = 0; k < e->nparams; k++) {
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
            PyObject *item = Py_BuildValue("(ssNddzs)", d->name, types[d->type], def, d->lo, d->hi,
                                           d->choices, d->doc ? d->doc : "");
            if (!item || PyList_Append(params, item) != 0) {
                Py_XDECREF(item); Py_DECREF(params); Py_DECREF(list); return NULL;
            }
            Py_DECREF(item);
        }
        PyObject *counters = PyTuple_New(0);
        for (int k = 0; counters && info->counters && info->counters[k]; k++) {
            PyObject *name = PyUnicode_FromString(info->counters[k]);
            if (!name || _PyTuple_Resize(&counters, k + 1) != 0) { Py_XDECREF(name); Py_CLEAR(counters); break; }
            PyTuple_SET_ITEM(counters, k, name);
        }
        if (!counters) { Py_DECREF(params); Py_DECREF(list); return NULL; }
        PyObject *entry = Py_BuildValue("(sssNN)", info->name, info->doc, e->origin, params, counters);
        if (!entry || PyList_Append(list, entry) != 0) { Py_XDECREF(entry); Py_DECREF(list); return NULL; }
        Py_DECREF(entry);
    }
    return list;
}

/* The heap's free top goes back to the system after a build or a C scene (PyInit__core):
 * their temporaries below the mmap threshold would otherwise stay resident. */
static void trim_after_build(void) {
#if defined(__GLIBC__)
    malloc_trim(0);
#endif
}

/* ---- scene_new(bits, [(kind, id, smooth, verts, faces, vnormals, params), ...][, threads]) -- */
static PyObject *py_scene_new(PyObject *self, PyObject *args) {
    int bits, nthreads = 1;
    PyObject *geoms;
    if (!PyArg_ParseTuple(args, "iO!|i", &bits, &PyList_Type, &geoms, &nthreads)) return NULL;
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
            if (get_vertices(verts, &views[nviews]) != 0) goto done;
            if (views[nviews].itemsize == sizeof(float)) d->verts32 = views[nviews].buf;
            else d->verts = views[nviews].buf;
            d->nverts = views[nviews].len / (3 * views[nviews].itemsize);
            nviews++;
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
    rc = bits == 32 ? tr_scene_new_f32(&sd, nthreads, &scene, err) : tr_scene_new_f64(&sd, nthreads, &scene, err);
    trim_after_build();
    Py_END_ALLOW_THREADS
    if (rc != TR_OK) { raise_status(rc, err); goto done; }
    scene_obj *so = PyMem_Malloc(sizeof *so);
    if (!so) {
        if (bits == 32) tr_scene_free_f32(scene); else tr_scene_free_f64(scene);
        PyErr_NoMemory(); goto done;
    }
    so->bits = bits; so->scene = scene; so->views = views; so->nviews = nviews;
    result = PyCapsule_New(so, "tracer.scene", scene_destructor);
    if (!result) {
        if (bits == 32) tr_scene_free_f32(scene); else tr_scene_free_f64(scene);
        PyMem_Free(so);
    } else {
        views = NULL; nviews = 0;        /* the capsule holds them now */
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

/* The registry entry of `name`, or NULL with a ValueError listing the valid names. */
static const tr_accel_entry *find_accel(const char *name) {
    int index = tr_accel_index(name);
    if (index >= 0) return tr_accel_at(index);
    PyObject *names = PyUnicode_FromString("");
    for (int i = 0; i < tr_accel_count() && names; i++) {
        PyObject *n = PyUnicode_FromFormat("%U%s%s", names, i ? ", " : "", tr_accel_at(i)->info->name);
        Py_DECREF(names); names = n;
    }
    if (names) {
        PyErr_Format(PyExc_ValueError, "unknown accelerator '%s'; valid: %U", name, names);
        Py_DECREF(names);
    }
    return NULL;
}

/* Defaults, then the values of a {name: value} dict, checked against the table. */
static int parse_params(const tr_accel_info *info, PyObject *pdict, tr_params *p) {
    tr_params_default(info, p);
    char err[TR_ERRLEN] = "";
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    while (PyDict_Next(pdict, &pos, &key, &value)) {
        const char *k = PyUnicode_AsUTF8(key);
        if (!k) return -1;
        tr_status rc;
        if (PyUnicode_Check(value)) {
            const char *v = PyUnicode_AsUTF8(value);
            if (!v) return -1;
            rc = tr_param_set(info, p, k, v, 0, 1, err);
        } else if (PyBool_Check(value) || !PyNumber_Check(value)) {
            PyObject *r = PyObject_Repr(value);
            rc = tr_param_set(info, p, k, r ? PyUnicode_AsUTF8(r) : "?", 0, 1, err);
            Py_XDECREF(r);
        } else {
            double d = PyFloat_AsDouble(value);
            if (d == -1.0 && PyErr_Occurred()) return -1;
            rc = tr_param_set(info, p, k, NULL, d, 0, err);
        }
        if (rc != TR_OK) { raise_status(rc, err); return -1; }
    }
    return 0;
}

/* A new accelerator capsule and the stats dict: (capsule, stats). Takes ownership of accel. */
static PyObject *accel_result(scene_obj *s, PyObject *scap, void *accel, const tr_build_stats *st) {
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
    for (int i = 0; stats && i < st->n; i++) {
        PyObject *v = PyFloat_FromDouble(st->value[i]);
        if (!v || PyDict_SetItemString(stats, st->name[i], v) != 0) { Py_XDECREF(v); Py_CLEAR(stats); break; }
        Py_DECREF(v);
    }
    if (!stats) { Py_DECREF(cap); return NULL; }
    return Py_BuildValue("(NN)", cap, stats);
}

/* ---- accel_build(scene, name, params, threads=1) -> (capsule, stats) ---------------------- */
static PyObject *py_accel_build(PyObject *self, PyObject *args) {
    PyObject *scap, *pdict;
    const char *name;
    int nthreads = 1;
    if (!PyArg_ParseTuple(args, "OsO!|i", &scap, &name, &PyDict_Type, &pdict, &nthreads)) return NULL;
    scene_obj *s = as_scene(scap);
    if (!s) return NULL;
    const tr_accel_entry *e = find_accel(name);
    if (!e) return NULL;
    if (e->kind == TR_ACCEL_PYTHON) {
        PyErr_Format(PyExc_ValueError, "accelerator '%s' is built in Python (Scene.build calls its "
                     "build function, then tree_build)", name);
        return NULL;
    }
    tr_params p;
    if (parse_params(e->info, pdict, &p) != 0) return NULL;
    const int index = tr_accel_index(name);
    char err[TR_ERRLEN] = "";
    tr_build_stats st = { 0 };
    void *accel = NULL;
    tr_status rc;
    Py_BEGIN_ALLOW_THREADS
    rc = s->bits == 32 ? tr_accel_build_f32(s->scene, index, &p, nthreads, &accel, &st, err)
                       : tr_accel_build_f64(s->scene, index, &p, nthreads, &accel, &st, err);
    trim_after_build();
    Py_END_ALLOW_THREADS
    if (rc != TR_OK) return raise_status(rc, err);
    return accel_result(s, scap, accel, &st);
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

/* ---- intersect(scene, accel, O, D, tnear, tfar, t, geom, prim, u, v, ng, nodes, cells, prims, extra, threads);
 * extra: (n, TR_MAX_EXTRA_COUNTERS) int64, the accelerator's own counters */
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
            !(out.extra = buf(&b, sib, 'q', TR_MAX_EXTRA_COUNTERS * in.n, 1, "extra counters")))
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

/* ---- render(scene, accel, camera[13], materials, lights, w, h, spp, depth, y0, y1, threads, image)
 * image: the band of rows y0 .. y1 - 1 only, (y1 - y0) * w * 3 floats */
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
    long long k = 1;                  /* 64-bit: (k + 1)^2 must not overflow for spp near INT_MAX */
    while ((k + 1) * (k + 1) <= spp) k++;
    if (k * k != spp) { PyErr_SetString(PyExc_ValueError, "spp must be a square"); return NULL; }
    buffers b = { .n = 0 };
    Py_buffer mv, lv;
    const double *c;
    float *img;
    if (!(c = buf(&b, cam, 'd', 13, 0, "camera")) || !(img = buf(&b, image, 'f', 3 * (Py_ssize_t)w * (y1 - y0), 1, "image"))) {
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
    rd.width = w; rd.height = h; rd.spp_side = (int)k; rd.max_depth = depth;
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

/* ---- prim_bounds(scene) -> (N, 2, 3) float64 bytes: each primitive's box as the core sees it */
static PyObject *py_prim_bounds(PyObject *self, PyObject *cap) {
    scene_obj *s = as_scene(cap);
    if (!s) return NULL;
    const int64_t n = s->bits == 32 ? tr_scene_nprims_f32(s->scene) : tr_scene_nprims_f64(s->scene);
    PyObject *out = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(6 * n * sizeof(double)));
    if (!out) return NULL;
    double *p = (double *)PyBytes_AS_STRING(out);
    if (s->bits == 32) tr_scene_prim_bounds_f32(s->scene, p); else tr_scene_prim_bounds_f64(s->scene, p);
    return out;
}

/* ---- accelerators from Python and from other packages (tracer/registry.py) ---------------- */

/* params(name, values) -> {param: value} with every parameter, checked (choices as strings). */
static PyObject *py_params(PyObject *self, PyObject *args) {
    const char *name;
    PyObject *pdict;
    if (!PyArg_ParseTuple(args, "sO!", &name, &PyDict_Type, &pdict)) return NULL;
    const tr_accel_entry *e = find_accel(name);
    if (!e) return NULL;
    tr_params p;
    if (parse_params(e->info, pdict, &p) != 0) return NULL;
    PyObject *out = PyDict_New();
    for (int k = 0; out && k < e->nparams; k++) {
        const tr_param_def *d = &e->info->params[k];
        PyObject *v;
        if (d->type == TR_PARAM_CHOICE) {
            const char *c = d->choices;
            for (int j = 0; j < (int)p.v[k] && c; j++) { c = strchr(c, '|'); if (c) c++; }
            const char *bar = c ? strchr(c, '|') : NULL;
            v = PyUnicode_FromStringAndSize(c ? c : "", c ? (bar ? bar - c : (Py_ssize_t)strlen(c)) : 0);
        } else {
            v = d->type == TR_PARAM_INT ? PyLong_FromDouble(p.v[k]) : PyFloat_FromDouble(p.v[k]);
        }
        if (!v || PyDict_SetItemString(out, d->name, v) != 0) { Py_XDECREF(v); Py_CLEAR(out); }
        else Py_DECREF(v);
    }
    return out;
}

/* A copy of a Python string that lives as long as the process (registry entries never go). */
static const char *keep_string(PyObject *str) {
    const char *s = PyUnicode_AsUTF8(str);
    if (!s) return NULL;
    char *copy = PyMem_RawMalloc(strlen(s) + 1);
    if (!copy) { PyErr_NoMemory(); return NULL; }
    strcpy(copy, s);
    return copy;
}

/* register_python(name, doc, [(param, type, default, lo, hi, choices or None, doc), ...]) */
static PyObject *py_register_python(PyObject *self, PyObject *args) {
    PyObject *name, *doc, *plist;
    if (!PyArg_ParseTuple(args, "UUO!", &name, &doc, &PyList_Type, &plist)) return NULL;
    const Py_ssize_t np = PyList_GET_SIZE(plist);
    if (np > TR_MAX_PARAMS - 1) {
        PyErr_Format(PyExc_ValueError, "params: at most %d parameters, got %zd", TR_MAX_PARAMS - 1, np);
        return NULL;
    }
    tr_param_def *defs = PyMem_RawCalloc(np + 1, sizeof *defs);
    tr_accel_info *info = PyMem_RawCalloc(1, sizeof *info);
    if (!defs || !info) { PyMem_RawFree(defs); PyMem_RawFree(info); return PyErr_NoMemory(); }
    for (Py_ssize_t k = 0; k < np; k++) {
        PyObject *pname, *pdoc, *choices;
        int type;
        tr_param_def *d = &defs[k];
        if (!PyArg_ParseTuple(PyList_GET_ITEM(plist, k), "UidddOU", &pname, &type, &d->def, &d->lo,
                              &d->hi, &choices, &pdoc)) goto fail;
        d->type = (tr_param_type)type;
        if (!(d->name = keep_string(pname)) || !(d->doc = keep_string(pdoc))) goto fail;
        if (choices != Py_None && !(d->choices = keep_string(choices))) goto fail;
    }
    info->params = defs;
    if (!(info->name = keep_string(name)) || !(info->doc = keep_string(doc))) goto fail;
    char err[TR_ERRLEN] = "";
    tr_status rc = tr_registry_add(info, TR_ACCEL_PYTHON, NULL, NULL, "Python, tr.register_accelerator", err);
    if (rc != TR_OK) { PyErr_Format(PyExc_ValueError, "tr.register_accelerator: %s", err); goto fail; }
    Py_RETURN_NONE;
fail:   /* the strings already copied are a few bytes: kept */
    PyMem_RawFree(defs); PyMem_RawFree(info);
    return NULL;
}

/* register_plugin(capsule, origin) -> name: a tr_plugin from another package (tracer/accel.h). */
static PyObject *py_register_plugin(PyObject *self, PyObject *args) {
    PyObject *cap;
    const char *origin;
    if (!PyArg_ParseTuple(args, "Os", &cap, &origin)) return NULL;
    if (!PyCapsule_IsValid(cap, TR_PLUGIN_CAPSULE)) {
        PyErr_Format(PyExc_ValueError, "%s: expected a PyCapsule named '%s' holding a tr_plugin, "
                     "got %R", origin, TR_PLUGIN_CAPSULE, cap);
        return NULL;
    }
    const tr_plugin *pl = PyCapsule_GetPointer(cap, TR_PLUGIN_CAPSULE);
    if (!pl) return NULL;
    if (pl->abi_version != TR_ACCEL_ABI_VERSION) {
        PyErr_Format(PyExc_ValueError, "%s: built against tracer accelerator ABI %d, but this tracer "
                     "has ABI %d; rebuild the package against this tracer (tracer.get_include())",
                     origin, pl->abi_version, TR_ACCEL_ABI_VERSION);
        return NULL;
    }
    if (pl->sizes[0] != (int)sizeof(tr_plugin) || pl->sizes[1] != (int)sizeof(tr_counters) ||
        pl->sizes[2] != (int)sizeof(tr_ray_f64)) {
        PyErr_Format(PyExc_ValueError, "%s: built against another copy of tracer/accel.h (sizes %d, %d, "
                     "%d; this tracer: %d, %d, %d); rebuild it against tracer.get_include()", origin,
                     pl->sizes[0], pl->sizes[1], pl->sizes[2], (int)sizeof(tr_plugin),
                     (int)sizeof(tr_counters), (int)sizeof(tr_ray_f64));
        return NULL;
    }
    if (!pl->f32.build || !pl->f32.intersect || !pl->f32.occluded || !pl->f32.free ||
        !pl->f64.build || !pl->f64.intersect || !pl->f64.occluded || !pl->f64.free) {
        PyErr_Format(PyExc_ValueError, "%s: its tr_plugin table has a NULL function", origin);
        return NULL;
    }
    char err[TR_ERRLEN] = "";
    tr_status rc = tr_registry_add(&pl->info, TR_ACCEL_PLUGIN, pl, pl, origin, err);
    if (rc != TR_OK) {
        PyErr_Format(PyExc_ValueError, "%s: %s", origin, err);
        return NULL;
    }
    return PyUnicode_FromString(pl->info.name);
}

/* tree_build(scene, lo, hi, first, count, prims) -> (capsule, stats); a bad tree: ValueError. */
static PyObject *py_tree_build(PyObject *self, PyObject *args) {
    PyObject *scap, *lo, *hi, *first, *count, *prims;
    if (!PyArg_ParseTuple(args, "OOOOOO", &scap, &lo, &hi, &first, &count, &prims)) return NULL;
    scene_obj *s = as_scene(scap);
    if (!s) return NULL;
    buffers b = { .n = 0 };
    Py_buffer probe;
    if (get_buffer(first, &probe, 'q', -1, 0, "first") != 0) return NULL;
    tr_tree_desc t;
    t.nnodes = probe.len / (Py_ssize_t)sizeof(int64_t);
    PyBuffer_Release(&probe);
    if (get_buffer(prims, &probe, 'q', -1, 0, "prims") != 0) return NULL;
    t.nrefs = probe.len / (Py_ssize_t)sizeof(int64_t);
    PyBuffer_Release(&probe);
    if (!(t.lo = buf(&b, lo, 'd', 3 * t.nnodes, 0, "lo")) || !(t.hi = buf(&b, hi, 'd', 3 * t.nnodes, 0, "hi")) ||
        !(t.first = buf(&b, first, 'q', t.nnodes, 0, "first")) ||
        !(t.count = buf(&b, count, 'q', t.nnodes, 0, "count")) ||
        !(t.prims = buf(&b, prims, 'q', t.nrefs, 0, "prims"))) {
        release(&b);
        return NULL;
    }
    char err[TR_ERRLEN] = "";
    tr_build_stats st = { 0 };
    void *accel = NULL;
    tr_status rc;
    Py_BEGIN_ALLOW_THREADS
    rc = s->bits == 32 ? tr_tree_build_f32(s->scene, &t, &accel, &st, err)
                       : tr_tree_build_f64(s->scene, &t, &accel, &st, err);
    Py_END_ALLOW_THREADS
    release(&b);
    if (rc != TR_OK) return raise_status(rc, err);
    return accel_result(s, scap, accel, &st);
}

/* ---- _registry_check(case): the import-time registry checks on deliberately bad built-in
 * lists (tests/test_registry.py); returns the error message. */
static const tr_param_def bad_unterminated[TR_MAX_PARAMS + 1] = {
    { "p0" }, { "p1" }, { "p2" }, { "p3" }, { "p4" }, { "p5" }, { "p6" }, { "p7" }, { "p8" },
    { "p9" }, { "p10" }, { "p11" }, { "p12" }, { "p13" }, { "p14" }, { "p15" }, { "p16" } };
static const tr_param_def bad_twice[] = {
    { "size", TR_PARAM_INT, 1, 0, 9, NULL, "" }, { "size", TR_PARAM_INT, 1, 0, 9, NULL, "" }, TR_PARAM_END };
static const tr_param_def bad_default[] = { { "size", TR_PARAM_INT, 10, 0, 9, NULL, "" }, TR_PARAM_END };
static const tr_param_def good_params[] = { TR_PARAM_END };
static const char *const bad_counters[] = { "a", "b", "c", "d", "e", NULL };
static const tr_accel_info bad_infos[] = {
    { "unterminated", "", bad_unterminated }, { "twice", "", bad_twice }, { "baddefault", "", bad_default },
    { "dup", "", good_params }, { "bvh", "", good_params }, { "counters", "", good_params, bad_counters } };

static PyObject *py_registry_check(PyObject *self, PyObject *arg) {
    const char *which = PyUnicode_AsUTF8(arg);
    if (!which) return NULL;
    const tr_accel_info *i0 = &bad_infos[0], *i1 = &bad_infos[1], *i2 = &bad_infos[2], *i3 = &bad_infos[3],
                        *i4 = &bad_infos[4], *i5 = &bad_infos[5];
    const tr_accel_info *unterminated[] = { i0, NULL }, *twice[] = { i1, NULL }, *baddef[] = { i2, NULL },
                        *dup[] = { i3, i3, NULL }, *taken[] = { i4, NULL }, *shorter[] = { i3, NULL },
                        *longer[] = { i3, i2, NULL }, *counters[] = { i5, NULL };
    const tr_accel_info *const *f32, *const *f64;
    if (!strcmp(which, "unterminated")) f32 = f64 = unterminated;
    else if (!strcmp(which, "duplicate_param")) f32 = f64 = twice;
    else if (!strcmp(which, "bad_default")) f32 = f64 = baddef;
    else if (!strcmp(which, "duplicate")) f32 = f64 = dup;
    else if (!strcmp(which, "taken")) f32 = f64 = taken;
    else if (!strcmp(which, "precisions_differ")) { f32 = longer; f64 = shorter; }
    else if (!strcmp(which, "too_many_counters")) f32 = f64 = counters;
    else {
        PyErr_Format(PyExc_ValueError, "case must be unterminated, duplicate_param, bad_default, "
                     "duplicate, taken, precisions_differ or too_many_counters, got '%s'", which);
        return NULL;
    }
    char err[TR_ERRLEN] = "";
    if (tr_registry_check_lists(f32, f64, err) == TR_OK) Py_RETURN_NONE;
    return PyUnicode_FromString(err);
}

/* The instruction set a BVH built now would use (tr_isa.c: TR_ISA or the widest supported). */
static PyObject *py_isa(PyObject *self, PyObject *noargs) {
    char err[TR_ERRLEN] = "";
    const int isa = tr_isa_select(err);
    if (isa < 0) { PyErr_SetString(PyExc_ValueError, err); return NULL; }
    return PyUnicode_FromString(tr_isa_name(isa));
}

/* The instruction sets this build and CPU can run, narrowest first. */
static PyObject *py_isas(PyObject *self, PyObject *noargs) {
    PyObject *out = PyList_New(0);
    for (int isa = 0; out && isa < TR_ISA_COUNT; isa++) {
        if (!tr_isa_supported(isa)) continue;
        PyObject *name = PyUnicode_FromString(tr_isa_name(isa));
        if (!name || PyList_Append(out, name) < 0) Py_CLEAR(out);
        Py_XDECREF(name);
    }
    return out;
}

static PyMethodDef methods[] = {
    { "isa", py_isa, METH_NOARGS, "the BVH's instruction set for a build now (TR_ISA or the widest)" },
    { "isas", py_isas, METH_NOARGS, "the instruction sets this build and CPU support" },
    { "accelerators", py_accelerators, METH_NOARGS, "registry: [(name, params)]" },
    { "scene_new", py_scene_new, METH_VARARGS, "C scene of one precision" },
    { "scene_bounds", py_scene_bounds, METH_O, "world bounds" },
    { "accel_build", py_accel_build, METH_VARARGS, "build an accelerator" },
    { "prim_bounds", py_prim_bounds, METH_O, "per-primitive bounds as the core sees them" },
    { "params", py_params, METH_VARARGS, "an accelerator's checked parameters" },
    { "register_python", py_register_python, METH_VARARGS, "register a Python-built accelerator" },
    { "register_plugin", py_register_plugin, METH_VARARGS, "register a tr_plugin capsule" },
    { "tree_build", py_tree_build, METH_VARARGS, "check and take a Python-built tree" },
    { "_registry_check", py_registry_check, METH_O, "the registry checks on bad lists (tests)" },
    { "intersect", py_intersect, METH_VARARGS, "closest hits of a ray batch" },
    { "occluded", py_occluded, METH_VARARGS, "any hit of a ray batch" },
    { "spawn", py_spawn, METH_VARARGS, "offset origins of secondary rays" },
    { "render", py_render, METH_VARARGS, "Whitted render of a band of rows" },
    { NULL, NULL, 0, NULL }
};

static struct PyModuleDef module = { PyModuleDef_HEAD_INIT, "tracer._core",
                                     "C core of the tracer (see tracer/csrc/tr_core.h)", -1, methods };

PyMODINIT_FUNC PyInit__core(void) {
    char err[TR_ERRLEN] = "";
#if defined(__GLIBC__)
    /* Blocks of 4 MiB and more (a build's records, boxes, trees) are mapped and unmapped on
     * their own. glibc's default threshold adapts upward to the largest block freed, after
     * which such blocks come from the heap, where freed ones stay resident under later ones:
     * the process would keep a float64 build's temporaries (and `build_memory` would not
     * describe the peak). Freed memory at the top of the heap goes back to the system only
     * beyond 64 MiB: at the default (128 KiB once the threshold above is set), each query's
     * output arrays (3 MB for 50,000 rays) were returned on free and faulted in again by the
     * next call, 600 page faults a call, half its time. A build, whose temporaries should not
     * stay, trims the heap after it (trim_after_build). */
    mallopt(M_MMAP_THRESHOLD, 4 << 20);
    mallopt(M_TRIM_THRESHOLD, 64 << 20);
#endif
    if (tr_registry_init(err) != TR_OK) {   /* a malformed built-in table: never a crash later */
        PyErr_Format(PyExc_ImportError, "tracer._core: %s", err);
        return NULL;
    }
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "MAX_EXTRA_COUNTERS", TR_MAX_EXTRA_COUNTERS) != 0) Py_CLEAR(m);
    if (m && PyModule_AddIntConstant(m, "MAX_DEPTH", TR_MAX_DEPTH) != 0) Py_CLEAR(m);
    return m;
}
