"""Deterministic record/replay of every LLM call, on diskcache with JSON-only storage.

DSPy consults ``dspy.cache`` before each LM call and stores the provider
response after it. :class:`ReplayStore` takes that place with three modes:

* ``live``: every call goes to the provider; nothing is read or written;
* ``record``: every call goes to the provider and its response is stored;
* ``replay``: responses come only from the store; a miss raises
  :class:`ReplayMissError` naming the call, before any network I/O.

Unlike DSPy's own cache, the key covers ``api_base`` and is the same for sync
and async calls: it hashes the model, the messages and every generation
parameter (only ``api_key`` is left out). Values are stored as JSON
(``diskcache.JSONDisk``), so reading a store never unpickles anything.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Literal

import diskcache

logger = logging.getLogger(__name__)

CacheMode = Literal["live", "record", "replay"]
CACHE_MODES: tuple[str, ...] = ("live", "record", "replay")
_IGNORED_KEYS = frozenset({"api_key"})


class ReplayMissError(RuntimeError):
    """A replayed run asked for an LLM call that was never recorded."""

    def __init__(self, key: str, request: dict[str, Any], directory: str):
        self.key = key
        self.request = request
        messages = request.get("messages") or []
        last = str(messages[-1].get("content", "")) if messages else str(request.get("prompt", ""))
        preview = last[-160:].replace("\n", " ")
        super().__init__(
            f"replay miss: no recorded response for model={request.get('model')!r} "
            f"api_base={request.get('api_base')!r} key={key[:16]} in cache dir {directory!r}; "
            f"last message ends with: {preview!r}. Re-record with --cache-mode record."
        )


class CorruptCacheError(RuntimeError):
    """A stored response could not be read back."""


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
    ``api_key`` is left out so that a secret never lands in a key.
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


def _from_record(record: Any) -> Any:
    if not isinstance(record, dict) or "kind" not in record or "data" not in record:
        raise CorruptCacheError(f"stored entry has an unexpected shape: {type(record).__name__}")
    if record["kind"] == "dict":
        return record["data"]
    if record["kind"] == "model_response":
        import litellm

        return litellm.ModelResponse(**record["data"])
    raise CorruptCacheError(f"stored entry has an unknown kind {record['kind']!r}")


class ReplayStore:
    """Drop-in for ``dspy.cache`` implementing the live/record/replay modes.

    Args:
        directory: where the diskcache lives (created if missing).
        mode: ``live``, ``record`` or ``replay``.
    """

    enable_memory_cache = False

    def __init__(self, directory: str | Path, mode: CacheMode = "replay"):
        if mode not in CACHE_MODES:
            raise ValueError(f"unknown cache mode {mode!r}; choose one of {', '.join(CACHE_MODES)}")
        self.directory = str(directory)
        self.mode = mode
        self.enable_disk_cache = mode != "live"
        self.hits = 0
        self.misses = 0
        self.writes = 0
        self._store = diskcache.Cache(self.directory, disk=diskcache.JSONDisk) if mode != "live" else None

    def cache_key(self, request: dict[str, Any], ignored_args_for_cache_key: list[str] | None = None) -> str:
        return request_key(request)

    def __contains__(self, key: str) -> bool:
        return self._store is not None and key in self._store

    def __len__(self) -> int:
        return 0 if self._store is None else len(self._store)

    def get(self, request: dict[str, Any], ignored_args_for_cache_key: list[str] | None = None) -> Any:
        """The stored response in replay mode; None (call the provider) otherwise."""
        if self.mode != "replay":
            return None
        key = request_key(request)
        try:
            record = self._store.get(key)
        except (ValueError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CorruptCacheError(f"cache entry {key[:16]} in {self.directory!r} is unreadable: {exc}") from exc
        if record is None:
            self.misses += 1
            raise ReplayMissError(key, request, self.directory)
        self.hits += 1
        return _from_record(record)

    def put(self, request: dict[str, Any], value: Any, ignored_args_for_cache_key: list[str] | None = None,
            enable_memory_cache: bool = True) -> None:
        """Store the response in record mode; ignored otherwise."""
        if self.mode != "record":
            return
        self._store.set(request_key(request), _to_record(value))
        self.writes += 1

    def reset_memory_cache(self) -> None:
        """Part of the ``dspy.cache`` interface; this store keeps nothing in memory."""

    def close(self) -> None:
        if self._store is not None:
            self._store.close()


def install_replay_store(directory: str | Path, mode: CacheMode) -> ReplayStore:
    """Make a :class:`ReplayStore` the process-wide ``dspy.cache`` and return it."""
    import dspy

    store = ReplayStore(directory, mode)
    dspy.cache = store
    return store
