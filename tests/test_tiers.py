"""The test tiers hold what they say: in `make test-fast` a test that starts one of the project's
processes without the `process` marker fails and names itself, a marked one is left out, and a
test that starts nothing passes."""

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = (Path(__file__).resolve().parent / "conftest.py").read_text()


@pytest.mark.process
def test_the_fast_tier_refuses_an_unmarked_process_and_names_the_test(pytester, monkeypatch):
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_tiny='''
import subprocess, sys
import pytest

def test_starts_python():
    subprocess.run([sys.executable, "-c", "pass"], check=True)

@pytest.mark.process
def test_marked():
    subprocess.run([sys.executable, "-c", "pass"], check=True)

def test_pure():
    assert sum(range(4)) == 6
''')
    monkeypatch.setenv("GS_TEST_TIER", "fast")
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-m", "not process and not window and not slow")
    result.assert_outcomes(passed=1, failed=1, deselected=1)
    result.stdout.fnmatch_lines(["*test_starts_python starts a process: mark it `process`*"])
    monkeypatch.delenv("GS_TEST_TIER")
    pytester.runpytest_subprocess("-p", "no:cacheprovider").assert_outcomes(passed=3)     # the whole suite
