"""Sweeps (tracer.sweep) and Dask execution (tracer.distributed): the same rows in-process and on
a LocalCluster, resumption, error rows, a worker killed mid-sweep, tile renders bit-identical to
a local render, and spec errors naming the file and key."""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tracer as tr
from tracer import distributed, sweep
from tracer.sceneio import SceneFileError, load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "experiments" / "scenes"

SCENE_A = """
[camera]
origin = [0, 1, 6]
target = [0, 0.5, 0]
[[lights]]
position = [2, 4, 3]
intensity = 30
[[spheres]]
center = [-1, 0.5, 0]
radius = 0.5
[[spheres]]
center = [1, 0.6, -0.5]
radius = 0.6
[[planes]]
center = [0, 0, 0]
size = 6
"""
SCENE_B = """
[camera]
origin = [0, 0, 4]
[[lights]]
position = [1, 3, 3]
intensity = 20
[[spheres]]
center = [0, 0, 0]
radius = 1
[[spheres]]
center = [1.2, 0.8, -1]
radius = 0.4
"""

# 2 scenes x 3 accelerators x 2 parameter values.
SPEC = """
[sweep]
name = "small"
measures = ["counters", "hits", "build", "speed"]
rays = {{ kind = "camera", width = 24, height = 18 }}
repeats = 1
hits_rays = 200
[[scenes]]
file = "a.toml"
[[scenes]]
file = "b.toml"
tessellate = 60
[accelerators.octree]
max_objects = {octree}
[accelerators.bvh]
leaf_size = [2, 4]
[accelerators.grid]
resolution = [4, 8]
"""

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def write_spec(directory: Path, octree="[1, 4]", spec=SPEC) -> Path:
    (directory / "a.toml").write_text(SCENE_A)
    (directory / "b.toml").write_text(SCENE_B)
    path = directory / "small.toml"
    path.write_text(spec.format(octree=octree))
    return path


def deterministic(rows):
    """The rows without the columns that depend on timing or on the machine."""
    drop = sweep.TIMING_COLUMNS | set(sweep.MACHINE_COLUMNS)
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


@pytest.fixture
def spec(tmp_path):
    return write_spec(tmp_path)


# ---- the spec ---------------------------------------------------------------------------------
def test_spec_lists_every_cell_of_the_matrix(spec):
    s = sweep.load_sweep(spec)
    assert len(s.cells) == 2 * 3 * 2
    assert {c.accel for c in s.cells} == {"octree", "bvh", "grid"}
    assert [v.tessellate for v in s.scenes] == [None, 60]
    assert all(g.kind == "mesh" for g in s.scenes[1].scene.geometries)


def test_spec_without_accelerators_means_every_registered_one(tmp_path):
    (tmp_path / "a.toml").write_text(SCENE_A)
    path = tmp_path / "all.toml"
    path.write_text('[sweep]\nname = "all"\n[[scenes]]\nfile = "a.toml"\n')
    s = sweep.load_sweep(path)
    assert [c.accel for c in s.cells] == tr.accelerators()
    assert all(c.params == {} and c.precision == "float64" for c in s.cells)


@pytest.mark.parametrize("edit, key, words", [
    (('[sweep]\nname = "small"', '[sweep]\nname = "small"\nrepeat = 3'), "sweep.repeat",
     ["unknown key", "repeats"]),
    (("[accelerators.grid]", "[accelerators.kdtree]"), "accelerators.kdtree",
     ["unknown accelerator", "octree", "bvh"]),
    (("leaf_size = [2, 4]", "leaf_sise = [2, 4]"), "accelerators.bvh.leaf_sise",
     ["unknown parameter", "leaf_size", "bins"]),
    (('file = "b.toml"', 'file = "missing.toml"'), "scenes[1].file",
     ["not found", "missing.toml"]),
    (("resolution = [4, 8]", 'resolution = [4, "8"]'), "accelerators.grid.resolution[1]",
     ["an integer", "'8'"]),
    (('measures = ["counters", "hits", "build", "speed"]', 'measures = ["counters", "time"]'),
     "sweep.measures[1]", ["'render'", "'time'"]),
    (('kind = "camera", width = 24', 'kind = "random", width = 24'), "sweep.rays.width",
     ["unknown key", "count", "seed"]),
])
def test_spec_errors_name_the_file_and_the_key(tmp_path, edit, key, words):
    old, new = edit
    assert old in SPEC.format(octree="[1, 4]")
    path = write_spec(tmp_path, spec=SPEC.replace(old, new))
    with pytest.raises(SceneFileError) as info:
        sweep.load_sweep(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    for word in words:
        assert word in message, message


def test_cli_sweep_error_exits_2_with_the_message(tmp_path):
    path = write_spec(tmp_path, spec=SPEC.replace("[accelerators.grid]", "[accelerators.kd]"))
    run = subprocess.run([sys.executable, "-m", "tracer.cli", "sweep", str(path), "-o",
                          str(tmp_path / "out")], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 2
    assert "accelerators.kd: unknown accelerator" in run.stderr and "Traceback" not in run.stderr


# ---- in-process runs, resumption, error rows ----------------------------------------------------
def test_in_process_sweep_writes_csv_markdown_and_plot(spec, tmp_path):
    out = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert out.computed == 12 and out.cached == 0 and out.errors == 0
    names = sorted(p.name for p in out.files)
    assert names[:2] == ["small.csv", "small.md"]
    text = (tmp_path / "out" / "small.md").read_text()
    for m in ("## counters", "## hits", "## build", "## speed"):
        assert m in text
    csv_lines = (tmp_path / "out" / "small.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + 12
    for row in out.rows:
        assert row["status"] == "ok", row
        assert row["hit_miss"] == 0 and row["prim"] == 0       # every accelerator agrees
        assert row["host"] and row["cores"] >= 1 and row["cpu"]
        assert row["rays_s_median"] > 0 and row["prims_mean"] > 0


def test_second_run_computes_nothing_and_a_deleted_cell_exactly_that(spec, tmp_path):
    first = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    again = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert again.computed == 0 and again.cached == 12
    assert again.rows == first.rows
    victim = first.rows[5]
    (tmp_path / "out" / "small.cells" / f"{victim['key']}.json").unlink()
    third = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert third.computed == 1 and third.cached == 11
    assert deterministic(third.rows) == deterministic(first.rows)


def test_a_changed_input_changes_the_key(spec, tmp_path):
    first = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    (tmp_path / "b.toml").write_text(SCENE_B.replace("radius = 0.4", "radius = 0.5"))
    again = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert again.computed == 6 and again.cached == 6      # the cells of scene b only
    assert {r["scene"] for r, f in zip(again.rows, first.rows) if r["key"] != f["key"]} == {"b"}


def test_an_accelerator_that_raises_gives_an_error_row(tmp_path):
    spec = write_spec(tmp_path, octree="[0, 4]")       # max_objects = 0 is out of range
    out = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    bad = [r for r in out.rows if r["status"] == "error"]
    assert out.errors == 2 and len(bad) == 2           # one per scene
    assert all(r["accel"] == "octree" and r["param_max_objects"] == 0 for r in bad)
    assert all("max_objects" in r["error"] and r["host"] for r in bad)
    assert sum(r["status"] == "ok" for r in out.rows) == 10
    assert "## errors" in (tmp_path / "out" / "small.md").read_text()
    # cached like any row; --retry-errors computes them again
    assert sweep.run_sweep(spec, tmp_path / "out", progress=False).computed == 0
    assert sweep.run_sweep(spec, tmp_path / "out", progress=False, retry_errors=True).computed == 2


def test_a_failed_task_gives_an_error_row(spec, tmp_path):
    """What a task whose workers all crashed comes back as (distributed.Failed) is an error row."""
    class CrashFirst(distributed.InProcess):
        def run(self, fn, calls):
            for i, out in super().run(fn, calls):
                yield i, distributed.Failed(RuntimeError("worker died")) if i == 0 else out

    out = sweep.run_sweep(spec, tmp_path / "out", CrashFirst(), progress=False)
    assert out.rows[0]["status"] == "error" and "worker died" in out.rows[0]["error"]
    assert out.errors == 1


def test_render_measure_compares_with_the_brute_force_render(tmp_path):
    spec = write_spec(tmp_path, spec=SPEC.replace(
        'measures = ["counters", "hits", "build", "speed"]',
        'measures = ["render"]\nprecision = ["float64", "float32"]\n'
        'render = {{ width = 16, height = 12 }}'))
    out = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert out.errors == 0
    for r in out.rows:
        assert r["render_s"] > 0 and r["render_size"] == "16x12"
        if r["precision"] == "float64":
            assert r["render_max_abs"] == 0.0     # exact accelerators agree with brute force
        else:
            assert r["render_max_abs"] < 1e-3


def test_the_in_process_path_imports_no_dask(spec, tmp_path):
    code = ("import sys, tracer.cli, tracer.sweep as s; "
            f"s.run_sweep({str(spec)!r}, {str(tmp_path / 'out')!r}, progress=False); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"


def test_cli_bad_scheduler_address_exits_2(spec, tmp_path):
    pytest.importorskip("distributed")
    run = subprocess.run([sys.executable, "-m", "tracer.cli", "sweep", str(spec), "-o",
                          str(tmp_path / "out"), "--scheduler", "nohost"], capture_output=True,
                         text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "cannot reach the Dask scheduler at 'nohost'" in run.stderr


# ---- on a LocalCluster --------------------------------------------------------------------
def test_cluster_rows_equal_in_process_rows(spec, tmp_path, cluster):
    local = sweep.run_sweep(spec, tmp_path / "local", progress=False)
    remote = sweep.run_sweep(spec, tmp_path / "remote", cluster, progress=False)
    assert remote.computed == 12 and remote.errors == 0
    assert deterministic(remote.rows) == deterministic(local.rows)
    assert all(r["host"] and r["cpu"] and r["cores"] >= 1 for r in remote.rows)


def test_each_scene_is_sent_to_the_workers_once(spec, tmp_path, cluster, monkeypatch):
    shared = []
    real_share = cluster.share
    monkeypatch.setattr(cluster, "share", lambda obj: shared.append(obj) or real_share(obj))
    out = sweep.run_sweep(spec, tmp_path / "out", cluster, progress=False)
    assert out.computed == 12
    assert [v.name for v in shared] == ["a", "b"]       # 2 scenes, 12 cells
    assert all(v.scene._cores == {} for v in shared)    # sent without C structures


def test_cluster_error_row(tmp_path, cluster):
    spec = write_spec(tmp_path, octree="[0, 4]")
    out = sweep.run_sweep(spec, tmp_path / "out", cluster, progress=False)
    assert out.errors == 2
    assert all("max_objects" in r["error"] for r in out.rows if r["status"] == "error")


@pytest.mark.parametrize("spp", [1, 4])
def test_tile_render_is_bit_identical_to_a_local_render(cluster, spp):
    scene, camera, _ = load_scene(SCENES / "room.toml")
    local = tr.render(scene, camera, 40, 30, spp=spp, max_depth=4, accel="bvh", threads=1)
    tiled = distributed.render_tiles(cluster, scene, camera, 40, 30, spp=spp, max_depth=4,
                                     accel="bvh")
    assert tiled.dtype == np.float32 and tiled.shape == (30, 40, 3)
    assert np.array_equal(tiled, local)
    odd = distributed.render_tiles(cluster, scene, camera, 40, 30, bands=7, spp=spp,
                                   max_depth=4, accel="bvh")
    assert np.array_equal(odd, local)


def test_tile_render_in_process_and_bad_arguments():
    scene, camera, _ = load_scene(SCENES / "six_spheres.toml")
    ex = distributed.InProcess()
    local = tr.render(scene, camera, 20, 10, threads=2)
    assert np.array_equal(distributed.render_tiles(ex, scene, camera, 20, 10, bands=3), local)
    with pytest.raises(ValueError, match="spp"):
        distributed.render_tiles(ex, scene, camera, 20, 10, spp=3)
    with pytest.raises(ValueError, match="rows"):
        tr.render(scene, camera, 20, 10, rows=(5, 5))


def test_a_band_allocates_only_its_rows():
    """rows=(y0, y1) of an 8192 x 8192 image: the band (one row, 96 KiB), not the 768 MiB image."""
    import tracemalloc
    scene, camera, _ = load_scene(SCENES / "six_spheres.toml")
    tracemalloc.start()
    band = tr.render(scene, camera, 8192, 8192, rows=(4096, 4097), threads=1)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert band.shape == (1, 8192, 3)
    assert peak < 8 * 2 ** 20
    whole = tr.render(scene, camera, 64, 64, threads=1)
    assert np.array_equal(np.concatenate([tr.render(scene, camera, 64, 64, rows=r, threads=1)
                                          for r in [(0, 17), (17, 18), (18, 64)]]), whole)


def test_a_worker_killed_mid_sweep_still_yields_all_rows(tmp_path, cluster):
    spec = write_spec(tmp_path, spec=SPEC.replace("width = 24, height = 18", "width = 96, "
                                                  "height = 72").replace("repeats = 1",
                                                                         "repeats = 6"))
    cells = tmp_path / "out" / "small.cells"
    seen = {}

    def kill_one_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            done = list(cells.glob("*.json")) if cells.is_dir() else []
            busy = {w: keys for w, keys in cluster.client.processing().items() if keys}
            if done and busy:
                victim, keys = next(iter(busy.items()))
                pid = cluster.client.run(os.getpid, workers=[victim])[victim]
                seen.update(done_at_kill=len(done), in_flight=len(keys))
                os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    out = sweep.run_sweep(spec, tmp_path / "out", cluster, progress=False)
    killer.join()
    # killed with cells done and cells running on it
    assert "done_at_kill" in seen and seen["done_at_kill"] < 12 and seen["in_flight"] >= 1, seen
    assert len(out.rows) == 12 and out.errors == 0, [r.get("error") for r in out.rows]
    cluster.client.wait_for_workers(2, timeout=60)


def _scheduler_state(dask_scheduler, prefix):
    """Tasks whose key starts with prefix: how many are not in memory yet, and per worker how
    many results only that worker holds."""
    tasks = [ts for key, ts in dask_scheduler.tasks.items() if str(key).startswith(prefix)]
    only = {}
    for ts in tasks:
        if ts.state == "memory" and len(ts.who_has) == 1:
            w = next(iter(ts.who_has)).address
            only[w] = only.get(w, 0) + 1
    return sum(ts.state != "memory" for ts in tasks), only


def test_results_lost_with_their_worker_are_computed_again(cluster):
    """A result that finished on a worker that dies before the client fetched it: Dask computes
    it again, and run waits for it (it once came back as an error 'NoneType: None')."""
    slow_square = lambda x: time.sleep(1.0) or x * x       # noqa: E731 - pickled by value
    outcomes = cluster.run(slow_square, [(k,) for k in range(6)])
    first = [next(outcomes)]
    deadline = time.monotonic() + 60
    while True:                   # until every result sits on a worker
        waiting, only = cluster.client.run_on_scheduler(_scheduler_state, prefix="lambda")
        if not waiting or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not waiting and only, only
    victim = max(only, key=only.get)
    pid = cluster.client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)
    time.sleep(0.3)               # the client hears of the loss; the recomputation takes 1 s
    outcomes = first + list(outcomes)
    assert sorted(outcomes, key=lambda o: o[0]) == [(k, k * k) for k in range(6)], outcomes
    cluster.client.wait_for_workers(2, timeout=60)


def test_a_shared_object_lost_with_its_worker_is_shared_again(cluster):
    """Dask keeps one copy of scattered data once no other worker needs it (the active memory
    manager drops the others): a worker dying with it cancels the tasks that need it ('lost
    dependencies'); run scatters the object again and reruns them. Here the one copy dies
    before the tasks are submitted (run submits when first iterated)."""
    victim = next(iter(cluster.client.scheduler_info()["workers"]))
    scene = np.arange(10.0)
    copy = cluster.client.scatter(scene, workers=[victim], hash=False)
    shared = distributed.Shared(scene, copy)
    slow_sum = lambda a, k: time.sleep(0.5) or float(a.sum()) + k   # noqa: E731
    outcomes = cluster.run(slow_sum, [(shared, k) for k in range(4)])
    os.kill(cluster.client.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)
    deadline = time.monotonic() + 30
    while copy.status == "finished" and time.monotonic() < deadline:
        time.sleep(0.05)          # until the client hears that the copy is gone
    assert copy.status != "finished"
    assert sorted(outcomes, key=lambda o: o[0]) == [(k, 45.0 + k) for k in range(4)]
    assert shared.future is not copy            # scattered again
    cluster.client.wait_for_workers(2, timeout=60)


def test_a_task_that_crashes_its_workers_fails_after_retries(cluster):
    """A crash (here os._exit, as a segfault in the C core would) kills the worker; Dask retries
    the task on another (allowed_failures = 1), then gives up: a Failed, not a hang."""
    outcomes = list(cluster.run(os._exit, [(3,)]))
    assert len(outcomes) == 1 and isinstance(outcomes[0][1], distributed.Failed)
    assert "KilledWorker" in str(outcomes[0][1])
    cluster.client.wait_for_workers(2, timeout=60)


def test_a_task_with_a_shared_argument_that_crashes_its_workers_fails(cluster):
    """It may kill every worker holding its shared input, and Dask then cancels it for a lost
    input rather than failing it with KilledWorker; either way, after 2 deaths
    (allowed_failures = 1) it is a Failed that says so, not a rerun or a hang."""
    shared = cluster.share(np.arange(3.0))
    crash = lambda a, code: os._exit(code)       # noqa: E731 - pickled by value
    outcomes = list(cluster.run(crash, [(shared, 3)]))
    assert len(outcomes) == 1 and isinstance(outcomes[0][1], distributed.Failed)
    message = str(outcomes[0][1])
    assert "KilledWorker" in message or "2 workers died running it" in message, message
    cluster.client.wait_for_workers(2, timeout=60)


def test_cli_render_on_workers_matches_a_local_render(tmp_path):
    pytest.importorskip("distributed")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    common = [sys.executable, "-m", "tracer.cli", "render", str(SCENES / "six_spheres.toml"),
              "--size", "24x16", "--spp", "4"]
    local = subprocess.run(common + ["-o", str(tmp_path / "local.npy")], env=env,
                           capture_output=True, text=True, timeout=120)
    tiled = subprocess.run(common + ["-o", str(tmp_path / "tiled.npy"), "--workers", "2"], env=env,
                           capture_output=True, text=True, timeout=180)
    assert local.returncode == 0 and tiled.returncode == 0, tiled.stderr
    assert np.array_equal(np.load(tmp_path / "local.npy"), np.load(tmp_path / "tiled.npy"))


def _geom_ids_with(accel):
    s = tr.Scene()
    s.add_sphere((0, 0, 0), 1.0)
    s.add_sphere((3, 0, 0), 1.0)
    h = s.intersect(np.array([[0, 0, 5.0], [3, 0, 5]]), np.array([[0, 0, -1.0], [0, 0, -1]]),
                    accel=accel)
    return h.geom_id.tolist()


def test_an_accelerator_registered_from_python_runs_on_the_workers(cluster):
    """Workers start without the accelerators registered from Python in this process: the
    executor registers them there (issue 14: the name works everywhere, the runner too)."""
    def one_leaf(bounds, params):      # local, so Dask sends it by value
        lo, hi = bounds[:, 0].min(axis=0, keepdims=True), bounds[:, 1].max(axis=0, keepdims=True)
        return tr.Tree(lo, hi, [0], [len(bounds)], np.arange(len(bounds)))

    name = "one_leaf_on_workers"
    if name not in tr.accelerators():
        tr.register_accelerator(name, one_leaf, doc="one leaf, for the workers test")
    outcomes = list(cluster.run(_geom_ids_with, [(name,), (name,)]))
    assert [out for _, out in outcomes] == [[0, 1], [0, 1]], outcomes
