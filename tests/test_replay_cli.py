"""`groundstation replay` with the monitor's --quit-after, --screenshot and --stats, and its own
--start, --speed and --play, on a short simulated recording made once for the module; a bad
--start or --speed is one sentence and exit 2. The Source dialog (Ctrl+O) opens a recording: its
third choice gives a ReplayConfig, refuses a path that does not exist, and a `current` config
preselects its choice with its fields filled."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from PySide6 import QtGui, QtWidgets

from groundstation import cli, topics
from groundstation.monitor.source_dialog import SourceDialog
from groundstation.recording.replay import SPEED_MAX, SPEED_MIN, Recording, ReplayConfig
from groundstation.streams.live import LiveConfig
from groundstation.streams.simulated import SimulatedConfig

pytestmark = pytest.mark.process       # every test here runs the command line in a process

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "sim.mcap"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "--duration", "3",
                           "-o", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    return path


def replay(tmp_path, *argv, timeout=120) -> subprocess.CompletedProcess:
    """`groundstation replay ARGV` offscreen, its saved layout in a settings folder of its own."""
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen", "XDG_CONFIG_HOME": str(tmp_path / "config")}
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "replay", *map(str, argv)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=timeout)


def replay_stats(tmp_path, *argv) -> dict:
    """The --stats of `groundstation replay ARGV`, which must end with status 0 and no traceback."""
    stats = tmp_path / "stats.json"
    proc = replay(tmp_path, *argv, "--stats", stats)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    return json.loads(stats.read_text())


def test_replay_opens_paused_at_the_start_and_writes_a_screenshot_and_the_stats(recording, tmp_path):
    shot = tmp_path / "out.png"
    s = replay_stats(tmp_path, recording, "--quit-after", "2", "--screenshot", shot)
    r = s["replay"]
    assert set(r) == {"position_s", "duration_s", "speed", "playing", "at_end"}
    assert r["playing"] is False and r["at_end"] is False and r["speed"] == 1.0
    # paused where it opens (ReplaySource.start()): a camera frame at or after the first serial record
    rec = Recording.load(recording)
    first_cells_ns = rec.by_topic[topics.SERIAL_CELLS][0].log_time
    opened_ns = rec.start_ns + round(r["position_s"] * 1e9)
    assert r["position_s"] == pytest.approx((rec.first_frame_ns - rec.start_ns) / 1e9, abs=0.001)
    assert opened_ns >= first_cells_ns - 1_000_000 and any(f.log_time == rec.first_frame_ns for f in rec.frames)
    assert r["duration_s"] == pytest.approx(rec.duration_s)
    # the monitor's --stats figures are there as well
    assert {"redraw_fps", "links", "latency_ms", "frames_shown", "elapsed_s"} <= set(s)
    assert {"serial", "udp"} <= set(s["links"]) and s["redraw_fps"] > 0
    image = QtGui.QImage(str(shot))
    assert not image.isNull()
    assert abs(image.width() - 1280) <= 64 and abs(image.height() - 800) <= 40    # the default layout


def test_replay_start_opens_paused_there(recording, tmp_path):
    r = replay_stats(tmp_path, recording, "--start", "1.5", "--quit-after", "1.5")["replay"]
    assert r["position_s"] == pytest.approx(1.5, abs=0.01) and r["playing"] is False


def test_replay_play_at_a_speed_moves_at_that_speed(recording, tmp_path):
    s = replay_stats(tmp_path, recording, "--play", "--speed", "2", "--quit-after", "1.5")
    r = s["replay"]
    assert r["speed"] == 2.0
    assert r["playing"] or r["at_end"]
    assert r["position_s"] > 1.0
    # from where it opened (the first camera frame, ReplaySource.start()), it played for at least the
    # 1.5 s of --quit-after, at 2x, up to the end; for no longer than the window lived
    rec = Recording.load(recording)
    opened = (rec.first_frame_ns - rec.start_ns) / 1e9
    # (the playing starts with the window's first redraw, which a loaded machine delays: since the
    # station recomputes the noise-corrected fit of every replayed record, 0.1 s of margin failed
    # 2 runs in 7 on an idle machine, so the bound allows 0.25 s of the recording, 125 ms of wall time)
    assert r["position_s"] >= min(opened + 2 * 1.5, r["duration_s"]) - 0.25
    assert r["position_s"] <= opened + 2 * s["elapsed_s"] + 0.1


def test_replay_start_beyond_the_end_is_one_sentence_naming_the_duration(recording, tmp_path):
    proc = replay(tmp_path, recording, "--start", "999")
    duration = Recording.load(recording).duration_s
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("groundstation replay: --start 999") and f"{duration:.2f} s" in lines[0]


@pytest.mark.parametrize("argv, sentence", [
    (["--speed", "50"], f"the replay speed lies in {SPEED_MIN:g}..{SPEED_MAX:g}, got 50"),
    (["--speed", "0.01"], "the replay speed lies in"),
    (["--speed", "fast"], "expected a number, got 'fast'"),
    (["--start", "-1"], "must be >= 0 s"),
    (["--start", "soon"], "expected a number of seconds"),
    (["--quit-after", "0"], "must be > 0"),
])
def test_a_bad_replay_option_is_one_sentence_and_exit_2_even_without_a_display(recording, monkeypatch, capsys,
                                                                                 argv, sentence):
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(SystemExit) as exit_:
        cli.main(["replay", str(recording), *argv])
    assert exit_.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("groundstation replay: error:") and sentence in last


def test_replay_speed_50_from_the_command_line_exits_2(recording, tmp_path):
    proc = replay(tmp_path, recording, "--speed", "50")
    assert proc.returncode == 2 and "the replay speed lies in" in proc.stderr.strip().splitlines()[-1]


def test_replay_options_are_in_its_help_and_the_top_level_epilog():
    replay_help = subprocess.run([sys.executable, "-m", "groundstation.cli", "replay", "--help"], cwd=ROOT,
                                 capture_output=True, text=True, timeout=60).stdout
    for option in ("--start", "--speed", "--play", "--quit-after", "--screenshot", "--stats"):
        assert option in replay_help
    epilog = cli.build_parser().epilog
    assert "groundstation replay" in epilog and "replay have their own --help" in epilog     # one line a command


# ------------------------------------------------------------------------------ the Source dialog

def accept(dialog: SourceDialog) -> bool:
    """Press OK; whether the dialog accepted."""
    buttons = dialog.findChild(QtWidgets.QDialogButtonBox)
    buttons.button(QtWidgets.QDialogButtonBox.StandardButton.Ok).click()
    return dialog.result() == QtWidgets.QDialog.DialogCode.Accepted


@pytest.fixture
def dialog(qtbot):
    def make(**kwargs) -> SourceDialog:
        d = SourceDialog(None, ["A", "B"], **kwargs)
        qtbot.addWidget(d)
        return d
    return make


def test_the_source_dialog_opens_a_recording(dialog, recording):
    d = dialog()
    assert d.simulated.isChecked()
    d.recording.setChecked(True)
    d.path.setText(str(recording))
    assert accept(d)
    assert isinstance(d.config, ReplayConfig) and d.config.path == str(recording)


def test_the_source_dialog_takes_a_split_recordings_folder(dialog, tmp_path):
    d = dialog()
    d.recording.setChecked(True)
    d.path.setText(f"  '{tmp_path}'  ")                         # pasted, quoted
    assert accept(d) and d.config == ReplayConfig(str(tmp_path))


def test_the_source_dialog_refuses_a_recording_that_does_not_exist(dialog, tmp_path):
    d = dialog()
    d.recording.setChecked(True)
    missing = tmp_path / "no-such.mcap"
    d.path.setText(str(missing))
    assert not accept(d)
    assert d.config is None and "no such file or folder" in d.error.text() and str(missing) in d.error.text()
    d.path.setText("")
    assert not accept(d) and d.config is None and "give the recording" in d.error.text()


def test_typing_a_path_or_browsing_chooses_the_recording(dialog, recording, monkeypatch):
    d = dialog()
    d.path.textEdited.emit("x")
    assert d.recording.isChecked() and not d.simulated.isChecked()
    d.simulated.setChecked(True)
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName",
                        staticmethod(lambda *args, **kwargs: (str(recording), "MCAP (*.mcap)")))
    d.browse.click()
    assert d.recording.isChecked() and d.path.text() == str(recording)
    assert accept(d) and d.config == ReplayConfig(str(recording))


def test_the_source_dialog_shows_the_current_source(dialog, recording):
    d = dialog(current=SimulatedConfig(scene="B", seed=7, cameras=2))
    assert d.simulated.isChecked() and d.scene.currentText() == "B" and d.cameras.currentText() == "2"
    assert accept(d)
    assert d.config.scene == "B" and d.config.cameras == 2 and d.config.seed == 7     # what it does not show is kept

    live = LiveConfig.of("udp:0.0.0.0:5005?daemon=192.168.1.10:5006", "serial:loop://", "can:virtual:bench",
                         "mavlink:udpin:0.0.0.0:14550")
    d = dialog(current=live)
    assert d.live.isChecked()
    assert (d.udp.text(), d.serial.currentText(), d.can.text(), d.daemon.text(), d.mavlink.text()) == \
        ("0.0.0.0:5005", "loop://", "virtual:bench", "192.168.1.10:5006", "udpin:0.0.0.0:14550")
    assert accept(d)
    assert d.config == live

    d = dialog(current=ReplayConfig(str(recording)))
    assert d.recording.isChecked() and d.path.text() == str(recording)
    d = dialog(current=ReplayConfig([str(recording.parent / "p0.mcap"), str(recording.parent / "p1.mcap")]))
    assert d.recording.isChecked() and d.path.text() == str(recording.parent)      # a split recording's parts
