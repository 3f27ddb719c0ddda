"""A test whose xdist worker crashed runs once more on a fresh worker; its rerun decides.

jaxlib 0.10.2's XLA:CPU compiler segfaults now and then (five full runs of 2026-12-21 to 22 lost
a worker, each in a test that passes alone and passed again when xdist put it back in the
queue). The test is not at fault, so a first crash is reported as ``rerun`` ("R") and the
test's second run gives its result; a second crash of the same test fails the run, and so does
a crash whose test never runs again (xdist out of worker restarts). Only a crash
of the whole worker process counts: a failing test is never rerun.

xdist's ``loadfile`` / ``loadscope`` schedulers already re-queue the crashed test with the rest
of its file; ``load`` and ``worksteal`` need ``mark_test_pending``.
"""

from __future__ import annotations

import pytest

MAX_RERUNS = 1
_crashes: dict[str, int] = {}
_pending: set[str] = set()  # reported 'rerun', not run again yet
_reran: list[str] = []


@pytest.hookimpl(optionalhook=True)  # an xdist hook: absent without xdist
def pytest_handlecrashitem(crashitem, report, sched):
    _crashes[crashitem] = _crashes.get(crashitem, 0) + 1
    if _crashes[crashitem] > MAX_RERUNS:
        return  # crashed again: the report stays 'failed'
    if not hasattr(sched, "workqueue"):  # load / worksteal do not re-queue it themselves
        try:
            sched.mark_test_pending(crashitem)
        except NotImplementedError:
            return
    report.outcome = "rerun"
    _pending.add(crashitem)


def pytest_runtest_logreport(report):
    if report.outcome != "rerun" and report.nodeid in _pending:
        _pending.discard(report.nodeid)
        _reran.append(report.nodeid)


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session):
    # a crash relabelled 'rerun' whose test never ran again (xdist out of worker restarts,
    # or a scheduler that does not re-queue it) fails the run
    if _pending:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_report_teststatus(report):
    if report.outcome == "rerun":
        return "rerun", "R", ("RERUN", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter):
    if _reran:
        terminalreporter.write_sep("=", "worker crashed; the test ran again on a fresh worker",
                                   yellow=True)
        for nodeid in _reran:
            terminalreporter.write_line(f"RERUN {nodeid}")
    if _pending:
        terminalreporter.write_sep("=", "worker crashed; the test never ran again: FAILED",
                                   red=True)
        for nodeid in _pending:
            terminalreporter.write_line(f"CRASHED {nodeid}")


__all__ = ["pytest_handlecrashitem", "pytest_report_teststatus", "pytest_runtest_logreport",
           "pytest_sessionfinish", "pytest_terminal_summary"]
