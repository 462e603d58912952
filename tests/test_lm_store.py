"""The replay store holds data only: no path unpickles, damage is a fatal error naming the store and entry."""

from __future__ import annotations

import contextlib
import json
import pickle
import socket
import sqlite3
import threading
import zlib
from pathlib import Path

import pytest
from fake_provider import install_fake_provider

from worldevolver.cli import main
from worldevolver.lm import FATAL_ERRORS, CorruptCacheError, ReplayStore, configure_cache, make_lm
from worldevolver.lm.calls import complete
from worldevolver.lm.legacy_store import convert
from worldevolver.lm.legacy_store import main as convert_main
from worldevolver.lm.replay import request_key

FIXTURES = Path(__file__).parent / "fixtures" / "replay"
REQUEST = {"model": "fake/model", "messages": [{"role": "user", "content": "x"}]}
RECORD = {"kind": "dict", "data": {"choices": [{"message": {"content": "ok"}}]}}
# diskcache 5's table, as its Cache creates it.
DISKCACHE_SCHEMA = ("CREATE TABLE Cache (rowid INTEGER PRIMARY KEY, key BLOB, raw INTEGER, store_time REAL, "
                    "expire_time REAL, access_time REAL, access_count INTEGER DEFAULT 0, tag BLOB, "
                    "size INTEGER DEFAULT 0, mode INTEGER DEFAULT 0, filename TEXT, value BLOB)")


class Marker:
    """Unpickling this creates ``path`` (what a tampered store could do with any code)."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def jsondisk(value) -> bytes:
    return zlib.compress(json.dumps(value).encode("utf-8"), 1)  # as diskcache.JSONDisk writes keys and values


def legacy_store(directory: Path, marker: Path) -> None:
    """An earlier version's store: one JSONDisk record and one planted pickle-mode row."""
    directory.mkdir(parents=True, exist_ok=True)
    with sqlite3.connect(directory / "cache.db") as db:
        db.execute(DISKCACHE_SCHEMA)
        db.execute("INSERT INTO Cache (key, raw, mode, value) VALUES (?, 1, 1, ?)",
                   (jsondisk(request_key(REQUEST)), jsondisk(RECORD)))
        db.execute("INSERT INTO Cache (key, raw, mode, value) VALUES (?, 1, 4, ?)",
                   (jsondisk("evil"), pickle.dumps(Marker(marker))))


def test_the_planted_payload_is_live(tmp_path):
    """Control: the payload runs code when unpickled, and diskcache itself would unpickle it."""
    pickle.loads(pickle.dumps(Marker(tmp_path / "control")))
    assert (tmp_path / "control").exists()
    diskcache = pytest.importorskip("diskcache")
    legacy_store(tmp_path / "store", tmp_path / "by-diskcache")
    with diskcache.Cache(str(tmp_path / "store"), disk=diskcache.JSONDisk) as cache, contextlib.suppress(TypeError):
        cache.get("evil")  # unpickles (creating the marker), then fails to read the result as JSON
    assert (tmp_path / "by-diskcache").exists()


def test_an_old_diskcache_store_is_refused_without_unpickling(tmp_path):
    legacy_store(tmp_path / "store", tmp_path / "marker")
    for mode in ("replay", "record"):
        with pytest.raises(CorruptCacheError, match=r"cache\.db is a diskcache replay .*lm\.legacy_store") as info:
            ReplayStore(tmp_path / "store", mode)
        assert "\n" not in str(info.value) and info.value.store.endswith("cache.db")
    assert not (tmp_path / "marker").exists()


def test_conversion_keeps_json_rows_and_skips_pickles(tmp_path, capsys):
    legacy_store(tmp_path / "store", tmp_path / "marker")
    assert convert_main([str(tmp_path / "store")]) == 0
    assert "kept 1 record(s), skipped 1 row(s)" in capsys.readouterr().out
    assert not (tmp_path / "marker").exists()
    assert (tmp_path / "store" / "cache.db.converted").exists() and not (tmp_path / "store" / "cache.db").exists()
    assert ReplayStore(tmp_path / "store", "replay").export_records() == {request_key(REQUEST): RECORD}
    with pytest.raises(FileNotFoundError):
        convert(tmp_path / "store")


@pytest.mark.parametrize("planted", ["blob", "text-pickle"])
def test_a_non_json_value_in_the_table_is_refused_without_unpickling(tmp_path, planted):
    store = ReplayStore(tmp_path, "record")
    store.import_records({request_key(REQUEST): RECORD})
    store.close()
    payload = pickle.dumps(Marker(tmp_path / "marker"), protocol=0 if planted == "text-pickle" else 5)
    with sqlite3.connect(tmp_path / "calls.sqlite") as db:
        db.execute("UPDATE calls SET value = ?", (payload.decode("latin-1") if planted == "text-pickle" else payload,))
    reader = ReplayStore(tmp_path, "replay")
    what = "is not valid JSON" if planted == "text-pickle" else "holds a bytes value, not JSON text"
    with pytest.raises(CorruptCacheError, match=what) as info:
        reader.get(REQUEST)
    assert info.value.key == request_key(REQUEST) and info.value.store.endswith("calls.sqlite")
    with pytest.raises(CorruptCacheError):
        reader.export_records()
    assert not (tmp_path / "marker").exists()


def test_corruption_stops_a_call_through_dspy(tmp_path):
    """The error is not wrapped or swallowed on DSPy's call path, and programs treat it as fatal."""
    install_fake_provider()
    configure_cache("record", tmp_path)
    complete(make_lm("fake/model"), "x")
    with sqlite3.connect(tmp_path / "calls.sqlite") as db:
        db.execute("UPDATE calls SET value = '{\"kind\": \"dict\", \"data\": '")
    configure_cache("replay", tmp_path)
    with pytest.raises(CorruptCacheError, match="is not valid JSON"):
        complete(make_lm("fake/model"), "x")
    assert CorruptCacheError in FATAL_ERRORS


def test_a_damaged_or_foreign_file_is_refused(tmp_path):
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "calls.sqlite").write_bytes(b"this is not a database" * 100)
    with pytest.raises(CorruptCacheError, match=r"garbage/calls\.sqlite: cannot be opened"):
        ReplayStore(tmp_path / "garbage", "replay").get(REQUEST)
    (tmp_path / "foreign").mkdir()
    with sqlite3.connect(tmp_path / "foreign" / "calls.sqlite") as db:
        db.execute("CREATE TABLE calls (key TEXT, value BLOB, extra INTEGER)")
    with pytest.raises(CorruptCacheError, match="it is not a replay store"):
        ReplayStore(tmp_path / "foreign", "replay")


def test_a_damaged_page_names_the_store(tmp_path):
    store = ReplayStore(tmp_path, "record")
    store.import_records({f"{i:064x}": {"kind": "dict", "data": {"text": "x" * 500}} for i in range(400)})
    store.close()
    path = tmp_path / "calls.sqlite"
    raw = bytearray(path.read_bytes())
    raw[4096 * 3: 4096 * 40] = b"\xff" * (4096 * 37)  # pages of the table's b-tree
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptCacheError, match=r"calls\.sqlite.*(damaged|cannot be opened|not valid|unexpected)"):
        reader = ReplayStore(tmp_path, "replay")
        reader.export_records()


def test_one_writer_and_a_reader_at_once(tmp_path):
    writer = ReplayStore(tmp_path, "record")
    writer.import_records({"0" * 64: RECORD})
    reader = ReplayStore(tmp_path, "replay")
    errors: list[BaseException] = []

    def write():
        try:
            for i in range(1, 200):
                writer.import_records({f"{i:064x}": RECORD})
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    thread = threading.Thread(target=write)
    thread.start()
    seen = [len(reader) for _ in range(200)]
    thread.join(timeout=60)
    assert not errors and not thread.is_alive()
    assert seen == sorted(seen) and len(reader) == 200
    assert reader._lookup("0" * 64) == RECORD


def test_the_cli_fixture_replays_from_readable_json(tmp_path, capsys, monkeypatch):
    """tests/fixtures/replay/calls.json (written by scripts/record_fixtures.py) rebuilt into a store."""
    def refuse(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    store = ReplayStore(tmp_path / "store", "record")
    assert store.import_records(json.loads((FIXTURES / "calls.json").read_text())) >= 1
    store.close()
    for case in json.loads((FIXTURES / "expected.json").read_text())["ask"]:
        assert main([*case["args"], "--cache-mode", "replay", "--cache-dir", str(tmp_path / "store")]) == 0
        assert capsys.readouterr().out == case["stdout"]


def test_a_cache_dir_that_is_a_file_is_a_one_line_error(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    for mode in ("record", "replay"):
        with pytest.raises(CorruptCacheError, match=r"file/calls\.sqlite: cannot be used: .*file is not a directory"):
            ReplayStore(tmp_path / "file", mode)
