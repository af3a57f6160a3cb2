"""Threads that name themselves where the system shows it: `/proc/<pid>/task/<tid>/comm`, `top -H`,
and the CPU split of `benchmarks/bench_cpu.py` then say which of a process's threads took the CPU
(Python 3.11's threading names a thread only for Python)."""

from __future__ import annotations

import ctypes
import sys
import threading

OS_NAME_MAX = 15                # Linux keeps 15 bytes of a thread's name (16 with the NUL)
_PR_SET_NAME = 15


def _prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()


def name_os_thread(name: str) -> None:
    """Names the calling thread for the system (its first OS_NAME_MAX bytes); nothing where the
    system has no such name."""
    if _PRCTL is not None:
        _PRCTL(_PR_SET_NAME, ctypes.c_char_p(name.encode("utf-8", "replace")[:OS_NAME_MAX]), 0, 0, 0)


class NamedThread(threading.Thread):
    """A `threading.Thread` whose OS thread carries its name too (`name_os_thread`)."""

    def run(self) -> None:
        name_os_thread(self.name)
        super().run()
