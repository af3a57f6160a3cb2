"""SIGINT (Ctrl-C at a terminal) and SIGTERM over a command's whole life, Qt-free.

`install()` (the command line's first step) takes both signals and keeps the one `Interrupts`. While
`raising` (the default: imports, opening a file, starting a source) a signal raises
KeyboardInterrupt, as Python's own handler does, and is also remembered in `seen`: a library whose
import swallows the exception with a bare `except:` (the signal was lost that way 1 s after the
start of a fresh clone, its modules still compiling) cannot lose it, since the monitor looks at
`seen` before it opens its source and when its window starts. Once a command has its own stop
(the monitor's window), `raising` is False and `on_first()` is called for the first signal only.
"""

from __future__ import annotations

import signal

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_current: "Interrupts | None" = None


class Interrupts:
    def __init__(self):
        self.raising = True
        self.seen: list[int] = []
        self.on_first = None
        self._previous = {s: signal.signal(s, self._handle) for s in _SIGNALS}

    def _handle(self, signum, _frame) -> None:
        first = not self.seen
        self.seen.append(signum)
        if self.raising:
            raise KeyboardInterrupt
        if first and self.on_first is not None:
            self.on_first()

    def restore(self) -> None:
        """Give the signals back to the handlers they had before `install()`."""
        global _current
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        if _current is self:
            _current = None


def install() -> Interrupts:
    """The one Interrupts of this process (made on the first call)."""
    global _current
    if _current is None:
        _current = Interrupts()
    return _current
