"""Under scripts/test.sh every test must run: a skip (importorskip, skipif) becomes a failure."""

import os

import pytest

#: Set by scripts/test.sh: there, every test must run (bpy and the blender binary are part of the
#: set-up, so a skip means a broken set-up, not an optional feature), and a skip is a failure.
REQUIRE_ALL = os.environ.get("FOLDSMOOTH_REQUIRE_ALL") == "1"


def _as_failure(report, what):
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"{what} skipped, a failure under FOLDSMOOTH_REQUIRE_ALL=1 (scripts/test.sh): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if REQUIRE_ALL and report.skipped and not hasattr(report, "wasxfail"):
        _as_failure(report, item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if REQUIRE_ALL and report.skipped:
        _as_failure(report, collector.nodeid)
