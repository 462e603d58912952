"""A real OpenAI-compatible server in the test suite: llama-cpp-python's, serving the packaged GGUF.

Fixtures (session-scoped; loaded by ``tests/conftest.py``):

* ``llama_server`` — chat and completions server: :class:`LlamaServer` with ``base_url``
  (``http://127.0.0.1:<port>/v1``), ``model`` (the served name, ``gemma-3-270m``) and the
  litellm strings ``openai_model`` / ``hosted_vllm_model``;
* ``llama_embedding_server`` — the same model started with ``--embedding true`` and mean pooling
  (``/v1/embeddings``: one 640-d vector per input).

:func:`start_llama_server` / :func:`stop_llama_server` (and the context manager
:func:`running_llama_server`) start and stop a private server, for a test that must stop it
(record, stop, replay).

The server is ``python -m llama_cpp.server`` run through this file (``python server_fixture.py
<server options>``), which first

* disables llama.cpp's extra buffer types on CPUs that report AMX, as the in-process engine does
  (:func:`worldevolver.lm.hardware.use_extra_buffer_types`); the server has no option for it;
* registers the chat format ``gemma3``: Gemma 3's own chat template (the one vLLM applies to
  ``google/gemma-3-*-it``), which folds a system message into the first user turn. The GGUF carries
  no template, and llama-cpp-python's built-in ``--chat_format gemma`` drops system messages
  altogether, so the paper layout's instructions (a system message) would never reach the model.
  ``chat_format="gemma"`` still selects the built-in one;
* makes the request defaults those of vLLM and of the in-process engine (:data:`SAMPLING_DEFAULTS`:
  no repeat penalty, no top-k, no min-p) for the parameters the project never sends;
  llama-cpp-python's own (repeat penalty 1.1) change greedy outputs;
* (``fast_top_logprobs=True``, the default) replaces the pure-Python sort of the whole 262k
  vocabulary that llama-cpp-python runs for every generated token when log-probs are asked for
  (about 0.9 s per token on this machine) by a numpy top-:data:`TOP_LOGPROBS_KEPT` selection;
  the response is the same (``top_logprobs`` above that count are cut to it);
* (``max_tokens_cap=N``, off by default) answers every request with at most N tokens, whatever its
  ``max_tokens``: the paper preset's factorizer and critic ask for 256 and 200 tokens, which a base
  model fills (about 10-25 s a call here).

One thread, ``--n_ctx 4096``, ``--seed 42``. ``logits_all`` stays on: llama-cpp-python returns
log-probs only with it.

When the server's dependencies (``pip install -e ".[server]"``) are missing, the fixtures skip,
except where the ``CI`` environment variable is set: there they fail.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

SERVER_DEPS = ("llama_cpp", "fastapi", "uvicorn", "sse_starlette", "starlette_context", "pydantic_settings")
SERVED_NAME = "gemma-3-270m"
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
DEFAULT_OPTIONS = {"n_ctx": 4096, "n_threads": 1, "n_threads_batch": 1, "n_batch": 512, "seed": 42,
                   "chat_format": "gemma3"}
# The GGUF declares no pooling, so llama-cpp-python would return one vector per token: mean pooling
# gives one vector per input, as an embedding model served by vLLM does.
EMBEDDING_OPTIONS = {"embedding": True, "kv_overrides": "gemma3.pooling_type=int:1"}
# Request defaults of vLLM and of the in-process engine for what the project never sends
# (llama-cpp-python's server defaults: repeat_penalty 1.1, top_k 40, min_p 0.05).
SAMPLING_DEFAULTS = {"repeat_penalty": 1.0, "top_k": 0, "min_p": 0.0}
TOP_LOGPROBS_KEPT = 100
# Settings of the launcher (this file run as a script), passed through the environment.
FAST_TOP_LOGPROBS_ENV = "WORLDEVOLVER_FIXTURE_FAST_TOP_LOGPROBS"
MAX_TOKENS_CAP_ENV = "WORLDEVOLVER_FIXTURE_MAX_TOKENS_CAP"
# Gemma 3's chat template (tokenizer_config.json of google/gemma-3-*-it), text parts only.
GEMMA3_CHAT_TEMPLATE = """{{ bos_token }}
{%- if messages[0]['role'] == 'system' -%}
    {%- if messages[0]['content'] is string -%}
        {%- set first_user_prefix = messages[0]['content'] + '\\n\\n' -%}
    {%- else -%}
        {%- set first_user_prefix = messages[0]['content'][0]['text'] + '\\n\\n' -%}
    {%- endif -%}
    {%- set loop_messages = messages[1:] -%}
{%- else -%}
    {%- set first_user_prefix = "" -%}
    {%- set loop_messages = messages -%}
{%- endif -%}
{%- for message in loop_messages -%}
    {%- if (message['role'] == 'user') != (loop.index0 % 2 == 0) -%}
        {{ raise_exception("Conversation roles must alternate user/assistant/user/assistant/...") }}
    {%- endif -%}
    {%- if (message['role'] == 'assistant') -%}
        {%- set role = "model" -%}
    {%- else -%}
        {%- set role = message['role'] -%}
    {%- endif -%}
    {{ '<start_of_turn>' + role + '\\n' + (first_user_prefix if loop.first else "") }}
    {%- if message['content'] is string -%}
        {{ message['content'] | trim }}
    {%- elif message['content'] is iterable -%}
        {%- for item in message['content'] -%}
            {%- if item['type'] == 'text' -%}
                {{ item['text'] | trim }}
            {%- endif -%}
        {%- endfor -%}
    {%- else -%}
        {{ raise_exception("Invalid content type") }}
    {%- endif -%}
    {{ '<end_of_turn>\\n' }}
{%- endfor -%}
{%- if add_generation_prompt -%}
    {{ '<start_of_turn>model\\n' }}
{%- endif -%}
"""


def missing_server_deps() -> list[str]:
    """The server's modules that are not importable here."""
    return [name for name in SERVER_DEPS if importlib.util.find_spec(name) is None]


def require_server_deps() -> None:
    """Skip (or, with ``CI`` set, fail) when llama-cpp-python's server cannot run here."""
    import pytest

    missing = missing_server_deps()
    if not missing:
        return
    reason = f"llama-cpp-python server dependencies missing: {', '.join(missing)} (pip install -e '.[server]')"
    if os.environ.get("CI"):
        pytest.fail(reason, pytrace=False)
    pytest.skip(reason)


def free_port() -> int:
    """A loopback port nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def packaged_model_path() -> Path:
    """The packaged Gemma 3 270M GGUF, found exactly as the embedded ``local/gemma-3-270m`` finds it."""
    from worldevolver.lm.local import DEFAULT_LOCAL_MODEL, LOCAL_MODELS

    return Path(LOCAL_MODELS[DEFAULT_LOCAL_MODEL.split("/", 1)[1]]())


@dataclass
class LlamaServer:
    """A running llama-cpp-python server."""

    base_url: str
    model: str
    port: int
    process: subprocess.Popen
    log_path: Path
    embedding: bool = False
    argv: list[str] = field(default_factory=list)

    @property
    def openai_model(self) -> str:
        return f"openai/{self.model}"

    @property
    def hosted_vllm_model(self) -> str:
        return f"hosted_vllm/{self.model}"

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def log_tail(self, lines: int = 40) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return "<no server log>"
        return "\n".join(text.splitlines()[-lines:])

    def n_requests(self, route: str = "/v1/chat/completions") -> int:
        """POST requests to ``route`` the server has answered so far (any status), from its access log."""
        try:
            return self.log_path.read_text(errors="replace").count(f'"POST {route} HTTP/1.1"')
        except OSError:
            return 0

    def get_json(self, route: str, timeout: float = 5.0) -> dict:
        with urllib.request.urlopen(f"{self.base_url}{route}", timeout=timeout) as reply:
            return json.loads(reply.read())

    def post_json(self, route: str, payload: dict, timeout: float = 120.0) -> dict:
        request = urllib.request.Request(f"{self.base_url}{route}", data=json.dumps(payload).encode(),
                                         headers={"Content-Type": "application/json"}, method="POST")
        with urllib.request.urlopen(request, timeout=timeout) as reply:
            return json.loads(reply.read())


def _server_env() -> dict[str, str]:
    """This environment without variables the server's settings would read (PORT, HOST, MODEL, …)."""
    try:
        from llama_cpp.server.settings import Settings

        names = {name.lower() for name in Settings.model_fields} | {"config_file"}
    except ImportError:  # pragma: no cover - the start fails with a clear log instead
        names = {"port", "host", "model", "config_file"}
    env = {k: v for k, v in os.environ.items() if k.lower() not in names}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """On Linux, have the kernel send the server SIGTERM when the test process dies (even by SIGKILL)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_llama_server(log_dir: Path, *, embedding: bool = False, timeout: float = READY_TIMEOUT_S,
                       fast_top_logprobs: bool = True, max_tokens_cap: int | None = None,
                       **options: object) -> LlamaServer:
    """Start the server on a free loopback port and wait until ``/v1/models`` answers.

    Args:
        log_dir: where ``llama-server-<port>.log`` (its stdout and stderr) is written.
        embedding: start with ``--embedding true``.
        timeout: seconds to wait for readiness.
        fast_top_logprobs: select top log-probs with numpy instead of llama-cpp-python's Python sort.
        max_tokens_cap: generate at most this many tokens per request (None: as requested).
        **options: server options overriding :data:`DEFAULT_OPTIONS` (``n_ctx=2048``, …).

    Raises:
        RuntimeError: the server exited or did not answer in time (with its log's tail).
    """
    port = free_port()
    settings = {**DEFAULT_OPTIONS, **options, "model": str(packaged_model_path()), "model_alias": SERVED_NAME,
                "host": "127.0.0.1", "port": port}
    if embedding:
        settings = {**EMBEDDING_OPTIONS, **settings}
    argv = [sys.executable, str(Path(__file__).resolve())]
    for key, value in settings.items():
        argv += [f"--{key}", str(value).lower() if isinstance(value, bool) else str(value)]
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f"llama-server-{port}.log"
    with log_path.open("wb") as log:
        env = {**_server_env(), FAST_TOP_LOGPROBS_ENV: "1" if fast_top_logprobs else "0",
               MAX_TOKENS_CAP_ENV: str(max_tokens_cap or 0)}
        process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                   preexec_fn=_die_with_parent if sys.platform == "linux" else None)
    server = LlamaServer(base_url=f"http://127.0.0.1:{port}/v1", model=SERVED_NAME, port=port, process=process,
                         log_path=log_path, embedding=embedding, argv=argv)
    deadline = time.monotonic() + timeout
    while True:
        if not server.running:
            raise RuntimeError(f"llama-cpp-python server exited with status {process.returncode} before it was "
                               f"ready ({' '.join(argv)}); log tail:\n{server.log_tail()}")
        try:
            models = server.get_json("/models", timeout=2.0)
            if any(m.get("id") == SERVED_NAME for m in models.get("data", [])):
                return server
        except (urllib.error.URLError, ConnectionError, TimeoutError, json.JSONDecodeError):
            pass
        if time.monotonic() > deadline:
            stop_llama_server(server)
            raise RuntimeError(f"llama-cpp-python server not ready after {timeout:.0f} s on port {port}; "
                               f"log tail:\n{server.log_tail()}")
        time.sleep(0.2)


def stop_llama_server(server: LlamaServer) -> None:
    """Terminate the server, then kill it if it has not exited after :data:`STOP_TIMEOUT_S`."""
    if not server.running:
        return
    server.process.terminate()
    try:
        server.process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(timeout=STOP_TIMEOUT_S)


@contextlib.contextmanager
def running_llama_server(log_dir: Path, **kwargs: object) -> Iterator[LlamaServer]:
    """A private server for the duration of a ``with`` block."""
    server = start_llama_server(log_dir, **kwargs)
    try:
        yield server
    finally:
        stop_llama_server(server)


try:
    import pytest
except ImportError:  # pragma: no cover - run as the server launcher without pytest
    pytest = None

if pytest is not None:

    def _session_server(tmp_path_factory, **kwargs: object) -> Iterator[LlamaServer]:
        require_server_deps()
        log_dir = tmp_path_factory.mktemp("llama_server")
        try:
            server = start_llama_server(log_dir, **kwargs)
        except RuntimeError as exc:
            pytest.fail(str(exc), pytrace=False)
        try:
            yield server
        finally:
            stop_llama_server(server)

    @pytest.fixture(scope="session")
    def llama_server(tmp_path_factory) -> Iterator[LlamaServer]:
        """llama-cpp-python's OpenAI-compatible server on loopback, serving the packaged model."""
        yield from _session_server(tmp_path_factory)

    @pytest.fixture(scope="session")
    def llama_embedding_server(tmp_path_factory) -> Iterator[LlamaServer]:
        """The same server started with ``--embedding true`` (``/v1/embeddings``)."""
        yield from _session_server(tmp_path_factory, embedding=True)


def _top_sorted(iterable, /, *, key=None, reverse=False):
    """``sorted`` as llama-cpp-python's ``llama`` module sees it: its one call over the vocabulary,
    ``sorted(zip(logprobs, range(n_vocab)), reverse=True)``, of which only the head is read, becomes a
    numpy selection of the :data:`TOP_LOGPROBS_KEPT` best (same order, ties by larger id first);
    every other call is the builtin's."""
    import builtins

    import numpy as np

    if key is None and reverse and type(iterable) is zip:
        parts = iterable.__reduce__()[1]  # the zipped iterators, not consumed
        if len(parts) == 2:
            values_state, ids_state = parts[0].__reduce__(), parts[1].__reduce__()
            if (len(values_state) == 3 and len(ids_state) == 3 and values_state[2] == 0 and ids_state[2] == 0
                    and isinstance(ids_state[1][0], range)):
                values = np.asarray(values_state[1][0])
                ids = ids_state[1][0]
                if values.ndim == 1 and ids == range(len(values)) and len(values) > TOP_LOGPROBS_KEPT:
                    head = np.argpartition(values, len(values) - TOP_LOGPROBS_KEPT)[-TOP_LOGPROBS_KEPT:]
                    head = head[np.lexsort((head, values[head]))[::-1]]
                    return [(values[i], int(i)) for i in head]
    return builtins.sorted(iterable, key=key, reverse=reverse)


def _cap_max_tokens(cap: int) -> None:
    """At most ``cap`` generated tokens per request (chat requests reach ``create_completion`` with keywords)."""
    from llama_cpp import Llama

    create_completion = Llama.create_completion

    def capped_create_completion(self, *args, **kwargs):
        requested = kwargs.get("max_tokens")
        kwargs["max_tokens"] = cap if requested is None or requested <= 0 else min(requested, cap)
        return create_completion(self, *args, **kwargs)

    Llama.create_completion = capped_create_completion


def _serve(argv: list[str]) -> None:
    """Run ``llama_cpp.server`` with ``argv`` and the changes listed in this module's docstring."""
    import llama_cpp.llama
    from llama_cpp.llama_chat_format import Jinja2ChatFormatter, LlamaChatCompletionHandlerRegistry
    from llama_cpp.server import types

    from worldevolver.lm.hardware import model_params_without_extra_bufts, use_extra_buffer_types

    for request in (types.CreateCompletionRequest, types.CreateChatCompletionRequest):
        for name, value in SAMPLING_DEFAULTS.items():  # before the app's routes read the models
            request.model_fields[name].default = value
        request.model_rebuild(force=True)
    if os.environ.get(FAST_TOP_LOGPROBS_ENV, "1") == "1":
        llama_cpp.llama.sorted = _top_sorted  # a module global shadows the builtin for llama.py only
    cap = int(os.environ.get(MAX_TOKENS_CAP_ENV, "0") or 0)
    if cap > 0:
        _cap_max_tokens(cap)
    handler = Jinja2ChatFormatter(GEMMA3_CHAT_TEMPLATE, eos_token="<end_of_turn>", bos_token="<bos>").to_chat_handler()
    LlamaChatCompletionHandlerRegistry().register_chat_completion_handler("gemma3", handler, overwrite=True)

    from llama_cpp.server.__main__ import main

    sys.argv = ["llama_cpp.server", *argv]
    # the embedded engine's rule on extra buffer types (AMX), held for the server's whole life
    with contextlib.nullcontext() if use_extra_buffer_types() else model_params_without_extra_bufts():
        main()


if __name__ == "__main__":
    _serve(sys.argv[1:])
