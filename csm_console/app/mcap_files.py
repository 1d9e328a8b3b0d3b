"""MCAP files that a crash may have cut short: read what is readable, repair, classify.

The recorder (:mod:`csm_console.app.recorder`) writes chunked MCAP and flushes a chunk about every
second, so a process killed in the middle of a recording leaves a file whose data
section is intact up to its last flushed chunk, but which has no summary, no footer
and no closing magic: ``mcap.reader.make_reader`` then reads garbage as the footer
(``RecordLengthLimitExceeded``). Read front to back with ``mcap.stream_reader
.StreamReader`` instead, every complete chunk is still there; :func:`read_records`
yields those records and stops quietly at the torn tail, :func:`repair` rewrites them
as a valid file, and :func:`inspect` tells the two kinds apart cheaply (the tail alone).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Literal

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = [
    "RECOVERY",
    "FileState",
    "RecordStream",
    "RepairResult",
    "inspect",
    "read_records",
    "repair",
]

MAGIC = b"\x89MCAP0\r\n"
RECOVERY = "recovery"  # the metadata record a repaired file carries
# no record the recorder writes comes near this (a chunk is ≤ about 1 MB): a larger
# length read at a torn tail is garbage, not a record to allocate
RECORD_LIMIT_BYTES = 256 * 2**20
FileState = Literal["complete", "recovered", "truncated", "unreadable"]
# what a torn tail raises inside the mcap reader: a short read, a bad length, a chunk
# whose CRC does not match (its end is missing), a record cut inside a field
_TORN = (McapError, EOFError, struct.error, ValueError, zlib.error, UnicodeDecodeError)


@dataclass
class RecordStream:
    """The records of an MCAP file front to back, as far as they can be read.

    Iterate :meth:`records` for the schemas, channels, metadata and messages in file
    order; afterwards :attr:`complete` says whether the file was read to its footer and
    :attr:`error` why reading stopped early (None: it did not).
    """

    fh: IO[bytes]
    complete: bool = False
    error: str | None = None
    messages: int = 0

    def records(self) -> Iterator[Schema | Channel | Metadata | Message]:
        reader = StreamReader(self.fh, validate_crcs=True, record_size_limit=RECORD_LIMIT_BYTES)
        it: Iterator[McapRecord] = iter(reader.records)
        while True:
            try:
                record = next(it)
            except StopIteration:
                self.complete = True
                return
            except _TORN as exc:
                self.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                return
            if isinstance(record, Message):
                self.messages += 1
            if isinstance(record, Schema | Channel | Metadata | Message):
                yield record


def read_records(fh: IO[bytes]) -> RecordStream:
    """A :class:`RecordStream` over ``fh`` (opened in binary mode, at its start)."""
    return RecordStream(fh)


def _has_footer(path: Path) -> bool:
    """The file ends with the closing magic and its summary parses (a finished file)."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC):
        return False
    with path.open("rb") as fh:
        fh.seek(size - len(MAGIC))
        if fh.read(len(MAGIC)) != MAGIC:
            return False
        fh.seek(0)
        try:
            make_reader(fh).get_summary()
        except _TORN:
            return False
    return True


def _recovered(path: Path) -> bool:
    """A finished file that :func:`repair` wrote (it carries the ``recovery`` record)."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    return summary is not None and any(m.name == RECOVERY for m in summary.metadata_indexes)


def inspect(path: Path) -> FileState:
    """How ``path`` reads: ``complete`` (finished by its writer), ``recovered`` (finished
    by :func:`repair`), ``truncated`` (no footer: cut short, but its messages up to the
    torn tail read) or ``unreadable`` (not even one message reads). Reads the tail for a
    finished file; the whole file otherwise."""
    if _has_footer(path):
        return "recovered" if _recovered(path) else "complete"
    with path.open("rb") as fh:
        stream = read_records(fh)
        for _ in stream.records():
            if stream.messages:
                return "truncated"
    return "unreadable"


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair` did: the file's state afterwards, the messages kept, the
    original size in bytes and why the original's reading stopped."""

    state: FileState
    messages: int
    original_bytes: int
    error: str | None
    notes: dict[str, str] = field(default_factory=dict)


def repair(path: Path) -> RepairResult:
    """Rewrite a truncated ``path`` in place as a valid MCAP file holding every record
    the stream reader gets from it, plus a ``recovery`` metadata record (the original's
    size, the messages kept, why its reading stopped). A file with no readable message
    is left as it is (``unreadable``); a finished one is not touched.

    The repaired copy is written beside the original and renamed over it only once it
    is complete (``os.replace``), so a failure part-way (a full disk) leaves the
    original as it was.
    """
    state = inspect(path)
    size = path.stat().st_size
    if state != "truncated":
        return RepairResult(state, 0, size, None)
    tmp = path.with_name(path.name + ".repairing")
    try:
        stream, notes = _rewrite(path, tmp, size)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return RepairResult("recovered", stream.messages, size, stream.error, notes)


def _rewrite(src: Path, dst: Path, size: int) -> tuple[RecordStream, dict[str, str]]:
    """Copy ``src``'s readable records into a new file ``dst``, fsynced."""
    schemas: dict[int, int] = {}  # the original's schema id → the copy's
    channels: dict[int, int] = {}
    last_ns = 0
    with src.open("rb") as fin, dst.open("wb") as fout:
        w = Writer(fout, compression=CompressionType.NONE)
        w.start(profile="", library="csm-console repair")
        stream = read_records(fin)
        for rec in stream.records():
            if isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channels:
                schema = schemas.get(rec.schema_id, 0)
                channels[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema, dict(rec.metadata)
                )
            elif isinstance(rec, Metadata) and rec.name != RECOVERY:
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Message) and rec.channel_id in channels:
                w.add_message(
                    channels[rec.channel_id],
                    log_time=rec.log_time,
                    data=rec.data,
                    publish_time=rec.publish_time,
                    sequence=rec.sequence,
                )
                last_ns = max(last_ns, rec.log_time)
        notes = {
            "original_bytes": str(size),
            "messages": str(stream.messages),
            "last_log_time_ns": str(last_ns),
            "stopped_at": stream.error or "the end of the file",
        }
        w.add_metadata(RECOVERY, notes)
        w.finish()  # type: ignore[no-untyped-call]
        fout.flush()
        os.fsync(fout.fileno())
    return stream, notes
