"""``scripts/inspect_screenshot.py``: it waits for the sample view (the sample's own target) and refuses a blank page.

Chromium is not driven here: the wait is tested on a scripted page text, the default text on a real export.
"""

from __future__ import annotations

import asyncio
import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("inspect_ai")

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "inspect_screenshot.py"
_spec = importlib.util.spec_from_file_location("inspect_screenshot", SCRIPT)
shot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shot)


def page(*texts: str):
    """A page whose text is each of ``texts`` in turn, then the last one."""
    seen = list(texts)

    async def read() -> str:
        return seen.pop(0) if len(seen) > 1 else seen[0]

    return read


def wait(read, expect, timeout=0.3):
    return asyncio.run(shot.wait_for_text(read, expect, timeout, poll=0.01))


def test_a_blank_page_is_an_error_and_the_expected_text_is_waited_for():
    with pytest.raises(RuntimeError, match="stayed blank"):
        wait(page("", " \n "), None)
    with pytest.raises(RuntimeError, match="stayed blank"):
        wait(page(""), "You arrive")
    with pytest.raises(RuntimeError, match="never showed 'You arrive'"):
        wait(page("Loading…"), "You arrive")
    assert wait(page("", "Loading…", "Target\nYou  arrive at\nshelf 2."), "You arrive at shelf 2.").startswith("Target")
    assert wait(page("", "any text"), None) == "any text"


def test_the_default_text_is_the_start_of_the_samples_target(tmp_path, capsys):
    from test_frames import predict_run

    from worldevolver.cli import main
    from worldevolver.evals.runs.records import read_jsonl

    pred = predict_run(tmp_path, limit=3)
    assert main(["export", "--format", "inspect", str(pred), "--out", str(tmp_path / "logs")]) == 0
    (log,) = (tmp_path / "logs").glob("*.eval")
    records, _ = read_jsonl(pred / "transitions.jsonl")
    expect = shot.expected_text(log, "2", 1)
    shown = " ".join(records[1].next_observation.split())
    assert expect and shown.startswith(expect) and len(expect) <= shot.EXPECT_CHARS
    assert shot.expected_text(log, "99", 1) is None
    assert shot.main(["--log-dir", str(tmp_path / "logs"), "--sample", "99", "--out", str(tmp_path / "x.png")]) == 1
    assert "has no sample 99" in capsys.readouterr().err and not (tmp_path / "x.png").exists()
