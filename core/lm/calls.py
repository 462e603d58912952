"""Single LLM calls with their confidence, token usage and latency.

The programs call LMs through DSPy adapters; this module is the thin direct
path used by ``worldevolver ask`` and by the fallback confidence estimator.
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

from worldevolver.lm.confidence import Confidence, agreement_confidence, field_confidence

logger = logging.getLogger(__name__)
_warned_no_logprobs: set[str] = set()

COMPLETION_FORM = {"extra_body": {"prompt_format": "completion"}}


@dataclass
class Completion:
    """One completion: text, confidence, usage and wall time."""

    text: str
    confidence: Confidence
    prompt_tokens: int = 0
    completion_tokens: int = 0
    seconds: float = 0.0
    calls: int = 1
    raw_logprobs: Any = field(default=None, repr=False)


def warn_no_logprobs(model: str) -> None:
    """Say once per model that log-probs are unavailable and which estimator replaces them."""
    if model in _warned_no_logprobs:
        return
    _warned_no_logprobs.add(model)
    warnings.warn(
        f"{model} returned no token log-probs; confidence falls back to the agreement of sampled "
        "predictions (mean token F1 against the greedy output)",
        RuntimeWarning,
        stacklevel=3,
    )


def usage_of(lm) -> tuple[int, int]:
    """(prompt, completion) tokens of the LM's last call, from its history."""
    if not getattr(lm, "history", None):
        return 0, 0
    entry = lm.history[-1]
    # A replayed call reports empty usage; the stored response still carries it.
    usage = getattr(entry.get("response"), "usage", None) or entry.get("usage") or {}
    if not isinstance(usage, dict):
        usage = usage.model_dump() if hasattr(usage, "model_dump") else dict(usage)
    return int(usage.get("prompt_tokens") or 0), int(usage.get("completion_tokens") or 0)


def complete(lm, prompt: str, *, completion_form: bool = False, fallback_samples: int = 3,
             fallback_temperature: float = 0.7, **kwargs: Any) -> Completion:
    """Run one completion and compute q over its text.

    Args:
        lm: a ``dspy.LM``.
        prompt: the user message (or, with ``completion_form``, the raw prompt to continue).
        completion_form: send a plain completion prompt (local base models).
        fallback_samples: samples drawn for the agreement estimator when no log-probs come back.
        fallback_temperature: their temperature.
        **kwargs: extra generation parameters for this call.
    """
    extra = dict(COMPLETION_FORM) if completion_form else {}
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        outputs = lm(messages=[{"role": "user", "content": prompt}], logprobs=True, **extra, **kwargs)
    seconds = time.perf_counter() - start
    first = outputs[0]
    text = first["text"] if isinstance(first, dict) else first
    raw = first.get("logprobs") if isinstance(first, dict) else None
    prompt_tokens, completion_tokens = usage_of(lm)
    confidence = field_confidence(raw, text) if raw else Confidence.unavailable()
    calls = 1
    if confidence.q is None and text.strip() and fallback_samples > 0:
        warn_no_logprobs(lm.model)
        samples = []
        for i in range(fallback_samples):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                out = lm(messages=[{"role": "user", "content": prompt}], temperature=fallback_temperature,
                         seed=1000 + i, **extra, **kwargs)
            samples.append(out[0]["text"] if isinstance(out[0], dict) else out[0])
            calls += 1
        confidence = agreement_confidence(text, samples)
        seconds = time.perf_counter() - start
    return Completion(text=text, confidence=confidence, prompt_tokens=prompt_tokens,
                      completion_tokens=completion_tokens, seconds=seconds, calls=calls, raw_logprobs=raw)
