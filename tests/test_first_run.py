"""A first run after install: the simulated sensor's kernels are compiled by numba before its first
frame. The install warms the cache (`python -m transports.standin.kernels`, from `make`); a run that
finds it cold says so, and how long the compiling took, instead of staying silent. A private cache
(NUMBA_CACHE_DIR) makes a fresh clone's first run here without touching the project's cache."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mcap.reader import make_reader

from groundstation.topics import SERIAL_CELLS

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.process, pytest.mark.slow]


def _records(path: Path) -> int:
    with open(path, "rb") as fh:
        return sum(1 for _, channel, _ in make_reader(fh).iter_messages() if channel.topic == SERIAL_CELLS)


def _run(args, cache: Path, timeout: float = 600):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "QT_QPA_PLATFORM": "offscreen",
           "GS_SCENE_CACHE": str(cache.parent / "scenes")}
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def test_a_cold_first_run_says_it_compiles_and_the_install_warms_the_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    check = _run(["-m", "transports.standin.kernels", "--check"], cache)
    assert check.returncode == 1 and "camera._expose" in check.stdout.split()          # cold: kernels to compile

    out = tmp_path / "cold.mcap"
    cold = _run(["-m", "groundstation.cli", "record", "--simulate", "--duration", "1", "-o", str(out)], cache)
    assert cold.returncode == 0, cold.stderr
    said = cold.stderr
    assert "the simulated sensor is compiling" in said and "kernels before its first frame" in said, said
    assert "the simulated sensor compiled its kernels in" in said, said
    # ... and a first run still holds every record the sensor made
    made = [line for line in said.splitlines() if line.startswith("the simulated sensor made")]
    assert made and made[0].endswith("the file holds all of them"), said
    assert _records(out) >= 350
    # no silent seconds: what it waits for is said before the wait, and how long it took after it
    lines = said.splitlines()
    start = next(i for i, line in enumerate(lines) if "starting the simulated sensor" in line)
    assert "a first start here also paints its scene" in lines[start], said
    first = next(line for line in lines if "made its first frame" in line)
    took = first.split("made its first frame ")[1].split(" s after")[0]
    assert start < lines.index(first) and float(took) > 0, said
    assert list((tmp_path / "scenes").glob("A-0-*.npz")), "the scene was not kept for the next start"

    warm = _run(["-m", "transports.standin.kernels"], cache)                          # what `make` runs
    assert warm.returncode == 0 and warm.stdout.splitlines()[-1].startswith("compiled in "), warm.stdout
    assert "not cached" not in warm.stdout
    assert _run(["-m", "transports.standin.kernels", "--check"], cache).returncode == 0

    again = _run(["-m", "groundstation.cli", "record", "--simulate", "--duration", "1", "-o", str(tmp_path / "warm.mcap")],
                 cache)
    assert again.returncode == 0 and "compil" not in again.stderr, again.stderr
    assert f"(the last start here took {took} s)" in again.stderr, again.stderr
