/* tr_params.c -- accelerator lookup by name and parameter checking (precision-independent:
 * both precisions register the same names and parameters). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "tr_core.h"

int tr_accel_index(const char *name) {
    for (int i = 0; tr_accels_f64[i]; i++)
        if (strcmp(tr_accels_f64[i]->name, name) == 0) return i;
    return -1;
}

void tr_params_default(const tr_accel_info *info, tr_params *p) {
    memset(p, 0, sizeof *p);
    for (int i = 0; i < info->nparams; i++) p->v[i] = info->params[i].def;
}

void tr_stat(tr_build_stats *st, const char *name, double value) {
    for (int i = 0; i < st->n; i++)
        if (strcmp(st->name[i], name) == 0) { st->value[i] = value; return; }
    if (st->n < TR_MAX_STATS) { st->name[st->n] = name; st->value[st->n++] = value; }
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
    for (int i = 0; i < info->nparams; i++) {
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
            snprintf(err, TR_ERRLEN, "%s parameter %s must be %s in [%g, %g]", info->name, name,
                     d->type == TR_PARAM_INT ? "an integer" : "a number", d->lo, d->hi);
            return TR_ERR_VALUE;
        }
        p->v[i] = dvalue;
        return TR_OK;
    }
    int n = snprintf(err, TR_ERRLEN, "unknown parameter '%s' for accelerator %s; valid: ", name, info->name);
    for (int i = 0; i < info->nparams && n < TR_ERRLEN; i++)
        n += snprintf(err + n, TR_ERRLEN - n, "%s%s", i ? ", " : "", info->params[i].name);
    if (info->nparams == 0 && n < TR_ERRLEN) snprintf(err + n, TR_ERRLEN - n, "(none)");
    return TR_ERR_VALUE;
}
