"""CPU probing for the embedded llama.cpp model (also shown by ``worldevolver doctor``).

llama.cpp's AMX matmul path (an "extra buffer type") segfaults on some Xeons
when the library is compiled natively. :func:`use_extra_buffer_types` says
whether to allow extra buffer types: not when the CPU reports AMX, unless
``WORLDEVOLVER_LLAMA_EXTRA_BUFTS=0|1`` decides. :func:`model_params_without_extra_bufts`
is how :mod:`worldevolver.lm.local` loads a model with them off.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def cpu_flags() -> set[str]:
    """CPU feature flags from /proc/cpuinfo (empty where it is unavailable)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def use_extra_buffer_types() -> bool:
    """Whether llama.cpp may use extra buffer types (weight repacking, AMX)."""
    setting = os.environ.get("WORLDEVOLVER_LLAMA_EXTRA_BUFTS")
    if setting is not None:
        return setting.strip() not in {"0", "false", "no", ""}
    return not any(flag.startswith("amx") for flag in cpu_flags())


@contextlib.contextmanager
def model_params_without_extra_bufts():
    """Make ``llama_model_default_params`` return params with ``use_extra_bufts=False`` (restored on exit)."""
    import llama_cpp.llama_cpp as lib

    original = lib.llama_model_default_params

    def patched():
        params = original()
        params.use_extra_bufts = False
        return params

    lib.llama_model_default_params = patched
    try:
        yield
    finally:
        lib.llama_model_default_params = original
