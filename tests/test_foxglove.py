"""Foxglove: the flow as ImageAnnotations (geometry, schema, timestamps), the live bridge (a client
written from the protocol, not the SDK), and split recordings that PlotJuggler and Foxglove can open."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation import topics
from groundstation.annotations import LENGTH_BIN_COLOURS, flow_annotations
from groundstation import bridge as bridge_module
from groundstation.bridge import FoxgloveBridge, is_loopback, parse_address
from groundstation.recording import commands
from groundstation.recording.mcap_io import scan, session_parts
from groundstation.recording.recorder import Recorder, Split, parse_split, part_path
from groundstation.recording.replay import Recording
from groundstation.streams.hub import DataHub
from sensor_core.flowfield import arrow_scale, block_mean_field
from transports import icd
from transports.codecs import Cells, CellsRecord, EstimateRecord, Flow, Frame, ImageRaw, Meta

from foxglove_client import FoxgloveClient
from support import DEADLINE_MS, wait_for, wait_until

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = {name: json.loads((ROOT / "resources" / "foxglove" / f"{name.split('.')[1]}.json").read_text())
             for name in ("foxglove.ImageAnnotations", "foxglove.RawImage", "foxglove.CompressedImage")}


def published_validator(name: str):
    return jsonschema.Draft202012Validator(PUBLISHED[name])


def one_block_flow(u: float, v: float, rows=range(12, 18), cols=range(18, 24)) -> np.ndarray:
    """A 60 x 60 flow at stride 4, zero but for one 24-pixel block of samples (rows 48..68 px,
    columns 72..92 px by default) that all move by (u, v)."""
    values = np.zeros((2, 60, 60), np.float32)
    values[0][np.ix_(rows, cols)] = u
    values[1][np.ix_(rows, cols)] = v
    return values


def segments(annotation: dict) -> np.ndarray:
    """The LINE_LIST's points as (segments, 2 ends, xy)."""
    (points,) = annotation["points"]
    assert points["type"] == 4                                  # LINE_LIST
    xy = np.array([[p["x"], p["y"]] for p in points["points"]])
    return xy.reshape(-1, 2, 2)


# --- the arrows' geometry ----------------------------------------------------------------------------

def test_an_arrow_starts_at_its_block_centre_and_ends_where_the_mean_flow_says_in_foxglove_pixels():
    u, v = 3.0, -1.0
    annotation = json.loads(flow_annotations(one_block_flow(u, v), 4, 1_234_567_890_123))
    segs = segments(annotation)
    assert len(segs) == 3                                       # one arrow: its shaft and two head strokes
    meta = {kv["key"]: kv["value"] for kv in annotation["metadata"]}
    scale = float(meta["pixels_per_flow_unit"])
    assert meta["arrows"] == "1" and meta["block_px"] == "24"
    # samples at pixel rows 48, 52, .., 68 and columns 72, .., 92; Foxglove's origin is the top-left
    # corner of the top-left pixel, so pixel (row r, col c) is centred on (c + 0.5, r + 0.5)
    origin = np.array([82.5, 58.5])
    np.testing.assert_allclose(segs[0, 0], origin, atol=0.006)
    np.testing.assert_allclose(segs[0, 1], origin + scale * np.array([u, v]), atol=0.006)
    # the only arrow is "the longest": it spans one block, rightward and up (y grows downward)
    assert math.isclose(float(np.hypot(*(segs[0, 1] - segs[0, 0]))), 24.0, abs_tol=0.01)
    # the head strokes leave the tip backwards, a third of the shaft or less, on either side of it
    tip = segs[0, 1]
    shaft = segs[0, 1] - segs[0, 0]
    for stroke in segs[1:]:
        np.testing.assert_allclose(stroke[0], tip, atol=0.006)
        back = stroke[1] - tip
        assert np.dot(back, shaft) < 0 and np.hypot(*back) <= 0.31 * np.hypot(*shaft)
    sides = [np.sign(shaft[0] * (s[1] - tip)[1] - shaft[1] * (s[1] - tip)[0]) for s in segs[1:]]
    assert sorted(sides) == [-1.0, 1.0]


def colour(c: dict) -> tuple:
    return tuple(round(c[k] * 255) for k in "rgb")


def test_arrows_are_coloured_by_their_length_in_blocks():
    """Two blocks, one moving half as fast: the longer spans about one block (the 95th percentile
    of the lengths does), the shorter about half; each segment has its arrow's colour."""
    values = one_block_flow(3.0, -1.0) + one_block_flow(1.5, -0.5, rows=range(24, 30), cols=range(24, 30))
    annotation = json.loads(flow_annotations(values, 4, 0))
    (points,) = annotation["points"]
    segs = segments(annotation)
    lengths = np.hypot(*(segs[0::3, 1] - segs[0::3, 0]).T) / 24.0
    assert sorted(np.round(lengths, 3)) == [0.513, 1.026]
    colours = [colour(c) for c in points["outline_colors"]]
    assert len(colours) == len(segs) == 6
    for k, length in enumerate(lengths):
        expected = LENGTH_BIN_COLOURS[2] if length > 1.0 else LENGTH_BIN_COLOURS[1]
        assert colours[3 * k:3 * k + 3] == [expected] * 3


def test_the_block_mean_averages_only_finite_samples_inside_the_image_circle():
    values = one_block_flow(2.0, 0.0)
    values[0, 12, 18] = np.nan                                  # one sample of the block is not finite
    values[0, 13, 18] = 8.0                                     # and one moves faster
    values[0][np.ix_(range(0, 6), range(0, 6))] = 50.0          # a corner block: outside the image circle
    field = block_mean_field(values, 4)
    (k,) = np.flatnonzero(field.u > 0)
    assert field.samples[k] == 35                               # 36 samples, one NaN
    assert math.isclose(field.u[k], (34 * 2.0 + 8.0) / 35, rel_tol=1e-6)
    assert not np.any(field.u > 10)                             # the corner's 50s were outside the lens
    assert math.isclose(arrow_scale(field), 24.0 / field.u[k], rel_tol=1e-6)


def test_a_roll_shows_as_a_rotating_field_of_arrows():
    """A roll about the optical axis: the flow turns around the image centre; the block means keep
    that pattern (tangential arrows, all turning the same way)."""
    h = w = 60
    rows, cols = np.mgrid[0:h, 0:w] * 4.0
    dx, dy = cols - 119.5, rows - 119.5
    rng = np.random.default_rng(3)
    values = np.stack([-dy, dx]).astype(np.float32) * 0.01 + rng.normal(0, 0.5, (2, h, w)).astype(np.float32)
    segs = segments(json.loads(flow_annotations(values, 4, 0)))
    shafts = segs[0::3]
    r = shafts[:, 0] - 120.0
    d = shafts[:, 1] - shafts[:, 0]
    turning = np.sign(r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0])
    far = np.hypot(*r.T) > 30                                   # near the centre the noise wins
    assert far.sum() > 40 and np.mean(turning[far] > 0) > 0.95


# --- annotations in what is recorded ---------------------------------------------------------------

def frame(frame_id=7, t_us=123_456_789, camera=0, flow=True, missing_rows=None, noise=False) -> Frame:
    pixels = (np.random.default_rng(frame_id).integers(0, 256, (240, 240), np.uint8) if noise
              else np.full((240, 240), 100, np.uint8))
    image = ImageRaw(240, 240, pixels) if missing_rows is None else ImageRaw(240, 240, pixels, missing_rows)
    return Frame(frame_id, Meta(frame_id, t_us, 1.0, 900.0, 240, 240, camera), image,
                 Flow.from_values(one_block_flow(1.0, 1.0), 4) if flow else None,
                 Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 5.0, 6.0))


def test_a_frame_is_recorded_with_its_annotations_stamped_like_its_image_and_valid_against_foxglove():
    records = {r.topic: r for r in topics.to_record(frame(camera=1))}
    assert set(records) == {"/camera/1/image", "/camera/1/flow", "/camera/1/cells", "/camera/1/annotations"}
    image, annotation = (json.loads(records[t].data) for t in ("/camera/1/image", "/camera/1/annotations"))
    assert annotation["timestamp"] == image["timestamp"] == {"sec": 123, "nsec": 456_789_000}
    published_validator("foxglove.ImageAnnotations").validate(annotation)
    published_validator("foxglove.RawImage").validate(image)
    assert records["/camera/1/annotations"].schema == "foxglove.ImageAnnotations"
    assert records["/camera/1/annotations"].publish_ns == records["/camera/1/image"].publish_ns
    # the schemas the recorder writes are Foxglove's as published
    assert topics.schema("foxglove.ImageAnnotations") == PUBLISHED["foxglove.ImageAnnotations"]
    assert topics.schema("foxglove.RawImage") == PUBLISHED["foxglove.RawImage"]


def test_no_annotations_without_flow_or_over_an_image_that_is_not_recorded():
    assert "/camera/0/annotations" not in {r.topic for r in topics.to_record(frame(flow=False))}
    partial = frame(missing_rows=np.r_[np.zeros(200, bool), np.ones(40, bool)])
    assert {r.topic for r in topics.to_record(partial)} == {"/camera/0/flow", "/camera/0/cells"}


@pytest.mark.process
def test_done_when_a_simulated_recordings_annotations_are_valid_and_share_their_images_timestamps(tmp_path):
    """`groundstation record --simulate`, read back with the mcap package's indexed reader (as
    Foxglove reads a file): every annotation valid against Foxglove's published schema, >= 99 % of
    them with a timestamp equal to an image's of their camera."""
    path = tmp_path / "sim.mcap"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(path),
                           "--duration", "4"], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    validator = published_validator("foxglove.ImageAnnotations")
    stamps, annotations = set(), []
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert summary.schemas[channels["/camera/0/annotations"].schema_id].name == "foxglove.ImageAnnotations"
        for _, channel, message in reader.iter_messages(topics=["/camera/0/image", "/camera/0/annotations"]):
            d = json.loads(message.data)
            stamp = (d["timestamp"]["sec"], d["timestamp"]["nsec"])
            if channel.topic == "/camera/0/image":
                stamps.add(stamp)
            else:
                validator.validate(d)
                annotations.append((stamp, d))
    assert len(annotations) >= 40, len(annotations)             # ~30 frames/s for 4 s
    paired = sum(stamp in stamps for stamp, _ in annotations)
    assert paired / len(annotations) >= 0.99, (paired, len(annotations))
    # the simulated scene moves: arrows in nearly every frame (the very first may have no flow yet)
    drawn = [len(d["points"][0]["points"]) // 6 for _, d in annotations]
    assert np.mean(np.array(drawn) >= 20) >= 0.9, drawn


# --- the live bridge -----------------------------------------------------------------------------------

def cells(seq: int, camera: int = 0) -> CellsRecord:
    return CellsRecord(seq, seq * 2857, camera, 3, (0.5,) * icd.N_DENDRITES, (-0.25,) * icd.N_AXON, 10.0, 60.0)


@pytest.fixture
def bridge():
    hub = DataHub()
    b = FoxgloveBridge(hub, port=0)
    yield hub, b
    b.stop()


def advertised_validator(channel: dict):
    assert channel["schemaEncoding"] == "jsonschema"
    return jsonschema.Draft202012Validator(json.loads(channel["schema"]))


def test_a_protocol_client_gets_the_recorders_topics_schemas_and_bytes(bridge):
    hub, b = bridge
    hub.publish(topics.SERIAL_CELLS, cells(0))              # advertises /serial/cells
    with FoxgloveClient(b.url) as client:
        assert client.subprotocol == "foxglove.sdk.v1"
        wait_for(lambda: "/serial/cells" in client.topics(), what="/serial/cells advertised")
        wait_for(lambda: b.clients == 1, what="the client's subscription")
        hub.publish(topics.camera_topic(0, "image"), frame())   # advertises the camera's topics
        wait_for(lambda: "/camera/0/annotations" in client.topics(), what="the camera topics advertised")
        # every channel the bridge now has with a subscriber: under load a subscription can answer
        # a channel that was already advertised again (see the bridge's docstring), so counting the
        # subscriptions made is not enough
        wait_for(lambda: len(b._channels) >= 5 and all(c.has_sinks() for c in list(b._channels.values())),
                 what="a subscriber on every channel")
        for seq in range(1, 201):
            hub.publish(topics.SERIAL_CELLS, cells(seq))
        hub.publish(topics.camera_topic(0, "image"), frame(frame_id=8, t_us=200_000_000))
        wait_for(lambda: client.data["/serial/cells"].count >= 200 and
                 client.data.get("/camera/0/annotations") is not None and client.data["/camera/0/annotations"].count,
                 what="the messages")
        assert not client.errors
        got = client.data
        # the same bytes the recorder writes of what the hub holds (stamped with its sensor time)
        newest = hub.newest(topics.SERIAL_CELLS, key=0)
        assert newest == cells(200) and newest.sensor_time is not None
        assert got["/serial/cells"].payloads[-1] == topics.to_record(newest)[0].data
        by_topic = {r.topic: r.data for r in topics.to_record(hub.newest(topics.camera_topic(0, "image")))}
        for topic in ("/camera/0/image", "/camera/0/annotations", "/camera/0/cells", "/camera/0/flow"):
            assert got[topic].payloads[-1] == by_topic[topic], topic
        # every JSON message valid against the schema advertised for its channel
        for topic, d in got.items():
            if d.channel["encoding"] == "json":
                validator = advertised_validator(d.channel)
                for payload in d.payloads:
                    validator.validate(json.loads(payload))
        assert got["/camera/0/image"].channel["schemaName"] == "foxglove.RawImage"
        assert got["/camera/0/annotations"].channel["schemaName"] == "foxglove.ImageAnnotations"
        assert got["/camera/0/flow"].channel["encoding"] == topics.FLOW_ENCODING
        assert [json.loads(p)["seq"] for p in got["/serial/cells"].payloads][-200:] == list(range(1, 201))


def test_nothing_is_encoded_for_a_channel_nobody_subscribed_to(bridge, monkeypatch):
    hub, b = bridge
    encoded = []
    real = topics.encode_image
    monkeypatch.setattr(topics, "encode_image", lambda *a: encoded.append(1) or real(*a))
    annotated = []
    real_annotations = topics.flow_annotations
    monkeypatch.setattr(topics, "flow_annotations", lambda *a: annotated.append(1) or real_annotations(*a))
    hub.publish(topics.SERIAL_CELLS, cells(0))
    hub.publish(topics.camera_topic(0, "image"), frame())
    with FoxgloveClient(b.url, want=lambda topic: topic == "/serial/cells") as client:
        wait_for(lambda: b.clients == 1, what="the subscription to /serial/cells")
        for k in range(30):
            hub.publish(topics.camera_topic(0, "image"), frame(frame_id=10 + k))
            hub.publish(topics.SERIAL_CELLS, cells(1 + k))
        wait_for(lambda: client.data["/serial/cells"].count >= 30, what="the cells")
        assert encoded == [] and annotated == []                # the images were never base64-encoded
        assert b.skipped >= 30 * 3                              # image, annotations, flow, cells of each frame
        assert set(client.data) == {"/serial/cells"}


@pytest.mark.slow
def test_a_channel_whose_subscription_was_lost_is_advertised_again_and_then_flows(bridge, monkeypatch):
    """The SDK can lose a subscription that answers a channel's advertisement at once (it answers
    "Unknown channel ID"): a client that lets the first advertisement of /serial/cells pass, as if
    its subscription had been lost, still gets the cells, from the channel advertised again; a
    channel nobody wants is advertised again only READVERTISE_MAX times."""
    monkeypatch.setattr(bridge_module, "READVERTISE_AFTER_S", 0.3)
    hub, b = bridge
    seen = []

    def want(topic):
        seen.append(topic)
        return topic == "/serial/cells" and seen.count(topic) > 1

    with FoxgloveClient(b.url, want=want) as client:
        hub.publish(topics.SERIAL_CELLS, cells(0))             # advertised while the client is connected
        hub.publish(topics.SERIAL_ESTIMATE, EstimateRecord(0, 0, 0, 1, 1, 10.0, 20.0))   # nobody wants it
        wait_for(lambda: b.clients == 1, what="the subscription to /serial/cells advertised again")
        for seq in range(1, 21):
            hub.publish(topics.SERIAL_CELLS, cells(seq))
        wait_for(lambda: client.data["/serial/cells"].count >= 20, what="the cells")
        assert seen.count("/serial/cells") == 2                 # once more, then subscribed: left alone
        wait_for(lambda: seen.count("/serial/estimate") == 1 + bridge_module.READVERTISE_MAX,
                 what="the unwanted channel advertised again")
        time.sleep(1.0)
        assert seen.count("/serial/estimate") == 1 + bridge_module.READVERTISE_MAX
        assert "/serial/estimate" in client.topics()            # still served, for a client that comes later
        assert not client.errors and not [s for s in client.statuses if s.get("level") == 2]


def test_the_bridge_follows_a_new_hub_and_a_busy_port_is_one_sentence(bridge):
    hub, b = bridge
    other = DataHub()
    b.attach(other)
    hub.publish(topics.SERIAL_CELLS, cells(0))                  # the old hub no longer feeds it
    other.publish(topics.SERIAL_CELLS, cells(1))
    assert wait_until(lambda: "/serial/cells" in b.channels, timeout=5)
    with pytest.raises(ValueError, match=rf"cannot serve Foxglove on 127.0.0.1:{b.port}"):
        FoxgloveBridge(DataHub(), port=b.port)
    b.attach(hub)


def test_foxglove_addresses():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "x", "host:", "1:99999"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.process
def test_done_when_a_client_of_the_bridge_on_the_simulated_sensor_gets_every_stream_valid():
    """`groundstation bridge --simulate --foxglove 127.0.0.1:PORT`: a protocol client receives
    /serial/cells, images and foxglove.ImageAnnotations, all valid against the advertised schemas.
    The rates: the issue asks >= 300 cells/s and >= 20 images and annotations/s; a stream can come
    no faster than the simulated sensor makes it on this machine (a busy one makes fewer), so the
    test asks all of what it made: cells against its /sim/truth (one per sensor frame), images and
    annotations against the camera frames its /camera/0/cells numbered (frame_id), all on the same
    connection; the absolute figures are benchmarks/bench_bridge.py's."""
    port = free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "bridge", "--simulate", "--foxglove",
                             f"127.0.0.1:{port}", "--duration", "150"], cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))   # as from a terminal
    failure = None
    try:
        deadline = time.monotonic() + 60
        client = None
        while client is None and time.monotonic() < deadline:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep=100_000)
            except OSError:
                time.sleep(0.2)
        assert client is not None, "the bridge never listened"
        with client:
            wanted = ("/serial/cells", "/camera/0/image", "/camera/0/annotations", "/sim/truth", "/camera/0/cells")

            def counts():
                return {t: client.data[t].count if t in client.data else None for t in wanted}, client.errors

            wait_until(lambda: all(n is not None and n > 10 for n in counts()[0].values()) or client.errors,
                       timeout=90)
            assert all(n is not None and n > 10 for n in counts()[0].values()), \
                f"streams (count, errors): {counts()}, the server's statuses: {client.statuses[-5:]}"
            time.sleep(1.0)
            client.reset_counts()
            time.sleep(6.0)
            got = dict(client.data)
        assert not client.errors
        rates = {t: round(got[t].rate(), 1) for t in wanted}
        frame_ids = [json.loads(p)["frame_id"] for p in got["/camera/0/cells"].payloads]
        made = max(frame_ids) - min(frame_ids) + 1          # the camera frames made in the window
        assert got["/camera/0/image"].count >= 0.9 * made and got["/camera/0/annotations"].count >= 0.9 * made, \
            (made, rates)
        assert got["/serial/cells"].count >= 0.97 * got["/sim/truth"].count, rates
        for topic in wanted:
            validator = advertised_validator(got[topic].channel)
            for payload in got[topic].payloads:
                validator.validate(json.loads(payload))
    except AssertionError as exc:
        failure = exc
    finally:
        proc.send_signal(signal.SIGINT)                     # Ctrl-C ends it cleanly
        _, err = proc.communicate(timeout=30)
    if failure is not None:                                 # with what the bridge said
        raise AssertionError(f"{failure}\nthe bridge's stderr, last lines:\n{err[-3000:]}") from failure
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert f"serving Foxglove on ws://127.0.0.1:{port}" in err and "served " in err


@pytest.mark.process
def test_the_bridge_says_when_it_listens_beyond_loopback_and_refuses_a_split_without_a_file():
    port = free_tcp_port()
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "bridge", "--simulate", "--foxglove",
                           f"0.0.0.0:{port}", "--duration", "1"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"listens on 0.0.0.0:{port}, not on loopback" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "bridge", "--simulate", "--split", "10min"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--split splits a recording: name it with -o FILE" in proc.stderr


# --- split recordings ------------------------------------------------------------------------------

def test_split_sizes_and_durations():
    assert parse_split("500MB") == Split(max_bytes=500 * 10**6)
    assert parse_split("2GiB") == Split(max_bytes=2 * 2**30)
    assert parse_split("10min") == Split(max_s=600.0)
    assert parse_split("1.5h") == Split(max_s=5400.0)
    assert parse_split("30s") == Split(max_s=30.0)
    for bad in ("", "10", "ten minutes", "5 parsecs"):
        with pytest.raises(ValueError, match="--split takes a size"):
            parse_split(bad)
    with pytest.raises(ValueError, match="at least 1 MB"):
        parse_split("10kB")
    with pytest.raises(ValueError, match="at least 1 s"):
        parse_split("0.5s")


def record_split(tmp_path, seconds: float, split: Split, rate_hz: float = 350.0):
    """Cells and a frame every 10th record offered to a splitting recorder for `seconds`; returns
    (recorder, the cells' seqs offered)."""
    hub = DataHub()
    recorder = Recorder(tmp_path / "flight.mcap", hub, session={"test": "split"}, split=split)
    seqs = []
    t0 = time.monotonic()
    seq = 0
    while time.monotonic() - t0 < seconds:
        hub.publish(topics.SERIAL_CELLS, cells(seq))
        seqs.append(seq)
        if seq % 10 == 0:
            hub.publish(topics.camera_topic(0, "image"), frame(frame_id=seq, t_us=seq * 2857, noise=True))
        seq += 1
        time.sleep(1 / rate_hz)
    # the session ends on a record, as a sensor's does: a part the split opened at the last frame
    # (a frame's messages go together) then holds that record too
    hub.publish(topics.SERIAL_CELLS, cells(seq))
    seqs.append(seq)
    assert recorder.stop() is None
    return recorder, seqs


@pytest.mark.slow
def test_a_split_recording_is_complete_self_describing_parts_that_read_as_one_session(tmp_path, capsys):
    recorder, seqs = record_split(tmp_path, 3.6, Split(max_s=1.0))
    folder = tmp_path / "flight"
    parts = session_parts(folder)
    assert parts == recorder.parts and len(parts) >= 3
    assert parts[0] == part_path(folder, 0) == folder / "flight-0000.mcap"
    seen = []
    for i, part in enumerate(parts):
        with open(part, "rb") as fh:                        # each part on its own, with the summary
            reader = make_reader(fh)
            summary = reader.get_summary()
            assert summary is not None and {s.name for s in summary.schemas.values()} >= {"vs.SerialCells"}
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            assert meta["part"]["index"] == str(i) and json.loads(meta["session"]["settings"]) == {"test": "split"}
            part_seqs = [json.loads(m.data)["seq"] for _, c, m in reader.iter_messages(topics=["/serial/cells"])]
            assert part_seqs, f"part {i} has no cells"
            seen += part_seqs
            # a frame's messages never straddle two parts
            counts = {}
            for _, c, m in reader.iter_messages():
                if c.topic.startswith("/camera/0/"):
                    counts.setdefault(m.sequence, set()).add(c.topic)
            assert all(len(t) == 4 for t in counts.values()), f"a frame split across parts in part {i}"
    assert seen == seqs                                     # nothing lost, nothing twice, in order

    summary = commands.summarise(folder)
    assert summary["parts"] == [str(p) for p in parts] and summary["complete"]
    assert summary["channels"]["/serial/cells"]["messages"] == len(seqs)
    assert summary["sequence_gaps"]["serial_seq"] == 0
    assert commands.info(folder, False) == 0
    assert f"one session in {len(parts)} parts" in capsys.readouterr().out
    # a list of parts is the same session; replay loads them as one recording
    assert commands.summarise([str(p) for p in parts])["messages"] == summary["messages"]
    recording = Recording.load(folder)
    assert recording.counts["/serial/cells"] == len(seqs) and recording.path == folder
    # recover joins them into one file
    joined = tmp_path / "joined.mcap"
    assert commands.recover(folder, str(joined)) == 0
    s = scan(joined)
    assert sum(1 for m in s if m.topic == "/serial/cells") == len(seqs) and s.complete
    assert "parts" in s.metadata and "part" not in s.metadata


@pytest.mark.slow
def test_a_split_by_size_rotates_and_the_folder_must_be_new_or_empty(tmp_path):
    recorder, seqs = record_split(tmp_path, 2.5, Split(max_bytes=10**6))
    assert len(recorder.parts) >= 2, recorder.bytes_written
    assert all(p.stat().st_size >= 10**6 for p in recorder.parts[:-1])
    assert recorder.bytes_written == sum(p.stat().st_size for p in recorder.parts)
    with pytest.raises(ValueError, match="exists and is not an empty folder"):
        Recorder(tmp_path / "flight.mcap", split=Split(max_s=5))


@pytest.mark.process
def test_record_split_on_the_command_line(tmp_path):
    out = tmp_path / "day.mcap"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(out),
                           "--duration", "3.5", "--split", "1s"], cwd=ROOT, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "day"
    assert f"recording into the parts of {folder}/" in proc.stderr and "parts:" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "info", str(folder)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "one session in" in proc.stdout, proc.stdout + proc.stderr
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "-o", str(out),
                           "--split", "1 fortnight"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--split takes a size" in proc.stderr
    assert os.listdir(folder)


# --- the monitor serves the same ------------------------------------------------------------------

def test_the_monitor_serves_foxglove_and_keeps_serving_a_new_source(qtbot, tmp_path):
    from PySide6 import QtCore

    from groundstation.monitor.window import MonitorWindow
    from groundstation.recording.replay import ReplayConfig
    path = tmp_path / "short.mcap"
    recorder = Recorder(path)
    for seq in range(200):                                  # 0.57 s of records at 350 Hz
        recorder.offer(topics.SERIAL_CELLS, cells(seq), 100.0 + seq / 350)
    assert recorder.stop() is None
    hub = DataHub()
    b = FoxgloveBridge(hub, port=0)
    settings = QtCore.QSettings(str(tmp_path / "fox.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(hub, None, settings, foxglove=b)
    qtbot.addWidget(window)
    window.show()
    with FoxgloveClient(b.url) as client:
        assert window.switch_source(ReplayConfig(str(path)))
        window.source.play()
        qtbot.waitUntil(lambda: client.data.get("/serial/cells") is not None and
                        client.data["/serial/cells"].count >= 150, timeout=DEADLINE_MS)
        qtbot.waitUntil(lambda: window.foxglove_label.text() == f"Foxglove {b.url}: 1 client", timeout=DEADLINE_MS)
        assert window.foxglove_label.isVisible()
    window.close()                                          # stops the server
    window.source.stop()
    with pytest.raises(OSError):
        FoxgloveClient(b.url, open_timeout=2)


# --- what connects, and the shipped layout ---------------------------------------------------------

def test_the_bridge_speaks_foxglove_sdk_v1_and_refuses_the_legacy_subprotocol_with_http_400(bridge):
    """foxglove-sdk 0.30's server accepts `foxglove.sdk.v1` (and its `.1` revision) and nothing else,
    with no option to add one: a client that asks for `foxglove.websocket.v1` alone (the
    @foxglove/ws-protocol client, Lichtblick before 1.22) gets HTTP 400; one that offers both connects."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect
    _, b = bridge
    with pytest.raises(InvalidStatus, match="HTTP 400"):
        connect(b.url, subprotocols=["foxglove.websocket.v1"], open_timeout=10)
    with connect(b.url, subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"], open_timeout=10) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
    assert "subprotocol foxglove.sdk.v1: Foxglove, Lichtblick 1.22 or later" in b.announcement()   # said at start


LAYOUT = ROOT / "resources" / "foxglove" / "vs-groundstation-layout.json"


def mosaic_leaves(node):
    """The panel ids of a Foxglove layout's mosaic tree (a panel id, or a split of two nodes)."""
    if isinstance(node, str):
        yield node
    else:
        yield from mosaic_leaves(node["first"])
        yield from mosaic_leaves(node["second"])


def layout_paths(layout: dict) -> dict[str, set[str]]:
    """topic -> the message fields the layout's panels name ('' for a topic a panel shows whole)."""
    paths: dict[str, set[str]] = {}
    for panel, config in layout["configById"].items():
        kind = panel.split("!")[0]
        if kind == "Image":
            mode = config["imageMode"]
            for topic in (mode["imageTopic"], *mode["annotations"]):
                paths.setdefault(topic, set()).add("")
        elif kind == "Plot":
            for series in config["paths"]:
                topic, field = series["value"].split(".", 1)
                paths.setdefault(topic, set()).add(field)
        elif kind == "RawMessages":
            paths.setdefault(config["topicPath"], set()).add("")
    return paths


def field_of(document: dict, field: str):
    for key in field.split(".") if field else ():
        if not isinstance(document, dict) or key not in document:
            return None
        document = document[key]
    return document


def schema_field(schema: dict, field: str) -> dict | None:
    for key in field.split("."):
        schema = schema.get("properties", {}).get(key)
        if schema is None:
            return None
    return schema


def test_the_shipped_foxglove_layout_is_an_image_with_its_annotations_three_plots_and_the_link_stats():
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    panels = list(mosaic_leaves(layout["layout"]))
    assert sorted(panels) == sorted(layout["configById"])             # every panel placed, once
    assert sorted(p.split("!")[0] for p in panels) == ["Image", "Plot", "Plot", "Plot", "RawMessages"]
    config = layout["configById"]
    mode = config["Image!camera0"]["imageMode"]
    assert mode["imageTopic"] == topics.camera_topic(0, "image")
    assert mode["annotations"] == {topics.annotations_topic(0): {"visible": True}}
    plotted = {series["value"] for p in panels if p.startswith("Plot!") for series in config[p]["paths"]}
    assert {f"{topics.SERIAL_ESTIMATE}.axis_deg", f"{topics.SERIAL_ESTIMATE}.rate_dps",
            f"{topics.mavlink_topic('HIGHRES_IMU')}.xgyro"} <= plotted
    assert config["RawMessages!linkstats"]["topicPath"] == topics.LINK_STATS
    for topic in layout_paths(layout):
        assert topics.spec_of(topic) is not None, topic                 # a topic of this station


@pytest.mark.process
def test_every_topic_and_field_of_the_layout_is_advertised_by_the_bridge_recorded_and_plotted(tmp_path):
    """`groundstation bridge --simulate --foxglove PORT -o FILE` with a protocol client subscribed to
    the layout's topics: each is advertised with a schema that has every field the layout names,
    and carries a number there (a plot draws something) live and in the recording; the image and
    annotations topics carry Foxglove's schemas. The listener of the docs (scripts/foxglove_listen.py)
    prints /serial/estimate from the same bridge."""
    layout = layout_paths(json.loads(LAYOUT.read_text()))
    port = free_tcp_port()
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "bridge", "--simulate", "--foxglove",
                             f"127.0.0.1:{port}", "-o", str(out)], cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    found: dict[str, set[str]] = {t: set() for t in layout}
    advertised: dict[str, dict] = {}
    try:
        deadline = time.monotonic() + 90
        client = None
        while client is None and time.monotonic() < deadline:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", want=lambda topic: topic in layout, keep=50)
            except OSError:
                time.sleep(0.2)
        assert client is not None, "the bridge never listened"
        with client:
            def look() -> bool:
                for topic, d in list(client.data.items()):
                    advertised[topic] = d.channel
                    for payload in d.payloads:
                        message = json.loads(payload)
                        found[topic] |= {f for f in layout[topic] if f == "" or
                                         isinstance(field_of(message, f), (int, float))}
                client.reset_counts()
                return all(found[t] == layout[t] for t in layout) or bool(client.errors)
            wait_until(look, timeout=150, interval=0.3)
            assert not client.errors
        assert found == layout, f"fields never carried a number: " \
                                f"{ {t: layout[t] - found[t] for t in layout if found[t] != layout[t]} }"
        listened = subprocess.run([sys.executable, "scripts/foxglove_listen.py", f"ws://127.0.0.1:{port}",
                                   topics.SERIAL_ESTIMATE, "3"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert listened.returncode == 0, listened.stderr
        lines = listened.stdout.splitlines()
        assert len(lines) == 3 and all(set(json.loads(line.split(" ", 1)[1])) >= {"seq", "axis_deg"} for line in lines)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    for topic, fields in layout.items():
        schema = json.loads(advertised[topic]["schema"])
        assert all(schema_field(schema, f) is not None for f in fields if f), (topic, fields)
    assert advertised[topics.camera_topic(0, "image")]["schemaName"] in ("foxglove.RawImage", "foxglove.CompressedImage")
    assert advertised[topics.annotations_topic(0)]["schemaName"] == "foxglove.ImageAnnotations"
    recorded: dict[str, set[str]] = {t: set() for t in layout}
    for m in scan(out):
        if m.topic in layout and recorded[m.topic] != layout[m.topic]:
            message = json.loads(m.data)
            recorded[m.topic] |= {f for f in layout[m.topic] if f == "" or
                                  isinstance(field_of(message, f), (int, float))}
    assert recorded == layout
