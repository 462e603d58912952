"""Record/replay: byte-for-byte replay without network, clear misses, a key that covers api_base."""

from __future__ import annotations

import asyncio
import json
import socket
import sqlite3
import zlib

import diskcache
import pytest
from fake_provider import install_fake_provider

from worldevolver.lm import ReplayMissError, configure_cache, make_lm
from worldevolver.lm.calls import complete
from worldevolver.lm.replay import CorruptCacheError, ReplayStore, request_key


@pytest.fixture
def fake():
    return install_fake_provider()


@pytest.fixture
def no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def test_record_then_replay_is_byte_identical_offline(tmp_path, fake, no_network):
    configure_cache("record", tmp_path)
    lm = make_lm("fake/model")
    recorded = complete(lm, "Action: open fridge 1")
    assert fake.calls == 1

    configure_cache("replay", tmp_path)
    replayed = complete(make_lm("fake/model"), "Action: open fridge 1")
    assert fake.calls == 1, "replay must not call the provider"
    assert replayed.text.encode() == recorded.text.encode()
    assert replayed.confidence == recorded.confidence
    assert (replayed.prompt_tokens, replayed.completion_tokens) == (recorded.prompt_tokens, recorded.completion_tokens)


def test_replay_miss_names_the_call(tmp_path, fake):
    configure_cache("replay", tmp_path)
    with pytest.raises(ReplayMissError, match="fake/model") as info:
        complete(make_lm("fake/model"), "never recorded prompt")
    assert "never recorded prompt" in str(info.value)
    assert fake.calls == 0


def test_live_mode_always_calls_and_stores_nothing(tmp_path, fake):
    store = configure_cache("live", tmp_path / "live")
    lm = make_lm("fake/model")
    complete(lm, "x")
    complete(lm, "x")
    assert fake.calls == 2
    assert len(store) == 0


def test_key_covers_api_base_and_generation_params_not_api_key():
    base = {"model": "hosted_vllm/m", "messages": [{"role": "user", "content": "hi"}], "temperature": 0.0,
            "api_base": "http://a:8000/v1", "_fn_identifier": "dspy.clients.lm.litellm_completion"}
    assert request_key(base) != request_key({**base, "api_base": "http://b:8000/v1"})
    assert request_key(base) != request_key({**base, "temperature": 0.7})
    assert request_key(base) != request_key({**base, "seed": 1})
    assert request_key(base) == request_key({**base, "api_key": "sk-secret"})
    asynchronous = {**base, "_fn_identifier": "dspy.clients.lm.alitellm_completion"}
    assert request_key(base) == request_key(asynchronous)


def test_async_call_replays_a_sync_recording(tmp_path, fake):
    configure_cache("record", tmp_path)
    lm = make_lm("fake/model")
    sync_out = lm(messages=[{"role": "user", "content": "q"}])
    configure_cache("replay", tmp_path)
    async_out = asyncio.run(make_lm("fake/model").acall(messages=[{"role": "user", "content": "q"}]))
    assert async_out == sync_out
    assert fake.calls == 1


def test_storage_is_json_only(tmp_path, fake):
    configure_cache("record", tmp_path)
    complete(make_lm("fake/model"), "x")
    with sqlite3.connect(tmp_path / "cache.db") as db:
        rows = db.execute("SELECT value, filename FROM Cache").fetchall()
    assert rows
    for value, filename in rows:
        raw = value if value is not None else (tmp_path / filename).read_bytes()
        record = json.loads(zlib.decompress(raw))  # JSON, never a pickle
        assert record["kind"] == "model_response"
        assert record["data"]["choices"][0]["message"]["content"] == "You open the fridge 1."


def test_corrupt_entry_is_a_clear_error(tmp_path):
    request = {"model": "fake/model", "messages": [{"role": "user", "content": "x"}]}
    with diskcache.Cache(str(tmp_path), disk=diskcache.JSONDisk) as raw:
        raw.set(request_key(request), {"unexpected": True})
    store = ReplayStore(tmp_path, "replay")
    with pytest.raises(CorruptCacheError):
        store.get(request)


def test_unknown_mode_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown cache mode"):
        ReplayStore(tmp_path, "sometimes")
