"""Suite-wide hooks.

In CI (the environment variable CI set to anything but "", "0" or "false") a skipped test
marked `reference` or `plugin` is a failure: CI installs the reference extra, libllvm19 and
the example accelerator plugin, so a skip there means a check silently did not run.
"""
import os

import pytest


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _is_reference(item) -> bool:
    return any(item.get_closest_marker(m) is not None for m in ("reference", "plugin"))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if _in_ci() and report.skipped and _is_reference(item) and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (f"test marked reference or plugin skipped in CI (CI={os.environ.get('CI')!r}), which "
                           f"counts as a failure: {reason}")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    name = os.path.basename(str(getattr(collector, "path", "")))
    if _in_ci() and report.skipped and name.startswith("test_reference"):
        report.outcome = "failed"
        report.longrepr = f"reference test module {name} skipped in CI: {report.longrepr}"


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of 2 worker processes (tracer.distributed), one per test module."""
    pytest.importorskip("distributed")
    from tracer import distributed
    ex = distributed.DaskExecutor(workers=2, allowed_failures=1)
    yield ex
    ex.close()
