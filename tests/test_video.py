"""The MP4 export's time line and codec (groundstation.recording.video): each video frame is shown
at its image's sensor time, the video lasts as long as the recording's images, it is H.264 where
PyAV's FFmpeg has an H.264 encoder, and the fallback to MPEG-4 Part 2 is said and written in the file.

The recordings are written by the real Recorder from frames with known sensor times at an uneven
rate (a late frame, a burst), and the videos are decoded with PyAV, as a player would."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout

import av
import numpy as np
import pytest

from groundstation import topics
from groundstation.cli import main as cli_main
from groundstation.recording.export import export
from groundstation.recording.recorder import Recorder
from groundstation.recording.video import ENCODERS_ENV, FALLBACK_ENCODER, TIME_BASE
from transports import icd
from transports.codecs import Cells, Frame, ImageRaw, Meta

SIZE = 120
T_US0 = 1_234_567                         # the sensor clock at the first frame, µs
# the sensor-time steps between frames, µs: 20 frames/s, a frame late, two in a burst, a gap
STEPS_US = [50_000, 50_000, 80_000, 20_000, 50_000, 2_857, 47_143, 150_000, 50_000, 50_000, 50_000]
T_US = [T_US0 + sum(STEPS_US[:k]) for k in range(len(STEPS_US) + 1)]
MEDIAN_STEP_US = 50_000


def _record(path):
    recorder = Recorder(path)
    rng = np.random.default_rng(3)
    for k, t_us in enumerate(T_US):
        cells = Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 10.0 + k, 30.0)
        pixels = rng.integers(0, 256, (SIZE, SIZE), dtype=np.uint8)
        frame = Frame(k, Meta(100 + k, t_us, 1.0, 900.0, SIZE, SIZE, 0), ImageRaw(SIZE, SIZE, pixels), None, cells)
        # received at a steady 1/30 s whatever the sensor's time: the video must follow the sensor
        recorder.offer(topics.camera_topic(0, "image"), frame, 100.0 + k / 30)
    assert recorder.stop() is None
    return path


@pytest.fixture(scope="module")
def uneven(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("video") / "uneven.mcap")


def _decode(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        pts = [frame.pts for frame in container.decode(stream)]
        return (stream.codec_context.name, pts, stream.time_base, stream.duration,
                dict(container.metadata))


def _check_times(pts, time_base, duration):
    assert time_base == TIME_BASE
    tick = float(TIME_BASE)
    want = [(t - T_US[0]) / 1e6 for t in T_US]
    assert len(pts) == len(T_US)                                        # one video frame per image
    assert all(abs(p * tick - w) <= tick for p, w in zip(pts, want)), list(zip(pts, want))
    # the video lasts from the first image to the end of the last one (its duration: the median step)
    span = (T_US[-1] - T_US[0] + MEDIAN_STEP_US) / 1e6
    assert abs(duration * tick - span) <= tick


def test_mp4_is_h264_with_each_frame_at_its_sensor_time(uneven, tmp_path):
    out = export(uneven, "mp4", tmp_path / "uneven.mp4")
    codec, pts, time_base, duration, metadata = _decode(out)
    assert codec == "h264"                                              # PyAV's wheels carry libx264
    _check_times(pts, time_base, duration)
    assert metadata["comment"].startswith("H.264 (") and "sensor time" in metadata["comment"]
    # not the receive times (1/30 s apart): those would have made a video of 12/30 s, not 0.65 s
    assert abs(duration * float(TIME_BASE) - 12 / 30) > 0.2


def test_without_an_h264_encoder_the_video_is_mpeg4_and_the_export_says_so(uneven, tmp_path, monkeypatch):
    monkeypatch.setenv(ENCODERS_ENV, "no_such_h264_encoder")             # this FFmpeg has no such encoder
    out = tmp_path / "fallback.mp4"
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        code = cli_main(["export", str(uneven), "--to", "mp4", "--out", str(out)])
    assert code == 0 and stdout.getvalue() == f"wrote {out}\n"
    said = [line for line in stderr.getvalue().replace("\r", "\n").splitlines() if "MPEG-4" in line]
    assert said == [f"export mp4: the video is MPEG-4 Part 2 ({FALLBACK_ENCODER}), which browsers do not play: "
                    "this FFmpeg has no H.264 encoder that opens (tried no_such_h264_encoder)."]
    codec, pts, time_base, duration, metadata = _decode(out)
    assert codec == "mpeg4" and metadata["comment"].startswith("MPEG-4 Part 2 (mpeg4), which browsers do not play")
    _check_times(pts, time_base, duration)                               # the same times


def test_with_h264_nothing_is_said_but_the_bar(uneven, tmp_path):
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        code = cli_main(["export", str(uneven), "--to", "mp4", "--out", str(tmp_path / "h.mp4")])
    assert code == 0 and "MPEG-4" not in stderr.getvalue() and stderr.getvalue().endswith("100 %\n")
