"""One MCAP file, read with the mcap library's records: what it holds, and its messages.

Two things the library's readers do not do, and objtrack needs:
- topics and counts when the summary does not repeat the Channel records or has no
  Statistics record (both optional in the format): the library's `get_summary()` then gives
  no channels or no counts, and its SeekingReader fails on a message whose channel the
  summary lacks. Such a file is scanned once, as the format intends.
- a chunk whose CRC does not match: the library (validate_crcs=True) raises and ends the
  iteration, losing every later chunk. Here each chunk is checked on its own; a bad one is
  reported (`ChunkCrcError` with `strict`) or its messages are dropped and counted, and
  reading goes on with the next chunk.
Messages come in log-time order (chunks merged as the library's SeekingReader merges them:
by log time, then chunk offset, then position in the chunk) where the file has chunk
indexes, else in file order.
"""

from __future__ import annotations

import heapq
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

from objtrack_cli.errors import BagError
from objtrack_cli.numbers import INT64_MAX


class ChunkCrcError(BagError):
    """A chunk's bytes do not match its CRC, or the file ends inside a record (cut short):
    with --strict the run stops, exit 3."""


@dataclass
class McapContents:
    """Schemas and channels by id, message counts by channel id, first and last log time."""

    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    start_ns: int = 0
    end_ns: int = 0
    scanned: bool = False  # from a scan of the file, not from its summary


class McapFile:
    """An open MCAP file. `warn` receives what the reader met (a damaged tail, a bad chunk)."""

    def __init__(self, path, f: BinaryIO, warn: Callable[[str], None], strict: bool) -> None:
        from mcap.reader import SeekingReader

        self.path, self.f, self.warn, self.strict = path, f, warn, strict
        self.bad_chunks: dict[int, Counter] = {}  # chunk offset -> messages lost per channel
        self._good: set[int] = set()  # chunks whose CRC matched: read again without checking
        self.late: Counter = Counter()  # messages with log times beyond int64 ns, per channel
        self.summary = None
        try:
            self.summary = SeekingReader(f, validate_crcs=False).get_summary()
        except _read_errors() as err:
            warn(
                f"no usable summary ({type(err).__name__}: {err}); scanning the file, it may "
                "be truncated"
            )
        self.contents = self._from_summary() or self._scan()

    # ------------------------------------------------------------ what it holds
    def _from_summary(self) -> McapContents | None:
        """The summary's account, or None when it lacks channels or counts (then scan)."""
        s = self.summary
        if s is None or s.statistics is None:
            return None
        counts = Counter({cid: n for cid, n in s.statistics.channel_message_counts.items() if n})
        indexed = {cid for c in s.chunk_indexes for cid in c.message_index_offsets}
        if not set(counts) | indexed <= set(s.channels):
            return None
        if any(ch.schema_id and ch.schema_id not in s.schemas for ch in s.channels.values()):
            return None
        if s.statistics.message_count and not counts:  # counts without a per-channel split
            return None
        st = s.statistics
        return McapContents(
            dict(s.schemas), dict(s.channels), counts, st.message_start_time, st.message_end_time
        )

    def _scan(self) -> McapContents:
        """One pass over every record: channels, schemas and message counts."""
        from mcap.records import Channel, Message, Schema

        got = McapContents(scanned=True)
        if self.summary is not None:  # what the summary has, a scan may still miss (truncation)
            got.schemas.update(self.summary.schemas)
            got.channels.update(self.summary.channels)
        start = end = None
        for record in self._records():
            if isinstance(record, Message):
                got.counts[record.channel_id] += 1
                t = record.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
            elif isinstance(record, Channel):
                got.channels[record.id] = record
            elif isinstance(record, Schema):
                got.schemas[record.id] = record
        got.start_ns, got.end_ns = start or 0, end or 0
        return got

    # ------------------------------------------------------------ reading
    def messages(self, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time ns, payload) of the wanted channels. Messages whose log time
        does not fit int64 nanoseconds (ROS time ends in 2262) are skipped and counted."""
        from mcap.records import Message

        if self.summary is not None and self.summary.chunk_indexes:
            records = self._indexed(channel_ids)
        else:
            records = (
                (r.channel_id, r.log_time, r.data)
                for r in self._records()
                if isinstance(r, Message) and r.channel_id in channel_ids
            )
        for cid, log_time, data in records:
            if log_time > INT64_MAX:
                self.late[cid] += 1
                continue
            yield cid, log_time, data

    def _records(self) -> Iterator:
        """Every record in file order, chunks broken up (each checked on its own). Stops with
        a warning at a record that cannot be read (a truncated or damaged tail)."""
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader

        self.f.seek(0)
        try:
            for record in StreamReader(self.f, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    # The record does not carry its offset: it ends where the stream is, and
                    # is as long as its fields (the key the chunk indexes use).
                    size = 1 + 8 + 40 + len(record.compression.encode()) + len(record.data)
                    yield from self._chunk_records(record, self.f.tell() - size)
                else:
                    yield record
        except _read_errors() as err:
            self._stopped(f"a damaged record ({type(err).__name__})")

    def _stopped(self, where: str) -> None:
        """Reading ends at `where` (a file cut short: recorder killed, disk full): the rest is
        lost, a warning; with `strict` an error (exit 3), as a damaged chunk is."""
        if self.strict:
            raise ChunkCrcError(
                f"{self.path}: stopped reading at {where}: the rest of the file is lost; "
                "without --strict the messages before it are used"
            )
        self.warn(f"stopped reading at {where}: the rest is lost")

    def _indexed(self, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
        """The wanted channels' messages from the chunks that hold them, in log-time order."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk, Message

        chunks = sorted(
            (
                c
                for c in self.summary.chunk_indexes
                # Without message indexes which channels a chunk holds is unknown: read it.
                if not c.message_index_offsets or channel_ids & set(c.message_index_offsets)
            ),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        heap: list[tuple[int, int, int, int, bytes]] = []
        k = 0
        while k < len(chunks) or heap:
            # Open the next chunk before any queued message that comes after its start.
            if k < len(chunks) and (
                not heap
                or (chunks[k].message_start_time, chunks[k].chunk_start_offset) <= heap[0][:2]
            ):
                c = chunks[k]
                k += 1
                try:
                    self.f.seek(c.chunk_start_offset + 1 + 8)
                    chunk = Chunk.read(ReadDataStream(self.f))
                    records = self._chunk_records(chunk, c.chunk_start_offset)
                    for i, r in enumerate(records):
                        if isinstance(r, Message) and r.channel_id in channel_ids:
                            item = (r.log_time, c.chunk_start_offset, i, r.channel_id, r.data)
                            heapq.heappush(heap, item)
                except _read_errors() as err:
                    self._stopped(
                        f"a damaged chunk at byte {c.chunk_start_offset} ({type(err).__name__})"
                    )
                    break
            else:
                log_time, _, _, cid, data = heapq.heappop(heap)
                yield cid, log_time, data
        while heap:  # what was read before the damage
            log_time, _, _, cid, data = heapq.heappop(heap)
            yield cid, log_time, data

    def _chunk_records(self, chunk, offset: int) -> list:
        """A chunk's records, or none when its CRC does not match (counted and warned once;
        with `strict`, ChunkCrcError)."""
        from mcap.records import Message
        from mcap.stream_reader import CRCValidationError, breakup_chunk

        if offset in self._good:  # checked when the first pass read it (3.5 GB/s here)
            return breakup_chunk(chunk, validate_crc=False)
        try:
            records = breakup_chunk(chunk, validate_crc=True)
            self._good.add(offset)
            return records
        except CRCValidationError as err:
            if offset not in self.bad_chunks:
                lost: Counter = Counter()
                try:  # which messages the damaged chunk held, if its bytes still parse
                    for r in breakup_chunk(chunk, validate_crc=False):
                        if isinstance(r, Message):
                            lost[r.channel_id] += 1
                except _read_errors():
                    pass
                self.bad_chunks[offset] = lost
                what = (
                    f"{self.path}: the MCAP chunk near byte {offset} does not match its CRC "
                    f"(expected {err.expected}, got {err.actual}): the file is damaged"
                )
                if self.strict:
                    raise ChunkCrcError(
                        f"{what}; without --strict its {sum(lost.values())} messages are "
                        "dropped and the rest is read"
                    ) from err
                self.warn(f"{what}; its {sum(lost.values())} messages were dropped")
            return []


def _read_errors() -> tuple[type[BaseException], ...]:
    from objtrack_cli.io.bags import READER_QUIRKS, read_errors

    return (*read_errors(), *READER_QUIRKS, OSError)
