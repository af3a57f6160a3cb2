"""Headless commands, without Qt: record (and bridge: serving Foxglove, recording or not), info, recover."""

from __future__ import annotations

import json
import re
import signal
import sys
import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType

from transports.sensor_time import SensorClock, stream_key

from groundstation import topics
from groundstation.streams.hub import DataHub
from groundstation.recording.mcap_io import SessionScan, Writer, scan
from groundstation.recording.recorder import Recorder, Split
from groundstation.bridge import FoxgloveBridge
from groundstation.interrupts import install as install_interrupts


NO_DATA_S = 5.0                 # a session that has received nothing this long after its start says so
WATCH_PERIOD_S = 0.1            # how often the links' state is looked at (the progress line: every 0.5 s)
PROGRESS_PERIOD_S = 0.5
EXIT_NO_DATA = 3                # --require-data, and nothing came in the first NO_DATA_S seconds

#: what the OS said, in the texts of pyserial and pymavlink: "[Errno 2] No such file or directory",
#: pyserial's "(25, 'Inappropriate ioctl for device')"
_OS_WORDS = re.compile(r"\[Errno \d+\] ([^:;()\[\]']+)|\(\d+, '([^']+)'\)")


def link_label(link) -> str:
    """A link as the user named it: its kind and where it reads ("serial /dev/ttyUSB0", "udp 0.0.0.0:5005")."""
    for attr in ("url", "connection_text", "address", "daemon"):       # serial, MAVLink, UDP, control
        where = getattr(link, attr, None)
        if where:
            return f"{link.name} {where if isinstance(where, str) else f'{where[0]}:{where[1]}'}"
    return link.name


def link_trouble(link, status: str, opened_before: bool) -> str:
    """A link's status when it is not open, in words: "cannot open (No such file or directory);
    retrying every 1 s" (or "lost (...)" once it had been open), the OS's own words instead of the
    library's exception text; a status without them as it is."""
    where = link_label(link).partition(" ")[2]
    text = status.removeprefix(f"{where}: ") if where else status
    body, sep, then = text.rpartition("; ")
    if not sep:
        body, then = text, ""
    words = [a or b for a, b in _OS_WORDS.findall(body)]
    if words:
        body = f"{'lost' if opened_before else 'cannot open'} ({words[-1].strip()})"
    return f"{body}; {then}" if then else body


class LinkWatch:
    """What a terminal command says about its source's links while it runs (`check()` gives the
    lines, each once): a link that cannot open, at once (again if its trouble changes, and when it
    opens after all); nothing received from any link in the first NO_DATA_S seconds (`silent` is
    then True; `then` ends that sentence: what the command does about it); the first UDP datagrams
    refused by --allow (`refused()` counts them all)."""

    def __init__(self, links: dict, prog: str, then: str = "still waiting", clock=time.monotonic):
        self.links = links
        self.prog = prog
        self.then = then
        self.clock = clock
        self.t0 = clock()
        self.silent = False
        self._said: dict[str, str] = {}         # link name -> the trouble said last ("" once open again)
        self._opened: set[str] = set()
        self._said_silence = self._said_refused = False

    def start(self) -> None:
        """The session starts now (NO_DATA_S counts from here)."""
        self.t0 = self.clock()

    def refused(self) -> int:
        """UDP datagrams refused by --allow so far."""
        return sum(link.stats.snapshot().counters.get("not_allowed", 0) for link in self.links.values())

    def allows(self) -> bool:
        """Whether a link filters its senders (--allow)."""
        return any(getattr(link, "allow", None) for link in self.links.values())

    def check(self) -> list[str]:
        lines = []
        snapshots = {name: link.stats.snapshot() for name, link in self.links.items()}
        for name, snap in snapshots.items():
            link = self.links[name]
            if snap.connected:
                if self._said.get(name):
                    lines.append(f"{self.prog}: {link_label(link)}: open now")
                    self._said[name] = ""
                self._opened.add(name)
            elif snap.status:
                trouble = link_trouble(link, snap.status, name in self._opened)
                if self._said.get(name) != trouble:
                    lines.append(f"{self.prog}: {link_label(link)}: {trouble}")
                    self._said[name] = trouble
        if not self._said_silence and self.clock() - self.t0 >= NO_DATA_S:
            self._said_silence = True
            if not any(snap.messages for snap in snapshots.values()):
                self.silent = True
                lines.append(f"{self.prog}: nothing received in the first {NO_DATA_S:g} s from "
                             f"{', '.join(map(link_label, self.links.values())) or 'any link'}; {self.then}")
        if not self._said_refused:
            for name, snap in snapshots.items():
                n = snap.counters.get("not_allowed", 0)
                if n:
                    self._said_refused = True
                    link = self.links[name]
                    sender = getattr(link, "refused_from", None)
                    lines.append(f"{self.prog}: {link_label(link)}: refusing datagrams from "
                                 f"{sender if sender else 'a sender'} (not in --allow "
                                 f"{','.join(sorted(link.allow))}; {n} so far, counted in the summary)")
        return lines


def record(hub: DataHub, source, out: str | None, duration_s: float | None, settings: dict | None = None,
           status=None, split: Split | None = None, foxglove: tuple[str, int] | None = None,
           command: str = "record", require_data: bool = False) -> int:
    """Records what `source` (opened on `hub`, not started) delivers into `out` (with `split`, into
    the parts of a folder) and/or serves it to Foxglove clients on `foxglove` (host, port), until
    the duration passes or SIGTERM/Ctrl-C; stops the source. Says what is wrong with its links on
    `status` as it happens (`LinkWatch`); with `require_data`, a session that received nothing in
    its first NO_DATA_S seconds stops there. `settings` go into the file's session metadata.
    Returns the exit status (2: the file or the server could not be opened; EXIT_NO_DATA: nothing
    came, with `require_data`)."""
    status = status or sys.stderr
    prog = f"groundstation {command}"
    recorder = bridge = None
    try:
        if foxglove is not None:
            bridge = FoxgloveBridge(hub, *foxglove)
        if out is not None:
            recorder = Recorder(out, hub, session={"source": source.describe(), **(settings or {})}, split=split)
    except ValueError as exc:
        if bridge is not None:
            bridge.stop()
        source.stop()
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if bridge is not None:
        print(bridge.announcement(), file=status)
    if recorder is not None and recorder.folder is not None:
        print(f"recording into the parts of {recorder.folder}/", file=status)
    watch = LinkWatch(hub.links, prog, then="stopping (--require-data)" if require_data else "still waiting")
    progress = False                        # a progress line is on the terminal, not ended
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    interrupts = install_interrupts()           # a Ctrl-C an import swallowed still ends the session
    source.start()
    watch.start()
    t0 = time.monotonic()
    last = (t0, 0, 0, 0)
    next_progress = t0 + PROGRESS_PERIOD_S
    try:
        while not stop and not interrupts.seen and (recorder is None or recorder.running) and \
                (duration_s is None or source.session_time_s(time.monotonic() - t0) < duration_s):
            time.sleep(WATCH_PERIOD_S)
            failure = source.failure()
            if failure:
                print(("\n" if progress else "") + f"{prog}: {failure}; stopping", file=status, flush=True)
                progress = False
                break
            for line in [*watch.check(), *(f"{prog}: {text}" for text in source.notices())]:
                print(("\n" if progress else "") + line, file=status, flush=True)
                progress = False
            if watch.silent and require_data:
                break
            now = time.monotonic()
            if now < next_progress:
                continue
            next_progress += PROGRESS_PERIOD_S
            dt = now - last[0]
            line = f"\r{source.session_time_s(now - t0):6.1f} s"
            if recorder is not None:
                line += (f"  recording {recorder.path.name}: {(recorder.records - last[1]) / dt:5.0f} records/s  "
                         f"{(recorder.frames - last[2]) / dt:5.1f} frames/s  {recorder.bytes_written / 1e6:7.2f} MB  "
                         f"drops {recorder.dropped}")
            if bridge is not None:
                line += (f"  foxglove: {bridge.clients} client{'s' if bridge.clients != 1 else ''}, "
                         f"{(bridge.sent - last[3]) / dt:5.0f} messages/s, drops {bridge.dropped}")
            print(line, end="", file=status, flush=True)
            progress = True
            last = (now, recorder.records if recorder else 0, recorder.frames if recorder else 0,
                    bridge.sent if bridge else 0)
    except KeyboardInterrupt:
        pass
    finally:
        source.stop()
        error = recorder.stop() if recorder is not None else None
        if bridge is not None:
            bridge.stop()
    if progress:
        print(file=status)
    if error:
        print(f"{prog}: {error}", file=sys.stderr)
        return 1
    refused = f", {watch.refused()} UDP datagrams refused by --allow" if watch.allows() else ""
    if bridge is not None:
        print(f"served {bridge.sent} messages to Foxglove, {bridge.dropped} dropped" + ("" if recorder else refused),
              file=status)
    if recorder is not None:
        parts = f" in {len(recorder.parts)} parts" if recorder.folder is not None else ""
        families = ", ".join(f"{name} {n:,}" for name, n in sorted(recorder.written_by_family.items()))
        print(f"wrote {recorder.output}{parts}: {recorder.written:,} messages ({families or 'none'}): "
              f"{recorder.records:,} serial records, {recorder.frames:,} camera frames; "
              f"{recorder.bytes_written / 1e6:.2f} MB, {recorder.dropped} dropped{refused}", file=status)
        made = source.records_made()
        if made is not None:
            held = "all of them" if made == recorder.records else f"{recorder.records:,} of them"
            print(f"the simulated sensor made {made:,} CELLS records; the file holds {held}", file=status)
    return EXIT_NO_DATA if watch.silent and require_data else 0


def _gap(prev: int | None, value: int) -> int:
    """The records missing between two u32 sequence numbers (0 for a repeat or one that goes back)."""
    if prev is None:
        return 0
    gap = (value - prev - 1) % 2**32
    return gap if 0 < gap < 2**31 else 0


#: `info` gives no rate for fewer messages than this, or over a shorter span: two messages 0.26 ms
#: apart are not a 7.6 kHz stream
RATE_MIN_MESSAGES, RATE_MIN_SPAN_S = 3, 1.0


def message_rate_hz(messages: int, first_ns: int, last_ns: int) -> float | None:
    """The intervals per second between the first and the last of `messages` receive times, or None
    where that says nothing (fewer than RATE_MIN_MESSAGES, or a span under RATE_MIN_SPAN_S)."""
    span_s = (last_ns - first_ns) / 1e9
    if messages < RATE_MIN_MESSAGES or span_s < RATE_MIN_SPAN_S:
        return None
    return (messages - 1) / span_s


class _Rate:
    """Messages and the receive times of the first and the last: a rate over its own span."""

    def __init__(self):
        self.messages, self.first, self.last = 0, 0, 0

    def add(self, log_time: int) -> None:
        if not self.messages:
            self.first = log_time
        self.messages += 1
        self.last = log_time

    def hz(self) -> float | None:
        return message_rate_hz(self.messages, self.first, self.last)


def summarise(path) -> dict:
    """What `info` reports. Channels under the file's names; a first-release name (/camera/image ...)
    is marked with the name it has in this release (`"legacy_name_of"`). Camera channels carry their
    camera; /serial/cells and /serial/status also per camera (`"by_camera"`). Sequence gaps: of each
    camera's serial cells (`serial_seq` their sum, `serial_seq_by_camera`), of the estimates (None
    without any) and of the camera frames' frame_id (one counter for every camera, as the daemon
    sends it). `sensor_clock`: per sensor clock (a camera's CELLS, "status <camera>", "estimate"), its
    wraps and reboots."""
    s = scan(path)
    counts: Counter = Counter()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    by_camera: dict[str, dict[int, _Rate]] = {topics.SERIAL_CELLS: {}, topics.SERIAL_STATUS: {}}
    serial_gaps: dict[int, int] = {}
    prev_seq: dict = {}                       # camera or "estimate" or "frame" -> the previous sequence number
    estimate_gaps = frame_gaps = 0
    dropped = 0
    clocks: dict = {}                         # sensor clock key -> SensorClock: the wraps and reboots
    for m in s:
        counts[m.topic] += 1
        first.setdefault(m.topic, m.log_time)
        last[m.topic] = m.log_time
        topic = topics.canonical(m.topic)
        try:
            if topic in by_camera:
                d = json.loads(m.data)
                camera = int(d.get("camera", 0))          # a first-release status has none: camera 0's
                by_camera[topic].setdefault(camera, _Rate()).add(m.log_time)
                key = stream_key("cells" if topic == topics.SERIAL_CELLS else "status", camera)
                clocks.setdefault(key, SensorClock()).stamp(int(d["t_us"]), int(d["seq"]), m.log_time / 1e9)
                if topic == topics.SERIAL_CELLS:
                    seq = int(d["seq"])
                    serial_gaps[camera] = serial_gaps.get(camera, 0) + _gap(prev_seq.get(camera), seq)
                    prev_seq[camera] = seq
            elif topic == topics.SERIAL_ESTIMATE:
                d = json.loads(m.data)
                seq = int(d["seq"])
                clocks.setdefault(stream_key("estimate"), SensorClock()).stamp(int(d["t_us"]), seq, m.log_time / 1e9)
                estimate_gaps += _gap(prev_seq.get("estimate"), seq)
                prev_seq["estimate"] = seq
            elif topic == topics.RECORDER_EVENTS:
                dropped = max(dropped, int(json.loads(m.data).get("dropped", 0)))
            else:
                camera_part = topics.parse_camera_topic(topic)
                if camera_part is not None and camera_part[1] == "cells":
                    frame_id = int(json.loads(m.data)["frame_id"])
                    frame_gaps += _gap(prev_seq.get("frame"), frame_id)
                    prev_seq["frame"] = frame_id
        except (ValueError, KeyError, TypeError, AttributeError):        # a message that does not decode
            continue
    start = min(first.values()) if first else 0
    end = max(last.values()) if last else 0
    schemas = {}
    for c in s.channels.values():
        sc = s.schemas.get(c.schema_id)
        if sc and c.topic not in schemas:
            schemas[c.topic] = sc.name
    channels = {}
    for t in sorted(counts):
        channel = {"messages": counts[t], "schema": schemas.get(t, ""),
                   "rate_hz": message_rate_hz(counts[t], first[t], last[t])}
        canonical = topics.canonical(t)
        camera_part = topics.parse_camera_topic(canonical)
        annotated = topics.parse_annotations_topic(canonical)
        if camera_part is not None or annotated is not None:
            channel["camera"] = camera_part[0] if camera_part is not None else annotated
        if canonical != t:
            channel["legacy_name_of"] = canonical
        if by_camera.get(canonical):
            channel["by_camera"] = {str(c): {"messages": r.messages, "rate_hz": r.hz()}
                                    for c, r in sorted(by_camera[canonical].items())}
        channels[t] = channel
    cameras = sorted({c for rates in by_camera.values() for c in rates} |
                     {ch["camera"] for ch in channels.values() if "camera" in ch})
    parts = [str(p.path) for p in s.parts] if isinstance(s, SessionScan) else [str(s.path)]
    return {"file": str(s.path), "parts": parts, "complete": s.complete, "stopped_by": "" if s.complete else s.stopped_by,
            "messages": sum(counts.values()), "duration_s": (end - start) / 1e9, "cameras": cameras,
            "legacy_topics": s.legacy_topics, "channels": channels,
            "sequence_gaps": {"serial_seq": sum(serial_gaps.values()),
                              "serial_seq_by_camera": {str(c): n for c, n in sorted(serial_gaps.items())},
                              "estimate_seq": estimate_gaps if counts[topics.SERIAL_ESTIMATE] else None,
                              "camera_frame_id": frame_gaps},
            "recorder_dropped": dropped, "metadata": s.metadata,
            # the sensor clock of each camera (and of the estimates): u32 t_us wraps and reboots, as
            # the station unwraps them (transports.sensor_time) from the records and their receive times
            "sensor_clock": {str(k): {"wraps": c.wraps, "reboots": c.reboots}
                             for k, c in sorted(clocks.items(), key=lambda kc: str(kc[0]))}}


def _hz(rate: float | None) -> str:
    return f"{rate:7.1f} Hz" if rate is not None else f"{'-':>7}   "


def info(path, as_json: bool, out=None) -> int:
    """`groundstation info`: a recording, or the parts of a split one (a folder or a list of files)."""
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
    if len(summary["parts"]) > 1:
        names = [Path(p).name for p in summary["parts"]]
        shown = ", ".join(names if len(names) <= 6 else [*names[:3], "...", *names[-2:]])
        print(f"  one session in {len(names)} parts: {shown}", file=out)
    gaps = summary["sequence_gaps"]
    serial = ", ".join(f"camera {c} {n}" for c, n in gaps["serial_seq_by_camera"].items()) or "0"
    estimate = "" if gaps["estimate_seq"] is None else f", estimate {gaps['estimate_seq']}"
    cameras = ", ".join(map(str, summary["cameras"])) or "none"
    print(f"  {summary['messages']} messages over {summary['duration_s']:.2f} s; cameras: {cameras}", file=out)
    print(f"  sequence gaps: serial {serial}{estimate}, camera frames {gaps['camera_frame_id']}; "
          f"dropped by the recorder: {summary['recorder_dropped']}", file=out)
    clock = {k: c for k, c in summary["sensor_clock"].items() if c["wraps"] or c["reboots"]}
    if summary["sensor_clock"]:
        each = "; ".join(f"{'camera ' + k if k.isdigit() else k} {c['wraps']} wraps, {c['reboots']} reboots"
                         for k, c in clock.items()) or "no wrap, no reboot"
        print(f"  sensor clock (u32 t_us, a turn in 71.6 min): {each}", file=out)
    for topic, c in summary["channels"].items():
        line = f"  {topic:22} {c['messages']:8d} messages  {_hz(c['rate_hz'])}  {c['schema']}".rstrip()
        if "legacy_name_of" in c:
            line += f"  (first-release name of {c['legacy_name_of']})"
        print(line, file=out)
        for camera, r in c.get("by_camera", {}).items():
            print(f"    camera {camera:<13} {r['messages']:8d} messages  {_hz(r['rate_hz'])}".rstrip(), file=out)
    session = summary["metadata"].get("session", {})
    if session:
        print(f"  session: started {session.get('start_time_utc', '?')} on {session.get('host', '?')}", file=out)
    return 0


def recover(path, out: str) -> int:
    """Copy every readable message of a (truncated) recording, or of every part of a split one, into
    a new, complete file."""
    if any(Path(out).resolve() == Path(p).resolve() for p in ([path] if isinstance(path, (str, Path)) else path)):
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
        writer.add_metadata("recovered", {"from": str(s.path), "stopped_by": s.stopped_by or "complete"})
        writer.finish()
    print(f"recovered {n} messages from {s.path} into {out}" + ("" if s.complete else f" (input ended: {s.stopped_by})"))
    return 0
