"""Atomic, versioned JSON persistence shared by the memories."""

from __future__ import annotations

import json
import os

import crash_injector
import pytest

from worldevolver.memory import store
from worldevolver.memory.store import MemoryFileError, load_json, save_json


def test_round_trip_is_indented_and_versioned(tmp_path):
    path = save_json(tmp_path / "sub" / "m.json", "demo", {"a": [1, 2]})
    text = path.read_text()
    assert text.startswith("{\n  \"format\": \"demo\",\n  \"version\": 1,")
    assert load_json(path, "demo") == {"a": [1, 2]}


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    path = save_json(tmp_path / "m.json", "demo", {"v": 1})

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        save_json(path, "demo", {"v": 2})
    monkeypatch.undo()
    assert load_json(path, "demo") == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_errors_name_the_file(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "demo", "version": store.FORMAT_VERSION + 1, "payload": {}}))
    with pytest.raises(MemoryFileError, match=r"x\.json.*version"):
        load_json(p, "demo")
    p.write_text(json.dumps({"format": "other", "version": 1, "payload": {}}))
    with pytest.raises(MemoryFileError, match=r"x\.json holds format 'other'"):
        load_json(p, "demo")
    p.write_text(json.dumps({"payload": {}}))
    with pytest.raises(MemoryFileError, match=r"x\.json is not"):
        load_json(p, "demo")


def _transitions(memory, start: int, n: int) -> None:
    from worldevolver.memory.episodic import Transition

    for i in range(start, start + n):
        memory.add(Transition(observation=f"o{i}", action=f"go to shelf {i}", next_observation=f"n{i}"))


def test_episodic_checkpoints_append_only_what_was_added(tmp_path):
    from worldevolver.memory.episodic import EpisodicMemory

    memory, log = EpisodicMemory(), tmp_path / "episodic.jsonl"
    sizes = []
    for generation in range(1, 4):
        _transitions(memory, 10 * generation, 10)
        memory.save(tmp_path / f"g{generation}" / "episodic.json", log=log)
        sizes.append(log.stat().st_size)
    assert len(log.read_text().splitlines()) == 30  # each save appended its 10, nothing was rewritten
    header = load_json(tmp_path / "g2" / "episodic.json", "worldevolver.episodic")
    assert header["count"] == 20 and header["end"] == sizes[1] and header["log"] == "../episodic.jsonl"
    assert [t.action for t in EpisodicMemory.load(tmp_path / "g2" / "episodic.json").records][-1] == "go to shelf 29"
    resumed = EpisodicMemory.load(tmp_path / "g2" / "episodic.json")  # a resume from generation 2 ...
    _transitions(resumed, 100, 1)
    resumed.save(tmp_path / "g3b" / "episodic.json", log=log)  # ... cuts generation 3's uncommitted tail
    assert len(EpisodicMemory.load(tmp_path / "g3b" / "episodic.json")) == 21
    resumed.clear()  # the reset control: a new segment after the last one, the old ones untouched
    _transitions(resumed, 200, 2)
    resumed.save(tmp_path / "g4" / "episodic.json", log=log)
    assert len(EpisodicMemory.load(tmp_path / "g4" / "episodic.json")) == 2
    assert len(EpisodicMemory.load(tmp_path / "g3b" / "episodic.json")) == 21


def test_a_damaged_episodic_log_is_refused_naming_it(tmp_path):
    from worldevolver.memory.episodic import EpisodicMemory

    memory, log = EpisodicMemory(), tmp_path / "episodic.jsonl"
    _transitions(memory, 0, 5)
    header = memory.save(tmp_path / "g1" / "episodic.json", log=log)
    data = bytearray(log.read_bytes())
    data[40] ^= 1
    log.write_bytes(bytes(data))
    with pytest.raises(MemoryFileError, match=r"episodic\.jsonl does not match .*g1/episodic\.json"):
        EpisodicMemory.load(header)
    log.write_bytes(bytes(data[:100]))
    with pytest.raises(MemoryFileError, match=r"episodic\.jsonl is shorter than .*episodic\.json says"):
        EpisodicMemory.load(header)
    log.unlink()
    with pytest.raises(MemoryFileError, match=r"cannot read the episodic log .*episodic\.jsonl"):
        EpisodicMemory.load(header)


def test_non_utf8_and_non_object_memory_files_are_named(tmp_path):
    p = tmp_path / "m.json"
    p.write_bytes(b"\xff\xfe{}")
    with pytest.raises(MemoryFileError, match=r"m\.json is not UTF-8 text"):
        load_json(p, "demo")
    p.write_text("[1, 2]")
    with pytest.raises(MemoryFileError, match=r"m\.json is not a worldevolver memory file \(1 error") as info:
        load_json(p, "demo")
    assert "\n" not in str(info.value)


def test_write_points_count_and_crash_where_asked(tmp_path, monkeypatch):
    store.reset_write_count()
    save_json(tmp_path / "a.json", "demo", {})
    assert store.write_count() == 1
    crash_injector.install()
    monkeypatch.setenv(crash_injector.CRASH_AT_ENV, "2")
    monkeypatch.setenv(crash_injector.CRASH_MODE_ENV, "raise")
    with pytest.raises(crash_injector.SimulatedCrash, match="after write 2"):
        save_json(tmp_path / "b.json", "demo", {"v": 1})
    assert load_json(tmp_path / "b.json", "demo") == {"v": 1}  # the write completed; the crash came after it
