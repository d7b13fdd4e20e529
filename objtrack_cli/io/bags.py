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

from objtrack_cli.errors import BagError, DecodeError, ObjtrackError, StreamError, reason
from objtrack_cli.io.inputs import check_input

ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP"
SQLITE_MAGIC = b"SQLite format 3\x00"
MSGDEF_DIR = Path(__file__).with_name("msgdefs")
BUNDLED_NOTE = "objtrack's definition (none in the bag)"


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # normalised, e.g. sensor_msgs/msg/Image; of several, the one objtrack reads
    count: int  # messages of every type on the topic
    encoding: str  # cdr | ros1 | protobuf | json | ...
    decodable: bool
    note: str = ""
    types: tuple[tuple[str, int], ...] = ()  # (type, count) when the topic carries several


def _several_types(topic: str, counts: dict[str, int]) -> tuple[str, str, tuple]:
    """The type objtrack reads on a topic that carries several (the most frequent, ties by
    name), the note saying so, and every type with its count."""
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    listed = ", ".join(f"{t} ({n})" for t, n in ranked)
    note = f"{len(ranked)} message types on one topic: {listed}; only {ranked[0][0]} is read"
    return ranked[0][0], note, tuple(ranked)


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
# What rosbags' deserialisers raise from plain Python on a payload shorter than its type
# (found with zero-length and 2-byte payloads of each message type): caught around decode().
DECODE_QUIRKS = (IndexError, struct.error, ValueError, UnicodeDecodeError)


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


# What a ROS 2 bag folder's reader opens beside metadata.yaml (a recorder's socket or anything
# else in the folder is not read, and not refused)
BAG_FILE_SUFFIXES = (".mcap", ".db3", ".db3-wal", ".db3-shm", ".zstd")


def sniff(path: Path) -> str:
    """Container kind from the bytes, not the suffix: ros1 | ros2-dir | mcap | db3."""
    check_input(path, "", BagError, folders=True)  # a pipe would block here, and bags seek
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            # metadata.yaml and the storage files are read too: a named pipe or a device among
            # them blocked the reader for ever (a db3's even past SIGTERM)
            with contextlib.suppress(OSError):
                for entry in sorted(path.iterdir()):
                    if entry.name == "metadata.yaml" or entry.suffix in BAG_FILE_SUFFIXES:
                        check_input(entry, "", BagError, folders=True)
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
    """Whether `store` defines `msgtype` and every type it nests.

    Read from the store's field definitions, not with `get_msgdef`: that generates a type's
    twelve (de)serialisers (and those of every type it nests), which cost a third of opening
    a bag for `info`, for types a command may never decode."""
    from rosbags.interfaces import Nodetype

    todo, seen = [msgtype], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        got = store.fielddefs.get(name)
        if got is None:
            return False
        for _, (kind, args) in got[1]:
            while kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):  # (element, length)
                kind, args = args[0]
            if kind == Nodetype.NAME:
                todo.append(args)
    return True


class Bag:
    """Open any supported bag; iterate raw messages; decode on demand.

    `strict`: an MCAP chunk whose CRC does not match (or a sqlite3 write-ahead log the folder's
    reader leaves out) stops the reading (exit 3) instead of
    being dropped with a warning."""

    def __init__(self, path: str | Path, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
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

    def warn(self, text: str) -> None:
        """A warning for `info`, run.json and the summary; each said once."""
        if text not in self.warnings:
            self.warnings.append(text)

    def lost_data(self) -> list[str]:
        """The warnings that say part of the bag could not be read (a damaged chunk or record,
        a cut-off file): why a stream may be missing from a bag that had it."""
        return [w for w in self.warnings if "damaged" in w or "the rest is lost" in w]

    def unless_damaged(self, err: ObjtrackError) -> ObjtrackError:
        """A missing stream or topic in a bag that lost data is the damage's fault: an
        unreadable bag (exit 3) saying so, not a flag to pass (exit 4 or 5)."""
        lost = self.lost_data()
        if lost:
            return BagError(f"{err} -- the bag is damaged: {lost[0]}")
        # one file of a split bag: what it lacks (/tf_static, latched once, is in the first
        # part) may be in the others
        part = [w for w in self.warnings if "is one of" in w]
        if part:
            return type(err)(f"{err} -- {part[0]}")
        static = self.topics.get("/tf_static")
        if "no tf chain" in str(err) and (static is None or not static.count):
            return type(err)(
                f"{err} (the bag has no /tf_static: a later part of a split recording? pass "
                "the whole bag)"
            )
        return err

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
    def resolve(self, name: str, missing: type[ObjtrackError] = StreamError) -> str:
        """A topic name as the bag spells it; leading slashes do not matter. A name the bag
        does not have is a `missing` error (a stream asked for that is not there: exit 4)."""
        if name in self.topics:
            return name
        bare = name.lstrip("/")
        for topic in self.topics:
            if topic.lstrip("/") == bare:
                return topic
        err = missing(
            f"{self.path}: no topic {name!r}; topics are: {', '.join(sorted(self.topics))}"
        )
        raise self.unless_damaged(err)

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
        except (SerdeError, *definition_errors(), *DECODE_QUIRKS) as err:
            raise DecodeError(
                f"{topic}: cannot decode {info.msgtype} message ({len(data)} bytes): "
                f"{type(err).__name__}: {err}"
            ) from err

    def header_stamp(self, topic: str, data: bytes | memoryview) -> int | None:
        """header.stamp in ns straight from the serialised bytes (messages that start with a
        Header); None when the payload is too short to hold one."""
        if self.topics[topic].encoding == "ros1":
            if len(data) < 12:
                return None
            sec, nsec = struct.unpack_from("<II", data, 4)
        else:
            if len(data) < 12:
                return None
            endian = "<" if data[1] == 1 else ">"
            sec, nsec = struct.unpack_from(endian + "iI", data, 4)
        return sec * 1_000_000_000 + nsec

    def header_frame(self, topic: str, data: bytes | memoryview) -> str:
        """header.frame_id straight from the serialised bytes (after the stamp: a length, then
        the text; ROS 2's length counts a closing NUL), without decoding an image's pixels;
        '' when the payload is too short or the length does not fit."""
        ros1 = self.topics[topic].encoding == "ros1"
        if len(data) < 16:
            return ""
        endian = "<" if ros1 or data[1] == 1 else ">"
        (n,) = struct.unpack_from(endian + "I", data, 12)
        if n > len(data) - 16 or n > 4096:
            return ""
        text = bytes(data[16 : 16 + n])
        return text.rstrip(b"\0").decode("utf-8", "replace").lstrip("/")

    # ----------------------------------------------------------------- backends
    def _store_for(self, topic: str):
        return self._stores.get(topic, self._store)

    def _open_rosbags(self) -> None:
        """A ROS1 bag or a ROS2 bag folder, with rosbags' readers. Each connection's message
        definition is parsed on its own (rosbags' AnyReader refuses the whole bag when one
        does not parse, e.g. a service-event topic), so one bad definition costs one topic."""
        ros1 = self.kind == "ros1"
        if ros1:
            from rosbags.rosbag1 import Reader
            from rosbags.rosbag1 import ReaderError as OpenError
        else:
            from rosbags.rosbag2 import Reader
            from rosbags.rosbag2 import ReaderError as OpenError
        try:
            reader = Reader(self.path)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                reader.open()
        except READER_QUIRKS as err:
            raise BagError(
                f"{self.path}: cannot open bag: it is damaged ({type(err).__name__}: {err})"
            ) from err
        except OpenError as err:
            if ros1 and "index" in str(err).lower():
                raise BagError(
                    f"{self.path}: the bag's index is missing or damaged ({reason(err)}); a ROS1 bag cut "
                    "short (recorder killed, disk full) has none: rebuild it with `rosbag reindex "
                    f"{self.path.name}` and run again"
                ) from err
            why = str(err).rstrip(".")
            raise BagError(f"{self.path}: cannot open bag: {why}{self._salvage(why)}") from err
        for w in caught:
            self.warn(str(w.message))
        self._closers.append(reader.close)
        self._reader = reader
        if ros1:
            self._warn_bz2(reader)
        else:
            self._warn_wal()
        conns = list(reader.connections)
        self._store, self._stores, notes = self._typestores(conns, ros1)
        by_topic: dict[str, dict[str, int]] = {}
        for conn in conns:
            counts = by_topic.setdefault(conn.topic, {})
            counts[conn.msgtype] = counts.get(conn.msgtype, 0) + conn.msgcount
        self._conns = []
        for topic, counts in by_topic.items():
            msgtype, note, types = next(iter(counts)), notes.get(topic, ""), ()
            if len(counts) > 1:
                msgtype, note, types = _several_types(topic, counts)
                self.warn(f"{topic}: {note}")
            self._conns += [c for c in conns if c.topic == topic and c.msgtype == msgtype]
            decodable = not notes.get(topic) or notes[topic] == BUNDLED_NOTE
            self.topics[topic] = TopicInfo(
                topic,
                msgtype,
                sum(counts.values()),
                "ros1" if ros1 else "cdr",
                decodable,
                note,
                types,
            )
        total = sum(c.msgcount for c in conns)
        self.start_ns, self.end_ns = (reader.start_time, reader.end_time) if total else (0, 0)

    def _salvage(self, why: str) -> str:
        """A hint for a ROS 2 folder whose one MCAP file will not open through its metadata
        (cut short: recorder killed, disk full): objtrack reads a bare MCAP up to the damage.
        Where metadata.yaml names files the folder does not hold (a part deleted, a file
        renamed), what it does hold instead."""
        if self.kind == "ros1":
            return ""
        if "missing" in why.lower():
            held = sorted(p.name for p in self.path.iterdir() if p.suffix in (".mcap", ".db3"))
            return f" (the folder holds {', '.join(held) or 'no .mcap or .db3 file'})"
        files = sorted(self.path.glob("*.mcap"))
        if len(files) != 1:
            return ""
        return f"; if {files[0].name} was cut short, pass that file to read what it holds"

    def _typestores(self, conns, ros1: bool):
        """The bag's own definitions as a typestore (as rosbags' AnyReader builds it, with no
        definitions at all: objtrack's defaults), stores of their own for a type defined twice
        differently, and a note per topic that cannot be decoded (or uses objtrack's
        bundled definition)."""
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import Stores, get_typestore

        # an empty definition (a writer that knew only the type's name) is none at all
        defined = [
            c
            for c in conns
            if c.msgdef.format != MessageDefinitionFormat.NONE and str(c.msgdef.data).strip()
        ]
        store = get_typestore(Stores.EMPTY) if defined else default_typestore(ros1)
        stores: dict[str, object] = {}
        notes: dict[str, str] = {}
        for conn in defined:
            try:
                types = _definition_types(conn)
            except (*definition_errors(), ValueError, AssertionError) as err:
                first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                notes[conn.topic] = f"cannot parse its message definition ({first[:120]})"
                continue
            try:
                store.register(types)
            except definition_errors():  # another layout of a type seen before: its own store
                own = get_typestore(Stores.EMPTY)
                own.register(types)
                stores[conn.topic] = own
        if ros1:
            _vision_msgs_types(store, True)
        bundled = None
        for conn in conns:
            if conn.topic in notes or _knows(stores.get(conn.topic, store), conn.msgtype):
                continue
            # A ROS 2 bag recorded before Iron may store no definition for a type (often
            # vision_msgs): decode it with the definitions objtrack ships, if it has one.
            bundled = bundled or default_typestore(ros1)
            if _knows(bundled, conn.msgtype):
                stores[conn.topic] = bundled
                notes[conn.topic] = BUNDLED_NOTE
            else:
                notes[conn.topic] = "no message definition"
        return store, stores, notes

    def _warn_wal(self) -> None:
        """rosbags opens a folder's .db3 files as immutable, which ignores their write-ahead
        log: what `--storage-preset-profile resilient` (WAL) recorded after the last checkpoint
        is left out when the recorder was killed. objtrack's own reader of a bare .db3 reads it."""
        for wal in sorted(self.path.glob("*.db3-wal")):
            try:
                size = wal.stat().st_size
            except OSError:
                continue
            if size:
                db = wal.with_name(wal.name.removesuffix("-wal"))
                text = (
                    f"{wal.name} holds {size} bytes of the recording not yet in {db.name} (a "
                    "recording that did not close): reading the folder, the rest is lost; pass "
                    f"{db} to read that file with it"
                )
                if self.strict:
                    raise BagError(f"{self.path}: {text} (without --strict the folder is read)")
                self.warn(text)

    def _warn_bz2(self, reader) -> None:
        import bz2

        chunks = list(getattr(reader, "chunks", {}).values())
        slow = sum(getattr(c, "decompressor", None) is bz2.decompress for c in chunks)
        if slow:
            self.warn(
                f"{slow} of {len(chunks)} chunks are bz2-compressed: reading is slow (about 10x "
                "lz4); `rosbag compress --lz4` makes later runs faster"
            )

    def _open_db3(self) -> None:
        from objtrack_cli.io.db3file import Db3File

        db = Db3File(self.path, self.warn)
        self._closers.append(db.close)
        self._db3 = db
        self._store, self._stores = db.store, {}
        self.topics.update(db.topics)
        self.start_ns, self.end_ns = db.start_ns, db.end_ns

    def _open_mcap(self) -> None:
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        from objtrack_cli.io.mcapfile import McapFile

        f = self.path.open("rb")
        self._closers.append(f.close)
        self._mcap = McapFile(self.path, f, self.warn, self.strict)
        got = self._mcap.contents
        self.start_ns, self.end_ns = got.start_ns, got.end_ns
        self._store = default_typestore(False)
        self._stores = {}
        ros1_store = None
        by_topic: dict[str, dict[str, list[int]]] = {}
        decodable: dict[int, tuple[bool, str]] = {}
        # Channels sharing a schema and an encoding share its parsed definition: parsed and
        # registered once (a file with 50 000 channels of one schema took 40 s otherwise).
        seen: dict[tuple[int, str], tuple[object, bool, str]] = {}
        for cid, ch in sorted(got.channels.items()):
            schema = got.schemas.get(ch.schema_id)
            enc = ch.message_encoding
            msgtype = normalize_msgtype(schema.name) if schema else "(no schema)"
            by_topic.setdefault(ch.topic, {}).setdefault(msgtype, []).append(cid)
            ok, note = False, ""
            known = seen.get((ch.schema_id, enc)) if schema is not None else None
            if known is not None:
                store, ok, note = known
                if ok:
                    self._stores[ch.topic] = store
            elif enc in ("cdr", "ros1") and schema is not None and not bytes(schema.data).strip():
                # An empty schema (the spec allows one: a writer that knew only the type's
                # name) is no definition: objtrack's own, where it has the type. Parsed, it
                # was an empty type that clashed with the defaults (every topic unreadable).
                store = default_typestore(enc == "ros1")
                ok = _knows(store, msgtype)
                note = BUNDLED_NOTE if ok else "no message definition"
                if ok:
                    self._stores[ch.topic] = store
                seen[(ch.schema_id, enc)] = (store if ok else None, ok, note)
            elif enc in ("cdr", "ros1") and schema is not None:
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
                    ok = True
                except (*definition_errors(), UnicodeDecodeError, ValueError) as err:
                    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                    note = f"cannot parse its message definition ({first[:120]})"
                    store = None
                seen[(ch.schema_id, enc)] = (store, ok, note)
            elif schema is None and ch.schema_id:
                note = f"its schema (id {ch.schema_id}) is not in the file"
            else:
                note = f"{enc or 'schemaless'} encoding is not decoded by objtrack"
            decodable[cid] = (ok, note)
        self._channel_topic = {}
        for topic, types in by_topic.items():
            counts = {t: sum(got.counts.get(c, 0) for c in cids) for t, cids in types.items()}
            msgtype, several, listed = next(iter(counts)), "", ()
            if len(counts) > 1:
                msgtype, several, listed = _several_types(topic, counts)
                self.warn(f"{topic}: {several}")
            cids = types[msgtype]
            ok, note = decodable[cids[0]]
            encoding = got.channels[cids[0]].message_encoding
            note = "; ".join(n for n in (note, several) if n)
            self.topics[topic] = TopicInfo(
                topic, msgtype, sum(counts.values()), encoding, ok, note, listed
            )
            for c in cids:
                self._channel_topic[c] = topic

    def _messages(self, wanted: set[str]) -> Iterator[RawMessage]:
        if self.kind == "mcap":
            yield from self._mcap_messages(wanted)
        elif self.kind == "db3":
            for topic, ts, data in self._db3.messages(wanted):
                yield RawMessage(topic, ts, data)
        else:
            conns = [c for c in self._conns if c.topic in wanted]
            try:
                for conn, ts, data in self._reader.messages(connections=conns):
                    yield RawMessage(conn.topic, ts, data)
            except (*read_errors(), *READER_QUIRKS, OSError) as err:
                self.warn(f"stopped reading at damaged data ({reason(err)}): the rest is lost")

    def _mcap_messages(self, wanted: set[str]) -> Iterator[RawMessage]:
        ids = {cid for cid, topic in self._channel_topic.items() if topic in wanted}
        m = self._mcap
        for cid, log_time, data in m.messages(ids):
            yield RawMessage(self._channel_topic[cid], log_time, data)
        for cid, n in sorted(m.late.items()):
            self.warn(
                f"{self._channel_topic[cid]}: {n} messages with log times beyond 2^63 ns "
                "(after the year 2262, not a ROS time) were skipped"
            )

    def damaged_messages(self, topic: str) -> int:
        """Messages of `topic` lost in MCAP chunks whose CRC did not match (read so far)."""
        m = getattr(self, "_mcap", None)
        if m is None:
            return 0
        return sum(
            n
            for lost in m.bad_chunks.values()
            for cid, n in lost.items()
            if self._channel_topic.get(cid) == topic
        )


def _definition_types(conn) -> dict:
    """The types a connection's stored definition (msg or IDL) describes."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if conn.msgdef.format == MessageDefinitionFormat.MSG:
        return get_types_from_msg(conn.msgdef.data, conn.msgtype)
    types: dict = {}
    sep = "=" * 80 + "\n"
    data = conn.msgdef.data
    if data.startswith(f"{sep}IDL: "):
        for part in data.split(sep)[1:]:
            _hdr, idl = part.split("\n", 1)
            types.update(get_types_from_idl(idl))
    else:
        types.update(get_types_from_idl(data))
    return types
