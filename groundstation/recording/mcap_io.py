"""Reading recordings, complete or cut short: a linear scan that stops cleanly at a truncation; and
`Writer`, mcap's writer whose files an MCAP validator passes.

`mcap.reader.make_reader(...).iter_messages()` on a seekable file looks for the summary and fails
on a file whose writer was killed (no summary, no footer); `scan()` reads record by record with the
non-seeking StreamReader and stops at the first incomplete or corrupt record. `scan(path,
canonical=True)` gives every message under its topic's name in this release (`topics.canonical`: a
first-release file's `/camera/image` is camera 0's `/camera/0/image`); the channels keep the file's
names. A split recording (a folder of parts, or a list of them) is scanned as one session
(`SessionScan`): its parts in order, their channel and schema ids made unique.

mcap's `Writer.finish()` writes a Summary Offset record for every group kind it indexes, also for a
group it has no record of (a recording has no attachments: an Attachment Index group of 0 bytes).
In the MCAP specification (Records: Summary Offset, op=0x0E) "each Summary Offset record corresponds
to a group of summary records with the same opcode", and a validator (`pymcap-cli doctor`) reports
an offset whose group the summary does not hold as SUMMARY_OFFSET_WITHOUT_GROUP. `Writer` here is
mcap's, but writes no Summary Offset for an empty group.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded, UnsupportedCompressionError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import Writer as _McapWriter

from groundstation import topics


class _NonEmptyGroups(list):
    """The summary offsets mcap's writer collects, without those of an empty group."""

    def append(self, offset) -> None:
        if offset.group_length:
            super().append(offset)


class Writer(_McapWriter):
    """mcap's `Writer` (same arguments) that writes no Summary Offset for a summary group the file
    does not hold (see the module's docstring)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # mcap keeps the offsets in a private list, appended to group by group in finish(); an
        # mcap that no longer has it must fail here, not write what a validator refuses
        if not isinstance(getattr(self, "_Writer__summary_offsets", None), list):
            raise RuntimeError("this mcap version's Writer has no summary offset list: groundstation's Writer "
                               "needs mending for it")
        self._Writer__summary_offsets = _NonEmptyGroups()


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    topic: str
    log_time: int           # ns, ground-station receive time
    publish_time: int       # ns, sensor time
    sequence: int
    data: bytes
    schema: str             # schema name ('' for schemaless channels)
    message_encoding: str
    channel_id: int = 0


RECORD_SIZE_LIMIT = 64 * 2**20          # a record that claims more is corrupt data, not read


@dataclass
class Scan:
    """Iterate a recording's messages in file order; afterwards `complete` says whether the footer
    was reached and `stopped_by` names what ended a truncated file."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict] = field(default_factory=dict)
    complete: bool = False
    stopped_by: str = ""
    messages: int = 0
    canonical: bool = False

    @property
    def legacy_topics(self) -> list[str]:
        """The first-release topic names among the channels read so far."""
        return sorted({c.topic for c in self.channels.values() if c.topic in topics.LEGACY_TOPICS})

    def __iter__(self) -> Iterator[RecordedMessage]:
        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise ValueError(f"cannot open {self.path}: {exc.strerror or exc}") from None
        with fh:
            try:
                for record in StreamReader(fh, record_size_limit=RECORD_SIZE_LIMIT).records:
                    if isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = self.channels.get(record.channel_id)
                        if channel is None:
                            continue
                        schema = self.schemas.get(channel.schema_id)
                        self.messages += 1
                        topic = topics.canonical(channel.topic) if self.canonical else channel.topic
                        yield RecordedMessage(topic, record.log_time, record.publish_time, record.sequence,
                                              bytes(record.data), schema.name if schema else "",
                                              channel.message_encoding, record.channel_id)
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Footer):
                        self.complete = True
            except Exception as exc:            # McapError, EOFError, struct, zlib or a decompressor's own error
                self.stopped_by = _cut_in_words(exc, fh.tell(), os.fstat(fh.fileno()).st_size)
        if not self.complete and not self.stopped_by:
            self.stopped_by = "the file ends before its footer: the writer stopped before finishing it"


def _cut_in_words(exc: Exception, at: int, size: int) -> str:
    """What ended a file early, in words (mcap's and struct's own texts carry byte reprs): where the
    file ends or which data is corrupt, and near which byte."""
    if isinstance(exc, CRCValidationError):
        what = "a record whose checksum does not match"
    elif isinstance(exc, RecordLengthLimitExceeded):
        what = f"a record that claims more than {RECORD_SIZE_LIMIT >> 20} MiB"
    elif isinstance(exc, UnsupportedCompressionError):
        what = "a chunk in a compression this installation cannot read"
    elif isinstance(exc, InvalidMagic):
        what = "bytes that are not the MCAP magic where it belongs"
    elif at < size and not isinstance(exc, (EndOfFile, EOFError, struct.error)):
        what = "a record that does not decode"
    elif size < len(MCAP_MAGIC):
        return f"the file ends after {size} of the {len(MCAP_MAGIC)} MCAP magic bytes, before any record"
    elif size == len(MCAP_MAGIC):
        return "the file ends just after the MCAP magic bytes, before any record"
    else:
        return (f"the file ends at byte {size:,}, inside a record or before its summary and footer: the writer "
                "stopped before finishing it")
    return f"corrupt data near byte {at:,} of {size:,}: {what}; the rest of the file is not read"


MCAP_MAGIC = b"\x89MCAP0\r\n"


PART_ID_STRIDE = 1 << 16               # MCAP ids are u16: part i's channel and schema ids + i * this


class SessionScan:
    """The parts of a split recording read as one: their messages in part order, the channels and
    schemas of every part under ids made unique (part i's id + i * PART_ID_STRIDE), `metadata` the
    first part's (every part carries the session's; not its own `part`) with `parts` naming them all, `complete` when
    every part is, `stopped_by` naming the first part that is not."""

    def __init__(self, scans: list[Scan]):
        self.parts = scans
        self.path = scans[0].path.parent if len({p.path.parent for p in scans}) == 1 else scans[0].path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.canonical = scans[0].canonical

    @property
    def complete(self) -> bool:
        return all(p.complete for p in self.parts)

    @property
    def stopped_by(self) -> str:
        return next((f"{p.path.name}: {p.stopped_by}" for p in self.parts if not p.complete), "")

    @property
    def messages(self) -> int:
        return sum(p.messages for p in self.parts)

    @property
    def metadata(self) -> dict[str, dict]:
        first = {k: v for k, v in self.parts[0].metadata.items() if k != "part"}   # each part's own index
        first["parts"] = {str(i): p.path.name for i, p in enumerate(self.parts)}
        return first

    @property
    def legacy_topics(self) -> list[str]:
        return sorted({t for p in self.parts for t in p.legacy_topics})

    def __iter__(self) -> Iterator[RecordedMessage]:
        for i, part in enumerate(self.parts):
            offset = i * PART_ID_STRIDE
            for m in part:
                if m.channel_id + offset not in self.channels:
                    self._adopt(part, offset)
                yield m if not offset else RecordedMessage(m.topic, m.log_time, m.publish_time, m.sequence, m.data,
                                                           m.schema, m.message_encoding, m.channel_id + offset)
            self._adopt(part, offset)

    def _adopt(self, part: Scan, offset: int) -> None:
        for sid, sc in part.schemas.items():
            self.schemas[sid + offset] = Schema(id=sid + offset, name=sc.name, encoding=sc.encoding, data=sc.data)
        for cid, ch in part.channels.items():
            self.channels[cid + offset] = Channel(id=cid + offset, topic=ch.topic, message_encoding=ch.message_encoding,
                                                  schema_id=ch.schema_id + offset if ch.schema_id else 0,
                                                  metadata=ch.metadata)


def session_parts(paths) -> list[Path]:
    """The files of a recording named by a path or a list of paths: a file is itself, a folder its
    `*.mcap` files by name (the parts of a split recording). ValueError with a sentence for a
    missing path or a folder without recordings."""
    out: list[Path] = []
    for path in [paths] if isinstance(paths, (str, Path)) else paths:
        path = Path(path)
        if path.is_dir():
            parts = sorted(p for p in path.iterdir() if p.suffix == ".mcap" and p.is_file())
            if not parts:
                raise ValueError(f"{path}: a folder without MCAP recordings")
            out.extend(parts)
        elif path.is_file():
            out.append(path)
        else:
            raise ValueError(f"{path}: no such file or folder")
    if not out:
        raise ValueError("no recording named")
    return out


def scan(path, canonical: bool = False) -> Scan | SessionScan:
    """A Scan of the recording at `path` (with `canonical`, messages under this release's topic
    names), or a SessionScan of a split recording's parts (a folder or a list of files: see
    `session_parts`); ValueError with a sentence if there is no file or one is not MCAP (a file
    cut short inside its first bytes is still MCAP enough to say so)."""
    parts = session_parts(path)
    if len(parts) == 1 and not (isinstance(path, (str, Path)) and Path(path).is_dir()):
        return _scan_file(parts[0], canonical)
    return SessionScan([_scan_file(p, canonical) for p in parts])


def _scan_file(path: Path, canonical: bool) -> Scan:
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise ValueError(f"cannot open {path}: {exc.strerror or exc}") from None
    if not head:
        raise ValueError(f"{path}: not an MCAP recording (it is empty)")
    if not MCAP_MAGIC.startswith(head):
        raise ValueError(f"{path}: not an MCAP recording (it does not start with the MCAP magic bytes)")
    return Scan(path, canonical=canonical)
