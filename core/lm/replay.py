"""Deterministic record/replay of every LLM call, in a plain SQLite table of JSON text.

DSPy consults ``dspy.cache`` before each LM call and stores the provider
response after it. :class:`ReplayStore` takes that place with three modes:

* ``live``: every call goes to the provider; nothing is read or written;
* ``record``: every call goes to the provider and its response is stored;
* ``replay``: responses come only from the store; a miss raises
  :class:`ReplayMissError` naming the call, before any network I/O.

A replayed call counts in :func:`~worldevolver.lm.usage.measure_usage` with the
usage of the recorded live call (DSPy itself counts a cache hit as free). A
provider's refusal of a request parameter (see :mod:`worldevolver.lm.backbone`)
is recorded too and replayed as :class:`RecordedRejectionError`, so a run that
retried without the parameter replays the same way.

Unlike DSPy's own cache, the key covers ``api_base`` and is the same for sync
and async calls: it hashes the model, the messages and every generation
parameter (only ``api_key`` and the client-side ``timeout``, which change no
response, are left out). The store is ``calls.sqlite`` in the store directory,
one table ``calls(key TEXT PRIMARY KEY, value TEXT NOT NULL)`` of records
``{"kind": ..., "data": ...}`` read back with ``json.loads`` only, so reading a
store never unpickles anything (:mod:`worldevolver.lm.sqlite_table`). A store
that cannot be read (a damaged file, a value that is not JSON, a record of the
wrong shape) raises :class:`CorruptCacheError` naming the store and the entry.
:meth:`ReplayStore.export_records` and :meth:`ReplayStore.import_records` move
a store to and from readable JSON (``{key: record}``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from worldevolver.lm.errors import (
    FATAL_ERRORS,
    CorruptCacheError,
    ProviderError,
    RecordedRejectionError,
    ReplayMissError,
)
from worldevolver.lm.sqlite_table import SqliteTable, refuse_legacy

__all__ = [
    "CACHE_MODES", "FATAL_ERRORS", "STORE_FILE", "CacheMode", "CorruptCacheError", "ProviderError",
    "RecordedRejectionError", "ReplayMissError", "ReplayStore", "install_replay_store", "request_key",
]

logger = logging.getLogger(__name__)

CacheMode = Literal["live", "record", "replay"]
CACHE_MODES: tuple[str, ...] = ("live", "record", "replay")
STORE_FILE = "calls.sqlite"
RECORD_KINDS = ("dict", "model_response", "rejection")
_IGNORED_KEYS = frozenset({"api_key", "timeout"})


def _jsonable(value: Any) -> Any:
    """A JSON-compatible form of a request value (pydantic classes become their schema)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, type) and hasattr(value, "model_json_schema"):
        return value.model_json_schema()
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return repr(value)


def request_key(request: dict[str, Any]) -> str:
    """Stable key of one LLM request: sha256 over its canonical JSON.

    The async and sync variants of the same call map to the same key, and
    ``api_key`` is left out so that a secret never lands in a key; so is
    ``timeout``, which bounds the wait and changes no response.
    """
    params = {k: v for k, v in request.items() if k not in _IGNORED_KEYS}
    ident = params.get("_fn_identifier")
    if isinstance(ident, str):
        params["_fn_identifier"] = ident.replace("alitellm_", "litellm_").replace(".async", "")
    blob = json.dumps(_jsonable(params), sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def _to_record(value: Any) -> dict[str, Any]:
    if isinstance(value, dict):
        return {"kind": "dict", "data": _jsonable(value)}
    if hasattr(value, "model_dump"):
        return {"kind": "model_response", "data": value.model_dump(mode="json")}
    raise TypeError(f"cannot store an LLM response of type {type(value).__name__}")


def _shape_problem(record: Any) -> str | None:
    """Why ``record`` is not a stored record (``{"kind": ..., "data": ...}``), or None."""
    if not isinstance(record, dict) or set(record) != {"kind", "data"}:
        return f"has an unexpected shape ({type(record).__name__} with keys {sorted(record)[:4]})" \
            if isinstance(record, dict) else f"has an unexpected shape ({type(record).__name__})"
    if record["kind"] not in RECORD_KINDS:
        return f"has an unknown kind {str(record['kind'])[:40]!r}"
    if not isinstance(record["data"], dict):
        return f"has data of type {type(record['data']).__name__}"
    return None


def _from_record(record: Any) -> Any:
    problem = _shape_problem(record)
    if problem:
        raise CorruptCacheError(f"stored entry {problem}")
    if record["kind"] == "dict":
        return record["data"]
    if record["kind"] == "model_response":
        import litellm

        return litellm.ModelResponse(**record["data"])
    data = record["data"]
    raise RecordedRejectionError(data.get("params") or [], str(data.get("message", "")))


class ReplayStore:
    """Drop-in for ``dspy.cache`` implementing the live/record/replay modes.

    Args:
        directory: the store's directory (``calls.sqlite`` inside it; created in record mode).
        mode: ``live``, ``record`` or ``replay`` (opens the file read-only; a missing file is empty).

    Raises:
        CorruptCacheError: the directory holds an old diskcache ``cache.db`` (convert it with
            ``python -m worldevolver.lm.legacy_store DIR``) or a file that is not a replay store.
    """

    enable_memory_cache = False

    def __init__(self, directory: str | Path, mode: CacheMode = "replay"):
        if mode not in CACHE_MODES:
            raise ValueError(f"unknown cache mode {mode!r}; choose one of {', '.join(CACHE_MODES)}")
        self.directory = str(directory)
        self.path = Path(directory) / STORE_FILE
        self.mode = mode
        self.enable_disk_cache = mode != "live"
        self.hits = 0
        self.misses = 0
        self.writes = 0
        self._table: SqliteTable | None = None
        if mode != "live":
            refuse_legacy(Path(directory), "replay store")
            self._table = SqliteTable(self.path, "calls", "value TEXT NOT NULL", readonly=mode == "replay",
                                      label="replay store")

    def cache_key(self, request: dict[str, Any], ignored_args_for_cache_key: list[str] | None = None) -> str:
        return request_key(request)

    def __contains__(self, key: str) -> bool:
        return self._table is not None and key in self._table

    def __len__(self) -> int:
        return 0 if self._table is None else len(self._table)

    def _decode(self, key: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, str):
            raise self._table.error(f"holds a {type(value).__name__} value, not JSON text", key)
        try:
            record = json.loads(value)
        except (ValueError, RecursionError) as exc:
            raise self._table.error(f"is not valid JSON ({str(exc)[:80]})", key) from exc
        problem = _shape_problem(record)
        if problem:
            raise self._table.error(problem, key)
        return record

    def _lookup(self, key: str) -> dict[str, Any] | None:
        """The stored record of ``key`` (validated), or None."""
        row = None if self._table is None else self._table.get(key)
        return None if row is None else self._decode(key, row[0])

    def get(self, request: dict[str, Any], ignored_args_for_cache_key: list[str] | None = None) -> Any:
        """The stored response in replay mode; None (call the provider) otherwise."""
        if self.mode != "replay":
            return None
        key = request_key(request)
        record = self._lookup(key)
        if record is None:
            self.misses += 1
            raise ReplayMissError(key, request, self.directory)
        self.hits += 1
        try:
            response = _from_record(record)
        except RecordedRejectionError:
            raise
        except Exception as exc:  # a record of the right shape whose data litellm cannot rebuild
            raise self._table.error(f"cannot be rebuilt ({type(exc).__name__}: {str(exc)[:80]})", key) from exc
        from worldevolver.lm.usage import count_replayed_call

        count_replayed_call(str(request.get("model", "")), response)
        return response

    def _write(self, key: str, record: dict[str, Any]) -> None:
        self._table.put(key, json.dumps(record))
        self.writes += 1

    def put(self, request: dict[str, Any], value: Any, ignored_args_for_cache_key: list[str] | None = None,
            enable_memory_cache: bool = True) -> None:
        """Store the response in record mode; ignored otherwise."""
        if self.mode == "record":
            self._write(request_key(request), _to_record(value))

    def put_rejection(self, request: dict[str, Any], params: list[str], message: str) -> None:
        """Record (in record mode) that the provider refused ``params`` of this request."""
        if self.mode == "record":
            self._write(request_key(request), {"kind": "rejection",
                                               "data": {"params": list(params), "message": message[:2000]}})

    def export_records(self) -> dict[str, Any]:
        """Every stored call as ``{key: record}``, sorted by key (what ``tests/fixtures/*/calls.json`` hold)."""
        if self._table is None:
            return {}
        out: dict[str, Any] = {}
        for key, value in self._table.items():
            if not isinstance(key, str):
                raise self._table.error(f"has a key of type {type(key).__name__}")
            out[key] = self._decode(key, value)
        return out

    def import_records(self, records: Mapping[str, Any]) -> int:
        """Store ``{key: record}`` (from :meth:`export_records`) in one transaction; record mode only.

        Returns:
            The number of records written.

        Raises:
            ValueError: not in record mode, or a key that is not a string or a record of the wrong shape.
        """
        if self.mode != "record":
            raise ValueError(f"import_records needs a store opened in record mode, not {self.mode!r}")
        rows = []
        for key, record in records.items():
            problem = "has a key that is not a string" if not isinstance(key, str) else _shape_problem(record)
            if problem:
                raise ValueError(f"record {str(key)[:16]} {problem}; nothing was imported into {self.path}")
            rows.append((key, json.dumps(record)))
        self._table.put_many(rows)
        self.writes += len(rows)
        return len(rows)

    def reset_memory_cache(self) -> None:
        """Part of the ``dspy.cache`` interface; this store keeps nothing in memory."""

    def close(self) -> None:
        if self._table is not None:
            self._table.close()


def install_replay_store(directory: str | Path, mode: CacheMode) -> ReplayStore:
    """Make a :class:`ReplayStore` the process-wide ``dspy.cache`` and return it."""
    import dspy

    store = ReplayStore(directory, mode)
    dspy.cache = store
    return store
