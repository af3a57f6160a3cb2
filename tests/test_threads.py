"""The station's and the stand-in's threads carry their names into the system's view of them
(/proc/<pid>/task/<tid>/comm, top -H), so a CPU split by thread (benchmarks/bench_cpu.py) says
which thread took the CPU."""

import os
import sys
import threading

import pytest

from transports.links.serial_link import SerialReader
from transports.threads import OS_NAME_MAX, NamedThread

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the OS thread name is Linux's")


def _os_names() -> set[str]:
    names = set()
    for tid in os.listdir("/proc/self/task"):
        try:
            names.add(open(f"/proc/self/task/{tid}/comm").read().strip())
        except OSError:
            pass
    return names


def test_a_named_thread_shows_its_name_to_the_system_cut_to_what_linux_keeps():
    seen, go = [], threading.Event()

    def body():
        seen.append(_os_names())
        go.wait(5)

    long_name = "a-thread-named-at-length"
    thread = NamedThread(target=body, name=long_name, daemon=True)
    thread.start()
    while not seen:
        threading.Event().wait(0.01)
    go.set()
    thread.join(5)
    assert long_name[:OS_NAME_MAX] in seen[0]
    assert thread.name == long_name                     # Python's own name is whole


def test_a_links_worker_is_named_after_the_link(tmp_path):
    link = SerialReader(f"{tmp_path}/no-such-port").start()    # retries its open every second, on its thread
    try:
        for _ in range(100):
            if "serial-link" in _os_names():
                break
            threading.Event().wait(0.01)
        assert "serial-link" in _os_names()
    finally:
        link.stop()
