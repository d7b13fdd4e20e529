"""Small, different real bags cut from the sample: the messages of a window of its time, with
/tf_static and /ground_truth kept, written as plain MCAP files (and the sample's ground truth
beside each, as `objtrack simulate` leaves it)."""

from __future__ import annotations

import shutil
from pathlib import Path

from conftest import ROOT

SAMPLE = ROOT / "sample_data" / "room_loop"
ALWAYS = ("/tf_static", "/ground_truth")


def cut(dst: Path, start_s: float, stop_s: float) -> Path:
    """The sample's messages logged between start_s and stop_s after its first, as `dst`."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with (SAMPLE / f"{SAMPLE.name}.mcap").open("rb") as f, dst.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start(profile="ros2", library="objtrack tests")
        summary = reader.get_summary()
        t0 = summary.statistics.message_start_time
        lo, hi = t0 + int(start_s * 1e9), t0 + int(stop_s * 1e9)
        schemas = {
            sid: writer.register_schema(sc.name, sc.encoding, sc.data)
            for sid, sc in sorted(summary.schemas.items())
        }
        channels = {
            cid: writer.register_channel(
                ch.topic, ch.message_encoding, schemas[ch.schema_id], ch.metadata
            )
            for cid, ch in sorted(summary.channels.items())
        }
        for _, ch, m in reader.iter_messages(log_time_order=True):
            if lo <= m.log_time < hi or ch.topic in ALWAYS:
                writer.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
    shutil.copy(SAMPLE.with_name(SAMPLE.name + ".gt.json"), dst.with_name(dst.name + ".gt.json"))
    return dst


def three_bags(folder: Path) -> list[Path]:
    """Three overlapping thirds of the sample (about 50 frames each), all different."""
    folder.mkdir(parents=True, exist_ok=True)
    return [
        cut(folder / f"{name}.mcap", a, b)
        for name, a, b in (("first", 0, 10), ("middle", 7, 17), ("last", 14, 24))
    ]
