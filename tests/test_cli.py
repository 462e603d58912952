"""The console script: help on every subcommand, doctor, and ask replayed byte for byte offline."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from worldevolver.cli import build_parser, main

FIXTURES = Path(__file__).parent / "fixtures" / "replay"


def subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_every_subcommand_has_help(capsys):
    names = subcommands()
    assert {"doctor", "ask"} <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0
        assert "usage: worldevolver" in capsys.readouterr().out


def test_ask_replays_recorded_fixture_byte_for_byte(tmp_path, capsys, monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    store = tmp_path / "store"
    shutil.copytree(FIXTURES / "store", store)
    expected = json.loads((FIXTURES / "expected.json").read_text())["ask"]
    for case in expected:
        assert main([*case["args"], "--cache-mode", "replay", "--cache-dir", str(store)]) == 0
        assert capsys.readouterr().out == case["stdout"]


def test_console_script_doctor_runs():
    out = subprocess.run([sys.executable, "-m", "worldevolver.cli", "doctor"], capture_output=True, text=True,
                         timeout=300)
    assert "java" in out.stdout and "local model" in out.stdout
    assert out.returncode in (0, 1)
    if out.returncode == 1:
        assert "FAIL" in out.stdout


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "error: no summary.json in" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["predict", "--data", str(bad), "--env", "alfworld", "--method", "retrieval-copy",
                 "--out", str(tmp_path / "run"), "--embedder", "none", "--no-progress"]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "no-such-method",
                 "--out", str(tmp_path / "run2"), "--embedder", "none", "--no-progress"]) == 2
    assert "unknown world model 'no-such-method'; registered:" in capsys.readouterr().err
