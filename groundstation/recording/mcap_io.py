"""Reading recordings, complete or cut short: a linear scan that stops cleanly at a truncation.

`mcap.reader.make_reader(...).iter_messages()` on a seekable file looks for the summary and fails
on a file whose writer was killed (no summary, no footer); `scan()` reads record by record with the
non-seeking StreamReader and stops at the first incomplete or corrupt record. `scan(path,
canonical=True)` gives every message under its topic's name in this release (`topics.canonical`: a
first-release file's `/camera/image` is camera 0's `/camera/0/image`); the channels keep the file's
names.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from groundstation import topics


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
                for record in StreamReader(fh, record_size_limit=64 * 2**20).records:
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
            except (McapError, EOFError, struct.error, zlib.error, ValueError, KeyError, IndexError) as exc:
                self.stopped_by = f"{type(exc).__name__}: {exc}"[:200]
            except Exception as exc:            # a decompressor's own error type on a torn chunk
                self.stopped_by = f"{type(exc).__name__}: {exc}"[:200]
        if not self.complete and not self.stopped_by:
            self.stopped_by = "end of file before the footer"


MCAP_MAGIC = b"\x89MCAP0\r\n"


def scan(path: str | Path, canonical: bool = False) -> Scan:
    """A Scan of the recording at `path` (with `canonical`, messages under this release's topic
    names); ValueError with a sentence if there is no file or it is not MCAP (a file cut short
    inside its first bytes is still MCAP enough to say so)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise ValueError(f"cannot open {path}: {exc.strerror or exc}") from None
    if not MCAP_MAGIC.startswith(head) or not head:
        raise ValueError(f"{path}: not an MCAP recording")
    return Scan(path, canonical=canonical)
