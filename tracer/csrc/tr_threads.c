/* tr_threads.c -- a minimal fork-join pool over pthreads. Work is handed out in chunks
 * through an atomic counter; each item's result depends only on the item, so results are
 * bit-identical for any thread count.
 *
 * Two ways to run (tr_core.h): on the caller plus nthreads - 1 workers (queries, builds), the
 * caller polling for an interruption (Ctrl-C) between its chunks if asked to; or on nthreads
 * workers with a given stack size while the caller waits and polls (the renderer, whose
 * recursion depth the caller's stack may not hold, and one of whose chunks may never end: a
 * pixel's ray tree of 2^80 rays). An interruption cancels the chunks not yet started (the
 * renderer also checks it at every ray).
 *
 * The workers are kept between calls (the pool below): started once, with stacks of
 * TR_WORKER_STACK, they wait for the next job, watching for it a short while before they sleep.
 * Starting and joining a thread per call cost about 40 us, which a query of 5000 rays through
 * a BVH (0.2-1 ms) paid on every call (8 ns a ray; a polled single-thread query always had one
 * worker while the caller waited), and a render on every band of 16 rows. A call that finds
 * the pool busy (another thread's call, or one started from inside a job) or needs a larger
 * stack starts threads of its own. After fork(), the child starts with an empty pool. */
#define _GNU_SOURCE                 /* clock_gettime under -std=c11; pthread_getattr_np */
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <stdlib.h>
#include <time.h>
#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>                /* _mm_pause */
#define SPIN_PAUSE() _mm_pause()
#else
#define SPIN_PAUSE() ((void)0)
#endif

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

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e6 + ts.tv_nsec * 1e-3;
}

/* Takes chunks until none is left or the job is cancelled. poll: NULL, or the interruption
 * whose poll function this thread (the caller, working) runs between its chunks, every
 * TR_POLL_MS (before a chunk, so a call of one chunk never polls): chunks are also the unit
 * of cancellation for the workers, so polling from a waiting caller stopped no sooner. */
static void run_chunks(pool_job *job, int tid, tr_interrupt *poll) {
    double last = poll ? now_us() : 0;
    for (;;) {
        if (job->cancel && atomic_load_explicit(job->cancel, memory_order_relaxed)) break;
        int64_t begin = atomic_fetch_add(&job->next, job->grain);
        if (begin >= job->n) break;
        if (poll) {
            const double now = now_us();
            if (now - last >= 1e3 * TR_POLL_MS) {
                last = now;
                if (poll->poll(poll->ctx)) atomic_store(&poll->cancel, 1);
            }
            if (atomic_load(&poll->cancel)) break;
        }
        int64_t end = begin + job->grain < job->n ? begin + job->grain : job->n;
        job->fn(job->ctx, begin, end, tid);
    }
}

/* A worker's part of a job is done: the last one wakes the caller. Signalled before the
 * unlock, after which the worker no longer touches the job (the caller's, on its stack). */
static void job_leave(pool_job *job) {
    pthread_mutex_lock(&job->lock);
    if (--job->running == 0) pthread_cond_signal(&job->done);
    pthread_mutex_unlock(&job->lock);
}

static void *worker(void *varg) {
    pool_arg *a = varg;
    run_chunks(a->job, a->tid, NULL);
    job_leave(a->job);
    return NULL;
}

/* ---- the kept workers ---------------------------------------------------------------------- */
#define POOL_MAX 256                    /* more workers than this start their own threads */

static struct {
    pthread_mutex_t lock;      /* guards the fields below */
    pthread_cond_t work;       /* a new job (generation changed) */
    pthread_mutex_t busy;      /* held by the caller whose job the pool runs */
    int started;               /* workers alive */
    atomic_ullong generation;  /* one per job (read without the lock by spinning workers) */
    pool_job *job;
    int wanted, tid0;          /* workers 0..wanted-1 take part, as tid0 + their index */
    unsigned long long born[POOL_MAX];   /* the generation each worker was started at: it
                                            waits for the next */
} pool = { PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER, PTHREAD_MUTEX_INITIALIZER };

/* A worker that has just finished watches for the next job for POOL_SPIN_US before it sleeps:
 * calls come in quick succession (a render's bands of rows, a loop of queries), and waking a
 * sleeping thread, on a virtual machine whose idle core must be woken too, took long enough
 * that a render of 192x144 on two threads was no faster than on one. */
#define POOL_SPIN_US 300.0
static void pool_spin(unsigned long long seen) {
    const double until = now_us() + POOL_SPIN_US;
    for (int i = 1; atomic_load_explicit(&pool.generation, memory_order_acquire) == seen; i++) {
        SPIN_PAUSE();
        if (i % 256 == 0) {
            if (now_us() > until) return;
            sched_yield();              /* a thread of another call may want this core */
        }
    }
}

static void *pool_worker(void *varg) {
    const int id = (int)(intptr_t)varg;
    pthread_mutex_lock(&pool.lock);
    unsigned long long seen = pool.born[id];   /* not pool.generation: the job it was started */
    int worked = 0;                            /* for may have been posted before it first ran */
    for (;;) {
        if (worked && atomic_load(&pool.generation) == seen) {   /* only a worker just used */
            pthread_mutex_unlock(&pool.lock);
            pool_spin(seen);
            pthread_mutex_lock(&pool.lock);
        }
        while (atomic_load(&pool.generation) == seen) pthread_cond_wait(&pool.work, &pool.lock);
        seen = atomic_load(&pool.generation);
        worked = id < pool.wanted;
        if (!worked) continue;
        pool_job *job = pool.job;
        const int tid = pool.tid0 + id;
        pthread_mutex_unlock(&pool.lock);
        run_chunks(job, tid, NULL);
        job_leave(job);
        pthread_mutex_lock(&pool.lock);
    }
    return NULL;
}

/* In a forked child only the forking thread exists: no worker, nothing busy. */
static void pool_after_fork(void) {
    pthread_mutex_init(&pool.lock, NULL);
    pthread_cond_init(&pool.work, NULL);
    pthread_mutex_init(&pool.busy, NULL);
    pool.started = 0;
    pool.job = NULL;
}
static pthread_once_t pool_once = PTHREAD_ONCE_INIT;
static void pool_init(void) { pthread_atfork(NULL, NULL, pool_after_fork); }

/* Hands `job` to `nworkers` kept workers (tids tid0...), starting the missing ones. Returns
 * the number of workers given the job (the caller then holds pool.busy until they are done),
 * or 0 if the pool cannot take it: then the caller starts threads of its own. */
static int pool_start(pool_job *job, int nworkers, int tid0) {
    if (nworkers < 1 || nworkers > POOL_MAX) return 0;
    pthread_once(&pool_once, pool_init);
    if (pthread_mutex_trylock(&pool.busy) != 0) return 0;
    pthread_mutex_lock(&pool.lock);
    if (pool.started < nworkers) {
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setstacksize(&attr, TR_WORKER_STACK);
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        while (pool.started < nworkers) {
            pthread_t th;
            pool.born[pool.started] = atomic_load(&pool.generation);
            if (pthread_create(&th, &attr, pool_worker, (void *)(intptr_t)pool.started) != 0) break;
            pool.started++;
        }
        pthread_attr_destroy(&attr);
    }
    if (pool.started < nworkers) {            /* could not start them all: not through the pool */
        pthread_mutex_unlock(&pool.lock);
        pthread_mutex_unlock(&pool.busy);
        return 0;
    }
    pthread_mutex_lock(&job->lock);
    job->running = nworkers;
    pthread_mutex_unlock(&job->lock);
    pool.job = job; pool.wanted = nworkers; pool.tid0 = tid0;
    atomic_fetch_add_explicit(&pool.generation, 1, memory_order_release);
    pthread_cond_broadcast(&pool.work);
    pthread_mutex_unlock(&pool.lock);
    return nworkers;
}

/* The caller's wait for the workers of its job (not polled). */
static void wait_done(pool_job *job) {
    pthread_mutex_lock(&job->lock);
    while (job->running > 0) pthread_cond_wait(&job->done, &job->lock);
    pthread_mutex_unlock(&job->lock);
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

/* The bytes of stack below this frame on the calling thread (0 where that is not known). The
 * stack's low end is looked up once per thread: for the main thread glibc reads
 * /proc/self/maps, 0.5 ms a call. */
size_t tr_stack_left(void) {
#if defined(__GLIBC__) && defined(__GNUC__)
    static _Thread_local uintptr_t lo;          /* 0: not looked up yet; 1: not known */
    if (lo == 0) {
        pthread_attr_t a;
        void *addr;
        size_t size;
        lo = 1;
        if (pthread_getattr_np(pthread_self(), &a) == 0) {
            if (pthread_attr_getstack(&a, &addr, &size) == 0 && addr) lo = (uintptr_t)addr;
            pthread_attr_destroy(&a);
        }
    }
    const uintptr_t sp = (uintptr_t)__builtin_frame_address(0);   /* the real stack, also
                                                                     under ASan's fake frames */
    return lo > 1 && sp > lo ? (size_t)(sp - lo) : 0;
#else
    return 0;
#endif
}

tr_status tr_parallel_for(int64_t n, int64_t grain, int nthreads, size_t stack, tr_range_fn fn,
                          void *ctx, tr_interrupt *intr) {
    if (n <= 0) return TR_OK;
    if (grain < 1) grain = 1;
    int64_t chunks = (n + grain - 1) / grain;
    if (nthreads < 1) nthreads = 1;
    if (nthreads > chunks) nthreads = (int)chunks;
    pool_job job = { n, grain, 0, fn, ctx, intr ? &intr->cancel : NULL };
    tr_interrupt *polls = intr && intr->poll ? intr : NULL;
    /* The caller works too, unless the work needs a stack of its own (the renderer's
     * recursion): then it waits, and polls. */
    const int caller_works = stack == 0;
    const int nworkers = caller_works ? nthreads - 1 : nthreads;
    tr_status rc = TR_OK;
    if (nworkers == 0) {
        run_chunks(&job, 0, polls);
        return intr && atomic_load(&intr->cancel) ? TR_CANCELLED : TR_OK;
    }
    pthread_mutex_init(&job.lock, NULL);
    pthread_cond_init(&job.done, NULL);
    pthread_t *th = NULL;
    pool_arg *args = NULL;
    int started = 0;
    const int pooled = stack <= TR_WORKER_STACK && pool_start(&job, nworkers, caller_works);
    if (pooled) started = nworkers;
    else {                                      /* threads of its own, joined at the end */
        th = malloc(nworkers * sizeof *th);
        args = malloc(nworkers * sizeof *args);
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setstacksize(&attr, stack > 0 ? stack : TR_WORKER_STACK);   /* as the pool's */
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
    }
    if (caller_works) run_chunks(&job, 0, polls);      /* alone if no worker started */
    else if (started == 0) rc = TR_ERR_NOMEM;           /* the work needs a stack of its own */
    if (started > 0) { if (polls) wait_polling(&job, intr); else wait_done(&job); }
    if (pooled) pthread_mutex_unlock(&pool.busy);
    else for (int t = 0; t < started; t++) pthread_join(th[t], NULL);
    free(args);
    free(th);
    pthread_cond_destroy(&job.done);
    pthread_mutex_destroy(&job.lock);
    if (rc == TR_OK && intr && atomic_load(&intr->cancel)) rc = TR_CANCELLED;
    return rc;
}
