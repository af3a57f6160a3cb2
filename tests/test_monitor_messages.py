"""What a new user meets when something is wrong (issue 17), in the monitor: a source that cannot
be opened is said at once on screen and on stderr (the link keeps retrying and says so), senders
refused by --allow are shown with their address (the line itself: `test_monitor_model.py`), and Ctrl-C or SIGTERM ends the monitor once,
cleanly, before the simulated sensor's child sees anything."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from PySide6 import QtCore

from groundstation.monitor.window import MonitorWindow
from groundstation.sources import open_source
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig
from support import DEADLINE_MS, wait_until

pytestmark = pytest.mark.process       # every test here runs the command line in a process


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def live_window(qtbot, tmp_path):
    made = []

    def make(config):
        hub = DataHub()
        source = open_source(hub, config).start()
        window = MonitorWindow(hub, source, QtCore.QSettings(str(tmp_path / "m.ini"), QtCore.QSettings.Format.IniFormat))
        qtbot.addWidget(window)
        window.show()
        made.append(window)
        return window

    yield make
    for window in made:
        window.close()
        window.source.stop()


def test_a_serial_port_that_cannot_be_opened_is_said_on_screen_and_on_stderr(live_window, qtbot, capfd):
    window = live_window(LiveConfig.of(f"udp:127.0.0.1:{_free_udp_port()}", "serial:/dev/no-such-port"))
    qtbot.waitUntil(lambda: "cannot open" in window.problems_label.text(), timeout=DEADLINE_MS)
    text = window.problems_label.text()
    assert text.startswith("serial /dev/no-such-port: cannot open (No such file or directory)") and "retrying every" in text
    assert window.problems_label.isVisible()
    qtbot.wait(1500)                                                  # it keeps retrying: said once
    err = capfd.readouterr().err
    assert err.count("groundstation: serial /dev/no-such-port: cannot open") == 1


#: how a shell sees the end of a command that stopped on Ctrl-C: 0, 130, or death by SIGINT (which a
#: shell reports as 130 too: Python ends that way when the interrupt reaches its top level)
STOPPED = (0, 130, -signal.SIGINT)


def _interrupt(cmd, ready, sig=signal.SIGINT, then_s: float = 0.0):
    """Start `cmd` in a session of its own, wait until `ready(proc, stderr so far)` (or for that many
    seconds, a number) and `then_s` more, then signal its whole foreground process group as a
    terminal does on Ctrl-C; (exit status, seconds to exit, stderr, the processes it had started)."""
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    if callable(ready):
        assert wait_until(lambda: ready(proc, "".join(err)) or proc.poll() is not None, 120) and proc.poll() is None
    else:
        time.sleep(ready)
    time.sleep(then_s)
    children = _children(proc.pid)
    t0 = time.monotonic()
    os.killpg(proc.pid, sig)
    try:
        proc.wait(timeout=15)
        reader.join(15)                         # the pipe closes when the last process holding it ends
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f"{cmd} did not end within 15 s of the signal: {''.join(err)[-2000:]}")
    return proc.returncode, time.monotonic() - t0, "".join(err), children


def _children(pid: int) -> set[int]:
    """The processes `pid` started (its simulated sensor: that one only, not another test's)."""
    out = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(entry))
    return out


def _left(pids: set[int]) -> set[int]:
    """Those of `pids` still running half a second on (a zombie waiting for its parent is gone)."""
    wait_until(lambda: not any(os.path.exists(f"/proc/{p}") and _state(p) != "Z" for p in pids), 0.5)
    return {p for p in pids if os.path.exists(f"/proc/{p}") and _state(p) != "Z"}


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"


def _with_sensor(proc, _err="") -> bool:
    """The simulated sensor's process is up (the station starts it once its window or recorder is)."""
    return bool(_children(proc.pid))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_ends_the_monitor_once_cleanly_and_its_child_with_it(tmp_path, sig):
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "groundstation.cli", "--simulate", "--quit-after", "60", "--stats", str(stats)]
    # the window is up and the simulated sensor runs: its process exists, and a moment later it sends
    status, seconds, err, children = _interrupt(cmd, _with_sensor, sig, then_s=2.0)
    assert status in STOPPED and seconds < 3.0, (status, seconds, err[-2000:])
    assert "Traceback" not in err and "killed by signal" not in err, err[-3000:]
    assert children and not _left(children)                                  # no child left
    if status == 0:
        assert stats.exists()                                                # it ended as Ctrl+Q does


def test_ctrl_c_while_the_simulated_sensor_starts_ends_at_once(tmp_path):
    cmd = [sys.executable, "-m", "groundstation.cli", "--simulate", "--quit-after", "60"]
    status, seconds, err, children = _interrupt(cmd, 1.0)
    assert status in STOPPED and seconds < 3.0 and "Traceback" not in err, (status, seconds, err[-2000:])
    assert not _left(children)


def _recording_for_a_second(proc, err: str) -> bool:
    """The progress line shows a second of the simulated sensor's time recorded."""
    return any(float(t) >= 1.0 for t in re.findall(r"(\d+\.\d) s  recording", err))


def test_ctrl_c_ends_a_simulated_recording_cleanly_with_the_file_complete(tmp_path):
    out = tmp_path / "r.mcap"
    cmd = [sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(out)]
    # recording: the file has grown past its header and first flush
    status, seconds, err, children = _interrupt(cmd, _recording_for_a_second)
    assert status in STOPPED and seconds < 3.0 and "Traceback" not in err, (status, seconds, err[-2000:])
    assert children and not _left(children)
    info = subprocess.run([sys.executable, "-m", "groundstation.cli", "info", str(out)], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0 and "complete" in info.stdout.splitlines()[0], info.stdout + info.stderr
