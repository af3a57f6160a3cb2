"""MCAP files that a validator passes: every recording the ground station writes (a recording, each
part of a split one, one finished after Ctrl-C, a recovered copy) is checked with a third-party MCAP
validator, `pymcap-cli`'s `doctor` (a test dependency), which reads the file record by record
against the MCAP specification. mcap's own `Writer` declares a Summary Offset for the attachment
index group that a recording never holds; the doctor reports it as SUMMARY_OFFSET_WITHOUT_GROUP."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import mcap.writer
import pytest
from pymcap_cli.doctor import FindingCode, Severity, examine_mcap

from groundstation import topics
from groundstation.recording import commands, recorder as recorder_module
from groundstation.recording.recorder import Recorder
from transports import icd
from transports.codecs import CellsRecord

from support import wait_until

ROOT = Path(__file__).resolve().parents[1]


def doctor(path: Path):
    with open(path, "rb") as fh:
        return examine_mcap(fh, path.stat().st_size, str(path))


def problems(path: Path) -> list[str]:
    """The doctor's errors and warnings about `path` (its notes, e.g. "no attachments", are not)."""
    return [f"{f.severity.value} {f.code.value}: {f.message}" for f in doctor(path).findings
            if f.severity in (Severity.ERROR, Severity.WARNING)]


def short_recording(path: Path) -> Path:
    recorder = Recorder(path, session={"test": "validity"})
    for seq in range(100):
        recorder.offer(topics.SERIAL_CELLS, CellsRecord(seq, seq * 2857, 0, 3, (0.5,) * icd.N_DENDRITES,
                                                       (-0.25,) * icd.N_AXON, 10.0, 60.0), 100.0 + seq / 350)
    assert recorder.stop() is None
    return path


def test_a_recording_and_its_recovered_copy_pass_the_mcap_doctor(tmp_path):
    path = short_recording(tmp_path / "short.mcap")
    report = doctor(path)
    assert report.message_count >= 100
    assert problems(path) == []
    assert report.finding_count(FindingCode.SUMMARY_OFFSET_WITHOUT_GROUP) == 0
    assert report.finding_count(FindingCode.MISSING_SUMMARY_OFFSET) == 0     # every group present has one
    copy = tmp_path / "copy.mcap"
    assert commands.recover(path, str(copy)) == 0
    assert problems(copy) == []


def test_mcaps_own_writer_declares_the_empty_attachment_group_and_the_doctor_says_so(tmp_path, monkeypatch):
    """What the recorder wrote before: the same recording through mcap's Writer as it comes."""
    monkeypatch.setattr(recorder_module, "Writer", mcap.writer.Writer)
    path = short_recording(tmp_path / "old.mcap")
    assert problems(path) == ["error SUMMARY_OFFSET_WITHOUT_GROUP: SummaryOffset points to missing group "
                              "AttachmentIndex"]


def record(*argv) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", *map(str, argv)],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


@pytest.mark.process
def test_simulated_recordings_whole_split_and_stopped_by_ctrl_c_pass_the_mcap_doctor(tmp_path):
    whole = tmp_path / "whole.mcap"
    record("-o", whole, "--duration", "2")
    record("-o", tmp_path / "day.mcap", "--duration", "3", "--split", "1s")
    parts = sorted((tmp_path / "day").glob("*.mcap"))
    assert len(parts) >= 2, parts
    # Ctrl-C: the recorder finishes the file (summary and footer) as it stops
    stopped = tmp_path / "stopped.mcap"
    with open(tmp_path / "stderr.txt", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(stopped)],
                                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            assert wait_until(lambda: stopped.exists() and stopped.stat().st_size > 3_000_000, timeout=120), \
                "the recording never grew past 3 MB"
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=60) == 0
        finally:
            proc.kill()
    for path in (whole, *parts, stopped):
        assert problems(path) == [], path
    # (a split's last part can hold no message: the rotation came just before the end)
    assert doctor(whole).message_count > 0 and doctor(stopped).message_count > 0
    assert sum(doctor(p).message_count for p in parts) > 0
