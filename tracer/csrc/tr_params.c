/* tr_params.c -- the accelerator registry and parameter checking (precision-independent: both
 * precisions register the same names and parameters). */
#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "tr_core.h"

static tr_accel_entry registry[TR_MAX_ACCELS];
static int nregistry;

int tr_accel_count(void) { return nregistry; }
const tr_accel_entry *tr_accel_at(int index) { return &registry[index]; }

int tr_accel_index(const char *name) {
    for (int i = 0; i < nregistry; i++)
        if (strcmp(registry[i].info->name, name) == 0) return i;
    return -1;
}

/* Letters, digits and '_', not starting with a digit, at most 63 characters. */
static int valid_name(const char *s) {
    if (!s || !*s || isdigit((unsigned char)*s) || strlen(s) > 63) return 0;
    for (; *s; s++)
        if (!(isalnum((unsigned char)*s) || *s == '_')) return 0;
    return 1;
}

static int count_choices(const char *choices) {
    int n = 1;
    for (const char *c = choices; *c; c++) n += *c == '|';
    return n;
}

tr_status tr_accel_info_check(const tr_accel_info *info, int *nparams, char *err) {
    if (!info || !valid_name(info->name)) {
        snprintf(err, TR_ERRLEN, "accelerator name %s%s%s is not a valid name (letters, digits, '_')",
                 info && info->name ? "'" : "", info && info->name ? info->name : "(null)",
                 info && info->name ? "'" : "");
        return TR_ERR_VALUE;
    }
    const char *name = info->name;
    if (!info->doc || !info->params) {
        snprintf(err, TR_ERRLEN, "accelerator '%s' has no %s", name, info->doc ? "parameter table" : "doc string");
        return TR_ERR_VALUE;
    }
    for (int k = 0; info->counters && info->counters[k]; k++) {
        if (k == TR_MAX_EXTRA_COUNTERS || !valid_name(info->counters[k])) {
            snprintf(err, TR_ERRLEN, "accelerator '%s': %s", name, k == TR_MAX_EXTRA_COUNTERS
                     ? "more than TR_MAX_EXTRA_COUNTERS extra counters (or no NULL at their end)"
                     : "an extra counter's name is not a valid name");
            return TR_ERR_VALUE;
        }
    }
    int n = 0;
    while (n < TR_MAX_PARAMS && info->params[n].name) n++;
    if (n == TR_MAX_PARAMS && info->params[n].name) {
        snprintf(err, TR_ERRLEN, "accelerator '%s': its parameter table has no TR_PARAM_END within "
                 "%d entries", name, TR_MAX_PARAMS);
        return TR_ERR_VALUE;
    }
    for (int i = 0; i < n; i++) {
        const tr_param_def *d = &info->params[i];
        const char *bad = NULL;
        if (!valid_name(d->name)) bad = "is not a valid name";
        for (int j = 0; j < i && !bad; j++)
            if (strcmp(info->params[j].name, d->name) == 0) bad = "appears twice";
        if (!bad && d->type == TR_PARAM_CHOICE) {
            if (!d->choices || !d->choices[0]) bad = "is a choice without choices";
            else if (!(d->def >= 0 && d->def < count_choices(d->choices) && d->def == floor(d->def)))
                bad = "has a default that is not the index of a choice";
        } else if (!bad && (d->type == TR_PARAM_INT || d->type == TR_PARAM_REAL)) {
            if (!(isfinite(d->def) && d->lo <= d->def && d->def <= d->hi)) bad = "has a default outside [lo, hi]";
            else if (d->type == TR_PARAM_INT && d->def != floor(d->def)) bad = "is an integer with a fractional default";
        } else if (!bad) {
            bad = "has an unknown type";
        }
        if (bad) {
            snprintf(err, TR_ERRLEN, "accelerator '%s': parameter %d ('%s') %s", name, i,
                     d->name ? d->name : "(null)", bad);
            return TR_ERR_VALUE;
        }
    }
    *nparams = n;
    return TR_OK;
}

tr_status tr_registry_check_lists(const tr_accel_info *const *f32, const tr_accel_info *const *f64,
                                  char *err) {
    int i = 0;
    for (; f32[i] || f64[i]; i++) {
        if (!f32[i] || !f64[i] || strcmp(f32[i]->name ? f32[i]->name : "", f64[i]->name ? f64[i]->name : "")) {
            snprintf(err, TR_ERRLEN, "built-in registry: entry %d differs between float32 (%s) and "
                     "float64 (%s)", i, f32[i] ? f32[i]->name : "end", f64[i] ? f64[i]->name : "end");
            return TR_ERR_INTERNAL;
        }
        int np;
        if (tr_accel_info_check(f64[i], &np, err) != TR_OK) return TR_ERR_INTERNAL;
        for (int j = 0; j < i; j++)
            if (strcmp(f64[j]->name, f64[i]->name) == 0) {
                snprintf(err, TR_ERRLEN, "built-in registry: accelerator '%s' is listed twice "
                         "(entries %d and %d)", f64[i]->name, j, i);
                return TR_ERR_INTERNAL;
            }
        if (tr_accel_index(f64[i]->name) >= 0) {
            snprintf(err, TR_ERRLEN, "built-in registry: accelerator '%s' is already registered",
                     f64[i]->name);
            return TR_ERR_INTERNAL;
        }
    }
    if (nregistry + i > TR_MAX_ACCELS) {
        snprintf(err, TR_ERRLEN, "built-in registry: more than %d accelerators", TR_MAX_ACCELS);
        return TR_ERR_INTERNAL;
    }
    return TR_OK;
}

tr_status tr_registry_add(const tr_accel_info *info, tr_accel_kind kind, const void *impl32,
                          const void *impl64, const char *origin, char *err) {
    int np;
    tr_status rc = tr_accel_info_check(info, &np, err);
    if (rc != TR_OK) return rc;
    const int old = tr_accel_index(info->name);
    if (old >= 0) {
        snprintf(err, TR_ERRLEN, "accelerator '%s' is already registered (%s); choose another name",
                 info->name, registry[old].origin);
        return TR_ERR_VALUE;
    }
    if (nregistry == TR_MAX_ACCELS) {
        snprintf(err, TR_ERRLEN, "cannot register '%s': the registry holds at most %d accelerators",
                 info->name, TR_MAX_ACCELS);
        return TR_ERR_VALUE;
    }
    tr_accel_entry *e = &registry[nregistry];
    e->info = info; e->nparams = np; e->kind = kind;
    e->impl[0] = impl32; e->impl[1] = impl64;
    snprintf(e->origin, sizeof e->origin, "%s", origin);
    nregistry++;
    return TR_OK;
}

tr_status tr_registry_init(char *err) {
    if (nregistry > 0) return TR_OK;
    tr_status rc = tr_registry_check_lists(tr_accels_f32, tr_accels_f64, err);
    for (int i = 0; rc == TR_OK && tr_accels_f64[i]; i++)
        rc = tr_registry_add(tr_accels_f64[i], TR_ACCEL_BUILTIN, tr_accels_f32[i], tr_accels_f64[i],
                             "built-in", err);
    return rc;
}

static int param_count(const tr_accel_info *info) {
    int n = 0;
    while (n < TR_MAX_PARAMS && info->params[n].name) n++;
    return n;
}

void tr_params_default(const tr_accel_info *info, tr_params *p) {
    memset(p, 0, sizeof *p);
    p->info = info;
    for (int i = 0; i < param_count(info); i++) p->v[i] = info->params[i].def;
}

/* Index of `value` in "a|b|c", or -1. */
static int choice_index(const char *choices, const char *value) {
    int idx = 0;
    size_t len = strlen(value);
    for (const char *c = choices; *c; idx++) {
        const char *bar = strchr(c, '|');
        size_t n = bar ? (size_t)(bar - c) : strlen(c);
        if (n == len && strncmp(c, value, n) == 0) return idx;
        if (!bar) break;
        c = bar + 1;
    }
    return -1;
}

tr_status tr_param_set(const tr_accel_info *info, tr_params *p, const char *name,
                       const char *svalue, double dvalue, int is_string, char *err) {
    const int np = param_count(info);
    for (int i = 0; i < np; i++) {
        const tr_param_def *d = &info->params[i];
        if (strcmp(d->name, name) != 0) continue;
        if (d->type == TR_PARAM_CHOICE) {
            int idx = is_string ? choice_index(d->choices, svalue) : -1;
            if (idx < 0) {
                snprintf(err, TR_ERRLEN, "%s parameter %s must be one of %s, got %s%s%s",
                         info->name, name, d->choices, is_string ? "'" : "",
                         is_string ? svalue : "a number", is_string ? "'" : "");
                return TR_ERR_VALUE;
            }
            p->v[i] = idx;
            return TR_OK;
        }
        if (is_string || !isfinite(dvalue) ||
            (d->type == TR_PARAM_INT && dvalue != floor(dvalue)) || dvalue < d->lo || dvalue > d->hi) {
            snprintf(err, TR_ERRLEN, "%s parameter %s must be %s in [%g, %g], got %s%s%s", info->name,
                     name, d->type == TR_PARAM_INT ? "an integer" : "a number", d->lo, d->hi,
                     is_string ? "'" : "", is_string ? svalue : "", is_string ? "'" : "");
            if (!is_string) {
                size_t k = strlen(err);
                snprintf(err + k, TR_ERRLEN - k, "%g", dvalue);
            }
            return TR_ERR_VALUE;
        }
        p->v[i] = dvalue;
        return TR_OK;
    }
    int n = snprintf(err, TR_ERRLEN, "unknown parameter '%s' for accelerator %s; valid: ", name, info->name);
    for (int i = 0; i < np && n < TR_ERRLEN; i++)
        n += snprintf(err + n, TR_ERRLEN - n, "%s%s", i ? ", " : "", info->params[i].name);
    if (np == 0 && n < TR_ERRLEN) snprintf(err + n, TR_ERRLEN - n, "(none)");
    return TR_ERR_VALUE;
}
