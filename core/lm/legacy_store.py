"""Convert an earlier version's diskcache replay store into today's, without unpickling anything.

Usage: ``python -m worldevolver.lm.legacy_store DIR [DIR ...]``

Earlier versions kept the replay store in diskcache's ``cache.db`` with
``diskcache.JSONDisk`` (zlib-compressed JSON keys and values). diskcache
unpickles any row whose ``mode`` column says pickle, so this converter never
calls diskcache: it reads the table with :mod:`sqlite3` (read-only) and keeps
only rows whose key and value are raw bytes, decoded with ``zlib`` and
``json.loads`` and checked for the record shape. Pickled rows, value files
outside the directory and undecodable rows are skipped and counted. The records
land in ``calls.sqlite`` next to it, and ``cache.db`` is renamed
``cache.db.converted`` so the directory is accepted again.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from worldevolver.lm.errors import CorruptCacheError
from worldevolver.lm.sqlite_table import LEGACY_FILE

MODE_RAW, MODE_BINARY = 1, 2  # diskcache's inline and file value modes; 4 (pickle) is never read
MAX_INFLATED = 256 * 1024 * 1024


def _inflate(data: bytes) -> bytes:
    inflater = zlib.decompressobj()
    out = inflater.decompress(data, MAX_INFLATED)
    if inflater.unconsumed_tail:
        raise ValueError("inflates past the size limit")
    return out


def legacy_rows(directory: Path) -> Iterator[tuple[bytes, bytes] | None]:
    """``(key, value)`` bytes of each row of ``directory/cache.db``; None for a row that is skipped."""
    root = directory.resolve()
    conn = sqlite3.connect(f"{(root / LEGACY_FILE).as_uri()}?mode=ro", uri=True)
    try:
        for key, raw, mode, filename, value in conn.execute("SELECT key, raw, mode, filename, value FROM Cache"):
            if not raw or not isinstance(key, bytes) or mode not in (MODE_RAW, MODE_BINARY):
                yield None  # a pickled key or value, or not a JSONDisk row
                continue
            if mode == MODE_BINARY:
                file = (root / str(filename)).resolve()
                if not file.is_relative_to(root) or not file.is_file():
                    yield None
                    continue
                value = file.read_bytes()
            yield (key, value) if isinstance(value, bytes) else None
    finally:
        conn.close()


def read_legacy(directory: str | Path) -> tuple[dict[str, Any], int]:
    """The records of ``directory/cache.db`` as ``{key: record}``, and how many rows were skipped."""
    from worldevolver.lm.replay import _shape_problem

    records: dict[str, Any] = {}
    skipped = 0
    for row in legacy_rows(Path(directory)):
        try:
            if row is None:
                raise ValueError("skipped row")
            name = json.loads(_inflate(row[0]).decode("utf-8"))
            record = json.loads(_inflate(row[1]).decode("utf-8"))
        except (ValueError, zlib.error, UnicodeDecodeError, RecursionError):
            skipped += 1
            continue
        if not isinstance(name, str) or _shape_problem(record):
            skipped += 1
        else:
            records[name] = record
    return records, skipped


def convert(directory: str | Path) -> tuple[int, int]:
    """Convert ``directory/cache.db`` in place; returns (records kept, rows skipped)."""
    from worldevolver.lm.replay import ReplayStore

    directory = Path(directory)
    legacy = directory / LEGACY_FILE
    if not legacy.is_file():
        raise FileNotFoundError(f"no {LEGACY_FILE} in {directory}")
    try:
        records, skipped = read_legacy(directory)
    except sqlite3.DatabaseError as exc:
        raise CorruptCacheError(f"{legacy} cannot be read as a diskcache store ({exc})", store=str(legacy)) from exc
    moved = directory / f"{LEGACY_FILE}.converted"
    legacy.rename(moved)  # the store refuses a directory that still holds cache.db
    try:
        store = ReplayStore(directory, "record")
        store.import_records(records)
        store.close()
    except BaseException:
        moved.rename(legacy)
        raise
    return len(records), skipped


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directories", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for directory in args.directories:
        try:
            kept, skipped = convert(directory)
        except (OSError, CorruptCacheError) as exc:
            print(f"error: {directory}: {exc}", file=sys.stderr)
            return 2
        print(f"{directory}: kept {kept} record(s), skipped {skipped} row(s) (pickled or undecodable); "
              f"{LEGACY_FILE} renamed {LEGACY_FILE}.converted")
    return 0


if __name__ == "__main__":
    sys.exit(main())
