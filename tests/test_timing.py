"""The shared timing helpers of experiments/common.py: interleaved rounds whose every counted
sample lasts min_time, their spreads, and the rates and ratios built on them."""
import time

import numpy as np
import pytest

from experiments import common


def busy(seconds):
    """A callable that burns `seconds` of CPU time (process_time) per call."""
    def fn():
        t0 = time.process_time()
        while time.process_time() - t0 < seconds:
            pass
    return fn


def test_every_counted_sample_lasts_min_time_even_when_the_warm_up_misleads():
    # The first call is slow (as a cold render is), the later ones fast: judged from the
    # warm-up alone, one call per sample would be too short; the short samples are taken again.
    calls = {"n": 0}

    def cold_then_fast():
        calls["n"] += 1
        busy(0.03 if calls["n"] == 1 else 0.002)()

    t = common.interleaved_medians({"a": cold_then_fast, "b": busy(0.004)}, repeats=5, min_time=0.02)
    assert t.shortest >= 0.02, t.sample_s
    assert all(len(v) == 5 for v in t.samples.values())
    for name in ("a", "b"):
        # every round's sample (calls x time per call) lasts min_time
        assert min(t.samples[name]) * t.loops[name] >= 0.02 * 0.99, (name, t.samples[name], t.loops[name])
        sp = t.spread(name)
        assert sp["lo"] <= sp["median"] <= sp["hi"] and sp["rounds"] == 5


def test_min_time_per_name_and_on_the_wall_clock():
    fns = {"long": busy(0.001), "short": busy(0.001), "sleep": lambda: time.sleep(0.002)}
    t = common.interleaved_medians(fns, repeats=5, min_time={"long": 0.03, "sleep": 0.03}, clock="wall")
    assert t.sample_s["long"] >= 0.03 and t.sample_s["sleep"] >= 0.03
    assert t.loops["short"] == 1            # no min_time: one call per sample
    # the sleeping fn costs no CPU: on the CPU clock it could never reach its min_time, on the
    # wall clock it does, and its wall samples say how long it slept
    assert 0.0015 < t.wall["sleep"] < 0.02
    assert len(t.wall_samples["sleep"]) == 5
    with pytest.raises(ValueError, match="clock"):
        common.interleaved_medians(fns, clock="gpu")


def test_rates_and_ratios_keep_their_spread_in_order():
    t = common.interleaved_medians({"x": busy(0.002), "y": busy(0.004)}, repeats=5, min_time=0.01)
    r = common.rate_spread(1000, t, "x")
    assert r["lo"] <= r["median"] <= r["hi"] and r["sample_s"] >= 0.01
    q = common.round_ratios(t, "y", "x")
    assert q["lo"] <= q["median"] <= q["hi"] and q["rounds"] == 5
    assert 1.3 < q["median"] < 3.0
    w = common.round_ratios(t, "y", "x", wall=True)
    assert np.isfinite(w["median"])


def test_shapes_render_times_gives_every_time_with_its_spread(tmp_path):
    from experiments import shapes_render_times
    shapes_render_times.run(True, tmp_path, width=16, height=12, counts=[40, 160], repeats=5, min_time=0.02,
                            check_rays=50)
    text = (tmp_path / "shapes_render_times.md").read_text()
    rows = common.read_results_csv("shapes_render_times", tmp_path)
    assert len(rows) == 4           # analytic brute and bvh, two tessellations under the bvh
    for r in rows:
        assert float(r["render_s_lo"]) <= float(r["render_s"]) <= float(r["render_s_hi"]), r
        assert float(r["ratio_lo"]) <= float(r["ratio_to_analytic_bvh"]) <= float(r["ratio_hi"]), r
        assert float(r["sample_s"]) >= 0.02, r
    assert common.HEADLINE in text and ".." in text.split(common.HEADLINE)[1].splitlines()[0]
