"""Re-record the MIPROv2 and GEPA fixtures: compiles on the embedded model, every LLM call kept as JSON.

Each case of :data:`CASES` runs ``worldevolver optimize`` in record mode with the embedded model as
both the task model and the reflection model (instruction proposal and reflection, which a 270M base
model does poorly but executes). The calls go to ``tests/fixtures/dspy_optimize/calls.json`` and
each compiled state to ``tests/fixtures/dspy_optimize/<case>.json``;
``tests/test_optimize_replay.py`` replays the calls offline and must get the same states.

    python scripts/record_optimize_fixtures.py
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "dspy_optimize"
MODEL = "local/gemma-3-270m"
SMALL = ["--train", "alfworld-small[:1]", "--dev", "alfworld-small[1:2]", "--limit-train", "4", "--limit-dev", "2",
         "--max-demos", "1", "--max-tokens", "48", "--reflection-max-tokens", "64"]
CASES: dict[str, list[str]] = {
    "mipro-alfworld": ["--env", "alfworld", "--method", "zero-shot", "--optimizer", "mipro", *SMALL,
                       "--candidates", "2", "--trials", "2"],
    "gepa-alfworld": ["--env", "alfworld", "--method", "zero-shot", "--optimizer", "gepa", *SMALL,
                      "--max-metric-calls", "6"],
}


def case_args(name: str, out: Path, store: Path, mode: str) -> list[str]:
    """The ``worldevolver optimize`` argv of case ``name`` writing ``out`` through the store ``store``."""
    return ["optimize", *CASES[name], "--model", MODEL, "--reflection-model", MODEL, "--out", str(out),
            "--cache-mode", mode, "--cache-dir", str(store), "--no-progress"]


def compiled_part(state: dict) -> dict:
    """What a replay must reproduce: every predictor's state (no dependency versions)."""
    return {k: v for k, v in state.items() if k not in ("metadata", "worldevolver")}


def main() -> None:
    from worldevolver.cli import main as cli
    from worldevolver.lm import ReplayStore

    FIXTURES.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp())
    store = work / "llm"
    for name in CASES:
        out = work / f"{name}.json"
        assert cli(case_args(name, out, store, "record")) == 0, name
        shutil.copy(out, FIXTURES / f"{name}.json")
    recorded = ReplayStore(store, "replay")
    (FIXTURES / "calls.json").write_text(json.dumps(recorded.export_records(), indent=1, sort_keys=True) + "\n")
    recorded.close()
    print(f"wrote {FIXTURES}")


if __name__ == "__main__":
    main()
