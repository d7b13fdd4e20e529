"""Other projects' own test corpora: `objtrack info` must read what their libraries read.

../shared/fixtures/peers/mcap-conformance holds foxglove/mcap's conformance variants, rebuilt
from their .json specs (see its README); ../shared/fixtures/peers/rosbag2 holds ros2/rosbag2's
test bags. For every file, the topics and message counts `objtrack info --json` reports are
compared with the libraries' own reading: the .json spec's Message records and mcap's
NonSeekingReader for a conformance file, mcap's reader for a bare .mcap, sqlite3 for a bare
.db3 (objtrack reads only that file), rosbags' rosbag2 Reader for a bag folder.
"""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from pathlib import Path

import pytest
from conftest import SHARED, fails
from typer.testing import CliRunner

from objtrack_cli.cli import app

PEERS = SHARED / "fixtures" / "peers"
CONFORMANCE = PEERS / "mcap-conformance"
ROSBAG2 = PEERS / "rosbag2"
runner = CliRunner()


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared is not beside the project)")
    return path


def info_counts(path: Path) -> tuple[dict[str, int], dict]:
    res = runner.invoke(app, ["info", str(path), "--json"])
    assert "Traceback" not in res.output
    out = json.loads(res.stdout)
    return {t["topic"]: t["count"] for t in out["topics"]}, out


def spec_counts(spec: Path) -> Counter:
    """Messages per topic as the variant's .json spec lists its records."""
    records = json.loads(spec.read_text())["records"]
    topics = {}
    for r in records:
        fields = dict(r["fields"])
        if r["type"] == "Channel":
            topics[int(fields["id"])] = fields["topic"]
    got = Counter()
    for r in records:
        if r["type"] == "Message":
            got[topics[int(dict(r["fields"])["channel_id"])]] += 1
    return got


def mcap_counts(path: Path) -> Counter:
    from mcap.reader import NonSeekingReader

    with path.open("rb") as f:
        return Counter(channel.topic for _, channel, _ in NonSeekingReader(f).iter_messages())


def conformance_files() -> list[Path]:
    return sorted(CONFORMANCE.glob("*/*.mcap")) if CONFORMANCE.exists() else []


def test_every_conformance_variant_counts_as_the_mcap_library():
    _need(CONFORMANCE)
    files = conformance_files()
    assert len(files) > 150  # 208 at the corpus' commit
    wrong = []
    no_summary_channels = no_statistics = 0
    for path in files:
        variant = path.stem.split("-")[1:]
        no_summary_channels += "rch" not in variant
        no_statistics += "st" not in variant
        expected = mcap_counts(path)
        assert expected == spec_counts(path.with_suffix(".json")), path.name  # the corpus itself
        got, _ = info_counts(path)
        if {t: n for t, n in got.items() if n or t in expected} != dict(expected):
            wrong.append(f"{path.name}: objtrack {got}, mcap {dict(expected)}")
    assert not wrong, "\n".join(wrong)
    # Both kinds the issue names are in the corpus: channels only in the data section, and no
    # Statistics record (then counts come from a scan).
    assert no_summary_channels > 50 and no_statistics > 50


def _bags() -> list[Path]:
    if not ROSBAG2.exists():
        return []
    folders = sorted({p.parent for p in ROSBAG2.rglob("metadata.yaml")})
    files = sorted(ROSBAG2.rglob("*.mcap")) + sorted(ROSBAG2.rglob("*.db3"))
    return folders + files


def _library_counts(path: Path) -> Counter | None:
    """What the library of the container reads: None where it refuses the bag."""
    if path.is_dir():
        from rosbags.rosbag2 import Reader, ReaderError

        try:
            with Reader(path) as r:
                got = Counter()
                for c in r.connections:
                    got[c.topic] += c.msgcount
                return got
        except ReaderError:
            return None
    if path.suffix == ".mcap":
        return mcap_counts(path)
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = db.execute(
            "select t.name, count(m.id) from topics t left join messages m on m.topic_id = t.id "
            "group by t.id"
        ).fetchall()
    finally:
        db.close()
    got = Counter()
    for name, n in rows:
        got[name] += n
    return got


def test_rosbag2_test_bags_count_as_their_libraries():
    _need(ROSBAG2)
    bags = _bags()
    assert len(bags) > 30
    wrong, refused = [], []
    for path in bags:
        expected = _library_counts(path)
        res = runner.invoke(app, ["info", str(path), "--json"])
        assert "Traceback" not in res.output, path
        if expected is None:  # the library refuses it (a serialisation format it lacks)
            assert res.exit_code == 3 and res.output.count("\n") == 1, res.output
            refused.append(path.name)
            continue
        got = {t["topic"]: t["count"] for t in json.loads(res.stdout)["topics"]}
        if got != {t: n for t, n in expected.items()} and not (
            path.suffix == ".mcap" and {t: n for t, n in got.items() if n} == dict(+expected)
        ):
            wrong.append(f"{path.relative_to(ROSBAG2)}: objtrack {got}, library {dict(expected)}")
    assert not wrong, "\n".join(wrong)
    assert refused == ["wrong_rmw_test", "wrong_rmw_test"]


def test_a_split_db3_given_alone_reads_only_itself_and_says_so():
    folder = _need(ROSBAG2 / "rosbag2_py" / "test" / "resources" / "sqlite3" / "wbag")
    whole, _ = info_counts(folder)
    one, out = info_counts(folder / "wbag_0.db3")
    assert sum(one.values()) < sum(whole.values())
    assert one == dict(_library_counts(folder / "wbag_0.db3"))
    assert any("only wbag_0.db3 is read" in w and "pass the folder" in w for w in out["warnings"])


def test_an_mcap_with_service_events_is_not_refused_whole():
    """rosbags' AnyReader refuses the whole bag when one definition does not parse; its
    sqlite3 twin opens. objtrack reads both, and names the topic it cannot decode."""
    res = ROSBAG2 / "rosbag2_tests" / "resources"
    for kind in ("mcap", "sqlite3"):
        bag = _need(res / kind / "bag_with_topics_and_service_events")
        got, out = info_counts(bag)
        assert got["/test_topic1"] == 1 and got["/test_service1/_service_event"] == 4
        topics = {t["topic"]: t for t in out["topics"]}
        assert topics["/test_topic1"]["decodable"]
        assert not topics["/test_service1/_service_event"]["decodable"]
    # Its note is one line, not the 19-line definition rosbags quotes.
    res_text = runner.invoke(
        app, ["info", str(res / "mcap" / "bag_with_topics_and_service_events")]
    )
    assert "bool bool_value" not in res_text.output and "Traceback" not in res_text.output


def test_a_bag_that_its_library_refuses_is_one_line():
    bag = _need(ROSBAG2 / "rosbag2_tests" / "resources" / "mcap" / "wrong_rmw_test")
    fails(["info", bag], 3, "wrong_format")
