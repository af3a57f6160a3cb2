"""Headless commands on recordings, without Qt: record, info, recover."""

from __future__ import annotations

import json
import signal
import sys
import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType, Writer

from groundstation import topics
from groundstation.streams.hub import DataHub
from groundstation.recording.mcap_io import scan
from groundstation.recording.recorder import Recorder


def record(hub: DataHub, source, out: str, duration_s: float | None, settings: dict | None = None,
           status=None) -> int:
    """Records what `source` (opened on `hub`, not started) delivers into `out` until the duration
    passes or SIGTERM/Ctrl-C; stops the source. `settings` go into the file's session metadata."""
    status = status or sys.stderr
    try:
        recorder = Recorder(out, hub, session={"source": source.describe(), **(settings or {})})
    except ValueError as exc:
        source.stop()
        print(f"groundstation record: {exc}", file=sys.stderr)
        return 2
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    source.start()
    t0 = time.monotonic()
    last = (t0, 0, 0)
    try:
        while not stop and (duration_s is None or time.monotonic() - t0 < duration_s) and recorder.running:
            time.sleep(0.5)
            now = time.monotonic()
            dt = max(now - last[0], 1e-6)
            print(f"\rrecording {out}: {now - t0:6.1f} s  {(recorder.records - last[1]) / dt:5.0f} records/s  "
                  f"{(recorder.frames - last[2]) / dt:5.1f} frames/s  {recorder.bytes_written / 1e6:7.2f} MB  "
                  f"drops {recorder.dropped}", end="", file=status, flush=True)
            last = (now, recorder.records, recorder.frames)
    except KeyboardInterrupt:
        pass
    finally:
        source.stop()
        error = recorder.stop()
    print(file=status)
    if error:
        print(f"groundstation record: {error}", file=sys.stderr)
        return 1
    print(f"wrote {out}: {recorder.records} records, {recorder.frames} frames, {recorder.bytes_written / 1e6:.2f} MB, "
          f"{recorder.dropped} dropped", file=status)
    return 0


def summarise(path: str) -> dict:
    s = scan(path)
    counts: Counter = Counter()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    seq_gaps = {topics.SERIAL_CELLS: 0, topics.CAMERA_CELLS: 0}
    prev_seq: dict[str, int] = {}
    dropped = 0
    for m in s:
        counts[m.topic] += 1
        first.setdefault(m.topic, m.log_time)
        last[m.topic] = m.log_time
        if m.topic in seq_gaps:
            key = "frame_id" if m.topic == topics.CAMERA_CELLS else "seq"
            value = json.loads(m.data)[key]
            if m.topic in prev_seq:
                gap = (value - prev_seq[m.topic] - 1) % 2**32
                if 0 < gap < 2**31:
                    seq_gaps[m.topic] += gap
            prev_seq[m.topic] = value
        elif m.topic == topics.RECORDER_EVENTS:
            dropped = max(dropped, int(json.loads(m.data).get("dropped", 0)))
    start = min(first.values()) if first else 0
    end = max(last.values()) if last else 0
    return {"file": str(path), "complete": s.complete, "stopped_by": "" if s.complete else s.stopped_by,
            "messages": sum(counts.values()), "duration_s": (end - start) / 1e9,
            "channels": {t: {"messages": counts[t], "schema": next((sc.name for c in s.channels.values() if c.topic == t
                                                                    for sc in [s.schemas.get(c.schema_id)] if sc), ""),
                             "rate_hz": counts[t] / max((last[t] - first[t]) / 1e9, 1e-9) if counts[t] > 1 else 0.0}
                         for t in sorted(counts)},
            "sequence_gaps": {"serial_seq": seq_gaps[topics.SERIAL_CELLS], "camera_frame_id": seq_gaps[topics.CAMERA_CELLS]},
            "recorder_dropped": dropped, "metadata": s.metadata}


def info(path: str, as_json: bool, out=None) -> int:
    out = out or sys.stdout
    try:
        summary = summarise(path)
    except ValueError as exc:
        print(f"groundstation info: {exc}", file=sys.stderr)
        return 2
    if as_json:
        json.dump(summary, out, indent=1)
        print(file=out)
        return 0
    state = "complete" if summary["complete"] else f"TRUNCATED ({summary['stopped_by']}); `groundstation recover` completes it"
    print(f"{summary['file']}: {state}", file=out)
    print(f"  {summary['messages']} messages over {summary['duration_s']:.2f} s; sequence gaps: serial "
          f"{summary['sequence_gaps']['serial_seq']}, camera {summary['sequence_gaps']['camera_frame_id']}; "
          f"dropped by the recorder: {summary['recorder_dropped']}", file=out)
    for topic, c in summary["channels"].items():
        print(f"  {topic:16} {c['messages']:8d} messages  {c['rate_hz']:7.1f} Hz  {c['schema']}", file=out)
    session = summary["metadata"].get("session", {})
    if session:
        print(f"  session: started {session.get('start_time_utc', '?')} on {session.get('host', '?')}", file=out)
    return 0


def recover(path: str, out: str) -> int:
    """Copy every readable message of a (truncated) recording into a new, complete file."""
    if Path(out).resolve() == Path(path).resolve():
        print("groundstation recover: the output must be another file than the input", file=sys.stderr)
        return 2
    try:
        s = scan(path)
        fh = open(out, "wb")
    except (ValueError, OSError) as exc:
        print(f"groundstation recover: {exc}", file=sys.stderr)
        return 2
    with fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="", library="vs-groundstation recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        n = 0
        for m in s:                       # a channel's record precedes its messages in the file
            if m.channel_id not in channel_ids:
                ch = s.channels[m.channel_id]
                sid = 0
                if ch.schema_id:
                    if ch.schema_id not in schema_ids:
                        sc = s.schemas[ch.schema_id]
                        schema_ids[ch.schema_id] = writer.register_schema(sc.name, sc.encoding, sc.data)
                    sid = schema_ids[ch.schema_id]
                channel_ids[m.channel_id] = writer.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
            writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            n += 1
        for name, data in s.metadata.items():
            writer.add_metadata(name, data)
        writer.add_metadata("recovered", {"from": str(path), "stopped_by": s.stopped_by or "complete"})
        writer.finish()
    print(f"recovered {n} messages from {path} into {out}" + ("" if s.complete else f" (input ended: {s.stopped_by})"))
    return 0
