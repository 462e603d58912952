"""Record/replay: byte-for-byte replay without network, clear misses, a key that covers api_base."""

from __future__ import annotations

import asyncio
import json
import sqlite3

import pytest
from fake_provider import install_fake_provider

from worldevolver.lm import ReplayMissError, configure_cache, make_lm
from worldevolver.lm.calls import complete
from worldevolver.lm.replay import CorruptCacheError, ReplayStore, request_key


@pytest.fixture
def fake():
    return install_fake_provider()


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
    assert replayed.usage.model_copy(update={"latency_s": 0}) == recorded.usage.model_copy(update={"latency_s": 0})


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


def test_storage_is_json_text_in_one_table(tmp_path, fake):
    configure_cache("record", tmp_path)
    complete(make_lm("fake/model"), "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calls.sqlite"]
    with sqlite3.connect(tmp_path / "calls.sqlite") as db:
        rows = db.execute("SELECT key, value, typeof(value) FROM calls").fetchall()
    assert len(rows) == 1
    key, value, kind = rows[0]
    assert kind == "text" and len(key) == 64
    record = json.loads(value)  # JSON, never a pickle
    assert record["kind"] == "model_response"
    assert record["data"]["choices"][0]["message"]["content"] == "You open the fridge 1."


def test_export_then_import_round_trips(tmp_path, fake):
    configure_cache("record", tmp_path / "a")
    lm = make_lm("fake/model")
    recorded = [complete(lm, prompt).text for prompt in ("x", "y")]
    exported = ReplayStore(tmp_path / "a", "replay").export_records()
    assert len(exported) == 2 and list(exported) == sorted(exported)
    assert json.loads(json.dumps(exported)) == exported
    copy = ReplayStore(tmp_path / "b", "record")
    assert copy.import_records(exported) == 2
    copy.close()
    configure_cache("replay", tmp_path / "b")
    assert [complete(make_lm("fake/model"), prompt).text for prompt in ("x", "y")] == recorded
    assert fake.calls == 2
    assert ReplayStore(tmp_path / "b", "replay").export_records() == exported


def test_import_refuses_bad_records_and_other_modes(tmp_path):
    store = ReplayStore(tmp_path, "record")
    with pytest.raises(ValueError, match="unexpected shape"):
        store.import_records({"k1": {"kind": "dict", "data": {}}, "k2": {"oops": 1}})
    assert len(store) == 0, "nothing is imported when one record is bad"
    with pytest.raises(ValueError, match="record mode"):
        ReplayStore(tmp_path, "replay").import_records({})


def test_replay_of_a_missing_store_creates_nothing(tmp_path, fake):
    configure_cache("replay", tmp_path / "none")
    with pytest.raises(ReplayMissError):
        complete(make_lm("fake/model"), "x")
    assert not (tmp_path / "none").exists()


def test_corrupt_entry_is_a_clear_error(tmp_path):
    request = {"model": "fake/model", "messages": [{"role": "user", "content": "x"}]}
    store = ReplayStore(tmp_path, "record")
    store.import_records({request_key(request): {"kind": "dict", "data": {}}})
    store.close()
    with sqlite3.connect(tmp_path / "calls.sqlite") as db:
        db.execute("UPDATE calls SET value = ?", (json.dumps({"unexpected": True}),))
    with pytest.raises(CorruptCacheError, match=r"replay store .*calls\.sqlite: entry [0-9a-f]{16} has an unexpected"):
        ReplayStore(tmp_path, "replay").get(request)


def test_unknown_mode_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown cache mode"):
        ReplayStore(tmp_path, "sometimes")
