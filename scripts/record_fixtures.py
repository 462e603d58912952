"""Re-record the replay fixtures the offline tests use (needs the embedded local model).

Usage: python scripts/record_fixtures.py [--out tests/fixtures/replay]

Every LLM call made here goes through ``--cache-mode record``; the tests then
serve the same calls with ``--cache-mode replay`` and fail on any miss. The
expected outputs are written next to the store as ``expected.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
from pathlib import Path

from worldevolver.cli import main as cli_main
from worldevolver.lm import configure_cache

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
    expected = {"ask": record_ask(out / "store")}
    store = configure_cache("replay", out / "store")
    (out / "expected.json").write_text(json.dumps(expected, indent=2, ensure_ascii=False) + "\n")
    print(f"recorded {len(store)} calls into {out}")
    store.close()


if __name__ == "__main__":
    main()
