"""Re-record the replay fixtures the offline tests use (needs the embedded local model).

Usage: python scripts/record_fixtures.py [--out tests/fixtures/replay]

Every LLM call made here goes through ``--cache-mode record`` into a temporary
store, which is then written as readable JSON (``calls.json``: ``{request key:
record}``, :meth:`~worldevolver.lm.ReplayStore.export_records`); the tests
rebuild a store from it (:meth:`~worldevolver.lm.ReplayStore.import_records`),
serve the same calls with ``--cache-mode replay`` and fail on any miss. The
expected outputs are written next to it as ``expected.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import tempfile
from pathlib import Path

from worldevolver.cli import main as cli_main
from worldevolver.lm import ReplayStore

# `worldevolver ask` argument lists whose stdout the CLI test must reproduce in replay mode.
ASK_ARGS = [
    ["ask", "Current state: You open the fridge 1. The fridge 1 is open. In it, you see a apple 1.\n"
            "Action: take apple 1 from fridge 1\nNext state:", "--stop", "\n"],
]


def record_ask(store_dir: Path) -> list[dict]:
    expected = []
    for args in ASK_ARGS:
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            cli_main([*args, "--cache-mode", "record", "--cache-dir", str(store_dir)])
        expected.append({"args": args, "stdout": stdout.getvalue()})
    return expected


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="tests/fixtures/replay")
    args = parser.parse_args()
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    with tempfile.TemporaryDirectory(prefix="fixtures-llm-") as store_dir:
        expected = {"ask": record_ask(Path(store_dir))}
        store = ReplayStore(store_dir, "replay")
        calls = store.export_records()
        store.close()
    (out / "calls.json").write_text(json.dumps(calls, indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    (out / "expected.json").write_text(json.dumps(expected, indent=2, ensure_ascii=False) + "\n")
    print(f"recorded {len(calls)} calls into {out / 'calls.json'}")


if __name__ == "__main__":
    main()
