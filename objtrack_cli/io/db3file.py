"""A bare rosbag2 sqlite3 file (.db3 given without its folder), read with sqlite3.

Only this file is read, even where a metadata.yaml beside it makes it one of several files of
a bag (said so: rosbags' reader would read them all, which is not what was given). Rows that
a damaged file holds in the wrong types (text for bytes or times, numbers for names) are
skipped and counted instead of reaching the decoders.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Iterator
from pathlib import Path

from objtrack_cli.errors import BagError, reason


class Db3File:
    """Topics (TopicInfo by name), the typestore for them, first and last time; messages."""

    def __init__(self, path: Path, warn: Callable[[str], None]) -> None:
        from objtrack_cli.io.bags import default_typestore

        self.path, self.warn = path, warn
        self.topics: dict = {}
        self._note_split_files()
        # Read-only, and read by the read-ahead thread of the run while the main thread
        # waits: not bound to the thread that opened it.
        self.db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, check_same_thread=False)
        self.store = default_typestore(False)
        self._topic_ids: dict[int, str] = {}
        opened = False
        try:
            tables = {
                r[0] for r in self.db.execute("select name from sqlite_master where type='table'")
            }
            if "topics" not in tables or "messages" not in tables:
                raise BagError(f"{path}: sqlite file without rosbag2 'topics'/'messages' tables")
            self._read_topics(self._definitions(tables))
            row = self.db.execute("select min(timestamp), max(timestamp) from messages").fetchone()
            opened = True
        finally:
            if not opened:  # the Bag's closers do not know it yet
                self.db.close()
        self.start_ns, self.end_ns = _int_or_zero(row[0]), _int_or_zero(row[1])

    def close(self) -> None:
        self.db.close()

    def _definitions(self, tables: set[str]) -> dict[str, str]:
        """Register the stored message definitions (rosbag2 >= Iron); the types whose
        definition does not parse, with why."""
        from rosbags.typesys import get_types_from_msg

        from objtrack_cli.io.bags import definition_errors, normalize_msgtype

        defs = {}
        if "message_definitions" in tables:
            for typ, enc, text in self.db.execute(
                "select topic_type, encoding, encoded_message_definition from message_definitions"
            ):
                if enc == "ros2msg" and isinstance(text, str) and text and isinstance(typ, str):
                    defs[typ] = text
        bad = {}
        for typ, text in defs.items():
            try:
                self.store.register(get_types_from_msg(text, normalize_msgtype(typ)))
            except (*definition_errors(), ValueError, AssertionError) as err:
                first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                bad[normalize_msgtype(typ)] = first[:120]
        return bad

    def _read_topics(self, bad_defs: dict[str, str]) -> None:
        from objtrack_cli.io.bags import TopicInfo, _knows, _several_types, normalize_msgtype

        counts = dict(self.db.execute("select topic_id, count(*) from messages group by topic_id"))
        rows: dict[str, list[tuple[int, str, object]]] = {}
        for tid, name, typ, fmt in self.db.execute(
            "select id, name, type, serialization_format from topics"
        ):
            if not isinstance(name, str) or not isinstance(typ, str):
                self.warn(f"topic row {tid} has no name or type: skipped")
                continue
            rows.setdefault(name, []).append((tid, normalize_msgtype(typ), fmt))
        for name, entries in rows.items():
            by_type: dict[str, int] = {}
            for tid, msgtype, _ in entries:
                by_type[msgtype] = by_type.get(msgtype, 0) + counts.get(tid, 0)
            msgtype, note, types = next(iter(by_type)), "", ()
            if len(by_type) > 1:
                msgtype, note, types = _several_types(name, by_type)
                self.warn(f"{name}: {note}")
            fmt = next(f for _, t, f in entries if t == msgtype)
            if msgtype in bad_defs:
                decodable, why = False, f"cannot parse its message definition ({bad_defs[msgtype]})"
            elif not _knows(self.store, msgtype):
                decodable, why = False, "no message definition"
            else:
                decodable, why = fmt == "cdr", "" if fmt == "cdr" else f"serialization {fmt}"
            note = "; ".join(n for n in (why, note) if n)
            self.topics[name] = TopicInfo(
                name, msgtype, sum(by_type.values()), str(fmt), decodable, note, types
            )
            for tid, t, _ in entries:
                if t == msgtype:
                    self._topic_ids[tid] = name

    def _note_split_files(self) -> None:
        """Say when a .db3 given alone is one file of a bag split over several."""
        meta = self.path.parent / "metadata.yaml"
        others = sorted(p.name for p in self.path.parent.glob("*.db3") if p != self.path)
        if not others:
            return
        listed = "(metadata.yaml beside it)" if meta.exists() else "(no metadata.yaml)"
        self.warn(
            f"only {self.path.name} is read: it is one of {len(others) + 1} .db3 files of "
            f"{self.path.parent} {listed}; pass the folder to read the whole bag"
        )

    def messages(self, wanted: set[str]) -> Iterator[tuple[str, int, bytes]]:
        """(topic, time ns, payload) of the wanted topics in time order."""
        from objtrack_cli.io.bags import read_errors

        ids = [tid for tid, name in self._topic_ids.items() if name in wanted]
        marks = ",".join("?" * len(ids))
        q = (
            f"select topic_id, timestamp, data from messages where topic_id in ({marks}) "
            "order by timestamp, id"
        )
        skipped = 0
        try:
            for tid, ts, data in self.db.execute(q, ids):
                # A damaged table may hold text or NULL where bytes and times belong.
                if not isinstance(data, bytes) or not isinstance(ts, int) or ts < 0:
                    skipped += 1
                    continue
                yield self._topic_ids[tid], ts, data
        except read_errors() as err:
            self.warn(f"stopped reading at damaged data ({reason(err)}): the rest is lost")
        if skipped:
            self.warn(f"{skipped} messages skipped: their row holds no bytes or no valid time")


def _int_or_zero(value) -> int:
    return value if isinstance(value, int) and value >= 0 else 0
