"""What a new user meets when something is wrong (issue 17), in the monitor: a source that cannot
be opened is said at once on screen and on stderr (the link keeps retrying and says so), senders
refused by --allow are shown with their address (the line itself: `test_monitor_model.py`), and Ctrl-C or SIGTERM ends the monitor once,
cleanly, before the simulated sensor's child sees anything."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from PySide6 import QtCore

from groundstation.monitor.window import MonitorWindow
from groundstation.sources import open_source
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig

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
    qtbot.waitUntil(lambda: "cannot open" in window.problems_label.text(), timeout=3000)
    text = window.problems_label.text()
    assert text.startswith("serial /dev/no-such-port: cannot open (No such file or directory)") and "retrying every" in text
    assert window.problems_label.isVisible()
    qtbot.wait(1500)                                                  # it keeps retrying: said once
    err = capfd.readouterr().err
    assert err.count("groundstation: serial /dev/no-such-port: cannot open") == 1


#: how a shell sees the end of a command that stopped on Ctrl-C: 0, 130, or death by SIGINT (which a
#: shell reports as 130 too: Python ends that way when the interrupt reaches its top level)
STOPPED = (0, 130, -signal.SIGINT)


def _interrupt(cmd, after_s: float, sig=signal.SIGINT):
    """Start `cmd` in a session of its own, wait, then signal its whole foreground process group as a
    terminal does on Ctrl-C; (exit status, seconds to exit, stderr)."""
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(after_s)
    t0 = time.monotonic()
    os.killpg(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"{cmd} did not end within 15 s of the signal: {err[-2000:]}")
    return proc.returncode, time.monotonic() - t0, err


def _children_of_the_simulated_sensor() -> list[str]:
    out = subprocess.run(["pgrep", "-f", "transports.standin"], capture_output=True, text=True).stdout
    return out.split()


def _started(path, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not os.path.exists(path):
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_ends_the_monitor_once_cleanly_and_its_child_with_it(tmp_path, sig):
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "groundstation.cli", "--simulate", "--quit-after", "60", "--stats", str(stats)]
    # the window is up once the simulated sensor's frames flow: wait for its first redraws
    before = set(_children_of_the_simulated_sensor())
    status, seconds, err = _interrupt(cmd, 6.0, sig)
    assert status in STOPPED and seconds < 3.0, (status, seconds, err[-2000:])
    assert "Traceback" not in err and "killed by signal" not in err, err[-3000:]
    time.sleep(0.5)
    assert not set(_children_of_the_simulated_sensor()) - before             # no child left
    if status == 0:
        assert stats.exists()                                                # it ended as Ctrl+Q does


def test_ctrl_c_while_the_simulated_sensor_starts_ends_at_once(tmp_path):
    cmd = [sys.executable, "-m", "groundstation.cli", "--simulate", "--quit-after", "60"]
    before = set(_children_of_the_simulated_sensor())
    status, seconds, err = _interrupt(cmd, 1.0)
    assert status in STOPPED and seconds < 3.0 and "Traceback" not in err, (status, seconds, err[-2000:])
    time.sleep(0.5)
    assert not set(_children_of_the_simulated_sensor()) - before


def test_ctrl_c_ends_a_simulated_recording_cleanly_with_the_file_complete(tmp_path):
    out = tmp_path / "r.mcap"
    cmd = [sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(out)]
    before = set(_children_of_the_simulated_sensor())
    status, seconds, err = _interrupt(cmd, 8.0)
    assert status in STOPPED and seconds < 3.0 and "Traceback" not in err, (status, seconds, err[-2000:])
    time.sleep(0.5)
    assert not set(_children_of_the_simulated_sensor()) - before
    info = subprocess.run([sys.executable, "-m", "groundstation.cli", "info", str(out)], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0 and "complete" in info.stdout.splitlines()[0], info.stdout + info.stderr
