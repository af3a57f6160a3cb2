"""Serial link: reads the ARM board's COBS stream from any pyserial URL (device path, pty,
loop://, socket://host:port) and reopens the port every second when it vanishes."""

from __future__ import annotations

import time

import serial

from .. import icd
from ..codecs import SerialDecoder
from .base import Link

READ_TIMEOUT_S = 0.05
REOPEN_PERIOD_S = 1.0
READ_CHUNK = 4096


class SerialReader(Link):
    """pyserial's `open()` discards what the port received before it (it flushes the input), so a
    sender that must not lose its first records waits for `wait_ready()`: set after the first
    successful open."""

    name = "serial"
    opens_in_worker = True

    def __init__(self, url: str, baudrate: int = icd.SERIAL_BAUD, name: str | None = None):
        super().__init__(name)
        self.url = url
        self.baudrate = baudrate
        self.decoder = SerialDecoder()
        self.stats.attach_codec(self.decoder)
        self._port: serial.SerialBase | None = None
        self.opens = 0                      # successful opens: more than one means the port came back
        self.failed_opens = 0

    def _open(self) -> bool:
        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=READ_TIMEOUT_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.stats.connected = False
            self.stats.status = f"{self.url}: cannot open ({exc}); retrying every {REOPEN_PERIOD_S:.0f} s"
            return False
        self.opens += 1
        self.stats.connected = True
        self.stats.status = f"{self.url}: open" if self.opens == 1 else f"{self.url}: open again"
        self._set_ready()
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._port is None and not self._open():
                self.failed_opens += 1
                self._stop.wait(REOPEN_PERIOD_S)
                continue
            try:
                data = self._port.read(READ_CHUNK)
            except (serial.SerialException, OSError) as exc:
                self.stats.status = f"{self.url}: vanished ({exc}); reopening every {REOPEN_PERIOD_S:.0f} s"
                self.stats.count("port_lost")
                self._drop_port()
                continue
            if not data:
                continue
            now = time.monotonic()
            messages = self.decoder.feed(data)
            share = len(data) // max(len(messages), 1)      # wire bytes per message, this chunk
            for message in messages:
                self.stats.record(share, now)
                self._deliver(message)
        self._drop_port()

    def _drop_port(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:
                pass
            self._port = None
        self.stats.connected = False
