"""What a new user meets first on the command line: a file that is not a recording is named as such
(exit 2), a cut-short one is said to be truncated in words; a source that cannot be opened or that
sends nothing is said at once (`record`, `bridge`, `console`), `--require-data` stops such a session
with exit 3, datagrams refused by `--allow` are counted; `console --serial` shows the live sensor's
estimates; `--help` lists every command and describes every option."""

from __future__ import annotations

import io
import json
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from groundstation import cli
from groundstation.recording import commands
from support import wait_until
from test_export import run_cli    # (exit status, stdout, stderr) of a command run in this process
from transports.links.udp import free_udp_port

pytestmark = pytest.mark.process       # every test here runs the command line in a process

ROOT = Path(__file__).resolve().parents[1]
GS = [sys.executable, "-m", "groundstation.cli"]
#: what Python, not a sentence, looks like in a message: an exception's name, a bytes or tuple repr
PYTHON_TEXT = re.compile(r"Error\b|EndOfFile|unpack requires|b'|\\x[0-9a-f]{2}|\(\d+, ")


def gs(*argv, timeout=60, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*GS, *map(str, argv)], capture_output=True, text=True, timeout=timeout, cwd=ROOT, **kwargs)


class Lines:
    """The lines a child writes on a pipe, as they come (progress lines end in \\r), on a thread."""

    def __init__(self, pipe):
        self.text = ""
        self._thread = threading.Thread(target=self._read, args=(pipe,), daemon=True)
        self._thread.start()

    def _read(self, pipe) -> None:
        for chunk in iter(lambda: pipe.read(1), ""):
            self.text += chunk

    def wait(self, needle: str, timeout: float) -> bool:
        return wait_until(lambda: needle in self.text, timeout, 0.02)

    def join(self) -> str:
        self._thread.join(5)
        return self.text


def spawn(*argv, **kwargs) -> tuple[subprocess.Popen, Lines, Lines]:
    """A child with SIGINT at its default (background shells ignore it) and its output read as it comes."""
    proc = subprocess.Popen([*GS, *map(str, argv)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kwargs)
    return proc, Lines(proc.stdout), Lines(proc.stderr)


def write_mcap(path: Path, n: int = 200) -> bytes:
    """A complete recording of `n` small messages in zstd chunks, written with the mcap package."""
    with open(path, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD, chunk_size=2048)
        writer.start(profile="", library="test")
        channel = writer.register_channel("/test/numbers", "json", writer.register_schema("n", "jsonschema", b"{}"))
        for i in range(n):
            writer.add_message(channel, 1_000_000 * (i + 1), json.dumps({"i": i}).encode(), 1_000_000 * (i + 1), i)
        writer.finish()
    return path.read_bytes()


# --- a file that is not a recording, a truncated one ------------------------------------------------

NOT_MCAP = {
    "notes.txt": b"the wiring of the bench, in words\n",
    "empty.mcap": b"",
    "photo.png": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(40),
    "other.mcap": b"\x89MCAP1\r\n" + bytes(64),          # the magic of another version
}


@pytest.mark.parametrize("name", NOT_MCAP)
def test_a_file_that_is_not_mcap_is_named_as_such_with_exit_2_and_nothing_written(name, tmp_path, capsys):
    path = tmp_path / name
    path.write_bytes(NOT_MCAP[name])
    why = "it is empty" if not NOT_MCAP[name] else "it does not start with the MCAP magic bytes"
    for argv in (["info", path], ["info", "--json", path], ["recover", path, "-o", tmp_path / "out.mcap"],
                 ["export", path, "--to", "csv"]):
        status, out, err = run_cli(list(map(str, argv)), capsys)
        assert status == 2, (argv, out, err)
        assert err == f"groundstation {argv[0]}: {path}: not an MCAP recording ({why})\n", argv
        assert out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]         # no recovered file, no export


def test_a_text_file_ends_info_and_recover_with_one_sentence_and_no_traceback(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("not a recording\n")
    for argv in (["info", path], ["recover", path, "-o", tmp_path / "out.mcap"]):
        proc = gs(*argv)
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr == (f"groundstation {argv[0]}: {path}: not an MCAP recording "
                               "(it does not start with the MCAP magic bytes)\n")
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("keep", [0.5, 8], ids=["cut-in-half", "magic-only"])
def test_a_truncated_recording_is_said_truncated_in_words_and_recover_completes_it(keep, tmp_path, capsys):
    whole = write_mcap(tmp_path / "whole.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[:int(len(whole) * keep) if keep < 1 else keep])

    status, out, err = run_cli(["info", str(cut)], capsys)
    assert status == 0 and err == ""
    first = out.splitlines()[0]
    assert "truncated" in first.lower() and "groundstation recover" in first
    assert not PYTHON_TEXT.search(first), first
    status, out, _ = run_cli(["info", "--json", str(cut)], capsys)
    summary = json.loads(out)
    assert status == 0 and summary["complete"] is False
    assert summary["stopped_by"].startswith("the file ends") and not PYTHON_TEXT.search(summary["stopped_by"])

    fixed = tmp_path / "fixed.mcap"
    status, out, err = run_cli(["recover", str(cut), "-o", str(fixed)], capsys)
    assert status == 0 and err == "" and not PYTHON_TEXT.search(out)
    with open(fixed, "rb") as fh:
        numbers = [json.loads(m.data)["i"] for _, _, m in make_reader(fh).iter_messages()]
    assert numbers == list(range(summary["messages"]))          # every message before the cut, in order
    assert (0 < len(numbers) < 200) if keep < 1 else numbers == []


def test_corrupt_data_is_said_in_words(tmp_path, capsys):
    whole = write_mcap(tmp_path / "whole.mcap")
    header_end = 8 + 1 + 8 + struct.unpack_from("<Q", whole, 9)[0]          # magic, then the header record
    bad = tmp_path / "bad.mcap"                     # then a record that claims a terabyte, then the rest
    bad.write_bytes(whole[:header_end] + b"\x05" + struct.pack("<Q", 2**40) + whole[header_end:])
    status, out, _ = run_cli(["info", "--json", str(bad)], capsys)
    stopped_by = json.loads(out)["stopped_by"]
    assert status == 0 and stopped_by.startswith("corrupt data near byte") and "more than 64 MiB" in stopped_by
    assert not PYTHON_TEXT.search(stopped_by), stopped_by


# --- a source that cannot be opened, or that sends nothing -------------------------------------------

def test_record_from_a_missing_serial_port_says_so_at_once_then_that_nothing_came_and_writes_an_empty_file(tmp_path):
    out = tmp_path / "x.mcap"
    proc, _, err = spawn("record", "--serial", "/dev/nonexistent-port", "-o", out, "--duration", 7)
    assert proc.wait(timeout=60) == 0
    text = err.join()
    assert "Traceback" not in text
    said = "groundstation record: serial /dev/nonexistent-port: cannot open (No such file or directory); retrying every 1 s\n"
    assert text.count(said) == 1                                     # once, not once a retry
    progress_before = lambda line: [float(t) for t in re.findall(r"(\d+\.\d) s  recording", text[:text.index(line)])]
    assert max(progress_before(said), default=0) < 1.0             # said in the first second
    silence = "groundstation record: nothing received in the first 5 s from serial /dev/nonexistent-port; still waiting\n"
    assert text.count(silence) == 1 and max(progress_before(silence)) >= 4.5
    assert "wrote" in text.splitlines()[-1] and ": 0 serial records, 0 camera frames" in text.splitlines()[-1]
    info = gs("info", "--json", out)
    assert info.returncode == 0 and json.loads(info.stdout)["complete"] is True


def test_require_data_stops_a_session_that_received_nothing_after_5_s_with_exit_3(tmp_path):
    out = tmp_path / "x.mcap"
    t0 = time.monotonic()
    proc = gs("record", "--serial", "/dev/nonexistent-port", "-o", out, "--duration", 30, "--require-data")
    elapsed = time.monotonic() - t0
    assert proc.returncode == 3, proc.stderr
    assert commands.NO_DATA_S < elapsed < 20                        # about 5 s, well before --duration 30
    assert "Traceback" not in proc.stderr
    assert "groundstation record: nothing received in the first 5 s from serial /dev/nonexistent-port; " \
           "stopping (--require-data)" in proc.stderr
    info = gs("info", "--json", out)
    assert info.returncode == 0 and json.loads(info.stdout)["complete"] is True       # closed cleanly


def test_datagrams_refused_by_allow_are_said_and_counted(tmp_path):
    port = free_udp_port()
    proc, _, err = spawn("record", "--udp", f"127.0.0.1:{port}", "--allow", "10.9.9.9", "-o", tmp_path / "u.mcap",
                         "--duration", 4)
    sent = []

    def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            while proc.poll() is None:
                sock.sendto(b"not from the camera daemon", ("127.0.0.1", port))
                sent.append(1)
                time.sleep(0.02)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    assert proc.wait(timeout=60) == 0
    sender.join(5)
    text = err.join()
    assert "Traceback" not in text
    assert text.count(f"groundstation record: udp 127.0.0.1:{port}: refusing datagrams from ") == 1
    refused = re.search(r"(\d+) UDP datagrams refused by --allow\n$", text)
    assert refused, text[-300:]
    assert 0 < int(refused.group(1)) <= len(sent)


def test_console_on_a_missing_port_says_so_and_ctrl_c_ends_it_cleanly():
    proc, out, err = spawn("console", "--serial", "/dev/nonexistent")
    try:
        assert err.wait("cannot open", 30), err.text
        time.sleep(1.0)                                  # the table runs on: the link keeps retrying
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=3) == 0
    finally:
        proc.kill()
    assert err.join() == ("groundstation console: serial /dev/nonexistent: cannot open (No such file or directory); "
                          "retrying every 1 s\n")
    assert out.join().splitlines()[-1] == "stopped"


def test_console_shows_the_live_sensors_estimates_read_on_a_serial_port():
    standin = subprocess.Popen([sys.executable, "-m", "transports.standin.cli", "--serial", "pty", "--quiet",
                                "--control-port", "0", "--axis", "-35", "--rate", "80", "--duration", "40"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    said = Lines(standin.stdout)
    row = re.compile(r"^\s+\d+\.\ds \|", re.M)

    def rows(text: str) -> list[list[str]]:
        return [line.split() for line in text.splitlines() if row.match(line)]

    try:
        assert said.wait("\n", 60) and said.text.startswith("serial: /dev/pts/"), said.text
        # the table runs until it shows 3 estimates (a busy machine's stand-in starts late), then Ctrl-C
        proc, out, err = spawn("console", "--serial", said.text.split()[1])
        try:
            assert wait_until(lambda: sum(r[2] != "---" for r in rows(out.text)) >= 3, 60), out.text
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0
        finally:
            proc.kill()
    finally:
        standin.terminate()
        standin.wait(30)
    assert err.join() == ""
    shown = rows(out.join())
    estimates = [(float(r[2]), float(r[3]), float(r[4])) for r in shown if r[2] != "---"]
    assert len(estimates) >= 3
    assert all(abs(axis + 35) < 3 and abs(rate - 80) < 8 and valid > 50 for axis, rate, valid in estimates[1:]), rows


def test_console_refuses_links_that_carry_no_estimates(capsys):
    status, _, err = run_cli(["console", "--udp", "127.0.0.1:5005", "--duration", "1"], capsys)
    assert status == 2 and "--udp, --can and --mavlink carry none" in err.splitlines()[-1]


def test_console_runs_the_axis_its_help_says(monkeypatch, capsys):
    import groundstation.console
    called = []
    monkeypatch.setattr(groundstation.console, "run_console", lambda *a: called.append(a) or 0)
    assert cli.main(["console", "--duration", "1"]) == 0
    axis = called[0][2]
    status, out, _ = run_cli(["--help"], capsys)
    assert f"console: a constant {axis:g})" in " ".join(out.split())


# --- help -----------------------------------------------------------------------------------------

def test_the_main_help_lists_every_command_with_a_line_each():
    proc = gs("--help")
    assert proc.returncode == 0
    for command in ("monitor", "console", "record", "bridge", "info", "recover", "export", "replay"):
        assert re.search(rf"^  groundstation {command} +\w", proc.stdout, re.M), command


def _undescribed(help_text: str) -> list[str]:
    """The options of an argparse help without a description: an entry is its flags (and metavar),
    two spaces or more, then its help on the same line, or on the next lines, indented."""
    out = []
    for first, more in re.findall(r"^  (-.*)\n?((?: {10,}.*\n)*)", help_text, re.M):
        flags, *described = re.split(r" {2,}", first.strip(), maxsplit=1)
        if not described and not more.strip():
            out.append(flags)
    return out


@pytest.mark.parametrize("command", cli.FILE_COMMANDS)
def test_every_option_of_a_file_command_is_described(command, capsys):
    status, out, _ = run_cli([command, "--help"], capsys)
    assert status == 0 and out.startswith(f"usage: groundstation {command}")
    assert _undescribed(out) == []
    if command in ("record", "bridge"):
        for option in ("--simulate", "--udp", "--serial", "--can", "--mavlink", "--daemon", "--allow", "--scene",
                       "--seed", "--axis", "--rate", "--udp-loss", "--cameras", "--require-data"):
            assert re.search(rf"^  {option}[ \n]", out, re.M), option


def test_the_help_check_finds_an_option_without_help():
    ap = __import__("argparse").ArgumentParser(prog="x")
    ap.add_argument("--udp", metavar="HOST:PORT")
    ap.add_argument("--serial", metavar="PORT", help="read CELLS")
    assert _undescribed(ap.format_help()) == ["--udp HOST:PORT"]


def test_record_help_describes_each_source_option_in_a_subprocess():
    proc = gs("record", "--help")
    assert proc.returncode == 0 and _undescribed(proc.stdout) == []
    assert "nothing is received in the first 5 s" in " ".join(proc.stdout.split())


def test_link_trouble_is_the_os_words_not_the_librarys_text():
    class Serial:
        name, url = "serial", "/dev/ttyUSB0"

    class Mavlink:
        name, connection_text = "mavlink", "/dev/ttyACM1,57600"

    cases = [
        (Serial, "/dev/ttyUSB0: cannot open ([Errno 2] could not open port /dev/ttyUSB0: [Errno 2] No such file or "
                 "directory: '/dev/ttyUSB0'); retrying every 1 s", False,
         "cannot open (No such file or directory); retrying every 1 s"),
        (Serial, "/dev/ttyUSB0: cannot open (Could not configure port: (25, 'Inappropriate ioctl for device')); "
                 "retrying every 1 s", False, "cannot open (Inappropriate ioctl for device); retrying every 1 s"),
        (Serial, "/dev/ttyUSB0: vanished ([Errno 5] Input/output error); reopening every 1 s", True,
         "lost (Input/output error); reopening every 1 s"),
        (Mavlink, "cannot open the MAVLink connection '/dev/ttyACM1': [Errno 13] could not open port /dev/ttyACM1: "
                  "[Errno 13] Permission denied: '/dev/ttyACM1'; retrying every second", False,
         "cannot open (Permission denied); retrying every second"),
        (Serial, "stopped by an error (see log)", True, "stopped by an error (see log)"),
    ]
    for link, status, opened, said in cases:
        assert commands.link_trouble(link, status, opened) == said
    assert commands.link_label(Mavlink) == "mavlink /dev/ttyACM1,57600"


def test_record_says_nothing_about_a_source_that_delivers(tmp_path, monkeypatch):
    """The simulated sensor's links open and deliver: no trouble line, no 'nothing received', and
    --require-data does not stop the session (the wait shortened to keep the test short)."""
    monkeypatch.setattr(commands, "NO_DATA_S", 2.0)
    status = io.StringIO()
    from groundstation.sources import open_source
    from groundstation.streams.hub import DataHub
    from groundstation.streams.simulated import SimulatedConfig
    hub = DataHub()
    source = open_source(hub, SimulatedConfig(scene="B"))
    assert commands.record(hub, source, str(tmp_path / "s.mcap"), commands.NO_DATA_S + 1.0, status=status,
                           require_data=True) == 0
    text = status.getvalue()
    said = [line for line in text.splitlines() if "groundstation record:" in line]
    # no trouble line: only when its first frame came (the start itself is announced by the command)
    assert len(said) == 1 and re.search(r"the simulated sensor made its first frame \d+\.\d s after its start$",
                                        said[0]), text
    assert re.search(r"wrote .*: [1-9][\d,]* messages \(.*/serial [1-9][\d,]*.*\): [1-9][\d,]* serial records", text), text


def test_the_link_watch_says_each_thing_once_and_when_a_port_comes_back():
    from transports.stats import LinkStats

    class Serial:
        name, url = "serial", "/dev/ttyUSB0"
        stats = LinkStats("serial")

    now = [0.0]
    watch = commands.LinkWatch({"serial": Serial}, "groundstation record", clock=lambda: now[0])
    assert watch.check() == []                                     # not tried yet: nothing to say
    Serial.stats.status = ("/dev/ttyUSB0: cannot open ([Errno 13] could not open port /dev/ttyUSB0: [Errno 13] "
                           "Permission denied: '/dev/ttyUSB0'); retrying every 1 s")
    said = ["groundstation record: serial /dev/ttyUSB0: cannot open (Permission denied); retrying every 1 s"]
    assert watch.check() == said and watch.check() == []           # once, not once a retry
    now[0] = commands.NO_DATA_S - 0.1
    assert watch.check() == [] and not watch.silent
    now[0] = commands.NO_DATA_S
    assert watch.check() == ["groundstation record: nothing received in the first 5 s from serial /dev/ttyUSB0; "
                             "still waiting"] and watch.silent
    Serial.stats.connected, Serial.stats.status = True, "/dev/ttyUSB0: open"
    assert watch.check() == ["groundstation record: serial /dev/ttyUSB0: open now"] and watch.check() == []
