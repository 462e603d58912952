"""Record the golden cases (tests/fixtures/golden/cases.json) and their LLM calls as readable JSON.

Each case is one CLI run (``predict``, ``plan`` or ``build-transitions``) on the embedded model,
run in record mode into one shared store; its outputs (``transitions.jsonl``, ``steps.jsonl``,
``trials.jsonl``, ``summary.json`` or the built data file) are copied to
``tests/fixtures/golden/<case>/`` and every recorded call to ``tests/fixtures/golden/llm.json``.
``tests/test_golden.py`` rebuilds the store from that JSON and replays every case.

Usage: ``python scripts/record_golden.py [--python PY] [--pythonpath DIR]`` (``--pythonpath`` runs
another copy of the package, e.g. the code before a redesign installed with ``pip --target``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from worldevolver.lm import ReplayStore

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "fixtures" / "golden"
OUTPUTS = ("transitions.jsonl", "steps.jsonl", "trials.jsonl", "summary.json")


def case_args(args: list[str], out: Path, cache_dir: Path, mode: str) -> list[str]:
    """The CLI arguments of one case writing to ``out`` with the given cache mode."""
    if args[0] == "build-transitions":
        return [*args, "--out", str(out / "data.json"), "--no-progress"]
    return [*args, "--out", str(out), "--cache-mode", mode, "--cache-dir", str(cache_dir), "--no-progress"]


def export_store(cache_dir: Path) -> dict[str, object]:
    """Every recorded call of a replay store directory, key -> stored record."""
    store = ReplayStore(cache_dir, "replay")
    try:
        return store.export_records()
    finally:
        store.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--python", default=sys.executable)
    parser.add_argument("--pythonpath", default=None, help="prepend to PYTHONPATH (another copy of the package)")
    parser.add_argument("--only", nargs="*", default=None, help="case names to record (default: all)")
    opts = parser.parse_args()
    cases = json.loads((GOLDEN / "cases.json").read_text())["cases"]
    env = dict(os.environ)
    if opts.pythonpath:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [opts.pythonpath, env.get("PYTHONPATH")]))
    work = Path(tempfile.mkdtemp(prefix="golden-"))
    cache_dir = work / "llm"
    store_file = GOLDEN / "llm.json"
    if store_file.exists():  # keep earlier cases' calls when re-recording a subset
        store = ReplayStore(cache_dir, "record")
        store.import_records(json.loads(store_file.read_text()))
        store.close()
    for name, args in cases.items():
        if opts.only and name not in opts.only:
            continue
        out = work / name
        cmd = [opts.python, "-m", "worldevolver.cli", *case_args(args, out, cache_dir, "record")]
        print("recording", name, flush=True)
        subprocess.run(cmd, check=True, env=env, cwd=work)
        target = GOLDEN / name
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir(parents=True)
        for file in (*OUTPUTS, "data.json"):
            if (out / file).exists():
                shutil.copy(out / file, target / file)
    store_file.write_text(json.dumps(export_store(cache_dir), indent=1, sort_keys=True, ensure_ascii=False) + "\n")
    print(f"wrote {store_file} and {len(cases)} case folders under {GOLDEN}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
