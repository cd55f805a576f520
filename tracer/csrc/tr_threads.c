/* tr_threads.c -- a minimal fork-join pool over pthreads. Work is handed out in chunks
 * through an atomic counter; each item's result depends only on the item, so results are
 * bit-identical for any thread count. */
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>

#include "tr_core.h"

typedef struct {
    int64_t n, grain;
    atomic_llong next;
    tr_range_fn fn;
    void *ctx;
} pool_job;

typedef struct { pool_job *job; int tid; } pool_arg;

static void run_chunks(pool_job *job, int tid) {
    for (;;) {
        int64_t begin = atomic_fetch_add(&job->next, job->grain);
        if (begin >= job->n) break;
        int64_t end = begin + job->grain < job->n ? begin + job->grain : job->n;
        job->fn(job->ctx, begin, end, tid);
    }
}

static void *worker(void *varg) {
    pool_arg *a = varg;
    run_chunks(a->job, a->tid);
    return NULL;
}

void tr_parallel_for(int64_t n, int64_t grain, int nthreads, tr_range_fn fn, void *ctx) {
    if (n <= 0) return;
    if (grain < 1) grain = 1;
    int64_t chunks = (n + grain - 1) / grain;
    if (nthreads > chunks) nthreads = (int)chunks;
    pool_job job = { n, grain, 0, fn, ctx };
    if (nthreads <= 1) { run_chunks(&job, 0); return; }
    pthread_t *th = malloc((nthreads - 1) * sizeof *th);
    pool_arg *args = malloc((nthreads - 1) * sizeof *args);
    int started = 0;
    if (th && args) {
        for (int t = 0; t < nthreads - 1; t++) {
            args[t] = (pool_arg){ &job, t + 1 };
            if (pthread_create(&th[t], NULL, worker, &args[t]) != 0) break;
            started++;
        }
    }
    run_chunks(&job, 0);              /* the calling thread works too */
    for (int t = 0; t < started; t++) pthread_join(th[t], NULL);
    free(th); free(args);
}
