"""Shared fixtures, and the test tiers. Qt is imported here so that a broken Qt install fails loudly
instead of silently skipping the GUI tests.

Three markers split the suite (`make test` runs all of it, `make test-fast` none of them):
- `window`: the test opens Qt widgets; every test that takes `qtbot` is marked so here;
- `process`: the test starts a process (the ground station's command line, the simulated sensor,
  a stand-in camera). In the fast tier (GS_TEST_TIER=fast) a test, or its fixture, that starts one
  without the marker fails and says so, so that the fast tier stays fast and the marker stays true;
- `slow`: a computation of more than a second on the 2-core reference machine (an experiment run,
  a set of scenes, a fuzzing run, a link's retry timers)."""

import multiprocessing.process
import os
import subprocess
import sys

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import PySide6.QtGui  # noqa: E402,F401  (fail loudly if Qt cannot load)

FAST_TIER = os.environ.get("GS_TEST_TIER") == "fast"


def pytest_configure(config):
    config.addinivalue_line("markers", "window: opens Qt widgets (not in make test-fast)")
    config.addinivalue_line("markers", "process: starts a process (not in make test-fast)")
    config.addinivalue_line("markers", "slow: computes for more than a second on the reference machine "
                                       "(not in make test-fast)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "qtbot" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.window)


class UnmarkedProcess(RuntimeError):
    pass


_running: list = [None]         # the test being set up, run or torn down (None: pytest's own work)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _running[0] = item.nodeid
    try:
        return (yield)
    finally:
        _running[0] = None


def _refuse(*args, **kwargs):
    raise UnmarkedProcess(f"{_running[0]} starts a process: mark it `process` (pytestmark = "
                          "pytest.mark.process), or it slows the fast tier")


_popen_init = subprocess.Popen.__init__
_ours = os.path.dirname(sys.executable)         # the interpreter and the project's commands


def _popen_unless_ours(self, args, *rest, **kwargs):
    """Refuses a process of this project (the interpreter, groundstation, sensor-standin); lets
    others through (the standard library asks `uname -p` on importing some packages)."""
    program = str(args if isinstance(args, (str, bytes, os.PathLike)) else args[0])
    if _running[0] is not None and (os.path.basename(program).startswith("python")
                                    or os.path.dirname(program) == _ours):
        _refuse()
    _popen_init(self, args, *rest, **kwargs)


_process_start = multiprocessing.process.BaseProcess.start


def _refuse_start(self):
    if _running[0] is not None:
        _refuse()
    _process_start(self)


if FAST_TIER:                   # make test-fast runs unmarked tests only: none of them may start one
    subprocess.Popen.__init__ = _popen_unless_ours
    multiprocessing.process.BaseProcess.start = _refuse_start
