"""Atomic, versioned JSON persistence shared by the memories."""

from __future__ import annotations

import json
import os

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
