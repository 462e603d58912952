"""Provider failures over real HTTP, against tiny servers on 127.0.0.1 (stdlib ``http.server`` in a thread).

A server that accepts connections and never answers costs one timeout per attempt; one that answers
401 stops the run at the first call; 500 then 200 is retried and succeeds; a closed port is retried,
then stops the run. Every loop here is bounded and every socket is loopback.
"""

from __future__ import annotations

import http.server
import json
import socket
import threading
import time
import warnings

import pytest

from worldevolver.lm import backbone, configure_cache, make_lm
from worldevolver.lm.errors import TRANSIENT, ProviderError, classify

MESSAGES = [{"role": "user", "content": "hi"}]
TIMEOUT_S = 2.0
REPLY = {"id": "x", "object": "chat.completion", "created": 0, "model": "m",
         "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": "hello"}}],
         "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}


@pytest.fixture(autouse=True)
def live(monkeypatch, tmp_path):
    monkeypatch.setattr(backbone, "BACKOFF_BASE_S", 0.05)
    monkeypatch.setattr(backbone, "_refused", {})
    configure_cache("live", tmp_path)


class Scripted(http.server.BaseHTTPRequestHandler):
    """Answers each POST with the next status of the server's ``plan`` (200 with :data:`REPLY` when empty)."""

    def do_POST(self):  # noqa: N802 - http.server's name
        self.rfile.read(int(self.headers.get("content-length") or 0))
        with self.server.lock:
            self.server.hits += 1
            status = self.server.plan.pop(0) if self.server.plan else 200
        body = REPLY if status == 200 else {"error": {"message": f"scripted status {status}", "type": "test"}}
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@pytest.fixture
def scripted():
    servers = []

    def start(*plan: int) -> http.server.ThreadingHTTPServer:
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Scripted)
        server.plan, server.hits, server.lock = list(plan), 0, threading.Lock()
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
        server.url = f"http://127.0.0.1:{server.server_address[1]}/v1"
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.shutdown()
        server.server_close()


@pytest.fixture
def silent():
    """A port that accepts connections and never answers; ``accepted`` counts the connections."""
    listener = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []

    def accept():
        while True:  # ends when the listener is closed
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            held.append(conn)

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield type("Silent", (), {"url": f"http://127.0.0.1:{listener.getsockname()[1]}/v1", "accepted": held})
    listener.close()
    for conn in held:
        conn.close()
    thread.join(timeout=5)


def call(lm):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return lm(messages=MESSAGES)


def lm_for(url: str, model: str = "openai/m", **kwargs):
    return make_lm(model, api_base=url, api_key="sk-test", timeout=TIMEOUT_S, **kwargs)


@pytest.mark.parametrize("model", ["openai/m", "hosted_vllm/m"])
def test_a_silent_server_fails_within_the_timeout(scripted, silent, model):
    warm = scripted()
    assert call(lm_for(warm.url, model)) == ["hello"]  # client libraries loaded: time the timeout alone
    start = time.perf_counter()
    with pytest.raises(Exception) as info:
        call(lm_for(silent.url, model, num_retries=0))
    elapsed = time.perf_counter() - start
    assert TIMEOUT_S * 0.9 <= elapsed < TIMEOUT_S + 2.0, elapsed
    assert classify(info.value) == TRANSIENT and not isinstance(info.value, ProviderError)
    assert len(silent.accepted) == 1


def test_a_silent_server_is_retried_a_bounded_number_of_times(silent):
    start = time.perf_counter()
    with pytest.raises(Exception, match="(?i)time"):
        call(lm_for(silent.url, num_retries=1))
    assert time.perf_counter() - start < 2 * TIMEOUT_S + 4.0
    assert len(silent.accepted) == 2


def test_401_stops_at_the_first_call(scripted):
    server = scripted(401, 401, 401)
    with pytest.raises(ProviderError, match=r"\(authentication\) for model 'openai/m' at http://127\.0\.0\.1") as info:
        call(lm_for(server.url))
    assert server.hits == 1 and "\n" not in str(info.value)


def test_500_then_200_is_retried_and_succeeds(scripted):
    server = scripted(500)
    assert call(lm_for(server.url)) == ["hello"]
    assert server.hits == 2


def test_429_and_503_are_retried_then_reraised(scripted):
    server = scripted(429, 503, 503, 503)
    with pytest.raises(Exception) as info:
        call(lm_for(server.url, num_retries=2))
    assert server.hits == 3 and classify(info.value) == TRANSIENT and not isinstance(info.value, ProviderError)


def test_404_unknown_model_stops(scripted):
    server = scripted(404)
    with pytest.raises(ProviderError, match="unknown model"):
        call(lm_for(server.url, "hosted_vllm/nosuch"))
    assert server.hits == 1


def test_a_closed_port_is_retried_then_stops_the_run():
    probe = socket.create_server(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nothing listens there now
    start = time.perf_counter()
    with pytest.raises(ProviderError, match=r"\(unreachable\) .*Connection ?Refused.*after 2 attempts") as info:
        call(lm_for(f"http://127.0.0.1:{port}/v1", num_retries=1))
    assert time.perf_counter() - start < 10
    assert "\n" not in str(info.value)
