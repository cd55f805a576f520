"""Where sweeps and tile renders run: in this process (the default, which imports no Dask), on a
Dask LocalCluster of N worker processes on this machine (`workers=N`), or on an existing Dask
cluster (`scheduler="tcp://HOST:8786"`, started with `dask scheduler` / `dask worker`, or any
deployment Dask supports).

    with executor(workers=2) as ex:
        scene_ref = ex.share(scene)               # sent to each worker once
        for i, out in ex.run(fn, [(scene_ref, 1), (scene_ref, 2)]):
            ...                                   # out: fn's result, or a Failed

    image = render_tiles(ex, scene, camera, 640, 480, spp=4)   # bit-identical to tr.render

A task that raises comes back as a Failed. A worker that dies (a crash in the C core, out of
memory, a killed process) has its tasks retried on the others by Dask, and the results it held
computed again; a shared object whose last copy it held is scattered again and the tasks that
needed it rerun (unless more than allowed_failures workers died running it). A task that has killed
`allowed_failures` + 1 workers comes back as a Failed (KilledWorker).
"""
from __future__ import annotations

import copy
import logging
import os
import platform
import socket
import threading
from contextlib import contextmanager

import numpy as np

from .validate import arg_int

# Timed work takes this lock, so that a worker process with several threads still times one
# task at a time (a LocalCluster's workers have one thread each anyway).
TIMING_LOCK = threading.Lock()
ALLOWED_FAILURES = 2      # worker deaths a task may cause before it fails (LocalCluster)
LOST_WORKER_TIMEOUT = "10 minutes"   # how long a LocalCluster waits for a killed worker's restart


def machine() -> dict:
    """This machine: host name, CPU model and core count (every sweep row names them)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"host": socket.gethostname(), "cpu": cpu, "cores": os.cpu_count() or 1}


def portable(scene):
    """A copy of a tr.Scene without its C structures (capsules cannot be pickled): what is sent
    to workers. The arrays are shared with `scene`, not copied."""
    out = copy.copy(scene)
    out._cores, out._accels = {}, {}
    return out


class Failed:
    """The outcome of a task that raised (`exc`, the exception) or whose workers died."""

    def __init__(self, exc: BaseException):
        self.exc = exc

    def __str__(self):
        return f"{type(self.exc).__name__}: {self.exc}"


class Shared:
    """An object on every worker (DaskExecutor.share): the Dask future that tasks are given in
    its place, and the object itself, to scatter again if every copy dies with its worker."""

    def __init__(self, obj, future):
        self.obj, self.future = obj, future


class InProcess:
    """Runs tasks one after the other in this process."""
    description = "in-process"

    def share(self, obj):
        return obj

    def run(self, fn, calls):
        for i, args in enumerate(calls):
            try:
                out = fn(*args)
            except Exception as exc:   # noqa: BLE001 - any failure of a task is its outcome
                out = Failed(exc)
            yield i, out

    def threads(self) -> int:
        return 1

    def close(self):
        pass


class DaskExecutor:
    """Runs tasks on a Dask cluster: a new LocalCluster of `workers` processes with one thread
    each, or the existing cluster at `scheduler`."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 allowed_failures: int = ALLOWED_FAILURES):
        if (workers is None) == (scheduler is None):
            raise ValueError("give exactly one of workers and scheduler")
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ValueError(f"--workers and --scheduler need Dask (missing module: {exc.name}); "
                             "install it with: pip install -e '.[distributed]'") from None
        self.cluster = None
        self.allowed_failures = allowed_failures
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r}: "
                                 f"{exc}") from None
            self.description = f"Dask cluster at {scheduler}"
        else:
            if int(workers) != workers or workers < 1:
                raise ValueError(f"workers must be a positive integer, got {workers!r}")
            # No active memory manager: it would keep one copy of a shared scene once no other
            # worker needs it, which a dying worker can take along (see run). A LocalCluster
            # drops for good a worker whose restart takes over lost-worker-timeout (15 s by
            # default, which a loaded machine exceeds): wait longer.
            dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures,
                             "distributed.scheduler.active-memory-manager.start": False,
                             "distributed.deploy.lost-worker-timeout": LOST_WORKER_TIMEOUT})
            self.cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                        processes=True, dashboard_address=None,
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.description = f"Dask LocalCluster of {workers} worker processes"

    def share(self, obj) -> Shared:
        """obj on every worker (scattered once; tasks given the result receive it there)."""
        return Shared(obj, self._scatter(obj))

    def _scatter(self, obj):
        return self.client.scatter(obj, broadcast=True, hash=False)

    def run(self, fn, calls):
        """Yields (index, outcome) as tasks finish. A task whose Shared argument was lost (every
        worker holding it died; Dask's active memory manager, on where it runs, keeps one copy
        once no other worker needs it) is cancelled by Dask: it is run again with the object
        scattered anew, unless more than allowed_failures workers have died running it (over
        its reruns; as Dask counts for KilledWorker): then it fails."""
        from distributed import as_completed

        calls = list(calls)
        given = {}        # call index -> [(Shared, the future the task was given)]

        def submit(i):
            given[i] = [(a, a.future) for a in calls[i] if isinstance(a, Shared)]
            args = [a.future if isinstance(a, Shared) else a for a in calls[i]]
            return self.client.submit(fn, *args, pure=False)

        futures = {submit(i): i for i in range(len(calls))}
        deaths = [0] * len(calls)   # workers that died running call i, over its reruns
        pending = as_completed(futures)
        for fut in pending:
            i = futures.pop(fut)
            # Not fut.status: a result held only by a worker that has died since it finished
            # is "lost" (then "pending") while Dask computes it again; result() waits for that.
            try:
                out = fut.result()
            except Exception as exc:   # noqa: BLE001 - the task raised, KilledWorker, cancelled
                out = Failed(exc)
            fut.release()
            lost = [(a, f) for a, f in given[i] if f.status != "finished"]
            if isinstance(out, Failed) and lost:
                deaths[i] += self._deaths_running(fut.key)
                if deaths[i] <= self.allowed_failures:
                    for a, f in lost:
                        if a.future is f:              # not scattered again for another task yet
                            a.future = self._scatter(a.obj)
                    again = submit(i)
                    futures[again] = i
                    pending.add(again)
                    continue
                out = Failed(RuntimeError(
                    f"{deaths[i]} workers died running it (allowed failures: "
                    f"{self.allowed_failures}) and its shared input with them; last: {out}"))
            yield i, out

    def _deaths_running(self, key) -> int:
        """Workers that died while running the task `key` (counted on the scheduler: its
        events hold objects that cannot be sent)."""
        return self.client.run_on_scheduler(_deaths_running, key=key)

    def threads(self) -> int:
        """Worker threads in the cluster now."""
        return sum(w["nthreads"] for w in self.client.scheduler_info()["workers"].values()) or 1

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _deaths_running(dask_scheduler, key) -> int:
    return sum(isinstance(msg, dict) and msg.get("action") == "remove-worker"
               and key in msg.get("processing-tasks", ())
               for _, msg in dask_scheduler.get_events("all"))


@contextmanager
def executor(workers: int | None = None, scheduler: str | None = None):
    """InProcess when both are None, else a DaskExecutor; closed on exit."""
    ex = InProcess() if workers is None and scheduler is None else DaskExecutor(workers, scheduler)
    try:
        yield ex
    finally:
        ex.close()


def add_options(parser) -> None:
    """--workers N | --scheduler ADDR on an argparse parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=arg_int(1), metavar="N",
                       help="run on a Dask LocalCluster of N worker processes on this machine")
    group.add_argument("--scheduler", metavar="ADDR",
                       help="run on an existing Dask cluster, e.g. tcp://HOST:8786")


# ---- tile renders ------------------------------------------------------------------------------
def _render_band(scene, camera, width, height, rows, settings):
    from .render import render
    return render(scene, camera, width, height, rows=rows, progress=False, **settings)


def render_tiles(ex, scene, camera, width: int, height: int, bands: int | None = None,
                 threads: int | None = 1, **settings) -> np.ndarray:
    """tr.render(scene, camera, width, height, **settings) computed as bands of rows on the
    executor's workers (each pixel depends only on its own position, so the image is
    bit-identical to a local render). bands: how many (default: 4 per worker thread, at most
    one per row); threads: render threads per band (1: the workers' threads do the parallelism)."""
    n = bands or 4 * ex.threads()
    n = max(1, min(int(height), int(n)))
    edges = [round(k * height / n) for k in range(n + 1)]
    rows = [(y0, y1) for y0, y1 in zip(edges, edges[1:]) if y1 > y0]
    shared = ex.share(portable(scene))
    settings = dict(settings, threads=threads)
    image = np.zeros((int(height), int(width), 3), dtype=np.float32)
    calls = [(shared, camera, width, height, r, settings) for r in rows]
    for i, out in ex.run(_render_band, calls):
        if isinstance(out, Failed):
            raise out.exc
        y0, y1 = rows[i]
        image[y0:y1] = out
    return image

