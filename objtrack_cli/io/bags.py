"""One reader over ROS1 bags, ROS2 bags (sqlite3 or mcap) and plain MCAP files.

It hands out raw bytes with receive time; decoding is a separate call, so that streams
whose payload is not needed (RGB when replaying recorded detections) cost only a read.
"""

from __future__ import annotations

import contextlib
import sqlite3
import struct
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from objtrack_cli.errors import BagError, DecodeError

ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP"
SQLITE_MAGIC = b"SQLite format 3\x00"
MSGDEF_DIR = Path(__file__).with_name("msgdefs")
BUNDLED_NOTE = "objtrack's definition (none in the bag)"


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # normalised, e.g. sensor_msgs/msg/Image
    count: int
    encoding: str  # cdr | ros1 | protobuf | json | ...
    decodable: bool
    note: str = ""


@dataclass(frozen=True)
class RawMessage:
    topic: str
    log_ns: int
    data: bytes | memoryview


def read_errors() -> tuple[type[BaseException], ...]:
    """What the bag libraries raise for bytes they cannot read (damaged, truncated, cut short,
    a format they do not support). Anything else from them is a bug, objtrack's or theirs."""
    from mcap.exceptions import McapError
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        McapError,
        AnyReaderError,
        Ros1ReaderError,
        Ros2ReaderError,
        SerdeError,
        TypesysError,
        sqlite3.DatabaseError,
        *_optional_errors(),
        # What the readers raise from plain Python on bytes that break the format (measured
        # by corrupting bags of each kind): a record shorter than its header says, a name
        # that is not text, a length the damage made absurd (allocated, or too big an index).
        struct.error,
        EOFError,
        UnicodeDecodeError,
        OverflowError,
        MemoryError,
    )


# Found by corrupting bags of each kind: rosbags' ROS1 reader checks records with assert,
# lets lz4's RuntimeError through and seeks to offsets it read (ValueError when absurd);
# rosbags indexes metadata.yaml as it expects it to be (TypeError); it and mcap's seeking
# reader look the connection (channel) id of a message up unguarded (KeyError). Caught only
# around the readers' own calls, as a damaged bag.
READER_QUIRKS = (AssertionError, KeyError, RuntimeError, TypeError, ValueError)


def _optional_errors() -> tuple[type[BaseException], ...]:
    """The errors of the libraries below rosbags and mcap, where installed: apsw (rosbags'
    sqlite3 storage) and the zstd decompressors."""
    import importlib

    out = []
    for module, name in (
        ("apsw", "Error"),
        ("backports.zstd", "ZstdError"),
        ("compression.zstd", "ZstdError"),
        ("zstandard", "ZstdError"),
    ):
        with contextlib.suppress(ImportError):
            out.append(getattr(importlib.import_module(module), name))
    return tuple(out)


def definition_errors() -> tuple[type[BaseException], ...]:
    """A message definition that does not parse, or a type the store does not know."""
    from rosbags.typesys import TypesysError

    return (TypesysError, KeyError)


def _unreadable(path: Path, err: OSError) -> BagError:
    """An OSError while reading the bag, as the user can act on it."""
    where = err.filename or path
    if isinstance(err, PermissionError):
        return BagError(f"{where}: permission denied; check who may read it (ls -l)")
    return BagError(f"{where}: cannot read ({err.strerror or err})")


def normalize_msgtype(name: str) -> str:
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def sniff(path: Path) -> str:
    """Container kind from the bytes, not the suffix: ros1 | ros2-dir | mcap | db3."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "ros2-dir"
        files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
        hint = f" (it holds {files[0].name}: pass that file)" if files else ""
        raise BagError(f"{path}: a directory without metadata.yaml is not a ROS2 bag{hint}")
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise _unreadable(path, err) from err
    if not head:
        raise BagError(f"{path}: file is empty (0 bytes)")
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "db3"
    raise BagError(f"{path}: not a ROS1 bag, ROS2 bag or MCAP file (unrecognised header)")


def _vision_msgs_types(store, ros1: bool) -> None:
    """vision_msgs (and, for ROS1, tf2_msgs) are not in rosbags' built-in stores; register them."""
    from rosbags.typesys import get_types_from_msg

    sub = "ros1" if ros1 else "ros2"
    found = sorted((MSGDEF_DIR / sub).glob("*.msg"))
    if not found:  # a packaging bug, not the user's: say so instead of failing later
        raise RuntimeError(
            f"objtrack is installed without its message definitions ({MSGDEF_DIR / sub})"
        )
    types = {}
    for f in found:
        pkg = "tf2_msgs" if f.stem == "TFMessage" else "vision_msgs"
        types.update(get_types_from_msg(f.read_text(), f"{pkg}/msg/{f.stem}"))
    # A bag's own definitions may already have registered a different layout: keep those.
    with contextlib.suppress(*definition_errors()):
        store.register(types)


def default_typestore(ros1: bool = False):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    _vision_msgs_types(store, ros1)
    return store


def _knows(store, msgtype: str) -> bool:
    try:
        store.get_msgdef(msgtype)
    except definition_errors():
        return False
    return True


class Bag:
    """Open any supported bag; iterate raw messages; decode on demand."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.kind = sniff(self.path)
        self.warnings: list[str] = []
        self.topics: dict[str, TopicInfo] = {}
        self.start_ns = 0
        self.end_ns = 0
        self._closers = []
        try:
            if self.kind == "mcap":
                self._open_mcap()
            elif self.kind == "db3":
                self._open_db3()
            else:
                self._open_rosbags()
        except BagError:
            self.close()
            raise
        except OSError as err:
            self.close()
            raise _unreadable(self.path, err) from err
        except read_errors() as err:  # rosbags/mcap errors: name the file, keep the cause
            self.close()
            raise BagError(f"{self.path}: cannot read bag: {err}") from err

    # ----------------------------------------------------------------- context
    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for closer in self._closers:
            # Closing what failed to open may fail again; the first error is the one to tell.
            with contextlib.suppress(OSError, *read_errors()):
                closer()
        self._closers = []

    # ----------------------------------------------------------------- lookup
    def resolve(self, name: str) -> str:
        """A topic name as the bag spells it; leading slashes do not matter."""
        if name in self.topics:
            return name
        bare = name.lstrip("/")
        for topic in self.topics:
            if topic.lstrip("/") == bare:
                return topic
        raise BagError(
            f"{self.path}: no topic {name!r}; topics are: {', '.join(sorted(self.topics))}"
        )

    def topics_of(self, *msgtypes: str) -> list[str]:
        wanted = {normalize_msgtype(t) for t in msgtypes}
        return sorted(
            t for t, info in self.topics.items() if info.msgtype in wanted and info.decodable
        )

    # ----------------------------------------------------------------- reading
    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        wanted = {self.resolve(t) for t in topics}
        if not wanted:
            return iter(())
        return self._messages(wanted)

    def decode(self, topic: str, data: bytes | memoryview):
        from rosbags.serde import SerdeError

        info = self.topics[topic]
        try:
            if info.encoding == "ros1":
                return self._store_for(topic).deserialize_ros1(data, info.msgtype)
            return self._store_for(topic).deserialize_cdr(data, info.msgtype)
        except (SerdeError, *definition_errors()) as err:
            raise DecodeError(f"{topic}: cannot decode {info.msgtype} message: {err}") from err

    def header_stamp(self, topic: str, data: bytes | memoryview) -> int:
        """header.stamp in ns straight from the serialised bytes (messages that start with a Header)."""
        if self.topics[topic].encoding == "ros1":
            sec, nsec = struct.unpack_from("<II", data, 4)
        else:
            endian = "<" if data[1] == 1 else ">"
            sec, nsec = struct.unpack_from(endian + "iI", data, 4)
        return sec * 1_000_000_000 + nsec

    # ----------------------------------------------------------------- backends
    def _store_for(self, topic: str):
        return self._stores.get(topic, self._store)

    def _open_rosbags(self) -> None:
        from rosbags.highlevel import AnyReader, AnyReaderError

        ros1 = self.kind == "ros1"
        store = default_typestore(ros1)
        # AnyReader picks ROS1 by the ".bag" suffix only; we sniffed the bytes instead.
        path = self.path
        if ros1 != (path.suffix == ".bag"):
            # AnyReader decides by suffix; show it the container under a name that says the truth.
            import tempfile

            link_dir = Path(tempfile.mkdtemp(prefix="objtrack-bag-"))
            link = link_dir / ("bag.bag" if ros1 else "bag")
            link.symlink_to(path.resolve())
            self._closers.append(lambda: (link.unlink(), link_dir.rmdir()))
            path = link
        try:
            reader = AnyReader([path], default_typestore=store)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                reader.open()
        except READER_QUIRKS as err:
            raise BagError(
                f"{self.path}: cannot open bag: it is damaged ({type(err).__name__}: {err})"
            ) from err
        except AnyReaderError as err:
            if ros1 and "index" in str(err).lower():
                raise BagError(
                    f"{self.path}: the bag's index is missing or damaged ({err}); a ROS1 bag cut "
                    "short (recorder killed, disk full) has none: rebuild it with `rosbag reindex "
                    f"{self.path.name}` and run again"
                ) from err
            raise BagError(f"{path}: cannot open bag: {err}") from err
        self.warnings.extend(str(w.message) for w in caught)
        if ros1:
            self._warn_bz2(reader)
        self._closers.append(reader.close)
        self._reader = reader
        self._store = reader.typestore if hasattr(reader, "typestore") else store
        if ros1:
            _vision_msgs_types(self._store, True)
        self._stores = {}
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            types[conn.topic] = conn.msgtype
        bundled = None
        for topic, msgtype in types.items():
            decodable, note = True, ""
            if not _knows(self._store, msgtype):
                # A ROS 2 bag recorded before Iron may store no definition for a type (often
                # vision_msgs): decode it with the definitions objtrack ships, if it has one.
                bundled = bundled or default_typestore(ros1)
                if _knows(bundled, msgtype):
                    self._stores[topic] = bundled
                    note = BUNDLED_NOTE
                else:
                    decodable, note = False, "no message definition"
            self.topics[topic] = TopicInfo(
                topic, msgtype, counts[topic], "ros1" if ros1 else "cdr", decodable, note
            )
        self._conns = reader.connections
        self.start_ns, self.end_ns = (
            (reader.start_time, reader.end_time) if counts and sum(counts.values()) else (0, 0)
        )

    def _warn_bz2(self, reader) -> None:
        import bz2

        chunks = [
            c for r in getattr(reader, "readers", []) for c in getattr(r, "chunks", {}).values()
        ]
        slow = sum(getattr(c, "decompressor", None) is bz2.decompress for c in chunks)
        if slow:
            self.warnings.append(
                f"{slow} of {len(chunks)} chunks are bz2-compressed: reading is slow (about 10x "
                "lz4); `rosbag compress --lz4` makes later runs faster"
            )

    def _open_db3(self) -> None:
        """A bare .db3 with no metadata.yaml beside it: read the sqlite tables directly."""
        if (self.path.parent / "metadata.yaml").exists():
            self.path = self.path.parent
            self.kind = "ros2-dir"
            self._open_rosbags()
            return
        from rosbags.typesys import get_types_from_msg

        db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        self._closers.append(db.close)
        self._db = db
        self._store = default_typestore(False)
        self._stores = {}
        tables = {r[0] for r in db.execute("select name from sqlite_master where type='table'")}
        if "topics" not in tables or "messages" not in tables:
            raise BagError(f"{self.path}: sqlite file without rosbag2 'topics'/'messages' tables")
        defs = {}
        if "message_definitions" in tables:
            for typ, enc, text in db.execute(
                "select topic_type, encoding, encoded_message_definition from message_definitions"
            ):
                if enc == "ros2msg" and text:
                    defs[typ] = text
        for typ, text in defs.items():
            with contextlib.suppress(*definition_errors()):
                self._store.register(get_types_from_msg(text, normalize_msgtype(typ)))
        self._topic_ids = {}
        for tid, name, typ, fmt in db.execute(
            "select id, name, type, serialization_format from topics"
        ):
            if not isinstance(name, str) or not isinstance(typ, str):
                self.warnings.append(f"topic row {tid} has no name or type: skipped")
                continue
            count = db.execute("select count(*) from messages where topic_id=?", (tid,)).fetchone()[
                0
            ]
            msgtype = normalize_msgtype(typ)
            if _knows(self._store, msgtype):
                decodable, note = fmt == "cdr", "" if fmt == "cdr" else f"serialization {fmt}"
            else:
                decodable, note = False, "no message definition"
            self.topics[name] = TopicInfo(name, msgtype, count, fmt, decodable, note)
            self._topic_ids[tid] = name
        row = db.execute("select min(timestamp), max(timestamp) from messages").fetchone()
        self.start_ns, self.end_ns = (row[0] or 0), (row[1] or 0)

    def _open_mcap(self) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        f = self.path.open("rb")
        self._closers.append(f.close)
        self._file = f
        self._store = default_typestore(False)
        self._stores = {}
        summary = None
        try:
            summary = make_reader(f).get_summary()
        except read_errors() as err:
            self.warnings.append(
                f"no usable summary ({type(err).__name__}: {err}); scanning the file, it may "
                "be truncated"
            )
        if summary is None:
            schemas, channels, counts = self._scan_mcap()
        else:
            schemas, channels = summary.schemas, summary.channels
            counts = dict(summary.statistics.channel_message_counts) if summary.statistics else {}
            if summary.statistics:
                self.start_ns = summary.statistics.message_start_time
                self.end_ns = summary.statistics.message_end_time
        self._channel_topic = {}
        ros1_store = None
        for cid, ch in sorted(channels.items()):
            schema = schemas.get(ch.schema_id)
            enc = ch.message_encoding
            msgtype = normalize_msgtype(schema.name) if schema else "(no schema)"
            decodable, note = False, ""
            if enc in ("cdr", "ros1") and schema is not None:
                try:
                    text = schema.data.decode()
                    if schema.encoding == "ros2idl":
                        types = get_types_from_idl(text)
                    else:
                        types = get_types_from_msg(text, msgtype)
                    if enc == "ros1":
                        ros1_store = ros1_store or default_typestore(True)
                        store = ros1_store
                    else:
                        store = self._store
                    try:
                        store.register(types)
                    except definition_errors():  # another layout of a type seen before
                        store = default_typestore(enc == "ros1")
                        store.register(types)
                    self._stores[ch.topic] = store
                    decodable = True
                except (*definition_errors(), UnicodeDecodeError) as err:
                    note = f"cannot parse message definition: {err}"
            else:
                note = f"{enc} encoding is not decoded by objtrack"
            prev = self.topics.get(ch.topic)
            count = counts.get(cid, 0) + (prev.count if prev else 0)
            self.topics[ch.topic] = TopicInfo(ch.topic, msgtype, count, enc, decodable, note)
            self._channel_topic[cid] = ch.topic
        self._mcap_summary = summary

    def _scan_mcap(self):
        from mcap.reader import NonSeekingReader

        schemas, channels, counts = {}, {}, {}
        self._file.seek(0)
        reader = NonSeekingReader(self._file, validate_crcs=False)
        start = end = None
        try:
            for schema, channel, message in reader.iter_messages():
                if schema is not None:
                    schemas[schema.id] = schema
                channels[channel.id] = channel
                counts[channel.id] = counts.get(channel.id, 0) + 1
                t = message.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
        except read_errors() as err:
            self.warnings.append(
                f"stopped reading at a damaged record ({type(err).__name__}): the rest is lost"
            )
        self.start_ns, self.end_ns = start or 0, end or 0
        return schemas, channels, counts

    def _messages(self, wanted: set[str]) -> Iterator[RawMessage]:
        if self.kind == "mcap":
            yield from self._mcap_messages(wanted)
        elif self.kind == "db3":
            ids = [tid for tid, name in self._topic_ids.items() if name in wanted]
            q = f"select topic_id, timestamp, data from messages where topic_id in ({','.join('?' * len(ids))}) order by timestamp, id"
            try:
                for tid, ts, data in self._db.execute(q, ids):
                    yield RawMessage(self._topic_ids[tid], ts, data)
            except read_errors() as err:
                self.warnings.append(f"stopped reading at damaged data ({err}): the rest is lost")
        else:
            conns = [c for c in self._conns if c.topic in wanted]
            try:
                for conn, ts, data in self._reader.messages(connections=conns):
                    yield RawMessage(conn.topic, ts, data)
            except (*read_errors(), *READER_QUIRKS, OSError) as err:
                self.warnings.append(f"stopped reading at damaged data ({err}): the rest is lost")

    def _mcap_messages(self, wanted: set[str]) -> Iterator[RawMessage]:
        from mcap.reader import NonSeekingReader, SeekingReader

        self._file.seek(0)
        topics = sorted(wanted)
        if self._mcap_summary is not None:
            reader = SeekingReader(self._file, validate_crcs=False)
            it = reader.iter_messages(topics=topics, log_time_order=True)
        else:
            it = NonSeekingReader(self._file, validate_crcs=False).iter_messages(topics=topics)
        try:
            for _schema, channel, message in it:
                yield RawMessage(channel.topic, message.log_time, message.data)
        except (*read_errors(), *READER_QUIRKS, OSError) as err:
            self.warnings.append(
                f"stopped reading at a damaged record ({type(err).__name__}): the rest is lost"
            )
