"""Run folders (worldevolver.evals.runs) and the one atomic JSON writer."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from pydantic import BaseModel

from worldevolver.evals.runs import RunDir
from worldevolver.memory.store import write_atomic, write_json_atomic


class Row(BaseModel):
    i: int


class FakeWorldModel:
    """Saves one memory file; remembers what state.json said while it saved."""

    def __init__(self, run: RunDir):
        self.run, self.loaded_from, self.state_seen = run, None, []

    def save_memories(self, folder: Path) -> list[Path]:
        self.state_seen.append(self.run.read_state())
        return [write_json_atomic(Path(folder) / "episodic.json", {"n": len(self.state_seen)})]

    def load_memories(self, folder: Path) -> None:
        self.loaded_from = folder


def test_state_round_trip_and_fresh_folder(tmp_path):
    run = RunDir(tmp_path / "a" / "b")
    assert run.path.is_dir() and run.read_state() == {}
    run.write_state({"n_records": 3, "config": {"x": None}})
    assert run.read_state() == {"n_records": 3, "config": {"x": None}}
    assert run / "state.json" == run.path / "state.json"


def test_writer_truncates_to_the_checkpoint_and_records_are_kept_as_counted(tmp_path):
    run = RunDir(tmp_path)
    with run.writer("rows.jsonl", truncate_to=0) as writer:
        for i in range(3):
            writer.write(Row(i=i))
        checkpoint = writer.tell()
        writer.write(Row(i=3))
    with (run / "rows.jsonl").open("ab") as handle:
        handle.write(b'{"i": 4')  # a line a crash cut
    assert [r.i for r in run.read_records("rows.jsonl", Row)] == [0, 1, 2, 3]
    assert [r.i for r in run.read_records("rows.jsonl", Row, keep=3)] == [0, 1, 2]
    with run.writer("rows.jsonl", truncate_to=checkpoint) as writer:
        writer.write(Row(i=9))
    assert [r.i for r in run.read_records("rows.jsonl", Row)] == [0, 1, 2, 9]
    assert run.read_records("missing.jsonl", Row) == []


def test_checkpoint_saves_memories_before_the_state(tmp_path):
    run = RunDir(tmp_path)
    wm = FakeWorldModel(run)
    run.checkpoint(wm, {"done": 1})
    run.checkpoint(wm, {"done": 2})
    assert wm.state_seen == [{}, {"done": 1}]  # state.json still held the previous checkpoint
    assert run.read_state() == {"done": 2} and json.loads((run / "episodic.json").read_text()) == {"n": 2}
    run.load_memories(wm)
    assert wm.loaded_from == run.path
    run.load_memories(wm, str(tmp_path / "elsewhere"))
    assert wm.loaded_from == tmp_path / "elsewhere"


def test_no_world_model_has_no_memories(tmp_path):
    run = RunDir(tmp_path)
    assert run.save_memories(None) == []
    run.load_memories(None)
    run.checkpoint(None, {"trials_done": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_summary_is_the_models_dump(tmp_path):
    path = RunDir(tmp_path).write_summary(Row(i=5))
    assert path == tmp_path / "summary.json" and json.loads(path.read_text()) == {"i": 5}


def test_atomic_writer_leaves_no_temp_file_and_normal_permissions(tmp_path):
    path = write_json_atomic(tmp_path / "sub" / "x.json", {"é": [1, 2.5, None], "p": Path("a")})
    assert path.read_text(encoding="utf-8") == json.dumps({"é": [1, 2.5, None], "p": "a"}, indent=2,
                                                          ensure_ascii=False) + "\n"
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_atomic_writer_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    path = write_atomic(tmp_path / "x.txt", "old")

    def broken(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, "new")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["x.txt"]
