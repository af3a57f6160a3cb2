"""The command-line contract of the README and docs/monitor.md: a bad option or path ends the command with exit status 2
and one sentence naming it (before anything else is said, with or without a display), no display
means exit 1 and the alternatives, and the monitor's `--stats`, `--quit-after` and `--screenshot`
write what docs/monitor.md lists."""

import json
import subprocess
import sys

import numpy as np
import pytest

from groundstation import cli
from transports.standin import cli as standin_cli


@pytest.fixture
def no_display(monkeypatch):
    """A terminal without X11 or Wayland, where the user chose no Qt platform."""
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM"):
        monkeypatch.delenv(name, raising=False)


def run(main, argv, capsys) -> tuple[int, str]:
    """(exit status, stderr) of a command run in this process, argparse's exits included."""
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    return status, capsys.readouterr().err


def last_line(err: str) -> str:
    return err.strip().splitlines()[-1]


@pytest.mark.parametrize("argv, sentence", [
    (["--udp", "notaport"], "expected HOST:PORT, got 'notaport'"),
    (["--udp", "127.0.0.1:99999"], "port must be in 0..65535"),
    (["--can", "socketcan"], "expected INTERFACE:CHANNEL"),
    (["--simulate", "--scene", "Q"], "unknown scene 'Q'"),
    (["--simulate", "--axis", "95"], "the axis lies in (-90, 90) deg"),
    (["--simulate", "--udp-loss", "150"], "udp loss must be 0..100 %"),
    (["--simulate", "--quit-after", "-1"], "must be > 0"),
    (["--simulate", "--serial", "/dev/ttyACM0"], "--simulate runs its own links; do not combine it with --serial"),
    ([], "choose a source"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["replay", "missing.mcap"], "missing.mcap: no such file"),
])
def test_a_bad_monitor_option_is_named_with_exit_2_even_without_a_display(no_display, capsys, argv, sentence):
    status, err = run(cli.main, argv, capsys)
    assert status == 2
    assert sentence in last_line(err) and last_line(err).startswith("groundstation")
    assert "no display" not in err


def test_without_a_display_the_monitor_says_so_and_names_the_alternatives(no_display, capsys):
    status, err = run(cli.main, ["--simulate"], capsys)
    assert status == 1
    assert err.count("\n") == 1 and "no display here" in err
    # the commands as a user can paste them in the clone (a newcomer's "command not found")
    assert "xvfb-run -a .venv/bin/groundstation --simulate" in err and "QT_QPA_PLATFORM=offscreen" in err
    assert ".venv/bin/groundstation console" in err and ".venv/bin/groundstation record --simulate" in err


def test_replay_without_a_display_says_so(no_display, capsys, tmp_path):
    path = tmp_path / "r.mcap"
    path.write_bytes(b"")
    status, err = run(cli.main, ["replay", str(path)], capsys)
    assert status == 1 and "no display here" in err and "groundstation info" in err


@pytest.mark.parametrize("argv, sentence", [
    (["record", "-o", "x.mcap"], "choose a source"),
    (["record", "--simulate"], "the following arguments are required: -o/--output"),
    (["record", "--simulate", "-o", "/no/such/folder/x.mcap"], "the folder /no/such/folder does not exist"),
    (["record", "--simulate", "--scene", "Z", "-o", "x.mcap"], "unknown scene 'Z'"),
    (["record", "--udp", "host:port", "-o", "x.mcap"], "port must be a number"),
    (["record", "--simulate", "-o", "x.mcap", "--duration", "0"], "must be > 0"),
    (["info", "missing.mcap"], "missing.mcap: no such file"),
    (["info"], "the following arguments are required: file"),
    (["recover", "missing.mcap", "-o", "out.mcap"], "missing.mcap: no such file"),
    (["export", "missing.mcap", "--to", "csv"], "missing.mcap: no such recording"),
    (["export", "missing.mcap", "--to", "xlsx"], "invalid choice: 'xlsx'"),
])
def test_file_commands_name_a_bad_option_or_path_with_exit_2(capsys, monkeypatch, tmp_path, argv, sentence):
    monkeypatch.chdir(tmp_path)
    status, err = run(cli.main, argv, capsys)
    assert status == 2
    assert sentence in last_line(err) and last_line(err).startswith(f"groundstation {argv[0]}")
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "out.mcap").exists()   # nothing half-written


def test_recover_refuses_to_write_over_its_input(capsys, tmp_path):
    path = tmp_path / "cut.mcap"
    path.write_bytes(b"\x89MCAP0\r\n")
    status, err = run(cli.main, ["recover", str(path), "-o", str(tmp_path / "." / "cut.mcap")], capsys)
    assert status == 2 and "the output must be another file than the input" in err
    assert path.read_bytes() == b"\x89MCAP0\r\n"


def test_a_file_that_is_not_a_recording_is_one_sentence(capsys, tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("not an MCAP file\n")
    for argv in (["info", str(path)], ["info", "--json", str(path)], ["recover", str(path), "-o", str(tmp_path / "o.mcap")],
                 ["export", str(path), "--to", "csv"]):
        status, err = run(cli.main, argv, capsys)
        assert status == 2 and err.count("\n") == 1 and "notes.txt: not an MCAP recording" in err, argv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("argv, sentence", [
    (["--scene", "Q"], "unknown scene 'Q'"),
    (["--axis", "90"], "--axis must lie in (-90, 90) deg"),
    (["--stream-fps", "0"], "--stream-fps must be 0.1..350"),
    (["--flow-stride", "0"], "--flow-stride must be 1..240"),
    (["--duration", "-2"], "--duration must be > 0"),
    (["--udp-target", "nohost"], "expected HOST:PORT"),
    (["--udp-loss", "101"], "udp loss must be 0..100 %"),
    (["--can", "virtual"], "expected INTERFACE:CHANNEL"),
    (["--image", "png"], "invalid choice: 'png'"),
    (["--serial", "/no/such/port", "--control-port", "0"], "cannot open serial port /no/such/port"),
])
@pytest.mark.process
def test_sensor_standin_names_a_bad_option_with_exit_2(capsys, argv, sentence):
    status, err = run(standin_cli.main, argv, capsys)
    assert status == 2
    assert sentence in last_line(err) and last_line(err).startswith("sensor-standin")


@pytest.mark.slow
def test_console_prints_the_estimate_beside_the_truth(capsys):
    status = cli.main(["console", "--scene", "B", "--axis", "30", "--rate", "80", "--duration", "2.2"])
    out = capsys.readouterr().out
    assert status == 0
    rows = [line.split() for line in out.splitlines() if line.strip().endswith(tuple("0123456789"))
            and line.lstrip()[0].isdigit()]
    assert len(rows) == 4                                   # twice a second for 2.2 s of sensor time
    true_axis = [float(r[1]) for r in rows]
    assert true_axis == [30.0] * 4
    est = [float(r[4]) for r in rows[1:] if r[4] != "---"]
    assert est and all(abs(a - 30.0) < 5.0 for a in est)   # the estimate follows the truth after 0.5 s


@pytest.mark.process
def test_monitor_quit_after_writes_the_documented_stats_and_a_screenshot(tmp_path):
    stats, shot = tmp_path / "stats.json", tmp_path / "shot.png"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "--simulate", "--scene", "B", "--quit-after", "4",
                           "--stats", str(stats), "--screenshot", str(shot)],
                          env={**__import__("os").environ, "QT_QPA_PLATFORM": "offscreen"},
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(stats.read_text())
    # the keys docs/monitor.md documents for --stats, with values a running monitor gives
    assert s["redraw_fps"] > 0 and s["frames_shown"] > 0
    assert 0 < s["first_frame_s"] < s["elapsed_s"] + 30              # from the process's start: it came
    assert {"serial", "udp", "can"} <= set(s["links"])
    for name in ("serial", "udp", "can"):
        link = s["links"][name]
        assert {"messages_per_s", "bytes_per_s", "loss_percent", "counters"} <= set(link)
    # the rates the links measured (how high depends on how busy the machine is: benchmarks/bench_gui.py)
    assert s["links"]["serial"]["messages_per_s"] > 0 and s["links"]["udp"]["messages_per_s"] > 0
    assert s["links"]["serial"]["messages"] > 0 and s["links"]["udp"]["messages"] > 0
    assert s["latency_ms"]["median"] > 0 and s["latency_ms"]["p95"] >= s["latency_ms"]["median"]
    assert s["dropped_display_frames"] >= 0 and 0 < s["gui_thread_cpu_fraction"] < 2
    import cv2
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (800, 1280)
    assert image.std() > 10 and len(np.unique(image.reshape(-1, 3)[::97], axis=0)) > 20


@pytest.mark.process
def test_info_into_a_pager_that_stops_reading_ends_quietly(tmp_path):
    """`groundstation info F | head -1`: a pipe closed by its reader ends the command with status 0,
    no traceback (here it is closed before the first line, so the first write already fails)."""
    from test_recording import write_first_release
    path = write_first_release(tmp_path / "r.mcap")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "info", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0, err
    assert err == ""
