/* tr_threads.c -- a minimal fork-join pool over pthreads. Work is handed out in chunks
 * through an atomic counter; each item's result depends only on the item, so results are
 * bit-identical for any thread count.
 *
 * Three ways to run (tr_core.h): on the caller plus nthreads - 1 workers (the default); on
 * nthreads workers with a given stack size while the caller waits (the renderer, whose
 * recursion depth the caller's stack may not hold); on nthreads workers while the caller
 * waits and polls for an interruption (Ctrl-C), which cancels the chunks not yet started. */
#include <errno.h>
#include <pthread.h>
#include <stdlib.h>
#include <time.h>

#include "tr_core.h"

typedef struct {
    int64_t n, grain;
    atomic_llong next;
    tr_range_fn fn;
    void *ctx;
    atomic_int *cancel;          /* NULL, or checked before every chunk */
    pthread_mutex_t lock;        /* guards running; done signals running == 0 */
    pthread_cond_t done;
    int running;
} pool_job;

typedef struct { pool_job *job; int tid; } pool_arg;

static void run_chunks(pool_job *job, int tid) {
    for (;;) {
        if (job->cancel && atomic_load_explicit(job->cancel, memory_order_relaxed)) break;
        int64_t begin = atomic_fetch_add(&job->next, job->grain);
        if (begin >= job->n) break;
        int64_t end = begin + job->grain < job->n ? begin + job->grain : job->n;
        job->fn(job->ctx, begin, end, tid);
    }
}

static void *worker(void *varg) {
    pool_arg *a = varg;
    run_chunks(a->job, a->tid);
    pthread_mutex_lock(&a->job->lock);
    if (--a->job->running == 0) pthread_cond_signal(&a->job->done);
    pthread_mutex_unlock(&a->job->lock);
    return NULL;
}

/* The caller's wait while `polled` workers run: every TR_POLL_MS, intr->poll. */
static void wait_polling(pool_job *job, tr_interrupt *intr) {
    pthread_mutex_lock(&job->lock);
    while (job->running > 0) {
        struct timespec until;
        timespec_get(&until, TIME_UTC);           /* CLOCK_REALTIME, as timedwait expects */
        until.tv_nsec += TR_POLL_MS * 1000000L;
        if (until.tv_nsec >= 1000000000L) { until.tv_sec++; until.tv_nsec -= 1000000000L; }
        const int rc = pthread_cond_timedwait(&job->done, &job->lock, &until);
        if (rc == ETIMEDOUT && job->running > 0 && !atomic_load(&intr->cancel)) {
            pthread_mutex_unlock(&job->lock);
            if (intr->poll(intr->ctx)) atomic_store(&intr->cancel, 1);
            pthread_mutex_lock(&job->lock);
        }
    }
    pthread_mutex_unlock(&job->lock);
}

tr_status tr_parallel_for(int64_t n, int64_t grain, int nthreads, size_t stack, tr_range_fn fn,
                          void *ctx, tr_interrupt *intr) {
    if (n <= 0) return TR_OK;
    if (grain < 1) grain = 1;
    int64_t chunks = (n + grain - 1) / grain;
    if (nthreads < 1) nthreads = 1;
    if (nthreads > chunks) nthreads = (int)chunks;
    const int polled = intr && intr->poll && (chunks > 1 || stack > 0);
    pool_job job = { n, grain, 0, fn, ctx, intr ? &intr->cancel : NULL };
    if (!polled && stack == 0 && nthreads <= 1) { run_chunks(&job, 0); return TR_OK; }
    /* The caller works itself unless it must wait (for a stack size or to poll). */
    const int caller_works = !polled && stack == 0;
    const int nworkers = caller_works ? nthreads - 1 : nthreads;
    pthread_mutex_init(&job.lock, NULL);
    pthread_cond_init(&job.done, NULL);
    pthread_t *th = malloc(nworkers * sizeof *th);
    pool_arg *args = malloc(nworkers * sizeof *args);
    pthread_attr_t attr;
    pthread_attr_init(&attr);
    if (stack > 0) pthread_attr_setstacksize(&attr, stack);
    int started = 0;
    if (th && args) {
        for (int t = 0; t < nworkers; t++) {
            args[t] = (pool_arg){ &job, caller_works ? t + 1 : t };
            pthread_mutex_lock(&job.lock);
            job.running++;
            pthread_mutex_unlock(&job.lock);
            if (pthread_create(&th[t], &attr, worker, &args[t]) != 0) {
                pthread_mutex_lock(&job.lock);
                job.running--;
                pthread_mutex_unlock(&job.lock);
                break;
            }
            started++;
        }
    }
    pthread_attr_destroy(&attr);
    tr_status rc = TR_OK;
    if (caller_works) run_chunks(&job, 0);      /* the calling thread works too */
    else if (started > 0) { if (polled) wait_polling(&job, intr); }
    else if (stack > 0) rc = TR_ERR_NOMEM;      /* the work needs a stack of its own */
    else run_chunks(&job, 0);                   /* no worker: the caller, unpolled */
    for (int t = 0; t < started; t++) pthread_join(th[t], NULL);
    free(th); free(args);
    pthread_cond_destroy(&job.done);
    pthread_mutex_destroy(&job.lock);
    if (rc == TR_OK && intr && atomic_load(&intr->cancel)) rc = TR_CANCELLED;
    return rc;
}
