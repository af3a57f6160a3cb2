"""Fault injection for tests and demos: UDP loss, corruption and reordering, serial byte noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Faults:
    udp_loss_percent: float = 0.0        # datagrams dropped
    udp_corrupt_percent: float = 0.0     # datagrams with one byte flipped
    udp_reorder_percent: float = 0.0     # datagrams swapped with the next one
    serial_noise_percent: float = 0.0    # serial bytes replaced by random ones
    seed: int = 0

    def __post_init__(self):
        for name in ("udp_loss_percent", "udp_corrupt_percent", "udp_reorder_percent", "serial_noise_percent"):
            value = getattr(self, name)
            if not 0.0 <= value <= 100.0:
                raise ValueError(f"{name.replace('_percent', '').replace('_', ' ')} must be 0..100 %, got {value}")

    @property
    def any_udp(self) -> bool:
        return bool(self.udp_loss_percent or self.udp_corrupt_percent or self.udp_reorder_percent)


class FaultInjector:
    """Applies Faults to outgoing datagrams and serial bytes; counts what it did."""

    def __init__(self, faults: Faults):
        self.faults = faults
        self._rng = np.random.default_rng(faults.seed)
        self.dropped = self.corrupted = self.reordered = self.noisy_bytes = 0

    def datagrams(self, datagrams: list[bytes]) -> list[bytes]:
        f = self.faults
        if not f.any_udp:
            return datagrams
        out: list[bytes] = []
        for d in datagrams:
            if self._rng.random() * 100.0 < f.udp_loss_percent:
                self.dropped += 1
                continue
            if self._rng.random() * 100.0 < f.udp_corrupt_percent:
                b = bytearray(d)
                b[int(self._rng.integers(len(b)))] ^= 1 << int(self._rng.integers(8))
                d = bytes(b)
                self.corrupted += 1
            out.append(d)
        for i in range(len(out) - 1):
            if self._rng.random() * 100.0 < f.udp_reorder_percent:
                out[i], out[i + 1] = out[i + 1], out[i]
                self.reordered += 1
        return out

    def serial(self, data: bytes) -> bytes:
        rate = self.faults.serial_noise_percent / 100.0
        if not rate:
            return data
        arr = np.frombuffer(data, np.uint8).copy()
        hit = self._rng.random(arr.size) < rate
        arr[hit] = self._rng.integers(0, 256, int(hit.sum()), dtype=np.uint8)
        self.noisy_bytes += int(hit.sum())
        return arr.tobytes()
