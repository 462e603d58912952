"""MIPROv2 and GEPA end to end on recorded embedded-model calls, replayed offline.

``scripts/record_optimize_fixtures.py`` ran each case on the embedded model (task and reflection
model alike) in record mode and kept every call and the compiled state as JSON. Here each case runs
again in replay mode (a miss would be an error, never a call) and must compile the same state.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from worldevolver.cli import main
from worldevolver.lm import ReplayStore

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from record_optimize_fixtures import CASES, FIXTURES, case_args, compiled_part  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("optimize-llm")
    recorded = ReplayStore(directory, "record")
    recorded.import_records(json.loads((FIXTURES / "calls.json").read_text()))
    recorded.close()
    return directory


@pytest.mark.parametrize("name", sorted(CASES))
def test_instruction_optimizer_replays_to_the_recorded_state(name, store, tmp_path):
    out = tmp_path / f"{name}.json"
    assert main(case_args(name, out, store, "replay")) == 0
    expected = json.loads((FIXTURES / f"{name}.json").read_text())
    got = json.loads(out.read_text())
    assert compiled_part(got) == compiled_part(expected)
    assert got["worldevolver"]["optimizer"] == expected["worldevolver"]["optimizer"]
